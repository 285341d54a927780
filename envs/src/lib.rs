//! Environments with Gymnasium semantics.
//!
//! `reset(seed)` writes the first observation; `step(action)` writes the next observation and
//! returns the reward and the two episode-end flags: `terminated` (the MDP reached a terminal
//! state, so its value is zero) and `truncated` (a time limit cut the episode, so the next
//! state's value must still be bootstrapped). Observations are written into caller-owned
//! buffers so that stepping never allocates.

pub mod locomotion;
mod pendulum;
mod registry;
mod scene;
mod space;
mod time_feature;
mod time_limit;

pub use pendulum::Pendulum;
pub use registry::{EnvError, TIME_FEATURE_SUFFIX, make, names};
pub use scene::{Primitive, Scene};
pub use space::BoxSpace;
pub use time_feature::TimeFeature;
pub use time_limit::TimeLimit;

/// Static description of an environment.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct EnvSpec {
    /// Registry name, e.g. `pendulum`.
    pub name: &'static str,
    pub observation_space: BoxSpace,
    pub action_space: BoxSpace,
    /// Steps after which the time limit truncates an episode.
    pub max_episode_steps: u32,
}

impl EnvSpec {
    pub fn obs_dim(&self) -> usize {
        self.observation_space.dim()
    }
    pub fn act_dim(&self) -> usize {
        self.action_space.dim()
    }
}

/// What one step returns besides the observation.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepOutcome {
    pub reward: f64,
    /// A terminal state of the MDP: do not bootstrap.
    pub terminated: bool,
    /// Cut by a time limit: bootstrap from the next observation.
    pub truncated: bool,
}

impl StepOutcome {
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// A simulation with Gymnasium semantics.
pub trait Env: Send {
    fn spec(&self) -> &EnvSpec;

    /// Starts an episode. `Some(seed)` reseeds the environment's generator; `None` continues
    /// the current one (as in Gymnasium).
    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]);

    /// Applies `action` (length `act_dim`; values outside the action space are clipped) and
    /// writes the next observation.
    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> StepOutcome;

    /// The drawable state, for environments that can be rendered.
    fn scene(&self) -> Option<&dyn Scene> {
        None
    }
}

impl<E: Env + ?Sized> Env for Box<E> {
    fn spec(&self) -> &EnvSpec {
        (**self).spec()
    }
    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]) {
        (**self).reset(seed, obs)
    }
    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> StepOutcome {
        (**self).step(action, obs)
    }
    fn scene(&self) -> Option<&dyn Scene> {
        (**self).scene()
    }
}
