//! The statistics of the figures and tables: Student-t confidence intervals of a mean and
//! Welch's two-sample t-test (unequal variances), on statrs's Student-t distribution.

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

    /// scipy 1.x: ttest_ind([1, 2, 3, 4], [2, 4, 6, 8, 10], equal_var=False).pvalue.
    const SCIPY_P: f64 = 0.06913359319239237;
    /// scipy 1.x: t.ppf(0.975, 5.520787746170677).
    const SCIPY_T: f64 = 2.499331092946662;
}
