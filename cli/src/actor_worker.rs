//! `selftransfer actor`: a rollout worker. It steps K environments with the same `Rollout` and
//! `ActionSelector` as the embedded `train`, follows the learner's weights, asks the advisor
//! service to intersect its policy with the advisor's for all K states at once, and sends its
//! transitions to the learner in numbered batches (re-sent with the same number until
//! acknowledged, so a retry is never inserted twice). While the advisor is unreachable it acts
//! with its own policy and counts those steps; it reconnects with backoff.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{Context, Result};
use clap::Args;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use selftransfer_actor::{ActionChoice, ActionSelector, Rollout};
use selftransfer_advisor::AdvisorClient;
use selftransfer_policy::GaussianActor;
use selftransfer_policy::distribution::sample_squashed;
use selftransfer_proto::v1 as pb;
use selftransfer_proto::v1::learner_service_client::LearnerServiceClient;
use tonic::Code;
use tonic::transport::Channel;

use crate::service_metrics::ActorMetrics;

#[derive(Args)]
pub struct ActorArgs {
    /// The learner service.
    #[arg(long, default_value = "127.0.0.1:50052")]
    learner: String,
    /// The advisor service (needed by st-* methods).
    #[arg(long)]
    advisor: Option<String>,
    /// Environments stepped by this worker.
    #[arg(long, default_value_t = 1)]
    envs: usize,
    /// A name for the learner's logs.
    #[arg(long, default_value = "actor")]
    name: String,
    /// Where to serve Prometheus metrics on /metrics (steps, advised and fallback steps,
    /// advisor latency, ...).
    #[arg(long)]
    metrics_listen: Option<std::net::SocketAddr>,
    /// File holding the learner's actor token (or set SELFTRANSFER_ACTOR_TOKEN).
    #[arg(long)]
    actor_token_file: Option<std::path::PathBuf>,
}

/// The `authorization` header value of the actor token, parsed once.
pub type Bearer = tonic::metadata::MetadataValue<tonic::metadata::Ascii>;

/// The header value of an actor token (`None` passes through).
pub fn bearer(token: Option<String>) -> Result<Option<Bearer>> {
    token
        .map(|t| format!("Bearer {t}").parse())
        .transpose()
        .context("the actor token is not a valid header value")
}

/// A request carrying the actor token, when there is one.
pub fn authed<T>(message: T, token: Option<&Bearer>) -> tonic::Request<T> {
    let mut request = tonic::Request::new(message);
    if let Some(t) = token {
        request.metadata_mut().insert("authorization", t.clone());
    }
    request
}

/// The newest weights received from the learner.
type Latest = Arc<Mutex<Option<pb::Weights>>>;

struct Batch {
    sequence: u64,
    b: pb::TransitionBatch,
}

pub fn actor(args: ActorArgs) -> Result<()> {
    tch::set_num_threads(1);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    let token = bearer(crate::serve::read_token(
        args.actor_token_file.as_ref(),
        "SELFTRANSFER_ACTOR_TOKEN",
        "actor",
    )?)?;
    let metrics = Arc::new(ActorMetrics::default());
    if let Some(addr) = args.metrics_listen {
        let m = metrics.clone();
        crate::service_metrics::spawn(&runtime, addr, move || {
            let m = m.clone();
            async move { m.encode() }
        })?;
    }
    let mut backoff = Duration::from_millis(100);
    loop {
        match run_session(&runtime, &args, &metrics, token.as_ref()) {
            Ok(()) => return Ok(()), // the run is done
            Err(e)
                if e.downcast_ref::<tonic::Status>()
                    .is_some_and(|s| s.code() == Code::Unauthenticated) =>
            {
                // Retrying cannot fix a missing or wrong token.
                return Err(e.context("the learner refused this actor"));
            }
            Err(e) => {
                tracing::warn!("actor session ended: {e:#}; reconnecting in {backoff:?}");
                std::thread::sleep(backoff);
                backoff = (backoff * 2).min(Duration::from_secs(5));
            }
        }
    }
}

