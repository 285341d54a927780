//! The central learner. [`run::Trainer`] is the learner side of every run, built once from a
//! [`config::TrainConfig`]: the SAC learner ([`selftransfer_sac`]), the advisor, the
//! Self-Transfer schedule, the run folder ([`files`], [`tensorboard`]) and checkpoints. The
//! embedded run ([`train`]) and Dual Policy Distillation's two learners ([`dpd`]) drive it in
//! one process; the learner gRPC service ([`service`]) drives it with transitions from
//! rollout workers; [`cluster`] starts advisor, learner and actor processes for one run on
//! one machine.

pub mod client;
pub mod cluster;
pub mod config;
pub mod dpd;
pub mod files;
pub mod run;
pub mod service;
pub mod tensorboard;
pub mod train;
