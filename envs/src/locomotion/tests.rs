//! Tests of the locomotion environments against ../shared/specs/locomotion.md. The long random
//! rollouts live in envs/tests/random_rollouts.rs.

use rapier3d::math::{Rotation, Vector};

use super::robot::{AliveRule, Robot, Shape};
use super::walker::GRAVITY;
use super::{CONTROL_DT, Walker, ant, halfcheetah, hopper, walker2d};
use crate::{Env, Primitive, Scene, make};

type Build = fn() -> Walker;

/// (constructor, obs dim, act dim, contact flags, robot parts N, total mass kg) from spec §2–§5.
const ENVS: [(&str, Build, usize, usize, usize, usize, f32); 4] = [
    ("hopper", hopper, 15, 3, 1, 10, 15.82),
    ("walker2d", walker2d, 22, 6, 2, 16, 23.677),
    ("halfcheetah", halfcheetah, 26, 6, 6, 16, 38.19),
    ("ant", ant, 28, 8, 4, 21, 182.18),
];

fn reset(env: &mut Walker, seed: u64) -> Vec<f32> {
    let mut obs = vec![0.0; env.spec().obs_dim()];
    env.reset(Some(seed), &mut obs);
    obs
}

/// The observation's scaled joint position: ±1 at the limits (spec §1.6 item 1).
fn scaled(q: f32, range: [f32; 2]) -> f32 {
    2.0 * (q - 0.5 * (range[0] + range[1])) / (range[1] - range[0])
}

#[test]
fn dimensions_bounds_and_time_limits() {
    for (name, build, obs_dim, act_dim, contacts, _, _) in ENVS {
        let env = build();
        assert_eq!(env.spec().obs_dim(), obs_dim, "{name}");
        assert_eq!(env.spec().act_dim(), act_dim, "{name}");
        assert_eq!(env.contacts().len(), contacts, "{name}");
        assert!(env.spec().action_space.low.iter().all(|&l| l == -1.0));
        assert!(env.spec().action_space.high.iter().all(|&h| h == 1.0));
        assert!(env.spec().observation_space.high.iter().all(|&h| h == 5.0));
        let registered = make(name).unwrap();
        assert_eq!(registered.spec(), env.spec());
        assert_eq!(registered.spec().max_episode_steps, 1000);
    }
    for alias in [
        "HopperBulletEnv-v0",
        "Walker2DBulletEnv-v0",
        "HalfCheetahBulletEnv-v0",
        "AntBulletEnv-v0",
    ] {
        assert!(make(alias).is_ok(), "{alias}");
    }
}

#[test]
fn masses_match_pybullet() {
    for (name, build, _, _, _, _, mass) in ENVS {
        let total = build().total_mass();
        assert!(
            (total - mass).abs() < 0.05,
            "{name}: {total} kg, pybullet {mass}"
        );
    }
}

#[test]
fn initial_observation_has_the_spec_layout() {
    for (name, build, _, act_dim, _, _, _) in ENVS {
        let mut env = build();
        let obs = reset(&mut env, 3);
        // At rest, level, facing the target: [0, sin 0, cos 0, 0, 0, 0, roll 0, pitch 0]
        // (the ant's hip noise moves body_y by micrometres).
        let expected = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        for (o, e) in obs[..8].iter().zip(expected) {
            assert!((o - e).abs() < 1e-4, "{name}: {obs:?}");
        }
        let angles = env.joint_angles();
        let ranges = env.joint_ranges();
        for i in 0..act_dim {
            assert!(angles[i].abs() <= 0.1, "{name}: reset noise U(-0.1, 0.1)");
            assert!(
                (obs[8 + 2 * i] - scaled(angles[i], ranges[i])).abs() < 1e-5,
                "{name} p_{i}"
            );
            assert_eq!(obs[9 + 2 * i], 0.0, "{name}: zero initial joint speed");
        }
        assert!(
            obs[8 + 2 * act_dim..].iter().all(|&c| c == 0.0),
            "{name}: no contact yet"
        );
    }
}

