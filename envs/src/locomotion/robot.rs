//! Static description of a locomotion robot, in the terms of ../shared/specs/locomotion.md.
//!
//! Every coordinate is a **world coordinate at the zero pose** (all joint angles 0, torso at its
//! load pose), exactly as the spec's tables give them. The simulation puts every body frame at
//! the world origin in that pose, so these numbers are also the bodies' local coordinates.

/// A collision (and drawing) shape.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Shape {
    Capsule {
        a: [f32; 3],
        b: [f32; 3],
        radius: f32,
    },
    Sphere {
        center: [f32; 3],
        radius: f32,
    },
}

impl Shape {
    /// A capsule given MJCF-style by its centre, a rotation by `angle` about +y of its local z
    /// axis, its radius and its cylinder half-length (the half-cheetah's geoms, spec §4).
    pub(crate) fn capsule_about_y(
        center: [f32; 3],
        angle: f32,
        radius: f32,
        half_length: f32,
    ) -> Self {
        let (s, c) = angle.sin_cos();
        let d = [half_length * s, 0.0, half_length * c];
        Shape::Capsule {
            a: [center[0] - d[0], center[1] - d[1], center[2] - d[2]],
            b: [center[0] + d[0], center[1] + d[1], center[2] + d[2]],
            radius,
        }
    }
}

/// A rigid piece of a link's mass: pybullet's measured mass, COM and diagonal inertia (principal
/// axes along the world axes at the zero pose, spec §1.2).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct MassPiece {
    pub mass: f32,
    pub com: [f32; 3],
    pub inertia: [f32; 3],
}

/// An actuated hinge between a link and its parent.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Hinge {
    pub anchor: [f32; 3],
    /// Unit axis; a positive angle is a right-handed rotation of the child about it.
    pub axis: [f32; 3],
    /// `[lo, hi]` in rad.
    pub range: [f32; 2],
    /// Torque at |a| = 1, N·m: power · power_coef (spec §1.4).
    pub max_torque: f32,
}

/// One body of the multibody tree.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Link {
    /// Index of the parent link; ignored for the root (link 0, the torso).
    pub parent: usize,
    /// `None` only for the root.
    pub hinge: Option<Hinge>,
    /// Pieces rigidly welded into this body (pybullet's fixed sub-links are merged here).
    pub mass: Vec<MassPiece>,
    pub shapes: Vec<Shape>,
}

/// How the torso is attached to the world.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Root {
    /// Hopper, Walker2D, HalfCheetah: free to slide in x and z and to pitch about y.
    Planar,
    /// Ant: a 6-DoF floating base.
    Floating,
}

/// When the alive bonus is +1 (spec §2–§5); otherwise it is −1.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum AliveRule {
    /// Hopper and Walker2D: torso COM z above `min_z` and |pitch| below `max_pitch`.
    Upright { min_z: f32, max_pitch: f32 },
    /// Ant: torso COM z above `min_z`.
    Height { min_z: f32 },
    /// HalfCheetah: |pitch| below `max_pitch` and none of the listed contact flags (indices
    /// into the robot's contact links, previous step's flags) set.
    PitchAndNoContact {
        max_pitch: f32,
        forbidden_contacts: &'static [usize],
    },
}

impl AliveRule {
    /// +1 or −1, from the torso COM height, the torso pitch and the (one-step-old) contact flags.
    pub(crate) fn bonus(&self, z: f32, pitch: f32, contacts: &[f32]) -> f64 {
        let alive = match *self {
            AliveRule::Upright { min_z, max_pitch } => z > min_z && pitch.abs() < max_pitch,
            AliveRule::Height { min_z } => z > min_z,
            AliveRule::PitchAndNoContact {
                max_pitch,
                forbidden_contacts,
            } => pitch.abs() < max_pitch && forbidden_contacts.iter().all(|&i| contacts[i] == 0.0),
        };
        if alive { 1.0 } else { -1.0 }
    }
}

/// A point of pybullet's "parts" list (spec §1.3, §6.1), fixed to a link.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct PartPoint {
    pub link: usize,
    pub point: [f32; 3],
}

/// Everything that distinguishes one locomotion task from another.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Robot {
    pub name: &'static str,
    pub root: Root,
    /// Rapier substeps per control step; pybullet uses 4 (spec §1.1). docs/ENVIRONMENTS.md
    /// gives the measured effect of fewer.
    pub substeps: usize,
    /// Links in pybullet's ordered-joint order: action i drives the i-th link with a hinge.
    pub links: Vec<Link>,
    /// Friction coefficient of the robot's geoms (the ground's is 0.8; they multiply, §1.1).
    pub friction: f32,
    /// Links whose floor contact is observed, in observation order.
    pub contact_links: Vec<usize>,
    /// The N robot parts averaged (with the floor) into body_x and body_y.
    pub parts: Vec<PartPoint>,
    pub alive: AliveRule,
    /// Whether alive = −1 ends the episode (all but the HalfCheetah).
    pub terminates: bool,
}

impl Robot {
    pub(crate) fn hinges(&self) -> impl Iterator<Item = (usize, &Hinge)> {
        self.links
            .iter()
            .enumerate()
            .filter_map(|(i, link)| link.hinge.as_ref().map(|h| (i, h)))
    }

    pub(crate) fn num_joints(&self) -> usize {
        self.hinges().count()
    }

    /// 8 + 2J + F (spec §1.6).
    pub(crate) fn obs_dim(&self) -> usize {
        8 + 2 * self.num_joints() + self.contact_links.len()
    }
}
