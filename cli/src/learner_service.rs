//! `selftransfer learner`: the central learner as a gRPC service (`selftransfer.v1.LearnerService`).
//!
//! It is the same [`Trainer`] as the embedded `train` (same SAC learner, Self-Transfer
//! schedule, run folder, checkpoints and `--resume`); only the transitions arrive over the
//! network. One thread owns the trainer (libtorch state is not `Sync`); handlers send it
//! commands. Transitions are staged per actor environment until their episode ends, so a dead
//! actor's partial episode is never inserted; batches are de-duplicated by (run id, sequence).
//! A batch is acknowledged only after the updates it made due have run, which keeps the
//! updates-per-step ratio and slows actors down instead of dropping their data.

use std::collections::HashMap;
use std::io::Write;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::pin::Pin;
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Args;
use selftransfer_actor::ActionSource;
use selftransfer_advisor::AdvisorClient;
use selftransfer_learner::Transition;
use selftransfer_proto::v1 as pb;
use tokio::sync::{oneshot, watch};
use tokio_stream::Stream;
use tonic::{Request, Response, Status};

use crate::config::{TrainArgs, TrainConfig};
use crate::train::{EpisodeAdvice, RunOptions, Trainer};

#[derive(Args)]
pub struct LearnerArgs {
    #[command(flatten)]
    train: TrainArgs,
    /// Address to serve gRPC on (port 0: any free port; the chosen address is printed).
    #[arg(long, default_value = "127.0.0.1:50052")]
    listen: SocketAddr,
    /// The advisor service that receives each frozen advisor (needed by st-* methods).
    #[arg(long = "advisor-addr")]
    advisor_addr: Option<String>,
    /// File holding the advisor's admin token (or set SELFTRANSFER_ADMIN_TOKEN).
    #[arg(long)]
    admin_token_file: Option<PathBuf>,
    /// Run folder (the same files as `train`).
    #[arg(long, default_value = "runs/cluster")]
    out: PathBuf,
    /// Continue the run in --out from its latest checkpoint.
    #[arg(long)]
    resume: bool,
    /// Transitions per batch asked of actors.
    #[arg(long, default_value_t = 64)]
    batch_transitions: u32,
    /// New weights are published every this many updates (and at every reset).
    #[arg(long, default_value_t = 100)]
    publish_every_updates: u64,
    /// An actor silent this long is dead: its unfinished episodes are dropped.
    #[arg(long, default_value_t = 10.0)]
    actor_timeout_s: f64,
    /// Where to serve Prometheus metrics on /metrics (the `Status` counters).
    #[arg(long)]
    metrics_listen: Option<SocketAddr>,
    /// File holding the token actors must send (`authorization: Bearer`) with Register,
    /// SendTransitions and StreamWeights (or set SELFTRANSFER_ACTOR_TOKEN); without either
    /// those calls are open. Status stays open.
    #[arg(long)]
    actor_token_file: Option<PathBuf>,
}

enum Command {
    Register {
        name: String,
        reply: oneshot::Sender<pb::RegisterResponse>,
    },
    Batch {
        batch: Box<pb::TransitionBatch>,
        reply: oneshot::Sender<Result<pb::TransitionAck, Status>>,
    },
    Status {
        reply: oneshot::Sender<pb::StatusResponse>,
    },
}

/// The transitions of an unfinished episode, flat (row i of `obs` is `obs[i * obs_dim..]`),
/// waiting for the episode's end.
#[derive(Default)]
struct StagedEpisode {
    obs: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    next_obs: Vec<f32>,
    terminated: Vec<bool>,
    advised: Vec<bool>,
}

impl StagedEpisode {
    fn len(&self) -> usize {
        self.rewards.len()
    }
}

struct ActorState {
    last_sequence: Option<u64>,
    last_seen: Instant,
    /// Unfinished episodes, by the actor's env index.
    episodes: HashMap<u32, StagedEpisode>,
}

