//! What a renderer draws of a walker: its shapes posed in the world.

use rapier3d::prelude::*;

use super::Walker;
use crate::locomotion::robot::Shape;
use crate::{Primitive, Scene};

impl Scene for Walker {
    fn primitives(&self, out: &mut Vec<Primitive>) {
        for (link, body) in self.robot.links.iter().zip(&self.links) {
            let pose = *self.world.bodies[body.handle].position();
            let world =
                |p: [f32; 3]| -> [f32; 3] { (pose * (Vector::from(p) - body.origin)).into() };
            for shape in &link.shapes {
                out.push(match *shape {
                    Shape::Capsule { a, b, radius } => Primitive::Capsule {
                        a: world(a),
                        b: world(b),
                        radius,
                    },
                    Shape::Sphere { center, radius } => Primitive::Sphere {
                        center: world(center),
                        radius,
                    },
                });
            }
        }
    }

    fn focus(&self) -> [f32; 3] {
        self.torso_position()
    }
}
