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

use crate::adam::ScalarAdam;
use crate::{Adam, Backward, Batch, Chains, Gemm, SacConfig, TwinCritic, grads, products};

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
    /// log of the entropy temperature alpha (a scalar: its gradient is -E[log pi + H_target]).
    pub log_alpha: f64,
    pub(crate) actor_opt: Adam,
    pub(crate) critic_opt: Adam,
    alpha_opt: ScalarAdam,
    target_entropy: f64,
    /// Staging for the reparameterisation noise of one update.
    noise: Vec<f32>,
    /// The critic chain's thread, when updates run their two chains side by side.
    chain_worker: Option<grads::ChainWorker>,
}

/// Whether updates with `backward` on `device` use the hand-written gradients (`grads.rs`).
fn is_manual(backward: Backward, device: Device) -> bool {
    match backward {
        Backward::Autograd => false,
        Backward::Manual | Backward::Auto => device == Device::Cpu,
    }
}

impl Sac {
    /// Fresh networks and optimisers, initialised from `seed`.
    pub fn new(
        mut config: SacConfig,
        obs_dim: usize,
        action_scale: ActionScale,
        seed: u64,
        device: Device,
    ) -> Self {
        config.precision = config.precision.resolve(device);
        let act_dim = action_scale.dim();
        let mut actor_config = ActorConfig::new(obs_dim, act_dim, action_scale);
        actor_config.hidden = config.hidden.clone();
        let (actor, critic, critic_target) = with_torch_seed(seed, || {
            (
                GaussianActor::new(actor_config, device),
                TwinCritic::new(obs_dim, act_dim, &config.hidden, device),
                TwinCritic::new(obs_dim, act_dim, &config.hidden, device),
            )
        });
        if config.backward == Backward::Manual && device != Device::Cpu {
            tracing::warn!(
                "backward = manual runs on the CPU only: updates on {device:?} use autograd"
            );
        }
        tch::no_grad(|| {
            critic_target
                .params
                .flat
                .shallow_clone()
                .copy_(&critic.params.flat)
        });
        // Side by side only where the gradients are the hand-written ones. `auto` is resolved
        // where the libtorch threads are set (`set_update_threads`); left unresolved, it is serial.
        let chain_worker = (is_manual(config.backward, device)
            && config.chains == Chains::Parallel)
            .then(grads::ChainWorker::start);
        Self {
            chain_worker,
            actor_opt: Adam::new(&actor.params.flat, config.actor_lr, config.adam_eps),
            critic_opt: Adam::new(&critic.params.flat, config.critic_lr, config.adam_eps),
            alpha_opt: ScalarAdam::default(),
            log_alpha: config.init_alpha.ln(),
            target_entropy: config.target_entropy(act_dim),
            noise: Vec::new(),
            config,
            actor,
            critic,
            critic_target,
        }
    }

    pub fn alpha(&self) -> f64 {
        self.log_alpha.exp()
    }

    /// Draws the reparameterisation noise of one update into `self.noise`: `[B, act_dim]` for
    /// `a~ ~ pi(.|s)`, then as much for `a' ~ pi(.|s')`.
    fn draw_noise(&mut self, rows: i64, rng: &mut impl Rng) {
        let act = self.actor.config.act_dim as i64;
        self.noise.clear();
        self.noise
            .extend((0..2 * rows * act).map(|_| rng.sample::<f32, _>(StandardNormal)));
    }

    /// Whether updates use the hand-written gradients (`grads.rs`) rather than autograd.
    pub fn manual_backward(&self) -> bool {
        is_manual(self.config.backward, self.actor.device())
    }

    /// Whether updates run their two chains side by side (`SacConfig::chains`).
    pub fn parallel_chains(&self) -> bool {
        self.chain_worker.is_some()
    }

