//! What a renderer needs to draw an environment: its bodies as simple primitives in world
//! coordinates (x forward, y left, z up, metres). Environments that can be drawn return a
//! `Scene` from [`crate::Env::scene`].

/// One drawable shape, in world coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Primitive {
    /// The segment from `a` to `b`, swept by a sphere of `radius`.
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

/// The drawable state of an environment.
pub trait Scene {
    /// Appends the primitives of the current state to `out` (the caller clears it).
    fn primitives(&self, out: &mut Vec<Primitive>);
    /// The point a follow camera tracks (the torso), in world coordinates.
    fn focus(&self) -> [f32; 3];
}
