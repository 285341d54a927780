//! `selftransfer learner`: the central learner as a gRPC service (`selftransfer.v1.LearnerService`).
//!
//! It is the same [`Trainer`] as the embedded `train` (same SAC learner, Self-Transfer
//! schedule, run folder, checkpoints and `--resume`); only the transitions arrive over the
//! network. One thread owns the trainer (libtorch state is not `Sync`); handlers send it
//! commands. Transitions are staged per actor environment until their episode ends, so a dead
//! actor's partial episode is never inserted; batches are de-duplicated by (run id, sequence).
//! A batch is acknowledged only after the updates it made due have run, which keeps the
//! updates-per-step ratio and slows actors down instead of dropping their data.
//!
//! With `--method dpd` two learner processes train side by side, each with its own actors, and
//! feed each other's distillation: each serves `DistillBatches` (states from its replay buffer
//! with its own actions and Q-values, answered between two gradient updates) and a fetcher
//! task keeps a few of its partner's batches ready, one per gradient update. A batch is at
//! most a few updates old when used; an update that finds none ready (the partner is down or
//! slow) skips its distillation step and is counted, and training goes on.

mod batch;
mod core;
mod grpc;
mod heartbeat;
mod metrics;
mod tasks;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Args;
use selftransfer_proto::v1 as pb;
use tokio::sync::watch;

use self::core::{Command, Core, CoreLinks, CoreSettings};
use self::grpc::LearnerServer;
use self::heartbeat::{Heartbeats, Ticker, forgive_stalls};
use self::tasks::{advisor_pusher, partner_fetcher};
use crate::config::{Method, TrainArgs, TrainConfig};
use crate::run::RunOptions;

#[derive(Args)]
pub struct LearnerArgs {
    #[command(flatten)]
    train: TrainArgs,
    /// Address to serve gRPC on (port 0: any free port; the chosen address is printed).
    #[arg(long, default_value = "127.0.0.1:50052")]
    listen: SocketAddr,
    /// The advisor service that receives each frozen advisor (needed by st-* methods).
    #[arg(long = "advisor-addr")]
    advisor_addr: Option<String>,
    /// File holding the advisor's admin token (or set SELFTRANSFER_ADMIN_TOKEN).
    #[arg(long)]
    admin_token_file: Option<PathBuf>,
    /// Run folder (the same files as `train`).
    #[arg(long, default_value = "runs/cluster")]
    out: PathBuf,
    /// Continue the run in --out from its latest checkpoint.
    #[arg(long)]
    resume: bool,
    /// Transitions per batch asked of actors.
    #[arg(long, default_value_t = 64)]
    batch_transitions: u32,
    /// New weights are published every this many updates (and at every reset).
    #[arg(long, default_value_t = 100)]
    publish_every_updates: u64,
    /// An actor silent this long is dead: its unfinished episodes are dropped.
    #[arg(long, default_value_t = 10.0)]
    actor_timeout_s: f64,
    /// Where to serve Prometheus metrics on /metrics (the `Status` counters).
    #[arg(long)]
    metrics_listen: Option<SocketAddr>,
    /// File holding the token actors must send (`authorization: Bearer`) with Register,
    /// SendTransitions and StreamWeights (or set SELFTRANSFER_ACTOR_TOKEN); without either
    /// those calls are open. Status stays open.
    #[arg(long)]
    actor_token_file: Option<PathBuf>,
    /// Method dpd: which of the two learners this is (0 or 1: its seed and its half of
    /// --steps, as in the embedded `train --method dpd`).
    #[arg(long, default_value_t = 0)]
    dpd_learner: u32,
    /// Method dpd: the partner learner's address, whose batches feed this learner's
    /// distillation steps (it is called with this learner's actor token).
    #[arg(long)]
    dpd_partner: Option<String>,
    /// Method dpd: partner batches fetched per call.
    #[arg(long, default_value_t = 16)]
    dpd_fetch_batches: u32,
}

