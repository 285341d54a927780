use crate::{Env, EnvSpec, Scene, StepOutcome};

/// Truncates episodes after `spec().max_episode_steps` steps (Gymnasium's `TimeLimit`).
pub struct TimeLimit<E> {
    inner: E,
    elapsed: u32,
}

impl<E: Env> TimeLimit<E> {
    pub fn new(inner: E) -> Self {
        Self { inner, elapsed: 0 }
    }
    pub fn inner(&self) -> &E {
        &self.inner
    }
}

impl<E: Env> Env for TimeLimit<E> {
    fn spec(&self) -> &EnvSpec {
        self.inner.spec()
    }
    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]) {
        self.elapsed = 0;
        self.inner.reset(seed, obs);
    }
    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> StepOutcome {
        let mut outcome = self.inner.step(action, obs);
        self.elapsed += 1;
        if self.elapsed >= self.inner.spec().max_episode_steps {
            outcome.truncated = true;
        }
        outcome
    }
    fn scene(&self) -> Option<&dyn Scene> {
        self.inner.scene()
    }
}
