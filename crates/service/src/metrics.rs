//! Prometheus metrics: RPC counts and latencies by method and code, stage durations, queue
//! depth, model-cache hits; served as text on the HTTP listener at `/metrics`
//! ([`crate::page`]).

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{exponential_buckets, Histogram};
use prometheus_client::registry::Registry;

/// Labels of an RPC outcome.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct RpcLabels {
    /// RPC name, e.g. `Detect`.
    pub method: String,
    /// gRPC code name, e.g. `Ok`, `InvalidArgument`.
    pub code: String,
}

/// Labels of a latency series.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct MethodLabels {
    /// RPC name.
    pub method: String,
}

/// Labels of a stage duration.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct StageLabels {
    /// Stage name, e.g. `coarse`.
    pub stage: String,
}

fn seconds_histogram() -> Histogram {
    Histogram::new(exponential_buckets(0.0005, 2.0, 18))
}

/// Every metric the service exports.
#[derive(Debug)]
pub struct Metrics {
    registry: Registry,
    /// RPCs finished, by method and code.
    pub rpcs: Family<RpcLabels, Counter>,
    /// RPC latency, seconds, by method.
    pub latency: Family<MethodLabels, Histogram, fn() -> Histogram>,
    /// Stage durations, seconds.
    pub stages: Family<StageLabels, Histogram, fn() -> Histogram>,
    /// Heavy jobs running or queued.
    pub queue_depth: Gauge,
    /// Sample-model cache hits.
    pub cache_hits: Counter,
    /// Sample-model cache misses (model built).
    pub cache_misses: Counter,
    /// Bytes held by the model cache.
    pub cache_bytes: Gauge,
}

impl Default for Metrics {
    fn default() -> Self {
        let mut registry = Registry::with_prefix("grindvis");
        let rpcs = Family::<RpcLabels, Counter>::default();
        let latency = Family::<MethodLabels, Histogram, fn() -> Histogram>::new_with_constructor(seconds_histogram);
        let stages = Family::<StageLabels, Histogram, fn() -> Histogram>::new_with_constructor(seconds_histogram);
        let queue_depth = Gauge::default();
        let cache_hits = Counter::default();
        let cache_misses = Counter::default();
        let cache_bytes = Gauge::default();
        registry.register("rpcs", "RPCs finished, by method and gRPC code", rpcs.clone());
        registry.register("rpc_latency_seconds", "RPC latency by method", latency.clone());
        registry.register("stage_seconds", "Duration of pipeline stages", stages.clone());
        registry.register("queue_depth", "Heavy jobs running or waiting for a compute slot", queue_depth.clone());
        registry.register("model_cache_hits", "Detects served from a cached sample model", cache_hits.clone());
        registry.register("model_cache_misses", "Sample models built because none was cached", cache_misses.clone());
        registry.register("model_cache_bytes", "Approximate bytes held by the model cache", cache_bytes.clone());
        Self { registry, rpcs, latency, stages, queue_depth, cache_hits, cache_misses, cache_bytes }
    }
}

impl Metrics {
    /// Records a finished RPC.
    pub fn rpc(&self, method: &str, code: tonic::Code, seconds: f64) {
        self.rpcs.get_or_create(&RpcLabels { method: method.to_string(), code: format!("{code:?}") }).inc();
        self.latency.get_or_create(&MethodLabels { method: method.to_string() }).observe(seconds);
    }

    /// Records a stage duration in milliseconds.
    pub fn stage_ms(&self, stage: &str, ms: f64) {
        self.stages.get_or_create(&StageLabels { stage: stage.to_string() }).observe(ms / 1e3);
    }

    /// The Prometheus text exposition.
    pub fn encode(&self) -> String {
        let mut out = String::new();
        if prometheus_client::encoding::text::encode(&mut out, &self.registry).is_err() {
            out.clear();
        }
        out
    }
}
