//! `selftransfer`: Self-Transfer reinforcement learning with Continuous Policy Intersection.
//!
//! One module per subcommand: its arguments and a call into a library.

mod advise;
mod advisor;
mod bench;
mod cluster;
mod env;
mod eval;
mod experiment;
mod export;
mod plot;
mod probe;
mod render;
mod tls;
mod train;

use anyhow::Result;
use clap::{Parser, Subcommand};
use tls::{ClientTlsArgs, ServerTlsArgs};

#[derive(Parser)]
#[command(
    name = "selftransfer",
    version,
    about = "Self-Transfer RL with Continuous Policy Intersection"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

// `Train` carries every training flag; the enum is built once per process, so its size is moot.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand)]
enum Command {
    /// Train in one process (rollout and learner together).
    Train(train::Args),
    /// Evaluate a policy (or a random / zero-action baseline) over whole episodes.
    Eval(eval::Args),
    /// Export an actor (a snapshot or a run's latest checkpoint) as TorchScript, so that any
    /// libtorch program can run it: `forward(obs [B, obs_dim]) -> [B, 2 act_dim]` (mean, log_std).
    Export(export::Args),
    /// Learning curves with 95% confidence bands across seeds. Given one experiment folder
    /// (with manifest.json): the paper's Figure 1 and Figure 2 per environment and a summary
    /// table (PNG, SVG, Markdown, CSV). Given run folders: their curves grouped by method.
    Plot(plot::Args),
    /// Run a grid of environments x methods x seeds (a TOML spec) as parallel `train`
    /// processes, one run folder each; resumable, with a manifest of every run's command,
    /// git revision and configuration.
    Experiment(experiment::Args),
    /// Serve a frozen advisor over gRPC (selftransfer.v1.AdvisorService, the standard health
    /// service and server reflection; Prometheus metrics with --metrics-listen).
    Advisor {
        #[command(flatten)]
        args: advisor::AdvisorArgs,
        #[command(flatten)]
        tls: ServerTlsArgs,
    },
    /// Serve the central learner over gRPC (selftransfer.v1.LearnerService): the same learner
    /// and run folder as `train`, fed by rollout workers.
    Learner {
        #[command(flatten)]
        args: selftransfer_learner::service::LearnerArgs,
        #[command(flatten)]
        tls: ServerTlsArgs,
        #[command(flatten)]
        client_tls: ClientTlsArgs,
    },
    /// The distributed system on this machine for one run: an advisor service, the learner
    /// service and a pool of actor processes on loopback ports (takes `train`'s flags and
    /// leaves the same run folder, plus each process's log).
    Cluster(selftransfer_learner::cluster::ClusterArgs),
    /// A rollout worker: steps environments for a learner service, advised by an advisor
    /// service.
    Actor {
        #[command(flatten)]
        args: selftransfer_actor::worker::ActorArgs,
        #[command(flatten)]
        tls: ClientTlsArgs,
    },
    /// Ask a service's gRPC health endpoint whether it serves (exit status 0 only if so).
    Health {
        #[command(flatten)]
        args: probe::HealthArgs,
        #[command(flatten)]
        tls: ClientTlsArgs,
    },
    /// Print a learner service's counters (steps, episodes, advisor version, actors, ...) as
    /// JSON.
    Status {
        #[command(flatten)]
        args: probe::StatusArgs,
        #[command(flatten)]
        tls: ClientTlsArgs,
    },
    /// Send one intersection query to an advisor service and print the answer as JSON.
    Advise {
        #[command(flatten)]
        args: advise::AdviseArgs,
        #[command(flatten)]
        tls: ClientTlsArgs,
    },
    /// What this machine runs: the CPU, its SIMD features, the intersection kernel level and
    /// libtorch's threads (set by SELFTRANSFER_KERNEL and SELFTRANSFER_ADVISOR_THREADS).
    Machine,
    /// Draw episodes from the side into an animated GIF (environments with a scene).
    Render(render::Args),
    /// Environments of the registry.
    Env {
        #[command(subcommand)]
        command: env::Command,
    },
    /// Throughput benchmarks, one JSON line per case.
    Bench {
        #[command(subcommand)]
        command: bench::Command,
    },
}

/// libtorch allocates and frees activation buffers of a few hundred KB on every op. glibc's
/// default serves those with mmap/munmap (or trims them back to the OS), so every update pays
/// page faults; measured here, fixing both thresholds makes a SAC update about 1.3x faster.
fn tune_malloc() {
    // SAFETY: mallopt only sets allocator parameters; called before any other thread starts.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 256 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
}

