//! The tanh-squashed diagonal Gaussian: `u ~ N(mean, exp(log_std)^2)`, `y = tanh(u)`.
//!
//! Densities are those of `y` in the unit box [-1, 1]^n, as in Stable-Baselines3; the constant
//! Jacobian of the affine map to the env's bounds is left out (it cancels in every ratio of
//! densities and SAC's entropy target is stated for the unit box).

use tch::Tensor;

/// `ln sqrt(2 pi)`, the Gaussian's log normaliser per dimension.
pub const LOG_SQRT_2PI: f64 = 0.918_938_533_204_672_7;

/// Squashed sample `y = tanh(mean + std * eps)` and the pre-tanh value `u`, from given noise
/// `eps ~ N(0, 1)` (the reparameterisation trick).
pub fn rsample(mean: &Tensor, log_std: &Tensor, eps: &Tensor) -> (Tensor, Tensor) {
    let u = mean + log_std.exp() * eps;
    (u.tanh(), u)
}

/// `log pi(y)` for `y = tanh(u)`, summed over the last dimension, computed from `u`.
///
/// `log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))` stays finite for any `u`, whereas
/// `log(1 - y^2)` is `-inf` once `y` rounds to +-1.
pub fn log_prob_from_pre_tanh(mean: &Tensor, log_std: &Tensor, u: &Tensor) -> Tensor {
    let z = (u - mean) * (-log_std).exp();
    let gaussian = -(z.square() * 0.5) - log_std - LOG_SQRT_2PI;
    let log_det = (std::f64::consts::LN_2 - u - (u * -2.0).softplus()) * 2.0;
    (gaussian - log_det).sum_dim_intlist(-1, false, tch::Kind::Float)
}

/// Bound of `|y|` used to invert the squashing; `atanh(1 - 1e-6)` is about 7.25.
pub const ATANH_CLAMP: f64 = 1.0 - 1e-6;

/// `log pi(y)` for a squashed action `y` in [-1, 1] (clamped slightly inside the box so that
/// `atanh` stays finite).
pub fn log_prob(mean: &Tensor, log_std: &Tensor, y: &Tensor) -> Tensor {
    let u = y.clamp(-ATANH_CLAMP, ATANH_CLAMP).atanh();
    log_prob_from_pre_tanh(mean, log_std, &u)
}

/// Draws a squashed action `y = tanh(mean + exp(log_std) * eps)` in plain Rust (for acting one
/// state at a time without a round trip through libtorch).
pub fn sample_squashed(mean: &[f32], log_std: &[f32], rng: &mut impl rand::Rng, out: &mut [f32]) {
    for ((y, m), ls) in out.iter_mut().zip(mean).zip(log_std) {
        let eps: f32 = rng.sample(rand_distr::StandardNormal);
        *y = (m + ls.exp() * eps).tanh();
    }
}

/// The deterministic action `tanh(mean)`.
pub fn mode_squashed(mean: &[f32], out: &mut [f32]) {
    for (y, m) in out.iter_mut().zip(mean) {
        *y = m.tanh();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    fn t(v: &[f32]) -> Tensor {
        Tensor::from_slice(v).view([1, -1])
    }

    #[test]
    fn log_prob_matches_change_of_variables_by_hand() {
        // One dimension, mean 0.3, std 0.5, u = 0.8:
        // N(u) log-density = -0.5 ((0.8-0.3)/0.5)^2 - ln 0.5 - ln sqrt(2 pi)
        // minus ln(1 - tanh(0.8)^2).
        let (mean, log_std, u) = (t(&[0.3]), t(&[0.5f32.ln()]), t(&[0.8]));
        let got = log_prob_from_pre_tanh(&mean, &log_std, &u).double_value(&[0]);
        let expected = -0.5 - 0.5f64.ln() - LOG_SQRT_2PI - (1.0 - 0.8f64.tanh().powi(2)).ln();
        assert!((got - expected).abs() < 1e-5, "{got} vs {expected}");
        let via_y = log_prob(&mean, &log_std, &u.tanh()).double_value(&[0]);
        assert!((via_y - expected).abs() < 1e-4);
    }

    #[test]
    fn log_prob_is_finite_for_saturated_actions() {
        let (mean, log_std) = (t(&[0.0, 0.0]), t(&[0.0, -3.0]));
        let u = t(&[30.0, -25.0]);
        assert!(
            log_prob_from_pre_tanh(&mean, &log_std, &u)
                .double_value(&[0])
                .is_finite()
        );
        let y = t(&[1.0, -1.0]);
        assert!(log_prob(&mean, &log_std, &y).double_value(&[0]).is_finite());
    }

    #[test]
    fn density_integrates_to_one_on_the_unit_interval() {
        let n = 200_001;
        let y =
            Tensor::linspace(-1.0 + 1e-7, 1.0 - 1e-7, n, (Kind::Double, Device::Cpu)).view([-1, 1]);
        let mean = Tensor::from_slice(&[0.4f64]).view([1, 1]);
        let log_std = Tensor::from_slice(&[0.7f64.ln()]).view([1, 1]);
        let u = y.atanh();
        let density = log_prob_from_pre_tanh(&mean, &log_std, &u).exp();
        let integral = density.sum(Kind::Double).double_value(&[]) * (2.0 / (n - 1) as f64);
        assert!((integral - 1.0).abs() < 1e-3, "integral {integral}");
    }
}
