//! `selftransfer train`: one embedded run (rollout and learner in one process).

use std::path::PathBuf;

use anyhow::Result;
use selftransfer_learner::config::{Method, TrainArgs, TrainConfig};
use selftransfer_learner::run::{RunOptions, TrainSummary};

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    args: TrainArgs,
    /// Run folder for config, metrics, TensorBoard events, checkpoints and the plot.
    #[arg(long, default_value = "runs/default")]
    out: PathBuf,
    /// Continue the run in this folder from its latest checkpoint (uses its config.toml;
    /// `--steps` may extend it).
    #[arg(long, value_name = "DIR", conflicts_with = "out")]
    resume: Option<PathBuf>,
    /// Print the summary as JSON instead of a progress bar.
    #[arg(long)]
    json: bool,
}

pub fn run(a: Args) -> Result<()> {
    let (cfg, out) = match &a.resume {
        Some(dir) => {
            let mut cfg = TrainConfig::load(&dir.join("config.toml"))?;
            if let Some(steps) = a.args.steps {
                cfg.steps = steps;
            }
            (cfg, dir.clone())
        }
        None => (TrainConfig::resolve(&a.args)?, a.out),
    };
    let opts = RunOptions {
        out: out.clone(),
        resume: a.resume.is_some(),
        progress: !a.json,
    };
    let summary: TrainSummary = if cfg.method == Method::Dpd {
        selftransfer_learner::dpd::run(&cfg, &opts)?
    } else {
        selftransfer_learner::train::run(&cfg, &opts)?
    };
    if a.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        eprintln!(
            "done: {} episodes, {} steps, {} updates in {:.1}s ({:.0} steps/s); last-10 mean return {:.1}; outputs in {}",
            summary.episodes,
            summary.env_steps,
            summary.updates,
            summary.wall_s,
            summary.steps_per_sec,
            summary.last10_mean_return,
            out.display()
        );
    }
    Ok(())
}
