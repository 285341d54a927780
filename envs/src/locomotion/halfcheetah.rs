//! HalfCheetahBulletEnv-v0 (spec §4): a torso with a head, a back and a front leg of three
//! links each in the x-z plane, 6 hinges about +y. Every link's COM sits at its joint.

use super::robot::{AliveRule, Hinge, Link, MassPiece, PartPoint, Robot, Root, Shape};
use super::walker::Walker;

const AXIS: [f32; 3] = [0.0, 1.0, 0.0];
const RADIUS: f32 = 0.046;
/// Torso origin (spec §4: load pose z = 0.7).
const TORSO: [f32; 3] = [0.0, 0.0, 0.7];

/// One leg link of the spec §4 table, with its body origin already in world coordinates.
struct LegLink {
    parent: usize,
    /// Body origin = joint anchor = COM.
    origin: [f32; 3],
    range: [f32; 2],
    /// power 0.90 × power_coef (spec §4).
    max_torque: f32,
    /// Geom centre relative to the body origin, rotation about +y, cylinder half-length.
    geom: ([f32; 3], f32, f32),
    mass: f32,
    inertia: [f32; 3],
}

fn add(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// The six leg links in pybullet's joint order: bthigh, bshin, bfoot, fthigh, fshin, ffoot.
fn leg_links() -> [LegLink; 6] {
    let bthigh = add(TORSO, [-0.5, 0.0, 0.0]);
    let bshin = add(bthigh, [0.16, 0.0, -0.25]);
    let bfoot = add(bshin, [-0.28, 0.0, -0.14]);
    let fthigh = add(TORSO, [0.5, 0.0, 0.0]);
    let fshin = add(fthigh, [-0.14, 0.0, -0.24]);
    let ffoot = add(fshin, [0.13, 0.0, -0.18]);
    [
        LegLink {
            parent: 0,
            origin: bthigh,
            range: [-0.52, 1.05],
            max_torque: 108.0,
            geom: ([0.1, 0.0, -0.13], -3.8, 0.145),
            mass: 2.3355,
            inertia: [0.02665, 0.04329, 0.01993],
        },
        LegLink {
            parent: 1,
            origin: bshin,
            range: [-0.785, 0.785],
            max_torque: 81.0,
            geom: ([-0.14, 0.0, -0.07], -2.03, 0.15),
            mass: 2.4020,
            inertia: [0.01483, 0.04393, 0.03248],
        },
        LegLink {
            parent: 2,
            origin: bfoot,
            range: [-0.4, 0.785],
            max_torque: 54.0,
            geom: ([0.03, 0.0, -0.097], -0.27, 0.094),
            mass: 10.0,
            inertia: [0.07928, 0.09446, 0.02929],
        },
        LegLink {
            parent: 0,
            origin: fthigh,
            range: [-1.5, 0.8],
            max_torque: 126.0,
            geom: ([-0.07, 0.0, -0.12], 0.52, 0.133),
            mass: 2.1760,
            inertia: [0.02457, 0.03508, 0.01358],
        },
        LegLink {
            parent: 4,
            origin: fshin,
            range: [-1.2, 1.1],
            max_torque: 54.0,
            geom: ([0.065, 0.0, -0.09], -0.6, 0.106),
            mass: 1.8170,
            inertia: [0.01517, 0.02317, 0.01056],
        },
        LegLink {
            parent: 5,
            origin: ffoot,
            // Excludes 0: the foot always starts past its upper limit (spec §4, §6.3).
            range: [-3.1, -0.3],
            max_torque: 27.0,
            geom: ([0.045, 0.0, -0.07], -0.6, 0.07),
            mass: 10.0,
            inertia: [0.05643, 0.08506, 0.04274],
        },
    ]
}

pub(super) fn robot() -> Robot {
    let torso = Link {
        parent: 0,
        hinge: None,
        mass: vec![MassPiece {
            mass: 9.4573,
            com: TORSO,
            inertia: [0.11851, 1.56463, 1.49276],
        }],
        shapes: vec![
            Shape::Capsule {
                a: add(TORSO, [-0.5, 0.0, 0.0]),
                b: add(TORSO, [0.5, 0.0, 0.0]),
                radius: RADIUS,
            },
            Shape::capsule_about_y(add(TORSO, [0.6, 0.0, 0.1]), 0.87, RADIUS, 0.15),
        ],
    };
    // The three root helpers and the torso all sit at the torso origin (spec §4).
    let mut parts = vec![
        PartPoint {
            link: 0,
            point: TORSO
        };
        4
    ];
    let mut links = vec![torso];
    for (i, leg) in leg_links().into_iter().enumerate() {
        let (offset, angle, half_length) = leg.geom;
        links.push(Link {
            parent: leg.parent,
            hinge: Some(Hinge {
                anchor: leg.origin,
                axis: AXIS,
                range: leg.range,
                max_torque: leg.max_torque,
            }),
            mass: vec![MassPiece {
                mass: leg.mass,
                com: leg.origin,
                inertia: leg.inertia,
            }],
            shapes: vec![Shape::capsule_about_y(
                add(leg.origin, offset),
                angle,
                RADIUS,
                half_length,
            )],
        });
        // The joint helper and the link, both at the joint.
        parts.extend(
            [PartPoint {
                link: i + 1,
                point: leg.origin,
            }; 2],
        );
    }
    Robot {
        name: "halfcheetah",
        substeps: 2,
        root: Root::Planar,
        links,
        friction: 0.8,
        // [ffoot, fshin, fthigh, bfoot, bshin, bthigh] (spec §4).
        contact_links: vec![6, 5, 4, 3, 2, 1],
        parts,
        alive: AliveRule::PitchAndNoContact {
            max_pitch: 1.0,
            // fshin, fthigh, bshin, bthigh.
            forbidden_contacts: &[1, 2, 4, 5],
        },
        terminates: false,
    }
}

/// HalfCheetahBulletEnv-v0 without its time limit: obs 26, act 6.
pub fn halfcheetah() -> Walker {
    Walker::new(robot())
}
