//! The settings of every client channel.

use std::time::Duration;

use anyhow::Context;
use tonic::transport::Endpoint;

/// A gRPC endpoint for `host:port` (or a full URI) with the settings every client here uses:
/// no Nagle delay, a 5 s connect timeout, HTTP/2 keep-alive, and TLS when the process set it
/// up ([`crate::tls::set_client_tls`]).
pub fn endpoint(addr: &str) -> Result<Endpoint, tonic::transport::Error> {
    let tls = crate::tls::client_tls();
    let uri = if addr.contains("://") {
        addr.to_owned()
    } else if tls.is_some() {
        format!("https://{addr}")
    } else {
        format!("http://{addr}")
    };
    let endpoint = Endpoint::from_shared(uri)?
        .tcp_nodelay(true)
        .connect_timeout(Duration::from_secs(5))
        // A peer that stops answering pings (a hung process, a partition) is dropped within
        // about 20 s, even on an idle connection, so that calls fail over instead of hanging.
        .http2_keep_alive_interval(crate::connections::KEEP_ALIVE_INTERVAL)
        .keep_alive_timeout(crate::connections::KEEP_ALIVE_TIMEOUT)
        .keep_alive_while_idle(true);
    match tls {
        Some(config) => endpoint.tls_config(config.clone()),
        None => Ok(endpoint),
    }
}

/// Runs `call` (named `what` in errors) once, in a runtime of its own, on a channel to `addr` (TLS if the process set it up),
/// with `timeout_s` on the connection and on the call.
pub fn call<T, F, Fut>(addr: &str, timeout_s: f64, what: &str, call: F) -> anyhow::Result<T>
where
    F: FnOnce(tonic::transport::Channel) -> Fut,
    Fut: std::future::Future<Output = Result<T, tonic::Status>>,
{
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let timeout = Duration::from_secs_f64(timeout_s.max(0.01));
    runtime.block_on(async {
        let channel = endpoint(addr)?
            .connect_timeout(timeout)
            .timeout(timeout)
            .connect()
            .await
            .with_context(|| format!("connecting to {addr}"))?;
        call(channel)
            .await
            .with_context(|| format!("{what} of {addr}"))
    })
}