fn main() {
    tune_malloc();
    use std::io::IsTerminal;
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        // Colour codes only where a person reads them, not in log files.
        .with_ansi(std::io::stderr().is_terminal())
        .init();
    if let Err(e) = run(Cli::parse()) {
        eprintln!("error: {}", error_report(&e));
        std::process::exit(1);
    }
}

/// An error and its causes on one line, each said once: a cause whose text its context
/// already holds is left out, and libtorch's messages stop before their C++ backtrace.
fn error_report(e: &anyhow::Error) -> String {
    let mut report = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        let text = text
            .split("Exception raised from")
            .next()
            .unwrap_or_default()
            .trim();
        if text.is_empty() || report.contains(text) {
            continue;
        }
        if !report.is_empty() {
            report.push_str(": ");
        }
        report.push_str(text);
    }
    report
}

fn run(cli: Cli) -> Result<()> {
    // A bad SELFTRANSFER_KERNEL, SELFTRANSFER_ADVISOR_THREADS or SELFTRANSFER_GEMM fails here,
    // before anything starts.
    let kernel = selftransfer_policy::describe_kernel().map_err(anyhow::Error::msg)?;
    selftransfer_policy::advisor_torch_threads().map_err(anyhow::Error::msg)?;
    let gemm = selftransfer_sac::describe_gemm().map_err(anyhow::Error::msg)?;
    tracing::debug!("{kernel}; {gemm}");
    match cli.command {
        Command::Train(args) => train::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Export(args) => export::run(args),
        Command::Plot(args) => plot::run(args),
        Command::Experiment(args) => experiment::run(args),
        Command::Advisor { args, tls } => advisor::advisor(args, tls.load()?),
        Command::Learner {
            args,
            tls,
            client_tls,
        } => {
            client_tls.apply()?;
            selftransfer_learner::service::run(args, tls.load()?)
        }
        Command::Cluster(args) => cluster::run(args),
        Command::Actor { args, tls } => {
            tls.apply()?;
            selftransfer_actor::worker::run(args)
        }
        Command::Health { args, tls } => {
            tls.apply()?;
            probe::health(args)
        }
        Command::Status { args, tls } => {
            tls.apply()?;
            probe::status(args)
        }
        Command::Advise { args, tls } => {
            tls.apply()?;
            advise::advise(args)
        }
        Command::Machine => {
            println!("{}", probe::machine()?);
            Ok(())
        }
        Command::Render(args) => render::run(args),
        Command::Env { command } => env::run(command),
        Command::Bench { command } => bench::run(command),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn every_flag_of_every_command_has_help() {
        fn walk(cmd: &clap::Command, path: &str, missing: &mut Vec<String>) {
            for arg in cmd.get_arguments() {
                let id = arg.get_id().as_str();
                if id != "help" && id != "version" && arg.get_help().is_none() {
                    missing.push(format!("{path} --{id}"));
                }
            }
            for sub in cmd.get_subcommands() {
                walk(sub, &format!("{path} {}", sub.get_name()), missing);
            }
        }
        let mut missing = Vec::new();
        walk(&Cli::command(), "selftransfer", &mut missing);
        assert!(missing.is_empty(), "flags without help: {missing:#?}");
    }

    #[test]
    fn tls_flags_are_on_the_commands_that_use_them() {
        let cli = Cli::command();
        let flags = |name: &str| -> Vec<String> {
            cli.find_subcommand(name)
                .unwrap()
                .get_arguments()
                .map(|a| a.get_id().to_string())
                .collect()
        };
        assert!(flags("advisor").contains(&"tls_cert".to_string()));
        assert!(flags("actor").contains(&"tls_ca".to_string()));
        for name in ["train", "eval", "export", "plot", "render"] {
            assert!(
                !flags(name).iter().any(|f| f.starts_with("tls")),
                "{name} shows TLS flags"
            );
        }
    }

    #[test]
    fn an_error_says_each_cause_once_without_backtraces() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "No such file (os error 2)");
        let e = anyhow::Error::new(io).context("x.st: No such file (os error 2)");
        let e = e.context("loading the policy from x.st");
        assert_eq!(
            error_report(&e),
            "loading the policy from x.st: x.st: No such file (os error 2)"
        );
        let torch = anyhow::anyhow!(
            "PytorchStreamReader failed reading zip archive: failed finding central directory\n\
             Exception raised from valid at ../caffe2/serialize/inline_container.cc:185 \
             (most recent call first):\nframe #0: c10::Error::Error(...)"
        )
        .context("bogus.st: not loadable as TorchScript");
        let report = error_report(&torch);
        assert!(!report.contains("Exception raised from"), "{report}");
        assert!(!report.contains("frame #0"), "{report}");
        assert!(
            report.ends_with("failed finding central directory"),
            "{report}"
        );
    }
}
