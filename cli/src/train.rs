//! `selftransfer train`: the embedded run, one process holding the rollout and the learner.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use selftransfer_actor::{ActionChoice, ActionSelector, ActionSource, Rollout};
use selftransfer_learner::{Learner, Transition, checkpoint};
use selftransfer_policy::intersection::Params;
use selftransfer_policy::{ActionScale, AdvisorPolicy, GaussianActor, parse_device};
use serde::{Deserialize, Serialize};

use crate::config::TrainConfig;
use crate::metrics::{CsvLog, DiagnosticsRow, EpisodeRow, read_rows};
use crate::tensorboard::EventWriter;

/// What the loop keeps beside the learner in a checkpoint.
#[derive(Serialize, Deserialize)]
struct LoopState {
    actor_rng: ChaCha8Rng,
    wall_s: f64,
    next_checkpoint: u64,
}

/// Summary of a finished run.
#[derive(Debug, Serialize)]
pub struct TrainSummary {
    pub episodes: u64,
    pub env_steps: u64,
    pub updates: u64,
    pub last10_mean_return: f64,
    pub wall_s: f64,
    pub steps_per_sec: f64,
}

pub struct RunOptions {
    pub out: PathBuf,
    pub resume: bool,
    pub progress: bool,
}

pub fn run(cfg: &TrainConfig, opts: &RunOptions) -> Result<TrainSummary> {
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

    if cfg.threads > 0 {
        tch::set_num_threads(cfg.threads as i32);
    }
    let device = parse_device(&cfg.device).map_err(anyhow::Error::msg)?;
    let env = selftransfer_envs::make(&cfg.env)?;
    let spec = env.spec().clone();
    let scale = ActionScale::new(
        spec.action_space.low.clone(),
        spec.action_space.high.clone(),
    );
    let mut learner = Learner::new(cfg.sac.clone(), spec.obs_dim(), scale, cfg.seed, device);

    let mut state = LoopState {
        actor_rng: ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x00ac_700a),
        wall_s: 0.0,
        next_checkpoint: cfg.checkpoint_every_steps,
    };
    // The advisor: loaded from a file (advises from the first step), or frozen by Self-Transfer.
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
    let mut resumed_from = None;
    if opts.resume
        && let Some(dir) = checkpoint::latest(&ckpt_root)
    {
        let restored = checkpoint::load(&dir, &mut learner)?;
        state = serde_json::from_value(restored.extra).context("checkpoint's loop state")?;
        if cfg.advisor.is_none() {
            advisor = restored.advisor.map(AdvisorPolicy::Native);
        }
        resumed_from = Some(dir);
    }
    let intersection = cfg.method.intersection().map(|method| Params {
        method,
        candidates: cfg.candidates,
        psi: cfg.psi,
    });
    let self_transfer = intersection.is_some() && cfg.advisor.is_none();
    let counters = learner.counters.clone();
    let keep_episode = |r: &EpisodeRow| r.episode < counters.episodes;
    let keep_update = |r: &DiagnosticsRow| r.update <= counters.updates;
    let mut episodes_log = CsvLog::open(&out.join("metrics.csv"), Some(&keep_episode))?;
    let mut diagnostics_log = CsvLog::open(&out.join("diagnostics.csv"), Some(&keep_update))?;
    let mut tb = EventWriter::create(&out.join("tb"))?;
    let mut recent: Vec<f64> = read_rows::<EpisodeRow>(&out.join("metrics.csv"))
        .unwrap_or_default()
        .into_iter()
        .map(|r| r.episode_return)
        .collect();

    if let Some(dir) = &resumed_from {
        tracing::info!(checkpoint = %dir.display(), steps = counters.env_steps, episodes = counters.episodes, "resumed");
    }
    tracing::info!(env = %cfg.env, method = ?cfg.method, seed = cfg.seed, steps = cfg.steps, out = %out.display(), "training");

    let bar = if opts.progress {
        ProgressBar::new(cfg.steps)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} steps | {msg} (eta {eta})",
        )
        .unwrap(),
    );
    bar.set_position(learner.counters.env_steps);

    let mut rollout = Rollout::new(env, cfg.seed, learner.counters.episodes);
    let mut selector = ActionSelector::new(spec.act_dim());
    let mut advice = EpisodeAdvice::default();
    let started = Instant::now();
    let wall_before = state.wall_s;
    let steps_before = learner.counters.env_steps;
    let diag_every = cfg.diagnostics_every_updates.max(1);

    while learner.counters.env_steps < cfg.steps {
        let choice = match (learner.in_random_phase(), intersection, &advisor) {
            (true, _, _) => ActionChoice::Random,
            (false, Some(params), Some(_)) => ActionChoice::Advised(params),
            _ => ActionChoice::Stochastic,
        };
        let (obs, action) = rollout.obs_and_action_mut();
        let decision = selector.select(
            choice,
            Some(&learner.sac.actor),
            advisor.as_ref(),
            obs,
            &mut state.actor_rng,
            action,
        );
        advice.record(
            decision.source,
            decision.outcome.and_then(|o| o.accepted_index),
        );
        let episode_end = rollout.step(|r| {
            learner.insert(&Transition {
                obs: r.obs,
                action: r.action,
                reward: r.reward as f32,
                next_obs: r.next_obs,
                terminated: r.terminated,
            });
            r.episode_end
        });

        let due = learner.updates_due();
        let updates = learner.counters.updates;
        let want_stats = due > 0 && (updates + due) / diag_every > updates / diag_every;
        if let Some(s) = learner.train_due(want_stats) {
            let c = &learner.counters;
            diagnostics_log.write(&DiagnosticsRow {
                update: c.updates,
                step: c.env_steps,
                critic_loss: s.critic_loss,
                actor_loss: s.actor_loss,
                alpha_loss: s.alpha_loss,
                alpha: s.alpha,
                entropy: s.entropy,
                q_mean: s.q_mean,
            })?;
            tb.scalars(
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
        bar.inc(1);

        if let Some(end) = episode_end {
            learner.end_episode();
            let wall_s = wall_before + started.elapsed().as_secs_f64();
            let c = learner.counters.clone();
            episodes_log.write(&EpisodeRow {
                episode: end.episode,
                step: c.env_steps,
                episode_return: end.episode_return,
                length: end.length,
                wall_s,
                advisor_share: advice.share(),
                mean_accepted_index: advice.mean_accepted_index(),
                advisor_version: c.generation,
            })?;
            advice = EpisodeAdvice::default();
            if self_transfer
                && let Some(frozen) = learner.self_transfer_step(&cfg.self_transfer, cfg.seed)
            {
                tracing::info!(
                    episode = c.episodes,
                    step = c.env_steps,
                    generation = learner.counters.generation,
                    "froze the actor into the advisor and reset the agent"
                );
                advisor = Some(AdvisorPolicy::Native(frozen));
            }
            let sps =
                (c.env_steps - steps_before) as f64 / started.elapsed().as_secs_f64().max(1e-9);
            tb.scalars(
                c.env_steps as i64,
                &[
                    ("charts/episode_return", end.episode_return),
                    ("charts/episode_length", f64::from(end.length)),
                    ("charts/sps", sps),
                ],
            )?;
            recent.push(end.episode_return);
            bar.set_message(format!(
                "ep {} | return {:.1} (last 10: {:.1}) | {:.0} steps/s",
                c.episodes,
                end.episode_return,
                last_mean(&recent, 10),
                sps
            ));

            if c.env_steps >= state.next_checkpoint || c.env_steps >= cfg.steps {
                while state.next_checkpoint <= c.env_steps {
                    state.next_checkpoint += cfg.checkpoint_every_steps.max(1);
                }
                state.wall_s = wall_s;
                save_checkpoint(
                    &ckpt_root,
                    &learner,
                    own_advisor(cfg, &advisor),
                    &state,
                    cfg.keep_checkpoints,
                )?;
                tb.flush()?;
            }
        }
    }
    bar.finish();
    tb.flush()?;

    let wall_s = wall_before + started.elapsed().as_secs_f64();
    learner.sac.actor.save_snapshot(
        &out.join("actor.st"),
        learner.counters.updates,
        &format!("{} {} seed {}", cfg.env, cfg.method.name(), cfg.seed),
    )?;
    if checkpoint::latest(&ckpt_root)
        .is_none_or(|d| !d.ends_with(format!("step-{:010}", learner.counters.env_steps)))
    {
        state.wall_s = wall_s;
        save_checkpoint(
            &ckpt_root,
            &learner,
            own_advisor(cfg, &advisor),
            &state,
            cfg.keep_checkpoints,
        )?;
    }
    plot_run(
        out,
        &format!("{} / {} / seed {}", cfg.env, cfg.method.name(), cfg.seed),
    )?;

    let c = &learner.counters;
    Ok(TrainSummary {
        episodes: c.episodes,
        env_steps: c.env_steps,
        updates: c.updates,
        last10_mean_return: last_mean(&recent, 10),
        wall_s,
        steps_per_sec: (c.env_steps - steps_before) as f64
            / started.elapsed().as_secs_f64().max(1e-9),
    })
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
struct EpisodeAdvice {
    steps: u64,
    advisor_steps: u64,
    accepted: u64,
    accepted_index_sum: f64,
}

impl EpisodeAdvice {
    fn record(&mut self, source: ActionSource, accepted_index: Option<u32>) {
        self.steps += 1;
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
    crate::plot::learning_curve(&tmp, title, &steps, &returns, &switches)?;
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