/// The trainer thread's state.
struct Core {
    trainer: Trainer,
    actors: HashMap<String, ActorState>,
    registrations: u64,
    policy_version: u64,
    last_published_updates: u64,
    weights: watch::Sender<(u64, Vec<u8>)>,
    advisor_push: watch::Sender<Option<(u64, Vec<u8>)>>,
    args_batch: u32,
    publish_every: u64,
    actor_timeout: Duration,
    duplicates: u64,
    dropped: u64,
    fallback_steps: u64,
    lag_sum: f64,
    lag_count: u64,
    last_return: f64,
}

impl Core {
    fn phase(&self) -> pb::ActPhase {
        use selftransfer_actor::ActionChoice;
        if self.trainer.done() {
            return pb::ActPhase::Done;
        }
        match self.trainer.choice() {
            ActionChoice::Random => pb::ActPhase::Random,
            ActionChoice::Advised(_) => pb::ActPhase::Advised,
            _ => pb::ActPhase::Policy,
        }
    }

    fn advisor_version(&self) -> u64 {
        u64::from(self.trainer.learner.counters.generation)
    }

    fn register(&mut self, name: String) -> pb::RegisterResponse {
        self.registrations += 1;
        let run_id = format!(
            "{name}-{}-{:08x}",
            self.registrations,
            rand::random::<u32>()
        );
        tracing::info!(%run_id, "actor registered");
        self.actors.insert(
            run_id.clone(),
            ActorState {
                last_sequence: None,
                last_seen: Instant::now(),
                episodes: HashMap::new(),
            },
        );
        let cfg = &self.trainer.cfg;
        pb::RegisterResponse {
            run_id,
            env: Some(selftransfer_advisor::service::env_spec_to_proto(
                &self.trainer.spec,
            )),
            method: cfg.method.name().to_owned(),
            intersection: self
                .trainer
                .intersection
                .map_or(pb::IntersectionMethod::Unspecified, |p| {
                    selftransfer_advisor::validate::to_proto(p.method)
                }) as i32,
            candidates: cfg.candidates as u32,
            psi: cfg.psi,
            // Distinct per registration and per run, reproducible from the run's seed.
            seed: cfg
                .seed
                .wrapping_mul(1_000_003)
                .wrapping_add(self.registrations),
            batch_transitions: self.args_batch,
            phase: self.phase() as i32,
            policy_version: self.policy_version,
            advisor_version: self.advisor_version(),
        }
    }

    fn ack(&self, sequence: u64, duplicate: bool) -> pb::TransitionAck {
        pb::TransitionAck {
            sequence,
            duplicate,
            phase: self.phase() as i32,
            policy_version: self.policy_version,
            advisor_version: self.advisor_version(),
        }
    }