/// One registration: runs until the learner says the run is done (Ok) or the learner is lost
/// (Err: the caller registers again, as a new run id).
fn run_session(
    runtime: &tokio::runtime::Runtime,
    args: &ActorArgs,
    metrics: &ActorMetrics,
    token: Option<&Bearer>,
) -> Result<()> {
    // Lazy channels spawn their connection tasks on the ambient runtime.
    let _context = runtime.enter();
    let channel: Channel =
        runtime.block_on(selftransfer_advisor::client::endpoint(&args.learner)?.connect())?;
    let mut learner = LearnerServiceClient::new(channel)
        .max_decoding_message_size(64 << 20)
        .max_encoding_message_size(64 << 20);
    let reg = runtime
        .block_on(learner.register(authed(
            pb::RegisterRequest {
                actor_name: args.name.clone(),
                envs: args.envs as u32,
            },
            token,
        )))?
        .into_inner();
    tracing::info!(run_id = %reg.run_id, method = %reg.method, "registered");
    metrics.sessions.inc();
    let env_name = reg
        .env
        .as_ref()
        .context("register reply without env")?
        .name
        .clone();
    let advisor = match &args.advisor {
        Some(addr) => Some(AdvisorClient::connect_lazy(addr)?.with_retry(
            selftransfer_advisor::client::RetryPolicy {
                attempts: 2,
                ..Default::default()
            },
        )),
        None => None,
    };
    let intersection = pb::IntersectionMethod::try_from(reg.intersection)
        .unwrap_or(pb::IntersectionMethod::Unspecified);

    // Weights follow the learner in the background.
    let latest: Latest = Arc::new(Mutex::new(None));
    let weights_task = {
        let latest = latest.clone();
        let mut client = learner.clone();
        let request = authed(
            pb::WeightsRequest {
                run_id: reg.run_id.clone(),
            },
            token,
        );
        runtime.spawn(async move {
            let mut stream = client.stream_weights(request).await?.into_inner();
            while let Some(w) = stream.message().await? {
                *latest.lock().unwrap_or_else(|e| e.into_inner()) = Some(w);
            }
            Ok::<(), tonic::Status>(())
        })
    };

    let k = args.envs.max(1);
    let mut rollouts: Vec<Rollout> = (0..k)
        .map(|i| {
            selftransfer_envs::make(&env_name)
                .map(|env| Rollout::new(env, reg.seed.wrapping_add(i as u64 * 7919), 0))
        })
        .collect::<Result<_, _>>()?;
    let spec = rollouts[0].env().spec().clone();
    let (obs_dim, act_dim) = (spec.obs_dim(), spec.act_dim());
    let mut rng = ChaCha8Rng::seed_from_u64(reg.seed ^ 0x5eed);
    let mut selector = ActionSelector::new(act_dim);
    let mut policy: Option<(u64, GaussianActor)> = None;
    let mut phase = pb::ActPhase::try_from(reg.phase).unwrap_or(pb::ActPhase::Random);
    let mut batch = Batch {
        sequence: 0,
        b: pb::TransitionBatch {
            run_id: reg.run_id.clone(),
            ..Default::default()
        },
    };
    let (mut obs_all, mut mean, mut log_std) = (
        vec![0.0f32; k * obs_dim],
        vec![0.0f32; k * act_dim],
        vec![0.0f32; k * act_dim],
    );
    let mut advised_now = vec![false; k];
    let mut fallback_logged = false;
    let result = loop {
        if phase == pb::ActPhase::Done {
            break Ok(());
        }
        if weights_task.is_finished() {
            break Err(anyhow::anyhow!("the weights stream from the learner ended"));
        }
        if let Some(w) = latest.lock().unwrap_or_else(|e| e.into_inner()).take()
            && policy.as_ref().is_none_or(|(v, _)| *v < w.version)
        {
            let (actor, _) = GaussianActor::load_snapshot_bytes(&w.snapshot, tch::Device::Cpu)
                .context("the learner's weights")?;
            metrics.policy_version.set(w.version as i64);
            policy = Some((w.version, actor));
        }
        // Choose the K actions.
        let want_advice =
            phase == pb::ActPhase::Advised && intersection != pb::IntersectionMethod::Unspecified;
        let mut advised_ok = false;
        if let (true, Some((_, actor)), Some(client)) = (want_advice, &policy, &advisor) {
            for (i, r) in rollouts.iter().enumerate() {
                obs_all[i * obs_dim..(i + 1) * obs_dim].copy_from_slice(r.obs());
            }
            actor.gaussian_params(&obs_all, &mut mean, &mut log_std);
            let request = pb::IntersectRequest {
                observations: obs_all.clone(),
                learner_mean: mean.clone(),
                learner_log_std: log_std.clone(),
                method: intersection as i32,
                candidates: Some(reg.candidates),
                psi: Some(reg.psi),
                seed: Some(rand::Rng::random(&mut rng)),
                request_id: batch.sequence,
            };
            let asked = std::time::Instant::now();
            let answer = runtime.block_on(client.intersect(request));
            metrics
                .advisor_latency_seconds
                .observe(asked.elapsed().as_secs_f64());
            match answer {
                Ok(reply) if reply.actions.len() == k * act_dim => {
                    for (i, r) in rollouts.iter_mut().enumerate() {
                        r.action_mut()
                            .copy_from_slice(&reply.actions[i * act_dim..(i + 1) * act_dim]);
                        advised_now[i] =
                            reply.sources.get(i) == Some(&(pb::ActionSource::Advisor as i32));
                    }
                    advised_ok = true;
                    fallback_logged = false;
                }
                Ok(_) => tracing::warn!("the advisor's reply has the wrong size; acting alone"),
                Err(e) => {
                    if !fallback_logged {
                        tracing::warn!("advisor unavailable, acting with the own policy: {e}");
                        fallback_logged = true;
                    }
                }
            }
            if !advised_ok {
                batch.b.fallback_steps += k as u64;
                metrics.fallback_steps.inc_by(k as u64);
                for (i, r) in rollouts.iter_mut().enumerate() {
                    let d = i * act_dim..(i + 1) * act_dim;
                    sample_squashed(&mean[d.clone()], &log_std[d], &mut rng, r.action_mut());
                    advised_now[i] = false;
                }
                advised_ok = true; // actions are chosen
            }
        }
        if !advised_ok {
            let choice = match (phase, &policy) {
                (pb::ActPhase::Random, _) | (_, None) => ActionChoice::Random,
                _ => ActionChoice::Stochastic,
            };
            let actor = policy.as_ref().map(|(_, a)| a);
            for (i, r) in rollouts.iter_mut().enumerate() {
                let (obs, action) = r.obs_and_action_mut();
                selector.select(choice, actor, None, obs, &mut rng, action);
                advised_now[i] = false;
            }
        }
        // Step them and record.
        metrics.steps.inc_by(k as u64);
        metrics
            .advised_steps
            .inc_by(advised_now.iter().filter(|&&a| a).count() as u64);
        let b = &mut batch.b;
        b.policy_version = policy.as_ref().map_or(0, |(v, _)| *v);
        for (i, r) in rollouts.iter_mut().enumerate() {
            r.step(|s| {
                b.obs.extend_from_slice(s.obs);
                b.actions.extend_from_slice(s.action);
                b.rewards.push(s.reward as f32);
                b.next_obs.extend_from_slice(s.next_obs);
                b.terminated.push(s.terminated);
                b.env_index.push(i as u32);
                b.episode_end.push(s.episode_end.is_some());
                b.advised.push(advised_now[i]);
            });
        }
        if batch.b.rewards.len() >= reg.batch_transitions as usize {
            match send(runtime, &mut learner, &mut batch, token) {
                Ok(ack) => {
                    metrics.batches_sent.inc();
                    phase = pb::ActPhase::try_from(ack.phase).unwrap_or(phase);
                }
                Err(e) => break Err(e),
            }
        }
    };
    weights_task.abort();
    result
}