/// The most states one `DistillBatches` call may ask for.
pub(crate) const MAX_DISTILL_STATES: u64 = 65_536;

/// Environments one actor may register with (its batches' `env_index` is below its count).
pub(crate) const MAX_ACTOR_ENVS: u32 = 4_096;

/// Recent batch sequences remembered per actor, so that a retried batch is recognised as a
/// duplicate while one never seen is never called one.
pub(crate) const SEEN_SEQUENCES: usize = 64;

/// Serves the learner until SIGINT or SIGTERM: resolves the run's configuration, opens the
/// run on the core thread, starts the background tasks and serves gRPC.
pub fn run(args: LearnerArgs, tls: Option<selftransfer_service::tls::ServerTls>) -> Result<()> {
    let cfg = resolve_config(&args)?;
    let admin_token = selftransfer_service::auth::admin_token(args.admin_token_file.as_ref())?;
    let actor_token = selftransfer_service::auth::actor_token(args.actor_token_file.as_ref())?;
    let dpd = cfg.method == Method::Dpd;
    let heartbeats = Heartbeats::default();
    let ticker: Ticker = Arc::new((Instant::now(), std::sync::atomic::AtomicU64::new(0)));
    let (distill_tx, distill_rx) = mpsc::channel();
    let (fetched_tx, fetched_rx) = tokio::sync::mpsc::channel(2);
    let (weights_tx, weights_rx) = watch::channel((0u64, Vec::new()));
    let (push_tx, push_rx) = watch::channel(None);
    let (commands_tx, commands_rx) = mpsc::channel();
    let links = CoreLinks {
        weights: weights_tx,
        advisor_push: push_tx,
        distill: dpd.then_some((distill_rx, fetched_rx)),
        heartbeats: heartbeats.clone(),
        ticker: ticker.clone(),
    };
    let settings = CoreSettings {
        batch_transitions: args.batch_transitions.max(1),
        publish_every: args.publish_every_updates.max(1),
        actor_timeout: Duration::from_secs_f64(args.actor_timeout_s.max(0.1)),
    };
    let opts = RunOptions {
        out: args.out.clone(),
        resume: args.resume,
        progress: false,
    };
    let core_thread = start_core(cfg.clone(), opts, settings, links, commands_rx)?;

    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    runtime.block_on(async move {
        tokio::spawn(forgive_stalls(heartbeats.clone(), ticker));
        if let Some(addr) = args.advisor_addr.clone() {
            tokio::spawn(advisor_pusher(addr, admin_token, push_rx));
        }
        if let Some(partner) = args.dpd_partner.clone() {
            let bearer = selftransfer_service::bearer(actor_token.clone())?;
            let request = pb::DistillBatchesRequest {
                batch_size: cfg.dpd.batch_size as u32,
                batches: args.dpd_fetch_batches.clamp(
                    1,
                    (MAX_DISTILL_STATES as usize / cfg.dpd.batch_size).max(1) as u32,
                ),
            };
            tokio::spawn(partner_fetcher(partner, bearer, request, fetched_tx));
        }
        let service = LearnerServer {
            commands: commands_tx,
            distill: dpd.then_some(distill_tx),
            heartbeats,
            weights: weights_rx,
            actor_token: actor_token.map(Arc::new),
        };
        serve(&args, service, tls.as_ref()).await
    })?;
    drop(core_thread); // the core thread ends with the process
    Ok(())
}

