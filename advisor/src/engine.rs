//! The engine: one thread owns the frozen advisor (libtorch modules are not `Sync`) and answers
//! queued jobs in dynamic batches. It takes the first waiting job, then keeps taking jobs until
//! the batch holds `max_batch_states` states or `max_batch_wait` has passed since that first job
//! was queued, whichever comes first; it never waits for a fixed number of callers, and under
//! load (jobs older than the wait) it only drains what is already queued. One forward pass of
//! the advisor serves the whole batch; the intersections then run in parallel across states on
//! a rayon pool. A new advisor is swapped in between batches, so no query is dropped and every
//! answer names the version that computed it. A job whose advisor output or answer is not
//! finite gets its own error; a batch that fails (a forward pass that raises, or a panic) is
//! answered again one job at a time, so only the job that fails gets INTERNAL.

use std::cell::RefCell;
use std::panic::AssertUnwindSafe;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, RecvTimeoutError, Sender, TrySendError};
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use selftransfer_policy::AdvisorPolicy;
use selftransfer_policy::distribution::{mode_squashed, sample_squashed};
use selftransfer_policy::intersection::{self, Scratch, Source, SquashedGaussian, state_rng};
use tokio::sync::oneshot;

use crate::metrics::Metrics;

/// Batching and queueing limits of the engine.
#[derive(Clone, Debug)]
pub struct EngineConfig {
    /// A batch closes once it holds this many states.
    pub max_batch_states: usize,
    /// ... or once its first job has waited this long.
    pub max_batch_wait: Duration,
    /// Jobs waiting beyond this are shed (RESOURCE_EXHAUSTED).
    pub queue_capacity: usize,
    /// Threads running intersections.
    pub workers: usize,
}

impl Default for EngineConfig {
    fn default() -> Self {
        Self {
            max_batch_states: 256,
            max_batch_wait: Duration::from_micros(100),
            queue_capacity: 1024,
            workers: std::thread::available_parallelism().map_or(1, |n| n.get()),
        }
    }
}

/// What a job asks of the advisor. Inputs are validated before they get here.
pub enum Query {
    /// Intersect the learner's Gaussians (one per state) with the advisor's.
    Intersect {
        learner_mean: Vec<f32>,
        learner_log_std: Vec<f32>,
        params: intersection::Params,
    },
    /// `count` independent advisor actions for one observation.
    Sample { count: usize },
    /// The advisor's own action per state.
    Act { deterministic: bool },
}

/// One request: `obs` holds `states x obs_dim` observations.
pub struct Job {
    pub obs: Vec<f32>,
    pub query: Query,
    /// Makes the answer reproducible; `None` draws from the engine's own stream.
    pub seed: Option<u64>,
    pub reply: oneshot::Sender<Answer>,
    pub enqueued: Instant,
}

/// Per-state results, flat like the requests, or the job's error.
#[derive(Debug)]
pub enum Answer {
    Intersect {
        actions: Vec<f32>,
        sources: Vec<Source>,
        accepted_index: Vec<i32>,
        examined: Vec<u32>,
        version: u64,
    },
    Sample {
        actions: Vec<f32>,
        version: u64,
    },
    Act {
        actions: Vec<f32>,
        mean: Vec<f32>,
        log_std: Vec<f32>,
        version: u64,
    },
    /// The job failed; the caller gets this status.
    Failed {
        code: tonic::Code,
        message: String,
    },
}

impl Answer {
    fn failed(code: tonic::Code, message: impl Into<String>) -> Self {
        Self::Failed {
            code,
            message: message.into(),
        }
    }

    /// The first state whose answer holds a non-finite value (samples all belong to state 0).
    fn non_finite_state(&self, d: usize) -> Option<usize> {
        match self {
            Self::Intersect { actions, .. } => non_finite_row(actions, d),
            Self::Sample { actions, .. } => non_finite_row(actions, d).map(|_| 0),
            Self::Act {
                actions,
                mean,
                log_std,
                ..
            } => [actions, mean, log_std]
                .into_iter()
                .filter_map(|v| non_finite_row(v, d))
                .min(),
            Self::Failed { .. } => None,
        }
    }
}

