//! `selftransfer export`: an actor as TorchScript.

use std::path::PathBuf;

use anyhow::{Context, Result};

#[derive(clap::Args)]
pub struct Args {
    /// A run folder (its latest checkpoint), a checkpoint folder or an actor snapshot.
    #[arg(long)]
    checkpoint: PathBuf,
    /// The TorchScript file to write (atomically).
    #[arg(long)]
    out: PathBuf,
}

pub fn run(a: Args) -> Result<()> {
    let actor = crate::eval::load_actor(&a.checkpoint, tch::Device::Cpu)?;
    let env = crate::eval::trained_env(&a.checkpoint).ok();
    let source = format!(
        "selftransfer {} export of {}",
        env!("CARGO_PKG_VERSION"),
        a.checkpoint.display()
    );
    actor
        .export_torchscript(&a.out, env.as_deref(), &source)
        .with_context(|| format!("writing {}", a.out.display()))?;
    println!("{}", a.out.display());
    Ok(())
}