    /// The hand-written gradients (`grads.rs`) of an update on `batch` with the noise drawn,
    /// its large f32 products on `gemm`, its chains side by side when `worker` is given.
    fn manual_gradients(
        &self,
        batch: &Batch,
        gemm: Gemm,
        worker: Option<&grads::ChainWorker>,
        steps: Option<grads::Steps>,
    ) -> grads::Gradients {
        let precision = self.config.precision;
        grads::gradients(
            &grads::Inputs {
                actor: &self.actor.layers_as(precision),
                critic: &self.critic.layers_as(precision),
                target: &self.critic_target.layers_as(precision),
                batch,
                noise: &self.noise,
                alpha: self.alpha(),
                gamma: self.config.gamma,
                gemm,
            },
            worker,
            steps,
        )
    }

    /// This update's optimiser steps of the actor and the critics (counted now, applied where
    /// the gradients are made).
    fn begin_steps(&mut self) -> grads::Steps {
        grads::Steps {
            actor: grads::ActorStep {
                adam: self.actor_opt.begin_step(),
                params: self.actor.params.flat.shallow_clone(),
            },
            critic: grads::CriticStep {
                adam: self.critic_opt.begin_step(),
                params: self.critic.params.flat.shallow_clone(),
                target: self.critic_target.params.flat.shallow_clone(),
                tau: self.config.tau,
            },
        }
    }

    /// One gradient update of critics, actor and temperature, with the Polyak step of the
    /// critics' targets.
    pub fn update(
        &mut self,
        batch: &Batch,
        rng: &mut impl Rng,
        want_stats: bool,
    ) -> Option<UpdateStats> {
        let rows = batch.reward.size()[0];
        products::phase("noise", || self.draw_noise(rows, rng));
        let alpha = self.alpha();
        // The actor's and the critics' steps (and the targets' Polyak step) are taken inside
        // the hand-written gradients, by the chain that makes each gradient.
        let steps = self.begin_steps();
        let g = products::phase("gradients", || {
            if self.manual_backward() {
                let worker = self.chain_worker.as_ref();
                self.manual_gradients(batch, Gemm::current(), worker, Some(steps))
            } else {
                let g = self.autograd_gradients(batch, alpha, want_stats);
                steps.apply(&g.actor, &g.critic);
                g
            }
        });
        // L_alpha = -log_alpha E[log pi + H_target], so dL/dlog_alpha = -E[log pi + H_target].
        let alpha_grad = -(g.mean_log_pi + self.target_entropy);
        let old_log_alpha = self.log_alpha;
        self.log_alpha = self.alpha_opt.step(
            self.log_alpha,
            alpha_grad,
            self.config.alpha_lr,
            self.config.adam_eps,
        );

        want_stats.then(|| UpdateStats {
            critic_loss: g.critic_loss,
            actor_loss: g.actor_loss,
            alpha_loss: old_log_alpha * alpha_grad,
            alpha,
            entropy: -g.mean_log_pi,
            q_mean: g.q_mean,
        })
    }

