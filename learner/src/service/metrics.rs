//! The learner's Prometheus metrics: its `Status` counters as gauges, on `GET /metrics` with
//! `--metrics-listen`.

use std::sync::atomic::AtomicU64;

use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::registry::Registry;
use selftransfer_proto::v1 as pb;
use selftransfer_service::Connections;
use selftransfer_service::metrics::encode;

type FloatGauge = Gauge<f64, AtomicU64>;

/// The learner's counters (its `Status`) as gauges, and its connection counts, rendered at
/// each scrape.
pub fn learner_text(s: &pb::StatusResponse, connections: &Connections) -> String {
    let mut registry = Registry::with_prefix("selftransfer_learner");
    connections.register(&mut registry);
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn learner_text_holds_each_counter() {
        let connections = Connections::default();
        let text = learner_text(
            &pb::StatusResponse {
                env_steps: 1234,
                advisor_version: 1,
                live_actors: 2,
                ..Default::default()
            },
            &connections,
        );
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
}
