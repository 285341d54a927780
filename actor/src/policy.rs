use rand::Rng;
use selftransfer_policy::distribution::{mode_squashed, sample_squashed};
use selftransfer_policy::intersection::{self, Outcome, Scratch, SquashedGaussian};
use selftransfer_policy::{AdvisorPolicy, GaussianPolicy};

/// Where an executed action came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ActionSource {
    /// Uniform in the action box (SAC's random start phase, or `--random`), or zero.
    Random,
    /// The learner's own policy.
    Learner,
    /// A sample of the frozen advisor (policy intersection or reuse).
    Advisor,
    /// The closed-form product of learner and advisor.
    Product,
}

impl From<intersection::Source> for ActionSource {
    fn from(s: intersection::Source) -> Self {
        match s {
            intersection::Source::Advisor => Self::Advisor,
            intersection::Source::Learner => Self::Learner,
            intersection::Source::Product => Self::Product,
        }
    }
}

/// How to act in one step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ActionChoice {
    Random,
    Zero,
    Stochastic,
    Deterministic,
    /// Shaped by the advisor with an intersection method.
    Advised(intersection::Params),
}

/// What `ActionSelector::select` did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Decision {
    pub source: ActionSource,
    /// Set for advised actions.
    pub outcome: Option<Outcome>,
}

/// Chooses actions, owning the scratch space so that acting never allocates.
pub struct ActionSelector {
    act_dim: usize,
    learner_params: Vec<f32>,
    advisor_params: Vec<f32>,
    scratch: Scratch,
}

impl ActionSelector {
    pub fn new(act_dim: usize) -> Self {
        Self {
            act_dim,
            learner_params: vec![0.0; 2 * act_dim],
            advisor_params: vec![0.0; 2 * act_dim],
            scratch: Scratch::default(),
        }
    }

    /// Fills `action` (squashed, in [-1, 1]) for `obs`.
    pub fn select<P: GaussianPolicy + ?Sized>(
        &mut self,
        choice: ActionChoice,
        learner: Option<&P>,
        advisor: Option<&AdvisorPolicy>,
        obs: &[f32],
        rng: &mut impl Rng,
        action: &mut [f32],
    ) -> Decision {
        let d = self.act_dim;
        let plain = |source| Decision {
            source,
            outcome: None,
        };
        match choice {
            ActionChoice::Random => {
                for a in action.iter_mut() {
                    *a = rng.random_range(-1.0..=1.0);
                }
                plain(ActionSource::Random)
            }
            ActionChoice::Zero => {
                action.fill(0.0);
                plain(ActionSource::Random)
            }
            ActionChoice::Stochastic | ActionChoice::Deterministic => {
                let (mean, log_std) = self.learner_params.split_at_mut(d);
                learner
                    .expect("a policy action needs an actor")
                    .gaussian_params(obs, mean, log_std);
                if choice == ActionChoice::Stochastic {
                    sample_squashed(mean, log_std, rng, action);
                } else {
                    mode_squashed(mean, action);
                }
                plain(ActionSource::Learner)
            }
            ActionChoice::Advised(params) => {
                let (lm, ls) = self.learner_params.split_at_mut(d);
                learner
                    .expect("advised actions need the learner")
                    .gaussian_params(obs, lm, ls);
                let (am, als) = self.advisor_params.split_at_mut(d);
                advisor
                    .expect("advised actions need an advisor")
                    .gaussian_params(obs, am, als);
                let outcome = intersection::intersect(
                    &params,
                    SquashedGaussian {
                        mean: lm,
                        log_std: ls,
                    },
                    SquashedGaussian {
                        mean: am,
                        log_std: als,
                    },
                    rng,
                    &mut self.scratch,
                    action,
                );
                Decision {
                    source: outcome.source.into(),
                    outcome: Some(outcome),
                }
            }
        }
    }
}
