//! Many environments stepped together, auto-resetting, reading and writing flat caller buffers.
//!
//! Environments are independent worlds, so they can be stepped on several threads (rayon, one
//! environment per task); each world itself is always stepped on one thread. Results do not
//! depend on the thread count: environment i only ever sees its own actions and generator.

use rayon::prelude::*;

use crate::{Env, EnvError, StepOutcome, make};

/// One environment's share of a [`VecEnv::step`]: the environment, its action row, its
/// observation and final-observation rows, and its outcome.
type Lane<'a> = (
    (
        ((&'a mut Box<dyn Env>, &'a [f32]), &'a mut [f32]),
        &'a mut [f32],
    ),
    &'a mut StepOutcome,
);

pub struct VecEnv {
    envs: Vec<Box<dyn Env>>,
    obs_dim: usize,
    act_dim: usize,
    parallel: bool,
}

impl VecEnv {
    /// Wraps `envs`, which must share their dimensions. `parallel` steps them on rayon's pool.
    pub fn new(envs: Vec<Box<dyn Env>>, parallel: bool) -> Self {
        assert!(!envs.is_empty(), "a VecEnv needs at least one environment");
        let obs_dim = envs[0].spec().obs_dim();
        let act_dim = envs[0].spec().act_dim();
        assert!(
            envs.iter()
                .all(|e| e.spec().obs_dim() == obs_dim && e.spec().act_dim() == act_dim),
            "environments of different dimensions"
        );
        Self {
            envs,
            obs_dim,
            act_dim,
            parallel,
        }
    }

    /// `count` copies of the registered environment `name`.
    pub fn make(name: &str, count: usize, parallel: bool) -> Result<Self, EnvError> {
        let envs = (0..count).map(|_| make(name)).collect::<Result<_, _>>()?;
        Ok(Self::new(envs, parallel))
    }

    pub fn len(&self) -> usize {
        self.envs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    pub fn envs(&self) -> &[Box<dyn Env>] {
        &self.envs
    }

    /// Resets environment i with seed `seed + i`; `obs` is `len × obs_dim`, row-major.
    pub fn reset(&mut self, seed: u64, obs: &mut [f32]) {
        assert_eq!(obs.len(), self.len() * self.obs_dim, "obs buffer size");
        let obs_dim = self.obs_dim;
        let reset_one = |(i, (env, obs)): (usize, (&mut Box<dyn Env>, &mut [f32]))| {
            env.reset(Some(seed + i as u64), obs);
        };
        if self.parallel {
            self.envs
                .par_iter_mut()
                .zip(obs.par_chunks_mut(obs_dim))
                .enumerate()
                .for_each(reset_one);
        } else {
            self.envs
                .iter_mut()
                .zip(obs.chunks_mut(obs_dim))
                .enumerate()
                .for_each(reset_one);
        }
    }

    /// Steps every environment with its row of `actions` (`len × act_dim`) and writes its
    /// outcome into `outcomes[i]`. An environment whose episode ended writes its last
    /// observation into its row of `final_obs` and is reset (continuing its generator), so its
    /// row of `obs` is the first observation of the next episode; other rows of `final_obs` are
    /// left as they were.
    pub fn step(
        &mut self,
        actions: &[f32],
        obs: &mut [f32],
        final_obs: &mut [f32],
        outcomes: &mut [StepOutcome],
    ) {
        let (n, obs_dim, act_dim) = (self.len(), self.obs_dim, self.act_dim);
        assert_eq!(actions.len(), n * act_dim, "actions buffer size");
        assert_eq!(obs.len(), n * obs_dim, "obs buffer size");
        assert_eq!(final_obs.len(), n * obs_dim, "final_obs buffer size");
        assert_eq!(outcomes.len(), n, "outcomes buffer size");
        let step_one = |((((env, action), obs), final_obs), outcome): Lane| {
            *outcome = env.step(action, obs);
            if outcome.done() {
                final_obs.copy_from_slice(obs);
                env.reset(None, obs);
            }
        };
        if self.parallel {
            self.envs
                .par_iter_mut()
                .zip(actions.par_chunks(act_dim))
                .zip(obs.par_chunks_mut(obs_dim))
                .zip(final_obs.par_chunks_mut(obs_dim))
                .zip(outcomes.par_iter_mut())
                .for_each(step_one);
        } else {
            self.envs
                .iter_mut()
                .zip(actions.chunks(act_dim))
                .zip(obs.chunks_mut(obs_dim))
                .zip(final_obs.chunks_mut(obs_dim))
                .zip(outcomes.iter_mut())
                .for_each(step_one);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(parallel: bool) -> (Vec<f32>, Vec<f64>, usize) {
        let mut vec_env = VecEnv::make("hopper", 3, parallel).unwrap();
        let (n, obs_dim, act_dim) = (vec_env.len(), vec_env.obs_dim(), vec_env.act_dim());
        let mut obs = vec![0.0; n * obs_dim];
        let mut final_obs = vec![0.0; n * obs_dim];
        let mut outcomes = vec![StepOutcome::default(); n];
        vec_env.reset(5, &mut obs);
        let mut rewards = Vec::new();
        let mut episodes = 0;
        for t in 0..60 {
            let actions: Vec<f32> = (0..n * act_dim)
                .map(|k| ((t * 7 + k * 3) % 11) as f32 / 5.0 - 1.0)
                .collect();
            vec_env.step(&actions, &mut obs, &mut final_obs, &mut outcomes);
            rewards.extend(outcomes.iter().map(|o| o.reward));
            episodes += outcomes.iter().filter(|o| o.done()).count();
        }
        (obs, rewards, episodes)
    }

    #[test]
    fn parallel_and_serial_stepping_agree_and_auto_reset() {
        let serial = run(false);
        let parallel = run(true);
        assert_eq!(serial, parallel);
        assert!(
            serial.2 >= 3,
            "hopper episodes under this policy end within 60 steps"
        );
    }

    #[test]
    fn finished_envs_report_their_last_observation_and_restart() {
        let mut vec_env = VecEnv::make("hopper", 2, false).unwrap();
        let mut obs = vec![0.0; 2 * vec_env.obs_dim()];
        let mut final_obs = vec![f32::NAN; obs.len()];
        let mut outcomes = vec![StepOutcome::default(); 2];
        vec_env.reset(0, &mut obs);
        // Full-power actions topple the hopper within a few dozen steps.
        let actions = vec![1.0; 2 * vec_env.act_dim()];
        for _ in 0..200 {
            vec_env.step(&actions, &mut obs, &mut final_obs, &mut outcomes);
            if let Some(i) = outcomes.iter().position(|o| o.terminated) {
                let row = i * vec_env.obs_dim()..(i + 1) * vec_env.obs_dim();
                assert!(final_obs[row.clone()].iter().all(|x| x.is_finite()));
                // The new episode starts at rest at the initial height: body_z − initial_z = 0.
                assert_eq!(obs[row.start], 0.0);
                assert_ne!(final_obs[row.clone()], obs[row]);
                return;
            }
        }
        panic!("no episode ended");
    }

    #[test]
    fn rejects_mismatched_buffers() {
        let mut vec_env = VecEnv::make("pendulum", 2, false).unwrap();
        let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            vec_env.reset(0, &mut [0.0; 5]);
        }));
        assert!(result.is_err());
    }
}
