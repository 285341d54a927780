//! The frozen-advisor gRPC service (`selftransfer.v1.AdvisorService`): answers Continuous
//! Policy Intersection queries in dynamic batches, samples and acts, swaps in new advisors
//! without dropping queries, sheds load with RESOURCE_EXHAUSTED, and serves health, reflection
//! and Prometheus metrics. Also the typed client that rollout workers and controllers use.

pub mod client;
pub mod engine;
pub mod metrics;
pub mod server;
pub mod service;
pub mod validate;

pub use client::{AdvisorClient, ClientError};
pub use engine::EngineConfig;
pub use server::{ServerConfig, serve};
pub use service::AdvisorServer;
pub use validate::Limits;
