//! The learner's core: one thread owns the [`Trainer`] and answers the handlers' commands
//! (register, a transition batch, status) in order. Transitions wait per actor environment
//! until their episode ends; batches are de-duplicated by (run id, sequence); a batch is
//! acknowledged after the updates it made due have run. Tests can drive it without gRPC.

use std::collections::{HashMap, VecDeque};
use std::io::Write;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::Result;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use selftransfer_actor::ActionSource;
use selftransfer_proto::v1 as pb;
use selftransfer_sac::{TeacherBatch, Transition};
use tokio::sync::{oneshot, watch};
use tonic::Status;

use super::batch::{split_batches, validate_batch};
use super::heartbeat::{Heartbeat, Heartbeats, Ticker, ticker_age};
use super::{MAX_DISTILL_STATES, SEEN_SEQUENCES};
use crate::config::TrainConfig;
use crate::run::{EpisodeAdvice, RunOptions, Trainer};

pub(super) enum Command {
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
pub(super) struct DistillRequest {
    pub(super) request: pb::DistillBatchesRequest,
    pub(super) reply: oneshot::Sender<Result<pb::DistillBatchesResponse, Status>>,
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
pub(super) struct Core {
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

/// The core's ends of the channels to the handlers and the background tasks.
pub(super) struct CoreLinks {
    /// The newest published weights (version, snapshot), streamed to actors.
    pub(super) weights: watch::Sender<(u64, Vec<u8>)>,
    /// The newest frozen advisor, for the advisor pusher.
    pub(super) advisor_push: watch::Sender<Option<(u64, Vec<u8>)>>,
    /// Method dpd: the partner's calls, and the batches fetched from the partner.
    pub(super) distill: Option<(
        mpsc::Receiver<DistillRequest>,
        tokio::sync::mpsc::Receiver<pb::DistillBatchesResponse>,
    )>,
    pub(super) heartbeats: Heartbeats,
    pub(super) ticker: Ticker,
}

/// The core's settings from the learner's flags.
pub(super) struct CoreSettings {
    /// Transitions per batch asked of actors.
    pub(super) batch_transitions: u32,
    /// New weights are published every this many updates.
    pub(super) publish_every: u64,
    /// An actor silent this long is dead.
    pub(super) actor_timeout: Duration,
}

impl Core {
    /// Opens the run (see [`Trainer::open`]) and publishes its first weights (and, resumed
    /// after a switch, its frozen advisor: the advisor service must serve it).
    pub(super) fn open(
        cfg: &TrainConfig,
        opts: &RunOptions,
        settings: CoreSettings,
        links: CoreLinks,
    ) -> Result<Self> {
        let mut core = Core {
            trainer: Trainer::open(cfg, opts)?,
            actors: HashMap::new(),
            registrations: 0,
            policy_version: 0,
            last_published_updates: 0,
            weights: links.weights,
            advisor_push: links.advisor_push,
            args_batch: settings.batch_transitions,
            publish_every: settings.publish_every,
            actor_timeout: settings.actor_timeout,
            duplicates: 0,
            dropped: 0,
            fallback_steps: 0,
            lag_sum: 0.0,
            lag_count: 0,
            last_return: f64::NAN,
            dpd: links.distill.map(|(requests, fetched)| Partnership {
                requests,
                fetched,
                ready: VecDeque::new(),
                serve_rng: ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xd157_1a7e),
                steps: 0,
                skipped: 0,
                partner_env_steps: 0,
            }),
            heartbeats: links.heartbeats,
            ticker: links.ticker,
        };
        core.publish()?;
        if core.advisor_version() > 0 {
            core.push_advisor()?;
        }
        Ok(core)
    }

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
                false,
            );
            episode_return += f64::from(episode.rewards[i]);
            let updates_before = self.trainer.learner.counters.updates;
            self.trainer.train_due()?;
            let made = self.trainer.learner.counters.updates - updates_before;
            self.distill(made);
            self.serve_partner();
        }
        let terminated = episode.terminated.last().copied().unwrap_or(false);
        let switched =
            self.trainer
                .end_episode(episode_return, episode.len() as u32, terminated, &advice)?;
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

    pub(super) fn run(mut self, commands: mpsc::Receiver<Command>) -> Result<()> {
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
