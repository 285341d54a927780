//! The simulation and MDP shared by the four locomotion tasks: pybullet's `WalkerBaseBulletEnv`
//! (../shared/specs/locomotion.md §1) on a rapier3d multibody
//! (../shared/specs/rapier_notes.md).
//!
//! The world is built once. A reset restores a snapshot of the freshly built world into the same
//! containers (no rebuild) and then applies the joint noise, so the same seed and actions give
//! bit-identical trajectories. Stepping reuses every buffer of the environment.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::glamx::EulerRot;
use rapier3d::prelude::*;

use super::reward::{self, RewardTerms};
use super::robot::{Robot, Root};
use crate::{BoxSpace, Env, EnvSpec, Scene, StepOutcome};

mod build;
mod scene;

use build::{Built, build_world};

/// Gravity, m/s² along −z (spec §1.1).
pub const GRAVITY: f32 = 9.8;
/// Control step (spec §1.1). Rapier integrates it as the substeps of one `step` (rapier notes
/// §6, §8 lever 1), with the torque held over all of them (spec §1.4); `Robot::substeps` says
/// how many.
pub const CONTROL_DT: f32 = 0.0165;
/// Friction of the ground plane; the robot's coefficient multiplies it (spec §1.1, §6.7).
pub const GROUND_FRICTION: f32 = 0.8;
/// Bullet's default per-link drag: force = −m·v·(c + c·|v|), torque likewise (spec §1.1).
pub const LINK_DRAG: f32 = 0.04;
/// Observations are clipped to ±5 (spec §1.6 item 7).
pub const OBS_CLIP: f32 = 5.0;
/// A link counts as touching the floor when its lowest point, at the end of the step, is at most
/// this high above it (spec §1.7 item 6). PyBullet's flag is a contact point in the manifold of
/// its last substep; against the end-of-step height it is set for 99.7% of links at 0-1 mm, 47.6%
/// at 6-7 mm and 5% at 9-10 mm (HalfCheetah, random actions: docs/ENVIRONMENTS.md). Rapier's
/// manifold is a whole control step old, so the flag is taken from the geometry instead.
pub const CONTACT_HEIGHT: f32 = 0.0065;
/// Reset noise on every actuated joint: U(−0.1, 0.1) rad, zero velocity (spec §1.5).
pub const RESET_NOISE: f32 = 0.1;
/// Joint-limit violations shallower than this are pushed back into the range; deeper ones are
/// held where they are, no deeper (pybullet's split-impulse threshold, spec §6.3).
pub const LIMIT_RESTORE_DEPTH: f32 = 0.04;
/// pybullet's error reduction per 0.0165/4 s sub-step for shallow limit violations (spec §6.3).
pub const LIMIT_RESTORE_ERP: f32 = 0.2;
const PYBULLET_SUBSTEP: f32 = CONTROL_DT / 4.0;
/// Rapier's solver iterations per substep. Each pass solves the joints before the contacts, so
/// with one the contacts leave a loaded joint 0.04 rad or more past its limit, where pybullet
/// holds it within 0.002 rad (results/halfcheetah-300k/gate); with two it stays at the limit
/// there, and no joint gives more than 0.1 rad in `deep_violations_are_held_under_load`, at
/// 3-15 % fewer env steps/s (docs/ENVIRONMENTS.md).
pub const PGS_ITERATIONS: usize = 2;
/// How far apart a link and the floor get a (speculative) contact, m. Rapier finds contacts once
/// per control step, before its substeps, so this must cover a control step's travel: at
/// rapier's default of 0.02 m a link falling faster than 1.2 m/s reaches the floor unseen and
/// sinks up to 5 cm into it before the contact pushes it out (0.3 % of random steps more than
/// 2 cm deep, hopper and cheetah). 0.1 m covers 6 m/s; PyBullet, which detects every 4.1 ms
/// substep, lets no link sink more than 8 mm.
pub const PREDICTION_DISTANCE: f32 = 0.1;

/// Every container rapier steps, cloned as a whole to reset (rapier notes §7).
#[derive(Clone)]
struct World {
    bodies: RigidBodySet,
    colliders: ColliderSet,
    impulse_joints: ImpulseJointSet,
    multibody_joints: MultibodyJointSet,
    islands: IslandManager,
    broad_phase: BroadPhaseBvh,
    narrow_phase: NarrowPhase,
    ccd_solver: CCDSolver,
    soft_bodies: SoftBodySet,
}

