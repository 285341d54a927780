//! The learner side of a run, built once for every mode: [`Trainer::open`] turns a
//! configuration into the SAC learner, the advisor, the Self-Transfer schedule, the run folder
//! and its checkpoints (resuming from the newest), for the embedded `train`, the learner
//! service and the one-machine cluster alike.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use selftransfer_actor::{ActionChoice, ActionSource};
use selftransfer_policy::intersection::Params;
use selftransfer_policy::{ActionScale, AdvisorPolicy, GaussianActor, parse_device};
use selftransfer_sac::{Learner, checkpoint};
use serde::{Deserialize, Serialize};

use crate::config::TrainConfig;
use crate::files::{CsvLog, DiagnosticsRow, EpisodeRow, EvaluationRow, read_rows};
use crate::tensorboard::EventWriter;

/// The seed of every evaluation's episodes (`eval --seed 100` gives the same episodes).
pub const EVAL_SEED: u64 = 100;

/// What the loop keeps beside the learner in a checkpoint.
#[derive(Serialize, Deserialize)]
pub(crate) struct LoopState {
    pub(crate) actor_rng: ChaCha8Rng,
    wall_s: f64,
    next_checkpoint: u64,
    /// Steps at which the next evaluation is due (0 in checkpoints older than evaluations).
    #[serde(default)]
    next_eval: u64,
}

/// Summary of a finished run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TrainSummary {
    pub episodes: u64,
    pub env_steps: u64,
    pub updates: u64,
    pub last10_mean_return: f64,
    pub wall_s: f64,
    pub steps_per_sec: f64,
    /// Dual Policy Distillation: each learner's own numbers (the fields above are both
    /// learners together, with the mean of the two learners' last-10 returns).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub learners: Vec<TrainSummary>,
}

pub struct RunOptions {
    pub out: PathBuf,
    pub resume: bool,
    pub progress: bool,
}

/// The run folder's logs, each cut back to the checkpoint a run resumes from.
struct RunLogs {
    episodes: CsvLog<EpisodeRow>,
    diagnostics: CsvLog<DiagnosticsRow>,
    evaluations: CsvLog<EvaluationRow>,
    /// The step of the newest evaluation on disk.
    last_eval_step: Option<u64>,
    tb: EventWriter,
    /// Every episode's return so far (for the last-N means).
    recent: Vec<f64>,
}

impl RunLogs {
    fn open(
        out: &Path,
        cfg: &TrainConfig,
        counters: &selftransfer_sac::Counters,
        resumed: bool,
    ) -> Result<Self> {
        let keep_episode = |r: &EpisodeRow| r.episode < counters.episodes;
        let keep_update = |r: &DiagnosticsRow| r.update <= counters.updates;
        let keep_evaluation = |r: &EvaluationRow| r.step <= counters.env_steps;
        let episodes = CsvLog::open(&out.join("metrics.csv"), Some(&keep_episode))?;
        let diagnostics = CsvLog::open(&out.join("diagnostics.csv"), Some(&keep_update))?;
        let evaluations = CsvLog::open(&out.join("evaluations.csv"), Some(&keep_evaluation))?;
        let step = counters.env_steps as i64;
        let mut tb = if resumed {
            EventWriter::resume(&out.join("tb"), step)?
        } else {
            EventWriter::create(&out.join("tb"))?
        };
        tb.text(step, "config", &format!("```toml\n{}\n```", cfg.to_toml()))?;
        Ok(Self {
            episodes,
            diagnostics,
            evaluations,
            last_eval_step: read_rows::<EvaluationRow>(&out.join("evaluations.csv"))
                .unwrap_or_default()
                .last()
                .map(|r| r.step),
            tb,
            recent: read_rows::<EpisodeRow>(&out.join("metrics.csv"))
                .unwrap_or_default()
                .into_iter()
                .map(|r| r.episode_return)
                .collect(),
        })
    }
}

