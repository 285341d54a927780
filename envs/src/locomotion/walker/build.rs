//! Building the ground and the robot as one rapier multibody in its zero pose (rapier notes
//! §12). The insertion order of bodies, colliders and joints fixes rapier's handles, so the steps
//! below run in one fixed order.

use rapier3d::na::Unit;
use rapier3d::prelude::*;

use super::restoring_limit_softness;
use super::{CONTROL_DT, GROUND_FRICTION, Joint, LinkBody, World};
use crate::locomotion::robot::{Link, Robot, Root, Shape};

const ROBOT_GROUP: Group = Group::GROUP_1;
const GROUND_GROUP: Group = Group::GROUP_2;

pub(super) struct Built {
    pub(super) world: World,
    pub(super) links: Vec<LinkBody>,
    pub(super) joints: Vec<Joint>,
    pub(super) torso_joint: MultibodyJointHandle,
    pub(super) ground: ColliderHandle,
    pub(super) contact_colliders: Vec<ColliderHandle>,
}

/// Builds the ground and the robot as one multibody in its zero pose (rapier notes §12).
pub(super) fn build_world(robot: &Robot) -> Built {
    let mut world = empty_world();
    let ground = add_ground(&mut world);
    // Every body frame sits at its link's COM with the world's axes at the zero pose, so a
    // spec point p (world, zero pose) is p − origin in its link's frame.
    let mut links: Vec<LinkBody> = Vec::with_capacity(robot.links.len());
    for link in &robot.links {
        links.push(add_link(&mut world, robot, link));
    }
    if robot.root == Root::Planar {
        hold_torso_in_plane(&mut world, &links[0]);
    }
    let (joints, torso_joint) = add_hinges(&mut world, robot, &links);
    let torso_joint = torso_joint.expect("every robot has joints");
    settle_multibody(&mut world, torso_joint);
    for link in &mut links {
        link.link_id = world
            .multibody_joints
            .rigid_body_link(link.handle)
            .unwrap()
            .id;
    }
    let contact_colliders = robot
        .contact_links
        .iter()
        .map(|&i| world.bodies[links[i].handle].colliders()[0])
        .collect();
    Built {
        world,
        links,
        joints,
        torso_joint,
        ground,
        contact_colliders,
    }
}

fn empty_world() -> World {
    World {
        bodies: RigidBodySet::new(),
        colliders: ColliderSet::new(),
        impulse_joints: ImpulseJointSet::new(),
        multibody_joints: MultibodyJointSet::new(),
        islands: IslandManager::new(),
        broad_phase: BroadPhaseBvh::new(),
        narrow_phase: NarrowPhase::new(),
        ccd_solver: CCDSolver::new(),
        soft_bodies: SoftBodySet::default(),
    }
}

/// The ground: a fixed half-space z ≤ 0 that collides with the robot only.
fn add_ground(world: &mut World) -> ColliderHandle {
    let ground_body = world.bodies.insert(RigidBodyBuilder::fixed());
    world.colliders.insert_with_parent(
        ColliderBuilder::halfspace(Unit::new_unchecked(Vector::Z))
            .friction(GROUND_FRICTION)
            .friction_combine_rule(CoefficientCombineRule::Multiply)
            .restitution(0.0)
            .collision_groups(InteractionGroups::new(
                GROUND_GROUP,
                ROBOT_GROUP,
                InteractionTestMode::And,
            )),
        ground_body,
        &mut world.bodies,
    )
}

