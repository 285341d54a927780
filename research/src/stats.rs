//! The statistics of the figures and tables: Student-t confidence intervals of a mean,
//! Welch's two-sample t-test (unequal variances), the paired t-test, the paired (percentile)
//! bootstrap interval of a mean difference and Holm's step-down correction, on statrs's
//! Student-t distribution.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use statrs::distribution::{ContinuousCDF, StudentsT};

/// Sample mean and unbiased sample variance (NaN variance for fewer than two values).
pub fn mean_var(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    if xs.len() < 2 {
        return (mean, f64::NAN);
    }
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, var)
}

/// The two-sided 95% critical value of Student's t with `df` (possibly fractional) degrees of
/// freedom.
pub fn t95(df: f64) -> f64 {
    if df.is_nan() || df <= 0.0 {
        return f64::NAN;
    }
    StudentsT::new(0.0, 1.0, df)
        .map(|t| t.inverse_cdf(0.975))
        .unwrap_or(f64::NAN)
}

/// Mean and half-width of the 95% confidence interval of the mean (NaN with one value).
pub fn mean_ci95(xs: &[f64]) -> (f64, f64) {
    let (mean, var) = mean_var(xs);
    let n = xs.len() as f64;
    (mean, t95(n - 1.0) * (var / n).sqrt())
}

/// Welch's t-test of mean(a) - mean(b).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Welch {
    /// mean(a) - mean(b).
    pub diff: f64,
    /// Standard error of the difference, sqrt(s_a^2/n_a + s_b^2/n_b).
    pub se: f64,
    /// Welch-Satterthwaite degrees of freedom.
    pub df: f64,
    /// Half-width of the 95% confidence interval of the difference.
    pub half_width: f64,
    /// Two-sided p-value of the hypothesis that the means are equal.
    pub p_value: f64,
}

pub fn welch(a: &[f64], b: &[f64]) -> Welch {
    let (ma, va) = mean_var(a);
    let (mb, vb) = mean_var(b);
    let (qa, qb) = (va / a.len() as f64, vb / b.len() as f64);
    let se = (qa + qb).sqrt();
    let df = (qa + qb).powi(2)
        / (qa.powi(2) / (a.len() as f64 - 1.0) + qb.powi(2) / (b.len() as f64 - 1.0));
    let diff = ma - mb;
    let p_value = if se > 0.0 && df > 0.0 {
        let t = StudentsT::new(0.0, 1.0, df).expect("positive df");
        2.0 * t.sf((diff / se).abs())
    } else {
        f64::NAN
    };
    Welch {
        diff,
        se,
        df,
        half_width: t95(df) * se,
        p_value,
    }
}

/// The paired t-test of mean(a - b), pairs `(a[i], b[i])`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PairedT {
    pub pairs: usize,
    /// Mean of the differences.
    pub diff: f64,
    /// Sample standard deviation of the differences.
    pub sd: f64,
    /// Half-width of the 95% confidence interval of the mean difference.
    pub half_width: f64,
    /// Two-sided p-value of the hypothesis that the mean difference is 0.
    pub p_value: f64,
}

pub fn paired_t(a: &[f64], b: &[f64]) -> PairedT {
    assert_eq!(a.len(), b.len(), "paired samples of equal length");
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
    let (diff, var) = mean_var(&d);
    let n = d.len() as f64;
    let se = (var / n).sqrt();
    let p_value = if se > 0.0 {
        let t = StudentsT::new(0.0, 1.0, n - 1.0).expect("two or more pairs");
        2.0 * t.sf((diff / se).abs())
    } else {
        f64::NAN
    };
    PairedT {
        pairs: d.len(),
        diff,
        sd: var.sqrt(),
        half_width: t95(n - 1.0) * se,
        p_value,
    }
}

/// The 95% percentile bootstrap interval of the mean of `xs`: `resamples` resamples with
/// replacement from a ChaCha8 stream seeded with `seed` (so a table is reproducible), the
/// 2.5% and 97.5% quantiles of their means (linear interpolation, numpy's default).
pub fn bootstrap_mean_ci95(xs: &[f64], resamples: usize, seed: u64) -> (f64, f64) {
    if xs.is_empty() || resamples == 0 {
        return (f64::NAN, f64::NAN);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut means: Vec<f64> = (0..resamples)
        .map(|_| {
            let sum: f64 = (0..xs.len())
                .map(|_| xs[rng.random_range(0..xs.len())])
                .sum();
            sum / xs.len() as f64
        })
        .collect();
    means.sort_by(f64::total_cmp);
    (quantile(&means, 0.025), quantile(&means, 0.975))
}

/// The `q` quantile of sorted values, interpolating linearly between order statistics.
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (pos - lo as f64) * (sorted[hi] - sorted[lo])
}

