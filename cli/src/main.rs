//! `selftransfer`: Self-Transfer reinforcement learning with Continuous Policy Intersection.

mod actor_worker;
mod advise;
mod bench;
mod bench_advisor;
mod compare;
mod config;
mod dpd;
mod experiment;
mod figures;
mod learner_service;
mod local_cluster;
mod metrics;
mod plot;
mod probe;
mod render;
mod serve;
mod service_metrics;
mod stats;
mod tensorboard;
mod train;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use selftransfer_actor::{ActionChoice, StepRecord, evaluate_traced};
use selftransfer_policy::{GaussianActor, GaussianPolicy, parse_device};

use crate::config::{TrainArgs, TrainConfig};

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
    Train {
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
    },
    /// Evaluate a policy (or a random / zero-action baseline) over whole episodes.
    Eval {
        #[arg(long, default_value = "pendulum")]
        env: String,
        /// A run folder (its latest checkpoint), an actor snapshot file, or a TorchScript actor
        /// whose forward(obs) gives (mean, log_std) of a pre-tanh Gaussian (e.g. SB3's SAC).
        #[arg(long, group = "policy", required = true)]
        checkpoint: Option<PathBuf>,
        /// Uniformly random actions.
        #[arg(long, group = "policy")]
        random: bool,
        /// All-zero actions.
        #[arg(long, group = "policy")]
        zero: bool,
        #[arg(long, default_value_t = 10)]
        episodes: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Act with tanh(mean) instead of sampling.
        #[arg(long)]
        deterministic: bool,
        #[arg(long, default_value = "cpu")]
        device: String,
        /// Also write every step (episode, t, reward, observation before the step, action) to
        /// this CSV file, e.g. to compare a policy's trajectory with another simulator's.
        #[arg(long)]
        trace: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// Export an actor (a snapshot or a run's latest checkpoint) as TorchScript, so that any
    /// libtorch program can run it: `forward(obs [B, obs_dim]) -> [B, 2 act_dim]` (mean, log_std).
    Export {
        #[arg(long)]
        checkpoint: PathBuf,
        #[arg(long)]
        out: PathBuf,
    },
    /// Learning curves with 95% confidence bands across seeds. Given one experiment folder
    /// (with manifest.json): the paper's Figure 1 and Figure 2 per environment and a summary
    /// table (PNG, SVG, Markdown, CSV). Given run folders: their curves grouped by method.
    Plot {
        /// An experiment folder, or run folders (each with config.toml and metrics.csv).
        #[arg(required = true)]
        runs: Vec<PathBuf>,
        /// Where to write: a folder for an experiment (default EXPERIMENT_DIR/figures), a
        /// .png file for run folders (an .svg and a .csv are written beside it).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Moving-mean window over episodes, applied to each run before averaging (default:
        /// 5 for run folders; a twentieth of the episodes, 1 to 50, per experiment env).
        #[arg(long)]
        window: Option<usize>,
        /// The method the gains are measured against (experiments).
        #[arg(long, default_value = "sac")]
        baseline: String,
        /// Also plot an experiment's unfinished runs (by default only finished runs count).
        #[arg(long)]
        include_unfinished: bool,
        #[arg(long)]
        title: Option<String>,
        /// The x axis of a run-folder plot: `episodes`, or `steps` (fair where episode
        /// lengths differ, as on the locomotion tasks).
        #[arg(long, value_enum, default_value = "episodes")]
        x: compare::XAxis,
    },
    /// Run a grid of environments x methods x seeds (a TOML spec) as parallel `train`
    /// processes, one run folder each; resumable, with a manifest of every run's command,
    /// git revision and configuration.
    Experiment {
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
    },
    /// Serve a frozen advisor over gRPC (selftransfer.v1.AdvisorService, the standard health
    /// service and server reflection; Prometheus metrics with --metrics-listen).
    Advisor(serve::AdvisorArgs),
    /// Serve the central learner over gRPC (selftransfer.v1.LearnerService): the same learner
    /// and run folder as `train`, fed by rollout workers.
    Learner(learner_service::LearnerArgs),
    /// The distributed system on this machine for one run: an advisor service, the learner
    /// service and a pool of actor processes on loopback ports (takes `train`'s flags and
    /// leaves the same run folder, plus each process's log).
    Cluster(local_cluster::ClusterArgs),
    /// A rollout worker: steps environments for a learner service, advised by an advisor
    /// service.
    Actor(actor_worker::ActorArgs),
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
    Render {
        #[arg(long)]
        env: String,
        /// A run folder (its latest checkpoint), an actor snapshot file, or a TorchScript actor
        /// (as for eval).
        #[arg(long, group = "policy", required = true)]
        checkpoint: Option<PathBuf>,
        /// Uniformly random actions.
        #[arg(long, group = "policy")]
        random: bool,
        /// All-zero actions.
        #[arg(long, group = "policy")]
        zero: bool,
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
        #[arg(long, default_value = "cpu")]
        device: String,
        /// The GIF to write (atomically).
        #[arg(long)]
        out: PathBuf,
        /// Print the summary as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Environments of the registry.
    Env {
        #[command(subcommand)]
        command: EnvCommand,
    },
    /// Throughput benchmarks, one JSON line per case.
    Bench {
        #[command(subcommand)]
        command: BenchCommand,
    },
}

#[derive(Subcommand)]
enum EnvCommand {
    /// Names of every environment (each also exists as `NAME+time`, which observes 1 - t/T).
    List,
    /// Dimensions, bounds and time limit of one environment.
    Info { name: String },
}

#[derive(Subcommand)]
enum BenchCommand {
    /// The advisor service under load over real gRPC: requests/s, states/s and latency.
    Advisor {
        /// An advisor to load; without it, one is started in this process on a loopback port.
        #[arg(long)]
        addr: Option<String>,
        #[arg(long, default_value = "pendulum")]
        env: String,
        /// Concurrent callers (a comma-separated list runs one case each).
        #[arg(long, value_delimiter = ',', default_value = "1,8,64")]
        concurrency: Vec<usize>,
        /// States per request (a list runs one case each).
        #[arg(long, value_delimiter = ',', default_value = "1")]
        states_per_request: Vec<usize>,
        #[arg(long, default_value_t = 5.0)]
        seconds: f64,
        #[arg(long, default_value_t = 4096)]
        candidates: u32,
        /// Offered requests/s over all callers, sent on a fixed schedule (open loop; latency
        /// counts from the scheduled time when the caller was held up). Without it each caller
        /// sends as soon as its last answer arrives (closed loop, the most the server does).
        #[arg(long, value_parser = positive_rate)]
        rate: Option<f64>,
        /// sampled, gaussian-product, min or ppr.
        #[arg(long, default_value = "sampled")]
        method: selftransfer_policy::intersection::Method,
        /// The in-process server's batch time limit (as `advisor --batch-wait-us`).
        #[arg(long, default_value_t = 100)]
        batch_wait_us: u64,
        /// The in-process server's intersection threads (0: one per core).
        #[arg(long, default_value_t = 0)]
        workers: usize,
        /// Accepted for symmetry; output is always JSON lines.
        #[arg(long)]
        json: bool,
    },
    /// The cluster's env steps/s (`selftransfer cluster`, plain SAC: a learner and N actor
    /// processes on loopback ports), per actor count and update ratio, in the steady state.
    Cluster(local_cluster::ClusterBench),
    /// Intersection methods: microseconds per state (one state at a time, one thread).
    Intersect {
        #[arg(long, default_value_t = 4096)]
        candidates: usize,
        #[arg(long, value_delimiter = ',', default_value = "1,3,6,8")]
        act_dims: Vec<usize>,
        #[arg(long, default_value_t = 2000)]
        queries: usize,
        /// Accepted for symmetry; output is always JSON lines.
        #[arg(long)]
        json: bool,
    },
    /// Environment steps per second (random actions, one thread, resets included).
    Envs {
        /// An environment to time (repeatable); default: every registered one.
        #[arg(long = "env", value_name = "NAME")]
        envs: Vec<String>,
        /// Timed seconds per environment.
        #[arg(long, default_value_t = 2.0)]
        seconds: f64,
        /// One JSON line per environment instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// SAC gradient updates per second (replay filled with random transitions; updates only).
    Sac {
        #[arg(long, default_value_t = 15)]
        obs_dim: usize,
        #[arg(long, default_value_t = 3)]
        act_dim: usize,
        #[arg(long, default_value_t = 256)]
        batch_size: usize,
        #[arg(long, default_value_t = 50)]
        warmup: u64,
        #[arg(long, default_value_t = 1000)]
        updates: u64,
        /// libtorch threads (0: the default, one per core).
        #[arg(long, default_value_t = 0)]
        threads: usize,
        /// f32 or bf16 matrix products.
        #[arg(long, default_value = "f32")]
        precision: selftransfer_policy::Precision,
        /// Gradients: auto (manual on the CPU), manual or autograd.
        #[arg(long, default_value = "auto")]
        backward: selftransfer_learner::Backward,
        /// Accepted for symmetry with the other benches; output is always JSON.
        #[arg(long)]
        json: bool,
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
    if let Some(ca) = cli.tls.tls_ca.clone() {
        selftransfer_advisor::tls::set_client_tls(&selftransfer_advisor::tls::ClientTls {
            ca,
            domain: cli.tls.tls_domain.clone(),
        })?;
    }
    let server_tls = selftransfer_advisor::tls::ServerTls::from_flags(
        cli.tls.tls_cert.clone(),
        cli.tls.tls_key.clone(),
    )?;
    if let Some(tls) = &server_tls {
        tls.config()?; // a bad file fails here, before anything starts
    }
    match cli.command {
        Command::Train {
            args,
            out,
            resume,
            json,
        } => {
            let (cfg, out) = match &resume {
                Some(dir) => {
                    let mut cfg = TrainConfig::load(&dir.join("config.toml"))?;
                    if let Some(steps) = args.steps {
                        cfg.steps = steps;
                    }
                    (cfg, dir.clone())
                }
                None => (TrainConfig::resolve(&args)?, out),
            };
            let opts = train::RunOptions {
                out: out.clone(),
                resume: resume.is_some(),
                progress: !json,
            };
            let summary = if cfg.method == config::Method::Dpd {
                dpd::run(&cfg, &opts)?
            } else {
                train::run(&cfg, &opts)?
            };
            if json {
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
        }
        Command::Eval {
            env,
            checkpoint,
            random,
            zero,
            episodes,
            seed,
            deterministic,
            device,
            trace,
            json,
        } => {
            if episodes == 0 {
                bail!("--episodes must be positive");
            }
            let device = parse_device(&device).map_err(anyhow::Error::msg)?;
            let env = selftransfer_envs::make(&env)?;
            let actor = load_policy(checkpoint.as_deref(), env.spec(), device)?;
            let choice = action_choice(random, zero, deterministic);
            let mut steps = trace.as_ref().map(|_| StepTrace::default());
            let summary = evaluate_traced(
                env,
                actor.as_deref(),
                choice,
                episodes,
                seed,
                &mut |e, r| {
                    if let Some(steps) = steps.as_mut() {
                        steps.record(e, r);
                    }
                },
            );
            if let (Some(path), Some(steps)) = (&trace, steps) {
                selftransfer_policy::io::write_atomic(path, steps.csv.as_bytes())
                    .with_context(|| format!("writing {}", path.display()))?;
            }
            if json {
                println!("{}", serde_json::to_string(&summary)?);
            } else {
                println!(
                    "{episodes} episodes: return {:.2} +- {:.2}, length {:.1}",
                    summary.mean_return, summary.std_return, summary.mean_length
                );
            }
        }
        Command::Export { checkpoint, out } => {
            let actor = load_actor(&checkpoint, tch::Device::Cpu)?;
            actor
                .export_torchscript(&out)
                .with_context(|| format!("writing {}", out.display()))?;
            println!("{}", out.display());
        }
        Command::Plot {
            runs,
            out,
            window,
            baseline,
            include_unfinished,
            title,
            x,
        } => {
            if let [dir] = runs.as_slice()
                && dir.join("manifest.json").is_file()
            {
                let opts = figures::PlotOptions {
                    out: out.unwrap_or_else(|| dir.join("figures")),
                    window,
                    baseline,
                    include_unfinished,
                };
                let written = figures::run(dir, &opts)?;
                print!("{}", written.summary_markdown);
                for f in written.files {
                    eprintln!("wrote {}", f.display());
                }
            } else {
                let out = out.context("--out is required when plotting run folders")?;
                compare::run(&runs, &out, window.unwrap_or(5).max(1), x, title.as_deref())?;
                println!("{}", out.display());
            }
        }
        Command::Render {
            env,
            checkpoint,
            random,
            zero,
            deterministic,
            seed,
            episodes,
            max_steps,
            frame_every,
            size,
            device,
            out,
            json,
        } => {
            render::check_out_path(&out)?;
            let opts = render::options(render::parse_size(&size)?, frame_every)?;
            let device = parse_device(&device).map_err(anyhow::Error::msg)?;
            let env = selftransfer_envs::make(&env)?;
            let actor = load_policy(checkpoint.as_deref(), env.spec(), device)?;
            let choice = action_choice(random, zero, deterministic);
            let (gif, mut summary) = render::episodes(
                env,
                actor.as_deref(),
                choice,
                seed,
                episodes,
                max_steps,
                &opts,
            )?;
            selftransfer_policy::io::write_atomic(&out, &gif)
                .with_context(|| format!("writing {}", out.display()))?;
            summary.out = out.display().to_string();
            if json {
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
        }
        Command::Env { command } => match command {
            EnvCommand::List => {
                for name in selftransfer_envs::names() {
                    println!("{name}");
                }
            }
            EnvCommand::Info { name } => {
                let env = selftransfer_envs::make(&name)?;
                println!("{}", serde_json::to_string_pretty(env.spec())?);
            }
        },
        Command::Experiment {
            spec,
            out,
            jobs,
            dry_run,
            json,
        } => {
            let parsed = experiment::ExperimentSpec::load(&spec)?;
            let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
            let opts = experiment::ExperimentOptions {
                out: out.unwrap_or_else(|| Path::new("runs/experiments").join(&parsed.name)),
                jobs: jobs.unwrap_or((cores / parsed.threads.max(1)).max(1)),
                dry_run,
                progress: !json,
            };
            if opts.jobs == 0 {
                bail!("--jobs must be positive");
            }
            let summary = experiment::run(&spec, &opts)?;
            if json {
                println!("{}", serde_json::to_string(&summary)?);
            } else if !dry_run {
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
        }
        Command::Advisor(args) => serve::advisor(args, server_tls)?,
        Command::Advise(args) => advise::advise(args)?,
        Command::Machine => println!("{}", probe::machine()?),
        Command::Health(args) => probe::health(args)?,
        Command::Status(args) => probe::status(args)?,
        Command::Learner(args) => learner_service::learner(args, server_tls)?,
        Command::Cluster(args) => {
            let json = args.json;
            let summary = local_cluster::cluster(args)?;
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
        }
        Command::Actor(args) => actor_worker::actor(args)?,
        Command::Bench { command } => match command {
            BenchCommand::Advisor {
                addr,
                env,
                concurrency,
                states_per_request,
                seconds,
                candidates,
                rate,
                method,
                batch_wait_us,
                workers,
                json: _,
            } => {
                let mut engine = selftransfer_advisor::EngineConfig {
                    max_batch_wait: std::time::Duration::from_micros(batch_wait_us),
                    ..Default::default()
                };
                if workers > 0 {
                    engine.workers = workers;
                }
                let lines = bench_advisor::run(&bench_advisor::AdvisorBench {
                    addr,
                    env,
                    concurrency,
                    states_per_request,
                    seconds,
                    candidates,
                    rate,
                    method: selftransfer_advisor::validate::to_proto(method),
                    engine,
                })?;
                for line in lines {
                    println!("{line}");
                }
            }
            BenchCommand::Cluster(b) => {
                for line in local_cluster::bench(&b)? {
                    println!("{line}");
                }
            }
            BenchCommand::Intersect {
                candidates,
                act_dims,
                queries,
                json: _,
            } => {
                for line in bench::intersect(candidates, &act_dims, queries.max(1)) {
                    println!("{line}");
                }
            }
            BenchCommand::Envs {
                envs,
                seconds,
                json,
            } => {
                let names = if envs.is_empty() {
                    selftransfer_envs::names()
                        .into_iter()
                        .map(str::to_owned)
                        .collect()
                } else {
                    envs
                };
                let rows = bench::envs(&names, seconds)?;
                if json {
                    for row in &rows {
                        println!("{row}");
                    }
                } else {
                    print!("{}", bench::envs_table(&rows));
                }
            }
            BenchCommand::Sac {
                obs_dim,
                act_dim,
                batch_size,
                warmup,
                updates,
                threads,
                precision,
                backward,
                json: _,
            } => {
                if threads > 0 {
                    tch::set_num_threads(threads as i32);
                }
                let result = bench::sac(&bench::SacBench {
                    obs_dim,
                    act_dim,
                    batch_size,
                    warmup,
                    updates,
                    precision,
                    backward,
                })?;
                println!("{result}");
            }
        },
    }
    Ok(())
}

/// The policy for `spec` from `checkpoint` (our actor or TorchScript), checked against its
/// dimensions; `None` without a checkpoint (random or zero actions).
fn load_policy(
    checkpoint: Option<&Path>,
    spec: &selftransfer_envs::EnvSpec,
    device: tch::Device,
) -> Result<Option<Box<dyn GaussianPolicy>>> {
    let Some(path) = checkpoint else {
        return Ok(None);
    };
    // A run folder or checkpoint folder holds our actor; a file is a snapshot of ours or a
    // TorchScript actor from anywhere (e.g. Stable-Baselines3's, as `--advisor` takes).
    let policy: Box<dyn GaussianPolicy> = if path.is_dir() {
        Box::new(load_actor(path, device)?)
    } else {
        Box::new(
            selftransfer_policy::AdvisorPolicy::load(path, spec.obs_dim(), device)
                .with_context(|| format!("loading the policy from {}", path.display()))?,
        )
    };
    if policy.obs_dim() != spec.obs_dim() || policy.act_dim() != spec.act_dim() {
        bail!(
            "the policy has obs/act dims {}/{} but {} has {}/{}",
            policy.obs_dim(),
            policy.act_dim(),
            spec.name,
            spec.obs_dim(),
            spec.act_dim()
        );
    }
    Ok(Some(policy))
}

/// `eval --trace`: one CSV row per step (episode, t, reward, observation before the step,
/// action).
#[derive(Default)]
struct StepTrace {
    csv: String,
    /// The episode of the last row and its step index.
    at: Option<(u64, u32)>,
}

impl StepTrace {
    fn record(&mut self, episode: u64, r: &StepRecord) {
        use std::fmt::Write;
        if self.csv.is_empty() {
            self.csv.push_str("episode,t,reward");
            (0..r.obs.len()).for_each(|i| write!(self.csv, ",obs{i}").unwrap());
            (0..r.action.len()).for_each(|i| write!(self.csv, ",action{i}").unwrap());
            self.csv.push('\n');
        }
        let t = match self.at {
            Some((e, t)) if e == episode => t + 1,
            _ => 0,
        };
        self.at = Some((episode, t));
        write!(self.csv, "{episode},{t},{}", r.reward).unwrap();
        for v in r.obs.iter().chain(r.action) {
            write!(self.csv, ",{v}").unwrap();
        }
        self.csv.push('\n');
    }
}

fn positive_rate(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(r) if r.is_finite() && r > 0.0 => Ok(r),
        _ => Err(format!("{s:?} is not a positive request rate")),
    }
}

/// How `eval` and `render` act, from their flags.
fn action_choice(random: bool, zero: bool, deterministic: bool) -> ActionChoice {
    match (random, zero, deterministic) {
        (true, _, _) => ActionChoice::Random,
        (_, true, _) => ActionChoice::Zero,
        (_, _, true) => ActionChoice::Deterministic,
        _ => ActionChoice::Stochastic,
    }
}

/// An actor from a snapshot file or from a run folder's latest checkpoint.
fn load_actor(path: &Path, device: tch::Device) -> Result<GaussianActor> {
    let file = if path.is_dir() {
        let root = if path.join("checkpoints").is_dir() {
            path.join("checkpoints")
        } else {
            path.to_owned()
        };
        match selftransfer_learner::checkpoint::latest(&root) {
            Some(dir) => dir.join("actor.st"),
            None if path.join("actor.st").is_file() => path.join("actor.st"),
            None => bail!("{} holds no checkpoint", path.display()),
        }
    } else {
        path.to_owned()
    };
    let (actor, _) = GaussianActor::load_snapshot(&file, device)
        .with_context(|| format!("loading the policy from {}", path.display()))?;
    Ok(actor)
}
