//! The resolved configuration of a training run: preset, then the `--config` TOML file, then
//! command-line flags. Every run folder records the result as `config.toml`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use selftransfer_policy::intersection::{
    DEFAULT_CANDIDATES, DEFAULT_PSI, Method as IntersectionMethod,
};
use selftransfer_sac::{DpdConfig, Preset, ReplayOnReset, SacConfig, SelfTransferConfig};
use serde::{Deserialize, Serialize};

/// The learning method.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// Plain Soft Actor-Critic.
    Sac,
    /// Self-Transfer with Continuous Policy Intersection (Algorithm 1, sampled).
    StPi,
    /// Self-Transfer with the closed-form product of the two Gaussians.
    StGauss,
    /// Self-Transfer with the fuzzy-set minimum of the two possibility distributions.
    StMin,
    /// Self-Transfer with Probabilistic Policy Reuse.
    StPpr,
    /// A control for Self-Transfer: the same freeze and reset after I episodes, and no advice
    /// afterwards (the fresh agent acts alone on the kept buffer).
    StReset,
    /// Dual Policy Distillation: two SAC learners sharing the step budget, each distilled
    /// toward the other where the other's critic says it is better.
    Dpd,
}

impl Method {
    /// The name used on the command line and in configs.
    pub fn name(self) -> &'static str {
        match self {
            Method::Sac => "sac",
            Method::StPi => "st-pi",
            Method::StGauss => "st-gauss",
            Method::StMin => "st-min",
            Method::StPpr => "st-ppr",
            Method::StReset => "st-reset",
            Method::Dpd => "dpd",
        }
    }

    /// The intersection method of an advised Self-Transfer method (`None` for plain SAC, DPD
    /// and the reset-only control).
    pub fn intersection(self) -> Option<IntersectionMethod> {
        match self {
            Method::Sac | Method::Dpd | Method::StReset => None,
            Method::StPi => Some(IntersectionMethod::Sampled),
            Method::StGauss => Some(IntersectionMethod::GaussianProduct),
            Method::StMin => Some(IntersectionMethod::Min),
            Method::StPpr => Some(IntersectionMethod::Ppr),
        }
    }

    /// Whether the run freezes its actor and resets the agent after I episodes (every
    /// Self-Transfer method, the reset-only control included).
    pub fn self_transfers(self) -> bool {
        self.intersection().is_some() || self == Method::StReset
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    pub env: String,
    pub method: Method,
    pub preset: Preset,
    pub seed: u64,
    /// Total environment steps.
    pub steps: u64,
    /// `cpu`, `cuda` or `cuda:N`.
    pub device: String,
    /// libtorch intra-op threads (0: libtorch's default, one per core).
    pub threads: usize,
    /// A checkpoint is written at the first episode end after every this many steps.
    pub checkpoint_every_steps: u64,
    /// Checkpoints kept on disk (the newest).
    pub keep_checkpoints: usize,
    /// Training diagnostics (losses, alpha, entropy) are logged every this many updates.
    pub diagnostics_every_updates: u64,
    /// The learner's actor is evaluated deterministically (its mean action, no advisor) at
    /// the first episode end after every this many steps and at the end (0: never).
    #[serde(default)]
    pub eval_every_steps: u64,
    /// Episodes per evaluation, at the fixed seeds of `eval --seed 100`.
    #[serde(default = "default_eval_episodes")]
    pub eval_episodes: usize,
    /// N, advisor candidates per intersection query (st-pi, st-min).
    #[serde(default = "default_candidates")]
    pub candidates: usize,
    /// psi, the advisor's probability under PPR (st-ppr).
    #[serde(default = "default_psi")]
    pub psi: f64,
    /// An advisor loaded from a file (our snapshot or TorchScript) that advises from the first
    /// step; the Self-Transfer freeze is then skipped.
    #[serde(default)]
    pub advisor: Option<PathBuf>,
    #[serde(default)]
    pub self_transfer: SelfTransferConfig,
    /// Dual Policy Distillation (method dpd).
    #[serde(default)]
    pub dpd: DpdConfig,
    pub sac: SacConfig,
}