/// Sends the batch until it is acknowledged (same sequence number on every retry), then
/// starts the next one. A learner that no longer knows this run id (it restarted) ends the
/// session.
fn send(
    runtime: &tokio::runtime::Runtime,
    learner: &mut LearnerServiceClient<Channel>,
    batch: &mut Batch,
    token: Option<&Bearer>,
) -> Result<pb::TransitionAck> {
    batch.b.sequence = batch.sequence;
    let mut backoff = Duration::from_millis(50);
    for attempt in 1..=8 {
        match runtime.block_on(learner.send_transitions(authed(batch.b.clone(), token))) {
            Ok(ack) => {
                let ack = ack.into_inner();
                batch.sequence += 1;
                let run_id = std::mem::take(&mut batch.b.run_id);
                batch.b = pb::TransitionBatch {
                    run_id,
                    ..Default::default()
                };
                return Ok(ack);
            }
            Err(status)
                if matches!(
                    status.code(),
                    Code::Unavailable | Code::Unknown | Code::Cancelled | Code::DeadlineExceeded
                ) =>
            {
                tracing::debug!(attempt, "sending transitions failed: {status}; retrying");
                std::thread::sleep(backoff);
                backoff = (backoff * 2).min(Duration::from_secs(2));
            }
            Err(status) => anyhow::bail!("the learner refused the batch: {status}"),
        }
    }
    anyhow::bail!("the learner stayed unreachable")
}
