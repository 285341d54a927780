//! The learner: a SAC agent, its replay buffer, and the rate limiter that keeps gradient
//! updates at `updates_per_step` per inserted transition.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use selftransfer_policy::ActionScale;
use serde::{Deserialize, Serialize};
use tch::Device;

use crate::{
    DistillStats, Distiller, ReplayBuffer, Sac, SacConfig, TeacherBatch, Transition, UpdateStats,
};

/// Progress counters; checkpoints save them and `--resume` restores them.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counters {
    /// Transitions inserted (environment steps).
    pub env_steps: u64,
    /// Completed episodes.
    pub episodes: u64,
    /// Gradient updates done.
    pub updates: u64,
    /// Self-Transfer resets done (the advisor's version).
    #[serde(default)]
    pub generation: u32,
    /// `(env_steps, updates)` from which the rate limiter counts (moved when a reset clears the
    /// replay buffer, so updates wait for it to refill).
    #[serde(default)]
    pub update_origin: (u64, u64),
    /// Step from which the random start phase counts.
    #[serde(default)]
    pub random_origin: u64,
}

pub struct Learner {
    pub sac: Sac,
    pub replay: ReplayBuffer,
    pub counters: Counters,
    /// Drives minibatch sampling and the update noise.
    pub rng: ChaCha8Rng,
    pub device: Device,
    /// Dual Policy Distillation's optimiser (method dpd only); checkpoints keep its moments.
    pub distiller: Option<Distiller>,
}

impl Learner {
    pub fn new(
        config: SacConfig,
        obs_dim: usize,
        action_scale: ActionScale,
        seed: u64,
        device: Device,
    ) -> Self {
        let replay = ReplayBuffer::new(config.buffer_size, obs_dim, action_scale.dim());
        Self {
            sac: Sac::new(config, obs_dim, action_scale, seed, device),
            replay,
            counters: Counters::default(),
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x5ac_1ea4),
            device,
            distiller: None,
        }
    }

    /// One distillation step toward a teacher batch (a no-op without a distiller).
    pub fn distill(&mut self, teacher: &TeacherBatch) -> Option<DistillStats> {
        let distiller = self.distiller.as_mut()?;
        Some(distiller.step(&mut self.sac, teacher))
    }

    pub fn config(&self) -> &SacConfig {
        &self.sac.config
    }

    pub fn insert(&mut self, t: &Transition) {
        self.replay.push(t);
        self.counters.env_steps += 1;
    }

    pub fn end_episode(&mut self) {
        self.counters.episodes += 1;
    }

    /// Updates owed under the rate limit: once more than `update_after` transitions were
    /// inserted since the update origin (the start, or a reset that cleared the replay buffer),
    /// `updates_per_step` per transition beyond that point. After a clearing reset the fresh
    /// agent waits for the buffer to refill as a fresh run does.
    pub fn updates_due(&self) -> u64 {
        let cfg = self.config();
        let (origin_steps, origin_updates) = self.counters.update_origin;
        let inserted = self.counters.env_steps.saturating_sub(origin_steps);
        let beyond = inserted.saturating_sub(cfg.update_after);
        let owed = origin_updates + (beyond as f64 * cfg.updates_per_step).floor() as u64;
        if self.replay.is_empty() {
            0
        } else {
            owed.saturating_sub(self.counters.updates)
        }
    }

    /// Runs the updates that are due. Returns the statistics of the last one when `want_stats`.
    pub fn train_due(&mut self, want_stats: bool) -> Option<UpdateStats> {
        let mut stats = None;
        let due = self.updates_due();
        for k in 0..due {
            let batch = self
                .replay
                .sample(self.config().batch_size, &mut self.rng, self.device);
            stats = self
                .sac
                .update(&batch, &mut self.rng, want_stats && k + 1 == due);
            self.counters.updates += 1;
        }
        stats
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rate_limit_follows_sb3_schedule() {
        let cfg = SacConfig {
            hidden: vec![8],
            batch_size: 4,
            buffer_size: 100,
            update_after: 10,
            ..SacConfig::default()
        };
        let mut learner = Learner::new(
            cfg,
            1,
            ActionScale::new(vec![-1.0], vec![1.0]),
            0,
            Device::Cpu,
        );
        let t = Transition {
            obs: &[0.0],
            action: &[0.0],
            reward: 0.0,
            next_obs: &[0.0],
            terminated: false,
        };
        for step in 1..=20u64 {
            learner.insert(&t);
            learner.train_due(false);
            assert_eq!(
                learner.counters.updates,
                step.saturating_sub(10),
                "step {step}"
            );
        }
        learner.sac.config.updates_per_step = 0.5;
        for _ in 0..10 {
            learner.insert(&t);
            learner.train_due(false);
        }
        // 30 inserted, 20 beyond the start, half an update each: 10 owed, 10 already done.
        assert_eq!(learner.counters.updates, 10);
    }
}