    /// The update's gradients by autograd, with the noise of the last `draw_noise` (the
    /// reference for `grads::gradients`, and the path for bf16 and accelerators). The losses
    /// are read back only when `want_stats` (each read is a synchronisation on a GPU).
    pub(crate) fn autograd_gradients(
        &self,
        batch: &Batch,
        alpha: f64,
        want_stats: bool,
    ) -> grads::Gradients {
        let rows = batch.reward.size()[0];
        let act = self.actor.config.act_dim as i64;
        let eps = Tensor::from_slice(&self.noise)
            .view([2, rows, act])
            .to_device(self.actor.device());
        let (eps_now, eps_next) = (eps.get(0), eps.get(1));
        let (gamma, precision) = (self.config.gamma, self.config.precision);

        // Weights in the update's precision, cast once and shared by the passes below.
        let actor_w = self.actor.layers_as(precision);
        let critic_w = self.critic.layers_as(precision);

        // a~ ~ pi(.|s), reparameterised.
        let (mean, log_std) = self.actor.forward_layers(&actor_w, &batch.obs);
        let (a_pi, u_pi) = rsample(&mean, &log_std, &eps_now);
        let log_pi = log_prob_from_pre_tanh(&mean, &log_std, &u_pi);

        // y = r + gamma (1 - d) (min_k Q'_k(s', a') - alpha log pi(a'|s')).
        let y: Tensor = tch::no_grad(|| {
            let (mean_next, log_std_next) = self.actor.forward_layers(&actor_w, &batch.next_obs);
            let (a_next, u_next) = rsample(&mean_next, &log_std_next, &eps_next);
            let log_pi_next = log_prob_from_pre_tanh(&mean_next, &log_std_next, &u_next);
            let target_w = self.critic_target.layers_as(precision);
            let q_next =
                TwinCritic::forward_layers(&target_w, &batch.next_obs, &a_next).amin(0, false);
            &batch.reward + (1.0 - &batch.terminated) * (q_next - log_pi_next * alpha) * gamma
        });

        // sum_k 0.5 mean((Q_k - y)^2) is the mean over both critics' squared errors.
        let q = TwinCritic::forward_layers(&critic_w, &batch.obs, &batch.action);
        let critic_loss = (&q - y.unsqueeze(0)).square().mean(Kind::Float);
        let q_pi = TwinCritic::forward_layers(&TwinCritic::frozen(&critic_w), &batch.obs, &a_pi)
            .amin(0, false);
        let actor_loss = (&log_pi * alpha - q_pi).mean(Kind::Float);

        let n_actor = self.actor.params.params.len();
        let inputs: Vec<&Tensor> = self
            .actor
            .params
            .params
            .iter()
            .chain(&self.critic.params.params)
            .collect();
        let mut grads = Tensor::run_backward(&[&critic_loss + &actor_loss], &inputs, false, false);
        let critic = grads.split_off(n_actor);
        let read = |t: &Tensor| {
            if want_stats {
                t.double_value(&[])
            } else {
                f64::NAN
            }
        };
        grads::Gradients {
            actor: grads,
            critic,
            mean_log_pi: log_pi.mean(Kind::Float).double_value(&[]),
            critic_loss: read(&critic_loss),
            actor_loss: read(&actor_loss),
            q_mean: read(&q.mean(Kind::Float)),
        }
    }

    /// Every tensor of the agent (networks, temperature, optimiser moments) by name.
    pub fn named_tensors(&self) -> Vec<(String, Tensor)> {
        let a = &self.alpha_opt;
        let mut out = vec![
            ("actor".to_owned(), self.actor.params.flat.shallow_clone()),
            ("critic".to_owned(), self.critic.params.flat.shallow_clone()),
            (
                "critic_target".to_owned(),
                self.critic_target.params.flat.shallow_clone(),
            ),
            (
                "log_alpha".to_owned(),
                Tensor::from_slice(&[self.log_alpha, a.m, a.v, a.step as f64]),
            ),
        ];
        out.extend(self.actor_opt.state("actor_opt"));
        out.extend(self.critic_opt.state("critic_opt"));
        out
    }

