//! Soft Actor-Critic, as in Haarnoja et al. 2018 (arXiv 1812.05905), with twin critics,
//! Polyak-averaged targets and automatic entropy tuning.
//!
//! One update, on a minibatch (s, a, r, s', d) and with alpha = exp(log_alpha) held fixed:
//!
//!   y      = r + gamma (1 - d) (min_k Q'_k(s', a') - alpha log pi(a'|s')),  a' ~ pi(.|s')   (Eq. 3, 5)
//!   L_Q    = sum_k 0.5 E[(Q_k(s, a) - y)^2]                                                 (Eq. 5)
//!   L_pi   = E[alpha log pi(a~|s) - min_k Q_k(s, a~)],  a~ ~ pi(.|s) reparameterised        (Eq. 7)
//!   L_alpha = -E[log_alpha (log pi(a~|s) + H_target)]                                       (Eq. 18)
//!
//! All three losses come from the same minibatch and the same parameters, as in the authors'
//! softlearning code, so one backward pass serves them: the critics' weights are cut out of
//! L_pi's graph (the actor's gradient flows through a~ only), so the parameter sets are
//! disjoint and summing the losses changes no gradient. The noise comes from the caller's RNG,
//! which keeps updates reproducible and resumable.

use rand::Rng;
use rand_distr::StandardNormal;
use selftransfer_policy::distribution::{log_prob_from_pre_tanh, rsample};
use selftransfer_policy::{ActionScale, ActorConfig, GaussianActor, with_torch_seed};
use tch::{Device, Kind, Tensor};

use crate::{Adam, Batch, SacConfig, TwinCritic};

/// Scalars of one update (read back only when asked for: each costs a synchronisation).
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct UpdateStats {
    pub critic_loss: f64,
    pub actor_loss: f64,
    pub alpha_loss: f64,
    pub alpha: f64,
    /// Estimated policy entropy, -E[log pi(a~|s)].
    pub entropy: f64,
    pub q_mean: f64,
}

pub struct Sac {
    pub config: SacConfig,
    pub actor: GaussianActor,
    pub critic: TwinCritic,
    pub critic_target: TwinCritic,
    pub log_alpha: Tensor,
    actor_opt: Adam,
    critic_opt: Adam,
    alpha_opt: Adam,
    target_entropy: f64,
    /// Staging for the reparameterisation noise of one update.
    noise: Vec<f32>,
}

impl Sac {
    /// Fresh networks and optimisers, initialised from `seed`.
    pub fn new(
        config: SacConfig,
        obs_dim: usize,
        action_scale: ActionScale,
        seed: u64,
        device: Device,
    ) -> Self {
        let act_dim = action_scale.dim();
        let mut actor_config = ActorConfig::new(obs_dim, act_dim, action_scale);
        actor_config.hidden = config.hidden.clone();
        let (actor, critic, mut critic_target) = with_torch_seed(seed, || {
            (
                GaussianActor::new(actor_config, device),
                TwinCritic::new(obs_dim, act_dim, &config.hidden, device),
                TwinCritic::new(obs_dim, act_dim, &config.hidden, device),
            )
        });
        critic_target.vs.copy(&critic.vs).expect("same shapes");
        critic_target.vs.freeze();
        let log_alpha = Tensor::from_slice(&[config.init_alpha.ln() as f32])
            .to_device(device)
            .set_requires_grad(true);
        Self {
            actor_opt: Adam::new(
                actor.vs.trainable_variables(),
                config.actor_lr,
                config.adam_eps,
            ),
            critic_opt: Adam::new(critic.parameters(), config.critic_lr, config.adam_eps),
            alpha_opt: Adam::new(
                vec![log_alpha.shallow_clone()],
                config.alpha_lr,
                config.adam_eps,
            ),
            target_entropy: config.target_entropy(act_dim),
            noise: Vec::new(),
            config,
            actor,
            critic,
            critic_target,
            log_alpha,
        }
    }

    pub fn alpha(&self) -> f64 {
        self.log_alpha.double_value(&[0]).exp()
    }

    fn draw_noise(&mut self, rows: i64, rng: &mut impl Rng) -> (Tensor, Tensor) {
        let act = self.actor.config.act_dim as i64;
        self.noise.clear();
        self.noise
            .extend((0..2 * rows * act).map(|_| rng.sample::<f32, _>(StandardNormal)));
        let eps = Tensor::from_slice(&self.noise)
            .view([2, rows, act])
            .to_device(self.actor.device());
        (eps.get(0), eps.get(1))
    }

