//! Prometheus metrics of the advisor service, served as OpenMetrics text on `GET /metrics`.

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::Registry;

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct RpcLabels {
    pub rpc: &'static str,
    /// The gRPC status code name, e.g. "ok", "invalid_argument".
    pub code: String,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct RpcName {
    pub rpc: &'static str,
}

type HistogramFamily = Family<RpcName, Histogram, fn() -> Histogram>;

pub struct Metrics {
    registry: Registry,
    /// Finished calls (stream messages count one each), by RPC and status code.
    pub requests: Family<RpcLabels, Counter>,
    /// Time from receipt to reply, by RPC.
    pub latency_seconds: HistogramFamily,
    /// States answered.
    pub states: Counter,
    /// Requests refused because the queue was full.
    pub shed: Counter,
    /// States and jobs per engine batch.
    pub batch_states: Histogram,
    pub batch_jobs: Histogram,
    /// Jobs waiting when a batch closed.
    pub queue_depth: Gauge,
    pub advisor_version: Gauge,
    pub swaps: Counter,
    /// TCP connections accepted and open.
    pub connections: selftransfer_service::Connections,
}

fn latency_histogram() -> Histogram {
    // 10 us .. ~10 s
    Histogram::new(exponential_buckets(1e-5, 2.0, 20))
}

impl Default for Metrics {
    fn default() -> Self {
        let mut registry = Registry::with_prefix("selftransfer_advisor");
        let requests = Family::<RpcLabels, Counter>::default();
        let latency_seconds: HistogramFamily = Family::new_with_constructor(latency_histogram);
        let states = Counter::default();
        let shed = Counter::default();
        let batch_states = Histogram::new(exponential_buckets(1.0, 2.0, 14));
        let batch_jobs = Histogram::new(exponential_buckets(1.0, 2.0, 12));
        let queue_depth = Gauge::default();
        let advisor_version = Gauge::default();
        let swaps = Counter::default();
        registry.register("requests", "Finished requests", requests.clone());
        registry.register(
            "latency_seconds",
            "Time from receipt to reply",
            latency_seconds.clone(),
        );
        registry.register("states", "States answered", states.clone());
        registry.register("shed", "Requests refused: queue full", shed.clone());
        registry.register("batch_states", "States per batch", batch_states.clone());
        registry.register("batch_jobs", "Requests per batch", batch_jobs.clone());
        registry.register(
            "queue_depth",
            "Requests waiting when a batch closed",
            queue_depth.clone(),
        );
        registry.register(
            "version",
            "Version of the advisor answering queries",
            advisor_version.clone(),
        );
        registry.register("swaps", "Advisor hot swaps", swaps.clone());
        let connections = selftransfer_service::Connections::default();
        connections.register(&mut registry);
        selftransfer_service::metrics::register_build_info(&mut registry);
        Self {
            registry,
            requests,
            latency_seconds,
            states,
            shed,
            batch_states,
            batch_jobs,
            queue_depth,
            advisor_version,
            swaps,
            connections,
        }
    }
}

impl Metrics {
    /// The OpenMetrics text exposition.
    pub fn encode(&self) -> String {
        selftransfer_service::metrics::encode(&self.registry)
    }

    pub fn record(&self, rpc: &'static str, code: tonic::Code, elapsed: std::time::Duration) {
        self.requests
            .get_or_create(&RpcLabels {
                rpc,
                code: code_name(code),
            })
            .inc();
        self.latency_seconds
            .get_or_create(&RpcName { rpc })
            .observe(elapsed.as_secs_f64());
    }
}

/// `InvalidArgument` -> `invalid_argument`.
fn code_name(code: tonic::Code) -> String {
    let mut name = String::new();
    for (i, c) in format!("{code:?}").chars().enumerate() {
        if c.is_ascii_uppercase() && i > 0 {
            name.push('_');
        }
        name.push(c.to_ascii_lowercase());
    }
    name
}