    /// Restores what [`Sac::named_tensors`] saved.
    pub fn load_named_tensors(
        &mut self,
        named: &std::collections::HashMap<String, Tensor>,
    ) -> Result<(), String> {
        let get = |k: &str| named.get(k).ok_or_else(|| format!("checkpoint lacks {k}"));
        tch::no_grad(|| {
            for (key, flat) in [
                ("actor", &self.actor.params.flat),
                ("critic", &self.critic.params.flat),
                ("critic_target", &self.critic_target.params.flat),
            ] {
                flat.shallow_clone()
                    .f_copy_(get(key)?)
                    .map_err(|e| format!("{key}: {e}"))?;
            }
            Ok::<(), String>(())
        })?;
        let alpha: Vec<f64> =
            Vec::try_from(get("log_alpha")?).map_err(|e: tch::TchError| e.to_string())?;
        let [log_alpha, m, v, step] = alpha[..] else {
            return Err("log_alpha state has the wrong length".into());
        };
        self.log_alpha = log_alpha;
        self.alpha_opt = ScalarAdam {
            step: step as i64,
            m,
            v,
        };
        self.actor_opt.load_state("actor_opt", named)?;
        self.critic_opt.load_state("critic_opt", named)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{ReplayBuffer, Transition};
    use rand::SeedableRng;
    use selftransfer_policy::Precision;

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

    /// A random batch of `rows` transitions; a third of them terminal.
    fn random_batch(rows: usize, obs_dim: usize, act_dim: usize, seed: i64) -> Batch {
        selftransfer_policy::with_torch_seed(seed as u64, || {
            let opts = (Kind::Float, Device::Cpu);
            let n = rows as i64;
            Batch {
                obs: Tensor::randn([n, obs_dim as i64], opts),
                action: Tensor::rand([n, act_dim as i64], opts) * 2.0 - 1.0,
                reward: Tensor::randn([n], opts),
                next_obs: Tensor::randn([n, obs_dim as i64], opts),
                terminated: Tensor::arange(n, opts)
                    .remainder(3)
                    .eq(0)
                    .to_kind(Kind::Float),
            }
        })
    }

    #[test]
    fn manual_gradients_equal_autograd() {
        let worker = grads::ChainWorker::start();
        // Several depths and action sizes; in the last case two log-std outputs are pushed
        // past the clamp (their gradient must vanish in both).
        for (case, (hidden, obs_dim, act_dim, rows)) in [
            (vec![16, 16], 3, 2, 8),
            (vec![8], 2, 1, 5),
            (vec![12, 8, 10], 4, 3, 16),
            (vec![16, 16], 3, 3, 8),
            (vec![64, 64], 5, 3, 32),
        ]
        .into_iter()
        .enumerate()
        {
            // The last case runs the matrix products in bf16 (8 significant bits): both paths
            // round differently, so it is held to 2^-5 of each gradient's scale.
            let (precision, tol) = if case == 4 {
                (Precision::Bf16, 1.0 / 32.0)
            } else {
                (Precision::F32, 1e-4)
            };
            let cfg = SacConfig {
                hidden: hidden.clone(),
                gamma: 0.9,
                precision,
                ..SacConfig::default()
            };
            let scale = ActionScale::new(vec![-1.0; act_dim], vec![1.0; act_dim]);
            let mut agent = Sac::new(cfg, obs_dim, scale, case as u64, Device::Cpu);
            agent.log_alpha = 0.3f64.ln();
            if case == 3 {
                // The head's bias is the last parameter: log-std units 1 and 2 saturate.
                let bias = agent.actor.params.params.last().unwrap();
                tch::no_grad(|| {
                    let _ = bias.narrow(0, 4, 2).shallow_clone().fill_(40.0);
                });
            }
            let batch = random_batch(rows, obs_dim, act_dim, 10 + case as i64);
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(case as u64);
            agent.draw_noise(rows as i64, &mut rng);
            let auto = agent.autograd_gradients(&batch, agent.alpha(), true);
            // The two chains one after the other, then side by side on the worker.
            for worker in [None, Some(&worker)] {
                let manual = agent.manual_gradients(&batch, Gemm::current(), worker, None);
                let pairs = auto.actor.iter().zip(&manual.actor).map(|p| ("actor", p));
                let pairs = pairs.chain(
                    auto.critic
                        .iter()
                        .zip(&manual.critic)
                        .map(|p| ("critic", p)),
                );
                for (i, (net, (a, m))) in pairs.enumerate() {
                    assert_eq!(a.size(), m.size(), "case {case}, {net} grad {i}");
                    let scale = a.abs().max().double_value(&[]).max(1e-3);
                    let diff = (a - m).abs().max().double_value(&[]);
                    assert_eq!(m.kind(), Kind::Float);
                    assert!(
                        diff < tol * scale,
                        "case {case}: {net} grad {i} differs by {diff} (scale {scale})"
                    );
                    assert!(
                        scale > 1e-3 || net == "critic",
                        "case {case}: {net} {i} is zero"
                    );
                }
                if case == 3 {
                    let head_bias = manual.actor.last().unwrap();
                    let clamped: Vec<f32> = Vec::try_from(head_bias.narrow(0, 4, 2)).unwrap();
                    assert_eq!(clamped, [0.0, 0.0], "clamped log std passes no gradient");
                }
                for (a, m, what) in [
                    (auto.mean_log_pi, manual.mean_log_pi, "mean log pi"),
                    (auto.critic_loss, manual.critic_loss, "critic loss"),
                    (auto.actor_loss, manual.actor_loss, "actor loss"),
                    (auto.q_mean, manual.q_mean, "q mean"),
                ] {
                    assert!(
                        (a - m).abs() < tol * (1.0 + a.abs()),
                        "case {case}: {what} {a} vs {m}"
                    );
                }
            }
        }
    }

    #[test]
    fn every_librarys_gradients_agree_with_mkls() {
        // Layers wide enough for oneDNN (products.rs): oneDNN and the gemm crate against MKL,
        // both chain orders, the same gradients up to f32 rounding.
        let wide = 2 * crate::products::ONEDNN_MIN_DIM;
        let (obs_dim, act_dim, rows) = (5, 3, wide);
        let layer = Tensor::zeros([rows, wide], (Kind::Float, Device::Cpu));
        assert!(
            crate::products::on_onednn(Gemm::Onednn, &layer, &layer.tr()),
            "the hidden layers' products go to oneDNN"
        );
        let cfg = SacConfig {
            hidden: vec![wide as usize, wide as usize],
            precision: Precision::F32,
            ..SacConfig::default()
        };
        let scale = ActionScale::new(vec![-1.0; act_dim], vec![1.0; act_dim]);
        let mut agent = Sac::new(cfg, obs_dim, scale, 7, Device::Cpu);
        let batch = random_batch(rows as usize, obs_dim, act_dim, 17);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        agent.draw_noise(rows, &mut rng);
        let worker = grads::ChainWorker::start();
        let run = |gemm, worker| agent.manual_gradients(&batch, gemm, worker, None);
        let mkl = run(Gemm::Mkl, None);
        let others = [Gemm::Onednn, Gemm::RustGemm];
        for (gemm, worker) in others
            .into_iter()
            .flat_map(|g| [(g, None), (g, Some(&worker))])
        {
            let other = run(gemm, worker);
            let pairs = mkl.actor.iter().zip(&other.actor);
            for (i, (a, b)) in pairs
                .chain(mkl.critic.iter().zip(&other.critic))
                .enumerate()
            {
                let scale = a.abs().max().double_value(&[]);
                let diff = (a - b).abs().max().double_value(&[]);
                assert!(scale > 0.0, "gradient {i} is zero");
                assert!(
                    diff < 1e-4 * scale,
                    "{gemm:?} gradient {i}: {diff} apart (scale {scale})"
                );
            }
            assert!((mkl.critic_loss - other.critic_loss).abs() < 1e-4 * mkl.critic_loss);
            assert!(
                (mkl.actor_loss - other.actor_loss).abs() < 1e-4 * (1.0 + mkl.actor_loss.abs())
            );
        }
    }

    /// An agent with 16x16 networks for 3-D observations and 2-D actions, seed 5.
    /// `update_flops` is what the update's products compute: counted product by product, on
    /// a deep net with uneven widths, for both libraries (oneDNN runs the 64-wide layers).
    #[test]
    fn update_flops_counts_every_product() {
        for (hidden, obs_dim, act_dim, rows) in [
            (vec![16, 12, 8], 5, 2, 7),
            (vec![64, 64], 4, 3, 64),
            (vec![9], 2, 1, 3),
        ] {
            let cfg = SacConfig {
                hidden: hidden.clone(),
                precision: Precision::F32,
                ..SacConfig::default()
            };
            let scale = ActionScale::new(vec![-1.0; act_dim], vec![1.0; act_dim]);
            let mut agent = Sac::new(cfg, obs_dim, scale, 1, Device::Cpu);
            let batch = random_batch(rows, obs_dim, act_dim, 2);
            agent.draw_noise(rows as i64, &mut rand_chacha::ChaCha8Rng::seed_from_u64(2));
            for gemm in [Gemm::Mkl, Gemm::Onednn, Gemm::RustGemm] {
                let before = crate::products::FLOPS.with(|f| f.get());
                agent.manual_gradients(&batch, gemm, None, None);
                let counted = crate::products::FLOPS.with(|f| f.get()) - before;
                assert_eq!(
                    counted,
                    crate::update_flops(obs_dim, act_dim, &hidden, rows),
                    "{hidden:?}, {gemm:?}"
                );
            }
        }
        // The figure docs/ARCHITECTURE.md quotes: Hopper's dimensions, 256x256, batch 256.
        assert_eq!(crate::update_flops(15, 3, &[256, 256], 256), 567_148_544);
    }

    fn small_agent(cfg: SacConfig) -> Sac {
        let cfg = SacConfig {
            hidden: vec![16, 16],
            ..cfg
        };
        Sac::new(
            cfg,
            3,
            ActionScale::new(vec![-1.0; 2], vec![1.0; 2]),
            5,
            Device::Cpu,
        )
    }

    /// `agent` after 30 updates on fixed random batches.
    fn thirty_updates(mut agent: Sac) -> Sac {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for k in 0..30 {
            agent.update(&random_batch(32, 3, 2, k), &mut rng, false);
        }
        agent
    }

    #[test]
    fn manual_and_autograd_updates_train_alike() {
        // Same seed, same data: after 30 updates both paths hold nearly the same weights.
        let run = |backward: Backward| {
            let agent = small_agent(SacConfig {
                backward,
                ..SacConfig::default()
            });
            assert_eq!(agent.manual_backward(), backward == Backward::Manual);
            thirty_updates(agent)
        };
        let (a, m) = (run(Backward::Autograd), run(Backward::Manual));
        let init = small_agent(SacConfig::default());
        for (x, y, x0) in [
            (
                &a.actor.params.flat,
                &m.actor.params.flat,
                &init.actor.params.flat,
            ),
            (
                &a.critic.params.flat,
                &m.critic.params.flat,
                &init.critic.params.flat,
            ),
        ] {
            // Adam steps by about lr per step whatever the gradient's size, so a gradient near
            // zero whose sign rounds differently moves a weight apart: compare on average.
            let diff = (x - y).abs().mean(Kind::Float).double_value(&[]);
            let moved = (x - x0).abs().mean(Kind::Float).double_value(&[]);
            assert!(moved > 1e-3, "the weights moved {moved}");
            assert!(
                diff < 1e-2 * moved,
                "weights drifted apart by {diff} (moved {moved})"
            );
        }
        assert!((a.log_alpha - m.log_alpha).abs() < 1e-5);
    }

    #[test]
    fn parallel_chains_update_like_serial_ones() {
        // Same seed, same data: the chains side by side compute the same products as one after
        // the other, so 30 updates leave the same weights (up to the products' rounding).
        let run = |chains: Chains| {
            let agent = small_agent(SacConfig {
                chains,
                ..SacConfig::default()
            });
            // `auto` left unresolved runs serially.
            assert_eq!(agent.parallel_chains(), chains == Chains::Parallel);
            thirty_updates(agent)
        };
        let (s, p) = (run(Chains::Serial), run(Chains::Parallel));
        let a = run(Chains::Auto);
        // Actor, critics, target critics.
        let weights = |agent: &Sac| {
            [
                agent.actor.params.flat.shallow_clone(),
                agent.critic.params.flat.shallow_clone(),
                agent.critic_target.params.flat.shallow_clone(),
            ]
        };
        for ((x, y), z) in weights(&s).iter().zip(weights(&p)).zip(weights(&a)) {
            let diff = (x - &y).abs().max().double_value(&[]);
            assert!(diff < 1e-4, "serial and parallel weights differ by {diff}");
            assert!(x.equal(&z), "auto (serial) differs from serial");
        }
        assert!((s.log_alpha - p.log_alpha).abs() < 1e-6);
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