/// The learner side of a run, shared by the embedded `train` loop and the learner service: the
/// SAC learner, the Self-Transfer schedule, the run folder (config, metrics, diagnostics,
/// TensorBoard, checkpoints, plot) and resumption.
pub struct Trainer {
    pub cfg: TrainConfig,
    pub out: PathBuf,
    pub learner: Learner,
    /// The advisor in use: loaded from a file, or frozen by Self-Transfer.
    pub advisor: Option<AdvisorPolicy>,
    pub spec: selftransfer_envs::EnvSpec,
    /// How advised actions are chosen (`None` for plain SAC).
    pub intersection: Option<Params>,
    pub(crate) state: LoopState,
    self_transfer: bool,
    ckpt_root: PathBuf,
    logs: RunLogs,
    started: Instant,
    wall_before: f64,
    steps_before: u64,
    diag_every: u64,
}

impl Trainer {
    /// Creates the run folder (or resumes the run in it) and the learner.
    pub fn open(cfg: &TrainConfig, opts: &RunOptions) -> Result<Self> {
        let out = &opts.out;
        let ckpt_root = out.join("checkpoints");
        if !opts.resume && checkpoint::latest(&ckpt_root).is_some() {
            bail!(
                "{} already holds a run; pass --resume {} to continue it or choose another --out",
                out.display(),
                out.display()
            );
        }
        std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
        selftransfer_policy::io::write_atomic(&out.join("config.toml"), cfg.to_toml().as_bytes())?;

        let mut sac_cfg = cfg.sac.clone();
        selftransfer_sac::set_update_threads(&mut sac_cfg, cfg.threads);
        tracing::info!(
            chains = sac_cfg.chains.name(),
            threads = tch::get_num_threads(),
            gemm = selftransfer_sac::Gemm::current().name(),
            "updates: the policy and critic chains, libtorch threads per chain, f32 products' library"
        );
        let device = parse_device(&cfg.device).map_err(anyhow::Error::msg)?;
        let spec = selftransfer_envs::make(&cfg.env)?.spec().clone();
        let scale = ActionScale::new(
            spec.action_space.low.clone(),
            spec.action_space.high.clone(),
        );
        let mut learner = Learner::new(sac_cfg, spec.obs_dim(), scale, cfg.seed, device);
        if cfg.method == crate::config::Method::Dpd {
            learner.distiller = Some(selftransfer_sac::Distiller::new(
                cfg.dpd.clone(),
                &learner.sac,
            ));
        }

        let mut state = LoopState {
            actor_rng: ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x00ac_700a),
            wall_s: 0.0,
            next_checkpoint: cfg.checkpoint_every_steps,
            next_eval: cfg.eval_every_steps,
        };
        // The advisor: loaded from a file (advises from the first step), or frozen by
        // Self-Transfer.
        let mut advisor = match &cfg.advisor {
            Some(path) => Some(AdvisorPolicy::load(path, spec.obs_dim(), device)?),
            None => None,
        };
        if let Some(a) = &advisor
            && a.act_dim() != spec.act_dim()
        {
            bail!(
                "the advisor has {} action dimensions, {} has {}",
                a.act_dim(),
                cfg.env,
                spec.act_dim()
            );
        }
        let mut restored = false;
        if opts.resume
            && let Some(dir) = checkpoint::latest(&ckpt_root)
        {
            restored = true;
            let restored = checkpoint::load(&dir, &mut learner)?;
            state = serde_json::from_value(restored.extra).context("checkpoint's loop state")?;
            if cfg.advisor.is_none() {
                advisor = restored.advisor.map(AdvisorPolicy::Native);
            }
            let c = &learner.counters;
            tracing::info!(checkpoint = %dir.display(), steps = c.env_steps, episodes = c.episodes, "resumed");
        }
        let intersection = cfg.method.intersection().map(|method| Params {
            method,
            candidates: cfg.candidates,
            psi: cfg.psi,
        });
        let counters = &learner.counters;
        if cfg.eval_every_steps > 0 && state.next_eval <= counters.env_steps {
            state.next_eval =
                (counters.env_steps / cfg.eval_every_steps + 1) * cfg.eval_every_steps;
        }
        let logs = RunLogs::open(out, cfg, counters, restored)?;
        tracing::info!(env = %cfg.env, method = ?cfg.method, seed = cfg.seed, steps = cfg.steps, out = %out.display(), "training");
        Ok(Self {
            cfg: cfg.clone(),
            out: out.clone(),
            wall_before: state.wall_s,
            steps_before: learner.counters.env_steps,
            learner,
            advisor,
            spec,
            intersection,
            state,
            self_transfer: cfg.method.self_transfers() && cfg.advisor.is_none(),
            ckpt_root,
            logs,
            started: Instant::now(),
            diag_every: cfg.diagnostics_every_updates.max(1),
        })
    }

    /// How the next action is chosen: uniformly during the random phase, then advised when
    /// there is an advisor and a method, else by the learner's policy.
    pub fn choice(&self) -> ActionChoice {
        match (
            self.learner.in_random_phase(),
            self.intersection,
            &self.advisor,
        ) {
            (true, _, _) => ActionChoice::Random,
            (false, Some(params), Some(_)) => ActionChoice::Advised(params),
            _ => ActionChoice::Stochastic,
        }
    }

    pub fn done(&self) -> bool {
        self.learner.counters.env_steps >= self.cfg.steps
    }

    /// Runs the gradient updates that the rate limiter says are due, logging diagnostics every
    /// K updates.
    pub fn train_due(&mut self) -> Result<()> {
        let learner = &mut self.learner;
        let due = learner.updates_due();
        let updates = learner.counters.updates;
        let every = self.diag_every;
        let want_stats = due > 0 && (updates + due) / every > updates / every;
        if let Some(s) = learner.train_due(want_stats) {
            let c = &learner.counters;
            self.logs.diagnostics.write(&DiagnosticsRow {
                update: c.updates,
                step: c.env_steps,
                critic_loss: s.critic_loss,
                actor_loss: s.actor_loss,
                alpha_loss: s.alpha_loss,
                alpha: s.alpha,
                entropy: s.entropy,
                q_mean: s.q_mean,
            })?;
            self.logs.tb.scalars(
                c.env_steps as i64,
                &[
                    ("losses/critic", s.critic_loss),
                    ("losses/actor", s.actor_loss),
                    ("losses/alpha", s.alpha_loss),
                    ("charts/alpha", s.alpha),
                    ("charts/entropy", s.entropy),
                    ("charts/q_mean", s.q_mean),
                ],
            )?;
        }
        Ok(())
    }

    pub fn steps_per_sec(&self) -> f64 {
        (self.learner.counters.env_steps - self.steps_before) as f64
            / self.started.elapsed().as_secs_f64().max(1e-9)
    }

    /// Seconds of training in this run folder, earlier sessions included.
    pub fn wall_s(&self) -> f64 {
        self.wall_before + self.started.elapsed().as_secs_f64()
    }

    pub fn last_mean_return(&self, n: usize) -> f64 {
        last_mean(&self.logs.recent, n)
    }

    /// Books a finished episode: its metrics row, the Self-Transfer step (returns true when
    /// the actor was just frozen into a new advisor, now in `self.advisor`) and a checkpoint
    /// when one is due.
    pub fn end_episode(
        &mut self,
        episode_return: f64,
        length: u32,
        terminated: bool,
        advice: &EpisodeAdvice,
    ) -> Result<bool> {
        let episode = self.learner.counters.episodes;
        self.learner.end_episode();
        let wall_s = self.wall_before + self.started.elapsed().as_secs_f64();
        let c = self.learner.counters.clone();
        self.logs.episodes.write(&EpisodeRow {
            episode,
            step: c.env_steps,
            episode_return,
            length,
            wall_s,
            advisor_share: advice.share(),
            mean_accepted_index: advice.mean_accepted_index(),
            argmax_share: advice.argmax_share(),
            advisor_version: c.generation,
            learner: 0,
            terminated,
            truncated: !terminated,
        })?;
        let mut switched = false;
        if self.self_transfer
            && let Some(frozen) = self
                .learner
                .self_transfer_step(&self.cfg.self_transfer, self.cfg.seed)
        {
            tracing::info!(
                episode = c.episodes,
                step = c.env_steps,
                generation = self.learner.counters.generation,
                "froze the actor into the advisor and reset the agent"
            );
            self.advisor = Some(AdvisorPolicy::Native(frozen));
            switched = true;
            self.logs.tb.text(
                c.env_steps as i64,
                "self_transfer",
                &format!(
                    "Froze the actor into advisor {} after episode {} (step {}); the agent was \
                     re-initialised.",
                    self.learner.counters.generation, c.episodes, c.env_steps
                ),
            )?;
        }
        let sps = self.steps_per_sec();
        let mut scalars = vec![
            ("charts/episode_return", episode_return),
            ("charts/episode_length", f64::from(length)),
            ("charts/sps", sps),
            ("charts/advisor_share", advice.share()),
            // The Self-Transfer generation: a step up marks the switch to a new advisor.
            ("charts/advisor_version", f64::from(c.generation)),
        ];
        if let Some(index) = advice.mean_accepted_index() {
            scalars.push(("charts/mean_accepted_index", index));
        }
        if let Some(share) = advice.argmax_share() {
            scalars.push(("charts/argmax_share", share));
        }
        self.logs.tb.scalars(c.env_steps as i64, &scalars)?;
        self.logs.recent.push(episode_return);
        self.evaluate_if_due()?;
        if c.env_steps >= self.state.next_checkpoint || c.env_steps >= self.cfg.steps {
            while self.state.next_checkpoint <= c.env_steps {
                self.state.next_checkpoint += self.cfg.checkpoint_every_steps.max(1);
            }
            self.state.wall_s = wall_s;
            self.checkpoint()?;
            self.logs.tb.flush()?;
        }
        Ok(switched)
    }

    /// The learner's deterministic evaluation (its mean action, no advisor) when one is due:
    /// `eval_episodes` episodes at the seeds of `eval --seed 100`, one row of
    /// `evaluations.csv`.
    fn evaluate_if_due(&mut self) -> Result<()> {
        let every = self.cfg.eval_every_steps;
        let c = &self.learner.counters;
        if every == 0 || c.env_steps < self.state.next_eval {
            return Ok(());
        }
        let (step, episode) = (c.env_steps, c.episodes);
        self.state.next_eval = (step / every + 1) * every;
        let env = selftransfer_envs::make(&self.cfg.env)?;
        let summary = selftransfer_actor::evaluate(
            env,
            Some(&self.learner.sac.actor),
            ActionChoice::Deterministic,
            self.cfg.eval_episodes,
            EVAL_SEED,
        );
        let returns: Vec<String> = summary.returns.iter().map(f64::to_string).collect();
        self.logs.evaluations.write(&EvaluationRow {
            step,
            episode,
            mean_return: summary.mean_return,
            std_return: summary.std_return,
            mean_length: summary.mean_length,
            episodes: summary.episodes,
            returns: returns.join(";"),
        })?;
        self.logs.tb.scalars(
            step as i64,
            &[
                ("eval/mean_return", summary.mean_return),
                ("eval/mean_length", summary.mean_length),
            ],
        )?;
        self.logs.last_eval_step = Some(step);
        tracing::info!(
            step,
            mean_return = summary.mean_return,
            "evaluated the learner's actor"
        );
        Ok(())
    }

    fn checkpoint(&self) -> Result<()> {
        save_checkpoint(
            &self.ckpt_root,
            &self.learner,
            own_advisor(&self.cfg, &self.advisor),
            &self.state,
            self.cfg.keep_checkpoints,
        )
    }

    /// Writes the final actor, its last evaluation (when evaluations are on and none ran at
    /// this step), a last checkpoint (unless one was just written) and the plot.
    pub fn finish(&mut self) -> Result<TrainSummary> {
        if self.cfg.eval_every_steps > 0 {
            // Due now, so that the run's last evaluation is at its last step.
            self.state.next_eval = self.state.next_eval.min(self.learner.counters.env_steps);
            if self.logs.last_eval_step != Some(self.learner.counters.env_steps) {
                self.evaluate_if_due()?;
            }
        }
        self.logs.tb.flush()?;
        let cfg = self.cfg.clone();
        let wall_s = self.wall_before + self.started.elapsed().as_secs_f64();
        self.learner.sac.actor.save_snapshot(
            &self.out.join("actor.st"),
            self.learner.counters.updates,
            &format!("{} {} seed {}", cfg.env, cfg.method.name(), cfg.seed),
        )?;
        let steps = self.learner.counters.env_steps;
        if checkpoint::latest(&self.ckpt_root)
            .is_none_or(|d| !d.ends_with(format!("step-{steps:010}")))
        {
            self.state.wall_s = wall_s;
            self.checkpoint()?;
        }
        plot_run(
            &self.out,
            &format!("{} / {} / seed {}", cfg.env, cfg.method.name(), cfg.seed),
        )?;
        let c = &self.learner.counters;
        Ok(TrainSummary {
            episodes: c.episodes,
            env_steps: c.env_steps,
            updates: c.updates,
            last10_mean_return: last_mean(&self.logs.recent, 10),
            wall_s,
            steps_per_sec: self.steps_per_sec(),
            learners: Vec::new(),
        })
    }
}

