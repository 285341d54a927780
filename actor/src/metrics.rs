//! A rollout worker's Prometheus metrics, on `GET /metrics` with `--metrics-listen`.

use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::Registry;
use selftransfer_service::metrics::encode;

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
        selftransfer_service::metrics::register_build_info(&mut registry);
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

#[cfg(test)]
mod tests {
    use super::*;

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
