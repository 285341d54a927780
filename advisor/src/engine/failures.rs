//! The checks on the advisor's outputs and answers, and the failures a job gets from them.

use super::Answer;

impl Answer {
    pub(super) fn failed(code: tonic::Code, message: impl Into<String>) -> Self {
        Self::Failed {
            code,
            message: message.into(),
        }
    }

    /// The first state whose answer holds a non-finite value (samples all belong to state 0).
    fn non_finite_state(&self, d: usize) -> Option<usize> {
        match self {
            Self::Intersect { actions, .. } => non_finite_row(actions, d),
            Self::Sample { actions, .. } => non_finite_row(actions, d).map(|_| 0),
            Self::Act {
                actions,
                mean,
                log_std,
                ..
            } => [actions, mean, log_std]
                .into_iter()
                .filter_map(|v| non_finite_row(v, d))
                .min(),
            Self::Failed { .. } => None,
        }
    }
}

/// The row (of `d` values) of the first non-finite value.
pub(super) fn non_finite_row(values: &[f32], d: usize) -> Option<usize> {
    values.iter().position(|v| !v.is_finite()).map(|i| i / d)
}

/// The first state whose advisor Gaussian (`mean`, `log_std`, `d` per state) is not finite.
pub(super) fn non_finite_gaussian(mean: &[f32], log_std: &[f32], d: usize) -> Option<usize> {
    [mean, log_std]
        .into_iter()
        .filter_map(|v| non_finite_row(v, d))
        .min()
}

/// The failure of a job whose advisor Gaussian is not finite at `state`.
pub(super) fn non_finite_input(state: usize) -> Answer {
    Answer::failed(
        tonic::Code::InvalidArgument,
        format!(
            "the advisor's output for state {state} is not finite \
             (observation outside the range it was trained on?)"
        ),
    )
}

/// `answer`, or the failure naming its first state with a non-finite value.
pub(super) fn finite_or_failed(answer: Answer, d: usize) -> Answer {
    match answer.non_finite_state(d) {
        Some(state) => Answer::failed(
            tonic::Code::InvalidArgument,
            format!(
                "the action for state {state} is not finite (inputs outside the range \
                 the advisor was trained on?)"
            ),
        ),
        None => answer,
    }
}

/// The INTERNAL answer of jobs whose forward pass failed (`Some(reason)`) or panicked.
pub(super) fn advisor_failed(reason: Option<&str>) -> Answer {
    let message = match reason {
        Some(reason) => format!(
            "the advisor failed on this request: {}",
            crate::validate::brief(reason)
        ),
        None => "the advisor failed on this request (see the server log)".to_owned(),
    };
    Answer::failed(tonic::Code::Internal, message)
}
