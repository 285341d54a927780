use selftransfer_policy::Precision;
use serde::{Deserialize, Serialize};

/// Named hyperparameter sets.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// The paper's SAC (the public implementation it names, see docs/ALGORITHMS.md):
    /// lr 1e-4 everywhere, 10,000 uniformly random start steps, updates once the buffer holds
    /// more than 256 transitions.
    Paper,
    /// Stable-Baselines3's SAC defaults: lr 3e-4, `learning_starts` 100.
    Sb3,
    /// rl-baselines3-zoo's tuned SAC for the PyBullet tasks (the hyperparameters behind its
    /// 2592 on HopperBulletEnv-v0): gamma 0.98, tau 0.02, lr 7.3e-4 everywhere, 10,000 random
    /// start steps before any update, a 300,000-transition buffer, 400x300 networks. Not
    /// carried over: gSDE exploration, the linear lr decay (to zero at 1M steps) and
    /// `train_freq = gradient_steps = 64` (one update per step is the same ratio). The zoo
    /// also observes the time left: use it with an env's `+time` variant.
    Zoo,
}

impl Preset {
    /// The name used on the command line and in configs.
    pub fn name(self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::Sb3 => "sb3",
            Self::Zoo => "zoo",
        }
    }
}

impl std::str::FromStr for Preset {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "paper" => Ok(Self::Paper),
            "sb3" => Ok(Self::Sb3),
            "zoo" => Ok(Self::Zoo),
            _ => Err(format!("unknown preset {s:?}: expected paper, sb3 or zoo")),
        }
    }
}

/// Every SAC hyperparameter. Defaults are the `sb3` preset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SacConfig {
    /// Discount factor gamma.
    pub gamma: f64,
    /// Polyak coefficient of the target critics: `target <- (1 - tau) target + tau critic`.
    pub tau: f64,
    /// Minibatch size of each gradient update.
    pub batch_size: usize,
    /// Replay capacity in transitions (a ring: the oldest are overwritten).
    pub buffer_size: usize,
    /// Environment steps taken with uniformly random actions before the actor acts.
    pub random_steps: u64,
    /// Gradient updates start once more than this many transitions were inserted.
    pub update_after: u64,
    /// Gradient updates per inserted transition (the rate limiter's target ratio).
    pub updates_per_step: f64,
    pub actor_lr: f64,
    pub critic_lr: f64,
    /// Learning rate of `log_alpha`.
    pub alpha_lr: f64,
    /// Initial entropy temperature alpha (`log_alpha` starts at its log).
    pub init_alpha: f64,
    /// Entropy target; `None` means `-|A|` (SAC's heuristic).
    pub target_entropy: Option<f64>,
    /// Hidden widths of the actor and of each critic.
    pub hidden: Vec<usize>,
    /// Adam's epsilon (PyTorch's default 1e-8).
    pub adam_eps: f64,
    /// Arithmetic of the updates' matrix products (every layer, forward and backward): `f32`,
    /// `bf16` (mixed precision, f32 master weights; fast on CPUs with AMX) or `auto` (bf16 only
    /// on a CPU with native bf16). A run's config records what `auto` resolved to. Acting always
    /// runs in f32.
    pub precision: Precision,
    /// How the gradients of an update are computed: `manual` (the chain rule written out,
    /// learner/src/grads.rs), `autograd` (libtorch's), or `auto` (manual on the CPU, autograd
    /// on accelerators). Both give the same gradients up to rounding.
    pub backward: Backward,
}

/// How an update's gradients are computed (see [`SacConfig::backward`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Backward {
    #[default]
    Auto,
    Autograd,
    Manual,
}

impl Backward {
    /// The name used on the command line and in configs.
    pub fn name(self) -> &'static str {
        match self {
            Self::Auto => "auto",
            Self::Autograd => "autograd",
            Self::Manual => "manual",
        }
    }
}

impl std::str::FromStr for Backward {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(Self::Auto),
            "autograd" => Ok(Self::Autograd),
            "manual" => Ok(Self::Manual),
            _ => Err(format!(
                "unknown backward {s:?}: expected auto, autograd or manual"
            )),
        }
    }
}

