//! Probes for scripts and healthchecks:
//! - `selftransfer health`: asks a service's standard gRPC health endpoint whether it serves;
//!   exits 0 only for SERVING (Docker healthchecks; Kubernetes probes gRPC health natively).
//! - `selftransfer status`: the learner service's counters (`LearnerService.Status`) as JSON.
//! - `selftransfer machine`: the CPU and the code paths it runs (CI prints it before the tests).

use anyhow::{Result, bail};
use clap::Args;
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
    /// Seconds to wait for the answer.
    #[arg(long, default_value_t = 3.0)]
    timeout_s: f64,
}

pub fn health(args: HealthArgs) -> Result<()> {
    let request = HealthCheckRequest {
        service: args.service.clone(),
    };
    let status = selftransfer_service::channel::call(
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
    /// Seconds to wait for the answer.
    #[arg(long, default_value_t = 5.0)]
    timeout_s: f64,
}

pub fn status(args: StatusArgs) -> Result<()> {
    let s = selftransfer_learner::client::status(&args.learner, args.timeout_s)?;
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
        "cpu: {model} ({cores} cores)\ncpu features: {}\n{}\n{}\nlibtorch threads: {} (advisor forward: {}, {})",
        features.join(" "),
        selftransfer_policy::describe_kernel().map_err(anyhow::Error::msg)?,
        selftransfer_sac::describe_gemm().map_err(anyhow::Error::msg)?,
        tch::get_num_threads(),
        selftransfer_policy::advisor_torch_threads().map_err(anyhow::Error::msg)?,
        selftransfer_policy::ADVISOR_THREADS_ENV,
    ))
}