/// One link's body at its COM, with its mass pieces and its shapes (massless colliders).
fn add_link(world: &mut World, robot: &Robot, link: &Link) -> LinkBody {
    let world_mass = link
        .mass
        .iter()
        .map(|m| MassProperties::new(m.com.into(), m.mass, m.inertia.into()))
        .fold(MassProperties::default(), |acc, m| acc + m);
    let origin = if world_mass.mass() > 0.0 {
        world_mass.local_com
    } else {
        Vector::ZERO
    };
    let mass = link
        .mass
        .iter()
        .map(|m| MassProperties::new(Vector::from(m.com) - origin, m.mass, m.inertia.into()))
        .fold(MassProperties::default(), |acc, m| acc + m);
    let local = |p: [f32; 3]| Vector::from(p) - origin;
    let handle = world.bodies.insert(
        RigidBodyBuilder::dynamic()
            .translation(origin)
            .additional_mass_properties(mass)
            .can_sleep(false)
            .allow_fast_rotation(true),
    );
    for shape in &link.shapes {
        let builder = match *shape {
            Shape::Capsule { a, b, radius } => {
                ColliderBuilder::capsule_from_endpoints(local(a), local(b), radius)
            }
            Shape::Sphere { center, radius } => {
                ColliderBuilder::ball(radius).translation(local(center))
            }
        };
        world.colliders.insert_with_parent(
            builder
                .density(0.0)
                .friction(robot.friction)
                .friction_combine_rule(CoefficientCombineRule::Multiply)
                .restitution(0.0)
                .collision_groups(InteractionGroups::new(
                    ROBOT_GROUP,
                    GROUND_GROUP,
                    InteractionTestMode::And,
                )),
            handle,
            &mut world.bodies,
        );
    }
    // Rapier would only compute the mass properties in the first step; the planar root
    // anchor and the first observation need the COM now.
    world.bodies[handle].recompute_mass_properties_from_colliders(&world.colliders);
    LinkBody {
        handle,
        link_id: 0,
        mass: mass.mass(),
        inertia: mass.principal_inertia(),
        inertia_frame: mass.principal_inertia_local_frame,
        origin,
    }
}

/// The torso is the multibody's floating root, held in the x–z plane by an impulse joint
/// (x-slide, z-slide and y-hinge about the torso COM). A fixed-based multibody root joint
/// instead makes rapier's contact friction give way (docs/ENVIRONMENTS.md).
fn hold_torso_in_plane(world: &mut World, torso: &LinkBody) {
    let anchor = world.bodies.insert(RigidBodyBuilder::fixed());
    let com = world.bodies[torso.handle].center_of_mass();
    let planar = GenericJointBuilder::new(
        JointAxesMask::LIN_Y | JointAxesMask::ANG_X | JointAxesMask::ANG_Z,
    )
    .local_anchor1(com)
    .local_anchor2(com - torso.origin)
    .contacts_enabled(false);
    world
        .impulse_joints
        .insert(anchor, torso.handle, planar, true);
}

/// The actuated hinges as multibody joints, in the robot's order, and the first of them (any
/// joint names the whole multibody).
fn add_hinges(
    world: &mut World,
    robot: &Robot,
    links: &[LinkBody],
) -> (Vec<Joint>, Option<MultibodyJointHandle>) {
    let mut torso_joint = None;
    let mut joints = Vec::with_capacity(robot.num_joints());
    for (i, hinge) in robot.hinges() {
        let parent = links[robot.links[i].parent].handle;
        let child = links[i].handle;
        let revolute = RevoluteJointBuilder::new(Vector::from(hinge.axis).normalize())
            .local_anchor1(Vector::from(hinge.anchor) - links[robot.links[i].parent].origin)
            .local_anchor2(Vector::from(hinge.anchor) - links[i].origin)
            .limits(hinge.range)
            .softness(restoring_limit_softness(CONTROL_DT / robot.substeps as f32))
            .contacts_enabled(false);
        let handle = world
            .multibody_joints
            .insert(parent, child, revolute, true)
            .expect("the robot is a tree");
        let link_id = world.multibody_joints.get(handle).unwrap().1;
        torso_joint.get_or_insert(handle);
        joints.push(Joint {
            child,
            parent,
            link_id,
            axis: Vector::from(hinge.axis).normalize(),
            range: hinge.range,
            max_torque: hinge.max_torque,
            held: hinge.range,
        });
    }
    (joints, torso_joint)
}

/// Collapses a fixed root's DoFs now (rapier does it on the first step otherwise), then
/// removes rapier's default joint damping: pybullet's joints have none (rapier notes §2).
fn settle_multibody(world: &mut World, torso_joint: MultibodyJointHandle) {
    let (mb, _) = world.multibody_joints.get_mut(torso_joint).unwrap();
    mb.set_self_contacts_enabled(false);
    mb.forward_kinematics(&world.bodies, true);
    mb.damping_mut().fill(0.0);
    mb.armature_mut().fill(0.0);
    mb.update_rigid_bodies(&mut world.bodies, true);
}
