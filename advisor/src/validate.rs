//! Checks of every request field, each failure a gRPC status whose message says what was wrong.

use selftransfer_policy::intersection::{self, Method};
use selftransfer_policy::{LOG_STD_MAX, LOG_STD_MIN};
use selftransfer_proto::v1::IntersectionMethod;
use tonic::Status;

/// Request limits of the service (reported by `Info`).
#[derive(Clone, Debug)]
pub struct Limits {
    /// N used when a request leaves `candidates` unset.
    pub default_candidates: u32,
    pub max_candidates: u32,
    pub max_states_per_request: u32,
    /// Most advisor candidates one request may ask for, states x candidates: caps a request's
    /// work (4,096 states at N = 65,536 take seconds and hold up the small queries batched
    /// with them). The default, 2^24, is 4,096 states at N = 4,096; `Info` reports it.
    pub max_candidates_per_request: u64,
    /// Largest message the server decodes or encodes (weights can be large).
    pub max_message_bytes: usize,
    /// The method used when a request says `UNSPECIFIED`.
    pub default_method: Method,
    pub default_psi: f64,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            default_candidates: intersection::DEFAULT_CANDIDATES as u32,
            max_candidates: 65_536,
            max_states_per_request: 4096,
            max_candidates_per_request: 1 << 24,
            max_message_bytes: selftransfer_service::MAX_MESSAGE_BYTES,
            default_method: Method::Sampled,
            default_psi: intersection::DEFAULT_PSI,
        }
    }
}

/// A flat batch of `width`-dimensional rows: not empty, whole rows, not too many, all finite.
/// Returns the number of rows.
pub fn batch(name: &str, values: &[f32], width: usize, max_rows: u32) -> Result<usize, Status> {
    if values.is_empty() {
        return Err(Status::invalid_argument(format!(
            "{name} is empty: send at least one state"
        )));
    }
    if !values.len().is_multiple_of(width) {
        return Err(Status::invalid_argument(format!(
            "{name} holds {} values, not a multiple of the dimension {width}",
            values.len()
        )));
    }
    let rows = values.len() / width;
    if rows > max_rows as usize {
        return Err(Status::out_of_range(format!(
            "{rows} states in one request; the limit is {max_rows}"
        )));
    }
    finite(name, values)?;
    Ok(rows)
}

/// Exactly `rows x width` finite values.
pub fn rows_of(name: &str, values: &[f32], rows: usize, width: usize) -> Result<(), Status> {
    if values.len() != rows * width {
        return Err(Status::invalid_argument(format!(
            "{name} holds {} values; {rows} states x dimension {width} need {}",
            values.len(),
            rows * width
        )));
    }
    finite(name, values)
}

pub fn finite(name: &str, values: &[f32]) -> Result<(), Status> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(Status::invalid_argument(format!(
            "{name}[{i}] is {}: values must be finite",
            values[i]
        ))),
        None => Ok(()),
    }
}

/// Log standard deviations inside the actor's clamp range, so that densities stay finite.
pub fn log_std(name: &str, values: &[f32]) -> Result<(), Status> {
    let (lo, hi) = (LOG_STD_MIN as f32, LOG_STD_MAX as f32);
    match values.iter().position(|v| !(lo..=hi).contains(v)) {
        Some(i) => Err(Status::out_of_range(format!(
            "{name}[{i}] = {} is outside [{lo}, {hi}]",
            values[i]
        ))),
        None => Ok(()),
    }
}

pub fn count(name: &str, value: Option<u32>, limits: &Limits) -> Result<usize, Status> {
    let n = value.unwrap_or(limits.default_candidates);
    if n == 0 || n > limits.max_candidates {
        return Err(Status::out_of_range(format!(
            "{name} must be in 1..={}, got {n}",
            limits.max_candidates
        )));
    }
    Ok(n as usize)
}

/// `states x candidates` within `max_candidates_per_request`.
pub fn work(states: usize, candidates: usize, limits: &Limits) -> Result<(), Status> {
    let total = (states as u64).saturating_mul(candidates as u64);
    let limit = limits.max_candidates_per_request;
    if total > limit {
        return Err(Status::out_of_range(format!(
            "{states} states x {candidates} candidates = {total} in one request; the limit \
             (max_candidates_per_request) is {limit}: split the request or ask for fewer candidates"
        )));
    }
    Ok(())
}

pub fn method(value: i32, limits: &Limits) -> Result<Method, Status> {
    if value == IntersectionMethod::Unspecified as i32 {
        return Ok(limits.default_method);
    }
    from_proto(value).ok_or_else(|| {
        Status::invalid_argument(format!(
            "unknown intersection method {value}; known: 1 SAMPLED, 2 GAUSSIAN_PRODUCT, 3 MIN, 4 PPR \
             (0 is the server's default)"
        ))
    })
}