/// The row (of `d` values) of the first non-finite value.
fn non_finite_row(values: &[f32], d: usize) -> Option<usize> {
    values.iter().position(|v| !v.is_finite()).map(|i| i / d)
}

/// The first state whose advisor Gaussian (`mean`, `log_std`, `d` per state) is not finite.
fn non_finite_gaussian(mean: &[f32], log_std: &[f32], d: usize) -> Option<usize> {
    [mean, log_std]
        .into_iter()
        .filter_map(|v| non_finite_row(v, d))
        .min()
}

/// The failure of a job whose advisor Gaussian is not finite at `state`.
fn non_finite_input(state: usize) -> Answer {
    Answer::failed(
        tonic::Code::InvalidArgument,
        format!(
            "the advisor's output for state {state} is not finite \
             (observation outside the range it was trained on?)"
        ),
    )
}

/// `answer`, or the failure naming its first state with a non-finite value.
fn finite_or_failed(answer: Answer, d: usize) -> Answer {
    match answer.non_finite_state(d) {
        Some(state) => Answer::failed(
            tonic::Code::InvalidArgument,
            format!(
                "the action for state {state} is not finite (inputs outside the range \
                 the advisor was trained on?)"
            ),
        ),
        None => answer,
    }
}

/// The INTERNAL answer of jobs whose forward pass failed (`Some(reason)`) or panicked.
fn advisor_failed(reason: Option<&str>) -> Answer {
    let message = match reason {
        Some(reason) => format!(
            "the advisor failed on this request: {}",
            crate::validate::brief(reason)
        ),
        None => "the advisor failed on this request (see the server log)".to_owned(),
    };
    Answer::failed(tonic::Code::Internal, message)
}

/// A replacement advisor, parsed and checked by the caller.
pub struct Swap {
    pub advisor: AdvisorPolicy,
    pub version: u64,
    pub origin: &'static str,
    /// Receives the version that was replaced, once the swap is done.
    pub done: oneshot::Sender<u64>,
}

#[derive(Debug, thiserror::Error)]
pub enum SubmitError {
    #[error("the advisor queue is full ({capacity} requests waiting); retry with backoff")]
    Full { capacity: usize },
    #[error("the advisor engine has stopped")]
    Stopped,
}

/// The cheap, cloneable side of the engine that the gRPC handlers hold.
#[derive(Clone)]
pub struct EngineHandle {
    jobs: Sender<Job>,
    swaps: Sender<Swap>,
    version: Arc<AtomicU64>,
    origin: Arc<std::sync::Mutex<&'static str>>,
    capacity: usize,
    pub obs_dim: usize,
    pub act_dim: usize,
}

impl EngineHandle {
    /// Queues a job, or refuses it at once when the queue is full (load shedding).
    pub fn submit(&self, job: Job) -> Result<(), SubmitError> {
        self.jobs.try_send(job).map_err(|e| match e {
            TrySendError::Full(_) => SubmitError::Full {
                capacity: self.capacity,
            },
            TrySendError::Disconnected(_) => SubmitError::Stopped,
        })
    }

    /// Hands a new advisor to the engine; it is used from the next batch on.
    pub fn swap(&self, swap: Swap) -> Result<(), SubmitError> {
        self.swaps.send(swap).map_err(|_| SubmitError::Stopped)
    }

    /// The version now answering queries.
    pub fn version(&self) -> u64 {
        self.version.load(Ordering::Acquire)
    }

    /// Where the current advisor came from ("init", "snapshot" or "torchscript").
    pub fn origin(&self) -> &'static str {
        *self.origin.lock().unwrap_or_else(|e| e.into_inner())
    }

    pub fn queue_depth(&self) -> usize {
        self.jobs.len()
    }
}

