//! The Self-Transfer schedule (the paper's Algorithm 2): after `I` completed episodes the
//! current actor is copied into a frozen advisor, and the actor, both critics, their targets,
//! the temperature and every optimiser are re-initialised from a fresh seed.

use selftransfer_policy::GaussianActor;
use serde::{Deserialize, Serialize};

use crate::{Learner, Sac};

/// What happens to the replay buffer at the reset.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ReplayOnReset {
    /// Keep every transition (the paper's SAC code never clears its buffer).
    #[default]
    Keep,
    /// Start the fresh agent with an empty buffer.
    Clear,
}

impl ReplayOnReset {
    /// The flag's and the config file's spelling.
    pub fn name(self) -> &'static str {
        match self {
            Self::Keep => "keep",
            Self::Clear => "clear",
        }
    }
}

impl std::str::FromStr for ReplayOnReset {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "keep" => Ok(Self::Keep),
            "clear" => Ok(Self::Clear),
            _ => Err(format!(
                "unknown replay policy {s:?}: expected keep or clear"
            )),
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SelfTransferConfig {
    /// I: completed episodes after which the actor is frozen into the advisor (default 100).
    pub advisor_episodes: u64,
    /// Freeze-and-reset this many times, every I episodes; the newest frozen actor advises.
    pub generations: u32,
    pub replay: ReplayOnReset,
    /// Run the uniformly random start phase again after each reset (default: no).
    pub random_phase_again: bool,
    /// The fresh agent starts from the same initial weights as the first one (the paper's
    /// proposed ablation; default: a fresh seed).
    pub same_init: bool,
}

impl Default for SelfTransferConfig {
    fn default() -> Self {
        Self {
            advisor_episodes: 100,
            generations: 1,
            replay: ReplayOnReset::Keep,
            random_phase_again: false,
            same_init: false,
        }
    }
}

/// The seed of the networks of generation `g` (0 = the first agent).
pub fn generation_seed(run_seed: u64, generation: u32, same_init: bool) -> u64 {
    if same_init || generation == 0 {
        run_seed
    } else {
        run_seed ^ (0x5e1f_7a45_0000_0000 | u64::from(generation))
    }
}

impl Learner {
    /// Call after each completed episode. At episodes I, 2I, ... (up to `generations` times)
    /// returns the frozen copy of the actor and resets the agent as configured.
    pub fn self_transfer_step(
        &mut self,
        st: &SelfTransferConfig,
        run_seed: u64,
    ) -> Option<GaussianActor> {
        let c = &self.counters;
        let due = st.advisor_episodes > 0
            && c.generation < st.generations
            && c.episodes == st.advisor_episodes * (u64::from(c.generation) + 1);
        if !due {
            return None;
        }
        let advisor = self.sac.actor.deep_copy();
        self.counters.generation += 1;
        let seed = generation_seed(run_seed, self.counters.generation, st.same_init);
        let scale = self.sac.actor.config.action_scale.clone();
        let obs_dim = self.sac.actor.config.obs_dim;
        self.sac = Sac::new(self.sac.config.clone(), obs_dim, scale, seed, self.device);
        if st.replay == ReplayOnReset::Clear {
            self.replay.clear();
            self.counters.update_origin = (self.counters.env_steps, self.counters.updates);
        }
        if st.random_phase_again {
            self.counters.random_origin = self.counters.env_steps;
        }
        Some(advisor)
    }