/// A robot link as simulated: its body and what the drag needs.
struct LinkBody {
    handle: RigidBodyHandle,
    /// Link index inside the multibody.
    link_id: usize,
    mass: f32,
    /// Principal inertia and the rotation of its principal frame relative to the body.
    inertia: Vector,
    inertia_frame: Rotation,
    /// World position of the body frame's origin at the zero pose (the link's COM).
    origin: Vector,
}

/// An actuated hinge as simulated.
struct Joint {
    child: RigidBodyHandle,
    parent: RigidBodyHandle,
    /// Link index inside the multibody.
    link_id: usize,
    /// The hinge axis in the parent body's frame (= its world direction at the zero pose).
    axis: Vector,
    range: [f32; 2],
    max_torque: f32,
    /// The limits its constraint holds now: `range`, with an end moved out to a deep violation
    /// that is held (spec §6.3; see `held_limits`).
    held: [f32; 2],
}

/// One of the four locomotion environments (no time limit; the registry wraps it).
pub struct Walker {
    spec: EnvSpec,
    robot: Robot,
    pipeline: PhysicsPipeline,
    params: IntegrationParameters,
    world: World,
    /// The world as built, restored at every reset.
    initial_world: World,
    links: Vec<LinkBody>,
    joints: Vec<Joint>,
    /// The joint attaching the torso: any joint names the whole multibody.
    torso_joint: MultibodyJointHandle,
    ground: ColliderHandle,
    /// One collider per contact link, in observation order.
    contact_colliders: Vec<ColliderHandle>,
    /// Contact flags of the end of the previous step: what the observation shows (spec §6.2).
    feet_contact: Vec<f32>,
    /// Scaled joint positions p_i and speeds s_i = 0.1·q̇_i of the current state.
    joint_positions: Vec<f32>,
    joint_speeds: Vec<f32>,
    initial_z: f32,
    potential: f64,
    last_terms: RewardTerms,
    rng: ChaCha8Rng,
}

/// One contact point between a contact link and the floor (`Walker::contact_points`).
#[derive(Clone, Copy, Debug)]
pub struct ContactPoint {
    /// The link's index in the observation's contact block.
    pub link: usize,
    /// World position on the link, m.
    pub point: [f32; 3],
    /// Signed distance to the floor as rapier's narrow phase last computed it (before the
    /// step), m.
    pub distance: f32,
    /// The last substep's normal and friction impulses over its length, N.
    pub normal_force: f32,
    pub friction_force: f32,
}

/// The torso state that the observation and the reward are computed from.
struct TorsoState {
    z: f32,
    roll: f32,
    pitch: f32,
    yaw: f32,
    body_xy: [f64; 2],
}

impl Walker {
    pub(crate) fn new(robot: Robot) -> Self {
        let act_dim = robot.num_joints();
        let spec = EnvSpec {
            name: robot.name,
            // pybullet declares (−inf, inf) but clips to ±5; we declare the bounds that hold.
            observation_space: BoxSpace::symmetric(robot.obs_dim(), OBS_CLIP),
            action_space: BoxSpace::symmetric(act_dim, 1.0),
            max_episode_steps: super::MAX_EPISODE_STEPS,
        };
        let params = IntegrationParameters {
            dt: CONTROL_DT,
            num_solver_iterations: robot.substeps,
            num_internal_pgs_iterations: PGS_ITERATIONS,
            normalized_prediction_distance: PREDICTION_DISTANCE,
            ..IntegrationParameters::default()
        };

        let Built {
            world,
            links,
            joints,
            torso_joint,
            ground,
            contact_colliders,
        } = build_world(&robot);
        let mut walker = Self {
            spec,
            pipeline: PhysicsPipeline::new(),
            params,
            initial_world: world.clone(),
            world,
            links,
            joints,
            torso_joint,
            ground,
            contact_colliders,
            feet_contact: vec![0.0; robot.contact_links.len()],
            joint_positions: vec![0.0; act_dim],
            joint_speeds: vec![0.0; act_dim],
            initial_z: 0.0,
            potential: 0.0,
            last_terms: RewardTerms::default(),
            rng: ChaCha8Rng::seed_from_u64(0),
            robot,
        };
        let mut obs = vec![0.0; walker.spec.obs_dim()];
        walker.reset(Some(0), &mut obs);
        walker
    }

    /// The terms of the last step's reward.
    pub fn reward_terms(&self) -> RewardTerms {
        self.last_terms
    }

