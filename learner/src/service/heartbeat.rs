//! When each actor was last heard from, kept by the handlers (so that an actor whose batch
//! waits behind long updates is not taken for dead), and the ticker that forgives the learner
//! process's own stalls.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// What the handlers saw of each registered actor: when its latest batch arrived or was
/// answered, and how many of its batches are still waiting for the trainer thread. An actor with
/// a batch in the queue is alive, however long the queue takes.
#[derive(Clone, Copy)]
pub(super) struct Heartbeat {
    pub(super) last: Instant,
    pub(super) in_flight: u32,
}

pub(super) type Heartbeats = Arc<std::sync::Mutex<HashMap<String, Heartbeat>>>;

/// When the stall ticker last ran: milliseconds since `.0`.
pub(super) type Ticker = Arc<(Instant, std::sync::atomic::AtomicU64)>;

pub(super) fn ticker_age(ticker: &Ticker) -> Duration {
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
pub(super) async fn forgive_stalls(heartbeats: Heartbeats, ticker: Ticker) {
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
pub(super) struct InFlight {
    heartbeats: Heartbeats,
    run_id: String,
}

impl InFlight {
    pub(super) fn start(heartbeats: &Heartbeats, run_id: &str) -> Option<InFlight> {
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