/// Starts the engine thread with `advisor` as version `version`.
pub fn start(
    advisor: AdvisorPolicy,
    version: u64,
    origin: &'static str,
    config: EngineConfig,
    metrics: Arc<Metrics>,
) -> std::io::Result<EngineHandle> {
    let (jobs_tx, jobs_rx) = crossbeam_channel::bounded(config.queue_capacity);
    let (swaps_tx, swaps_rx) = crossbeam_channel::unbounded();
    let handle = EngineHandle {
        jobs: jobs_tx,
        swaps: swaps_tx,
        version: Arc::new(AtomicU64::new(version)),
        origin: Arc::new(std::sync::Mutex::new(origin)),
        capacity: config.queue_capacity,
        obs_dim: advisor.obs_dim(),
        act_dim: advisor.act_dim(),
    };
    metrics.advisor_version.set(version as i64);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(config.workers.max(1))
        .thread_name(|i| format!("advisor-worker-{i}"))
        .build()
        .map_err(std::io::Error::other)?;
    let mut engine = Engine {
        advisor,
        version: handle.version.clone(),
        origin: handle.origin.clone(),
        config,
        metrics,
        pool,
        seeds: ChaCha8Rng::from_os_rng(),
        obs: Vec::new(),
        mean: Vec::new(),
        log_std: Vec::new(),
    };
    // One libtorch thread by default: a batch's forward is small, the intersections already run
    // on the rayon workers, and a second OpenMP thread only competes with them and the gRPC
    // threads (measured on the Intel Xeon machine: Hopper, 64 callers, 16k -> 23k requests/s,
    // p99 12 -> 6 ms).
    let torch_threads =
        selftransfer_policy::advisor_torch_threads().map_err(std::io::Error::other)?;
    std::thread::Builder::new()
        .name("advisor-engine".into())
        .spawn(move || {
            tch::set_num_threads(torch_threads);
            engine.run(jobs_rx, swaps_rx)
        })?;
    Ok(handle)
}

struct Engine {
    advisor: AdvisorPolicy,
    version: Arc<AtomicU64>,
    origin: Arc<std::sync::Mutex<&'static str>>,
    config: EngineConfig,
    metrics: Arc<Metrics>,
    pool: rayon::ThreadPool,
    /// Seeds for jobs that bring none.
    seeds: ChaCha8Rng,
    /// The batch's stacked observations and the advisor's Gaussians for them (reused).
    obs: Vec<f32>,
    mean: Vec<f32>,
    log_std: Vec<f32>,
}

impl Engine {
    fn run(&mut self, jobs: Receiver<Job>, swaps: Receiver<Swap>) {
        let mut batch: Vec<Job> = Vec::new();
        loop {
            crossbeam_channel::select! {
                recv(swaps) -> swap => match swap {
                    Ok(swap) => self.apply(swap),
                    Err(_) => return,
                },
                recv(jobs) -> job => match job {
                    Ok(job) => {
                        batch.push(job);
                        self.fill(&jobs, &mut batch);
                        while let Ok(swap) = swaps.try_recv() {
                            self.apply(swap);
                        }
                        self.metrics.queue_depth.set(jobs.len() as i64);
                        // Large intersections are answered in pieces, letting the small jobs
                        // that arrive meanwhile through between the pieces.
                        let (mut large, mut small): (Vec<Job>, Vec<Job>) =
                            batch.drain(..).partition(|j| self.is_large(j));
                        if !small.is_empty() {
                            self.answer(&mut small);
                        }
                        while let Some(job) = large.pop() {
                            large.extend(self.answer_large(job, &jobs));
                        }
                    }
                    Err(_) => return,
                },
            }
        }
    }