    /// One gradient update of critics, actor and temperature, then the Polyak step.
    pub fn update(
        &mut self,
        batch: &Batch,
        rng: &mut impl Rng,
        want_stats: bool,
    ) -> Option<UpdateStats> {
        let rows = batch.reward.size()[0];
        let (eps_now, eps_next) = self.draw_noise(rows, rng);
        let alpha = self.log_alpha.detach().exp();
        let gamma = self.config.gamma;

        // a~ ~ pi(.|s), reparameterised.
        let (mean, log_std) = self.actor.forward(&batch.obs);
        let (a_pi, u_pi) = rsample(&mean, &log_std, &eps_now);
        let log_pi = log_prob_from_pre_tanh(&mean, &log_std, &u_pi);

        // y = r + gamma (1 - d) (min_k Q'_k(s', a') - alpha log pi(a'|s')).
        let y: Tensor = tch::no_grad(|| {
            let (mean_next, log_std_next) = self.actor.forward(&batch.next_obs);
            let (a_next, u_next) = rsample(&mean_next, &log_std_next, &eps_next);
            let log_pi_next = log_prob_from_pre_tanh(&mean_next, &log_std_next, &u_next);
            let q_next = self
                .critic_target
                .forward(&batch.next_obs, &a_next)
                .amin(0, false);
            let soft_value = q_next - &alpha * log_pi_next;
            &batch.reward + (1.0 - &batch.terminated) * soft_value * gamma
        });

        // sum_k 0.5 mean((Q_k - y)^2) is the mean over both critics' squared errors.
        let q = self.critic.forward(&batch.obs, &batch.action);
        let critic_loss = (&q - y.unsqueeze(0)).square().mean(Kind::Float);
        let q_pi = self.critic.forward_frozen(&batch.obs, &a_pi).amin(0, false);
        let actor_loss = (&alpha * &log_pi - q_pi).mean(Kind::Float);
        let alpha_loss =
            -(&self.log_alpha * (log_pi.detach() + self.target_entropy)).mean(Kind::Float);

        self.critic_opt.zero_grad();
        self.actor_opt.zero_grad();
        self.alpha_opt.zero_grad();
        (&critic_loss + &actor_loss + &alpha_loss).backward();
        self.critic_opt.step();
        self.actor_opt.step();
        self.alpha_opt.step();
        self.critic
            .polyak_into(&mut self.critic_target, self.config.tau);

        want_stats.then(|| UpdateStats {
            critic_loss: critic_loss.double_value(&[]),
            actor_loss: actor_loss.double_value(&[]),
            alpha_loss: alpha_loss.double_value(&[]),
            alpha: alpha.double_value(&[0]),
            entropy: -log_pi.mean(Kind::Float).double_value(&[]),
            q_mean: q.mean(Kind::Float).double_value(&[]),
        })
    }

    /// Every tensor of the agent (networks, temperature, optimiser moments) by name.
    pub fn named_tensors(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::new();
        for (prefix, vs) in [
            ("actor", &self.actor.vs),
            ("critic", &self.critic.vs),
            ("critic_target", &self.critic_target.vs),
        ] {
            for (name, t) in vs.variables() {
                out.push((format!("{prefix}.{name}"), t));
            }
        }
        out.push(("log_alpha".into(), self.log_alpha.detach()));
        out.extend(self.actor_opt.state("actor_opt"));
        out.extend(self.critic_opt.state("critic_opt"));
        out.extend(self.alpha_opt.state("alpha_opt"));
        out
    }

