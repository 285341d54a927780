//! Probes for scripts and healthchecks:
//! - `selftransfer health`: asks a service's standard gRPC health endpoint whether it serves;
//!   exits 0 only for SERVING (Docker healthchecks; Kubernetes probes gRPC health natively).
//! - `selftransfer status`: the learner service's counters (`LearnerService.Status`) as JSON.

use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Args;
use selftransfer_proto::v1 as pb;
use selftransfer_proto::v1::learner_service_client::LearnerServiceClient;
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

/// Runs `call` (named `what` in errors) on a channel to `addr` (TLS if the process set it up),
/// with `timeout_s` on the connection and on the call.
fn with_channel<T, F, Fut>(addr: &str, timeout_s: f64, what: &str, call: F) -> Result<T>
where
    F: FnOnce(tonic::transport::Channel) -> Fut,
    Fut: std::future::Future<Output = Result<T, tonic::Status>>,
{
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let timeout = Duration::from_secs_f64(timeout_s.max(0.01));
    runtime.block_on(async {
        let channel = selftransfer_advisor::client::endpoint(addr)?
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

#[derive(Args)]
pub struct HealthArgs {
    /// The service, e.g. 127.0.0.1:50051.
    #[arg(long, default_value = "127.0.0.1:50051")]
    addr: String,
    /// The service name to ask about (empty: the server as a whole), e.g.
    /// selftransfer.v1.AdvisorService.
    #[arg(long, default_value = "")]
    service: String,
    #[arg(long, default_value_t = 3.0)]
    timeout_s: f64,
}

pub fn health(args: HealthArgs) -> Result<()> {
    let request = HealthCheckRequest {
        service: args.service.clone(),
    };
    let status = with_channel(
        &args.addr,
        args.timeout_s,
        "health check",
        |channel| async move {
            let reply = HealthClient::new(channel).check(request).await?;
            Ok(reply.into_inner().status())
        },
    )?;
    println!("{}", status.as_str_name());
    if status != ServingStatus::Serving {
        bail!("{} is not serving ({})", args.addr, status.as_str_name());
    }
    Ok(())
}

#[derive(Args)]
pub struct StatusArgs {
    /// The learner service, e.g. 127.0.0.1:50052.
    #[arg(long, default_value = "127.0.0.1:50052")]
    learner: String,
    #[arg(long, default_value_t = 5.0)]
    timeout_s: f64,
}

/// The learner service's `Status`.
pub fn learner_status(addr: &str, timeout_s: f64) -> Result<pb::StatusResponse> {
    with_channel(addr, timeout_s, "Status", |channel| async move {
        let reply = LearnerServiceClient::new(channel)
            .status(pb::StatusRequest {})
            .await?;
        Ok(reply.into_inner())
    })
}

pub fn status(args: StatusArgs) -> Result<()> {
    let s = learner_status(&args.learner, args.timeout_s)?;
    let json = serde_json::json!({
        "env_steps": s.env_steps,
        "episodes": s.episodes,
        "updates": s.updates,
        "advisor_version": s.advisor_version,
        "replay_size": s.replay_size,
        "updates_per_insert": s.updates_per_insert,
        "policy_version": s.policy_version,
        "live_actors": s.live_actors,
        "duplicate_batches": s.duplicate_batches,
        "dropped_transitions": s.dropped_transitions,
        "fallback_steps": s.fallback_steps,
        "mean_policy_lag": s.mean_policy_lag,
        "distill_steps": s.distill_steps,
        "distill_skipped": s.distill_skipped,
        "partner_env_steps": s.partner_env_steps,
        "phase": s.phase().as_str_name(),
        "last_episode_return": s.last_episode_return,
    });
    println!("{json}");
    Ok(())
}
