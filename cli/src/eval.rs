//! `selftransfer eval`: a policy (or a random / zero-action baseline) over whole episodes; and
//! the policy loading that `eval`, `render` and `export` share.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use selftransfer_actor::{ActionChoice, StepRecord, evaluate_traced};
use selftransfer_policy::{GaussianActor, GaussianPolicy, parse_device};

/// Who acts: a trained policy or a baseline (the flags `eval` and `render` share).
#[derive(clap::Args)]
pub struct PolicySource {
    /// A run folder (its latest checkpoint), an actor snapshot file, or a TorchScript actor
    /// whose forward(obs) gives (mean, log_std) of a pre-tanh Gaussian (e.g. SB3's SAC).
    #[arg(long, group = "policy", required = true)]
    pub checkpoint: Option<PathBuf>,
    /// Uniformly random actions.
    #[arg(long, group = "policy")]
    pub random: bool,
    /// All-zero actions.
    #[arg(long, group = "policy")]
    pub zero: bool,
}

impl PolicySource {
    /// The environment to act in: `flag` if given, else the one the checkpoint says it was
    /// trained on.
    pub fn env(&self, flag: Option<&str>) -> Result<String> {
        if let Some(env) = flag {
            return Ok(env.to_owned());
        }
        let Some(path) = &self.checkpoint else {
            bail!("--env is required with --random or --zero");
        };
        if !path.exists() {
            bail!("{}: no such file or folder", path.display());
        }
        trained_env(path).with_context(|| {
            format!(
                "--env is required: {} does not say which environment it was trained on",
                path.display()
            )
        })
    }
}

/// The environment a policy was trained on, where its files say: the `env` of the run's
/// `config.toml` (for a run folder, a checkpoint folder, or an actor snapshot inside either),
/// else a TorchScript module's metadata.
pub fn trained_env(path: &Path) -> Result<String> {
    for dir in path.ancestors().skip(usize::from(path.is_file())).take(3) {
        let config = dir.join("config.toml");
        if config.is_file() {
            return Ok(selftransfer_learner::config::TrainConfig::load(&config)?.env);
        }
    }
    if path.is_file()
        && let Ok(Some(meta)) = selftransfer_policy::TorchScriptMetadata::read(path)
        && let Some(env) = meta.env
    {
        return Ok(env);
    }
    bail!("no config.toml beside it and no metadata naming one")
}

#[derive(clap::Args)]
pub struct Args {
    /// The environment (default: the one the checkpoint's run trained on).
    #[arg(long)]
    env: Option<String>,
    #[command(flatten)]
    policy: PolicySource,
    /// Episodes to run.
    #[arg(long, default_value_t = 10)]
    episodes: usize,
    /// Seeds the episodes (the same seed gives the same episodes) and the sampled actions.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Act with tanh(mean) instead of sampling.
    #[arg(long)]
    deterministic: bool,
    /// cpu, cuda or cuda:N.
    #[arg(long, default_value = "cpu")]
    device: String,
    /// Also write every step (episode, t, reward, observation before the step, action) to
    /// this CSV file, e.g. to compare a policy's trajectory with another simulator's.
    #[arg(long)]
    trace: Option<PathBuf>,
    /// Print the summary as one JSON line.
    #[arg(long)]
    json: bool,
}

