//! 100,000 uniformly random steps per locomotion environment (episodes reset as they end):
//! no NaN, no explosion, and the robot stays on the ground (spec §7's random baselines run the
//! same policy).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use selftransfer_envs::{Env, Primitive, make};

const STEPS: usize = 100_000;

/// Highest torso COM and fastest torso speed that a random policy may reach.
fn random_rollout(name: &str, max_height: f32, max_speed: f32) {
    let mut env = make(name).unwrap();
    let spec = env.spec().clone();
    let mut obs = vec![0.0; spec.obs_dim()];
    let mut action = vec![0.0; spec.act_dim()];
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let mut primitives = Vec::new();
    let (mut episodes, mut previous_focus) = (0, [0.0f32; 3]);
    env.reset(Some(0), &mut obs);
    for step in 0..STEPS {
        spec.action_space.sample(&mut rng, &mut action);
        let outcome = env.step(&action, &mut obs);
        assert!(
            spec.observation_space.contains(&obs),
            "{name} step {step}: observation {obs:?}"
        );
        assert!(
            outcome.reward.is_finite() && outcome.reward.abs() < 50.0,
            "{name}: {outcome:?}"
        );
        let scene = env.scene().unwrap();
        let focus = scene.focus();
        assert!(
            focus[2] > 0.0 && focus[2] < max_height,
            "{name} step {step}: torso at {focus:?}"
        );
        if step > 0 && !outcome.done() {
            let moved = (0..3)
                .map(|i| (focus[i] - previous_focus[i]).powi(2))
                .sum::<f32>();
            let speed = moved.sqrt() / 0.0165;
            assert!(
                speed < max_speed,
                "{name} step {step}: torso speed {speed} m/s"
            );
        }
        previous_focus = focus;
        primitives.clear();
        scene.primitives(&mut primitives);
        for primitive in &primitives {
            let (lowest, radius) = match *primitive {
                Primitive::Capsule { a, b, radius } => (a[2].min(b[2]), radius),
                Primitive::Sphere { center, radius } => (center[2], radius),
            };
            // Contacts are predicted a control step ahead (`PREDICTION_DISTANCE`), so even a
            // hard impact sinks a link by no more than a few cm (PyBullet's: 8 mm).
            assert!(
                lowest - radius > -0.03,
                "{name} step {step}: a link sank {} m into the floor",
                radius - lowest
            );
        }
        if outcome.done() {
            episodes += 1;
            env.reset(None, &mut obs);
            previous_focus = env.scene().unwrap().focus();
        }
    }
    assert!(episodes > 0, "{name}: episodes must end");
}

#[test]
fn hopper_random_rollout() {
    random_rollout("hopper", 2.0, 10.0);
}

#[test]
fn walker2d_random_rollout() {
    random_rollout("walker2d", 2.0, 10.0);
}

#[test]
fn halfcheetah_random_rollout() {
    random_rollout("halfcheetah", 2.0, 10.0);
}

#[test]
fn ant_random_rollout() {
    random_rollout("ant", 2.0, 10.0);
}
