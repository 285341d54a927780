//! Prometheus metrics of the learner service and of rollout workers (the advisor's are in
//! `selftransfer_advisor::metrics`), served on `GET /metrics` with `--metrics-listen`.

use std::sync::atomic::AtomicU64;

use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::Registry;
use selftransfer_proto::v1 as pb;

type FloatGauge = Gauge<f64, AtomicU64>;

fn encode(registry: &Registry) -> String {
    let mut text = String::new();
    prometheus_client::encoding::text::encode(&mut text, registry)
        .expect("writing to a String cannot fail");
    text
}

/// The learner's counters (its `Status`) as gauges, rendered at each scrape.
pub fn learner_text(s: &pb::StatusResponse) -> String {
    let mut registry = Registry::with_prefix("selftransfer_learner");
    let mut gauge = |name: &str, help: &str, value: f64| {
        let g = FloatGauge::default();
        g.set(value);
        registry.register(name, help, g);
    };
    gauge(
        "env_steps",
        "Environment steps inserted",
        s.env_steps as f64,
    );
    gauge("episodes", "Completed episodes", s.episodes as f64);
    gauge("updates", "Gradient updates done", s.updates as f64);
    gauge(
        "advisor_version",
        "Version of the advisor (Self-Transfer generation)",
        s.advisor_version as f64,
    );
    gauge(
        "policy_version",
        "Version of the published weights",
        s.policy_version as f64,
    );
    gauge(
        "replay_size",
        "Transitions in the replay buffer",
        s.replay_size as f64,
    );
    gauge(
        "updates_per_insert",
        "Gradient updates per inserted transition so far",
        s.updates_per_insert,
    );
    gauge(
        "live_actors",
        "Actors heard from within the timeout",
        f64::from(s.live_actors),
    );
    gauge(
        "duplicate_batches",
        "Retried batches recognised and not inserted again",
        s.duplicate_batches as f64,
    );
    gauge(
        "dropped_transitions",
        "Transitions of dead actors' unfinished episodes, dropped",
        s.dropped_transitions as f64,
    );
    gauge(
        "fallback_steps",
        "Steps actors took with their own policy while the advisor was unreachable",
        s.fallback_steps as f64,
    );
    gauge(
        "mean_policy_lag",
        "Mean policy versions between the learner and ingested transitions",
        s.mean_policy_lag,
    );
    gauge(
        "last_episode_return",
        "Return of the most recent episode",
        s.last_episode_return,
    );
    gauge(
        "distill_steps",
        "Dual Policy Distillation steps taken (method dpd)",
        s.distill_steps as f64,
    );
    gauge(
        "distill_skipped",
        "Gradient updates that found no partner batch ready (method dpd)",
        s.distill_skipped as f64,
    );
    gauge(
        "partner_env_steps",
        "The partner learner's env steps at its latest batch (method dpd)",
        s.partner_env_steps as f64,
    );
    encode(&registry)
}

/// A rollout worker's metrics.
pub struct ActorMetrics {
    registry: Registry,
    pub steps: Counter,
    pub advised_steps: Counter,
    pub fallback_steps: Counter,
    pub batches_sent: Counter,
    pub sessions: Counter,
    pub policy_version: Gauge,
    pub advisor_latency_seconds: Histogram,
}

impl Default for ActorMetrics {
    fn default() -> Self {
        let (steps, advised_steps, fallback_steps, batches_sent, sessions) = Default::default();
        let policy_version = Gauge::default();
        let advisor_latency_seconds = Histogram::new(exponential_buckets(1e-5, 2.0, 20));
        let mut registry = Registry::with_prefix("selftransfer_actor");
        let counters: [(&str, &str, &Counter); 5] = [
            ("steps", "Environment steps taken", &steps),
            (
                "advised_steps",
                "Steps whose action an advisor candidate decided",
                &advised_steps,
            ),
            (
                "fallback_steps",
                "Steps taken with the own policy because the advisor was unreachable",
                &fallback_steps,
            ),
            (
                "batches_sent",
                "Transition batches acknowledged",
                &batches_sent,
            ),
            ("sessions", "Registrations with the learner", &sessions),
        ];
        for (name, help, counter) in counters {
            registry.register(name, help, counter.clone());
        }
        registry.register(
            "policy_version",
            "Version of the weights acting",
            policy_version.clone(),
        );
        registry.register(
            "advisor_latency_seconds",
            "Time of one Intersect call",
            advisor_latency_seconds.clone(),
        );
        Self {
            registry,
            steps,
            advised_steps,
            fallback_steps,
            batches_sent,
            sessions,
            policy_version,
            advisor_latency_seconds,
        }
    }
}

impl ActorMetrics {
    pub fn encode(&self) -> String {
        encode(&self.registry)
    }
}

/// Serves `render()` on `GET /metrics` at `addr` in the background of `runtime`.
pub fn spawn<F, Fut>(
    runtime: &tokio::runtime::Runtime,
    addr: std::net::SocketAddr,
    render: F,
) -> anyhow::Result<()>
where
    F: Fn() -> Fut + Clone + Send + Sync + 'static,
    Fut: std::future::Future<Output = String> + Send + 'static,
{
    let listener = runtime.block_on(selftransfer_advisor::metrics::bind(addr))?;
    runtime.spawn(async move {
        if let Err(e) = selftransfer_advisor::metrics::serve_text(listener, render).await {
            tracing::warn!("metrics endpoint stopped: {e}");
        }
    });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn learner_text_holds_each_counter() {
        let text = learner_text(&pb::StatusResponse {
            env_steps: 1234,
            advisor_version: 1,
            live_actors: 2,
            ..Default::default()
        });
        assert!(
            text.contains("selftransfer_learner_env_steps 1234.0"),
            "{text}"
        );
        assert!(
            text.contains("selftransfer_learner_advisor_version 1.0"),
            "{text}"
        );
        assert!(
            text.contains("selftransfer_learner_live_actors 2.0"),
            "{text}"
        );
        assert!(text.trim_end().ends_with("# EOF"));
    }

    #[test]
    fn actor_metrics_count() {
        let m = ActorMetrics::default();
        m.steps.inc_by(5);
        m.advisor_latency_seconds.observe(0.001);
        let text = m.encode();
        assert!(text.contains("selftransfer_actor_steps_total 5"), "{text}");
        assert!(
            text.contains("selftransfer_actor_advisor_latency_seconds_count 1"),
            "{text}"
        );
    }
}
