//! The probe a new advisor passes before it is swapped in.

use std::panic::AssertUnwindSafe;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use selftransfer_policy::AdvisorPolicy;

use super::failures::non_finite_gaussian;

/// Observations a new advisor is tried on before it is swapped in: zeros, then fixed
/// standard-normal draws.
const PROBE_STATES: usize = 8;

/// Runs `advisor` on a zero observation and a few fixed standard-normal ones; refuses one
/// whose forward pass fails or panics, or whose Gaussian is not finite. Returns why.
pub fn probe(advisor: &AdvisorPolicy) -> Result<(), String> {
    let (obs_dim, d) = (advisor.obs_dim(), advisor.act_dim());
    let mut rng = ChaCha8Rng::seed_from_u64(0x5e1f_7a45);
    let mut obs = vec![0.0f32; obs_dim];
    while obs.len() < PROBE_STATES * obs_dim {
        // Box-Muller; 1 - u lies in (0, 1], so the logarithm is finite.
        let (u, v): (f64, f64) = (rng.random(), rng.random());
        let r = (-2.0 * (1.0 - u).ln()).sqrt();
        obs.push((r * (std::f64::consts::TAU * v).cos()) as f32);
    }
    let (mut mean, mut log_std) = (
        vec![0.0f32; PROBE_STATES * d],
        vec![0.0f32; PROBE_STATES * d],
    );
    let ran = std::panic::catch_unwind(AssertUnwindSafe(|| {
        advisor.try_gaussian_params(&obs, &mut mean, &mut log_std)
    }));
    match ran {
        Err(_) => return Err("the advisor panicked on a probe observation".into()),
        Ok(Err(e)) => {
            return Err(format!(
                "the advisor fails on a probe observation: {}",
                crate::validate::brief(&e)
            ));
        }
        Ok(Ok(())) => {}
    }
    match non_finite_gaussian(&mean, &log_std, d) {
        Some(0) => Err("the advisor's output for a zero observation is not finite".into()),
        Some(_) => {
            Err("the advisor's output for a standard-normal observation is not finite".into())
        }
        None => Ok(()),
    }
}
