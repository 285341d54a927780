//! What the gRPC services (advisor, learner) and their clients (rollout workers, probes, the
//! learner's advisor pusher) share: TLS from PEM files, the bearer-token check, the settings of
//! every client channel, the Prometheus `/metrics` endpoint, keep-alive and connection counts, and [`serve`], which starts a gRPC
//! server with health, reflection and metrics. It knows no one service.

pub mod auth;
pub mod channel;
pub mod connections;
pub mod metrics;
mod server;
pub mod tls;

pub use auth::{Bearer, authed, bearer, check_bearer, read_token};
pub use channel::endpoint;
pub use connections::Connections;
pub use server::{Grpc, MAX_MESSAGE_BYTES, bind_announced, serve, shutdown_signal};
