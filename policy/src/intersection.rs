//! Continuous Policy Intersection and the other ways of letting a frozen advisor shape the
//! learner's actions, as plain functions over the two policies' pre-tanh diagonal Gaussians
//! for one state. Actions are squashed, in [-1, 1]^n. See docs/ALGORITHMS.md.
//!
//! The hot loops use caller-owned scratch space and never allocate.

use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

/// A pre-tanh diagonal Gaussian for one state: `u ~ N(mean, exp(log_std)^2)`, `a = tanh(u)`.
#[derive(Clone, Copy, Debug)]
pub struct SquashedGaussian<'a> {
    pub mean: &'a [f32],
    pub log_std: &'a [f32],
}

/// Who decided an executed action.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Source {
    /// A candidate sampled from the advisor was executed.
    Advisor,
    /// The learner sampled its own action (no candidate accepted, or PPR chose the learner).
    Learner,
    /// Drawn from the closed-form product of the two Gaussians.
    Product,
}

/// How an action was chosen.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Outcome {
    pub source: Source,
    /// Index of the accepted advisor candidate, if one was accepted.
    pub accepted_index: Option<u32>,
    /// Candidates examined by the acceptance scan (0 for methods without candidates).
    pub examined: u32,
}

/// The intersection methods.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// The paper's Algorithm 1: advisor candidates accepted by the learner's possibility.
    Sampled,
    /// Closed-form product of the two pre-tanh Gaussians (the authors' SB3 fork).
    GaussianProduct,
    /// Fuzzy-set minimum of the two possibility distributions.
    Min,
    /// Probabilistic Policy Reuse: the advisor's sample with probability psi.
    Ppr,
}

impl std::str::FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "sampled" | "pi" => Ok(Self::Sampled),
            "gaussian-product" | "gauss" => Ok(Self::GaussianProduct),
            "min" => Ok(Self::Min),
            "ppr" => Ok(Self::Ppr),
            _ => Err(format!(
                "unknown intersection method {s:?}: expected sampled, gaussian-product, min or ppr"
            )),
        }
    }
}

impl Method {
    pub fn name(self) -> &'static str {
        match self {
            Self::Sampled => "sampled",
            Self::GaussianProduct => "gaussian-product",
            Self::Min => "min",
            Self::Ppr => "ppr",
        }
    }
    pub const ALL: [Method; 4] = [Self::Sampled, Self::GaussianProduct, Self::Min, Self::Ppr];
}

/// Parameters of a query beside the two distributions.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Params {
    pub method: Method,
    /// N, the number of advisor candidates (`sampled`, `min`).
    pub candidates: usize,
    /// psi, the probability of reusing the advisor (`ppr`).
    pub psi: f64,
}

impl Default for Params {
    fn default() -> Self {
        Self {
            method: Method::Sampled,
            candidates: 4096,
            psi: 0.1,
        }
    }
}

/// Reusable buffers for `candidates x act_dim` advisor samples and their scores.
#[derive(Default)]
pub struct Scratch {
    candidates: Vec<f32>,
    score: Vec<f32>,
    /// Per-dimension constants of the current query.
    std_a: Vec<f32>,
    inv_std_l: Vec<f32>,
    inv_std_a: Vec<f32>,
}

impl Scratch {
    fn prepare(&mut self, learner: SquashedGaussian, advisor: SquashedGaussian) {
        self.std_a.clear();
        self.std_a.extend(advisor.log_std.iter().map(|ls| ls.exp()));
        self.inv_std_l.clear();
        self.inv_std_l
            .extend(learner.log_std.iter().map(|ls| (-ls).exp()));
        self.inv_std_a.clear();
        self.inv_std_a
            .extend(advisor.log_std.iter().map(|ls| (-ls).exp()));
    }
}

/// `log cosh(u)`, stable for any `u`: `|u| + log1p(exp(-2|u|)) - ln 2`.
#[inline]
fn log_cosh(u: f32) -> f32 {
    let a = u.abs();
    a + (-2.0 * a).exp().ln_1p() - std::f32::consts::LN_2
}

