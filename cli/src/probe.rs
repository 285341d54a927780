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
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let timeout = Duration::from_secs_f64(args.timeout_s.max(0.01));
    let status = runtime.block_on(async {
        let channel = selftransfer_advisor::client::endpoint(&args.addr)?
            .connect_timeout(timeout)
            .timeout(timeout)
            .connect()
            .await
            .with_context(|| format!("connecting to {}", args.addr))?;
        let reply = HealthClient::new(channel)
            .check(HealthCheckRequest {
                service: args.service.clone(),
            })
            .await
            .with_context(|| format!("health check of {}", args.addr))?;
        anyhow::Ok(reply.into_inner().status())
    })?;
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

pub fn status(args: StatusArgs) -> Result<()> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let timeout = Duration::from_secs_f64(args.timeout_s.max(0.01));
    let s = runtime.block_on(async {
        let channel = selftransfer_advisor::client::endpoint(&args.learner)?
            .connect_timeout(timeout)
            .timeout(timeout)
            .connect()
            .await
            .with_context(|| format!("connecting to {}", args.learner))?;
        let reply = LearnerServiceClient::new(channel)
            .status(pb::StatusRequest {})
            .await
            .with_context(|| format!("Status of {}", args.learner))?;
        anyhow::Ok(reply.into_inner())
    })?;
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
        "phase": s.phase().as_str_name(),
        "last_episode_return": s.last_episode_return,
    });
    println!("{json}");
    Ok(())
}
