//! Gymnasium's Pendulum-v1, with exactly its dynamics:
//! <https://github.com/Farama-Foundation/Gymnasium/blob/main/gymnasium/envs/classic_control/pendulum.py>
//!
//! The state `(th, thdot)` is kept in f64 as Gymnasium does (numpy float64); the observation
//! `(cos th, sin th, thdot)` is f32.

use std::f64::consts::PI;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::{BoxSpace, Env, EnvSpec, StepOutcome};

pub const MAX_SPEED: f64 = 8.0;
pub const MAX_TORQUE: f64 = 2.0;
pub const DT: f64 = 0.05;
pub const G: f64 = 10.0;
pub const M: f64 = 1.0;
pub const L: f64 = 1.0;

pub struct Pendulum {
    spec: EnvSpec,
    /// Angle (0 = upright) and angular velocity.
    state: [f64; 2],
    rng: ChaCha8Rng,
}

impl Default for Pendulum {
    fn default() -> Self {
        Self::new()
    }
}

impl Pendulum {
    pub fn new() -> Self {
        let spec = EnvSpec {
            name: "pendulum",
            observation_space: BoxSpace::new(
                vec![-1.0, -1.0, -MAX_SPEED as f32],
                vec![1.0, 1.0, MAX_SPEED as f32],
            ),
            action_space: BoxSpace::symmetric(1, MAX_TORQUE as f32),
            max_episode_steps: 200,
        };
        Self {
            spec,
            state: [0.0, 0.0],
            rng: ChaCha8Rng::seed_from_u64(0),
        }
    }

    pub fn state(&self) -> [f64; 2] {
        self.state
    }

    /// Puts the pendulum in a chosen state (for tests and rendering).
    pub fn set_state(&mut self, th: f64, thdot: f64) {
        self.state = [th, thdot];
    }

    fn observe(&self, obs: &mut [f32]) {
        let [th, thdot] = self.state;
        obs[0] = th.cos() as f32;
        obs[1] = th.sin() as f32;
        obs[2] = thdot as f32;
    }
}

/// Maps an angle into [-pi, pi), as Gymnasium's `angle_normalize` (Python's `%` is Euclidean).
pub fn angle_normalize(x: f64) -> f64 {
    (x + PI).rem_euclid(2.0 * PI) - PI
}

impl Env for Pendulum {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]) {
        if let Some(seed) = seed {
            self.rng = ChaCha8Rng::seed_from_u64(seed);
        }
        self.state = [
            self.rng.random_range(-PI..PI),
            self.rng.random_range(-1.0..1.0),
        ];
        self.observe(obs);
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> StepOutcome {
        let [th, thdot] = self.state;
        let u = f64::from(action[0]).clamp(-MAX_TORQUE, MAX_TORQUE);
        let cost = angle_normalize(th).powi(2) + 0.1 * thdot.powi(2) + 0.001 * u.powi(2);

        let newthdot = thdot + (3.0 * G / (2.0 * L) * th.sin() + 3.0 / (M * L * L) * u) * DT;
        let newthdot = newthdot.clamp(-MAX_SPEED, MAX_SPEED);
        let newth = th + newthdot * DT;
        self.state = [newth, newthdot];
        self.observe(obs);
        StepOutcome {
            reward: -cost,
            terminated: false,
            truncated: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::make;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn angle_normalize_matches_python_modulo() {
        assert!(close(angle_normalize(0.0), 0.0));
        assert!(close(angle_normalize(PI), -PI));
        assert!(close(angle_normalize(3.0 * PI / 2.0), -PI / 2.0));
        assert!(close(angle_normalize(-3.0 * PI / 2.0), PI / 2.0));
        assert!(close(angle_normalize(7.0), 7.0 - 2.0 * PI));
    }

    #[test]
    fn transition_matches_hand_computation() {
        // th = 1, thdot = 0.5, u = 1.5:
        // cost = 1 + 0.1*0.25 + 0.001*2.25 = 1.02725
        // newthdot = 0.5 + (15*sin 1 + 3*1.5)*0.05 = 0.5 + 0.75 sin 1 + 0.225
        // newth = 1 + newthdot*0.05
        let mut env = Pendulum::new();
        env.set_state(1.0, 0.5);
        let mut obs = [0.0f32; 3];
        let out = env.step(&[1.5], &mut obs);
        let newthdot = 0.725 + 0.75 * 1f64.sin();
        let newth = 1.0 + newthdot * 0.05;
        assert!(close(out.reward, -1.02725));
        assert!(close(env.state()[1], newthdot));
        assert!(close(env.state()[0], newth));
        assert_eq!(
            obs,
            [newth.cos() as f32, newth.sin() as f32, newthdot as f32]
        );
        assert!(!out.terminated && !out.truncated);
    }

    #[test]
    fn torque_is_clipped_and_speed_is_capped() {
        // u = 10 is clipped to 2: cost uses u = 2; from th = pi/2 at full speed, thdot stays 8.
        let mut env = Pendulum::new();
        env.set_state(PI / 2.0, 7.9);
        let mut obs = [0.0f32; 3];
        let out = env.step(&[10.0], &mut obs);
        let expected_cost = (PI / 2.0).powi(2) + 0.1 * 7.9f64.powi(2) + 0.001 * 4.0;
        assert!(close(out.reward, -expected_cost));
        assert_eq!(env.state()[1], MAX_SPEED);
        assert!(close(env.state()[0], PI / 2.0 + 8.0 * DT));
    }

    #[test]
    fn reward_uses_normalized_angle() {
        // th = 2 pi is upright: only the velocity and torque terms cost.
        let mut env = Pendulum::new();
        env.set_state(2.0 * PI, 0.0);
        let mut obs = [0.0f32; 3];
        let out = env.step(&[0.0], &mut obs);
        assert!(out.reward.abs() < 1e-20);
    }

    #[test]
    fn reset_draws_within_bounds_and_is_seeded() {
        let mut env = Pendulum::new();
        let mut a = [0.0f32; 3];
        let mut b = [0.0f32; 3];
        for seed in 0..200 {
            env.reset(Some(seed), &mut a);
            let [th, thdot] = env.state();
            assert!((-PI..PI).contains(&th) && (-1.0..1.0).contains(&thdot));
            env.reset(Some(seed), &mut b);
            assert_eq!(a, b);
        }
        env.reset(Some(1), &mut a);
        env.reset(None, &mut b);
        assert_ne!(a, b, "reset(None) must continue the generator");
    }

    #[test]
    fn time_limit_truncates_at_200() {
        let mut env = make("Pendulum-v1").unwrap();
        assert_eq!(env.spec().max_episode_steps, 200);
        let mut obs = [0.0f32; 3];
        env.reset(Some(0), &mut obs);
        for t in 1..=200 {
            let out = env.step(&[0.0], &mut obs);
            assert!(!out.terminated);
            assert_eq!(out.truncated, t == 200, "step {t}");
        }
        env.reset(None, &mut obs);
        assert!(!env.step(&[0.0], &mut obs).truncated);
    }

    #[test]
    fn registry_rejects_unknown_names() {
        let err = make("nope").err().unwrap().to_string();
        assert!(err.contains("pendulum"), "{err}");
    }
}
