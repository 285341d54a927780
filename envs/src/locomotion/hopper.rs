//! HopperBulletEnv-v0 (spec §2): torso, thigh, leg and foot in the x-z plane, 3 hinges.

use super::robot::{AliveRule, Hinge, Link, MassPiece, PartPoint, Robot, Root, Shape};
use super::walker::Walker;

/// power 0.75 × power_coef 100 (spec §2).
const MAX_TORQUE: f32 = 75.0;
/// Hopper and Walker2D joints turn about −y (spec §2).
pub(super) const AXIS: [f32; 3] = [0.0, -1.0, 0.0];
/// Thigh and leg: −150°..0°; foot: ±45° (spec §2).
pub(super) const KNEE_RANGE: [f32; 2] = [degrees(-150.0), 0.0];
pub(super) const FOOT_RANGE: [f32; 2] = [degrees(-45.0), degrees(45.0)];

/// The MJCF files give hopper, walker and ant joint ranges in degrees.
pub(super) const fn degrees(d: f32) -> f32 {
    d * std::f32::consts::PI / 180.0
}

/// The torso of the hopper and the walker (spec §2, §3).
pub(super) fn torso() -> Link {
    Link {
        parent: 0,
        hinge: None,
        mass: vec![MassPiece {
            mass: 3.6652,
            com: [0.0, 0.0, 1.25],
            inertia: [0.11264, 0.11264, 0.01979],
        }],
        shapes: vec![Shape::Capsule {
            a: [0.0, 0.0, 1.45],
            b: [0.0, 0.0, 1.05],
            radius: 0.05,
        }],
    }
}

/// A thigh hanging from the torso and a leg hanging from it, for a thigh at link index
/// `thigh` (the same for the hopper and both walker legs).
pub(super) fn thigh_and_leg(thigh: usize, torques: [f32; 2]) -> [Link; 2] {
    [
        Link {
            parent: 0,
            hinge: Some(Hinge {
                anchor: [0.0, 0.0, 1.05],
                axis: AXIS,
                range: KNEE_RANGE,
                max_torque: torques[0],
            }),
            mass: vec![MassPiece {
                mass: 4.0579,
                com: [0.0, 0.0, 0.825],
                inertia: [0.14517, 0.14517, 0.02191],
            }],
            shapes: vec![Shape::Capsule {
                a: [0.0, 0.0, 1.05],
                b: [0.0, 0.0, 0.6],
                radius: 0.05,
            }],
        },
        Link {
            parent: thigh,
            hinge: Some(Hinge {
                anchor: [0.0, 0.0, 0.6],
                axis: AXIS,
                range: KNEE_RANGE,
                max_torque: torques[1],
            }),
            mass: vec![MassPiece {
                mass: 2.7814,
                com: [0.0, 0.0, 0.35],
                inertia: [0.10690, 0.10690, 0.01187],
            }],
            shapes: vec![Shape::Capsule {
                a: [0.0, 0.0, 0.6],
                b: [0.0, 0.0, 0.1],
                radius: 0.04,
            }],
        },
    ]
}

/// The parts of one thigh-leg-foot chain (links `first..first + 3`): each joint's helper at
/// its anchor, then the link's COM (spec §2, §3).
pub(super) fn leg_parts(first: usize, foot_com: [f32; 3]) -> [PartPoint; 6] {
    [
        PartPoint {
            link: first,
            point: [0.0, 0.0, 1.05],
        },
        PartPoint {
            link: first,
            point: [0.0, 0.0, 0.825],
        },
        PartPoint {
            link: first + 1,
            point: [0.0, 0.0, 0.6],
        },
        PartPoint {
            link: first + 1,
            point: [0.0, 0.0, 0.35],
        },
        PartPoint {
            link: first + 2,
            point: [0.0, 0.0, 0.1],
        },
        PartPoint {
            link: first + 2,
            point: foot_com,
        },
    ]
}

/// The three root helpers (at the root hinge, 1.25 m below the torso COM) and the torso COM.
pub(super) fn torso_parts() -> [PartPoint; 4] {
    let root_hinge = PartPoint {
        link: 0,
        point: [0.0, 0.0, 0.0],
    };
    [
        root_hinge,
        root_hinge,
        root_hinge,
        PartPoint {
            link: 0,
            point: [0.0, 0.0, 1.25],
        },
    ]
}

/// Alive while the torso COM is above 0.8 m and |pitch| < 1 rad (spec §2, §3).
pub(super) const UPRIGHT: AliveRule = AliveRule::Upright {
    min_z: 0.8,
    max_pitch: 1.0,
};

pub(super) fn robot() -> Robot {
    let [thigh, leg] = thigh_and_leg(1, [MAX_TORQUE, MAX_TORQUE]);
    let foot = Link {
        parent: 2,
        hinge: Some(Hinge {
            anchor: [0.0, 0.0, 0.1],
            axis: AXIS,
            range: FOOT_RANGE,
            max_torque: MAX_TORQUE,
        }),
        mass: vec![MassPiece {
            mass: 5.3156,
            com: [0.065, 0.0, 0.1],
            inertia: [0.03544, 0.17191, 0.17191],
        }],
        shapes: vec![Shape::Capsule {
            a: [-0.13, 0.0, 0.1],
            b: [0.26, 0.0, 0.1],
            radius: 0.06,
        }],
    };
    let mut parts = torso_parts().to_vec();
    parts.extend(leg_parts(1, [0.065, 0.0, 0.1]));
    Robot {
        name: "hopper",
        substeps: 2,
        root: Root::Planar,
        links: vec![torso(), thigh, leg, foot],
        friction: 0.8,
        contact_links: vec![3],
        parts,
        alive: UPRIGHT,
        terminates: true,
    }
}

/// HopperBulletEnv-v0 without its time limit: obs 15, act 3.
pub fn hopper() -> Walker {
    Walker::new(robot())
}
