//! The rollout worker (`selftransfer actor`). It steps K environments with the same `ActingLoop` as
//! the embedded `train`, through the gRPC implementations of the loop's two traits:
//! `RemoteLearner` follows the learner's weights and sends the transitions in numbered batches
//! (re-sent with the same number until acknowledged, so a retry is never inserted twice);
//! `RemoteAdvisor` asks the advisor service to intersect for all K states at once. While the
//! advisor is unreachable the loop acts with the own policy and counts those steps; the worker
//! reconnects with backoff.

use std::cell::Cell;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use crate::{
    Acting, ActingLoop, ActionChoice, ActionSource, AdviceQuery, Advise, LearnerLink, Rollout,
    StepAdvice, StepRecord,
};
use anyhow::{Context, Result};
use clap::Args;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use selftransfer_advisor::AdvisorClient;
use selftransfer_policy::GaussianActor;
use selftransfer_policy::intersection::Params;
use selftransfer_proto::v1 as pb;
use selftransfer_proto::v1::learner_service_client::LearnerServiceClient;
use tonic::transport::Channel;
use tonic::{Code, Status};

use crate::metrics::ActorMetrics;

#[derive(Args)]
pub struct ActorArgs {
    /// The learner service.
    #[arg(long, default_value = "127.0.0.1:50052")]
    pub learner: String,
    /// The advisor service (needed by st-* methods).
    #[arg(long)]
    pub advisor: Option<String>,
    /// Environments stepped by this worker (1 to 4096).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=4096))]
    pub envs: u32,
    /// A name for the learner's logs.
    #[arg(long, default_value = "actor")]
    pub name: String,
    /// Where to serve Prometheus metrics on /metrics (steps, advised and fallback steps,
    /// advisor latency, ...).
    #[arg(long)]
    pub metrics_listen: Option<std::net::SocketAddr>,
    /// File holding the learner's actor token (or set SELFTRANSFER_ACTOR_TOKEN).
    #[arg(long)]
    pub actor_token_file: Option<std::path::PathBuf>,
}

/// The newest weights received from the learner.
type Latest = Arc<Mutex<Option<pb::Weights>>>;

struct Batch {
    sequence: u64,
    b: pb::TransitionBatch,
}

