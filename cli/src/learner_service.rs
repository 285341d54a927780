//! `selftransfer learner`: the central learner as a gRPC service (`selftransfer.v1.LearnerService`).
//!
//! It is the same [`Trainer`] as the embedded `train` (same SAC learner, Self-Transfer
//! schedule, run folder, checkpoints and `--resume`); only the transitions arrive over the
//! network. One thread owns the trainer (libtorch state is not `Sync`); handlers send it
//! commands. Transitions are staged per actor environment until their episode ends, so a dead
//! actor's partial episode is never inserted; batches are de-duplicated by (run id, sequence).
//! A batch is acknowledged only after the updates it made due have run, which keeps the
//! updates-per-step ratio and slows actors down instead of dropping their data.
//!
//! With `--method dpd` two learner processes train side by side, each with its own actors, and
//! feed each other's distillation: each serves `DistillBatches` (states from its replay buffer
//! with its own actions and Q-values, answered between two gradient updates) and a fetcher
//! task keeps a few of its partner's batches ready, one per gradient update. A batch is at
//! most a few updates old when used; an update that finds none ready (the partner is down or
//! slow) skips its distillation step and is counted, and training goes on.

use std::collections::{HashMap, VecDeque};
use std::io::Write;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::pin::Pin;
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Args;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use selftransfer_actor::ActionSource;
use selftransfer_advisor::AdvisorClient;
use selftransfer_learner::{TeacherBatch, Transition};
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
    /// Method dpd: which of the two learners this is (0 or 1: its seed and its half of
    /// --steps, as in the embedded `train --method dpd`).
    #[arg(long, default_value_t = 0)]
    dpd_learner: u32,
    /// Method dpd: the partner learner's address, whose batches feed this learner's
    /// distillation steps (it is called with this learner's actor token).
    #[arg(long)]
    dpd_partner: Option<String>,
    /// Method dpd: partner batches fetched per call.
    #[arg(long, default_value_t = 16)]
    dpd_fetch_batches: u32,
}

/// The most states one `DistillBatches` call may ask for.
const MAX_DISTILL_STATES: u64 = 65_536;

/// Environments one actor may register with (its batches' `env_index` is below its count).
const MAX_ACTOR_ENVS: u32 = 4_096;

/// Recent batch sequences remembered per actor, so that a retried batch is recognised as a
/// duplicate while one never seen is never called one.
const SEEN_SEQUENCES: usize = 64;