    /// Adds queued jobs to `batch` until the size or the time limit is reached.
    fn fill(&self, jobs: &Receiver<Job>, batch: &mut Vec<Job>) {
        let deadline = batch[0].enqueued + self.config.max_batch_wait;
        let mut states: usize = batch.iter().map(|j| self.states_of(j)).sum();
        while states < self.config.max_batch_states {
            let next = match deadline.checked_duration_since(Instant::now()) {
                Some(left) => jobs.recv_timeout(left),
                None => jobs.try_recv().map_err(|_| RecvTimeoutError::Timeout),
            };
            match next {
                Ok(job) => {
                    states += self.states_of(&job);
                    batch.push(job);
                }
                Err(_) => break,
            }
        }
    }

    /// Answers one large intersection job `PIECE_STATES` states at a time; between pieces the
    /// small jobs waiting in the queue are answered. Returns the large jobs taken from the
    /// queue meanwhile (answered next). Every piece uses this advisor, so the answer is the
    /// one the whole job would get.
    fn answer_large(&mut self, job: Job, jobs: &Receiver<Job>) -> Vec<Job> {
        let Query::Intersect {
            learner_mean,
            learner_log_std,
            params,
        } = &job.query
        else {
            unreachable!("only intersections are large")
        };
        let d = self.advisor.act_dim();
        let states = self.states_of(&job);
        self.metrics.batch_states.observe(states as f64);
        self.metrics.batch_jobs.observe(1.0);
        let (mut mean, mut log_std) = (vec![0.0; states * d], vec![0.0; states * d]);
        let forward = std::panic::catch_unwind(AssertUnwindSafe(|| {
            self.advisor
                .try_gaussian_params(&job.obs, &mut mean, &mut log_std)
        }));
        let failure = match forward {
            Ok(Ok(())) => non_finite_gaussian(&mean, &log_std, d).map(non_finite_input),
            Ok(Err(reason)) => Some(advisor_failed(Some(&reason))),
            Err(_) => Some(advisor_failed(None)),
        };
        if let Some(failure) = failure {
            let _ = job.reply.send(failure);
            return Vec::new();
        }
        let seed = job.seed.unwrap_or_else(|| self.seeds.next_u64());
        let version = self.version.load(Ordering::Acquire);
        let mut actions = vec![0.0; states * d];
        let mut outcomes = Vec::with_capacity(states);
        let mut deferred = Vec::new();
        for first in (0..states).step_by(PIECE_STATES) {
            let span = first * d..(first + PIECE_STATES).min(states) * d;
            let piece = self.pool.install(|| {
                intersect_states(
                    params,
                    (&learner_mean[span.clone()], &learner_log_std[span.clone()]),
                    (&mean[span.clone()], &log_std[span.clone()]),
                    d,
                    seed,
                    first,
                    &mut actions[span.clone()],
                    true,
                )
            });
            outcomes.extend(piece);
            let mut small = Vec::new();
            while let Ok(waiting) = jobs.try_recv() {
                if self.is_large(&waiting) {
                    deferred.push(waiting);
                } else {
                    small.push(waiting);
                }
            }
            if !small.is_empty() {
                self.answer(&mut small);
            }
        }
        let answer = finite_or_failed(intersect_answer(actions, &outcomes, version), d);
        let _ = job.reply.send(answer);
        deferred
    }

    fn is_large(&self, job: &Job) -> bool {
        match &job.query {
            Query::Intersect { params, .. } => {
                self.states_of(job).saturating_mul(params.candidates) > LARGE_JOB_CANDIDATES
            }
            _ => false,
        }
    }

    fn states_of(&self, job: &Job) -> usize {
        job.obs.len() / self.advisor.obs_dim()
    }

    fn apply(&mut self, swap: Swap) {
        let previous = self.version.load(Ordering::Acquire);
        self.advisor = swap.advisor;
        self.version.store(swap.version, Ordering::Release);
        *self.origin.lock().unwrap_or_else(|e| e.into_inner()) = swap.origin;
        self.metrics.advisor_version.set(swap.version as i64);
        self.metrics.swaps.inc();
        tracing::info!(previous, version = swap.version, "advisor swapped");
        let _ = swap.done.send(previous);
    }