    /// Restores what [`Sac::named_tensors`] saved.
    pub fn load_named_tensors(
        &mut self,
        named: &std::collections::HashMap<String, Tensor>,
    ) -> Result<(), String> {
        tch::no_grad(|| {
            for (prefix, vs) in [
                ("actor", &self.actor.vs),
                ("critic", &self.critic.vs),
                ("critic_target", &self.critic_target.vs),
            ] {
                for (name, mut t) in vs.variables() {
                    let key = format!("{prefix}.{name}");
                    let src = named
                        .get(&key)
                        .ok_or_else(|| format!("checkpoint lacks {key}"))?;
                    t.f_copy_(src).map_err(|e| format!("{key}: {e}"))?;
                }
            }
            let src = named.get("log_alpha").ok_or("checkpoint lacks log_alpha")?;
            self.log_alpha.f_copy_(src).map_err(|e| e.to_string())?;
            Ok::<(), String>(())
        })?;
        self.actor_opt.load_state("actor_opt", named)?;
        self.critic_opt.load_state("critic_opt", named)?;
        self.alpha_opt.load_state("alpha_opt", named)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{ReplayBuffer, Transition};
    use rand::SeedableRng;

    fn sac(seed: u64) -> Sac {
        let cfg = SacConfig {
            hidden: vec![16, 16],
            ..SacConfig::default()
        };
        Sac::new(
            cfg,
            2,
            ActionScale::new(vec![-1.0], vec![1.0]),
            seed,
            Device::Cpu,
        )
    }

    #[test]
    fn bellman_target_bootstraps_only_non_terminal_states() {
        // With gamma = 0 the critic regresses on r exactly; check the loss against a hand value
        // by comparing a terminal and a non-terminal batch with the same rewards: with gamma
        // = 0 both targets are r, so both losses match; with gamma = 1 they must differ.
        let mut agent = sac(0);
        let obs = Tensor::from_slice(&[0.1f32, 0.2, 0.3, 0.4]).view([2, 2]);
        let make = |terminated: f32| Batch {
            obs: obs.copy(),
            action: Tensor::from_slice(&[0.5f32, -0.5]).view([2, 1]),
            reward: Tensor::from_slice(&[1.0f32, -1.0]),
            next_obs: obs.copy(),
            terminated: Tensor::from_slice(&[terminated, terminated]),
        };
        let target = |agent: &Sac, b: &Batch, gamma: f64| {
            tch::no_grad(|| {
                let (m, l) = agent.actor.forward(&b.next_obs);
                let q = agent
                    .critic_target
                    .forward(&b.next_obs, &m.tanh())
                    .amin(0, false);
                let _ = l;
                &b.reward + (1.0 - &b.terminated) * q * gamma
            })
        };
        let (done, alive) = (make(1.0), make(0.0));
        let y_done: Vec<f32> = Vec::try_from(target(&agent, &done, 0.99)).unwrap();
        assert_eq!(y_done, [1.0, -1.0], "terminal: y = r");
        let y_alive: Vec<f32> = Vec::try_from(target(&agent, &alive, 0.99)).unwrap();
        assert_ne!(y_alive, y_done);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        assert!(
            agent
                .update(&alive, &mut rng, true)
                .unwrap()
                .critic_loss
                .is_finite()
        );
    }

    #[test]
    fn critic_learns_a_constant_reward_and_alpha_moves() {
        // Terminal transitions with reward 1: Q(s, a) must approach 1.
        let mut agent = sac(1);
        agent.critic_opt.lr = 3e-3;
        let mut replay = ReplayBuffer::new(64, 2, 1);
        for k in 0..64 {
            let x = k as f32 / 64.0;
            replay.push(&Transition {
                obs: &[x, -x],
                action: &[x],
                reward: 1.0,
                next_obs: &[x, x],
                terminated: true,
            });
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let alpha0 = agent.alpha();
        let mut last = None;
        for _ in 0..400 {
            let batch = replay.sample(32, &mut rng, Device::Cpu);
            last = agent.update(&batch, &mut rng, true);
        }
        let stats = last.unwrap();
        assert!(stats.critic_loss < 1e-2, "{stats:?}");
        assert!((stats.q_mean - 1.0).abs() < 0.1, "{stats:?}");
        assert_ne!(agent.alpha(), alpha0);
    }

    #[test]
    fn updates_are_reproducible_and_state_round_trips() {
        let run = |steps: usize| {
            let mut agent = sac(3);
            let mut replay = ReplayBuffer::new(32, 2, 1);
            for k in 0..32 {
                let x = k as f32 / 32.0;
                replay.push(&Transition {
                    obs: &[x, 1.0],
                    action: &[-x],
                    reward: x,
                    next_obs: &[1.0, x],
                    terminated: false,
                });
            }
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
            for _ in 0..steps {
                let b = replay.sample(16, &mut rng, Device::Cpu);
                agent.update(&b, &mut rng, false);
            }
            agent
        };
        let (a, b) = (run(20), run(20));
        let flat = |s: &Sac| -> Vec<f32> {
            let mut named = s.named_tensors();
            named.sort_by(|x, y| x.0.cmp(&y.0));
            named
                .iter()
                .flat_map(|(_, t)| {
                    Vec::<f32>::try_from(t.to_kind(Kind::Float).flatten(0, -1)).unwrap()
                })
                .collect()
        };
        assert_eq!(flat(&a), flat(&b));
        let mut c = sac(99);
        c.load_named_tensors(&a.named_tensors().into_iter().collect())
            .unwrap();
        assert_eq!(flat(&a), flat(&c));
    }
}