#[test]
fn out_of_range_starts_follow_the_spec() {
    // Hopper thigh/leg have upper limit 0, so a positive draw starts past it (p > 1); the
    // cheetah's ffoot and all ant ankles always start outside their ranges (spec §4, §5).
    let mut cheetah = halfcheetah();
    let mut ant = ant();
    for seed in 0..20 {
        let obs = reset(&mut cheetah, seed);
        assert!(
            (1.14..=1.29).contains(&obs[8 + 2 * 5]),
            "ffoot p = {}",
            obs[18]
        );
        let obs = reset(&mut ant, seed);
        for ankle in [1, 3, 5, 7] {
            let p = obs[8 + 2 * ankle].abs();
            assert!((1.68..=2.03).contains(&p), "ankle {ankle}: p = {p}");
        }
    }
}

#[test]
fn deep_limit_violations_stick_and_shallow_ones_return() {
    // Spec §6.3: under zero torque, an ant ankle 0.42-0.62 rad past its limit is not pushed
    // back; rapier's default limits would snap it in within a step or two.
    let mut env = ant();
    reset(&mut env, 1);
    let ranges = env.joint_ranges();
    let start = env.joint_angles();
    let mut obs = vec![0.0; env.spec().obs_dim()];
    for _ in 0..5 {
        env.step(&[0.0; 8], &mut obs);
    }
    let now = env.joint_angles();
    for ankle in [1, 3, 5, 7] {
        let depth = |q: f32| (q - ranges[ankle][1]).max(ranges[ankle][0] - q);
        assert!(depth(start[ankle]) > 0.4);
        assert!(
            depth(now[ankle]) > 0.3,
            "ankle {ankle} pulled back from {} to {}",
            depth(start[ankle]),
            depth(now[ankle])
        );
    }
    // A hopper thigh starting up to 0.04 rad past its upper limit (0) comes back in flight.
    let mut env = hopper();
    let mut obs = vec![0.0; env.spec().obs_dim()];
    for seed in 0..50 {
        reset(&mut env, seed);
        let q0 = env.joint_angles()[0];
        if (0.005..0.035).contains(&q0) {
            env.displace_torso([0.0, 0.0, 3.0], 0.0);
            for _ in 0..20 {
                env.step(&[0.0; 3], &mut obs);
            }
            let q = env.joint_angles()[0];
            assert!(q < 0.5 * q0, "shallow violation {q0} only went to {q}");
            return;
        }
    }
    panic!("no seed gave a shallow thigh violation");
}

#[test]
fn same_seed_and_actions_give_bit_identical_trajectories() {
    for (name, build, _, act_dim, _, _, _) in ENVS {
        let run = |env: &mut Walker, seed: u64| -> (Vec<f32>, Vec<u64>) {
            let mut obs = reset(env, seed);
            let mut trace = obs.clone();
            let mut rewards = Vec::new();
            for t in 0..150 {
                let action: Vec<f32> = (0..act_dim)
                    .map(|i| ((t * 31 + i * 17) % 23) as f32 / 11.0 - 1.0)
                    .collect();
                rewards.push(env.step(&action, &mut obs).reward.to_bits());
                trace.extend_from_slice(&obs);
            }
            (trace, rewards)
        };
        let mut first = build();
        let mut second = build();
        let reference = run(&mut first, 11);
        // A different episode in between must leave no trace.
        run(&mut first, 12);
        assert!(
            run(&mut first, 11) == reference,
            "{name}: reset is not a clean restart"
        );
        assert!(
            run(&mut second, 11) == reference,
            "{name}: instances differ"
        );
        assert!(
            run(&mut second, 13) != reference,
            "{name}: seeds must matter"
        );
    }
}

#[test]
fn reset_without_seed_continues_the_generator() {
    let mut env = hopper();
    let a = reset(&mut env, 4);
    let mut b = vec![0.0; a.len()];
    env.reset(None, &mut b);
    assert_ne!(a, b);
}

#[test]
fn positive_action_turns_a_joint_positively_and_is_clipped() {
    // In flight, so that only the joint torque acts.
    for (name, build, _, act_dim, _, _, _) in ENVS {
        let mut angles = Vec::new();
        for scale in [0.0, 1.0, 3.0] {
            let mut env = build();
            reset(&mut env, 0);
            env.displace_torso([0.0, 0.0, 5.0], 0.0);
            let mut obs = vec![0.0; env.spec().obs_dim()];
            let mut action = vec![0.0; act_dim];
            action[0] = scale;
            for _ in 0..3 {
                env.step(&action, &mut obs);
            }
            angles.push(env.joint_angles()[0]);
        }
        assert!(angles[1] > angles[0] + 1e-3, "{name}: {angles:?}");
        assert_eq!(
            angles[1], angles[2],
            "{name}: actions beyond 1 must be clipped"
        );
    }
}

