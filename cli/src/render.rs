//! `selftransfer render`: episodes drawn from the side into an animated GIF.

use std::path::PathBuf;

use anyhow::{Context, Result};
use selftransfer_actor::record;
use selftransfer_policy::parse_device;

use crate::eval::{PolicySource, action_choice, load_policy};

#[derive(clap::Args)]
pub struct Args {
    /// The environment (default: the one the checkpoint's run trained on).
    #[arg(long)]
    env: Option<String>,
    #[command(flatten)]
    policy: PolicySource,
    /// Act with tanh(mean) instead of sampling.
    #[arg(long)]
    deterministic: bool,
    /// The episodes drawn are the first ones of this seed, as in `eval --seed S`.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Episodes drawn one after the other, with a short pause between them.
    #[arg(long, default_value_t = 1)]
    episodes: usize,
    /// Stop each episode after this many steps (default: the environment's time limit).
    #[arg(long)]
    max_steps: Option<u32>,
    /// Draw every k-th step (the control step is 0.0165 s: 2 gives about 30 frames/s).
    #[arg(long, default_value_t = 2)]
    frame_every: u32,
    /// Image size, WIDTHxHEIGHT.
    #[arg(long, default_value = "320x240")]
    size: String,
    /// cpu, cuda or cuda:N.
    #[arg(long, default_value = "cpu")]
    device: String,
    /// The GIF to write (atomically).
    #[arg(long)]
    out: PathBuf,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
}

pub fn run(a: Args) -> Result<()> {
    record::check_out_path(&a.out)?;
    let opts = record::options(record::parse_size(&a.size)?, a.frame_every)?;
    let device = parse_device(&a.device).map_err(anyhow::Error::msg)?;
    let env = selftransfer_envs::make(&a.policy.env(a.env.as_deref())?)?;
    let actor = load_policy(a.policy.checkpoint.as_deref(), env.spec(), device)?;
    let choice = action_choice(a.policy.random, a.policy.zero, a.deterministic);
    let (gif, mut summary) = record::episodes(
        env,
        actor.as_deref(),
        choice,
        a.seed,
        a.episodes,
        a.max_steps,
        &opts,
    )?;
    selftransfer_policy::io::write_atomic(&a.out, &gif)
        .with_context(|| format!("writing {}", a.out.display()))?;
    summary.out = a.out.display().to_string();
    if a.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        println!(
            "{}: {} episodes ({} terminated), {} steps, mean return {:.2}, {} frames, {} bytes",
            summary.out,
            summary.episodes,
            summary.terminated,
            summary.steps,
            summary.mean_return,
            summary.frames,
            summary.bytes
        );
    }
    Ok(())
}
