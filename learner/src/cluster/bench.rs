//! `bench cluster`: the one-machine cluster's throughput, case by case.

use anyhow::Result;
use clap::Args;

use super::{ClusterArgs, cluster};

/// `bench cluster`: the cluster's throughput with each actor count and update ratio.
#[derive(Args)]
pub struct ClusterBench {
    /// The environment the actors step.
    #[arg(long, default_value = "hopper")]
    pub env: String,
    /// Actor processes (a comma-separated list runs one case each).
    #[arg(long, value_delimiter = ',', default_value = "1,2,4")]
    pub actors: Vec<u32>,
    /// Environments each actor steps.
    #[arg(long, default_value_t = 1)]
    pub envs_per_actor: u32,
    /// Gradient updates per inserted transition, the learner's rate limit (a list runs one
    /// case each; 0: no updates, collection alone).
    #[arg(long, value_delimiter = ',', default_value = "1,0")]
    pub updates_per_step: Vec<f64>,
    /// Env steps per case with updates.
    #[arg(long, default_value_t = 6000)]
    pub steps: u64,
    /// Env steps per case without updates (--updates-per-step 0; collection alone is much
    /// faster).
    #[arg(long, default_value_t = 60_000)]
    pub collection_steps: u64,
    /// Random steps before updates start; the throughput is measured after them.
    #[arg(long, default_value_t = 1000)]
    pub warmup_steps: u64,
    /// Accepted for symmetry; output is always JSON lines.
    #[arg(long)]
    pub json: bool,
}

/// Runs `selftransfer cluster` (plain SAC) once per case into a temporary folder and reports
/// the steady-state rate: env steps per second between the learner's first `Status` past the
/// warm-up and its last one.
pub fn bench(b: &ClusterBench) -> Result<Vec<serde_json::Value>> {
    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        cluster: ClusterArgs,
    }
    let mut lines = Vec::new();
    for &ratio in &b.updates_per_step {
        for &actors in &b.actors {
            let dir = tempfile::tempdir()?;
            let out = dir.path().join("run");
            let steps = if ratio > 0.0 {
                b.steps
            } else {
                b.collection_steps
            };
            let argv = [
                "cluster".to_owned(),
                format!("--env={}", b.env),
                "--method=sac".into(),
                format!("--steps={steps}"),
                format!("--random-steps={}", b.warmup_steps),
                format!("--update-after={}", b.warmup_steps),
                format!("--updates-per-step={ratio}"),
                format!("--checkpoint-every-steps={steps}"),
                format!("--actors={actors}"),
                format!("--envs-per-actor={}", b.envs_per_actor),
                format!("--out={}", out.display()),
                "--json".into(),
            ];
            let args = <Cli as clap::Parser>::try_parse_from(&argv)?.cluster;
            let summary = cluster(args)?;
            let samples: Vec<(f64, u64)> =
                serde_json::from_value(summary["cluster"]["progress"].clone())?;
            let window: Vec<&(f64, u64)> = samples
                .iter()
                .filter(|(_, steps)| *steps > b.warmup_steps)
                .collect();
            let rate = match (window.first(), window.last()) {
                (Some(a), Some(z)) if z.0 > a.0 => {
                    Some(((z.1 - a.1) as f64 / (z.0 - a.0), z.0 - a.0))
                }
                _ => None,
            };
            lines.push(serde_json::json!({
                "env": b.env,
                "actors": actors,
                "envs_per_actor": b.envs_per_actor,
                "updates_per_step": ratio,
                "env_steps": summary["env_steps"],
                "updates": summary["updates"],
                "steady_steps_per_sec": rate.map(|r| r.0),
                "steady_window_s": rate.map(|r| r.1),
                "run_steps_per_sec": summary["steps_per_sec"],
                "mean_policy_lag": summary["cluster"]["mean_policy_lag"],
                "dropped_transitions": summary["cluster"]["dropped_transitions"],
            }));
        }
    }
    Ok(lines)
}