    fn batch(&mut self, b: pb::TransitionBatch) -> Result<pb::TransitionAck> {
        let (obs_dim, act_dim) = (self.trainer.spec.obs_dim(), self.trainer.spec.act_dim());
        let actor = self.actors.get_mut(&b.run_id).ok_or_else(|| {
            anyhow::anyhow!(
                "unknown run id {:?} (the learner restarted or timed the actor out): register again",
                b.run_id
            )
        })?;
        actor.last_seen = Instant::now();
        if actor.last_sequence.is_some_and(|last| b.sequence <= last) {
            self.duplicates += 1;
            return Ok(self.ack(b.sequence, true));
        }
        let n = b.rewards.len();
        anyhow::ensure!(
            b.obs.len() == n * obs_dim
                && b.next_obs.len() == n * obs_dim
                && b.actions.len() == n * act_dim
                && b.terminated.len() == n
                && b.env_index.len() == n
                && b.episode_end.len() == n
                && b.advised.len() == n,
            "a batch of {n} transitions needs obs and next_obs of {n} x {obs_dim}, actions of {n} x {act_dim} and {n} of each flag"
        );
        anyhow::ensure!(
            b.obs
                .iter()
                .chain(&b.next_obs)
                .chain(&b.actions)
                .chain(&b.rewards)
                .all(|v| v.is_finite()),
            "the batch holds NaN or infinite values"
        );
        actor.last_sequence = Some(b.sequence);
        let lag = self.policy_version.saturating_sub(b.policy_version) as f64;
        self.lag_sum += lag * n as f64;
        self.lag_count += n as u64;
        self.fallback_steps += b.fallback_steps;
        let mut finished = Vec::new();
        for i in 0..n {
            let episode = actor.episodes.entry(b.env_index[i]).or_default();
            let (o, a) = (
                i * obs_dim..(i + 1) * obs_dim,
                i * act_dim..(i + 1) * act_dim,
            );
            episode.obs.extend_from_slice(&b.obs[o.clone()]);
            episode.actions.extend_from_slice(&b.actions[a]);
            episode.rewards.push(b.rewards[i]);
            episode.next_obs.extend_from_slice(&b.next_obs[o]);
            episode.terminated.push(b.terminated[i]);
            episode.advised.push(b.advised[i]);
            if b.episode_end[i] {
                finished.push(std::mem::take(episode));
            }
        }
        for episode in finished {
            self.insert_episode(episode)?;
        }
        Ok(self.ack(b.sequence, false))
    }

    /// Inserts a finished episode step by step (running due updates after each, as the
    /// embedded loop does), then books it.
    fn insert_episode(&mut self, episode: StagedEpisode) -> Result<()> {
        let (obs_dim, act_dim) = (self.trainer.spec.obs_dim(), self.trainer.spec.act_dim());
        let mut advice = EpisodeAdvice::default();
        let mut episode_return = 0.0;
        for i in 0..episode.len() {
            let (o, a) = (
                i * obs_dim..(i + 1) * obs_dim,
                i * act_dim..(i + 1) * act_dim,
            );
            self.trainer.learner.insert(&Transition {
                obs: &episode.obs[o.clone()],
                action: &episode.actions[a],
                reward: episode.rewards[i],
                next_obs: &episode.next_obs[o],
                terminated: episode.terminated[i],
            });
            advice.record(
                if episode.advised[i] {
                    ActionSource::Advisor
                } else {
                    ActionSource::Learner
                },
                None,
            );
            episode_return += f64::from(episode.rewards[i]);
            self.trainer.train_due()?;
        }
        let switched = self
            .trainer
            .end_episode(episode_return, episode.len() as u32, &advice)?;
        self.last_return = episode_return;
        if switched {
            self.push_advisor()?;
            self.publish()?;
        } else if self.trainer.learner.counters.updates
            >= self.last_published_updates + self.publish_every
        {
            self.publish()?;
        }
        Ok(())
    }

    fn publish(&mut self) -> Result<()> {
        self.policy_version += 1;
        self.last_published_updates = self.trainer.learner.counters.updates;
        let bytes = self
            .trainer
            .learner
            .sac
            .actor
            .snapshot_bytes(self.policy_version, "learner weights")?;
        self.weights.send_replace((self.policy_version, bytes));
        Ok(())
    }

    /// Hands the frozen advisor to the pusher task (which loads it into the advisor service).
    fn push_advisor(&mut self) -> Result<()> {
        if let Some(selftransfer_policy::AdvisorPolicy::Native(frozen)) = &self.trainer.advisor {
            let version = self.advisor_version();
            let bytes = frozen.snapshot_bytes(version, "frozen advisor")?;
            self.advisor_push.send_replace(Some((version, bytes)));
        }
        Ok(())
    }

    /// Drops the unfinished episodes of actors that went silent.
    fn reap(&mut self) {
        let timeout = self.actor_timeout;
        let mut dead = Vec::new();
        for (id, actor) in &self.actors {
            if actor.last_seen.elapsed() > timeout {
                dead.push(id.clone());
            }
        }
        for id in dead {
            if let Some(actor) = self.actors.remove(&id) {
                let lost: usize = actor.episodes.values().map(StagedEpisode::len).sum();
                self.dropped += lost as u64;
                tracing::warn!(run_id = %id, dropped_transitions = lost, "actor timed out");
            }
        }
    }