fn default_eval_episodes() -> usize {
    10
}

fn default_candidates() -> usize {
    DEFAULT_CANDIDATES
}

fn default_psi() -> f64 {
    DEFAULT_PSI
}

// Each flag given overrides the config file and the preset; the defaults are
// `TrainConfig::defaults`' (and those of the sections it holds). The field names (or their
// `serde` renames) are `TrainConfig`'s, so that the flags given are a table laid over the
// preset's and the file's (`TrainArgs::overlay`). The doc comments of flattened `Args` structs
// would become their command's about text, so the sections below carry plain comments.
/// Flags shared by every command that trains.
#[derive(Args, Debug, Clone, Serialize)]
pub struct TrainArgs {
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help = with_default(
        "Environment name (see `selftransfer env list`; NAME+time also observes the time left)",
        TrainConfig::defaults(DEFAULT_PRESET).env,
    ))]
    pub env: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, value_enum, help = with_default("The learning method", TrainConfig::defaults(DEFAULT_PRESET).method.name()))]
    pub method: Option<Method>,
    #[serde(skip)]
    #[arg(long, help = with_default(
        "Hyperparameter preset: paper (the paper's SAC), sb3 (Stable-Baselines3's defaults) or \
         zoo (rl-baselines3-zoo's tuned PyBullet SAC; pair it with an env's +time variant)",
        DEFAULT_PRESET.name(),
    ))]
    pub preset: Option<Preset>,
    /// A TOML file with any of the run's settings (`[sac]` holds the hyperparameters).
    #[serde(skip)]
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help = with_default(
        "Seed of the networks, the replay sampling and every episode's reset",
        TrainConfig::defaults(DEFAULT_PRESET).seed,
    ))]
    pub seed: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help = with_default("Total environment steps", TrainConfig::defaults(DEFAULT_PRESET).steps))]
    pub steps: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help = with_default("cpu, cuda or cuda:N", TrainConfig::defaults(DEFAULT_PRESET).device))]
    pub device: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help = with_default("libtorch threads (0: one per core)", TrainConfig::defaults(DEFAULT_PRESET).threads))]
    pub threads: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help = with_default(
        "A checkpoint is written at the first episode end after every this many steps",
        TrainConfig::defaults(DEFAULT_PRESET).checkpoint_every_steps,
    ))]
    pub checkpoint_every_steps: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help = with_default(
        "Checkpoints kept on disk (the newest)",
        TrainConfig::defaults(DEFAULT_PRESET).keep_checkpoints,
    ))]
    pub keep_checkpoints: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help = with_default(
        "Losses, temperature and entropy go to diagnostics.csv every this many updates",
        TrainConfig::defaults(DEFAULT_PRESET).diagnostics_every_updates,
    ))]
    pub diagnostics_every_updates: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help = with_default(
        "Evaluate the learner's actor deterministically every this many steps into \
         evaluations.csv (0: never)",
        TrainConfig::defaults(DEFAULT_PRESET).eval_every_steps,
    ))]
    pub eval_every_steps: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help = with_default(
        "Episodes per evaluation (at the seeds of eval --seed 100)",
        TrainConfig::defaults(DEFAULT_PRESET).eval_episodes,
    ))]
    pub eval_episodes: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "Self-Transfer", help = with_default(
        "N, advisor candidates per intersection query (st-pi, st-min; the paper's N)",
        TrainConfig::defaults(DEFAULT_PRESET).candidates,
    ))]
    pub candidates: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "Self-Transfer", help = with_default(
        "psi, the advisor's probability under PPR (st-ppr; the paper's psi)",
        TrainConfig::defaults(DEFAULT_PRESET).psi,
    ))]
    pub psi: Option<f64>,
    #[command(flatten)]
    pub self_transfer: SelfTransferArgs,
    /// Advise from the first step with this snapshot or TorchScript module.
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "Self-Transfer")]
    pub advisor: Option<PathBuf>,
    #[command(flatten)]
    pub dpd: DpdArgs,
    #[serde(skip)]
    #[command(flatten)]
    pub sac: SacArgs,
}

