//! AntBulletEnv-v0 (spec §5): a sphere torso as a floating base and four legs of two hinges
//! each (hip about +z, ankle about a horizontal axis). pybullet welds a fixed upper-leg capsule
//! to the torso per leg; here those are colliders and mass pieces of the torso body itself,
//! which is the same rigid body.

use super::hopper::degrees;
use super::robot::{AliveRule, Hinge, Link, MassPiece, PartPoint, Robot, Root, Shape};
use super::walker::Walker;

const TORSO: [f32; 3] = [0.0, 0.0, 0.75];
const RADIUS: f32 = 0.08;
/// power 2.5 × power_coef 100 (spec §5).
const MAX_TORQUE: f32 = 250.0;
/// pybullet keeps the ankle axes at length √2, which makes the ankles respond like a unit axis
/// with half the torque (spec §6.6). We use the unit axis and halve the ankle torque;
/// docs/ENVIRONMENTS.md gives the measured effect of this choice.
pub const ANKLE_TORQUE_FACTOR: f32 = 0.5;
const HIP_RANGE: [f32; 2] = [degrees(-40.0), degrees(40.0)];
const ANKLE_UP: [f32; 2] = [degrees(30.0), degrees(100.0)];
const ANKLE_DOWN: [f32; 2] = [degrees(-100.0), degrees(-30.0)];

/// Per leg, in action order (front-left, front-right, back-left, back-right): the direction
/// signs (s_x, s_y), the ankle axis (before normalising) and the ankle range (spec §5).
const LEGS: [([f32; 2], [f32; 3], [f32; 2]); 4] = [
    ([1.0, 1.0], [-1.0, 1.0, 0.0], ANKLE_UP),
    ([-1.0, 1.0], [1.0, 1.0, 0.0], ANKLE_DOWN),
    ([-1.0, -1.0], [-1.0, 1.0, 0.0], ANKLE_DOWN),
    ([1.0, -1.0], [1.0, 1.0, 0.0], ANKLE_UP),
];

/// The point `distance` along leg direction `signs` (per axis, as in the spec's 0.2·s_x) from
/// the torso centre.
fn along(signs: [f32; 2], distance: f32) -> [f32; 3] {
    [
        TORSO[0] + distance * signs[0],
        TORSO[1] + distance * signs[1],
        TORSO[2],
    ]
}

fn normalized(v: [f32; 3]) -> [f32; 3] {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    [v[0] / n, v[1] / n, v[2] / n]
}

/// The fixed upper legs' mass pieces have this inertia (spec §5).
const UPPER_LEG_INERTIA: [f32; 3] = [0.16394, 0.16394, 0.25270];

pub(super) fn robot() -> Robot {
    let mut torso = sphere_torso();
    let mut links = Vec::new();
    let mut parts = vec![PartPoint {
        link: 0,
        point: TORSO,
    }];
    for (leg, (signs, ankle_axis, ankle_range)) in LEGS.into_iter().enumerate() {
        weld_upper_leg(&mut torso, signs);
        let aux = 1 + 2 * leg;
        links.push(hip_link(signs));
        links.push(ankle_link(aux, signs, ankle_axis, ankle_range));
        parts.extend(leg_parts(aux, signs));
    }
    links.insert(0, torso);
    Robot {
        name: "ant",
        substeps: 3,
        root: Root::Floating,
        links,
        friction: 1.5,
        contact_links: vec![2, 4, 6, 8],
        parts,
        alive: AliveRule::Height { min_z: 0.26 },
        terminates: true,
    }
}

/// The torso sphere alone (the upper legs are welded on leg by leg).
fn sphere_torso() -> Link {
    Link {
        parent: 0,
        hinge: None,
        mass: vec![MassPiece {
            mass: 65.4498,
            com: TORSO,
            inertia: [1.63625; 3],
        }],
        shapes: vec![Shape::Sphere {
            center: TORSO,
            radius: 0.25,
        }],
    }
}

/// The fixed upper leg, welded to the torso.
fn weld_upper_leg(torso: &mut Link, signs: [f32; 2]) {
    torso.mass.push(MassPiece {
        mass: 7.8316,
        com: along(signs, 0.1),
        inertia: UPPER_LEG_INERTIA,
    });
    torso.shapes.push(Shape::Capsule {
        a: along(signs, 0.0),
        b: along(signs, 0.2),
        radius: RADIUS,
    });
}

/// The leg's aux link, on the hip hinge about +z.
fn hip_link(signs: [f32; 2]) -> Link {
    Link {
        parent: 0,
        hinge: Some(Hinge {
            anchor: along(signs, 0.2),
            axis: [0.0, 0.0, 1.0],
            range: HIP_RANGE,
            max_torque: MAX_TORQUE,
        }),
        mass: vec![MassPiece {
            mass: 7.8316,
            com: along(signs, 0.3),
            inertia: UPPER_LEG_INERTIA,
        }],
        shapes: vec![Shape::Capsule {
            a: along(signs, 0.2),
            b: along(signs, 0.4),
            radius: RADIUS,
        }],
    }
}

/// The leg's foot link, on the ankle hinge below link `aux`.
fn ankle_link(aux: usize, signs: [f32; 2], ankle_axis: [f32; 3], ankle_range: [f32; 2]) -> Link {
    Link {
        parent: aux,
        hinge: Some(Hinge {
            anchor: along(signs, 0.4),
            axis: normalized(ankle_axis),
            // Excludes 0: every ankle starts past its limit (spec §5, §6.3).
            range: ankle_range,
            max_torque: MAX_TORQUE * ANKLE_TORQUE_FACTOR,
        }),
        mass: vec![MassPiece {
            mass: 13.5184,
            com: along(signs, 0.6),
            inertia: [0.52632, 0.52632, 0.92286],
        }],
        shapes: vec![Shape::Capsule {
            a: along(signs, 0.4),
            b: along(signs, 0.8),
            radius: RADIUS,
        }],
    }
}

/// <leg>_leg, hip helper, aux, ankle helper, foot (spec §5).
fn leg_parts(aux: usize, signs: [f32; 2]) -> [PartPoint; 5] {
    [
        PartPoint {
            link: 0,
            point: along(signs, 0.1),
        },
        PartPoint {
            link: aux,
            point: along(signs, 0.2),
        },
        PartPoint {
            link: aux,
            point: along(signs, 0.3),
        },
        PartPoint {
            link: aux + 1,
            point: along(signs, 0.4),
        },
        PartPoint {
            link: aux + 1,
            point: along(signs, 0.6),
        },
    ]
}

/// AntBulletEnv-v0 without its time limit: obs 28, act 8.
pub fn ant() -> Walker {
    Walker::new(robot())
}
