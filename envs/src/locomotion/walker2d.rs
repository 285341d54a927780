//! Walker2DBulletEnv-v0 (spec §3): the hopper's torso with two hopper-like legs in the same
//! plane (they pass through each other), 6 hinges.

use super::hopper::{AXIS, FOOT_RANGE, UPRIGHT, leg_parts, thigh_and_leg, torso, torso_parts};
use super::robot::{Hinge, Link, MassPiece, Robot, Root, Shape};
use super::walker::Walker;

/// power 0.40 × power_coef 100 (thigh, leg) and 30 (foot) (spec §3).
const LEG_TORQUE: f32 = 40.0;
const FOOT_TORQUE: f32 = 12.0;
const FOOT_COM: [f32; 3] = [0.1, 0.0, 0.1];

fn foot(parent: usize) -> Link {
    Link {
        parent,
        hinge: Some(Hinge {
            anchor: [0.0, 0.0, 0.1],
            axis: AXIS,
            range: FOOT_RANGE,
            max_torque: FOOT_TORQUE,
        }),
        mass: vec![MassPiece {
            mass: 3.1667,
            com: FOOT_COM,
            inertia: [0.02111, 0.05278, 0.05278],
        }],
        shapes: vec![Shape::Capsule {
            a: [0.0, 0.0, 0.1],
            b: [0.2, 0.0, 0.1],
            radius: 0.06,
        }],
    }
}

pub(super) fn robot() -> Robot {
    let mut links = vec![torso()];
    // Right leg: links 1-3, left leg: links 4-6, in pybullet's joint order.
    for first in [1, 4] {
        links.extend(thigh_and_leg(first, [LEG_TORQUE, LEG_TORQUE]));
        links.push(foot(first + 1));
    }
    let mut parts = torso_parts().to_vec();
    parts.extend(leg_parts(1, FOOT_COM));
    parts.extend(leg_parts(4, FOOT_COM));
    Robot {
        name: "walker2d",
        substeps: 2,
        root: Root::Planar,
        links,
        friction: 0.8,
        contact_links: vec![3, 6],
        parts,
        alive: UPRIGHT,
        terminates: true,
    }
}

/// Walker2DBulletEnv-v0 without its time limit: obs 22, act 6.
pub fn walker2d() -> Walker {
    Walker::new(robot())
}
