//! `selftransfer advise`: one manual query to an advisor service, printed as JSON.

use anyhow::{Context, Result};
use clap::Args;
use selftransfer_advisor::AdvisorClient;
use selftransfer_policy::intersection::Method;
use selftransfer_proto::v1 as pb;

#[derive(Args)]
pub struct AdviseArgs {
    /// The advisor, e.g. 127.0.0.1:50051.
    #[arg(long, default_value = "127.0.0.1:50051")]
    addr: String,
    /// Observations as a JSON array (one state, or B states back to back).
    #[arg(long)]
    obs: String,
    /// The learner's pre-tanh mean per state (JSON array).
    #[arg(long)]
    mean: String,
    /// The learner's pre-tanh log standard deviation per state (JSON array).
    #[arg(long, allow_hyphen_values = true)]
    log_std: String,
    #[arg(long, default_value = "sampled")]
    method: Method,
    #[arg(long)]
    candidates: Option<u32>,
    #[arg(long)]
    psi: Option<f64>,
    #[arg(long)]
    seed: Option<u64>,
}

fn floats(name: &str, text: &str) -> Result<Vec<f32>> {
    serde_json::from_str(text).with_context(|| format!("--{name} must be a JSON array of numbers"))
}

pub fn advise(args: AdviseArgs) -> Result<()> {
    let request = pb::IntersectRequest {
        observations: floats("obs", &args.obs)?,
        learner_mean: floats("mean", &args.mean)?,
        learner_log_std: floats("log-std", &args.log_std)?,
        method: selftransfer_advisor::validate::to_proto(args.method) as i32,
        candidates: args.candidates,
        psi: args.psi,
        seed: args.seed,
        request_id: 0,
    };
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let reply = runtime.block_on(async {
        let client = AdvisorClient::connect(&args.addr).await?;
        client.intersect(request).await
    })?;
    let sources: Vec<&str> = reply
        .sources
        .iter()
        .map(|&s| match pb::ActionSource::try_from(s) {
            Ok(pb::ActionSource::Advisor) => "advisor",
            Ok(pb::ActionSource::Learner) => "learner",
            Ok(pb::ActionSource::Product) => "product",
            _ => "unknown",
        })
        .collect();
    println!(
        "{}",
        serde_json::json!({
            "actions": reply.actions,
            "sources": sources,
            "accepted_index": reply.accepted_index,
            "examined": reply.examined,
            "advisor_version": reply.advisor_version,
        })
    );
    Ok(())
}