/// `log pi(tanh(u))` up to a constant that is the same for every `u` (the Gaussian's
/// normaliser): `sum_d -0.5 ((u_d - mean_d) / std_d)^2 + 2 log cosh(u_d)`, the second term being
/// the tanh Jacobian `-log(1 - tanh(u)^2)`.
#[inline]
fn log_density_unnormalised(mean: &[f32], inv_std: &[f32], u: &[f32]) -> f32 {
    let mut acc = 0.0;
    for ((&ud, &m), &is) in u.iter().zip(mean).zip(inv_std) {
        let z = (ud - m) * is;
        acc += -0.5 * z * z + 2.0 * log_cosh(ud);
    }
    acc
}

/// Draws `n` pre-tanh samples of `g` (whose standard deviations are `std`) into `out`
/// (row-major `n x act_dim`). The noise comes from a small fast generator seeded by one draw
/// of the caller's, so queries stay reproducible from the caller's seed.
fn sample_pre_tanh(
    g: SquashedGaussian,
    std: &[f32],
    n: usize,
    rng: &mut impl Rng,
    out: &mut Vec<f32>,
) {
    let d = g.mean.len();
    let mut fast = rand::rngs::SmallRng::seed_from_u64(rng.random());
    out.clear();
    out.resize(n * d, 0.0);
    for row in out.chunks_exact_mut(d) {
        for ((x, &m), &s) in row.iter_mut().zip(g.mean).zip(std) {
            let eps: f32 = fast.sample(StandardNormal);
            *x = m + s * eps;
        }
    }
}

fn squash_into(u: &[f32], out: &mut [f32]) {
    for (y, &x) in out.iter_mut().zip(u) {
        *y = x.tanh();
    }
}

/// The learner's own sample, the last word of every method.
fn learner_sample(learner: SquashedGaussian, rng: &mut impl Rng, out: &mut [f32]) {
    crate::distribution::sample_squashed(learner.mean, learner.log_std, rng, out);
}

/// Dispatches to the method in `params`.
pub fn intersect(
    params: &Params,
    learner: SquashedGaussian,
    advisor: SquashedGaussian,
    rng: &mut impl Rng,
    scratch: &mut Scratch,
    out: &mut [f32],
) -> Outcome {
    match params.method {
        Method::Sampled => sampled(learner, advisor, params.candidates, rng, scratch, out),
        Method::GaussianProduct => gaussian_product(learner, advisor, rng, out),
        Method::Min => min(learner, advisor, params.candidates, rng, scratch, out),
        Method::Ppr => ppr(learner, advisor, params.psi, rng, out),
    }
}

/// Algorithm 1 of the paper. Draw `n` candidates `a_i ~ pi_A(.|s)`; score each by the learner,
/// `p_i = pi_L(a_i|s) / max_j pi_L(a_j|s)` (in log space); scan in order and execute the first
/// `a_i` with `p_i > u_i`, `u_i ~ U(0, 1)` drawn per candidate; if none is accepted, the learner
/// samples its own action. (Accepting `a_i ~ pi_A` with probability proportional to `pi_L(a_i)`
/// is rejection sampling from the normalised product `pi_A pi_L`.)
pub fn sampled(
    learner: SquashedGaussian,
    advisor: SquashedGaussian,
    n: usize,
    rng: &mut impl Rng,
    scratch: &mut Scratch,
    out: &mut [f32],
) -> Outcome {
    let d = learner.mean.len();
    scratch.prepare(learner, advisor);
    sample_pre_tanh(advisor, &scratch.std_a, n, rng, &mut scratch.candidates);
    scratch.score.clear();
    let mut best = f32::NEG_INFINITY;
    for u in scratch.candidates.chunks_exact(d) {
        let l = log_density_unnormalised(learner.mean, &scratch.inv_std_l, u);
        best = best.max(l);
        scratch.score.push(l);
    }
    for l in &mut scratch.score {
        *l -= best; // log p_i
    }
    scan(learner, &scratch.candidates, &scratch.score, rng, out)
}

/// Scans the candidates in order, drawing `u_i ~ U(0, 1)` for each, and executes the first with
/// `exp(log_accept[i]) > u_i`; if none is accepted, the learner samples (it has the last word).
fn scan(
    learner: SquashedGaussian,
    candidates: &[f32],
    log_accept: &[f32],
    rng: &mut impl Rng,
    out: &mut [f32],
) -> Outcome {
    let d = learner.mean.len();
    for (i, &la) in log_accept.iter().enumerate() {
        if la.exp() > rng.random::<f32>() {
            squash_into(&candidates[i * d..(i + 1) * d], out);
            return Outcome {
                source: Source::Advisor,
                accepted_index: Some(i as u32),
                examined: i as u32 + 1,
            };
        }
    }
    learner_sample(learner, rng, out);
    Outcome {
        source: Source::Learner,
        accepted_index: None,
        examined: log_accept.len() as u32,
    }
}

