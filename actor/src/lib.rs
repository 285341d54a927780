//! The rollout side of training: stepping an environment, choosing actions (random start
//! phase, the learner's stochastic policy, or deterministic evaluation) and turning each step
//! into a transition for whatever sink consumes it (the in-process learner or, in the cluster,
//! the learner service). `ActingLoop` is the one acting loop of both; the learner and the
//! advisor reach it through the `LearnerLink` and `Advise` traits. [`worker`] is the rollout
//! worker of the cluster: the same loop over gRPC links to the learner and advisor services.

mod acting;
pub mod metrics;
mod policy;
pub mod record;
mod rollout;
pub mod worker;

pub use acting::{Acting, ActingLoop, AdviceQuery, Advise, LearnerLink, StepAdvice};
pub use policy::{ActionChoice, ActionSelector, ActionSource, Decision};
pub use rollout::{
    EpisodeEnd, EvalSummary, Rollout, StepRecord, episode_seed, evaluate, evaluate_traced,
};
