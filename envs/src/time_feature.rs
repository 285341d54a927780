use crate::{BoxSpace, Env, EnvSpec, Scene, StepOutcome};

/// Appends the remaining share of the time limit, `1 - t / T`, to every observation
/// (sb3-contrib's `TimeFeatureWrapper`, which rl-baselines3-zoo puts on every PyBullet task).
///
/// Without it a time-limited task is not Markov: the same state is worth less near the end of
/// the episode, and the critic cannot tell. The feature is 1 at reset and 0 at the last step.
/// Put it outside `TimeLimit` so that `t` counts the same steps the limit counts.
pub struct TimeFeature<E> {
    inner: E,
    spec: EnvSpec,
    elapsed: u32,
}

impl<E: Env> TimeFeature<E> {
    /// `name` is the registry name of the wrapped environment (`hopper+time`).
    pub fn new(inner: E, name: &'static str) -> Self {
        let base = inner.spec();
        let mut low = base.observation_space.low.clone();
        let mut high = base.observation_space.high.clone();
        low.push(0.0);
        high.push(1.0);
        let spec = EnvSpec {
            name,
            observation_space: BoxSpace::new(low, high),
            action_space: base.action_space.clone(),
            max_episode_steps: base.max_episode_steps,
        };
        Self {
            inner,
            spec,
            elapsed: 0,
        }
    }

    fn write_feature(&self, obs: &mut [f32]) {
        let limit = self.spec.max_episode_steps.max(1) as f32;
        obs[self.spec.obs_dim() - 1] = (1.0 - self.elapsed as f32 / limit).max(0.0);
    }
}

impl<E: Env> Env for TimeFeature<E> {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]) {
        let inner_dim = self.spec.obs_dim() - 1;
        self.elapsed = 0;
        self.inner.reset(seed, &mut obs[..inner_dim]);
        self.write_feature(obs);
    }
    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> StepOutcome {
        let inner_dim = self.spec.obs_dim() - 1;
        let outcome = self.inner.step(action, &mut obs[..inner_dim]);
        self.elapsed += 1;
        self.write_feature(obs);
        outcome
    }
    fn scene(&self) -> Option<&dyn Scene> {
        self.inner.scene()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Pendulum, TimeLimit};

    #[test]
    fn the_feature_falls_from_one_to_zero_over_the_time_limit() {
        let mut env = TimeFeature::new(TimeLimit::new(Pendulum::new()), "pendulum+time");
        let limit = env.spec().max_episode_steps;
        assert_eq!(env.spec().obs_dim(), 4);
        let mut obs = vec![f32::NAN; 4];
        env.reset(Some(3), &mut obs);
        assert_eq!(obs[3], 1.0);
        assert!(obs[..3].iter().all(|v| v.is_finite()));
        let mut last = StepOutcome::default();
        for t in 1..=limit {
            last = env.step(&[0.5], &mut obs);
            let expected = 1.0 - t as f32 / limit as f32;
            assert!((obs[3] - expected).abs() < 1e-6, "step {t}: {}", obs[3]);
        }
        assert!(last.truncated);
        assert_eq!(obs[3], 0.0);
        env.reset(None, &mut obs);
        assert_eq!(obs[3], 1.0, "reset restarts the clock");
    }

    #[test]
    fn the_wrapped_observation_is_unchanged() {
        let mut plain = TimeLimit::new(Pendulum::new());
        let mut timed = TimeFeature::new(TimeLimit::new(Pendulum::new()), "pendulum+time");
        let (mut a, mut b) = (vec![0.0; 3], vec![0.0; 4]);
        plain.reset(Some(9), &mut a);
        timed.reset(Some(9), &mut b);
        for step in 0..50 {
            let action = [((step as f32) * 0.37).sin() * 2.0];
            let ra = plain.step(&action, &mut a);
            let rb = timed.step(&action, &mut b);
            assert_eq!(ra, rb);
            assert_eq!(a[..], b[..3]);
        }
    }
}