/// The preset of a run that names none, on the command line or in its file.
const DEFAULT_PRESET: Preset = Preset::Sb3;

/// A flag's help with the default it falls back to, read from the one place it is defined.
fn with_default(what: &str, default: impl std::fmt::Display) -> String {
    format!("{what} (default {default})")
}

/// A SAC flag's help with its default under each preset, e.g. `(default: paper 1e-4, sb3
/// 3e-4, zoo 7.3e-4)`, or one value where the presets agree.
fn by_preset(what: &str, value: impl Fn(&SacConfig) -> String) -> String {
    let values: Vec<(Preset, String)> = [Preset::Paper, Preset::Sb3, Preset::Zoo]
        .into_iter()
        .map(|p| (p, value(&SacConfig::preset(p))))
        .collect();
    if values.iter().all(|(_, v)| *v == values[0].1) {
        with_default(what, &values[0].1)
    } else {
        let each: Vec<String> = values
            .iter()
            .map(|(p, v)| format!("{} {v}", p.name()))
            .collect();
        format!("{what} (default: {})", each.join(", "))
    }
}

fn hidden_list(widths: &[usize]) -> String {
    widths
        .iter()
        .map(usize::to_string)
        .collect::<Vec<_>>()
        .join(",")
}

// Self-Transfer's schedule (`[self_transfer]`; the defaults are `SelfTransferConfig`'s).
#[derive(Args, Debug, Clone, Default, Serialize)]
pub struct SelfTransferArgs {
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "Self-Transfer", help = with_default(
        "I: episodes before the actor is frozen into the advisor",
        SelfTransferConfig::default().advisor_episodes,
    ))]
    pub advisor_episodes: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "Self-Transfer", help = with_default(
        "Freeze and reset every I episodes this many times",
        SelfTransferConfig::default().generations,
    ))]
    pub generations: Option<u32>,
    #[serde(rename = "replay", skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "Self-Transfer", help = with_default(
        "keep or clear the replay buffer at the reset",
        SelfTransferConfig::default().replay.name(),
    ))]
    pub replay_on_reset: Option<ReplayOnReset>,
    /// Run the random start phase again after the reset.
    #[serde(skip_serializing_if = "is_false")]
    #[arg(long, help_heading = "Self-Transfer")]
    pub random_phase_again: bool,
    /// The fresh agent starts from the first agent's initial weights.
    #[serde(skip_serializing_if = "is_false")]
    #[arg(long, help_heading = "Self-Transfer")]
    pub same_init: bool,
}

// Dual Policy Distillation (`[dpd]`; the defaults are `DpdConfig`'s).
#[derive(Args, Debug, Clone, Default, Serialize)]
pub struct DpdArgs {
    #[serde(rename = "beta", skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "Dual Policy Distillation", help = with_default(
        "beta, the temperature of the distillation weight",
        DpdConfig::default().beta,
    ))]
    pub dpd_beta: Option<f64>,
    #[serde(rename = "batch_size", skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "Dual Policy Distillation", help = with_default(
        "States per distillation step",
        DpdConfig::default().batch_size,
    ))]
    pub dpd_batch_size: Option<usize>,
    /// Distillation learning rate (default: the actor's).
    #[serde(rename = "lr", skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "Dual Policy Distillation")]
    pub dpd_lr: Option<f64>,
    #[serde(rename = "student_q", skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "Dual Policy Distillation", help = with_default(
        "Where the student's critic is read in the weight: teacher-action (the DPD code) or \
         own-action",
        DpdConfig::default().student_q.name(),
    ))]
    pub dpd_student_q: Option<selftransfer_sac::StudentQ>,
}

/// A switch not given leaves the file's (or the preset's) setting.
fn is_false(b: &bool) -> bool {
    !b
}