    /// Torso COM in world coordinates.
    pub fn torso_position(&self) -> [f32; 3] {
        self.world.bodies[self.links[0].handle]
            .center_of_mass()
            .into()
    }

    /// The whole robot's centre of mass in world coordinates.
    pub fn center_of_mass(&self) -> [f32; 3] {
        let (weighted, mass) = self.links.iter().fold((Vector::ZERO, 0.0), |(sum, m), l| {
            let body = &self.world.bodies[l.handle];
            (sum + body.center_of_mass() * l.mass, m + l.mass)
        });
        (weighted / mass).into()
    }

    /// World linear velocity of the torso COM.
    pub fn torso_velocity(&self) -> [f32; 3] {
        let (mb, _) = self.multibody();
        link_velocity(mb, self.links[0].link_id).0.into()
    }

    /// Joint angles q_i in rad, in action order.
    pub fn joint_angles(&self) -> Vec<f32> {
        let (mb, _) = self.multibody();
        self.joints
            .iter()
            .map(|j| hinge_angle(mb, j.link_id))
            .collect()
    }

    /// Puts the joints at `angles` (rad, action order) at rest, as PyBullet's
    /// `resetJointState` does, keeping the torso's pose, and rewrites `obs`; the reward's
    /// potential restarts from the new pose. For golden tests against PyBullet and open-loop
    /// replays from a constructed state.
    pub fn set_joint_angles(&mut self, angles: &[f32], obs: &mut [f32]) {
        assert_eq!(angles.len(), self.joints.len(), "one angle per joint");
        let (mb, _) = self
            .world
            .multibody_joints
            .get_mut(self.torso_joint)
            .expect("the torso is in the multibody");
        for (joint, &angle) in self.joints.iter().zip(angles) {
            let now = hinge_angle(mb, joint.link_id);
            mb.link_mut(joint.link_id)
                .unwrap()
                .joint
                .apply_displacement(&[angle - now]);
        }
        mb.generalized_velocity_mut().fill(0.0);
        mb.forward_kinematics(&self.world.bodies, false);
        mb.update_rigid_bodies(&mut self.world.bodies, true);
        // The joints are placed anew: each is held by the depth of its new violation.
        self.update_held_limits(true);
        self.read_joints();
        let state = self.torso_state();
        self.potential = reward::potential(state.body_xy, f64::from(CONTROL_DT));
        self.write_observation(&state, obs);
    }

    /// Height of the robot's lowest point above the floor (negative: sunk into it), from the
    /// colliders' current poses.
    pub fn lowest_point_z(&self) -> f32 {
        self.links
            .iter()
            .flat_map(|l| self.world.bodies[l.handle].colliders())
            .map(|&c| height_above_floor(&self.world.colliders[c]))
            .fold(f32::INFINITY, f32::min)
    }

    /// Rapier substeps per control step.
    pub fn substeps(&self) -> usize {
        self.robot.substeps
    }

    /// Joint ranges `[lo, hi]` in rad, in action order.
    pub fn joint_ranges(&self) -> Vec<[f32; 2]> {
        self.joints.iter().map(|j| j.range).collect()
    }

    /// The contact flags the next observation will show (those of the last step).
    pub fn contacts(&self) -> &[f32] {
        &self.feet_contact
    }

    /// The height above the floor of each contact link's lowest point (negative: sunk into it),
    /// in observation order, from the colliders' current poses.
    pub fn contact_link_heights(&self) -> Vec<f32> {
        self.contact_colliders
            .iter()
            .map(|&c| height_above_floor(&self.world.colliders[c]))
            .collect()
    }

    /// Every contact point between a contact link and the floor after the last step, for
    /// diagnostics.
    pub fn contact_points(&self) -> Vec<ContactPoint> {
        let substep_dt = CONTROL_DT / self.robot.substeps as f32;
        let mut out = Vec::new();
        for (index, &collider) in self.contact_colliders.iter().enumerate() {
            let Some(pair) = self.world.narrow_phase.contact_pair(collider, self.ground) else {
                continue;
            };
            let pose = self.world.colliders[collider].position();
            let flip = pair.collider1 != collider;
            for m in pair.manifolds() {
                for p in &m.points {
                    let local = if flip { p.local_p2 } else { p.local_p1 };
                    let w = pose * local;
                    let t = p.data.tangent_impulse;
                    out.push(ContactPoint {
                        link: index,
                        point: [w.x, w.y, w.z],
                        distance: p.dist,
                        normal_force: p.data.impulse / substep_dt,
                        friction_force: t.norm() / substep_dt,
                    });
                }
            }
        }
        out
    }