    fn status(&self) -> pb::StatusResponse {
        let c = &self.trainer.learner.counters;
        let inserted = c.env_steps.max(1);
        pb::StatusResponse {
            env_steps: c.env_steps,
            episodes: c.episodes,
            updates: c.updates,
            advisor_version: self.advisor_version(),
            replay_size: self.trainer.learner.replay.len() as u64,
            updates_per_insert: c.updates as f64 / inserted as f64,
            policy_version: self.policy_version,
            live_actors: self.actors.len() as u32,
            duplicate_batches: self.duplicates,
            dropped_transitions: self.dropped,
            fallback_steps: self.fallback_steps,
            mean_policy_lag: if self.lag_count == 0 {
                0.0
            } else {
                self.lag_sum / self.lag_count as f64
            },
            phase: self.phase() as i32,
            last_episode_return: self.last_return,
        }
    }

    fn run(mut self, commands: mpsc::Receiver<Command>) -> Result<()> {
        let mut finished = false;
        loop {
            let command = match commands.recv_timeout(Duration::from_millis(500)) {
                Ok(c) => Some(c),
                Err(mpsc::RecvTimeoutError::Timeout) => None,
                Err(mpsc::RecvTimeoutError::Disconnected) => break,
            };
            self.reap();
            match command {
                Some(Command::Register { name, reply }) => {
                    let _ = reply.send(self.register(name));
                }
                Some(Command::Batch { batch, reply }) => {
                    let result = if self.trainer.done() {
                        Ok(self.ack(batch.sequence, false))
                    } else {
                        self.batch(*batch).map_err(|e| {
                            if e.to_string().starts_with("unknown run id") {
                                Status::not_found(e.to_string())
                            } else {
                                Status::invalid_argument(e.to_string())
                            }
                        })
                    };
                    let _ = reply.send(result);
                }
                Some(Command::Status { reply }) => {
                    let _ = reply.send(self.status());
                }
                None => {}
            }
            if self.trainer.done() && !finished {
                finished = true;
                let summary = self.trainer.finish()?;
                // Nobody may be reading stdout any more (e.g. under a supervisor); that is fine.
                let _ = writeln!(std::io::stdout(), "{}", serde_json::to_string(&summary)?);
                tracing::info!(
                    steps = summary.env_steps,
                    episodes = summary.episodes,
                    "run finished; still answering status"
                );
            }
        }
        Ok(())
    }
}

#[derive(Clone)]
struct LearnerServer {
    commands: mpsc::Sender<Command>,
    weights: watch::Receiver<(u64, Vec<u8>)>,
    /// Required from actors when set.
    actor_token: Option<Arc<String>>,
}

impl LearnerServer {
    /// The actor token check of the calls that change the learner's state.
    fn authorize<T>(&self, request: &Request<T>) -> Result<(), Status> {
        match &self.actor_token {
            Some(token) => {
                selftransfer_advisor::service::check_bearer(request.metadata(), token, "actor")
            }
            None => Ok(()),
        }
    }

    async fn ask<T>(&self, make: impl FnOnce(oneshot::Sender<T>) -> Command) -> Result<T, Status> {
        let (tx, rx) = oneshot::channel();
        self.commands
            .send(make(tx))
            .map_err(|_| Status::unavailable("the learner has stopped"))?;
        rx.await
            .map_err(|_| Status::internal("the learner failed (see its log)"))
    }
}

type WeightsStream = Pin<Box<dyn Stream<Item = Result<pb::Weights, Status>> + Send>>;

