//! Probes for scripts and healthchecks:
//! - `selftransfer health`: asks a service's standard gRPC health endpoint whether it serves;
//!   exits 0 only for SERVING (Docker healthchecks; Kubernetes probes gRPC health natively).
//! - `selftransfer status`: the learner service's counters (`LearnerService.Status`) as JSON.
//! - `selftransfer machine`: the CPU and the code paths it runs (CI prints it before the tests).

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

/// The CPU model, its SIMD features of interest, the intersection kernel level and libtorch's
/// threads, one fact per line.
pub fn machine() -> Result<String> {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let field = |name: &str| {
        cpuinfo
            .lines()
            .find(|l| l.split(':').next().is_some_and(|k| k.trim() == name))
            .and_then(|l| l.split_once(':'))
            .map(|(_, v)| v.trim().to_owned())
    };
    let model = field("model name").unwrap_or_else(|| "unknown".into());
    let flags = field("flags").unwrap_or_default();
    let flags: Vec<&str> = flags.split_whitespace().collect();
    let features: Vec<String> = ["avx2", "fma", "avx512f", "avx512_bf16", "amx_tile"]
        .iter()
        .map(|f| format!("{f}={}", if flags.contains(f) { "yes" } else { "no" }))
        .collect();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    Ok(format!(
        "cpu: {model} ({cores} cores)\ncpu features: {}\n{}\nlibtorch threads: {} (advisor forward: {}, {})",
        features.join(" "),
        selftransfer_policy::describe_kernel().map_err(anyhow::Error::msg)?,
        tch::get_num_threads(),
        selftransfer_policy::advisor_torch_threads().map_err(anyhow::Error::msg)?,
        selftransfer_policy::ADVISOR_THREADS_ENV,
    ))
}