    /// Total simulated robot mass, kg.
    pub fn total_mass(&self) -> f32 {
        self.links
            .iter()
            .map(|l| self.world.bodies[l.handle].mass())
            .sum()
    }

    /// Moves the torso by `offset` (world; the planar robots ignore its y) and tilts it by
    /// `pitch` rad about +y through its COM, keeping the joint angles; the next step's reward
    /// and termination see the new pose. For tests on constructed states.
    pub fn displace_torso(&mut self, offset: [f32; 3], pitch: f32) {
        let mut offset = Vector::from(offset);
        if self.robot.root == Root::Planar {
            offset.y = 0.0;
        }
        let torso = self.links[0].handle;
        let com = self.world.bodies[torso].center_of_mass();
        let pose = *self.world.bodies[torso].position();
        let tilt = Rotation::from_axis_angle(Vector::Y, pitch);
        // Rotate about the COM, then translate.
        let new_pose = Pose::from_translation(com + offset)
            * Pose::from_rotation(tilt)
            * Pose::from_translation(-com)
            * pose;
        let World {
            bodies,
            multibody_joints,
            ..
        } = &mut self.world;
        let (mb, _) = multibody_joints
            .get_mut(self.torso_joint)
            .expect("the torso is in the multibody");
        // The torso is the multibody's floating root for every robot.
        bodies[torso].set_position(new_pose, false);
        mb.forward_kinematics(bodies, true);
        mb.update_rigid_bodies(bodies, true);
    }

    fn multibody(&self) -> (&Multibody, usize) {
        self.world
            .multibody_joints
            .get(self.torso_joint)
            .expect("the torso is in the multibody")
    }

    /// Drag on every link, then the joint torques as equal and opposite body torques
    /// (rapier notes §3 A). User forces persist in rapier, so they are rewritten every step.
    fn apply_forces(&mut self, action: &[f32]) {
        let World {
            bodies,
            multibody_joints,
            ..
        } = &mut self.world;
        let (mb, _) = multibody_joints
            .get(self.torso_joint)
            .expect("the torso is in the multibody");
        for link in &self.links {
            let body = &mut bodies[link.handle];
            body.reset_forces(false);
            body.reset_torques(false);
            let (v, w) = link_velocity(mb, link.link_id);
            let frame = *body.rotation() * link.inertia_frame;
            let inertia_w = frame * (link.inertia * (frame.inverse() * w));
            body.add_force(-link.mass * v * (LINK_DRAG + LINK_DRAG * v.length()), false);
            body.add_torque(-inertia_w * (LINK_DRAG + LINK_DRAG * w.length()), false);
        }
        for (joint, &a) in self.joints.iter().zip(action) {
            let torque = joint.max_torque * a.clamp(-1.0, 1.0);
            let axis = *bodies[joint.parent].rotation() * joint.axis;
            bodies[joint.child].add_torque(axis * torque, false);
            bodies[joint.parent].add_torque(-axis * torque, false);
        }
    }

    /// Moves each joint's held limits to follow its angle at the start of the step (spec §6.3
    /// option (b)). `placed`: the joints were just put where they are (a reset), so no earlier
    /// hold applies.
    fn update_held_limits(&mut self, placed: bool) {
        let (mb, _) = self
            .world
            .multibody_joints
            .get_mut(self.torso_joint)
            .expect("the torso is in the multibody");
        for joint in &mut self.joints {
            let before = if placed { joint.range } else { joint.held };
            let held = held_limits(joint.range, before, hinge_angle(mb, joint.link_id));
            if held != joint.held {
                joint.held = held;
                let data = &mut mb.link_mut(joint.link_id).unwrap().joint.data;
                data.set_limits(JointAxis::AngX, held);
            }
        }
    }

    /// Reads p_i and s_i into the joint buffers (spec §1.6 item 1).
    fn read_joints(&mut self) {
        let (mb, _) = self
            .world
            .multibody_joints
            .get(self.torso_joint)
            .expect("the torso is in the multibody");
        let velocities = mb.generalized_velocity();
        for (i, joint) in self.joints.iter().enumerate() {
            let q = hinge_angle(mb, joint.link_id);
            let [lo, hi] = joint.range;
            self.joint_positions[i] = 2.0 * (q - 0.5 * (lo + hi)) / (hi - lo);
            let link = mb.link(joint.link_id).unwrap();
            self.joint_speeds[i] = 0.1 * velocities[link.assembly_id()];
        }
    }