pub fn run(a: Args) -> Result<()> {
    if a.episodes == 0 {
        bail!("--episodes must be positive");
    }
    let device = parse_device(&a.device).map_err(anyhow::Error::msg)?;
    let env = selftransfer_envs::make(&a.policy.env(a.env.as_deref())?)?;
    let actor = load_policy(a.policy.checkpoint.as_deref(), env.spec(), device)?;
    let choice = action_choice(a.policy.random, a.policy.zero, a.deterministic);
    let mut steps = a.trace.as_ref().map(|_| StepTrace::default());
    let summary = evaluate_traced(
        env,
        actor.as_deref(),
        choice,
        a.episodes,
        a.seed,
        &mut |e, r| {
            if let Some(steps) = steps.as_mut() {
                steps.record(e, r);
            }
        },
    );
    if let (Some(path), Some(steps)) = (&a.trace, steps) {
        selftransfer_policy::io::write_atomic(path, steps.csv.as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if a.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        println!(
            "{} episodes: return {:.2} +- {:.2}, length {:.1}",
            a.episodes, summary.mean_return, summary.std_return, summary.mean_length
        );
    }
    Ok(())
}

/// The policy for `spec` from `checkpoint` (our actor or TorchScript), checked against its
/// dimensions; `None` without a checkpoint (random or zero actions).
pub fn load_policy(
    checkpoint: Option<&Path>,
    spec: &selftransfer_envs::EnvSpec,
    device: tch::Device,
) -> Result<Option<Box<dyn GaussianPolicy>>> {
    let Some(path) = checkpoint else {
        return Ok(None);
    };
    // A run folder or checkpoint folder holds our actor; a file is a snapshot of ours or a
    // TorchScript actor from anywhere (e.g. Stable-Baselines3's, as `--advisor` takes).
    let policy: Box<dyn GaussianPolicy> = if path.is_dir() {
        Box::new(load_actor(path, device)?)
    } else {
        Box::new(
            selftransfer_policy::AdvisorPolicy::load(path, spec.obs_dim(), device)
                .with_context(|| format!("loading the policy from {}", path.display()))?,
        )
    };
    if policy.obs_dim() != spec.obs_dim() || policy.act_dim() != spec.act_dim() {
        bail!(
            "the policy has obs/act dims {}/{} but {} has {}/{}",
            policy.obs_dim(),
            policy.act_dim(),
            spec.name,
            spec.obs_dim(),
            spec.act_dim()
        );
    }
    Ok(Some(policy))
}

/// `eval --trace`: one CSV row per step (episode, t, reward, observation before the step,
/// action).
#[derive(Default)]
struct StepTrace {
    csv: String,
    /// The episode of the last row and its step index.
    at: Option<(u64, u32)>,
}

impl StepTrace {
    fn record(&mut self, episode: u64, r: &StepRecord) {
        use std::fmt::Write;
        if self.csv.is_empty() {
            self.csv.push_str("episode,t,reward,terminated,truncated");
            (0..r.obs.len()).for_each(|i| write!(self.csv, ",obs{i}").unwrap());
            (0..r.action.len()).for_each(|i| write!(self.csv, ",action{i}").unwrap());
            self.csv.push('\n');
        }
        let t = match self.at {
            Some((e, t)) if e == episode => t + 1,
            _ => 0,
        };
        self.at = Some((episode, t));
        let truncated = r.episode_end.is_some_and(|e| e.truncated);
        write!(
            self.csv,
            "{episode},{t},{},{},{truncated}",
            r.reward, r.terminated
        )
        .unwrap();
        for v in r.obs.iter().chain(r.action) {
            write!(self.csv, ",{v}").unwrap();
        }
        self.csv.push('\n');
    }
}

/// How `eval` and `render` act, from their flags.
pub fn action_choice(random: bool, zero: bool, deterministic: bool) -> ActionChoice {
    match (random, zero, deterministic) {
        (true, _, _) => ActionChoice::Random,
        (_, true, _) => ActionChoice::Zero,
        (_, _, true) => ActionChoice::Deterministic,
        _ => ActionChoice::Stochastic,
    }
}

/// An actor from a snapshot file or from a run folder's latest checkpoint.
pub fn load_actor(path: &Path, device: tch::Device) -> Result<GaussianActor> {
    let file = if path.is_dir() {
        let root = if path.join("checkpoints").is_dir() {
            path.join("checkpoints")
        } else {
            path.to_owned()
        };
        match selftransfer_sac::checkpoint::latest(&root) {
            Some(dir) => dir.join("actor.st"),
            None if path.join("actor.st").is_file() => path.join("actor.st"),
            None => bail!("{} holds no checkpoint", path.display()),
        }
    } else {
        path.to_owned()
    };
    let (actor, _) = GaussianActor::load_snapshot(&file, device)
        .with_context(|| format!("loading the policy from {}", path.display()))?;
    Ok(actor)
}