    /// Answers every job of the batch. A batch that fails (the forward pass raises, or a bug
    /// or a TorchScript module panics) is answered again one job at a time, so that only the
    /// jobs that fail alone get INTERNAL; the engine keeps serving.
    fn answer(&mut self, batch: &mut Vec<Job>) {
        let states: usize = batch.iter().map(|j| self.states_of(j)).sum();
        self.metrics.batch_states.observe(states as f64);
        self.metrics.batch_jobs.observe(batch.len() as f64);
        match self.guarded(batch) {
            Ok(answers) => {
                for (job, answer) in batch.drain(..).zip(answers) {
                    let _ = job.reply.send(answer);
                }
            }
            Err(failure) if batch.len() == 1 => {
                let job = batch.pop().expect("one job");
                let _ = job.reply.send(failure);
            }
            Err(_) => {
                tracing::warn!(
                    jobs = batch.len(),
                    "a batch failed; answering its jobs one by one"
                );
                for job in batch.drain(..) {
                    let answer = match self.guarded(std::slice::from_ref(&job)) {
                        Ok(mut answers) => answers.pop().expect("one answer per job"),
                        Err(failure) => failure,
                    };
                    let _ = job.reply.send(answer);
                }
            }
        }
    }

    /// Computes the answers of `batch` under a panic guard; a forward pass that fails or a
    /// panic is returned as the INTERNAL answer for its jobs.
    fn guarded(&mut self, batch: &[Job]) -> Result<Vec<Answer>, Answer> {
        let result = std::panic::catch_unwind(AssertUnwindSafe(|| self.compute(batch)));
        match result {
            Ok(Ok(answers)) => Ok(answers),
            Ok(Err(reason)) => {
                let brief = crate::validate::brief(&reason);
                tracing::error!(jobs = batch.len(), reason = %brief, "the advisor's forward pass failed");
                Err(advisor_failed(Some(&reason)))
            }
            Err(_) => {
                tracing::error!(jobs = batch.len(), "advisor engine panicked on a batch");
                Err(advisor_failed(None))
            }
        }
    }

    /// The answers of `batch`, or why the advisor's forward pass failed.
    fn compute(&mut self, batch: &[Job]) -> Result<Vec<Answer>, String> {
        let d = self.advisor.act_dim();
        self.obs.clear();
        for job in batch {
            self.obs.extend_from_slice(&job.obs);
        }
        let states = self.obs.len() / self.advisor.obs_dim();
        self.mean.resize(states * d, 0.0);
        self.log_std.resize(states * d, 0.0);
        self.advisor
            .try_gaussian_params(&self.obs, &mut self.mean, &mut self.log_std)?;
        let version = self.version.load(Ordering::Acquire);
        let seeds: Vec<u64> = batch
            .iter()
            .map(|j| j.seed.unwrap_or_else(|| self.seeds.next_u64()))
            .collect();
        let mut spans = Vec::with_capacity(batch.len());
        let mut offset = 0;
        for job in batch {
            let n = self.states_of(job);
            spans.push(offset * d..(offset + n) * d);
            offset += n;
        }
        let (mean, log_std) = (&self.mean, &self.log_std);
        let answer = |((job, seed), span): ((&Job, u64), std::ops::Range<usize>), parallel| {
            let advisor = (&mean[span.clone()], &log_std[span]);
            if let Some(state) = non_finite_gaussian(advisor.0, advisor.1, d) {
                return non_finite_input(state);
            }
            finite_or_failed(answer_job(job, advisor, d, seed, version, parallel), d)
        };
        if states <= INLINE_STATES {
            // Handing one or two states to the pool costs two thread wake-ups, more than the
            // work itself (tens of microseconds).
            return Ok(batch
                .iter()
                .zip(seeds)
                .zip(spans)
                .map(|item| answer(item, false))
                .collect());
        }
        // Jobs and, within each, states run in parallel: a batch of 64 one-state requests
        // spreads over the workers as well as one 64-state request does.
        Ok(self.pool.install(|| {
            batch
                .par_iter()
                .zip(seeds)
                .zip(spans)
                .map(|item| answer(item, true))
                .collect()
        }))
    }
}