    fn torso_state(&self) -> TorsoState {
        let bodies = &self.world.bodies;
        let torso = &bodies[self.links[0].handle];
        // pybullet's getEulerFromQuaternion: R = Rz(yaw)·Ry(pitch)·Rx(roll) (spec §1.6 item 3).
        let (yaw, pitch, roll) = torso.rotation().to_euler(EulerRot::ZYX);
        // body_x, body_y: the mean over the N parts and the floor at the origin (spec §6.1).
        let mut sum = [0.0f64; 2];
        for part in &self.robot.parts {
            let link = &self.links[part.link];
            let p = *bodies[link.handle].position() * (Vector::from(part.point) - link.origin);
            sum[0] += f64::from(p.x);
            sum[1] += f64::from(p.y);
        }
        let n = (self.robot.parts.len() + 1) as f64;
        TorsoState {
            z: torso.center_of_mass().z,
            roll,
            pitch,
            yaw,
            body_xy: [sum[0] / n, sum[1] / n],
        }
    }

    /// Writes the observation of the current state (spec §1.6) from the joint buffers and the
    /// one-step-old contact flags.
    fn write_observation(&self, torso_state: &TorsoState, obs: &mut [f32]) {
        let yaw = torso_state.yaw;
        let [bx, by] = torso_state.body_xy;
        let target_angle = (reward::WALK_TARGET[1] - by).atan2(reward::WALK_TARGET[0] - bx) as f32;
        let angle_to_target = target_angle - yaw;
        let v = Vector::from(self.torso_velocity());
        let (sin_yaw, cos_yaw) = yaw.sin_cos();
        let forward = cos_yaw * v.x + sin_yaw * v.y;
        let lateral = -sin_yaw * v.x + cos_yaw * v.y;
        let more = [
            torso_state.z - self.initial_z,
            angle_to_target.sin(),
            angle_to_target.cos(),
            0.3 * forward,
            0.3 * lateral,
            0.3 * v.z,
            torso_state.roll,
            torso_state.pitch,
        ];
        obs[..8].copy_from_slice(&more);
        for (i, (p, s)) in self
            .joint_positions
            .iter()
            .zip(&self.joint_speeds)
            .enumerate()
        {
            obs[8 + 2 * i] = *p;
            obs[9 + 2 * i] = *s;
        }
        let contacts_at = 8 + 2 * self.joints.len();
        obs[contacts_at..].copy_from_slice(&self.feet_contact);
        for x in obs.iter_mut() {
            *x = x.clamp(-OBS_CLIP, OBS_CLIP);
        }
    }

    /// Refreshes the contact flags from the links' end-of-step poses (`CONTACT_HEIGHT`).
    fn update_contacts(&mut self) {
        for (flag, &collider) in self.feet_contact.iter_mut().zip(&self.contact_colliders) {
            let lowest = height_above_floor(&self.world.colliders[collider]);
            *flag = if lowest <= CONTACT_HEIGHT { 1.0 } else { 0.0 };
        }
    }
}

/// The height of a collider's lowest point above the floor (z = 0; negative: sunk into it): the
/// bottom of its bounding box, exact for the capsules and spheres the robots are made of.
fn height_above_floor(collider: &Collider) -> f32 {
    collider.compute_aabb().mins.z
}

/// The limits that hold a joint at angle `q`, given its `range` and the limits `held` before.
///
/// Less than `LIMIT_RESTORE_DEPTH` past an end (or within the range), the range itself: the
/// violation is pushed back. Deeper past an end, that end moves out to the joint and from then
/// on follows it back toward the range, never deeper: the joint may return but not sink. Every
/// limit pushes a violation back at pybullet's rate, so what the joint drifts past a held end
/// within a step (rapier solves contacts after joints, and they leave some under load) is undone
/// instead of accumulated, which a limit without push-back would do.
fn held_limits(range: [f32; 2], held: [f32; 2], q: f32) -> [f32; 2] {
    let [lo, hi] = range;
    let mut next = range;
    if q < lo - LIMIT_RESTORE_DEPTH {
        next[0] = if held[0] < lo { held[0].max(q) } else { q };
    }
    if q > hi + LIMIT_RESTORE_DEPTH {
        next[1] = if held[1] > hi { held[1].min(q) } else { q };
    }
    next
}