    /// Whether the next action should be uniformly random (SAC's start phase, which a reset
    /// restarts when `random_phase_again` is set).
    pub fn in_random_phase(&self) -> bool {
        self.counters.env_steps - self.counters.random_origin < self.config().random_steps
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{SacConfig, Transition};
    use selftransfer_policy::ActionScale;
    use tch::Device;

    fn learner() -> Learner {
        let cfg = SacConfig {
            hidden: vec![8],
            batch_size: 4,
            buffer_size: 100,
            update_after: 4,
            random_steps: 6,
            ..SacConfig::default()
        };
        Learner::new(
            cfg,
            1,
            ActionScale::new(vec![-1.0], vec![1.0]),
            9,
            Device::Cpu,
        )
    }

    /// Inserts one transition with observation and action `x`.
    fn step(l: &mut Learner, x: f32, terminated: bool) {
        l.insert(&Transition {
            obs: &[x],
            action: &[x],
            reward: 1.0,
            next_obs: &[x],
            terminated,
        });
    }

    /// Runs `episodes` episodes of 3 steps; returns the episodes at which an advisor appeared.
    fn run(l: &mut Learner, st: &SelfTransferConfig, episodes: u64) -> Vec<u64> {
        let mut switches = Vec::new();
        for _ in 0..episodes {
            for k in 0..3 {
                step(l, k as f32 * 0.3, k == 2);
                l.train_due(false);
            }
            l.end_episode();
            if l.self_transfer_step(st, 9).is_some() {
                switches.push(l.counters.episodes);
            }
        }
        switches
    }

    fn actor_out(l: &Learner) -> Vec<f32> {
        let (mut m, mut s) = (vec![0.0], vec![0.0]);
        l.sac.actor.gaussian_params(&[0.5], &mut m, &mut s);
        vec![m[0], s[0]]
    }

    #[test]
    fn freezes_at_episode_i_and_resets_everything() {
        let mut l = learner();
        let first = actor_out(&l);
        let st = SelfTransferConfig {
            advisor_episodes: 4,
            ..Default::default()
        };
        let before_reset = {
            run(
                &mut l,
                &SelfTransferConfig {
                    advisor_episodes: 0,
                    ..Default::default()
                },
                3,
            );
            actor_out(&l)
        };
        assert_ne!(first, before_reset, "the first agent learned");
        let mut advisor = None;
        for _ in 0..3 {
            l.insert(&Transition {
                obs: &[0.1],
                action: &[0.1],
                reward: 1.0,
                next_obs: &[0.1],
                terminated: true,
            });
            l.train_due(false);
        }
        l.end_episode();
        let trained = actor_out(&l);
        let trained_actor = l.sac.actor.params.flat.copy();
        let trained_critic = l.sac.critic.params.flat.copy();
        let trained_target = l.sac.critic_target.params.flat.copy();
        if let Some(a) = l.self_transfer_step(&st, 9) {
            advisor = Some(a);
        }
        let advisor = advisor.expect("episode 4 = I");
        assert!(
            advisor.params.flat.equal(&trained_actor),
            "the advisor is the old actor, bit for bit"
        );
        assert!(
            !l.sac.actor.params.flat.equal(&trained_actor),
            "actor re-initialised"
        );
        assert!(
            !l.sac.critic.params.flat.equal(&trained_critic),
            "critics re-initialised"
        );
        assert!(
            !l.sac.critic_target.params.flat.equal(&trained_target),
            "targets re-initialised"
        );
        assert!(
            l.sac
                .critic_target
                .params
                .flat
                .equal(&l.sac.critic.params.flat),
            "targets start equal to the critics"
        );
        let (mut m, mut s) = (vec![0.0], vec![0.0]);
        advisor.gaussian_params(&[0.5], &mut m, &mut s);
        assert_eq!(
            vec![m[0], s[0]],
            trained,
            "the advisor acts as the trained actor"
        );
        let fresh = actor_out(&l);
        assert_ne!(fresh, trained);
        assert_ne!(fresh, first, "a fresh seed, not the first initialisation");
        assert_eq!(l.sac.alpha(), 1.0, "temperature re-initialised");
        assert_eq!(l.counters.generation, 1);
        assert_eq!(l.replay.len(), 12, "replay kept by default");
    }

    #[test]
    fn a_cleared_buffer_refills_before_updates_resume() {
        // update_after 4: a reset that clears the buffer after episode 2 (6 steps, 2 updates
        // done) waits for 4 new transitions, then owes one update per step again.
        let mut l = learner();
        let st = SelfTransferConfig {
            advisor_episodes: 2,
            replay: ReplayOnReset::Clear,
            ..Default::default()
        };
        assert_eq!(run(&mut l, &st, 2), [2]);
        assert_eq!((l.counters.env_steps, l.counters.updates), (6, 2));
        assert!(l.replay.is_empty());
        let mut due = Vec::new();
        for k in 0..6 {
            step(&mut l, k as f32 * 0.1, false);
            due.push(l.updates_due());
            l.train_due(false);
        }
        assert_eq!(due, [0, 0, 0, 0, 1, 1]);
        assert_eq!(l.counters.updates, 4);
    }

    #[test]
    fn generations_and_options() {
        let mut l = learner();
        let st = SelfTransferConfig {
            advisor_episodes: 2,
            generations: 3,
            replay: ReplayOnReset::Clear,
            random_phase_again: true,
            same_init: true,
        };
        let first = actor_out(&l);
        assert_eq!(run(&mut l, &st, 10), [2, 4, 6]);
        assert_eq!(l.counters.generation, 3);
        // After the last reset at episode 6: 4 more episodes of 3 steps, all kept.
        assert_eq!(l.replay.len(), 12);
        assert_eq!(l.counters.update_origin.0, 18);
        assert_eq!(l.counters.random_origin, 18);

        let mut l = learner();
        let st = SelfTransferConfig {
            advisor_episodes: 1,
            same_init: true,
            random_phase_again: true,
            ..Default::default()
        };
        run(&mut l, &st, 1);
        assert_eq!(
            actor_out(&l),
            first,
            "--same-init restarts from the first weights"
        );
        assert!(l.in_random_phase(), "the random phase restarts");
    }
}
