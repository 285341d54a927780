use rand::Rng;
use selftransfer_policy::GaussianActor;
use selftransfer_policy::distribution::{mode_squashed, sample_squashed};

/// Where an executed action came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ActionSource {
    /// Uniform in the action box (SAC's random start phase, or `--random`).
    Random,
    /// The learner's own policy.
    Learner,
    /// The frozen advisor (policy intersection or reuse).
    Advisor,
}

/// How to act in one step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ActionChoice {
    Random,
    Zero,
    Stochastic,
    Deterministic,
}

/// Fills `action` (squashed, in [-1, 1]) for `obs`. `scratch` holds `2 * act_dim` floats for
/// the Gaussian's parameters, so acting does not allocate.
pub fn choose_action(
    choice: ActionChoice,
    actor: Option<&GaussianActor>,
    obs: &[f32],
    rng: &mut impl Rng,
    scratch: &mut [f32],
    action: &mut [f32],
) -> ActionSource {
    let params = |scratch: &mut [f32]| {
        let actor = actor.expect("a policy action needs an actor");
        let (mean, log_std) = scratch.split_at_mut(action.len());
        actor.gaussian_params(obs, mean, log_std);
    };
    match choice {
        ActionChoice::Random => {
            for a in action.iter_mut() {
                *a = rng.random_range(-1.0..=1.0);
            }
            ActionSource::Random
        }
        ActionChoice::Zero => {
            action.fill(0.0);
            ActionSource::Random
        }
        ActionChoice::Stochastic => {
            params(scratch);
            let (mean, log_std) = scratch.split_at(action.len());
            sample_squashed(mean, log_std, rng, action);
            ActionSource::Learner
        }
        ActionChoice::Deterministic => {
            params(scratch);
            mode_squashed(&scratch[..action.len()], action);
            ActionSource::Learner
        }
    }
}