#[test]
fn alive_rules_on_constructed_states() {
    let upright = AliveRule::Upright {
        min_z: 0.8,
        max_pitch: 1.0,
    };
    assert_eq!(upright.bonus(0.81, 0.99, &[1.0]), 1.0);
    assert_eq!(upright.bonus(0.79, 0.0, &[0.0]), -1.0);
    assert_eq!(upright.bonus(1.2, -1.01, &[0.0]), -1.0);
    let height = AliveRule::Height { min_z: 0.26 };
    assert_eq!(height.bonus(0.27, 3.0, &[1.0; 4]), 1.0);
    assert_eq!(height.bonus(0.25, 0.0, &[0.0; 4]), -1.0);
    let cheetah = AliveRule::PitchAndNoContact {
        max_pitch: 1.0,
        forbidden_contacts: &[1, 2, 4, 5],
    };
    // Feet (0, 3) may touch; shins and thighs may not.
    assert_eq!(
        cheetah.bonus(0.0, 0.5, &[1.0, 0.0, 0.0, 1.0, 0.0, 0.0]),
        1.0
    );
    assert_eq!(
        cheetah.bonus(0.5, 0.5, &[0.0, 0.0, 0.0, 0.0, 1.0, 0.0]),
        -1.0
    );
    assert_eq!(cheetah.bonus(0.5, 1.1, &[0.0; 6]), -1.0);
}

#[test]
fn termination_rules_in_the_simulation() {
    let mut obs = vec![0.0; 28];
    // Hopper and walker: torso below 0.8 m, or pitched past 1 rad, ends the episode; tilted by
    // 0.9 rad (the feet swing up) the torso can be lowered to 0.75 m without entering the floor.
    for build in [hopper as Build, walker2d] {
        for (drop, pitch, terminated) in [
            (0.0, 0.9, false),
            (-0.5, 0.9, true),
            (0.0, 1.2, true),
            (0.0, -1.2, true),
        ] {
            let mut env = build();
            reset(&mut env, 0);
            obs.resize(env.spec().obs_dim(), 0.0);
            env.displace_torso([0.0, 0.0, drop], pitch);
            let outcome = env.step(&vec![0.0; env.spec().act_dim()], &mut obs);
            let name = env.spec().name;
            assert_eq!(
                outcome.terminated, terminated,
                "{name}: drop {drop}, pitch {pitch}"
            );
            let alive = if terminated { -1.0 } else { 1.0 };
            assert_eq!(env.reward_terms().alive, alive, "{name}");
        }
    }
    // The cheetah is penalised but never terminated.
    let mut env = halfcheetah();
    reset(&mut env, 0);
    obs.resize(26, 0.0);
    env.displace_torso([0.0, 0.0, 0.0], 1.2);
    let outcome = env.step(&[0.0; 6], &mut obs);
    assert!(!outcome.terminated);
    assert_eq!(env.reward_terms().alive, -1.0);
    // The ant ends when its torso COM sinks to 0.26 m.
    let mut env = ant();
    reset(&mut env, 0);
    obs.resize(28, 0.0);
    env.displace_torso([0.0, 0.0, -0.5], 0.0);
    assert!(env.step(&[0.0; 8], &mut obs).terminated);
}

#[test]
fn progress_counts_the_floor_in_the_parts_average() {
    // Moving the whole robot 0.1 m forward between two steps adds 0.1·N/(N+1) to body_x
    // (spec §6.1) over what the same step gives unmoved.
    for (name, build, _, act_dim, _, parts, _) in ENVS {
        let mut progress = Vec::new();
        for dx in [0.0, 0.1] {
            let mut env = build();
            reset(&mut env, 0);
            let mut obs = vec![0.0; env.spec().obs_dim()];
            env.step(&vec![0.0; act_dim], &mut obs);
            env.displace_torso([dx, 0.0, 0.0], 0.0);
            env.step(&vec![0.0; act_dim], &mut obs);
            progress.push(env.reward_terms().progress);
        }
        let expected = 0.1 * parts as f64 / (parts + 1) as f64 / f64::from(CONTROL_DT);
        let added = progress[1] - progress[0];
        assert!(
            (added - expected).abs() < 0.01,
            "{name}: {added} vs {expected}"
        );
    }
}

