//! The learner's Prometheus metrics: its `Status` on `GET /metrics` with `--metrics-listen`,
//! monotonic counts as counters (`…_total`), levels as gauges, with `build_info` and its
//! connection counts.

use std::sync::atomic::AtomicU64;

use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::registry::Registry;
use selftransfer_proto::v1 as pb;
use selftransfer_service::Connections;
use selftransfer_service::metrics::{encode, register_build_info};

type FloatGauge = Gauge<f64, AtomicU64>;

/// The learner's `Status` as Prometheus metrics, rendered at each scrape. A value that does not
/// exist yet (the return before the first episode) is left out rather than exported as NaN.
pub fn learner_text(s: &pb::StatusResponse, connections: &Connections) -> String {
    let mut registry = Registry::with_prefix("selftransfer_learner");
    register_build_info(&mut registry);
    connections.register(&mut registry);
    let mut counter = |name: &str, help: &str, value: u64| {
        let c = Counter::<u64>::default();
        c.inc_by(value);
        registry.register(name, help, c);
    };
    counter("env_steps", "Environment steps inserted", s.env_steps);
    counter("episodes", "Completed episodes", s.episodes);
    counter("updates", "Gradient updates done", s.updates);
    counter(
        "duplicate_batches",
        "Retried batches recognised and not inserted again",
        s.duplicate_batches,
    );
    counter(
        "dropped_transitions",
        "Transitions of dead actors' unfinished episodes, dropped",
        s.dropped_transitions,
    );
    counter(
        "fallback_steps",
        "Steps actors took with their own policy while the advisor was unreachable",
        s.fallback_steps,
    );
    counter(
        "distill_steps",
        "Dual Policy Distillation steps taken (method dpd)",
        s.distill_steps,
    );
    counter(
        "distill_skipped",
        "Gradient updates that found no partner batch ready (method dpd)",
        s.distill_skipped,
    );
    let mut gauge = |name: &str, help: &str, value: f64| {
        if value.is_finite() {
            let g = FloatGauge::default();
            g.set(value);
            registry.register(name, help, g);
        }
    };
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
        "mean_policy_lag",
        "Mean policy versions between the learner and ingested transitions",
        s.mean_policy_lag,
    );
    gauge(
        "last_episode_return",
        "Return of the most recent episode (absent before the first)",
        s.last_episode_return,
    );
    gauge(
        "partner_env_steps",
        "The partner learner's env steps at its latest batch (method dpd)",
        s.partner_env_steps as f64,
    );
    encode(&registry)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_are_counters_and_levels_gauges() {
        let connections = Connections::default();
        let text = learner_text(
            &pb::StatusResponse {
                env_steps: 1234,
                advisor_version: 1,
                live_actors: 2,
                last_episode_return: f64::NAN,
                ..Default::default()
            },
            &connections,
        );
        for line in [
            "# TYPE selftransfer_learner_env_steps counter",
            "selftransfer_learner_env_steps_total 1234",
            "# TYPE selftransfer_learner_advisor_version gauge",
            "selftransfer_learner_advisor_version 1.0",
            "selftransfer_learner_live_actors 2.0",
            "# TYPE selftransfer_learner_build info",
        ] {
            assert!(text.lines().any(|l| l == line), "{line:?} in\n{text}");
        }
        assert!(!text.contains("last_episode_return"), "{text}");
        assert!(!text.contains("NaN"), "{text}");
        assert!(text.trim_end().ends_with("# EOF"));
    }
}