/// Holm's step-down adjusted p-values of a family of m tests, in the order given: the k-th
/// smallest p-value is multiplied by m - k + 1, the running maximum keeps them ordered, and
/// they are capped at 1. A NaN p-value (a test not made yet) stays NaN but counts in m, as
/// the largest p-value would: the family's size is fixed by its plan, not by what has run.
pub fn holm(p_values: &[f64]) -> Vec<f64> {
    let m = p_values.len();
    let mut order: Vec<usize> = (0..m).filter(|&i| !p_values[i].is_nan()).collect();
    order.sort_by(|&i, &j| p_values[i].total_cmp(&p_values[j]));
    let mut adjusted = vec![f64::NAN; p_values.len()];
    let mut running = 0.0f64;
    for (k, &i) in order.iter().enumerate() {
        running = running.max(((m - k) as f64 * p_values[i]).min(1.0));
        adjusted[i] = running;
    }
    adjusted
}

/// The mean difference a two-sided paired t-test at level `alpha` detects with probability
/// `power` from `pairs` pairs, in units of the differences' standard deviation (the normal
/// approximation with Student-t quantiles: (t(1 - alpha/2) + t(power)) / sqrt(n), df n - 1).
pub fn paired_detectable_effect(pairs: usize, alpha: f64, power: f64) -> f64 {
    if pairs < 2 {
        return f64::NAN;
    }
    let t = StudentsT::new(0.0, 1.0, pairs as f64 - 1.0).expect("positive df");
    (t.inverse_cdf(1.0 - alpha / 2.0) + t.inverse_cdf(power)) / (pairs as f64).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn ci_by_hand() {
        // xs = 1, 2, 3, 4: mean 2.5, sample sd sqrt(5/3), t(0.975; 3) = 3.182446:
        // half-width = 3.182446 * sqrt(5/3) / 2.
        let (m, h) = mean_ci95(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(m, 2.5);
        assert!(
            close(h, 3.182446305 * (5.0f64 / 3.0).sqrt() / 2.0, 1e-6),
            "{h}"
        );
        assert!(mean_ci95(&[7.0]).1.is_nan());
        assert!(close(t95(10.0), 2.228138852, 1e-6));
        assert!(close(t95(1.0), 12.70620474, 1e-5));
    }

    #[test]
    fn welch_by_hand() {
        // a = 1..4, b = 2, 4, 6, 8, 10. By hand: means 2.5 and 6, variances 5/3 and 10,
        // q_a = 5/12, q_b = 2, se = sqrt(29/12) = 1.554563, t = -3.5 / se = -2.251436,
        // df = (29/12)^2 / ((5/12)^2 / 3 + 2^2 / 4) = 5.520788; the p-value and the critical
        // value at that df are scipy.stats.ttest_ind(a, b, equal_var=False) and
        // scipy.stats.t.ppf(0.975, df).
        let w = welch(&[1.0, 2.0, 3.0, 4.0], &[2.0, 4.0, 6.0, 8.0, 10.0]);
        assert_eq!(w.diff, -3.5);
        assert!(close(w.se, (29.0f64 / 12.0).sqrt(), 1e-12));
        let df = (29.0f64 / 12.0).powi(2) / ((5.0f64 / 12.0).powi(2) / 3.0 + 1.0);
        assert!(close(w.df, df, 1e-12) && close(df, 5.520787746170677, 1e-9));
        assert!(close(w.p_value, SCIPY_P, 1e-6), "p = {}", w.p_value);
        assert!(
            close(w.half_width, SCIPY_T * w.se, 1e-5),
            "{}",
            w.half_width
        );
        // Identical samples: no difference, p = 1.
        let same = welch(&[1.0, 2.0, 3.0], &[1.0, 2.0, 3.0]);
        assert_eq!(same.diff, 0.0);
        assert!(close(same.p_value, 1.0, 1e-12));
    }

    #[test]
    fn paired_t_by_hand() {
        // Differences 1.1, 0.1, -0.3, 1.4, 1.8: mean 0.82; the p-value is scipy's
        // ttest_rel(a, b), the interval's critical value t.ppf(0.975, 4).
        let a = [3.1, 4.0, 2.2, 5.5, 4.8];
        let b = [2.0, 3.9, 2.5, 4.1, 3.0];
        let t = paired_t(&a, &b);
        assert_eq!(t.pairs, 5);
        assert!(close(t.diff, 0.82, 1e-12), "{}", t.diff);
        assert!(close(
            t.diff / (t.sd / 5f64.sqrt()),
            2.0668620366454187,
            1e-9
        ));
        assert!(close(t.p_value, 0.10761209271656996, 1e-9), "{}", t.p_value);
        assert!(close(
            t.half_width,
            2.7764451051977934 * t.sd / 5f64.sqrt(),
            1e-9
        ));
        // The pairing matters: Welch's test of the same numbers (scipy: ttest_ind(a, b,
        // equal_var=False)) is weaker.
        assert!(close(welch(&a, &b).p_value, WELCH_OF_PAIRED, 1e-9));
        // Equal differences: no variance, no test.
        assert!(paired_t(&[2.0, 3.0], &[1.0, 2.0]).p_value.is_nan());
    }

    #[test]
    fn holm_by_hand() {
        // Sorted 0.005, 0.01, 0.03, 0.04 times 4, 3, 2, 1: 0.02, 0.03, 0.06, 0.04, and the
        // running maximum lifts the last to 0.06.
        let adj = holm(&[0.01, 0.04, 0.03, 0.005]);
        for (a, e) in adj.iter().zip([0.03, 0.06, 0.06, 0.02]) {
            assert!(close(*a, e, 1e-15), "{adj:?}");
        }
        // A NaN stays NaN but counts in m = 3: 0.2 x 3, 0.6 x 2 capped at 1.
        let adj = holm(&[0.6, f64::NAN, 0.2]);
        assert!(
            adj[0] == 1.0 && adj[1].is_nan() && close(adj[2], 0.6, 1e-15),
            "{adj:?}"
        );
        // Capped at 1.
        assert_eq!(holm(&[0.7, 0.8]), [1.0, 1.0]);
        assert!(holm(&[]).is_empty());
    }

    #[test]
    fn detectable_effect_of_the_plans() {
        // results/halfcheetah-300k/PLAN.md: 5 pairs, alpha 0.025, 80% power; scipy:
        // (t.ppf(1 - 0.025/2, 4) + t.ppf(0.8, 4)) / sqrt(5).
        let e = paired_detectable_effect(5, 0.025, 0.8);
        assert!(close(e, 1.9840052066360045, 1e-6), "{e}");
        assert!(paired_detectable_effect(20, 0.025, 0.8) < 0.8);
        assert!(paired_detectable_effect(1, 0.05, 0.8).is_nan());
    }

    #[test]
    fn bootstrap_matches_the_exact_bootstrap_distribution() {
        // With 5 values the bootstrap distribution of the mean is known exactly: each of the
        // 5^5 index tuples is equally likely. The 10,000-resample interval's ends must sit at
        // that distribution's 2.5% and 97.5% points, to within 0.007 of probability (4.5
        // standard errors of a quantile estimated from 10,000 draws).
        let xs = [0.0, 1.0, 3.0, 7.0, 15.0];
        let mut exact = Vec::new();
        for k in 0..5usize.pow(5) {
            let (mut k, mut sum) = (k, 0.0);
            for _ in 0..5 {
                sum += xs[k % 5];
                k /= 5;
            }
            exact.push(sum / 5.0);
        }
        let cdf = |x: f64, strict: bool| {
            exact
                .iter()
                .filter(|&&m| if strict { m < x } else { m <= x })
                .count() as f64
                / exact.len() as f64
        };
        for seed in [0, 1, 2] {
            let (lo, hi) = bootstrap_mean_ci95(&xs, 10_000, seed);
            for (end, q) in [(lo, 0.025), (hi, 0.975)] {
                assert!(
                    cdf(end, true) <= q + 0.007 && cdf(end, false) >= q - 0.007,
                    "seed {seed}: end {end} has exact cdf [{}, {}], not {q}",
                    cdf(end, true),
                    cdf(end, false)
                );
            }
        }
        // Reproducible from its seed; a constant sample has a point interval.
        assert_eq!(
            bootstrap_mean_ci95(&xs, 1000, 7),
            bootstrap_mean_ci95(&xs, 1000, 7)
        );
        assert_eq!(bootstrap_mean_ci95(&[4.0; 5], 1000, 0), (4.0, 4.0));
        assert!(bootstrap_mean_ci95(&[], 1000, 0).0.is_nan());
    }

    /// scipy 1.x: ttest_ind([3.1, 4.0, 2.2, 5.5, 4.8], [2.0, 3.9, 2.5, 4.1, 3.0],
    /// equal_var=False).pvalue.
    const WELCH_OF_PAIRED: f64 = 0.2866991749745569;
    /// scipy 1.x: ttest_ind([1, 2, 3, 4], [2, 4, 6, 8, 10], equal_var=False).pvalue.
    const SCIPY_P: f64 = 0.06913359319239237;
    /// scipy 1.x: t.ppf(0.975, 5.520787746170677).
    const SCIPY_T: f64 = 2.499331092946662;
}