/// A limit softness that pushes a shallow violation back at pybullet's rate (ERP 0.2 per
/// pybullet sub-step, so a proportionally larger ERP per longer rapier substep). Rapier's
/// ERP = dt·ω/(dt·ω + 2ζ); a large ζ keeps its compliance (CFM) small.
fn restoring_limit_softness(substep_dt: f32) -> SpringCoefficients<f32> {
    let damping_ratio = 10.0;
    let erp = (LIMIT_RESTORE_ERP * substep_dt / PYBULLET_SUBSTEP).min(0.9);
    let dt_omega = 2.0 * damping_ratio * erp / (1.0 - erp);
    SpringCoefficients {
        natural_frequency: dt_omega / substep_dt / std::f32::consts::TAU,
        damping_ratio,
    }
}

/// Linear (COM) and angular velocity of a multibody link, from the generalized velocity: rapier
/// leaves the link bodies' own velocities one substep behind.
fn link_velocity(mb: &Multibody, link_id: usize) -> (Vector, Vector) {
    let v = mb.body_jacobian(link_id) * mb.generalized_velocity();
    (Vector::new(v[0], v[1], v[2]), Vector::new(v[3], v[4], v[5]))
}

/// The angle of a revolute link's joint (its free DoF is the joint frame's angular x).
fn hinge_angle(mb: &Multibody, link_id: usize) -> f32 {
    mb.link(link_id).unwrap().joint().coords()[3]
}

impl Env for Walker {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]) {
        if let Some(seed) = seed {
            self.rng = ChaCha8Rng::seed_from_u64(seed);
        }
        self.world.clone_from(&self.initial_world);
        let (mb, _) = self
            .world
            .multibody_joints
            .get_mut(self.torso_joint)
            .expect("the torso is in the multibody");
        for joint in &mut self.joints {
            // Drawn in ordered-joint order, ignoring the limits (spec §1.5).
            let angle = self.rng.random_range(-RESET_NOISE..RESET_NOISE);
            let link = mb.link_mut(joint.link_id).unwrap();
            link.joint.apply_displacement(&[angle]);
            // The restored world has every joint's built limits: its range.
            joint.held = joint.range;
        }
        mb.forward_kinematics(&self.world.bodies, false);
        mb.update_rigid_bodies(&mut self.world.bodies, true);
        self.update_held_limits(true);

        self.feet_contact.fill(0.0);
        self.read_joints();
        let state = self.torso_state();
        self.initial_z = state.z;
        self.potential = reward::potential(state.body_xy, f64::from(CONTROL_DT));
        self.last_terms = RewardTerms::default();
        self.write_observation(&state, obs);
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> StepOutcome {
        assert_eq!(action.len(), self.joints.len(), "action length");
        self.apply_forces(action);
        self.update_held_limits(false);
        let world = &mut self.world;
        self.pipeline.step(
            Vector::new(0.0, 0.0, -GRAVITY),
            &self.params,
            &mut world.islands,
            &mut world.broad_phase,
            &mut world.narrow_phase,
            &mut world.bodies,
            &mut world.colliders,
            &mut world.impulse_joints,
            &mut world.multibody_joints,
            &mut world.soft_bodies,
            &mut world.ccd_solver,
            &(),
            &(),
        );
        // Rapier disables bodies whose state went non-finite (rapier notes §6).
        let diverged = !self.pipeline.quarantine().is_empty();

        self.read_joints();
        let state = self.torso_state();
        self.write_observation(&state, obs);
        let alive = self
            .robot
            .alive
            .bonus(state.z, state.pitch, &self.feet_contact);
        let finite = obs.iter().all(|x| x.is_finite());
        let terminated = (self.robot.terminates && alive < 0.0) || diverged || !finite;

        let potential = reward::potential(state.body_xy, f64::from(CONTROL_DT));
        let progress = potential - self.potential;
        self.potential = potential;
        self.update_contacts();
        self.last_terms = RewardTerms {
            alive,
            progress,
            electricity: reward::electricity_cost(action, &self.joint_speeds),
            joints_at_limit: reward::joints_at_limit_cost(&self.joint_positions),
        };
        StepOutcome {
            reward: self.last_terms.total(),
            terminated,
            truncated: false,
        }
    }

    fn scene(&self) -> Option<&dyn Scene> {
        Some(self)
    }
}
