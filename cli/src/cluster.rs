//! `selftransfer cluster`: advisor, learner and actor processes for one run on this machine.

use anyhow::Result;
use selftransfer_learner::cluster::ClusterArgs;

pub fn run(args: ClusterArgs) -> Result<()> {
    let json = args.json;
    let summary = selftransfer_learner::cluster::cluster(args)?;
    if json {
        println!("{summary}");
    } else {
        eprintln!(
            "done: {} episodes, {} steps, {} updates in {:.1}s; last-10 mean return {:.1}",
            summary["episodes"],
            summary["env_steps"],
            summary["updates"],
            summary["wall_s"].as_f64().unwrap_or(f64::NAN),
            summary["last10_mean_return"].as_f64().unwrap_or(f64::NAN),
        );
    }
    Ok(())
}