#[test]
fn cost_terms_match_the_observed_state() {
    for (name, build, _, act_dim, _, _, _) in ENVS {
        let mut env = build();
        let mut obs = reset(&mut env, 2);
        let action: Vec<f32> = (0..act_dim).map(|i| 0.9 - 0.3 * i as f32).collect();
        for _ in 0..10 {
            env.step(&action, &mut obs);
        }
        let terms = env.reward_terms();
        let speeds: Vec<f32> = (0..act_dim).map(|i| obs[9 + 2 * i]).collect();
        let positions: Vec<f32> = (0..act_dim).map(|i| obs[8 + 2 * i]).collect();
        let electricity = super::electricity_cost(&action, &speeds);
        assert!((terms.electricity - electricity).abs() < 1e-6, "{name}");
        assert_eq!(
            terms.joints_at_limit,
            super::joints_at_limit_cost(&positions)
        );
        let outcome = env.step(&action, &mut obs);
        let terms = env.reward_terms();
        let sum = terms.alive + terms.progress + terms.electricity + terms.joints_at_limit;
        assert_eq!(outcome.reward, sum);
    }
}

#[test]
fn contact_flags_reach_the_observation_one_step_late() {
    let mut env = hopper();
    let mut obs = reset(&mut env, 0);
    let foot_flag = 14;
    for step in 0..60 {
        let before = env.contacts()[0];
        env.step(&[0.0; 3], &mut obs);
        assert_eq!(
            obs[foot_flag], before,
            "step {step}: the observation shows the old flag"
        );
        if before == 0.0 && env.contacts()[0] == 1.0 {
            env.step(&[0.0; 3], &mut obs);
            assert_eq!(obs[foot_flag], 1.0);
            return;
        }
    }
    panic!("the foot never touched the floor");
}

/// PyBullet's contact flag against the end-of-step height of a link's lowest point: over 12
/// episodes of 300 random-action steps of HalfCheetahBulletEnv-v0 (all six contact links), it is
/// set for 99.7% of links at 0-1 mm, 88.9% at 4-5 mm, 47.6% at 6-7 mm, 5.2% at 9-10 mm and
/// 0.3% at 12-13 mm (none higher). Ours follows the same curve: a flag taken from a manifold a
/// control step old (the pose before the step) is set for 94% at 0-4 mm and 32% at 12-16 mm.
#[test]
fn contact_flags_follow_the_end_of_step_height_as_in_pybullet() {
    use rand::{Rng, SeedableRng};
    let mut env = halfcheetah();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    // (height bin in mm, flagged count, count)
    let mut bins: Vec<([f32; 2], u32, u32)> = [[-50.0, 1.0], [4.0, 5.0], [9.0, 10.0], [12.0, 50.0]]
        .into_iter()
        .map(|b| (b, 0, 0))
        .collect();
    for episode in 0..5 {
        let mut obs = reset(&mut env, 100 + episode);
        for _ in 0..300 {
            let action: Vec<f32> = (0..6).map(|_| rng.random_range(-1.0..1.0)).collect();
            env.step(&action, &mut obs);
            for (&z, &flag) in env.contact_link_heights().iter().zip(env.contacts()) {
                let mm = z * 1000.0;
                for (range, flagged, count) in &mut bins {
                    if mm >= range[0] && mm < range[1] {
                        *count += 1;
                        *flagged += flag as u32;
                    }
                }
            }
        }
    }
    let share = |i: usize| {
        let (range, flagged, count) = bins[i];
        assert!(count >= 50, "too few samples at {range:?} mm: {count}");
        f64::from(flagged) / f64::from(count)
    };
    assert!(share(0) >= 0.99, "touching or below 1 mm: {}", share(0));
    assert!(share(1) >= 0.8, "4-5 mm: {}", share(1));
    assert!(share(2) <= 0.1, "9-10 mm: {}", share(2));
    assert!(share(3) <= 0.01, "12 mm and above: {}", share(3));
}