/// Observations a new advisor is tried on before it is swapped in: zeros, then fixed
/// standard-normal draws.
const PROBE_STATES: usize = 8;

/// Runs `advisor` on a zero observation and a few fixed standard-normal ones; refuses one
/// whose forward pass fails or panics, or whose Gaussian is not finite. Returns why.
pub fn probe(advisor: &AdvisorPolicy) -> Result<(), String> {
    let (obs_dim, d) = (advisor.obs_dim(), advisor.act_dim());
    let mut rng = ChaCha8Rng::seed_from_u64(0x5e1f_7a45);
    let mut obs = vec![0.0f32; obs_dim];
    while obs.len() < PROBE_STATES * obs_dim {
        // Box-Muller; 1 - u lies in (0, 1], so the logarithm is finite.
        let (u, v): (f64, f64) = (rng.random(), rng.random());
        let r = (-2.0 * (1.0 - u).ln()).sqrt();
        obs.push((r * (std::f64::consts::TAU * v).cos()) as f32);
    }
    let (mut mean, mut log_std) = (
        vec![0.0f32; PROBE_STATES * d],
        vec![0.0f32; PROBE_STATES * d],
    );
    let ran = std::panic::catch_unwind(AssertUnwindSafe(|| {
        advisor.try_gaussian_params(&obs, &mut mean, &mut log_std)
    }));
    match ran {
        Err(_) => return Err("the advisor panicked on a probe observation".into()),
        Ok(Err(e)) => {
            return Err(format!(
                "the advisor fails on a probe observation: {}",
                crate::validate::brief(&e)
            ));
        }
        Ok(Ok(())) => {}
    }
    match non_finite_gaussian(&mean, &log_std, d) {
        Some(0) => Err("the advisor's output for a zero observation is not finite".into()),
        Some(_) => {
            Err("the advisor's output for a standard-normal observation is not finite".into())
        }
        None => Ok(()),
    }
}

/// An intersection job with more candidates than this in all (states x N) is answered in
/// pieces of `PIECE_STATES` states, so that small jobs are not held up behind it: above 64
/// states at N = 4,096.
const LARGE_JOB_CANDIDATES: usize = 64 * 4096;
const PIECE_STATES: usize = 32;

/// Batches with at most this many states are answered on the engine thread itself.
const INLINE_STATES: usize = 2;

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
}

/// Intersects states `first..first + actions.len() / d` of one job: `learner` and `advisor`
/// hold the Gaussians of exactly those states; state `first + i` draws from its own stream
/// `state_rng(seed, first + i)`, so a job answered in pieces answers as it would whole.
#[allow(clippy::too_many_arguments)]
fn intersect_states(
    params: &intersection::Params,
    learner: (&[f32], &[f32]),
    advisor: (&[f32], &[f32]),
    d: usize,
    seed: u64,
    first: usize,
    actions: &mut [f32],
    parallel: bool,
) -> Vec<intersection::Outcome> {
    let one = |(i, out): (usize, &mut [f32])| {
        let s = i * d..(i + 1) * d;
        let learner = SquashedGaussian {
            mean: &learner.0[s.clone()],
            log_std: &learner.1[s.clone()],
        };
        let advisor = SquashedGaussian {
            mean: &advisor.0[s.clone()],
            log_std: &advisor.1[s],
        };
        let mut rng = state_rng(seed, first + i);
        SCRATCH.with_borrow_mut(|scratch| {
            intersection::intersect(params, learner, advisor, &mut rng, scratch, out)
        })
    };
    if parallel {
        actions.par_chunks_mut(d).enumerate().map(one).collect()
    } else {
        actions.chunks_mut(d).enumerate().map(one).collect()
    }
}