impl TrainArgs {
    /// The flags given, as a table laid over the preset's and the file's.
    fn overlay(&self) -> Result<toml::Table> {
        let mut table = toml::Table::try_from(self).context("the flags")?;
        table.insert("sac".into(), toml::Value::Table(self.sac.overlay()?));
        Ok(table)
    }
}

/// SAC hyperparameters (each overrides the preset and the config file); the defaults are the
/// preset's (`SacConfig::preset`).
#[derive(Args, Debug, Clone, Default, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SacArgs {
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "SAC", help = by_preset(
        "Discount factor gamma",
        |c| c.gamma.to_string(),
    ))]
    pub gamma: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "SAC", help = by_preset(
        "Polyak coefficient of the target critics",
        |c| c.tau.to_string(),
    ))]
    pub tau: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "SAC", help = by_preset(
        "Minibatch size of each gradient update",
        |c| c.batch_size.to_string(),
    ))]
    pub batch_size: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "SAC", help = by_preset(
        "Replay capacity in transitions",
        |c| c.buffer_size.to_string(),
    ))]
    pub buffer_size: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "SAC", help = by_preset(
        "Steps with uniformly random actions at the start",
        |c| c.random_steps.to_string(),
    ))]
    pub random_steps: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "SAC", help = by_preset(
        "Updates start once more than this many transitions were inserted",
        |c| c.update_after.to_string(),
    ))]
    pub update_after: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "SAC", help = by_preset(
        "Gradient updates per inserted transition",
        |c| c.updates_per_step.to_string(),
    ))]
    pub updates_per_step: Option<f64>,
    /// Sets the actor, critic and temperature learning rates at once.
    #[serde(skip)]
    #[arg(long, help_heading = "SAC")]
    pub lr: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "SAC", help = by_preset(
        "Actor learning rate",
        |c| c.actor_lr.to_string(),
    ))]
    pub actor_lr: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "SAC", help = by_preset(
        "Critic learning rate",
        |c| c.critic_lr.to_string(),
    ))]
    pub critic_lr: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "SAC", help = by_preset(
        "Learning rate of the entropy temperature",
        |c| c.alpha_lr.to_string(),
    ))]
    pub alpha_lr: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "SAC", help = by_preset(
        "Initial entropy temperature alpha",
        |c| c.init_alpha.to_string(),
    ))]
    pub init_alpha: Option<f64>,
    /// Entropy target (default -|A|).
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "SAC")]
    pub target_entropy: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "SAC", help = by_preset(
        "Arithmetic of the updates' matrix products: auto (bf16 on a CPU with native bf16, f32 elsewhere), f32 or bf16 (mixed precision)",
        |c| c.precision.name().to_string(),
    ))]
    pub precision: Option<selftransfer_policy::Precision>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "SAC", help = by_preset(
        "Gradients of an update: auto (manual on the CPU, autograd on accelerators), manual (the chain rule written out) or autograd (libtorch's)",
        |c| c.backward.name().to_string(),
    ))]
    pub backward: Option<selftransfer_sac::Backward>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "SAC", help = by_preset(
        "How an update's policy and critic chains use the cores: auto (side by side when --threads gives at least two on cores that are not SMT siblings), serial or parallel (side by side, each with half of the threads)",
        |c| c.chains.name().to_string(),
    ))]
    pub chains: Option<selftransfer_sac::Chains>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, value_delimiter = ',', help_heading = "SAC", help = by_preset(
        "Hidden widths of the actor and of each critic, e.g. 256,256",
        |c| hidden_list(&c.hidden).to_string(),
    ))]
    pub hidden: Option<Vec<usize>>,
}

impl SacArgs {
    /// The flags given, as a `[sac]` table laid over the preset's and the file's (the field
    /// names are `SacConfig`'s); `--lr` fills the three rates that are not given one by one.
    fn overlay(&self) -> Result<toml::Table> {
        let mut table = toml::Table::try_from(self).context("the SAC flags")?;
        if let Some(lr) = self.lr {
            for rate in ["actor_lr", "critic_lr", "alpha_lr"] {
                table.entry(rate).or_insert(toml::Value::Float(lr));
            }
        }
        Ok(table)
    }
}