/// Runs a zero-action episode; returns (return, length, terminated).
fn zero_action_episode(build: Build, seed: u64) -> (f64, u32, bool) {
    let mut env = make(build().spec().name).unwrap();
    let mut obs = vec![0.0; env.spec().obs_dim()];
    env.reset(Some(seed), &mut obs);
    let action = vec![0.0; env.spec().act_dim()];
    let mut total = 0.0;
    for t in 1.. {
        let outcome = env.step(&action, &mut obs);
        total += outcome.reward;
        if outcome.done() {
            return (total, t, outcome.terminated);
        }
    }
    unreachable!()
}

#[test]
fn zero_action_episodes_behave_as_in_pybullet() {
    for seed in 0..3 {
        // The ant's ankles cannot hold it: it falls flat within about 20 steps (pybullet:
        // exactly 20, return 10.0).
        let (ret, len, terminated) = zero_action_episode(ant, seed);
        assert!(terminated && (15..=25).contains(&len), "ant: {len} steps");
        assert!((ret - 10.0).abs() < 3.0, "ant: return {ret}");
        // The hopper lands on its foot, stands for a moment, then topples (pybullet: 46.5 steps,
        // return 47.8).
        let (ret, len, terminated) = zero_action_episode(hopper, seed);
        assert!(
            terminated && (25..=80).contains(&len),
            "hopper: {len} steps"
        );
        assert!((25.0..80.0).contains(&ret), "hopper: return {ret}");
        // The walker falls too (pybullet: 34.3 steps); the cheetah is never terminated.
        let (_, len, terminated) = zero_action_episode(walker2d, seed);
        assert!(
            terminated && (20..=70).contains(&len),
            "walker2d: {len} steps"
        );
        let (_, len, terminated) = zero_action_episode(halfcheetah, seed);
        assert!(!terminated && len == 1000, "halfcheetah: {len} steps");
    }
}

#[test]
fn hopper_stands_before_it_falls() {
    let mut env = hopper();
    let mut obs = reset(&mut env, 0);
    let mut touched_at = None;
    for step in 0..200 {
        let outcome = env.step(&[0.0; 3], &mut obs);
        if touched_at.is_none() && env.contacts()[0] == 1.0 {
            touched_at = Some(step);
        }
        if outcome.terminated {
            let touched = touched_at.expect("falls only after landing on its foot");
            assert!(step >= touched + 10, "stood for {} steps", step - touched);
            return;
        }
    }
    panic!("the zero-action hopper did not fall");
}

#[test]
fn passive_drop_matches_free_fall_with_pybullet_drag() {
    // Raised 25 m, every link falls together for 2 s (121 steps) before reaching the floor.
    // The reference integrates dv/dt = −g − c·v·(1 + |v|), pybullet's per-link drag (spec §1.1).
    let steps = (2.0 / CONTROL_DT).round() as usize;
    for (name, build, _, act_dim, _, _, _) in ENVS {
        let mut env = build();
        reset(&mut env, 5);
        env.displace_torso([0.0, 0.0, 25.0], 0.0);
        // The whole robot's COM: the joints' limit push-back moves the torso relative to it.
        let z0 = env.center_of_mass()[2];
        let angles0 = env.joint_angles();
        let mut obs = vec![0.0; env.spec().obs_dim()];
        let substep = f64::from(CONTROL_DT) / env.substeps() as f64;
        let (mut z, mut v) = (0.0f64, 0.0f64);
        let fine = 100;
        let h = f64::from(CONTROL_DT) / fine as f64;
        for step in 1..=steps {
            env.step(&vec![0.0; act_dim], &mut obs);
            for _ in 0..fine {
                v -= (f64::from(GRAVITY) + 0.04 * v * (1.0 + v.abs())) * h;
                z += v * h;
            }
            let t = step as f64 * f64::from(CONTROL_DT);
            let fallen = f64::from(env.center_of_mass()[2] - z0);
            // Semi-implicit Euler with substep h leads the exact fall by g·h·t/2.
            let integrator_lead = f64::from(GRAVITY) * substep * t / 2.0;
            assert!(
                (fallen - z).abs() < integrator_lead + 0.002 * z.abs() + 0.002,
                "{name} at {t:.2} s: fell {fallen:.3} m, expected {z:.3}"
            );
            let speed = f64::from(env.torso_velocity()[2]);
            assert!(
                (speed - v).abs() < 0.002 * v.abs() + 0.01,
                "{name}: {speed} vs {v}"
            );
            if t <= 0.3 {
                let vacuum = -0.5 * f64::from(GRAVITY) * t * t;
                assert!(
                    (fallen - vacuum).abs() < 0.02,
                    "{name}: {fallen} vs {vacuum}"
                );
            }
        }
        assert!(z < -15.0, "{name}");
        // Nothing but gravity and uniform drag acts: the joints keep their angles.
        let drift: f32 = env
            .joint_angles()
            .iter()
            .zip(&angles0)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max);
        assert!(
            drift < 0.05,
            "{name}: joints drifted {drift} rad in free fall"
        );
    }
}