fn save_checkpoint(
    root: &Path,
    learner: &Learner,
    advisor: Option<&GaussianActor>,
    state: &LoopState,
    keep: usize,
) -> Result<()> {
    checkpoint::save(root, learner, advisor, serde_json::to_value(state)?, keep)?;
    Ok(())
}

/// The advisor that checkpoints must keep: one frozen by Self-Transfer (an advisor loaded from
/// a file is loaded again from its path on resume).
fn own_advisor<'a>(
    cfg: &TrainConfig,
    advisor: &'a Option<AdvisorPolicy>,
) -> Option<&'a GaussianActor> {
    match advisor {
        Some(AdvisorPolicy::Native(a)) if cfg.advisor.is_none() => Some(a),
        _ => None,
    }
}

/// Per-episode record of how actions were chosen.
#[derive(Default)]
pub struct EpisodeAdvice {
    steps: u64,
    advisor_steps: u64,
    accepted: u64,
    accepted_index_sum: f64,
    accepted_argmax: u64,
}

impl EpisodeAdvice {
    pub fn record(&mut self, source: ActionSource, accepted_index: Option<u32>, argmax: bool) {
        self.steps += 1;
        self.accepted_argmax += u64::from(argmax && accepted_index.is_some());
        if source == ActionSource::Advisor {
            self.advisor_steps += 1;
        }
        if let Some(i) = accepted_index {
            self.accepted += 1;
            self.accepted_index_sum += f64::from(i);
        }
    }
    fn share(&self) -> f64 {
        if self.steps == 0 {
            0.0
        } else {
            self.advisor_steps as f64 / self.steps as f64
        }
    }
    /// Of the accepted candidates, the share that were the learner's most likely of the N.
    fn argmax_share(&self) -> Option<f64> {
        (self.accepted > 0).then(|| self.accepted_argmax as f64 / self.accepted as f64)
    }
    fn mean_accepted_index(&self) -> Option<f64> {
        (self.accepted > 0).then(|| self.accepted_index_sum / self.accepted as f64)
    }
}

/// Draws `learning_curve.png` from the run's `metrics.csv`.
pub fn plot_run(out: &Path, title: &str) -> Result<()> {
    let rows: Vec<EpisodeRow> = read_rows(&out.join("metrics.csv"))?;
    let steps: Vec<f64> = rows.iter().map(|r| r.step as f64).collect();
    let returns: Vec<f64> = rows.iter().map(|r| r.episode_return).collect();
    // Vertical lines where the advisor changed (the Self-Transfer switch).
    let switches: Vec<f64> = rows
        .windows(2)
        .filter(|w| w[1].advisor_version != w[0].advisor_version)
        .map(|w| w[0].step as f64)
        .collect();
    let tmp = out.join("learning_curve.tmp.png");
    selftransfer_render::chart::learning_curve(&tmp, title, &steps, &returns, &switches)?;
    std::fs::rename(&tmp, out.join("learning_curve.png"))?;
    Ok(())
}

fn last_mean(values: &[f64], n: usize) -> f64 {
    let tail = &values[values.len().saturating_sub(n)..];
    if tail.is_empty() {
        f64::NAN
    } else {
        tail.iter().sum::<f64>() / tail.len() as f64
    }
}
