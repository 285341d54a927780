//! Assembles and runs the advisor server: the engine, and the gRPC service started with
//! health, reflection and the metrics endpoint.

use std::future::Future;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Context, Result};
use selftransfer_policy::{ActionScale, ActorConfig, AdvisorPolicy, GaussianActor};
use selftransfer_proto::v1::advisor_service_server::AdvisorServiceServer;
use selftransfer_service::Grpc;
use tch::Device;

use crate::engine::{self, EngineConfig};
use crate::metrics::Metrics;
use crate::service::AdvisorServer;
use crate::validate::Limits;

/// Everything `selftransfer advisor` configures.
#[derive(Clone, Debug)]
pub struct ServerConfig {
    /// The environment whose observations and actions the advisor maps.
    pub env: String,
    /// A snapshot or TorchScript file; `None` serves a freshly initialised actor (version 0).
    pub advisor: Option<PathBuf>,
    /// Seeds the fresh actor.
    pub seed: u64,
    /// The version of the advisor the server starts with.
    pub version: u64,
    pub engine: EngineConfig,
    pub limits: Limits,
    pub admin_token: Option<String>,
    pub device: Device,
    /// Where to serve `/metrics`; `None`: no metrics endpoint.
    pub metrics_addr: Option<SocketAddr>,
    /// Serve gRPC over TLS with this certificate and key.
    pub tls: Option<selftransfer_service::tls::ServerTls>,
}

impl ServerConfig {
    pub fn new(env: &str) -> Self {
        Self {
            env: env.to_owned(),
            advisor: None,
            seed: 0,
            version: 0,
            engine: EngineConfig::default(),
            limits: Limits::default(),
            admin_token: None,
            device: Device::Cpu,
            metrics_addr: None,
            tls: None,
        }
    }
}

/// Builds the service (loads or initialises the advisor and starts the engine).
pub fn build(config: &ServerConfig, metrics: Arc<Metrics>) -> Result<AdvisorServer> {
    let spec = selftransfer_envs::make(&config.env)?.spec().clone();
    let (obs_dim, act_dim) = (spec.obs_dim(), spec.act_dim());
    let (advisor, origin) = match &config.advisor {
        Some(path) => {
            let advisor = AdvisorPolicy::load(path, obs_dim, config.device)
                .with_context(|| format!("loading the advisor from {}", path.display()))?;
            let origin = match advisor {
                AdvisorPolicy::Native(_) => "snapshot",
                AdvisorPolicy::TorchScript { .. } => "torchscript",
            };
            (advisor, origin)
        }
        None => {
            let scale = ActionScale::new(
                spec.action_space.low.clone(),
                spec.action_space.high.clone(),
            );
            let actor = selftransfer_policy::with_torch_seed(config.seed, || {
                GaussianActor::new(ActorConfig::new(obs_dim, act_dim, scale), config.device)
            });
            (AdvisorPolicy::Native(actor), "init")
        }
    };
    anyhow::ensure!(
        advisor.act_dim() == act_dim,
        "the advisor acts in {} dimensions, {} in {act_dim}",
        advisor.act_dim(),
        spec.name
    );
    let engine = engine::start(
        advisor,
        config.version,
        origin,
        config.engine.clone(),
        metrics.clone(),
    )?;
    Ok(AdvisorServer::new(
        engine,
        spec,
        config.limits.clone(),
        config.admin_token.clone(),
        metrics,
        config.device,
    ))
}

/// Serves the advisor on `listener` until `shutdown` resolves.
pub async fn serve(
    config: ServerConfig,
    listener: tokio::net::TcpListener,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<()> {
    let metrics = Arc::new(Metrics::default());
    let service = build(&config, metrics.clone())?;
    let max = config.limits.max_message_bytes;
    let advisor = AdvisorServiceServer::new(service)
        .max_decoding_message_size(max)
        .max_encoding_message_size(max);
    let connections = metrics.connections.clone();
    let render = move || {
        let metrics = metrics.clone();
        async move { metrics.encode() }
    };
    selftransfer_service::serve(
        Grpc::new(advisor),
        listener,
        &connections,
        config.tls.as_ref(),
        config.metrics_addr.map(|addr| (addr, render)),
        shutdown,
    )
    .await
}
