//! `selftransfer env`: the registry's environments.

use anyhow::Result;

#[derive(clap::Subcommand)]
pub enum Command {
    /// Names of every environment (each also exists as `NAME+time`, which observes 1 - t/T).
    List,
    /// Dimensions, bounds and time limit of one environment.
    Info {
        /// Its name in the registry (`selftransfer env list`).
        name: String,
    },
}

pub fn run(command: Command) -> Result<()> {
    match command {
        Command::List => {
            for name in selftransfer_envs::names() {
                println!("{name}");
            }
        }
        Command::Info { name } => {
            let env = selftransfer_envs::make(&name)?;
            println!("{}", serde_json::to_string_pretty(env.spec())?);
        }
    }
    Ok(())
}
