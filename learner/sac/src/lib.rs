//! The central learner: Soft Actor-Critic (Haarnoja et al. 2018, arXiv 1812.05905), its replay
//! buffer, the rate at which it updates per inserted transition, and checkpoints.
//!
//! It never steps environments: transitions come in through [`Learner::insert`], from the
//! embedded training loop or from rollout workers over gRPC.

mod adam;
pub mod checkpoint;
mod config;
mod critic;
pub mod dpd;
mod grads;
mod learner;
mod products;
mod replay;
mod sac;
mod self_transfer;

pub use adam::Adam;
pub use config::{Backward, Chains, Preset, SacConfig, set_update_threads};
pub use critic::TwinCritic;
pub use dpd::{DistillStats, Distiller, DpdConfig, StudentQ, TeacherBatch};
pub use grads::update_flops;
pub use learner::{Counters, Learner};
pub use products::{CallTotals, ClockTotals, Gemm, ProductClock, ProductShape, describe_gemm};
pub use replay::{Batch, ReplayBuffer, Transition};
pub use sac::{Sac, UpdateStats};
pub use self_transfer::{ReplayOnReset, SelfTransferConfig, generation_seed};