#[tonic::async_trait]
impl pb::learner_service_server::LearnerService for LearnerServer {
    async fn register(
        &self,
        request: Request<pb::RegisterRequest>,
    ) -> Result<Response<pb::RegisterResponse>, Status> {
        self.authorize(&request)?;
        let r = request.into_inner();
        let name = if r.actor_name.is_empty() {
            "actor".to_owned()
        } else {
            r.actor_name
                .chars()
                .filter(|c| c.is_ascii_alphanumeric() || *c == '-')
                .take(40)
                .collect()
        };
        self.ask(|reply| Command::Register { name, reply })
            .await
            .map(Response::new)
    }

    async fn send_transitions(
        &self,
        request: Request<pb::TransitionBatch>,
    ) -> Result<Response<pb::TransitionAck>, Status> {
        self.authorize(&request)?;
        let batch = request.into_inner();
        self.ask(|reply| Command::Batch {
            batch: Box::new(batch),
            reply,
        })
        .await?
        .map(Response::new)
    }

    type StreamWeightsStream = WeightsStream;

    async fn stream_weights(
        &self,
        request: Request<pb::WeightsRequest>,
    ) -> Result<Response<WeightsStream>, Status> {
        self.authorize(&request)?;
        let mut weights = self.weights.clone();
        let (tx, rx) = tokio::sync::mpsc::channel(2);
        tokio::spawn(async move {
            loop {
                let (version, snapshot) = weights.borrow_and_update().clone();
                if version > 0
                    && tx
                        .send(Ok(pb::Weights { version, snapshot }))
                        .await
                        .is_err()
                {
                    break;
                }
                if weights.changed().await.is_err() {
                    break;
                }
            }
        });
        Ok(Response::new(Box::pin(
            tokio_stream::wrappers::ReceiverStream::new(rx),
        )))
    }

    async fn status(
        &self,
        _: Request<pb::StatusRequest>,
    ) -> Result<Response<pb::StatusResponse>, Status> {
        self.ask(|reply| Command::Status { reply })
            .await
            .map(Response::new)
    }
}

/// Keeps the advisor service on the newest frozen advisor: loads it after each switch, and
/// again whenever the service reports an older version (e.g. after it restarted).
async fn advisor_pusher(
    addr: String,
    token: Option<String>,
    mut pending: watch::Receiver<Option<(u64, Vec<u8>)>>,
) {
    let Ok(client) = AdvisorClient::connect_lazy(&addr) else {
        tracing::error!(%addr, "bad advisor address");
        return;
    };
    let client = match token {
        Some(t) => client.with_admin_token(t),
        None => client,
    };
    loop {
        let current = pending.borrow_and_update().clone();
        if let Some((version, bytes)) = current {
            match client.info().await {
                Ok(info) if info.advisor_version >= version => {}
                Ok(_) | Err(_) => {
                    let request = pb::LoadAdvisorRequest {
                        advisor: Some(pb::load_advisor_request::Advisor::Snapshot(bytes)),
                        version,
                    };
                    match client.load_advisor(request).await {
                        Ok(r) => tracing::info!(
                            version = r.advisor_version,
                            "advisor service loaded the frozen advisor"
                        ),
                        Err(e) => tracing::warn!("pushing advisor version {version} failed: {e}"),
                    }
                }
            }
        }
        tokio::select! {
            changed = pending.changed() => if changed.is_err() { return },
            _ = tokio::time::sleep(Duration::from_secs(1)) => {}
        }
    }
}