/// The fuzzy-set intersection: the normalised `min(pi~_L, pi~_A)` of the two possibility
/// distributions `pi~(a) = pi(a) / sup pi`, the suprema estimated over the `n` advisor candidates
/// as in Algorithm 1. Sampled exactly by rejection from the advisor: a candidate `a_i ~ pi_A` is
/// accepted with probability `min(pi~_L(a_i), pi~_A(a_i)) / pi~_A(a_i) = min(1, pi~_L / pi~_A)`.
/// If none is accepted, the learner samples.
pub fn min(
    learner: SquashedGaussian,
    advisor: SquashedGaussian,
    n: usize,
    rng: &mut impl Rng,
    scratch: &mut Scratch,
    out: &mut [f32],
) -> Outcome {
    let d = learner.mean.len();
    scratch.prepare(learner, advisor);
    sample_pre_tanh(advisor, &scratch.std_a, n, rng, &mut scratch.candidates);
    scratch.score.clear();
    let (mut best_l, mut best_a) = (f32::NEG_INFINITY, f32::NEG_INFINITY);
    for u in scratch.candidates.chunks_exact(d) {
        // The tanh Jacobian is common to both densities and cancels in their ratio, but each
        // possibility is normalised by its own maximum, so both keep it.
        let l = log_density_unnormalised(learner.mean, &scratch.inv_std_l, u);
        let a = log_density_unnormalised(advisor.mean, &scratch.inv_std_a, u);
        best_l = best_l.max(l);
        best_a = best_a.max(a);
        scratch.score.push(l);
        scratch.score.push(a);
    }
    // log min(1, pi~_L / pi~_A), compacted into the first n entries.
    for i in 0..n {
        let (l, a) = (
            scratch.score[2 * i] - best_l,
            scratch.score[2 * i + 1] - best_a,
        );
        scratch.score[i] = (l - a).min(0.0);
    }
    scratch.score.truncate(n);
    scan(learner, &scratch.candidates, &scratch.score, rng, out)
}

/// The product of the two pre-tanh Gaussians, per dimension:
/// `1/s^2 = 1/s_L^2 + 1/s_A^2`, `m = s^2 (m_L/s_L^2 + m_A/s_A^2)`; one sample, squashed.
pub fn gaussian_product(
    learner: SquashedGaussian,
    advisor: SquashedGaussian,
    rng: &mut impl Rng,
    out: &mut [f32],
) -> Outcome {
    for (k, y) in out.iter_mut().enumerate() {
        let (prec_l, prec_a) = (
            (-2.0 * learner.log_std[k]).exp(),
            (-2.0 * advisor.log_std[k]).exp(),
        );
        let var = 1.0 / (prec_l + prec_a);
        let mean = var * (learner.mean[k] * prec_l + advisor.mean[k] * prec_a);
        let eps: f32 = rng.sample(StandardNormal);
        *y = (mean + var.sqrt() * eps).tanh();
    }
    Outcome {
        source: Source::Product,
        accepted_index: None,
        examined: 0,
    }
}