/// Runs the worker until the learner says the run is done, registering again whenever the
/// learner is lost.
pub fn run(args: ActorArgs) -> Result<()> {
    tch::set_num_threads(1);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    let token = selftransfer_service::bearer(selftransfer_service::auth::actor_token(
        args.actor_token_file.as_ref(),
    )?)?;
    let metrics = Arc::new(ActorMetrics::default());
    if let Some(addr) = args.metrics_listen {
        let m = metrics.clone();
        runtime.block_on(selftransfer_service::metrics::spawn(addr, move || {
            let m = m.clone();
            async move { m.encode() }
        }))?;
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
    token: Option<&selftransfer_service::Bearer>,
) -> Result<()> {
    // Lazy channels spawn their connection tasks on the ambient runtime.
    let _context = runtime.enter();
    let channel: Channel =
        runtime.block_on(selftransfer_service::endpoint(&args.learner)?.connect())?;
    let mut learner = LearnerServiceClient::new(channel)
        .max_decoding_message_size(selftransfer_service::MAX_MESSAGE_BYTES)
        .max_encoding_message_size(selftransfer_service::MAX_MESSAGE_BYTES);
    let reg = runtime
        .block_on(learner.register(selftransfer_service::authed(
            pb::RegisterRequest {
                actor_name: args.name.clone(),
                envs: args.envs,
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
    let advisor = args
        .advisor
        .as_deref()
        .map(|addr| RemoteAdvisor::connect_lazy(addr, runtime, metrics))
        .transpose()?;

    // Weights follow the learner in the background.
    let latest: Latest = Arc::new(Mutex::new(None));
    let weights_task = runtime.spawn(follow_weights(
        learner.clone(),
        reg.run_id.clone(),
        token.cloned(),
        latest.clone(),
    ));

    let rollouts: Vec<Rollout> = (0..args.envs)
        .map(|i| {
            selftransfer_envs::make(&env_name)
                .map(|env| Rollout::new(env, reg.seed.wrapping_add(i as u64 * 7919), 0))
        })
        .collect::<Result<_, _>>()?;
    let mut acting = ActingLoop::new(rollouts);
    let mut link = RemoteLearner {
        runtime,
        client: learner,
        token,
        metrics,
        weights_task: &weights_task,
        latest,
        policy: None,
        phase: pb::ActPhase::try_from(reg.phase).unwrap_or(pb::ActPhase::Random),
        intersection: selftransfer_advisor::validate::from_proto(reg.intersection).map(|method| {
            Params {
                method,
                candidates: reg.candidates as usize,
                psi: reg.psi,
            }
        }),
        advisor: advisor.as_ref(),
        rng: ChaCha8Rng::seed_from_u64(reg.seed ^ 0x5eed),
        batch_transitions: reg.batch_transitions as usize,
        batch: Batch {
            sequence: 0,
            b: pb::TransitionBatch {
                run_id: reg.run_id.clone(),
                ..Default::default()
            },
        },
    };
    let result = loop {
        match acting.round(&mut link) {
            Ok(true) => break Ok(()),
            Ok(false) => {}
            Err(e) => break Err(e),
        }
    };
    weights_task.abort();
    result
}

/// Keeps `latest` at the learner's newest weights. A broken stream (keep-alive closed the
/// connection to a learner that hung, a partition) is opened again, with pauses of 0.1 to 2 s:
/// whether the learner is lost is for the batches' acknowledgements to say. Ends only on a
/// refusal that a retry cannot mend (a wrong token).
async fn follow_weights(
    mut client: LearnerServiceClient<Channel>,
    run_id: String,
    token: Option<selftransfer_service::Bearer>,
    latest: Latest,
) -> Result<(), Status> {
    let mut pause = WEIGHTS_FIRST_PAUSE;
    loop {
        let request = selftransfer_service::authed(
            pb::WeightsRequest {
                run_id: run_id.clone(),
            },
            token.as_ref(),
        );
        match client.stream_weights(request).await {
            Ok(stream) => {
                let mut stream = stream.into_inner();
                loop {
                    match stream.message().await {
                        Ok(Some(w)) => {
                            *latest.lock().unwrap_or_else(|e| e.into_inner()) = Some(w);
                            pause = WEIGHTS_FIRST_PAUSE;
                        }
                        Ok(None) => break,
                        Err(status) => {
                            tracing::debug!("the weights stream broke: {status}; opening it again");
                            break;
                        }
                    }
                }
            }
            Err(status) if !transient(status.code()) => return Err(status),
            Err(status) => tracing::debug!("subscribing to weights failed: {status}; retrying"),
        }
        tokio::time::sleep(pause).await;
        pause = (pause * 2).min(WEIGHTS_LONGEST_PAUSE);
    }
}

/// Codes after which the same call may succeed later: the peer was unreachable, hung or gone.
fn transient(code: Code) -> bool {
    matches!(
        code,
        Code::Unavailable | Code::Unknown | Code::Cancelled | Code::DeadlineExceeded
    )
}

/// The learner service as the acting loop's learner: weights arrive on a stream, transitions
/// leave in numbered batches, and each acknowledgement names the phase to act in.
struct RemoteLearner<'a> {
    runtime: &'a tokio::runtime::Runtime,
    client: LearnerServiceClient<Channel>,
    token: Option<&'a selftransfer_service::Bearer>,
    metrics: &'a ActorMetrics,
    weights_task: &'a tokio::task::JoinHandle<Result<(), tonic::Status>>,
    latest: Latest,
    /// The newest weights loaded, with their version.
    policy: Option<(u64, GaussianActor)>,
    phase: pb::ActPhase,
    /// The run's intersection (`None` for methods without an advisor).
    intersection: Option<Params>,
    advisor: Option<&'a RemoteAdvisor<'a>>,
    rng: ChaCha8Rng,
    batch_transitions: usize,
    batch: Batch,
}

impl LearnerLink for RemoteLearner<'_> {
    fn acting(&mut self) -> Result<Acting<'_>> {
        if self.weights_task.is_finished() {
            anyhow::bail!("the learner refused the weights stream");
        }
        if let Some(w) = self.latest.lock().unwrap_or_else(|e| e.into_inner()).take()
            && self.policy.as_ref().is_none_or(|(v, _)| *v < w.version)
        {
            let (actor, _) = GaussianActor::load_snapshot_bytes(&w.snapshot, tch::Device::Cpu)
                .context("the learner's weights")?;
            self.metrics.policy_version.set(w.version as i64);
            self.policy = Some((w.version, actor));
        }
        self.batch.b.policy_version = self.policy.as_ref().map_or(0, |(v, _)| *v);
        let choice = match (self.phase, self.intersection) {
            (pb::ActPhase::Random, _) => ActionChoice::Random,
            (pb::ActPhase::Advised, Some(params)) => ActionChoice::Advised(params),
            _ => ActionChoice::Stochastic,
        };
        Ok(Acting {
            choice,
            policy: self.policy.as_ref().map(|(_, a)| a),
            advisor: self.advisor.map(|a| a as &dyn Advise),
            rng: &mut self.rng,
        })
    }

    fn record(&mut self, env: usize, step: &StepRecord<'_>, advice: StepAdvice) -> Result<()> {
        let b = &mut self.batch.b;
        b.obs.extend_from_slice(step.obs);
        b.actions.extend_from_slice(step.action);
        b.rewards.push(step.reward as f32);
        b.next_obs.extend_from_slice(step.next_obs);
        b.terminated.push(step.terminated);
        b.env_index.push(env as u32);
        b.episode_end.push(step.episode_end.is_some());
        let advised = matches!(
            advice,
            StepAdvice::Advised {
                source: ActionSource::Advisor,
                ..
            }
        );
        b.advised.push(advised);
        self.metrics.steps.inc();
        if advised {
            self.metrics.advised_steps.inc();
        }
        if advice == StepAdvice::Fallback {
            b.fallback_steps += 1;
            self.metrics.fallback_steps.inc();
        }
        Ok(())
    }

    fn end_round(&mut self) -> Result<bool> {
        if self.batch.b.rewards.len() >= self.batch_transitions {
            let ack = send(self.runtime, &mut self.client, &mut self.batch, self.token)?;
            self.metrics.batches_sent.inc();
            self.phase = pb::ActPhase::try_from(ack.phase).unwrap_or(self.phase);
        }
        Ok(self.phase == pb::ActPhase::Done)
    }
}

/// The advisor service as the acting loop's advisor. The query's seed travels with it, so the
/// service answers exactly as the in-process advisor would.
/// How long the actor waits for one batch's acknowledgement before it sends it again (a hung
/// learner; the retry carries the same sequence, so nothing is inserted twice).
const LEARNER_DEADLINE: Duration = Duration::from_secs(60);
/// Pauses between attempts to open the weights stream again.
const WEIGHTS_FIRST_PAUSE: Duration = Duration::from_millis(100);
const WEIGHTS_LONGEST_PAUSE: Duration = Duration::from_secs(2);

/// How long one advised step waits for the advisor before the actor acts alone.
const ADVICE_DEADLINE: Duration = Duration::from_secs(1);

/// After a failed call the advisor is left alone for a pause that doubles from the first to the
/// longest, so that a hung advisor costs one deadline per pause, not one per step, and a
/// returning one is used again within the longest pause.
const FIRST_PAUSE: Duration = Duration::from_millis(250);
const LONGEST_PAUSE: Duration = Duration::from_secs(2);

struct RemoteAdvisor<'a> {
    client: AdvisorClient,
    runtime: &'a tokio::runtime::Runtime,
    metrics: &'a ActorMetrics,
    /// One warning per outage, not one per step.
    unavailable_logged: Cell<bool>,
    /// While the advisor is paused after a failure: until when, and the pause's length.
    pause: Cell<Option<(std::time::Instant, Duration)>>,
}

impl<'a> RemoteAdvisor<'a> {
    /// The advisor at `addr`, connected on first use, one attempt per step with the advice
    /// deadline (the pause after a failure is the retry).
    fn connect_lazy(
        addr: &str,
        runtime: &'a tokio::runtime::Runtime,
        metrics: &'a ActorMetrics,
    ) -> Result<Self> {
        let client = AdvisorClient::connect_lazy(addr)?.with_retry(
            selftransfer_advisor::client::RetryPolicy {
                attempts: 1,
                deadline: ADVICE_DEADLINE,
                ..Default::default()
            },
        );
        Ok(Self {
            client,
            runtime,
            metrics,
            unavailable_logged: Cell::new(false),
            pause: Cell::new(None),
        })
    }
}

impl Advise for RemoteAdvisor<'_> {
    fn intersect(
        &self,
        query: &AdviceQuery<'_>,
        actions: &mut [f32],
        advice: &mut [StepAdvice],
    ) -> Result<()> {
        let request = pb::IntersectRequest {
            observations: query.obs.to_vec(),
            learner_mean: query.learner_mean.to_vec(),
            learner_log_std: query.learner_log_std.to_vec(),
            method: selftransfer_advisor::validate::to_proto(query.params.method) as i32,
            candidates: Some(query.params.candidates as u32),
            psi: Some(query.params.psi),
            seed: Some(query.seed),
            request_id: 0,
        };
        let asked = std::time::Instant::now();
        if let Some((until, _)) = self.pause.get()
            && asked < until
        {
            anyhow::bail!("the advisor is paused after a failure");
        }
        let answer = self.runtime.block_on(self.client.intersect(request));
        self.metrics
            .advisor_latency_seconds
            .observe(asked.elapsed().as_secs_f64());
        let reply = match answer {
            Ok(reply) => reply,
            Err(e) => {
                if !self.unavailable_logged.replace(true) {
                    tracing::warn!("advisor unavailable, acting with the own policy: {e}");
                }
                let pause = self
                    .pause
                    .get()
                    .map_or(FIRST_PAUSE, |(_, p)| (p * 2).min(LONGEST_PAUSE));
                self.pause
                    .set(Some((std::time::Instant::now() + pause, pause)));
                return Err(e.into());
            }
        };
        self.unavailable_logged.set(false);
        self.pause.set(None);
        if reply.actions.len() != actions.len() || reply.sources.len() != advice.len() {
            tracing::warn!("the advisor's reply has the wrong size; acting alone");
            anyhow::bail!("the advisor's reply has the wrong size");
        }
        actions.copy_from_slice(&reply.actions);
        for (i, how) in advice.iter_mut().enumerate() {
            let source = match pb::ActionSource::try_from(reply.sources[i]) {
                Ok(pb::ActionSource::Advisor) => ActionSource::Advisor,
                Ok(pb::ActionSource::Product) => ActionSource::Product,
                _ => ActionSource::Learner,
            };
            let accepted_index = reply
                .accepted_index
                .get(i)
                .and_then(|&a| u32::try_from(a).ok());
            *how = StepAdvice::Advised {
                source,
                accepted_index,
                accepted_argmax: reply.accepted_argmax.get(i).copied().unwrap_or(false),
            };
        }
        Ok(())
    }
}

/// Sends the batch until it is acknowledged (same sequence number on every retry), then
/// starts the next one. A learner that no longer knows this run id (it restarted) ends the
/// session.
fn send(
    runtime: &tokio::runtime::Runtime,
    learner: &mut LearnerServiceClient<Channel>,
    batch: &mut Batch,
    token: Option<&selftransfer_service::Bearer>,
) -> Result<pb::TransitionAck> {
    batch.b.sequence = batch.sequence;
    let mut backoff = Duration::from_millis(50);
    for attempt in 1..=8 {
        let call = learner.send_transitions(selftransfer_service::authed(batch.b.clone(), token));
        let answer = runtime.block_on(tokio::time::timeout(LEARNER_DEADLINE, call));
        match answer.unwrap_or_else(|_| Err(Status::deadline_exceeded("no acknowledgement"))) {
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
            Err(status) if transient(status.code()) => {
                tracing::debug!(attempt, "sending transitions failed: {status}; retrying");
                std::thread::sleep(backoff);
                backoff = (backoff * 2).min(Duration::from_secs(2));
            }
            Err(status) => anyhow::bail!("the learner refused the batch: {status}"),
        }
    }
    anyhow::bail!("the learner stayed unreachable")
}