/// The run's configuration: the run folder's for `--resume` (`--steps` may extend it), else
/// resolved from the flags; for dpd, this learner's seed and share of the steps.
fn resolve_config(args: &LearnerArgs) -> Result<TrainConfig> {
    let cfg = if args.resume {
        let mut cfg = TrainConfig::load(&args.out.join("config.toml"))?;
        // `--steps` may extend a resumed run (for dpd: both learners' steps, as at the start).
        if let Some(steps) = args.train.steps {
            cfg.steps = steps;
            if cfg.method == Method::Dpd {
                cfg.steps = crate::dpd::learner_config(&cfg, args.dpd_learner).steps;
            }
        }
        cfg
    } else {
        TrainConfig::resolve(&args.train)?
    };
    let dpd = cfg.method == Method::Dpd;
    if dpd && args.dpd_learner > 1 {
        bail!("--dpd-learner is 0 or 1");
    }
    if dpd && args.dpd_partner.is_none() {
        bail!("--method dpd needs --dpd-partner (the other learner's address)");
    }
    if dpd && cfg.dpd.batch_size as u64 > MAX_DISTILL_STATES {
        bail!("--dpd-batch-size is at most {MAX_DISTILL_STATES} in the cluster");
    }
    if !dpd && args.dpd_partner.is_some() {
        bail!("--dpd-partner is for --method dpd");
    }
    // A resumed run's config.toml already holds this learner's seed and share of the steps.
    let cfg = if dpd && !args.resume {
        crate::dpd::learner_config(&cfg, args.dpd_learner)
    } else {
        cfg
    };
    if cfg.method.intersection().is_some() && args.advisor_addr.is_none() {
        bail!(
            "--method {} needs --advisor-addr (the advisor service)",
            cfg.method.name()
        );
    }
    Ok(cfg)
}

/// Starts the core thread and waits until it has opened the run (an error opening it is
/// returned here).
///
/// The trainer is opened on the thread that trains: libtorch's OpenMP pool belongs to the
/// first thread that runs a parallel op, and a second team (one opened here, one training
/// there) makes libgomp count more threads than cores and stop spinning, so every barrier
/// sleeps in the kernel (measured: Hopper updates 2.3x slower than `train`'s).
fn start_core(
    cfg: TrainConfig,
    opts: RunOptions,
    settings: CoreSettings,
    links: CoreLinks,
    commands: mpsc::Receiver<Command>,
) -> Result<std::thread::JoinHandle<Result<()>>> {
    let (opened_tx, opened_rx) = mpsc::channel::<Result<()>>();
    let thread = std::thread::Builder::new()
        .name("learner-core".into())
        .spawn(move || -> Result<()> {
            match Core::open(&cfg, &opts, settings, links) {
                Ok(core) => {
                    let _ = opened_tx.send(Ok(()));
                    core.run(commands)
                }
                Err(e) => {
                    let _ = opened_tx.send(Err(e));
                    Ok(())
                }
            }
        })?;
    opened_rx
        .recv()
        .context("the learner thread ended while opening the run")??;
    Ok(thread)
}

/// Binds `--listen`, says where it serves (one JSON line on stdout) and serves `service` with
/// health, reflection and, with `--metrics-listen`, its `Status` as Prometheus metrics.
async fn serve(
    args: &LearnerArgs,
    service: LearnerServer,
    tls: Option<&selftransfer_service::tls::ServerTls>,
) -> Result<()> {
    let details = serde_json::json!({"out": args.out, "tls": tls.is_some()});
    let listener = selftransfer_service::bind_announced(args.listen, "learner", details).await?;
    let connections = selftransfer_service::Connections::default();
    let server = service.clone();
    let counted = connections.clone();
    let render = move || {
        let (server, connections) = (server.clone(), counted.clone());
        async move {
            match server.ask(|reply| Command::Status { reply }).await {
                Ok(s) => metrics::learner_text(&s, &connections),
                Err(e) => format!("# the learner did not answer: {}\n# EOF\n", e.message()),
            }
        }
    };
    let grpc = pb::learner_service_server::LearnerServiceServer::new(service)
        .max_decoding_message_size(selftransfer_service::MAX_MESSAGE_BYTES)
        .max_encoding_message_size(selftransfer_service::MAX_MESSAGE_BYTES);
    selftransfer_service::serve(
        selftransfer_service::Grpc::new(grpc),
        listener,
        &connections,
        tls,
        args.metrics_listen.map(|addr| (addr, render)),
        selftransfer_service::shutdown_signal(),
    )
    .await
}
