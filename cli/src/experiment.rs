//! `selftransfer experiment`: a grid of runs from a TOML spec.

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use selftransfer_research::experiment::{self, ExperimentOptions, ExperimentSpec};

#[derive(clap::Args)]
pub struct Args {
    /// The experiment spec (see experiments/*.toml).
    spec: PathBuf,
    /// The experiment folder (default: runs/experiments/NAME).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Runs at once (default: cores / the spec's threads per run).
    #[arg(long)]
    jobs: Option<usize>,
    /// Print every run's command and stop.
    #[arg(long)]
    dry_run: bool,
    /// Print the summary as JSON instead of a progress bar.
    #[arg(long)]
    json: bool,
}

pub fn run(a: Args) -> Result<()> {
    let parsed = ExperimentSpec::load(&a.spec)?;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let opts = ExperimentOptions {
        out: a
            .out
            .unwrap_or_else(|| Path::new("runs/experiments").join(&parsed.name)),
        jobs: a.jobs.unwrap_or((cores / parsed.threads.max(1)).max(1)),
        dry_run: a.dry_run,
        progress: !a.json,
    };
    if opts.jobs == 0 {
        bail!("--jobs must be positive");
    }
    let summary = experiment::run(&a.spec, &opts)?;
    if a.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else if !a.dry_run {
        eprintln!(
            "{} runs: {} finished now, {} already done, {} failed, in {:.0}s; results in {}",
            summary.runs,
            summary.finished,
            summary.skipped,
            summary.failed.len(),
            summary.wall_s,
            summary.out
        );
    }
    if !summary.failed.is_empty() {
        bail!("failed runs: {}", summary.failed.join(", "));
    }
    Ok(())
}
