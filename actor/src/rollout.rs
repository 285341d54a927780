use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use selftransfer_envs::Env;
use selftransfer_policy::{ActionScale, GaussianPolicy};

use crate::{ActionChoice, ActionSelector};

/// The seed of episode `episode` of a run seeded with `run_seed`. Seeding every reset makes a
/// run resumable at any episode boundary without saving the environment's generator.
pub fn episode_seed(run_seed: u64, episode: u64) -> u64 {
    // SplitMix64 finaliser of a combination of the two.
    let mut z =
        run_seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ episode.wrapping_add(0xD1B5_4A32_D192_ED03);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A finished episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeEnd {
    /// Index of the episode within this rollout (0-based).
    pub episode: u64,
    pub episode_return: f64,
    pub length: u32,
    pub truncated: bool,
}

/// One step as the learner needs it; slices borrow the rollout's buffers.
pub struct StepRecord<'a> {
    pub obs: &'a [f32],
    /// Squashed action in [-1, 1].
    pub action: &'a [f32],
    pub reward: f64,
    pub next_obs: &'a [f32],
    pub terminated: bool,
    pub episode_end: Option<EpisodeEnd>,
}

/// Steps one environment through consecutive episodes, keeping the buffers it needs.
pub struct Rollout {
    env: Box<dyn Env>,
    scale: ActionScale,
    run_seed: u64,
    episode: u64,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    action: Vec<f32>,
    env_action: Vec<f32>,
    episode_return: f64,
    episode_length: u32,
}

impl Rollout {
    /// Starts episode `first_episode` (non-zero when resuming).
    pub fn new(mut env: Box<dyn Env>, run_seed: u64, first_episode: u64) -> Self {
        let spec = env.spec().clone();
        let mut obs = vec![0.0; spec.obs_dim()];
        env.reset(Some(episode_seed(run_seed, first_episode)), &mut obs);
        Self {
            scale: ActionScale::new(
                spec.action_space.low.clone(),
                spec.action_space.high.clone(),
            ),
            env,
            run_seed,
            episode: first_episode,
            next_obs: vec![0.0; spec.obs_dim()],
            action: vec![0.0; spec.act_dim()],
            env_action: vec![0.0; spec.act_dim()],
            obs,
            episode_return: 0.0,
            episode_length: 0,
        }
    }

    pub fn env(&self) -> &dyn Env {
        self.env.as_ref()
    }
    pub fn obs(&self) -> &[f32] {
        &self.obs
    }
    pub fn episode(&self) -> u64 {
        self.episode
    }
    /// The buffer the caller writes the next squashed action into.
    pub fn action_mut(&mut self) -> &mut [f32] {
        &mut self.action
    }
    /// The observation and the action buffer at once (to choose an action for `obs`).
    pub fn obs_and_action_mut(&mut self) -> (&[f32], &mut [f32]) {
        (&self.obs, &mut self.action)
    }

    /// Executes the action in `action_mut()`, hands the step to `consume`, then moves on to
    /// the next observation (resetting into the next episode when this one ended).
    pub fn step<R>(&mut self, consume: impl FnOnce(&StepRecord) -> R) -> R {
        self.env_action.copy_from_slice(&self.action);
        self.scale.to_env(&mut self.env_action);
        let out = self.env.step(&self.env_action, &mut self.next_obs);
        self.episode_return += out.reward;
        self.episode_length += 1;
        let episode_end = out.done().then_some(EpisodeEnd {
            episode: self.episode,
            episode_return: self.episode_return,
            length: self.episode_length,
            truncated: out.truncated && !out.terminated,
        });
        let result = consume(&StepRecord {
            obs: &self.obs,
            action: &self.action,
            reward: out.reward,
            next_obs: &self.next_obs,
            terminated: out.terminated,
            episode_end,
        });
        if episode_end.is_some() {
            self.episode += 1;
            self.episode_return = 0.0;
            self.episode_length = 0;
            let seed = episode_seed(self.run_seed, self.episode);
            self.env.reset(Some(seed), &mut self.obs);
        } else {
            std::mem::swap(&mut self.obs, &mut self.next_obs);
        }
        result
    }
}

