//! The Prometheus endpoint: OpenMetrics text on `GET /metrics`, rendered at each scrape.

use std::net::SocketAddr;

use prometheus_client::registry::Registry;

/// Registers `build_info{version="…"} 1`: which release a scraped process runs.
pub fn register_build_info(registry: &mut Registry) {
    let info =
        prometheus_client::metrics::info::Info::new(vec![("version", env!("CARGO_PKG_VERSION"))]);
    registry.register("build", "The selftransfer release this process runs", info);
}

/// The OpenMetrics text exposition of `registry`.
pub fn encode(registry: &Registry) -> String {
    let mut text = String::new();
    prometheus_client::encoding::text::encode(&mut text, registry)
        .expect("writing to a String cannot fail");
    text
}

/// Serves `GET /metrics` with the OpenMetrics text that `render` produces at each scrape.
pub async fn serve_text<F, Fut>(listener: tokio::net::TcpListener, render: F) -> std::io::Result<()>
where
    F: Fn() -> Fut + Clone + Send + Sync + 'static,
    Fut: std::future::Future<Output = String> + Send + 'static,
{
    use axum::routing::get;
    let app = axum::Router::new().route(
        "/metrics",
        get(move || {
            let render = render.clone();
            async move {
                (
                    [(
                        axum::http::header::CONTENT_TYPE,
                        "application/openmetrics-text; version=1.0.0; charset=utf-8",
                    )],
                    render().await,
                )
            }
        }),
    );
    axum::serve(listener, app).await
}

/// Binds the metrics listener, logging where it serves.
pub async fn bind(addr: SocketAddr) -> std::io::Result<tokio::net::TcpListener> {
    let listener = tokio::net::TcpListener::bind(addr).await?;
    tracing::info!(addr = %listener.local_addr()?, "metrics on /metrics");
    Ok(listener)
}

/// Binds `addr` and serves `render()` on it in the background of the current runtime.
pub async fn spawn<F, Fut>(addr: SocketAddr, render: F) -> anyhow::Result<()>
where
    F: Fn() -> Fut + Clone + Send + Sync + 'static,
    Fut: std::future::Future<Output = String> + Send + 'static,
{
    use anyhow::Context;
    let listener = bind(addr)
        .await
        .with_context(|| format!("binding the metrics address {addr}"))?;
    tokio::spawn(async move {
        if let Err(e) = serve_text(listener, render).await {
            tracing::warn!("metrics endpoint stopped: {e}");
        }
    });
    Ok(())
}