/// Probabilistic Policy Reuse (Eq. 1 of the paper): with probability psi the advisor's sampled
/// action, else the learner's.
pub fn ppr(
    learner: SquashedGaussian,
    advisor: SquashedGaussian,
    psi: f64,
    rng: &mut impl Rng,
    out: &mut [f32],
) -> Outcome {
    if rng.random_bool(psi.clamp(0.0, 1.0)) {
        crate::distribution::sample_squashed(advisor.mean, advisor.log_std, rng, out);
        Outcome {
            source: Source::Advisor,
            accepted_index: None,
            examined: 0,
        }
    } else {
        learner_sample(learner, rng, out);
        Outcome {
            source: Source::Learner,
            accepted_index: None,
            examined: 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn g<'a>(mean: &'a [f32], log_std: &'a [f32]) -> SquashedGaussian<'a> {
        SquashedGaussian { mean, log_std }
    }

    fn mean_std(xs: &[f32]) -> (f64, f64) {
        let n = xs.len() as f64;
        let m = xs.iter().map(|&x| f64::from(x)).sum::<f64>() / n;
        let v = xs.iter().map(|&x| (f64::from(x) - m).powi(2)).sum::<f64>() / n;
        (m, v.sqrt())
    }

    /// Pre-tanh values of executed actions (atanh of the squashed action).
    fn run(
        method: Method,
        l: SquashedGaussian,
        a: SquashedGaussian,
        n: usize,
        draws: usize,
    ) -> (Vec<f32>, Vec<Outcome>) {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut scratch = Scratch::default();
        let params = Params {
            method,
            candidates: n,
            psi: 0.3,
        };
        let mut out = vec![0.0; l.mean.len()];
        let mut us = Vec::new();
        let mut outcomes = Vec::new();
        for _ in 0..draws {
            outcomes.push(intersect(&params, l, a, &mut rng, &mut scratch, &mut out));
            us.push(out[0].atanh());
        }
        (us, outcomes)
    }

    #[test]
    fn sampled_approximates_the_product_distribution() {
        // In pre-tanh space the accepted candidates follow pi_A(u) * pi_L(tanh u) |J| ... the
        // Jacobian cancels against the advisor's own, so for narrow Gaussians near 0 (tanh ~
        // identity) the product of N(0.2, 0.1^2) and N(-0.1, 0.1^2) is N(0.05, 0.0707^2).
        let (l_mean, l_ls, a_mean, a_ls) = ([0.2f32], [0.1f32.ln()], [-0.1f32], [0.1f32.ln()]);
        let (us, outcomes) = run(
            Method::Sampled,
            g(&l_mean, &l_ls),
            g(&a_mean, &a_ls),
            4096,
            4000,
        );
        let advisor: Vec<f32> = us
            .iter()
            .zip(&outcomes)
            .filter(|(_, o)| o.source == Source::Advisor)
            .map(|(u, _)| *u)
            .collect();
        assert!(
            advisor.len() > 3900,
            "almost every query accepts a candidate"
        );
        let (m, s) = mean_std(&advisor);
        // Standard error of the mean ~ 0.07 / sqrt(4000) ~ 0.0011; allow 5 sigma.
        assert!((m - 0.05).abs() < 0.006, "mean {m}");
        assert!((s - 0.0707).abs() < 0.006, "std {s}");
    }

    #[test]
    fn sampled_accept_index_is_geometric_with_rate_mean_possibility() {
        // Identical policies: the scan stops at the first accepted candidate, so examined is
        // index + 1, and the mean acceptance rate E[p] is far from 0, so the scan is short.
        let (mean, ls) = ([0.0f32, 0.3], [(-1.0f32), -1.0]);
        let (_, outcomes) = run(Method::Sampled, g(&mean, &ls), g(&mean, &ls), 512, 2000);
        for o in &outcomes {
            assert_eq!(o.source, Source::Advisor);
            assert_eq!(o.examined, o.accepted_index.unwrap() + 1);
        }
        let mean_examined = outcomes.iter().map(|o| f64::from(o.examined)).sum::<f64>() / 2000.0;
        // In d = 2 with N = 512 the best candidate sits about 2.5 sd from the mean of the
        // log-density, so E[p] is roughly 0.1 to 0.3: a handful of candidates per query.
        assert!((1.0..12.0).contains(&mean_examined), "{mean_examined}");
    }

    #[test]
    fn disjoint_policies_fall_back_to_the_learner() {
        // Advisor at u = +3, learner at u = -3, both narrow. Normalising by the max makes the
        // best candidate's possibility 1, so with N = 1 the sole candidate is always accepted
        // however far apart the policies are (a property of Algorithm 1 worth knowing).
        let (l, ls, a, als) = ([-3.0f32], [(-3.0f32)], [3.0f32], [(-3.0f32)]);
        let (_, outcomes) = run(Method::Sampled, g(&l, &ls), g(&a, &als), 1, 200);
        assert!(
            outcomes
                .iter()
                .all(|o| o.source == Source::Advisor && o.accepted_index == Some(0))
        );
        // With zero candidates the learner has the last word.
        let (us, outcomes) = run(Method::Sampled, g(&l, &ls), g(&a, &als), 0, 200);
        assert!(
            outcomes
                .iter()
                .all(|o| o.source == Source::Learner && o.accepted_index.is_none())
        );
        let (m, _) = mean_std(&us);
        assert!((m + 3.0).abs() < 0.05, "learner's own samples: {m}");
    }

    #[test]
    fn gaussian_product_has_the_closed_form_moments() {
        // N(0.3, 0.2^2) x N(-0.3, 0.1^2): precisions 25 and 100, var 1/125, mean (7.5 - 30)/125.
        let (l, ls, a, als) = ([0.3f32], [0.2f32.ln()], [-0.3f32], [0.1f32.ln()]);
        let (us, outcomes) = run(Method::GaussianProduct, g(&l, &ls), g(&a, &als), 0, 20_000);
        assert!(outcomes.iter().all(|o| o.source == Source::Product));
        let (m, s) = mean_std(&us);
        assert!((m - (-0.18)).abs() < 0.003, "{m}");
        assert!((s - (1.0f64 / 125.0).sqrt()).abs() < 0.003, "{s}");
    }

    #[test]
    fn ppr_reuses_the_advisor_with_probability_psi() {
        let (l, ls, a, als) = ([-1.0f32], [(-4.0f32)], [1.0f32], [(-4.0f32)]);
        let (us, outcomes) = run(Method::Ppr, g(&l, &ls), g(&a, &als), 0, 20_000);
        let advisor = outcomes
            .iter()
            .filter(|o| o.source == Source::Advisor)
            .count();
        // Binomial(20000, 0.3): sd ~ 65; allow 5 sd.
        assert!((advisor as i64 - 6000).abs() < 325, "{advisor}");
        for (u, o) in us.iter().zip(&outcomes) {
            let expected = if o.source == Source::Advisor {
                1.0
            } else {
                -1.0
            };
            assert!((u - expected).abs() < 0.2);
        }
    }

    #[test]
    fn min_lies_between_the_two_policies_and_accepts_where_both_agree() {
        let (l, ls, a, als) = ([0.4f32], [0.2f32.ln()], [-0.4f32], [0.2f32.ln()]);
        let (us, outcomes) = run(Method::Min, g(&l, &ls), g(&a, &als), 4096, 4000);
        let acc: Vec<f32> = us
            .iter()
            .zip(&outcomes)
            .filter(|(_, o)| o.source == Source::Advisor)
            .map(|(u, _)| *u)
            .collect();
        assert!(acc.len() > 3900);
        let (m, _) = mean_std(&acc);
        // Equal widths, symmetric means: the min of the two bumps is symmetric about 0.
        assert!(m.abs() < 0.02, "{m}");
        // Identical policies: min(p, p) = p, so every first candidate is accepted (rate 1).
        let (_, outcomes) = run(Method::Min, g(&l, &ls), g(&l, &ls), 64, 500);
        assert!(outcomes.iter().all(|o| o.accepted_index == Some(0)));
    }

    #[test]
    fn methods_parse_by_name() {
        for m in Method::ALL {
            assert_eq!(m.name().parse::<Method>().unwrap(), m);
        }
        assert!("nope".parse::<Method>().is_err());
    }

    /// CDF of the pre-tanh density proportional to `N(u; ma, sa) N(u; ml, sl) cosh(u)^2`, the
    /// law of Algorithm 1's executed actions (advisor proposal times learner acceptance, whose
    /// density in `a = tanh u` carries the Jacobian `1 / (1 - tanh^2 u) = cosh^2 u`), by
    /// trapezoidal integration on a fine grid.
    fn product_cdf(ma: f64, sa: f64, ml: f64, sl: f64) -> impl Fn(f64) -> f64 {
        let (lo, hi, n) = (-8.0, 8.0, 160_000);
        let h = (hi - lo) / n as f64;
        let dens = |u: f64| {
            (-0.5 * ((u - ma) / sa).powi(2) - 0.5 * ((u - ml) / sl).powi(2)).exp()
                * u.cosh().powi(2)
        };
        let mut cdf = vec![0.0; n + 1];
        for i in 1..=n {
            let (a, b) = (lo + (i - 1) as f64 * h, lo + i as f64 * h);
            cdf[i] = cdf[i - 1] + 0.5 * h * (dens(a) + dens(b));
        }
        let total = cdf[n];
        move |u: f64| {
            let i = (((u - lo) / h).floor().max(0.0) as usize).min(n);
            cdf[i] / total
        }
    }

    /// Kolmogorov-Smirnov statistic of `samples` against `cdf`.
    fn ks(mut samples: Vec<f64>, cdf: impl Fn(f64) -> f64) -> f64 {
        samples.sort_by(f64::total_cmp);
        let n = samples.len() as f64;
        samples
            .iter()
            .enumerate()
            .map(|(i, &x)| {
                let f = cdf(x);
                (f - i as f64 / n).abs().max(((i + 1) as f64 / n - f).abs())
            })
            .fold(0.0, f64::max)
    }

    #[test]
    fn sampled_follows_the_product_density_ks_1d_and_3d() {
        // Wide, partly overlapping policies where tanh is far from linear (so the Jacobian
        // matters), N = 4096 as in the paper. KS critical value at alpha = 0.001 for n = 3000
        // samples is 1.95 / sqrt(3000) = 0.036.
        let cases: [(&[f32], &[f32], &[f32], &[f32]); 2] = [
            (&[0.5], &[0.6], &[-0.2], &[0.8]),
            (
                &[0.5, -1.0, 0.0],
                &[0.6, 0.3, 1.0],
                &[-0.2, -0.5, 0.8],
                &[0.8, 0.5, 0.7],
            ),
        ];
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for (lm, ls, am, as_) in cases {
            let d = lm.len();
            let ls: Vec<f32> = ls.iter().map(|s| s.ln()).collect();
            let als: Vec<f32> = as_.iter().map(|s| s.ln()).collect();
            let (l, a) = (g(lm, &ls), g(am, &als));
            let mut scratch = Scratch::default();
            let mut out = vec![0.0; d];
            let n = 3000;
            let mut per_dim = vec![Vec::with_capacity(n); d];
            for _ in 0..n {
                let o = sampled(l, a, 4096, &mut rng, &mut scratch, &mut out);
                assert_eq!(o.source, Source::Advisor);
                for k in 0..d {
                    // Recover u from the executed action (clamped like the density code).
                    per_dim[k].push(f64::from(out[k].clamp(-0.999_999, 0.999_999)).atanh());
                }
            }
            // Both policies are diagonal, so the product factorises: each marginal is the
            // 1-D product of that dimension's Gaussians.
            for k in 0..d {
                let cdf = product_cdf(
                    am[k].into(),
                    as_[k].into(),
                    lm[k].into(),
                    f64::from(ls[k]).exp(),
                );
                let stat = ks(per_dim[k].clone(), cdf);
                assert!(stat < 0.036, "d = {d}, dim {k}: KS {stat}");
            }
            // And the law is not simply the advisor's: its KS distance is large.
            let advisor_cdf = product_cdf(am[0].into(), as_[0].into(), 0.0, 1e6);
            assert!(ks(per_dim[0].clone(), advisor_cdf) > 0.05);
        }
    }

    #[test]
    fn barely_overlapping_policies_never_fall_back_but_scan_far() {
        // Learner at u = -2, advisor at u = +2, both with sd 0.3: the overlap is tiny, yet
        // Algorithm 1 accepts an advisor candidate every time (the best candidate has p = 1);
        // what changes is how far the scan goes before accepting.
        let (l, ls, a, als) = ([-2.0f32], [0.3f32.ln()], [2.0f32], [0.3f32.ln()]);
        let (_, outcomes) = run(Method::Sampled, g(&l, &ls), g(&a, &als), 4096, 300);
        assert!(
            outcomes.iter().all(|o| o.source == Source::Advisor),
            "fallback rate must be 0"
        );
        let mean_examined = outcomes.iter().map(|o| f64::from(o.examined)).sum::<f64>() / 300.0;
        assert!(mean_examined > 50.0, "{mean_examined}");
        let (_, near) = run(Method::Sampled, g(&a, &ls), g(&a, &als), 4096, 300);
        let near_examined = near.iter().map(|o| f64::from(o.examined)).sum::<f64>() / 300.0;
        assert!(near_examined < 10.0, "{near_examined}");
    }
}