#[test]
fn scene_draws_every_shape_around_the_torso() {
    for (name, build, _, _, _, _, _) in ENVS {
        let mut env = build();
        reset(&mut env, 0);
        let scene = env.scene().expect("locomotion envs are drawable");
        let mut primitives = Vec::new();
        scene.primitives(&mut primitives);
        let expected = match name {
            "hopper" => 4,
            "walker2d" => 7,
            "halfcheetah" => 8,
            _ => 13,
        };
        assert_eq!(primitives.len(), expected, "{name}");
        let focus = scene.focus();
        assert_eq!(focus, env.torso_position());
        for primitive in primitives {
            let (points, radius) = match primitive {
                Primitive::Capsule { a, b, radius } => (vec![a, b], radius),
                Primitive::Sphere { center, radius } => (vec![center], radius),
            };
            for p in points {
                let dist = ((p[0] - focus[0]).powi(2) + (p[2] - focus[2]).powi(2)).sqrt();
                assert!(dist < 1.5, "{name}: a shape {dist} m from the torso");
                assert!(
                    p[2] - radius > -1e-3,
                    "{name}: a shape starts below the floor"
                );
            }
        }
    }
}

/// Each link's pose (rotation, and the world image of the zero-pose origin) by forward
/// kinematics from the joint angles, taking a positive angle as a right-handed turn about the
/// spec's axis; the torso is at its load pose.
fn forward_kinematics(robot: &Robot, angles: &[f32]) -> Vec<(Rotation, Vector)> {
    // Per link: its rotation and the world image of the zero-pose origin.
    let mut frames: Vec<(Rotation, Vector)> = Vec::new();
    let mut joint = 0;
    for link in &robot.links {
        let Some(hinge) = link.hinge else {
            frames.push((Rotation::IDENTITY, Vector::ZERO));
            continue;
        };
        let (parent_rotation, parent_origin) = frames[link.parent];
        let anchor = Vector::from(hinge.anchor);
        let anchor_world = parent_origin + parent_rotation * anchor;
        let rotation =
            parent_rotation * Rotation::from_axis_angle(Vector::from(hinge.axis), angles[joint]);
        frames.push((rotation, anchor_world - rotation * anchor));
        joint += 1;
    }
    frames
}

#[test]
fn joint_angles_turn_links_right_handed_about_the_spec_axes() {
    let robots: [(Build, fn() -> Robot); 4] = [
        (hopper, super::hopper::robot),
        (walker2d, super::walker2d::robot),
        (halfcheetah, super::halfcheetah::robot),
        (ant, super::ant::robot),
    ];
    for (build, robot) in robots {
        let robot = robot();
        let mut env = build();
        reset(&mut env, 9);
        let frames = forward_kinematics(&robot, &env.joint_angles());
        let mut primitives = Vec::new();
        env.scene().unwrap().primitives(&mut primitives);
        let expected: Vec<Vector> = robot
            .links
            .iter()
            .zip(&frames)
            .flat_map(|(link, &(rotation, origin))| {
                link.shapes
                    .iter()
                    .flat_map(move |shape| match *shape {
                        Shape::Capsule { a, b, .. } => vec![a, b],
                        Shape::Sphere { center, .. } => vec![center],
                    })
                    .map(move |p| origin + rotation * Vector::from(p))
            })
            .collect();
        let drawn: Vec<Vector> = primitives
            .iter()
            .flat_map(|p| match *p {
                Primitive::Capsule { a, b, .. } => vec![a, b],
                Primitive::Sphere { center, .. } => vec![center],
            })
            .map(Vector::from)
            .collect();
        assert_eq!(drawn.len(), expected.len(), "{}", robot.name);
        for (d, e) in drawn.iter().zip(&expected) {
            assert!((*d - *e).length() < 1e-5, "{}: {d:?} vs {e:?}", robot.name);
        }
    }
}

