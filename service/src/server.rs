//! Starting a gRPC server: the application service beside the standard health service and
//! server reflection, over TLS when configured, with an optional metrics endpoint.

use std::future::Future;
use std::net::SocketAddr;

use anyhow::{Context, Result};
use tonic::service::Routes;

use crate::connections::{self, Connections};
use crate::tls::ServerTls;

/// The largest gRPC message the learner and its clients send or accept (weights and transition
/// batches travel in messages); the advisor's is a setting with this default.
pub const MAX_MESSAGE_BYTES: usize = 64 << 20;

/// The application service a server runs: its routes and its gRPC name, which the health
/// service reports as serving.
pub struct Grpc {
    pub name: &'static str,
    pub routes: Routes,
}

impl Grpc {
    /// `service` (a generated `…Server`), reported under its gRPC name.
    pub fn new<S>(service: S) -> Self
    where
        S: tonic::server::NamedService
            + tonic::codegen::Service<
                tonic::codegen::http::Request<tonic::body::Body>,
                Error = std::convert::Infallible,
            > + Clone
            + Send
            + Sync
            + 'static,
        S::Response: axum::response::IntoResponse,
        S::Future: Send + 'static,
    {
        Self {
            name: S::NAME,
            routes: Routes::new(service),
        }
    }
}

/// Serves `grpc` with health and reflection on `listener` until `shutdown` resolves, over TLS
/// when `tls` is set, with keep-alive, counting its connections in `connections`; with
/// `metrics`, `GET /metrics` on that address answers `render()`.
pub async fn serve<F, Fut>(
    grpc: Grpc,
    listener: tokio::net::TcpListener,
    connections: &Connections,
    tls: Option<&ServerTls>,
    metrics: Option<(SocketAddr, F)>,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<()>
where
    F: Fn() -> Fut + Clone + Send + Sync + 'static,
    Fut: Future<Output = String> + Send + 'static,
{
    if let Some((addr, render)) = metrics {
        crate::metrics::spawn(addr, render).await?;
    }
    let (health_reporter, health) = tonic_health::server::health_reporter();
    health_reporter
        .set_service_status(grpc.name, tonic_health::ServingStatus::Serving)
        .await;
    // Both reflection versions: grpcurl before 1.8.8 and Python's stock client speak v1alpha.
    let reflection_v1 = reflection(grpc.name)
        .build_v1()
        .context("building the reflection service")?;
    let reflection_v1alpha = reflection(grpc.name)
        .build_v1alpha()
        .context("building the reflection service")?;
    let mut builder = connections::server_builder();
    if let Some(tls) = tls {
        builder = builder
            .tls_config(tls.config()?)
            .context("setting up TLS")?;
    }
    builder
        .add_routes(
            grpc.routes
                .add_service(health)
                .add_service(reflection_v1)
                .add_service(reflection_v1alpha),
        )
        .serve_with_incoming_shutdown(connections.incoming(listener), shutdown)
        .await
        .context("serving gRPC")
}

/// The services a server answers, as server reflection lists them.
const STANDARD_SERVICES: [&str; 3] = [
    "grpc.health.v1.Health",
    "grpc.reflection.v1.ServerReflection",
    "grpc.reflection.v1alpha.ServerReflection",
];

/// Server reflection that describes every selftransfer message but lists only the services this
/// server answers: `service` and the standard ones.
fn reflection(service: &str) -> tonic_reflection::server::Builder<'static> {
    let builder = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(selftransfer_proto::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .with_service_name(service);
    STANDARD_SERVICES
        .iter()
        .fold(builder, |b, name| b.with_service_name(*name))
}

/// Binds `addr` and prints the one JSON line on stdout that says where `service` listens,
/// `{"event": "listening", "service": ..., "addr": ...}` with the fields of `details` added:
/// tests, scripts and the local cluster wait for it.
pub async fn bind_announced(
    addr: SocketAddr,
    service: &str,
    details: serde_json::Value,
) -> Result<tokio::net::TcpListener> {
    let listener = tokio::net::TcpListener::bind(addr)
        .await
        .with_context(|| format!("binding {addr}"))?;
    let bound = listener.local_addr()?;
    let mut line = serde_json::json!({
        "event": "listening",
        "service": service,
        "addr": bound.to_string(),
    });
    if let (Some(line), serde_json::Value::Object(details)) = (line.as_object_mut(), details) {
        line.extend(details);
    }
    println!("{line}");
    tracing::info!(addr = %bound, "{service} serving");
    Ok(listener)
}

/// Resolves on SIGINT or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        if let Ok(mut s) = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        {
            s.recv().await;
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
    tracing::info!("shutting down");
}