pub fn psi(value: Option<f64>, limits: &Limits) -> Result<f64, Status> {
    let psi = value.unwrap_or(limits.default_psi);
    if !(0.0..=1.0).contains(&psi) {
        return Err(Status::out_of_range(format!(
            "psi must be a probability in [0, 1], got {psi}"
        )));
    }
    Ok(psi)
}

/// Longest error text put into a status message.
const BRIEF_CHARS: usize = 200;

/// What of an error's text goes into a status message: its first line, at most 200
/// characters (libtorch appends its C++ backtrace to its errors).
pub fn brief(text: &str) -> String {
    let line = text.lines().next().unwrap_or_default().trim_end();
    match line.char_indices().nth(BRIEF_CHARS) {
        Some((end, _)) => format!("{}...", &line[..end]),
        None => line.to_owned(),
    }
}

/// The method a proto value names (`None` for UNSPECIFIED or an unknown value).
pub fn from_proto(value: i32) -> Option<Method> {
    match IntersectionMethod::try_from(value).ok()? {
        IntersectionMethod::Unspecified => None,
        IntersectionMethod::Sampled => Some(Method::Sampled),
        IntersectionMethod::GaussianProduct => Some(Method::GaussianProduct),
        IntersectionMethod::Min => Some(Method::Min),
        IntersectionMethod::Ppr => Some(Method::Ppr),
    }
}

pub fn to_proto(method: Method) -> IntersectionMethod {
    match method {
        Method::Sampled => IntersectionMethod::Sampled,
        Method::GaussianProduct => IntersectionMethod::GaussianProduct,
        Method::Min => IntersectionMethod::Min,
        Method::Ppr => IntersectionMethod::Ppr,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tonic::Code;

    #[test]
    fn batches_are_checked_for_shape_size_and_finiteness() {
        assert_eq!(batch("obs", &[0.0; 6], 3, 4).unwrap(), 2);
        assert_eq!(
            batch("obs", &[], 3, 4).unwrap_err().code(),
            Code::InvalidArgument
        );
        let ragged = batch("obs", &[0.0; 7], 3, 4).unwrap_err();
        assert_eq!(ragged.code(), Code::InvalidArgument);
        assert!(
            ragged.message().contains("7 values"),
            "{}",
            ragged.message()
        );
        assert_eq!(
            batch("obs", &[0.0; 15], 3, 4).unwrap_err().code(),
            Code::OutOfRange
        );
        let nan = batch("obs", &[0.0, f32::NAN, 0.0], 3, 4).unwrap_err();
        assert_eq!(nan.code(), Code::InvalidArgument);
        assert!(nan.message().contains("obs[1] is NaN"), "{}", nan.message());
        assert!(batch("obs", &[f32::INFINITY, 0.0, 0.0], 3, 4).is_err());
    }

    #[test]
    fn counts_methods_and_psi_have_limits() {
        let limits = Limits::default();
        assert_eq!(count("candidates", None, &limits).unwrap(), 4096);
        assert_eq!(
            count("candidates", Some(0), &limits).unwrap_err().code(),
            Code::OutOfRange
        );
        assert_eq!(
            count("candidates", Some(65_537), &limits)
                .unwrap_err()
                .code(),
            Code::OutOfRange
        );
        assert_eq!(method(0, &limits).unwrap(), Method::Sampled);
        assert_eq!(method(4, &limits).unwrap(), Method::Ppr);
        assert_eq!(
            method(9, &limits).unwrap_err().code(),
            Code::InvalidArgument
        );
        assert_eq!(
            psi(Some(1.5), &limits).unwrap_err().code(),
            Code::OutOfRange
        );
        assert_eq!(
            psi(Some(f64::NAN), &limits).unwrap_err().code(),
            Code::OutOfRange
        );
        assert_eq!(log_std("s", &[-21.0]).unwrap_err().code(), Code::OutOfRange);
        assert!(log_std("s", &[-20.0, 2.0]).is_ok());
        assert_eq!(
            rows_of("mean", &[0.0; 5], 2, 3).unwrap_err().code(),
            Code::InvalidArgument
        );
    }

    #[test]
    fn work_per_request_is_capped() {
        let limits = Limits::default();
        assert!(work(4096, 4096, &limits).is_ok());
        assert!(work(1, 65_536, &limits).is_ok());
        assert!(work(4096, 0, &limits).is_ok());
        let err = work(4096, 65_536, &limits).unwrap_err();
        assert_eq!(err.code(), Code::OutOfRange);
        assert!(
            err.message().contains("max_candidates_per_request")
                && err.message().contains("16777216"),
            "{}",
            err.message()
        );
        assert!(work(usize::MAX, usize::MAX, &limits).is_err());
    }

    #[test]
    fn brief_keeps_one_short_line() {
        assert_eq!(
            brief("bad shape\nException raised from ...\nframe #0"),
            "bad shape"
        );
        assert_eq!(brief(""), "");
        let long = "é".repeat(300);
        let short = brief(&long);
        assert_eq!(short.chars().count(), BRIEF_CHARS + 3);
        assert!(short.ends_with("..."));
    }
}
