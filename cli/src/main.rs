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
mod train;

use std::path::PathBuf;

use anyhow::Result;
use clap::{Parser, Subcommand};
use selftransfer_service::tls::{ClientTls, ServerTls, set_client_tls};

#[derive(Parser)]
#[command(
    name = "selftransfer",
    version,
    about = "Self-Transfer RL with Continuous Policy Intersection"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    #[command(flatten)]
    tls: TlsArgs,
}

/// TLS on every gRPC endpoint (PEM files; each flag also reads an environment variable).
#[derive(clap::Args)]
struct TlsArgs {
    /// Servers (advisor, learner): serve TLS with this certificate chain ...
    #[arg(
        long,
        global = true,
        env = "SELFTRANSFER_TLS_CERT",
        help_heading = "TLS"
    )]
    tls_cert: Option<PathBuf>,
    /// ... and this private key.
    #[arg(
        long,
        global = true,
        env = "SELFTRANSFER_TLS_KEY",
        help_heading = "TLS"
    )]
    tls_key: Option<PathBuf>,
    /// Clients (actor, learner to advisor, advise, health, status, bench advisor --addr):
    /// connect with TLS, trusting this CA certificate.
    #[arg(long, global = true, env = "SELFTRANSFER_TLS_CA", help_heading = "TLS")]
    tls_ca: Option<PathBuf>,
    /// The name to verify in the servers' certificates (default: the host dialled).
    #[arg(
        long,
        global = true,
        env = "SELFTRANSFER_TLS_DOMAIN",
        help_heading = "TLS"
    )]
    tls_domain: Option<String>,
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
    Advisor(advisor::AdvisorArgs),
    /// Serve the central learner over gRPC (selftransfer.v1.LearnerService): the same learner
    /// and run folder as `train`, fed by rollout workers.
    Learner(selftransfer_learner::service::LearnerArgs),
    /// The distributed system on this machine for one run: an advisor service, the learner
    /// service and a pool of actor processes on loopback ports (takes `train`'s flags and
    /// leaves the same run folder, plus each process's log).
    Cluster(selftransfer_learner::cluster::ClusterArgs),
    /// A rollout worker: steps environments for a learner service, advised by an advisor
    /// service.
    Actor(selftransfer_actor::worker::ActorArgs),
    /// Ask a service's gRPC health endpoint whether it serves (exit status 0 only if so).
    Health(probe::HealthArgs),
    /// Print a learner service's counters (steps, episodes, advisor version, actors, ...) as
    /// JSON.
    Status(probe::StatusArgs),
    /// Send one intersection query to an advisor service and print the answer as JSON.
    Advise(advise::AdviseArgs),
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
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    if let Err(e) = run(Cli::parse()) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> Result<()> {
    // A bad SELFTRANSFER_KERNEL or SELFTRANSFER_ADVISOR_THREADS fails here, before anything
    // starts.
    let kernel = selftransfer_policy::describe_kernel().map_err(anyhow::Error::msg)?;
    selftransfer_policy::advisor_torch_threads().map_err(anyhow::Error::msg)?;
    tracing::debug!("{kernel}");
    let server_tls = cli.tls.apply()?;
    match cli.command {
        Command::Train(args) => train::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Export(args) => export::run(args),
        Command::Plot(args) => plot::run(args),
        Command::Experiment(args) => experiment::run(args),
        Command::Advisor(args) => advisor::advisor(args, server_tls),
        Command::Learner(args) => selftransfer_learner::service::run(args, server_tls),
        Command::Cluster(args) => cluster::run(args),
        Command::Actor(args) => selftransfer_actor::worker::run(args),
        Command::Health(args) => probe::health(args),
        Command::Status(args) => probe::status(args),
        Command::Advise(args) => advise::advise(args),
        Command::Machine => {
            println!("{}", probe::machine()?);
            Ok(())
        }
        Command::Render(args) => render::run(args),
        Command::Env { command } => env::run(command),
        Command::Bench { command } => bench::run(command),
    }
}

impl TlsArgs {
    /// Sets up the process's client TLS and returns the servers' (a bad file fails here,
    /// before anything starts).
    fn apply(&self) -> Result<Option<ServerTls>> {
        if let Some(ca) = self.tls_ca.clone() {
            set_client_tls(&ClientTls {
                ca,
                domain: self.tls_domain.clone(),
            })?;
        }
        let server_tls = ServerTls::from_flags(self.tls_cert.clone(), self.tls_key.clone())?;
        if let Some(tls) = &server_tls {
            tls.config()?;
        }
        Ok(server_tls)
    }
}
