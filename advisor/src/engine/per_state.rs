//! One job's answer from the advisor's Gaussians for its states: each state intersected, sampled
//! or acted on with its own random stream.

use std::cell::RefCell;

use rayon::prelude::*;
use selftransfer_policy::distribution::{mode_squashed, sample_squashed};
use selftransfer_policy::intersection::{self, Scratch, SquashedGaussian, state_rng};

use super::{Answer, Job, Query};

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
}

/// Intersects states `first..first + actions.len() / d` of one job: `learner` and `advisor`
/// hold the Gaussians of exactly those states; state `first + i` draws from its own stream
/// `state_rng(seed, first + i)`, so a job answered in pieces answers as it would whole.
#[allow(clippy::too_many_arguments)]
pub(super) fn intersect_states(
    params: &intersection::Params,
    learner: (&[f32], &[f32]),
    advisor: (&[f32], &[f32]),
    d: usize,
    seed: u64,
    first: usize,
    actions: &mut [f32],
    parallel: bool,
) -> Vec<intersection::Outcome> {
    let one = |(i, out): (usize, &mut [f32])| {
        let s = i * d..(i + 1) * d;
        let learner = SquashedGaussian {
            mean: &learner.0[s.clone()],
            log_std: &learner.1[s.clone()],
        };
        let advisor = SquashedGaussian {
            mean: &advisor.0[s.clone()],
            log_std: &advisor.1[s],
        };
        let mut rng = state_rng(seed, first + i);
        SCRATCH.with_borrow_mut(|scratch| {
            intersection::intersect(params, learner, advisor, &mut rng, scratch, out)
        })
    };
    if parallel {
        actions.par_chunks_mut(d).enumerate().map(one).collect()
    } else {
        actions.chunks_mut(d).enumerate().map(one).collect()
    }
}

pub(super) fn intersect_answer(
    actions: Vec<f32>,
    outcomes: &[intersection::Outcome],
    version: u64,
) -> Answer {
    Answer::Intersect {
        actions,
        sources: outcomes.iter().map(|o| o.source).collect(),
        accepted_index: outcomes
            .iter()
            .map(|o| o.accepted_index.map_or(-1, |i| i as i32))
            .collect(),
        examined: outcomes.iter().map(|o| o.examined).collect(),
        accepted_argmax: outcomes.iter().map(|o| o.accepted_argmax).collect(),
        version,
    }
}

pub(super) fn answer_job(
    job: &Job,
    advisor: (&[f32], &[f32]),
    d: usize,
    seed: u64,
    version: u64,
    parallel: bool,
) -> Answer {
    let (advisor_mean, advisor_log_std) = advisor;
    let states = advisor_mean.len() / d;
    match &job.query {
        Query::Intersect {
            learner_mean,
            learner_log_std,
            params,
        } => {
            let mut actions = vec![0.0; states * d];
            let outcomes = intersect_states(
                params,
                (learner_mean, learner_log_std),
                advisor,
                d,
                seed,
                0,
                &mut actions,
                parallel,
            );
            intersect_answer(actions, &outcomes, version)
        }
        Query::Sample { count } => {
            let mut actions = vec![0.0; count * d];
            let mut rng = state_rng(seed, 0);
            for out in actions.chunks_exact_mut(d) {
                sample_squashed(advisor_mean, advisor_log_std, &mut rng, out);
            }
            Answer::Sample { actions, version }
        }
        Query::Act { deterministic } => {
            let mut actions = vec![0.0; states * d];
            for (i, out) in actions.chunks_exact_mut(d).enumerate() {
                let s = i * d..(i + 1) * d;
                if *deterministic {
                    mode_squashed(&advisor_mean[s], out);
                } else {
                    let mut rng = state_rng(seed, i);
                    sample_squashed(&advisor_mean[s.clone()], &advisor_log_std[s], &mut rng, out);
                }
            }
            Answer::Act {
                actions,
                mean: advisor_mean.to_vec(),
                log_std: advisor_log_std.to_vec(),
                version,
            }
        }
    }
}