#[test]
fn a_non_finite_action_ends_the_episode_and_reset_recovers() {
    for (name, build, _, act_dim, _, _, _) in ENVS {
        let mut env = build();
        let mut obs = reset(&mut env, 0);
        let outcome = env.step(&vec![f32::NAN; act_dim], &mut obs);
        assert!(outcome.terminated, "{name}");
        let fresh = reset(&mut env, 0);
        let mut again = build();
        assert_eq!(fresh, reset(&mut again, 0), "{name}");
        let outcome = env.step(&vec![0.5; act_dim], &mut obs);
        assert!(
            obs.iter().all(|x| x.is_finite()) && outcome.reward.is_finite(),
            "{name}"
        );
    }
}

/// A Hopper with PyBullet's 4 substeps per control step, for golden checks of the dynamics.
fn hopper_with_substeps(substeps: usize) -> Walker {
    let mut robot = super::hopper::robot();
    robot.substeps = substeps;
    Walker::new(robot)
}

/// One control step of the Hopper in flight (lifted 0.5 m, every joint at −0.3 rad, at rest)
/// under a constant action matches PyBullet 3.2.7's HopperBulletEnv-v0 from the same state
/// (results/hopper-zoo/golden_step.py prints these values). With PyBullet's 4 substeps the
/// joint angles, joint velocities and torso pitch agree to a few parts in a thousand; with our
/// default 2 the velocities still agree within 2 % (the angles integrate one fewer
/// semi-implicit substep, so they are checked only at 4).
#[test]
fn one_step_in_flight_matches_pybullet() {
    // (action, joint angles after the step, joint velocities rad/s, torso pitch)
    type Golden = ([f32; 3], [f32; 3], [f32; 3], f32);
    const PYBULLET: [Golden; 4] = [
        (
            [2.0 / 3.0, 0.0, 0.0],
            [-0.18425, -0.3621, -0.28465],
            [11.2461, -5.9879, 1.4355],
            0.06985,
        ),
        (
            [0.0, 2.0 / 3.0, 0.0],
            [-0.36252, -0.2261, -0.33072],
            [-6.059, 7.2039, -3.0246],
            -0.01994,
        ),
        (
            [0.0, 0.0, 2.0 / 3.0],
            [-0.28401, -0.32975, -0.23623],
            [1.5435, -2.8648, 6.1614],
            0.00369,
        ),
        (
            [-0.66, 0.36, 0.33],
            [-0.43879, -0.21302, -0.30157],
            [-13.3678, 8.4534, -0.2272],
            -0.07677,
        ),
    ];
    for substeps in [4, 2] {
        for (action, q, qdot, pitch) in PYBULLET {
            let mut env = hopper_with_substeps(substeps);
            let mut obs = reset(&mut env, 0);
            env.displace_torso([0.0, 0.0, 0.5], 0.0);
            env.set_joint_angles(&[-0.3; 3], &mut obs);
            env.step(&action, &mut obs);
            let context = format!("{substeps} substeps, action {action:?}: obs {obs:?}");
            for i in 0..3 {
                // obs holds 0.1·q̇ (spec §1.6 item 1).
                let ours = 10.0 * obs[9 + 2 * i];
                let scale = qdot.iter().map(|v| v.abs()).fold(0.0, f32::max);
                let tolerance = if substeps == 4 { 0.005 } else { 0.02 };
                assert!(
                    (ours - qdot[i]).abs() < tolerance * scale,
                    "q̇{i}: {ours} vs {}; {context}",
                    qdot[i]
                );
                if substeps == 4 {
                    let angle = env.joint_angles()[i];
                    assert!(
                        (angle - q[i]).abs() < 1e-3,
                        "q{i}: {angle} vs {}; {context}",
                        q[i]
                    );
                }
            }
            if substeps == 4 {
                assert!(
                    (obs[7] - pitch).abs() < 1e-3,
                    "pitch {} vs {pitch}; {context}",
                    obs[7]
                );
            }
        }
    }
}