fn intersect_answer(actions: Vec<f32>, outcomes: &[intersection::Outcome], version: u64) -> Answer {
    Answer::Intersect {
        actions,
        sources: outcomes.iter().map(|o| o.source).collect(),
        accepted_index: outcomes
            .iter()
            .map(|o| o.accepted_index.map_or(-1, |i| i as i32))
            .collect(),
        examined: outcomes.iter().map(|o| o.examined).collect(),
        version,
    }
}

fn answer_job(
    job: &Job,
    advisor: (&[f32], &[f32]),
    d: usize,
    seed: u64,
    version: u64,
    parallel: bool,
) -> Answer {
    let (advisor_mean, advisor_log_std) = advisor;
    let states = advisor_mean.len() / d;
    match &job.query {
        Query::Intersect {
            learner_mean,
            learner_log_std,
            params,
        } => {
            let mut actions = vec![0.0; states * d];
            let outcomes = intersect_states(
                params,
                (learner_mean, learner_log_std),
                advisor,
                d,
                seed,
                0,
                &mut actions,
                parallel,
            );
            intersect_answer(actions, &outcomes, version)
        }
        Query::Sample { count } => {
            let mut actions = vec![0.0; count * d];
            let mut rng = state_rng(seed, 0);
            for out in actions.chunks_exact_mut(d) {
                sample_squashed(advisor_mean, advisor_log_std, &mut rng, out);
            }
            Answer::Sample { actions, version }
        }
        Query::Act { deterministic } => {
            let mut actions = vec![0.0; states * d];
            for (i, out) in actions.chunks_exact_mut(d).enumerate() {
                let s = i * d..(i + 1) * d;
                if *deterministic {
                    mode_squashed(&advisor_mean[s], out);
                } else {
                    let mut rng = state_rng(seed, i);
                    sample_squashed(&advisor_mean[s.clone()], &advisor_log_std[s], &mut rng, out);
                }
            }
            Answer::Act {
                actions,
                mean: advisor_mean.to_vec(),
                log_std: advisor_log_std.to_vec(),
                version,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use selftransfer_policy::{ActionScale, ActorConfig, GaussianActor, with_torch_seed};
    use tch::Device;

    fn actor(hidden: Vec<usize>) -> GaussianActor {
        let mut config = ActorConfig::new(3, 2, ActionScale::new(vec![-1.0; 2], vec![1.0; 2]));
        config.hidden = hidden;
        with_torch_seed(0, || GaussianActor::new(config, Device::Cpu))
    }

    fn fill(actor: &GaussianActor, value: f64) {
        tch::no_grad(|| {
            let _ = actor.params.flat.shallow_clone().fill_(value);
        });
    }

    /// A TorchScript advisor for 3 observations and 1 action, traced from `forward` (obs
    /// [B, 3] to one [B, 2] tensor: mean | log_std, our exporter's layout).
    fn traced(forward: impl Fn(&tch::Tensor) -> tch::Tensor) -> AdvisorPolicy {
        let example = tch::Tensor::zeros([2, 3], (tch::Kind::Float, Device::Cpu));
        let module = tch::CModule::create_by_tracing("Traced", "forward", &[example], &mut |x| {
            vec![forward(&x[0])]
        })
        .unwrap();
        AdvisorPolicy::TorchScript {
            module,
            obs_dim: 3,
            act_dim: 1,
            device: Device::Cpu,
        }
    }

    /// Queues a deterministic `Act` job for `obs`; its answer arrives on the receiver.
    fn act(engine: &EngineHandle, obs: Vec<f32>) -> oneshot::Receiver<Answer> {
        let (reply, answer) = oneshot::channel();
        let job = Job {
            obs,
            query: Query::Act {
                deterministic: true,
            },
            seed: Some(1),
            reply,
            enqueued: Instant::now(),
        };
        engine.submit(job).unwrap();
        answer
    }

    #[test]
    fn probe_refuses_an_advisor_with_non_finite_outputs() {
        let a = actor(vec![16, 16]);
        let advisor = AdvisorPolicy::Native(a);
        assert_eq!(probe(&advisor), Ok(()));
        if let AdvisorPolicy::Native(a) = &advisor {
            fill(a, f64::NAN);
        }
        let err = probe(&advisor).unwrap_err();
        assert!(err.contains("not finite"), "{err}");
    }

    #[test]
    fn a_non_finite_output_fails_its_own_job_only() {
        // All weights 1: an observation of 3e38 overflows to an infinite mean, 0.1 does not.
        let a = actor(vec![4]);
        fill(&a, 1.0);
        let config = EngineConfig {
            max_batch_wait: Duration::from_millis(200),
            workers: 1,
            ..EngineConfig::default()
        };
        let metrics = Arc::new(Metrics::default());
        let engine = start(AdvisorPolicy::Native(a), 0, "init", config, metrics).unwrap();
        let ask = |obs: Vec<f32>| act(&engine, obs);
        let huge = ask([0.1, 0.1, 0.1, 3e38, 3e38, 3e38].to_vec());
        let fine = ask(vec![0.1; 3]);
        match huge.blocking_recv().unwrap() {
            Answer::Failed { code, message } => {
                assert_eq!(code, tonic::Code::InvalidArgument);
                assert!(message.contains("state 1"), "{message}");
            }
            other => panic!("expected a failure, got {other:?}"),
        }
        match fine.blocking_recv().unwrap() {
            Answer::Act { actions, mean, .. } => {
                assert!(actions.iter().chain(&mean).all(|v| v.is_finite()));
            }
            other => panic!("expected an answer, got {other:?}"),
        }
    }

    #[test]
    fn a_poison_job_fails_alone() {
        // A TorchScript advisor (one [B, 2] output: mean | log_std) that raises for an
        // observation whose first value is 4 or more (an index out of range) and answers the
        // others: batched with good jobs, only its own job fails.
        let advisor = traced(|x| {
            let table = tch::Tensor::zeros([4, 2], (tch::Kind::Float, Device::Cpu));
            let index = x
                .narrow(1, 0, 1)
                .abs()
                .floor()
                .to_kind(tch::Kind::Int64)
                .view([-1]);
            table.index_select(0, &index)
        });
        let config = EngineConfig {
            max_batch_wait: Duration::from_millis(200),
            workers: 1,
            ..EngineConfig::default()
        };
        let engine = start(
            advisor,
            0,
            "torchscript",
            config,
            Arc::new(Metrics::default()),
        )
        .unwrap();
        let ask = |first: f32| act(&engine, vec![first, 0.0, 0.0]);
        let poison = ask(5.0);
        let good: Vec<_> = (0..10).map(|i| ask(i as f32 * 0.3)).collect();
        match poison.blocking_recv().unwrap() {
            Answer::Failed { code, message } => {
                assert_eq!(code, tonic::Code::Internal);
                assert!(!message.contains('\n'), "{message}");
            }
            other => panic!("expected a failure, got {other:?}"),
        }
        for answer in good {
            match answer.blocking_recv().unwrap() {
                Answer::Act { actions, .. } => assert_eq!(actions, [0.0]),
                other => panic!("a good job failed: {other:?}"),
            }
        }
    }

    #[test]
    fn probe_refuses_a_torchscript_advisor_whose_mean_is_nan() {
        let advisor = traced(|x| x.narrow(1, 0, 2) * f64::NAN);
        let err = probe(&advisor).unwrap_err();
        assert!(err.contains("not finite"), "{err}");
    }

    #[test]
    fn non_finite_rows_are_found() {
        assert_eq!(non_finite_row(&[0.0, 1.0, 2.0, 3.0], 2), None);
        assert_eq!(non_finite_row(&[0.0, 1.0, 2.0, f32::NAN], 2), Some(1));
        assert_eq!(non_finite_row(&[f32::INFINITY, 1.0], 2), Some(0));
    }
}