impl TrainConfig {
    fn defaults(preset: Preset) -> Self {
        Self {
            env: "pendulum".into(),
            method: Method::Sac,
            preset,
            seed: 0,
            steps: 20_000,
            device: "cpu".into(),
            threads: 0,
            checkpoint_every_steps: 10_000,
            keep_checkpoints: 3,
            diagnostics_every_updates: 100,
            eval_every_steps: 0,
            eval_episodes: default_eval_episodes(),
            candidates: DEFAULT_CANDIDATES,
            psi: DEFAULT_PSI,
            advisor: None,
            self_transfer: SelfTransferConfig::default(),
            dpd: DpdConfig::default(),
            sac: SacConfig::preset(preset),
        }
    }

    /// Preset, then the TOML file, then flags.
    pub fn resolve(args: &TrainArgs) -> Result<Self> {
        let file: toml::Table = match &args.config {
            Some(path) => toml::from_str(
                &std::fs::read_to_string(path)
                    .with_context(|| format!("reading {}", path.display()))?,
            )
            .with_context(|| format!("parsing {}", path.display()))?,
            None => toml::Table::new(),
        };
        let preset = match (args.preset, file.get("preset")) {
            (Some(p), _) => p,
            (None, Some(v)) => v
                .as_str()
                .unwrap_or_default()
                .parse()
                .map_err(anyhow::Error::msg)?,
            (None, None) => DEFAULT_PRESET,
        };
        let mut merged = toml::Table::try_from(Self::defaults(preset))?;
        merge(&mut merged, file);
        merge(&mut merged, args.overlay()?);
        merged.insert("preset".into(), toml::Value::try_from(preset)?);
        let mut cfg: TrainConfig = merged.try_into().context("invalid configuration")?;
        cfg.validate()?;
        // The run's config records the precision its updates run in, not `auto`.
        let device = selftransfer_policy::parse_device(&cfg.device).map_err(anyhow::Error::msg)?;
        cfg.sac.precision = cfg.sac.precision.resolve(device);
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<()> {
        self.sac.validate().map_err(anyhow::Error::msg)?;
        selftransfer_envs::make(&self.env)?;
        if self.steps == 0 {
            bail!("--steps must be positive");
        }
        if self.eval_every_steps > 0 && !(1..=10_000).contains(&self.eval_episodes) {
            bail!(
                "--eval-episodes must be in 1..=10000, got {}",
                self.eval_episodes
            );
        }
        if !(0.0..=1.0).contains(&self.psi) {
            bail!("--psi must be a probability, got {}", self.psi);
        }
        if self.candidates == 0 || self.candidates > 1 << 20 {
            bail!(
                "--candidates must be in 1..=1048576, got {}",
                self.candidates
            );
        }
        if self.method == Method::Dpd {
            if !self.dpd.beta.is_finite()
                || self.dpd.batch_size == 0
                || self.dpd.batch_size > 1 << 20
            {
                bail!("--dpd-beta must be finite and --dpd-batch-size in 1..=1048576");
            }
            if self.dpd.lr.is_some_and(|lr| !(lr > 0.0 && lr.is_finite())) {
                bail!("--dpd-lr must be positive");
            }
            if self.steps < 2 {
                bail!("dpd splits --steps between two learners: give at least 2");
            }
        }
        if self.advisor.is_some() && self.method.intersection().is_none() {
            bail!("--advisor needs a Self-Transfer method (st-pi, st-gauss, st-min, st-ppr)");
        }
        Ok(())
    }

    pub fn load(path: &Path) -> Result<Self> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("config serialises")
    }
}

/// Deep-merges `over` into `base` (tables merge key by key; other values replace).
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

#[cfg(test)]
mod tests;