/// The Hopper stands on its flat foot while an ankle torque tips the body forward: static
/// friction must hold the foot where it landed, as in PyBullet, and the body must tip at
/// PyBullet's rate. (Rapier's friction let the foot slide 33 cm here while the torso was the
/// child of a fixed-based multibody joint and the link frames sat away from their COMs.)
/// PyBullet values from results/hopper-zoo/replay_on_pybullet.py on the same state and actions.
#[test]
fn foot_holds_on_the_floor_under_an_ankle_torque_as_in_pybullet() {
    let mut env = hopper();
    let mut obs = reset(&mut env, 0);
    // Thigh and knee just inside their upper limits (p = 0.98), foot level, at rest.
    let ranges = env.joint_ranges();
    let angles: Vec<f32> = [0.98, 0.98, 0.0]
        .iter()
        .zip(&ranges)
        .map(|(p, [lo, hi])| 0.5 * (lo + hi) + 0.5 * p * (hi - lo))
        .collect();
    env.set_joint_angles(&angles, &mut obs);
    let heel_x = |env: &Walker| {
        let mut shapes = Vec::new();
        env.primitives(&mut shapes);
        match shapes.last() {
            Some(Primitive::Capsule { a, .. }) => a[0],
            other => panic!("the foot is the last capsule: {other:?}"),
        }
    };
    let mut landed_at = 0.0;
    for t in 0..39 {
        let action = if t < 10 { [0.0; 3] } else { [0.0, 0.0, -0.3] };
        env.step(&action, &mut obs);
        if t == 9 {
            landed_at = heel_x(&env);
        }
    }
    let slide = heel_x(&env) - landed_at;
    assert!(slide.abs() < 0.01, "the foot slid {slide} m");
    // After 39 steps PyBullet shows pitch −0.2556 and the foot at p = −0.3262.
    assert!((obs[7] + 0.2556).abs() < 0.03, "pitch {}", obs[7]);
    assert!((obs[12] + 0.3262).abs() < 0.03, "foot p {}", obs[12]);
}

#[test]
fn deep_violations_are_held_under_load() {
    // Spec §6.3: a joint deeply past a limit may return but never go deeper, whatever pushes it.
    // Each joint of each robot in turn is placed 0.3 rad past one end, on the floor, and its own
    // actuator pushes it deeper at full torque for 200 steps while the robot's weight rests on
    // it. The limit's push-back is soft, so the joint may give a little, but no more than
    // PyBullet's limits give under random actions (up to about 0.08 rad: spec §6.3, 0-5 % of
    // samples beyond |p| = 1.05). A limit that only stopped the joint's velocity let a cheetah
    // thigh sink 0.37 rad in 100 steps here.
    let mut worst = (0.0f32, "", 0, 0);
    for (name, build, _, act_dim, _, _, _) in ENVS {
        let mut env = build();
        let mut obs = vec![0.0; env.spec().obs_dim()];
        for joint in 0..act_dim {
            for side in [0, 1] {
                reset(&mut env, 3);
                let range = env.joint_ranges()[joint];
                let mut angles = env.joint_angles();
                let outward = if side == 0 { -1.0 } else { 1.0 };
                let held = range[side] + outward * 0.3;
                angles[joint] = held;
                env.set_joint_angles(&angles, &mut obs);
                let mut action = vec![0.0; act_dim];
                action[joint] = outward;
                for _ in 0..200 {
                    env.step(&action, &mut obs);
                    let given = outward * (env.joint_angles()[joint] - held);
                    if given > worst.0 {
                        worst = (given, name, joint, side);
                    }
                }
            }
        }
    }
    assert!(worst.0 < 0.1, "gave {worst:?} (rad, env, joint, end)");
}
