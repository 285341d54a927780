//! `selftransfer export`: an actor as TorchScript.

use std::path::PathBuf;

use anyhow::{Context, Result};

#[derive(clap::Args)]
pub struct Args {
    #[arg(long)]
    checkpoint: PathBuf,
    #[arg(long)]
    out: PathBuf,
}

pub fn run(a: Args) -> Result<()> {
    let actor = crate::eval::load_actor(&a.checkpoint, tch::Device::Cpu)?;
    actor
        .export_torchscript(&a.out)
        .with_context(|| format!("writing {}", a.out.display()))?;
    println!("{}", a.out.display());
    Ok(())
}