/// Mean and spread of returns over evaluation episodes.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct EvalSummary {
    pub episodes: usize,
    pub mean_return: f64,
    pub std_return: f64,
    pub mean_length: f64,
    pub returns: Vec<f64>,
}

/// Runs `episodes` full episodes with the given way of acting (seeded by `seed`).
pub fn evaluate(
    env: Box<dyn Env>,
    actor: Option<&dyn GaussianPolicy>,
    choice: ActionChoice,
    episodes: usize,
    seed: u64,
) -> EvalSummary {
    evaluate_traced(env, actor, choice, episodes, seed, &mut |_, _| {})
}

/// [`evaluate`], calling `trace(episode, step)` on every step (e.g. to write a trajectory).
pub fn evaluate_traced(
    env: Box<dyn Env>,
    actor: Option<&dyn GaussianPolicy>,
    choice: ActionChoice,
    episodes: usize,
    seed: u64,
    trace: &mut dyn FnMut(u64, &StepRecord),
) -> EvalSummary {
    let mut rollout = Rollout::new(env, seed, 0);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut selector = ActionSelector::new(rollout.action.len());
    let (mut returns, mut lengths) = (Vec::new(), Vec::new());
    while returns.len() < episodes {
        let (obs, action) = rollout.obs_and_action_mut();
        selector.select(choice, actor, None, obs, &mut rng, action);
        let episode = rollout.episode();
        if let Some(end) = rollout.step(|r| {
            trace(episode, r);
            r.episode_end
        }) {
            returns.push(end.episode_return);
            lengths.push(f64::from(end.length));
        }
    }
    let n = returns.len() as f64;
    let mean_return = returns.iter().sum::<f64>() / n;
    let var = returns
        .iter()
        .map(|r| (r - mean_return).powi(2))
        .sum::<f64>()
        / n;
    EvalSummary {
        episodes,
        mean_return,
        std_return: var.sqrt(),
        mean_length: lengths.iter().sum::<f64>() / n,
        returns,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn episodes_chain_and_are_reproducible() {
        let run = || {
            let mut r = Rollout::new(selftransfer_envs::make("pendulum").unwrap(), 5, 0);
            let mut ends = Vec::new();
            let mut prev_next: Option<Vec<f32>> = None;
            for t in 0..450 {
                r.action_mut()[0] = if t % 2 == 0 { 0.5 } else { -0.5 };
                let (end, obs, next) =
                    r.step(|s| (s.episode_end, s.obs.to_vec(), s.next_obs.to_vec()));
                if let Some(p) = prev_next {
                    assert_eq!(p, obs, "obs must continue from the previous next_obs");
                }
                prev_next = if end.is_some() { None } else { Some(next) };
                ends.extend(end);
            }
            ends
        };
        let ends = run();
        assert_eq!(ends.len(), 2);
        assert!(ends.iter().all(|e| e.length == 200 && e.truncated));
        assert_eq!(ends[0].episode, 0);
        assert_ne!(ends[0].episode_return, ends[1].episode_return);
        assert_eq!(ends, run());
    }

    #[test]
    fn evaluate_zero_policy_is_deterministic_per_seed() {
        let a = evaluate(
            selftransfer_envs::make("pendulum").unwrap(),
            None,
            ActionChoice::Zero,
            3,
            1,
        );
        let b = evaluate(
            selftransfer_envs::make("pendulum").unwrap(),
            None,
            ActionChoice::Zero,
            3,
            1,
        );
        assert_eq!(a, b);
        assert_eq!(a.mean_length, 200.0);
        assert!(a.mean_return < 0.0);
    }
}
