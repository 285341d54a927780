//! `selftransfer advise`: one manual intersection query, printed as JSON: to an advisor
//! service, or (`--snapshot`) answered in this process by the same `Advise` code the embedded
//! `train` acts through. For one seed both answer alike.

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
    /// sampled, gaussian-product, min or ppr.
    #[arg(long, default_value = "sampled")]
    method: Method,
    /// N, advisor candidates per state (default: the advisor's).
    #[arg(long)]
    candidates: Option<u32>,
    /// psi, the advisor's probability under ppr (default: the advisor's).
    #[arg(long)]
    psi: Option<f64>,
    /// Seeds the answer (the same seed gives the same actions; default: random).
    #[arg(long)]
    seed: Option<u64>,
    /// Answer in this process from this advisor (our snapshot or TorchScript) instead of
    /// asking a service; needs --env.
    #[arg(long, requires = "env")]
    snapshot: Option<std::path::PathBuf>,
    /// The environment the snapshot acts in (its observation size), with --snapshot.
    #[arg(long)]
    env: Option<String>,
}

fn floats(name: &str, text: &str) -> Result<Vec<f32>> {
    serde_json::from_str(text).with_context(|| format!("--{name} must be a JSON array of numbers"))
}

pub fn advise(args: AdviseArgs) -> Result<()> {
    if let Some(path) = &args.snapshot {
        return advise_in_process(&args, path);
    }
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

/// The query answered by `Advise for AdvisorPolicy`, with the service's defaults for the
/// options left out (`Limits::default()`: candidates, psi; and a random seed).
fn advise_in_process(args: &AdviseArgs, path: &std::path::Path) -> Result<()> {
    use selftransfer_actor::{ActionSource, AdviceQuery, Advise, StepAdvice};
    let env = args.env.as_deref().context("--snapshot needs --env")?;
    let spec = selftransfer_envs::make(env)?.spec().clone();
    // The service's engine forwards with this many libtorch threads; so does this process, so
    // that both compute the same bits.
    tch::set_num_threads(selftransfer_policy::advisor_torch_threads().map_err(anyhow::Error::msg)?);
    let advisor = selftransfer_policy::AdvisorPolicy::load(path, spec.obs_dim(), tch::Device::Cpu)?;
    let (obs, mean, log_std) = (
        floats("obs", &args.obs)?,
        floats("mean", &args.mean)?,
        floats("log-std", &args.log_std)?,
    );
    let states = mean.len() / advisor.act_dim().max(1);
    anyhow::ensure!(states > 0, "--mean holds no state");
    let limits = selftransfer_advisor::Limits::default();
    let params = selftransfer_policy::intersection::Params {
        method: args.method,
        candidates: args.candidates.unwrap_or(limits.default_candidates) as usize,
        psi: args.psi.unwrap_or(limits.default_psi),
    };
    let query = AdviceQuery {
        obs: &obs,
        learner_mean: &mean,
        learner_log_std: &log_std,
        params,
        seed: args.seed.unwrap_or_else(rand::random),
    };
    let mut actions = vec![0.0; mean.len()];
    let mut advice = vec![StepAdvice::Unadvised; states];
    advisor.intersect(&query, &mut actions, &mut advice)?;
    let (sources, accepted_index): (Vec<&str>, Vec<i64>) = advice
        .iter()
        .map(|a| match a {
            StepAdvice::Advised {
                source,
                accepted_index,
                ..
            } => (
                match source {
                    ActionSource::Advisor => "advisor",
                    ActionSource::Product => "product",
                    _ => "learner",
                },
                accepted_index.map_or(-1, i64::from),
            ),
            _ => ("learner", -1),
        })
        .unzip();
    println!(
        "{}",
        serde_json::json!({
            "actions": actions,
            "sources": sources,
            "accepted_index": accepted_index,
            "advisor": "in-process",
        })
    );
    Ok(())
}
