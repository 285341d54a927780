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
    /// How the two chains of a hand-written update (the policy chain and the critic chain,
    /// learner/sac/src/grads.rs) use the cores: `serial` (one after the other, every product on
    /// all of the update's libtorch threads), `parallel` (side by side on two threads, each with
    /// half of them) or `auto` (parallel when the update has at least two libtorch threads and
    /// the CPUs are not SMT siblings). A run's config keeps `auto` beside its `threads`; the
    /// run's log says what it resolved to.
    pub chains: Chains,
}

/// How an update's two chains share the cores (see [`SacConfig::chains`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Chains {
    #[default]
    Auto,
    Serial,
    Parallel,
}

impl Chains {
    /// The name used on the command line and in configs.
    pub fn name(self) -> &'static str {
        match self {
            Self::Auto => "auto",
            Self::Serial => "serial",
            Self::Parallel => "parallel",
        }
    }

    /// `auto` made definite for an update with `threads` libtorch threads on this machine.
    pub fn resolve(self, threads: usize) -> Chains {
        self.resolve_on(threads, cores_are_shared())
    }

    /// `auto` is parallel with two threads or more, unless the CPUs are SMT siblings (two
    /// hardware threads of one core), where two chains multiplying matrices side by side slow
    /// each other down: on a 2-vCPU Intel Xeon two single-threaded updates side by side each ran
    /// at 0.73-0.82 of their speed alone, and two chains side by side took 150-224 updates/s
    /// against 247-326 one after the other.
    fn resolve_on(self, threads: usize, smt: bool) -> Chains {
        match self {
            Self::Auto if threads >= 2 && !smt => Self::Parallel,
            Self::Auto => Self::Serial,
            definite => definite,
        }
    }

    /// The libtorch threads of each chain's thread when the update has `threads` in all.
    pub fn threads_per_chain(self, threads: usize) -> usize {
        match self.resolve(threads) {
            Self::Parallel => (threads / 2).max(1),
            _ => threads,
        }
    }
}

/// Whether this machine's CPUs share cores (SMT: `thread_siblings_list` of a CPU names more
/// than one). Unknown (no sysfs) counts as not shared.
fn cores_are_shared() -> bool {
    static SHARED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *SHARED.get_or_init(|| {
        std::fs::read_to_string("/sys/devices/system/cpu/cpu0/topology/thread_siblings_list")
            .is_ok_and(|list| list.trim().contains([',', '-']))
    })
}

/// Gives an agent's updates `threads` libtorch threads (0: libtorch's default, one per core),
/// split between the two chains' threads where they run side by side, and resolves
/// `cfg.chains` for them. Call it on the thread that will update, before the agent is made.
pub fn set_update_threads(cfg: &mut SacConfig, threads: usize) {
    let threads = if threads > 0 {
        threads
    } else {
        tch::get_num_threads().max(1) as usize
    };
    cfg.chains = cfg.chains.resolve(threads);
    tch::set_num_threads(cfg.chains.threads_per_chain(threads) as i32);
}

impl std::fmt::Display for Chains {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Chains {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(Self::Auto),
            "serial" => Ok(Self::Serial),
            "parallel" => Ok(Self::Parallel),
            _ => Err(format!(
                "unknown chains {s:?}: expected auto, serial or parallel"
            )),
        }
    }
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
            chains: Chains::Auto,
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
    fn auto_chains_run_side_by_side_only_with_two_unshared_cores_or_more() {
        assert_eq!(Chains::Auto.resolve_on(1, false), Chains::Serial);
        assert_eq!(Chains::Auto.resolve_on(2, false), Chains::Parallel);
        assert_eq!(Chains::Auto.resolve_on(2, true), Chains::Serial);
        assert_eq!(Chains::Serial.resolve_on(8, false), Chains::Serial);
        assert_eq!(Chains::Parallel.resolve_on(1, true), Chains::Parallel);
        // Side by side, each chain gets half of the threads (at least one).
        assert_eq!(Chains::Parallel.threads_per_chain(2), 1);
        assert_eq!(Chains::Parallel.threads_per_chain(5), 2);
        assert_eq!(Chains::Parallel.threads_per_chain(1), 1);
        assert_eq!(Chains::Serial.threads_per_chain(4), 4);
        assert_eq!("parallel".parse::<Chains>(), Ok(Chains::Parallel));
        assert!(
            "both"
                .parse::<Chains>()
                .unwrap_err()
                .contains("auto, serial or parallel")
        );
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
