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
            Method::Dpd => "dpd",
        }
    }

    /// The intersection method of a Self-Transfer method (`None` for plain SAC).
    pub fn intersection(self) -> Option<IntersectionMethod> {
        match self {
            Method::Sac | Method::Dpd => None,
            Method::StPi => Some(IntersectionMethod::Sampled),
            Method::StGauss => Some(IntersectionMethod::GaussianProduct),
            Method::StMin => Some(IntersectionMethod::Min),
            Method::StPpr => Some(IntersectionMethod::Ppr),
        }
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
    /// Environment name (see `selftransfer env list`; `NAME+time` also observes the time left).
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long)]
    pub env: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, value_enum)]
    pub method: Option<Method>,
    /// Hyperparameter preset: `paper` (the paper's SAC), `sb3` (Stable-Baselines3 defaults) or
    /// `zoo` (rl-baselines3-zoo's tuned PyBullet SAC; pair it with an env's `+time` variant).
    #[serde(skip)]
    #[arg(long)]
    pub preset: Option<Preset>,
    /// A TOML file with any of the run's settings (`[sac]` holds the hyperparameters).
    #[serde(skip)]
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long)]
    pub seed: Option<u64>,
    /// Total environment steps.
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long)]
    pub steps: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help = with_default("cpu, cuda or cuda:N", TrainConfig::defaults(DEFAULT_PRESET).device))]
    pub device: Option<String>,
    /// libtorch threads (0 = one per core).
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long)]
    pub threads: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long)]
    pub checkpoint_every_steps: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long)]
    pub keep_checkpoints: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long)]
    pub diagnostics_every_updates: Option<u64>,
    /// N, advisor candidates per intersection query (default: the paper's N).
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "Self-Transfer")]
    pub candidates: Option<usize>,
    /// psi, the advisor's probability under PPR (default: the paper's psi).
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "Self-Transfer")]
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
    #[arg(long, help_heading = "SAC")]
    pub gamma: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "SAC")]
    pub tau: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "SAC")]
    pub batch_size: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "SAC")]
    pub buffer_size: Option<usize>,
    /// Steps with uniformly random actions at the start.
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "SAC")]
    pub random_steps: Option<u64>,
    /// Updates start once more than this many transitions were inserted.
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "SAC")]
    pub update_after: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "SAC")]
    pub updates_per_step: Option<f64>,
    /// Sets the actor, critic and temperature learning rates at once.
    #[serde(skip)]
    #[arg(long, help_heading = "SAC")]
    pub lr: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "SAC")]
    pub actor_lr: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "SAC")]
    pub critic_lr: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "SAC")]
    pub alpha_lr: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "SAC")]
    pub init_alpha: Option<f64>,
    /// Entropy target (default -|A|).
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "SAC")]
    pub target_entropy: Option<f64>,
    /// Arithmetic of the updates' matrix products: f32 or bf16 (mixed precision).
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "SAC")]
    pub precision: Option<selftransfer_policy::Precision>,
    /// Gradients of an update: auto (manual on the CPU, autograd on accelerators), manual (the
    /// chain rule written out) or autograd (libtorch's).
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, help_heading = "SAC")]
    pub backward: Option<selftransfer_sac::Backward>,
    /// Hidden widths, e.g. 256,256.
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long, value_delimiter = ',', help_heading = "SAC")]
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
        let cfg: TrainConfig = merged.try_into().context("invalid configuration")?;
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<()> {
        self.sac.validate().map_err(anyhow::Error::msg)?;
        selftransfer_envs::make(&self.env)?;
        if self.steps == 0 {
            bail!("--steps must be positive");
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
        if self.advisor.is_some() && matches!(self.method, Method::Sac | Method::Dpd) {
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
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: TrainArgs,
    }

    #[test]
    fn flags_override_file_which_overrides_preset() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.toml");
        std::fs::write(
            &path,
            "preset = \"paper\"\nseed = 4\n[sac]\ngamma = 0.9\ntau = 0.01\n",
        )
        .unwrap();
        let cli = Cli::parse_from([
            "x",
            "--config",
            path.to_str().unwrap(),
            "--tau",
            "0.02",
            "--lr",
            "5e-4",
        ]);
        let cfg = TrainConfig::resolve(&cli.args).unwrap();
        assert_eq!(cfg.preset, Preset::Paper);
        assert_eq!(cfg.sac.random_steps, 10_000, "from the paper preset");
        assert_eq!((cfg.seed, cfg.sac.gamma, cfg.sac.tau), (4, 0.9, 0.02));
        assert_eq!(cfg.sac.critic_lr, 5e-4);
        let again: TrainConfig = toml::from_str(&cfg.to_toml()).unwrap();
        assert_eq!(again, cfg);
    }

    #[test]
    fn bad_settings_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.toml");
        std::fs::write(&path, "[sac]\ngama = 0.9\n").unwrap();
        let cli = Cli::parse_from(["x", "--config", path.to_str().unwrap()]);
        assert!(TrainConfig::resolve(&cli.args).is_err());
        let cli = Cli::parse_from(["x", "--env", "mars"]);
        assert!(
            TrainConfig::resolve(&cli.args)
                .unwrap_err()
                .to_string()
                .contains("unknown environment")
        );
        let cli = Cli::parse_from(["x", "--batch-size", "0"]);
        assert!(TrainConfig::resolve(&cli.args).is_err());
    }
}
