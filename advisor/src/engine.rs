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

use std::panic::AssertUnwindSafe;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, RecvTimeoutError, Sender, TrySendError};
use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use selftransfer_policy::AdvisorPolicy;
use selftransfer_policy::intersection::{self, Source};
use tokio::sync::oneshot;

use crate::metrics::Metrics;

mod failures;
mod per_state;
mod probe;

use failures::{advisor_failed, finite_or_failed, non_finite_gaussian, non_finite_input};
use per_state::{answer_job, intersect_answer, intersect_states};
pub use probe::probe;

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
        accepted_argmax: Vec<bool>,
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
                let _ = job.reply.send(*failure);
            }
            Err(_) => {
                tracing::warn!(
                    jobs = batch.len(),
                    "a batch failed; answering its jobs one by one"
                );
                for job in batch.drain(..) {
                    let answer = match self.guarded(std::slice::from_ref(&job)) {
                        Ok(mut answers) => answers.pop().expect("one answer per job"),
                        Err(failure) => *failure,
                    };
                    let _ = job.reply.send(answer);
                }
            }
        }
    }

    /// Computes the answers of `batch` under a panic guard; a forward pass that fails or a
    /// panic is returned as the INTERNAL answer for its jobs (boxed: answers are large, failures
    /// rare).
    fn guarded(&mut self, batch: &[Job]) -> Result<Vec<Answer>, Box<Answer>> {
        let result = std::panic::catch_unwind(AssertUnwindSafe(|| self.compute(batch)));
        match result {
            Ok(Ok(answers)) => Ok(answers),
            Ok(Err(reason)) => {
                let brief = crate::validate::brief(&reason);
                tracing::error!(jobs = batch.len(), reason = %brief, "the advisor's forward pass failed");
                Err(Box::new(advisor_failed(Some(&reason))))
            }
            Err(_) => {
                tracing::error!(jobs = batch.len(), "advisor engine panicked on a batch");
                Err(Box::new(advisor_failed(None)))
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

/// An intersection job with more candidates than this in all (states x N) is answered in
/// pieces of `PIECE_STATES` states, so that small jobs are not held up behind it: above 64
/// states at N = 4,096.
const LARGE_JOB_CANDIDATES: usize = 64 * 4096;
const PIECE_STATES: usize = 32;

/// Batches with at most this many states are answered on the engine thread itself.
const INLINE_STATES: usize = 2;

#[cfg(test)]
mod tests;