impl Default for SacConfig {
    fn default() -> Self {
        Self::preset(Preset::Sb3)
    }
}

impl SacConfig {
    pub fn preset(preset: Preset) -> Self {
        let sb3 = Self {
            gamma: 0.99,
            tau: 0.005,
            batch_size: 256,
            buffer_size: 1_000_000,
            random_steps: 100,
            update_after: 100,
            updates_per_step: 1.0,
            actor_lr: 3e-4,
            critic_lr: 3e-4,
            alpha_lr: 3e-4,
            init_alpha: 1.0,
            target_entropy: None,
            hidden: vec![256, 256],
            adam_eps: 1e-8,
            precision: Precision::Auto,
            backward: Backward::Auto,
        };
        match preset {
            Preset::Sb3 => sb3,
            Preset::Paper => Self {
                random_steps: 10_000,
                update_after: 256,
                actor_lr: 1e-4,
                critic_lr: 1e-4,
                alpha_lr: 1e-4,
                ..sb3
            },
            Preset::Zoo => Self {
                gamma: 0.98,
                tau: 0.02,
                buffer_size: 300_000,
                random_steps: 10_000,
                update_after: 10_000,
                actor_lr: 7.3e-4,
                critic_lr: 7.3e-4,
                alpha_lr: 7.3e-4,
                hidden: vec![400, 300],
                ..sb3
            },
        }
    }

    pub fn target_entropy(&self, act_dim: usize) -> f64 {
        self.target_entropy.unwrap_or(-(act_dim as f64))
    }

    /// Rejects values that cannot train, with the reason.
    pub fn validate(&self) -> Result<(), String> {
        let check = |ok: bool, msg: &str| if ok { Ok(()) } else { Err(msg.to_owned()) };
        check((0.0..=1.0).contains(&self.gamma), "gamma must be in [0, 1]")?;
        check(self.tau > 0.0 && self.tau <= 1.0, "tau must be in (0, 1]")?;
        check(self.batch_size > 0, "batch_size must be positive")?;
        check(
            self.buffer_size >= self.batch_size,
            "buffer_size must hold at least one batch",
        )?;
        check(
            self.updates_per_step >= 0.0 && self.updates_per_step.is_finite(),
            "updates_per_step must be finite and >= 0",
        )?;
        for (lr, name) in [
            (self.actor_lr, "actor_lr"),
            (self.critic_lr, "critic_lr"),
            (self.alpha_lr, "alpha_lr"),
        ] {
            check(
                lr > 0.0 && lr.is_finite(),
                &format!("{name} must be positive"),
            )?;
        }
        check(self.init_alpha > 0.0, "init_alpha must be positive")?;
        check(
            !self.hidden.is_empty() && self.hidden.iter().all(|&h| h > 0),
            "hidden widths must be positive",
        )?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_differ_where_documented() {
        let (paper, sb3) = (
            SacConfig::preset(Preset::Paper),
            SacConfig::preset(Preset::Sb3),
        );
        assert_eq!(paper.actor_lr, 1e-4);
        assert_eq!(paper.random_steps, 10_000);
        assert_eq!(sb3.actor_lr, 3e-4);
        assert_eq!(sb3.random_steps, 100);
        assert_eq!(paper.target_entropy(3), -3.0);
        assert!(paper.validate().is_ok() && sb3.validate().is_ok());
    }

    #[test]
    fn toml_round_trip_and_unknown_keys() {
        let cfg = SacConfig::preset(Preset::Paper);
        let text = toml::to_string(&cfg).unwrap();
        assert_eq!(toml::from_str::<SacConfig>(&text).unwrap(), cfg);
        let partial: SacConfig = toml::from_str("gamma = 0.9").unwrap();
        assert_eq!(partial.gamma, 0.9);
        assert_eq!(partial.batch_size, 256);
        assert!(toml::from_str::<SacConfig>("gama = 0.9").is_err());
        let bad = SacConfig { tau: 0.0, ..cfg };
        assert!(bad.validate().unwrap_err().contains("tau"));
    }
}