enum Command {
    Register {
        name: String,
        envs: u32,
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

/// A partner's `DistillBatches` call, served between gradient updates.
struct DistillRequest {
    request: pb::DistillBatchesRequest,
    reply: oneshot::Sender<Result<pb::DistillBatchesResponse, Status>>,
}

/// Method dpd: this learner's side of the partnership.
struct Partnership {
    /// Partner calls waiting for this learner.
    requests: mpsc::Receiver<DistillRequest>,
    /// Batches fetched from the partner.
    fetched: tokio::sync::mpsc::Receiver<pb::DistillBatchesResponse>,
    ready: VecDeque<TeacherBatch>,
    /// Draws the states this learner serves (apart from the training generator, so serving
    /// does not change this learner's own minibatches).
    serve_rng: ChaCha8Rng,
    steps: u64,
    skipped: u64,
    partner_env_steps: u64,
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
    /// The environments the actor registered with (`env_index` is below it).
    envs: u32,
    /// The newest sequences received, oldest first (at most `SEEN_SEQUENCES`).
    seen: VecDeque<u64>,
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
    dpd: Option<Partnership>,
    /// When each actor's latest batch arrived at the server (shared with the handlers), so that
    /// an actor whose batch waits in the queue behind a long update is not taken for dead.
    heartbeats: Heartbeats,
    /// When the stall ticker last ran (see `forgive_stalls`).
    ticker: Ticker,
}

/// What the handlers saw of each registered actor: when its latest batch arrived or was
/// answered, and how many of its batches are still waiting for the trainer thread. An actor with
/// a batch in the queue is alive, however long the queue takes.
#[derive(Clone, Copy)]
struct Heartbeat {
    last: Instant,
    in_flight: u32,
}

type Heartbeats = Arc<std::sync::Mutex<HashMap<String, Heartbeat>>>;

/// When the stall ticker last ran: milliseconds since `.0`.
type Ticker = Arc<(Instant, std::sync::atomic::AtomicU64)>;

fn ticker_age(ticker: &Ticker) -> Duration {
    let ran = ticker.1.load(std::sync::atomic::Ordering::Acquire);
    ticker
        .0
        .elapsed()
        .saturating_sub(Duration::from_millis(ran))
}

/// A gap in the learner process's own time (it was stopped, frozen or swapped out) is nobody
/// else's silence: when this 100 ms ticker finds it woke more than a second late, every
/// actor counts as heard now, so that none is timed out for the time the learner could not
/// listen.
async fn forgive_stalls(heartbeats: Heartbeats, ticker: Ticker) {
    let tick = Duration::from_millis(100);
    let mut last = Instant::now();
    loop {
        tokio::time::sleep(tick).await;
        let now = Instant::now();
        if now.duration_since(last) > Duration::from_secs(1) {
            tracing::warn!(
                stalled_s = now.duration_since(last).as_secs_f64(),
                "the learner process stalled; every actor gets a fresh time-out"
            );
            if let Ok(mut beats) = heartbeats.lock() {
                for beat in beats.values_mut() {
                    beat.last = now;
                }
            }
        }
        last = now;
        let ran = now.duration_since(ticker.0).as_millis() as u64;
        ticker.1.store(ran, std::sync::atomic::Ordering::Release);
    }
}

/// Marks one batch of `run_id` as in flight until it is dropped (answered, failed or cancelled).
struct InFlight {
    heartbeats: Heartbeats,
    run_id: String,
}

impl InFlight {
    fn start(heartbeats: &Heartbeats, run_id: &str) -> Option<InFlight> {
        let mut beats = heartbeats.lock().ok()?;
        // Only registered actors have a heartbeat; unknown run ids add nothing here.
        let beat = beats.get_mut(run_id)?;
        beat.last = Instant::now();
        beat.in_flight += 1;
        Some(InFlight {
            heartbeats: heartbeats.clone(),
            run_id: run_id.to_owned(),
        })
    }
}

impl Drop for InFlight {
    fn drop(&mut self) {
        if let Ok(mut beats) = self.heartbeats.lock()
            && let Some(beat) = beats.get_mut(&self.run_id)
        {
            beat.last = Instant::now();
            beat.in_flight = beat.in_flight.saturating_sub(1);
        }
    }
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

    fn register(&mut self, name: String, envs: u32) -> pb::RegisterResponse {
        self.registrations += 1;
        let run_id = format!(
            "{name}-{}-{:08x}",
            self.registrations,
            rand::random::<u32>()
        );
        tracing::info!(%run_id, "actor registered");
        if let Ok(mut beats) = self.heartbeats.lock() {
            beats.insert(
                run_id.clone(),
                Heartbeat {
                    last: Instant::now(),
                    in_flight: 0,
                },
            );
        }
        self.actors.insert(
            run_id.clone(),
            ActorState {
                envs,
                seen: VecDeque::with_capacity(SEEN_SEQUENCES),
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

    /// Checks a batch against the actor's registration and the environment, then stages its
    /// transitions (inserting the episodes it finishes). A refused batch inserts nothing.
    fn batch(&mut self, b: pb::TransitionBatch) -> Result<pb::TransitionAck, Status> {
        let spec = &self.trainer.spec;
        let (obs_dim, act_dim) = (spec.obs_dim(), spec.act_dim());
        let max_episode = spec.max_episode_steps as usize;
        let actor = self.actors.get_mut(&b.run_id).ok_or_else(|| {
            Status::not_found(format!(
                "unknown run id {:?} (the learner restarted or timed the actor out): register again",
                b.run_id
            ))
        })?;
        actor.last_seen = Instant::now();
        if actor.seen.contains(&b.sequence) {
            self.duplicates += 1;
            return Ok(self.ack(b.sequence, true));
        }
        if let Some(&newest) = actor.seen.back()
            && b.sequence < newest
        {
            return Err(Status::failed_precondition(format!(
                "sequence {} arrives after sequence {newest}: batches must come in order; it was not inserted",
                b.sequence
            )));
        }
        validate_batch(&b, obs_dim, act_dim, actor.envs)?;
        // No episode may outgrow the environment's time limit (a peer that never ends one
        // would otherwise grow the staging area without bound).
        let mut grown: HashMap<u32, usize> = HashMap::new();
        for (&env, &end) in b.env_index.iter().zip(&b.episode_end) {
            let staged = actor.episodes.get(&env).map_or(0, StagedEpisode::len);
            let len = grown.entry(env).or_insert(staged);
            *len += 1;
            if *len > max_episode {
                return Err(Status::invalid_argument(format!(
                    "env {env}'s episode runs past {max_episode} steps, the environment's time limit, without an end"
                )));
            }
            if end {
                *len = 0;
            }
        }
        if actor.seen.len() == SEEN_SEQUENCES {
            actor.seen.pop_front();
        }
        actor.seen.push_back(b.sequence);
        let n = b.rewards.len();
        let lag = self.policy_version.saturating_sub(b.policy_version) as f64;
        self.lag_sum += lag * n as f64;
        self.lag_count += n as u64;
        // At most the batch's steps (checked above), so the sum cannot wrap in any real run.
        self.fallback_steps = self.fallback_steps.saturating_add(b.fallback_steps);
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
            self.insert_episode(episode).map_err(|e| {
                tracing::error!("inserting an episode failed: {e:#}");
                Status::internal(format!("the learner failed to take the episode: {e}"))
            })?;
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
            let updates_before = self.trainer.learner.counters.updates;
            self.trainer.train_due()?;
            let made = self.trainer.learner.counters.updates - updates_before;
            self.distill(made);
            self.serve_partner();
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

    /// Method dpd: one distillation step per gradient update just made, on the partner's
    /// batches fetched in the background.
    fn distill(&mut self, updates: u64) {
        let Some(dpd) = &mut self.dpd else { return };
        let learner = &mut self.trainer.learner;
        for _ in 0..updates {
            if dpd.ready.is_empty()
                && let Ok(response) = dpd.fetched.try_recv()
            {
                match split_batches(&response, learner.replay.obs_dim, learner.replay.act_dim) {
                    Ok(batches) => {
                        dpd.partner_env_steps = response.env_steps;
                        dpd.ready.extend(batches);
                    }
                    Err(e) => tracing::warn!("dropping the partner's batches: {e}"),
                }
            }
            match dpd.ready.pop_front() {
                Some(batch) => {
                    learner.distill(&batch);
                    dpd.steps += 1;
                }
                None => dpd.skipped += 1,
            }
        }
    }

    /// Method dpd: answers the partner's waiting `DistillBatches` calls.
    fn serve_partner(&mut self) {
        let Some(dpd) = &mut self.dpd else { return };
        let learner = &mut self.trainer.learner;
        while let Ok(DistillRequest { request, reply }) = dpd.requests.try_recv() {
            let (b, k) = (request.batch_size, request.batches);
            let states = u64::from(b) * u64::from(k);
            let result = if b == 0 || k == 0 || states > MAX_DISTILL_STATES {
                Err(Status::out_of_range(format!(
                    "asked for {k} batches of {b} states: both must be positive and at most {MAX_DISTILL_STATES} states in all"
                )))
            } else {
                match TeacherBatch::sample(learner, states as usize, &mut dpd.serve_rng) {
                    None => Err(Status::failed_precondition(
                        "this learner's replay buffer is still empty",
                    )),
                    Some(batch) => {
                        let (obs, actions, q) = batch.to_rows();
                        Ok(pb::DistillBatchesResponse {
                            obs_dim: learner.replay.obs_dim as u32,
                            act_dim: learner.replay.act_dim as u32,
                            batch_size: b,
                            obs,
                            actions,
                            q,
                            env_steps: learner.counters.env_steps,
                            episodes: learner.counters.episodes,
                        })
                    }
                }
            };
            let _ = reply.send(result);
        }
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

    /// Drops the unfinished episodes of actors that went silent: no batch of theirs arrived or
    /// was answered within the timeout, and none is waiting in the queue.
    fn reap(&mut self) {
        // The ticker is late: the process was stopped or starved, and has not yet given the
        // actors their fresh time-out.
        if ticker_age(&self.ticker) > Duration::from_secs(1) {
            return;
        }
        let timeout = self.actor_timeout;
        let Ok(mut beats) = self.heartbeats.lock() else {
            return;
        };
        let mut dead = Vec::new();
        for (id, actor) in &self.actors {
            let beat = beats.get(id).copied();
            if beat.is_some_and(|b| b.in_flight > 0) {
                continue;
            }
            let heard = beat.map_or(actor.last_seen, |b| b.last.max(actor.last_seen));
            if heard.elapsed() > timeout {
                dead.push(id.clone());
            }
        }
        for id in dead {
            beats.remove(&id);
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
            distill_steps: self.dpd.as_ref().map_or(0, |d| d.steps),
            distill_skipped: self.dpd.as_ref().map_or(0, |d| d.skipped),
            partner_env_steps: self.dpd.as_ref().map_or(0, |d| d.partner_env_steps),
        }
    }

    fn run(mut self, commands: mpsc::Receiver<Command>) -> Result<()> {
        let mut finished = false;
        // A partner's calls are answered between updates and, when idle, at least this often.
        let wait = Duration::from_millis(if self.dpd.is_some() { 5 } else { 500 });
        loop {
            self.serve_partner();
            let command = match commands.recv_timeout(wait) {
                Ok(c) => Some(c),
                Err(mpsc::RecvTimeoutError::Timeout) => None,
                Err(mpsc::RecvTimeoutError::Disconnected) => break,
            };
            self.reap();
            match command {
                Some(Command::Register { name, envs, reply }) => {
                    let _ = reply.send(self.register(name, envs));
                }
                Some(Command::Batch { batch, reply }) => {
                    let result = if self.trainer.done() {
                        Ok(self.ack(batch.sequence, false))
                    } else {
                        self.batch(*batch)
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

/// The checks of one `TransitionBatch` that need no state beyond the actor's registration:
/// shapes, finite values, squashed actions, flags and counts.
fn validate_batch(
    b: &pb::TransitionBatch,
    obs_dim: usize,
    act_dim: usize,
    envs: u32,
) -> Result<(), Status> {
    let n = b.rewards.len();
    let bad = |msg: String| Err(Status::invalid_argument(msg));
    if b.obs.len() != n * obs_dim
        || b.next_obs.len() != n * obs_dim
        || b.actions.len() != n * act_dim
        || b.terminated.len() != n
        || b.env_index.len() != n
        || b.episode_end.len() != n
        || b.advised.len() != n
    {
        return bad(format!(
            "a batch of {n} transitions needs obs and next_obs of {n} x {obs_dim}, actions of {n} x {act_dim} and {n} of each flag"
        ));
    }
    if !b
        .obs
        .iter()
        .chain(&b.next_obs)
        .chain(&b.rewards)
        .all(|v| v.is_finite())
    {
        return bad("the batch holds NaN or infinite values".into());
    }
    if let Some(a) = b.actions.iter().find(|a| !(-1.0..=1.0).contains(*a)) {
        return bad(format!(
            "action value {a} is outside [-1, 1]: actions are sent squashed, before scaling to the environment's bounds"
        ));
    }
    if let Some(i) = (0..n).find(|&i| b.terminated[i] && !b.episode_end[i]) {
        return bad(format!(
            "transition {i} is terminated but does not end its episode"
        ));
    }
    if let Some(&e) = b.env_index.iter().find(|&&e| e >= envs) {
        return bad(format!(
            "env_index {e} is not one of this actor's {envs} environments"
        ));
    }
    if b.fallback_steps > n as u64 {
        return bad(format!(
            "fallback_steps {} exceeds the batch's {n} transitions",
            b.fallback_steps
        ));
    }
    Ok(())
}

/// Cuts a `DistillBatches` answer into its K teacher batches, checking every shape and value.
fn split_batches(
    r: &pb::DistillBatchesResponse,
    obs_dim: usize,
    act_dim: usize,
) -> Result<Vec<TeacherBatch>, String> {
    if (r.obs_dim as usize, r.act_dim as usize) != (obs_dim, act_dim) {
        return Err(format!(
            "the partner's states are {} x {} (obs x action), this learner's {obs_dim} x {act_dim}: is it training the same environment?",
            r.obs_dim, r.act_dim
        ));
    }
    let b = r.batch_size as usize;
    if b == 0 || !r.q.len().is_multiple_of(b) {
        return Err(format!("{} states do not make batches of {b}", r.q.len()));
    }
    (0..r.q.len() / b)
        .map(|k| {
            // Batch k's rows of a field with d values per state (short fields give short rows,
            // which from_rows refuses).
            let rows = |d: usize| k * b * d..(k + 1) * b * d;
            TeacherBatch::from_rows(
                r.obs.get(rows(obs_dim)).unwrap_or(&[]),
                r.actions.get(rows(act_dim)).unwrap_or(&[]),
                r.q.get(rows(1)).unwrap_or(&[]),
                obs_dim,
                act_dim,
                tch::Device::Cpu,
            )
        })
        .collect()
}

/// Method dpd: keeps a few of the partner's batches ready, reconnecting with backoff.
async fn partner_fetcher(
    addr: String,
    token: Option<crate::actor_worker::Bearer>,
    request: pb::DistillBatchesRequest,
    ready: tokio::sync::mpsc::Sender<pb::DistillBatchesResponse>,
) {
    let channel = match selftransfer_advisor::client::endpoint(&addr) {
        Ok(e) => e.connect_lazy(),
        Err(e) => {
            tracing::error!(%addr, "bad --dpd-partner address: {e}");
            return;
        }
    };
    let mut client = pb::learner_service_client::LearnerServiceClient::new(channel)
        .max_decoding_message_size(64 << 20);
    let (mut backoff, mut failures) = (Duration::from_millis(100), 0u64);
    loop {
        let call = crate::actor_worker::authed(request, token.as_ref());
        match client.distill_batches(call).await {
            Ok(response) => {
                if failures > 0 {
                    tracing::info!(%addr, "partner learner answering again");
                }
                (backoff, failures) = (Duration::from_millis(100), 0);
                if ready.send(response.into_inner()).await.is_err() {
                    return;
                }
            }
            Err(status) => {
                // (quiet for the first second or so: the partner may still be starting)
                if failures >= 4 && failures.is_power_of_two() {
                    tracing::warn!(%addr, failures, "partner learner: {}", status.message());
                }
                failures += 1;
                tokio::time::sleep(backoff).await;
                backoff = (backoff * 2).min(Duration::from_secs(5));
            }
        }
    }
}

#[derive(Clone)]
struct LearnerServer {
    commands: mpsc::Sender<Command>,
    /// Method dpd: the partner's calls (`None`: this learner does not distil).
    distill: Option<mpsc::Sender<DistillRequest>>,
    heartbeats: Heartbeats,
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
        let envs = r.envs;
        if !(1..=MAX_ACTOR_ENVS).contains(&envs) {
            return Err(Status::invalid_argument(format!(
                "envs is {envs}: an actor registers with 1 to {MAX_ACTOR_ENVS} environments"
            )));
        }
        self.ask(|reply| Command::Register { name, envs, reply })
            .await
            .map(Response::new)
    }

    async fn send_transitions(
        &self,
        request: Request<pb::TransitionBatch>,
    ) -> Result<Response<pb::TransitionAck>, Status> {
        self.authorize(&request)?;
        let batch = request.into_inner();
        let _in_flight = InFlight::start(&self.heartbeats, &batch.run_id);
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

    async fn distill_batches(
        &self,
        request: Request<pb::DistillBatchesRequest>,
    ) -> Result<Response<pb::DistillBatchesResponse>, Status> {
        self.authorize(&request)?;
        let Some(distill) = &self.distill else {
            return Err(Status::failed_precondition(
                "this learner runs no --method dpd: it has no partner to serve",
            ));
        };
        let (reply, answer) = oneshot::channel();
        distill
            .send(DistillRequest {
                request: request.into_inner(),
                reply,
            })
            .map_err(|_| Status::unavailable("the learner has stopped"))?;
        answer
            .await
            .map_err(|_| Status::internal("the learner failed (see its log)"))?
            .map(Response::new)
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
        let mut cfg = TrainConfig::load(&args.out.join("config.toml"))?;
        // `--steps` may extend a resumed run (for dpd: both learners' steps, as at the start).
        if let Some(steps) = args.train.steps {
            cfg.steps = steps;
            if cfg.method == crate::config::Method::Dpd {
                cfg.steps = crate::dpd::learner_config(&cfg, args.dpd_learner).steps;
            }
        }
        cfg
    } else {
        TrainConfig::resolve(&args.train)?
    };
    let token = crate::serve::admin_token(args.admin_token_file.as_ref())?;
    let actor_token = crate::serve::read_token(
        args.actor_token_file.as_ref(),
        "SELFTRANSFER_ACTOR_TOKEN",
        "actor",
    )?;
    let dpd = cfg.method == crate::config::Method::Dpd;
    if dpd && args.dpd_learner > 1 {
        bail!("--dpd-learner is 0 or 1");
    }
    if dpd && args.dpd_partner.is_none() {
        bail!("--method dpd needs --dpd-partner (the other learner's address)");
    }
    if dpd && cfg.dpd.batch_size as u64 > MAX_DISTILL_STATES {
        bail!("--dpd-batch-size is at most {MAX_DISTILL_STATES} in the cluster");
    }
    if !dpd && args.dpd_partner.is_some() {
        bail!("--dpd-partner is for --method dpd");
    }
    // A resumed run's config.toml already holds this learner's seed and share of the steps.
    let cfg = if dpd && !args.resume {
        crate::dpd::learner_config(&cfg, args.dpd_learner)
    } else {
        cfg
    };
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
    let heartbeats = Heartbeats::default();
    let stall_ticker: Ticker = Arc::new((Instant::now(), std::sync::atomic::AtomicU64::new(0)));
    let core_ticker = stall_ticker.clone();
    let (distill_tx, distill_rx) = mpsc::channel();
    let (fetched_tx, fetched_rx) = tokio::sync::mpsc::channel(2);
    let (weights_tx, weights_rx) = watch::channel((0u64, Vec::new()));
    let (push_tx, push_rx) = watch::channel(None);
    let (commands_tx, commands_rx) = mpsc::channel();
    let (opened_tx, opened_rx) = mpsc::channel::<Result<()>>();
    // The trainer is opened on the thread that trains: libtorch's OpenMP pool belongs to the
    // first thread that runs a parallel op, and a second team (one opened here, one training
    // there) makes libgomp count more threads than cores and stop spinning, so every barrier
    // sleeps in the kernel (measured: Hopper updates 2.3x slower than `train`'s).
    let (core_cfg, core_heartbeats) = (cfg.clone(), heartbeats.clone());
    let (args_batch, publish_every, actor_timeout) = (
        args.batch_transitions.max(1),
        args.publish_every_updates.max(1),
        Duration::from_secs_f64(args.actor_timeout_s.max(0.1)),
    );
    let open_core = move || -> Result<Core> {
        let cfg = core_cfg;
        let mut core = Core {
            trainer: Trainer::open(&cfg, &opts)?,
            actors: HashMap::new(),
            registrations: 0,
            policy_version: 0,
            last_published_updates: 0,
            weights: weights_tx,
            advisor_push: push_tx,
            args_batch,
            publish_every,
            actor_timeout,
            duplicates: 0,
            dropped: 0,
            fallback_steps: 0,
            lag_sum: 0.0,
            lag_count: 0,
            last_return: f64::NAN,
            dpd: dpd.then(|| Partnership {
                requests: distill_rx,
                fetched: fetched_rx,
                ready: VecDeque::new(),
                serve_rng: ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xd157_1a7e),
                steps: 0,
                skipped: 0,
                partner_env_steps: 0,
            }),
            heartbeats: core_heartbeats,
            ticker: core_ticker,
        };
        core.publish()?;
        if core.advisor_version() > 0 {
            core.push_advisor()?; // resumed after a switch: the advisor service must serve it
        }
        Ok(core)
    };
    let trainer_thread = std::thread::Builder::new()
        .name("learner-core".into())
        .spawn(move || -> Result<()> {
            match open_core() {
                Ok(core) => {
                    let _ = opened_tx.send(Ok(()));
                    core.run(commands_rx)
                }
                Err(e) => {
                    let _ = opened_tx.send(Err(e));
                    Ok(())
                }
            }
        })?;
    opened_rx
        .recv()
        .context("the learner thread ended while opening the run")??;

    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let ticker_heartbeats = heartbeats.clone();
    runtime.block_on(async move {
        tokio::spawn(forgive_stalls(ticker_heartbeats, stall_ticker));
        if let Some(addr) = args.advisor_addr.clone() {
            tokio::spawn(advisor_pusher(addr, token, push_rx));
        }
        if let Some(partner) = args.dpd_partner.clone() {
            let bearer = crate::actor_worker::bearer(actor_token.clone())?;
            let request = pb::DistillBatchesRequest {
                batch_size: cfg.dpd.batch_size as u32,
                batches: args
                    .dpd_fetch_batches
                    .clamp(1, (MAX_DISTILL_STATES as usize / cfg.dpd.batch_size).max(1) as u32),
            };
            tokio::spawn(partner_fetcher(partner, bearer, request, fetched_tx));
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
            distill: dpd.then_some(distill_tx),
            heartbeats,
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
