//! `selftransfer advisor`: the frozen-advisor gRPC service as a process.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Result;
use clap::Args;
use selftransfer_advisor::{EngineConfig, Limits, ServerConfig};
use selftransfer_policy::parse_device;

#[derive(Args)]
pub struct AdvisorArgs {
    /// Address to serve gRPC on (port 0: any free port; the chosen address is printed).
    #[arg(long, default_value = "127.0.0.1:50051")]
    listen: SocketAddr,
    /// Environment whose observations and actions the advisor maps.
    #[arg(long, default_value = "pendulum")]
    env: String,
    /// Actor snapshot or TorchScript file to serve; without it, a freshly initialised actor
    /// (seeded by --seed) is served as version 0 until a `LoadAdvisor` replaces it.
    #[arg(long, alias = "advisor")]
    snapshot: Option<PathBuf>,
    /// Seeds the freshly initialised actor (without --snapshot). Queries without a seed are
    /// answered from seeds drawn from the OS.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Version of the advisor served at start.
    #[arg(long = "advisor-version", default_value_t = 0)]
    version: u64,
    /// File holding the admin token required by `LoadAdvisor` (or set SELFTRANSFER_ADMIN_TOKEN).
    /// Without either, admin calls are refused.
    #[arg(long)]
    admin_token_file: Option<PathBuf>,
    /// Where to serve Prometheus metrics on /metrics.
    #[arg(long)]
    metrics_listen: Option<SocketAddr>,
    /// A batch closes at this many states ...
    #[arg(long, default_value_t = 256)]
    max_batch_states: usize,
    /// ... or this long after its first request arrived, whichever comes first.
    #[arg(long, default_value_t = 100)]
    batch_wait_us: u64,
    /// Requests waiting beyond this are refused with RESOURCE_EXHAUSTED.
    #[arg(long, default_value_t = 1024)]
    queue_capacity: usize,
    /// Intersection threads (0: one per core).
    #[arg(long, default_value_t = 0)]
    workers: usize,
    /// N of queries that give none.
    #[arg(long, default_value_t = Limits::default().default_candidates)]
    default_candidates: u32,
    /// The largest N a query may ask for (OUT_OF_RANGE above).
    #[arg(long, default_value_t = Limits::default().max_candidates)]
    max_candidates: u32,
    /// The most states one request may hold (OUT_OF_RANGE above).
    #[arg(long, default_value_t = Limits::default().max_states_per_request)]
    max_states_per_request: u32,
    /// Most work one request may ask for: states x candidates (Info reports it).
    #[arg(long, default_value_t = Limits::default().max_candidates_per_request)]
    max_candidates_per_request: u64,
    /// Largest gRPC message accepted or sent, in MiB (advisor weights travel in messages).
    #[arg(long, default_value_t = Limits::default().max_message_bytes >> 20)]
    max_message_mib: usize,
    /// cpu, cuda or cuda:N: where the advisor's forward pass runs.
    #[arg(long, default_value = "cpu")]
    device: String,
}

impl AdvisorArgs {
    fn config(&self) -> Result<ServerConfig> {
        let workers = if self.workers == 0 {
            std::thread::available_parallelism().map_or(1, |n| n.get())
        } else {
            self.workers
        };
        Ok(ServerConfig {
            env: self.env.clone(),
            advisor: self.snapshot.clone(),
            seed: self.seed,
            version: self.version,
            engine: EngineConfig {
                max_batch_states: self.max_batch_states.max(1),
                max_batch_wait: Duration::from_micros(self.batch_wait_us),
                queue_capacity: self.queue_capacity.max(1),
                workers,
            },
            limits: Limits {
                default_candidates: self.default_candidates,
                max_candidates: self.max_candidates,
                max_states_per_request: self.max_states_per_request,
                max_candidates_per_request: self.max_candidates_per_request,
                max_message_bytes: self.max_message_mib << 20,
                ..Limits::default()
            },
            admin_token: selftransfer_service::auth::admin_token(self.admin_token_file.as_ref())?,
            device: parse_device(&self.device).map_err(anyhow::Error::msg)?,
            metrics_addr: self.metrics_listen,
            tls: None,
        })
    }
}

pub fn advisor(args: AdvisorArgs, tls: Option<selftransfer_service::tls::ServerTls>) -> Result<()> {
    // The engine's forward passes are small; intersections use their own threads.
    tch::set_num_threads(1);
    let mut config = args.config()?;
    config.tls = tls;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    runtime.block_on(async move {
        let details = serde_json::json!({"env": config.env, "tls": config.tls.is_some()});
        let listener =
            selftransfer_service::bind_announced(args.listen, "advisor", details).await?;
        selftransfer_advisor::serve(config, listener, selftransfer_service::shutdown_signal()).await
    })
}