pub fn learner(args: LearnerArgs, tls: Option<selftransfer_advisor::tls::ServerTls>) -> Result<()> {
    let cfg = if args.resume {
        TrainConfig::load(&args.out.join("config.toml"))?
    } else {
        TrainConfig::resolve(&args.train)?
    };
    let token = crate::serve::admin_token(args.admin_token_file.as_ref())?;
    let actor_token = crate::serve::read_token(
        args.actor_token_file.as_ref(),
        "SELFTRANSFER_ACTOR_TOKEN",
        "actor",
    )?;
    if cfg.method == crate::config::Method::Dpd {
        bail!(
            "--method dpd runs embedded only for now (`selftransfer train --method dpd`): the learner service holds one learner"
        );
    }
    if cfg.method.intersection().is_some() && args.advisor_addr.is_none() {
        anyhow::bail!(
            "--method {} needs --advisor-addr (the advisor service)",
            cfg.method.name()
        );
    }
    let opts = RunOptions {
        out: args.out.clone(),
        resume: args.resume,
        progress: false,
    };
    let trainer = Trainer::open(&cfg, &opts)?;
    let (weights_tx, weights_rx) = watch::channel((0u64, Vec::new()));
    let (push_tx, push_rx) = watch::channel(None);
    let mut core = Core {
        trainer,
        actors: HashMap::new(),
        registrations: 0,
        policy_version: 0,
        last_published_updates: 0,
        weights: weights_tx,
        advisor_push: push_tx,
        args_batch: args.batch_transitions.max(1),
        publish_every: args.publish_every_updates.max(1),
        actor_timeout: Duration::from_secs_f64(args.actor_timeout_s.max(0.1)),
        duplicates: 0,
        dropped: 0,
        fallback_steps: 0,
        lag_sum: 0.0,
        lag_count: 0,
        last_return: f64::NAN,
    };
    core.publish()?;
    if core.advisor_version() > 0 {
        core.push_advisor()?; // resumed after a switch: the advisor service must serve it
    }
    let (commands_tx, commands_rx) = mpsc::channel();
    let trainer_thread = std::thread::Builder::new()
        .name("learner-core".into())
        .spawn(move || core.run(commands_rx))?;

    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    runtime.block_on(async move {
        if let Some(addr) = args.advisor_addr.clone() {
            tokio::spawn(advisor_pusher(addr, token, push_rx));
        }
        let listener = tokio::net::TcpListener::bind(args.listen)
            .await
            .with_context(|| format!("binding {}", args.listen))?;
        let addr = listener.local_addr()?;
        println!(
            "{}",
            serde_json::json!({"event": "listening", "service": "learner", "addr": addr.to_string(), "out": args.out, "tls": tls.is_some()})
        );
        let (health_reporter, health) = tonic_health::server::health_reporter();
        health_reporter
            .set_serving::<pb::learner_service_server::LearnerServiceServer<LearnerServer>>()
            .await;
        let service = LearnerServer {
            commands: commands_tx,
            weights: weights_rx,
            actor_token: actor_token.map(Arc::new),
        };
        if let Some(addr) = args.metrics_listen {
            let listener = selftransfer_advisor::metrics::bind(addr)
                .await
                .with_context(|| format!("binding {addr}"))?;
            let server = service.clone();
            let render = move || {
                let server = server.clone();
                async move {
                    match server.ask(|reply| Command::Status { reply }).await {
                        Ok(s) => crate::service_metrics::learner_text(&s),
                        Err(e) => format!("# the learner did not answer: {}\n# EOF\n", e.message()),
                    }
                }
            };
            tokio::spawn(async move {
                if let Err(e) = selftransfer_advisor::metrics::serve_text(listener, render).await {
                    tracing::warn!("metrics endpoint stopped: {e}");
                }
            });
        }
        let reflection = tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(selftransfer_proto::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
            .build_v1()
            .context("building the reflection service")?;
        let mut builder = tonic::transport::Server::builder();
        if let Some(tls) = &tls {
            builder = builder
                .tls_config(tls.config()?)
                .context("setting up TLS")?;
        }
        builder
            .add_service(health)
            .add_service(reflection)
            .add_service(
                pb::learner_service_server::LearnerServiceServer::new(service)
                    .max_decoding_message_size(64 << 20)
                    .max_encoding_message_size(64 << 20),
            )
            .serve_with_incoming_shutdown(
                tonic::transport::server::TcpIncoming::from(listener).with_nodelay(Some(true)),
                crate::serve::shutdown_signal(),
            )
            .await
            .context("serving gRPC")
    })?;
    drop(trainer_thread); // the trainer thread ends with the process
    Ok(())
}
