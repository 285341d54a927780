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
        (-0.5 * ((u - ma) / sa).powi(2) - 0.5 * ((u - ml) / sl).powi(2)).exp() * u.cosh().powi(2)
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
    // (learner mean, learner log_std, advisor mean, advisor log_std)
    type Case<'a> = (&'a [f32], &'a [f32], &'a [f32], &'a [f32]);
    let cases: [Case; 2] = [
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

/// A 1-D law in pre-tanh space given by an unnormalised density, tabulated on a fine grid
/// (trapezoidal rule): its CDF, quantiles and moments.
struct GridLaw {
    lo: f64,
    h: f64,
    cdf: Vec<f64>,
    mean: f64,
    var: f64,
    m4: f64,
}

impl GridLaw {
    fn new(dens: impl Fn(f64) -> f64) -> Self {
        let (lo, hi, n) = (-9.0, 9.0, 180_000);
        let h = (hi - lo) / n as f64;
        let ys: Vec<f64> = (0..=n).map(|i| dens(lo + i as f64 * h)).collect();
        let mut cdf = vec![0.0; n + 1];
        for i in 1..=n {
            cdf[i] = cdf[i - 1] + 0.5 * h * (ys[i - 1] + ys[i]);
        }
        let total = cdf[n];
        cdf.iter_mut().for_each(|c| *c /= total);
        let moment = |f: &dyn Fn(f64) -> f64| {
            (0..=n).map(|i| f(lo + i as f64 * h) * ys[i]).sum::<f64>() * h / total
        };
        let mean = moment(&|u| u);
        let var = moment(&|u| (u - mean).powi(2));
        let m4 = moment(&|u| (u - mean).powi(4));
        Self {
            lo,
            h,
            cdf,
            mean,
            var,
            m4,
        }
    }
    fn cdf(&self, u: f64) -> f64 {
        let x = ((u - self.lo) / self.h).clamp(0.0, (self.cdf.len() - 1) as f64);
        let i = (x.floor() as usize).min(self.cdf.len() - 2);
        let t = x - i as f64;
        self.cdf[i] * (1.0 - t) + self.cdf[i + 1] * t
    }
    fn quantile(&self, p: f64) -> f64 {
        let i = self.cdf.partition_point(|&c| c < p).max(1);
        let (c0, c1) = (self.cdf[i - 1], self.cdf[i]);
        let t = if c1 > c0 { (p - c0) / (c1 - c0) } else { 0.0 };
        self.lo + (i as f64 - 1.0 + t) * self.h
    }
}

/// Density in pre-tanh space of the normalised product `pi_A(a) pi_L(a)` (densities of the
/// action `a = tanh u`): `N(u; ma, sa) N(u; ml, sl) cosh(u)^2`, up to a constant.
fn product_density(ma: f64, sa: f64, ml: f64, sl: f64) -> impl Fn(f64) -> f64 {
    move |u: f64| {
        (-0.5 * ((u - ma) / sa).powi(2) - 0.5 * ((u - ml) / sl).powi(2) + 2.0 * u.cosh().ln()).exp()
    }
}

/// Pearson's chi-square of `samples` in `bins` equiprobable bins of `law`.
fn chi_square(samples: &[f64], law: &GridLaw, bins: usize) -> f64 {
    let edges: Vec<f64> = (1..bins)
        .map(|b| law.quantile(b as f64 / bins as f64))
        .collect();
    let mut counts = vec![0usize; bins];
    for &x in samples {
        counts[edges.partition_point(|&e| e < x)] += 1;
    }
    let e = samples.len() as f64 / bins as f64;
    counts.iter().map(|&c| (c as f64 - e).powi(2) / e).sum()
}

/// Per-dimension pre-tanh values of executed actions, and the outcomes.
type Draws = (Vec<Vec<f64>>, Vec<Outcome>);

/// Pre-tanh values (`atanh` of the action, clamped off +-1) of `draws` executed actions.
fn draws_at(
    level: Level,
    method: Method,
    l: SquashedGaussian,
    a: SquashedGaussian,
    n: usize,
    draws: usize,
    seed: u64,
) -> Draws {
    let d = l.mean.len();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut scratch = Scratch::default();
    let mut out = vec![0.0; d];
    let mut per_dim = vec![Vec::with_capacity(draws); d];
    let mut outcomes = Vec::with_capacity(draws);
    for _ in 0..draws {
        let o = match method {
            Method::Sampled => {
                rejection_at::<false>(level, l, a, n, &mut rng, &mut scratch, &mut out)
            }
            Method::Min => rejection_at::<true>(level, l, a, n, &mut rng, &mut scratch, &mut out),
            _ => unreachable!(),
        };
        outcomes.push(o);
        for k in 0..d {
            per_dim[k].push(f64::from(out[k].clamp(-0.999_999_9, 0.999_999_9)).atanh());
        }
    }
    (per_dim, outcomes)
}

#[test]
fn sampled_chi_square_against_the_numerical_product_density_1d_every_level() {
    // Wide, partly overlapping policies on the nonlinear part of tanh, N = 4096. 20 bins
    // equiprobable under the product law; chi-square with 19 degrees of freedom exceeds
    // 43.8 with probability 0.001.
    let (lm, ls, am, als) = ([0.7f32], [0.5f32.ln()], [-0.3f32], [0.9f32.ln()]);
    let law = GridLaw::new(product_density(-0.3, 0.9, 0.7, 0.5));
    for level in Level::available() {
        let (u, outcomes) = draws_at(
            level,
            Method::Sampled,
            g(&lm, &ls),
            g(&am, &als),
            4096,
            8000,
            21,
        );
        assert!(outcomes.iter().all(|o| o.source == Source::Advisor));
        let chi2 = chi_square(&u[0], &law, 20);
        assert!(chi2 < 43.8, "{level:?}: chi2 {chi2}");
        // The advisor's own law is far from it: the test has power.
        let advisor = GridLaw::new(product_density(-0.3, 0.9, 0.0, 1e9));
        assert!(chi_square(&u[0], &advisor, 20) > 200.0, "{level:?}");
    }
}

#[test]
fn sampled_marginal_moments_match_the_product_in_8d() {
    // Diagonal policies: the product law factorises, each marginal is the 1-D product of
    // that dimension's two Gaussians. Per dimension, the sample mean and variance of u must
    // be within 4.5 standard errors (with 16 tests, a false alarm has probability ~1e-4).
    let lm = [0.5f32, -0.4, 0.0, 1.0, -1.2, 0.3, 0.8, -0.1];
    let lsd = [0.6f32, 0.8, 1.0, 0.5, 0.7, 0.9, 0.6, 1.2];
    let am = [0.1f32, 0.2, -0.3, 0.6, -0.8, 0.0, 1.2, 0.4];
    let asd = [0.8f32, 0.9, 0.7, 0.9, 0.8, 1.0, 0.7, 0.9];
    let ls: Vec<f32> = lsd.iter().map(|s| s.ln()).collect();
    let als: Vec<f32> = asd.iter().map(|s| s.ln()).collect();
    let draws = 6000;
    let (u, outcomes) = draws_at(
        Level::detect(),
        Method::Sampled,
        g(&lm, &ls),
        g(&am, &als),
        4096,
        draws,
        8,
    );
    assert!(outcomes.iter().all(|o| o.source == Source::Advisor));
    let n = draws as f64;
    for k in 0..8 {
        let law = GridLaw::new(product_density(
            am[k].into(),
            asd[k].into(),
            lm[k].into(),
            lsd[k].into(),
        ));
        let m = u[k].iter().sum::<f64>() / n;
        let v = u[k].iter().map(|x| (x - m).powi(2)).sum::<f64>() / n;
        let se_m = (law.var / n).sqrt();
        let se_v = ((law.m4 - law.var * law.var) / n).sqrt();
        assert!(
            (m - law.mean).abs() < 4.5 * se_m,
            "dim {k}: mean {m} vs {} (se {se_m})",
            law.mean
        );
        assert!(
            (v - law.var).abs() < 4.5 * se_v,
            "dim {k}: var {v} vs {} (se {se_v})",
            law.var
        );
    }
}

#[test]
fn min_follows_the_normalised_minimum_of_the_possibilities_ks_1d() {
    // pi~(a) = pi(a) / sup pi in action space; the law of `min` in pre-tanh space has
    // density min(pi~_L, pi~_A)(tanh u) / cosh(u)^2. KS at alpha = 0.001 for n = 4000 is
    // 1.95 / sqrt(4000) = 0.031.
    let (lm, lsd, am, asd) = (0.6f64, 0.5f64, -0.2f64, 0.7f64);
    let act_density = |m: f64, s: f64| {
        move |u: f64| (-0.5 * ((u - m) / s).powi(2) + 2.0 * u.cosh().ln()).exp() / s
    };
    let (pl, pa) = (act_density(lm, lsd), act_density(am, asd));
    let grid: Vec<f64> = (0..=180_000).map(|i| -9.0 + i as f64 * 1e-4).collect();
    let sup_l = grid.iter().map(|&u| pl(u)).fold(0.0, f64::max);
    let sup_a = grid.iter().map(|&u| pa(u)).fold(0.0, f64::max);
    let law = GridLaw::new(|u| (pl(u) / sup_l).min(pa(u) / sup_a) / u.cosh().powi(2));
    let (ls, als) = ([(lsd as f32).ln()], [(asd as f32).ln()]);
    let (lmf, amf) = ([lm as f32], [am as f32]);
    for level in Level::available() {
        let (u, outcomes) = draws_at(
            level,
            Method::Min,
            g(&lmf, &ls),
            g(&amf, &als),
            4096,
            4000,
            33,
        );
        assert!(outcomes.iter().all(|o| o.source == Source::Advisor));
        let stat = ks(u[0].clone(), |x| law.cdf(x));
        assert!(stat < 0.031, "{level:?}: KS {stat}");
        // Not the product, not the advisor: both are far in KS.
        let prod = GridLaw::new(product_density(am, asd, lm, lsd));
        assert!(ks(u[0].clone(), |x| prod.cdf(x)) > 0.05, "{level:?}");
    }
}

#[test]
fn kernel_levels_give_the_same_actions() {
    // AVX-512 and AVX2 are bit-identical; the portable build (no FMA on baseline x86-64)
    // may differ in the last bits of a score, so it is held to the same accepted index in
    // nearly every query and to close actions.
    let lm = [0.2f32, -0.5, 0.9];
    let ls = [-0.5f32, -0.2, -1.0];
    let am = [0.0f32, -0.2, 0.5];
    let als = [-0.6f32, -0.4, -0.8];
    let levels = Level::available();
    for method in [Method::Sampled, Method::Min] {
        let runs: Vec<_> = levels
            .iter()
            .map(|&lv| draws_at(lv, method, g(&lm, &ls), g(&am, &als), 1000, 300, 4))
            .collect();
        for (lv, r) in levels.iter().zip(&runs) {
            if *lv == Level::Portable && levels.len() > 1 {
                let same = r.1.iter().zip(&runs[0].1).filter(|(a, b)| a == b).count();
                assert!(same >= 295, "{method:?}: {same} of 300 agree");
            } else {
                assert_eq!(r, &runs[0], "{method:?} {lv:?}");
            }
        }
    }
}

#[test]
fn extreme_parameters_give_finite_actions_in_the_box() {
    // Means far out (tanh saturates to exactly +-1), tiny and huge stds, and one policy
    // so narrow that every candidate's learner z-score overflows f32 (all scores -inf: the
    // learner decides).
    let means = [-30.0f32, -3.0, 0.0, 2.5, 40.0];
    let log_stds = [-20.0f32, -5.0, 0.0, 2.0, 5.0];
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut scratch = Scratch::default();
    let mut out = [0.0f32; 2];
    for &ml in &means {
        for &ll in &log_stds {
            for &ma in &means {
                for &la in &log_stds {
                    let (lm, ls, am, als) = ([ml, -ml], [ll, ll], [ma, 0.5], [la, la]);
                    for method in [Method::Sampled, Method::Min] {
                        let params = Params {
                            method,
                            candidates: 300,
                            psi: 0.1,
                        };
                        let o = intersect(
                            &params,
                            g(&lm, &ls),
                            g(&am, &als),
                            &mut rng,
                            &mut scratch,
                            &mut out,
                        );
                        assert!(
                            out.iter().all(|y| y.is_finite() && y.abs() <= 1.0),
                            "{method:?} {lm:?} {ls:?} {am:?} {als:?}: {out:?} {o:?}"
                        );
                        match o.source {
                            Source::Advisor => {
                                let i = o.accepted_index.unwrap();
                                assert!(i < 300 && o.examined == i + 1);
                            }
                            _ => assert_eq!((o.accepted_index, o.examined), (None, 300)),
                        }
                    }
                }
            }
        }
    }
    // An advisor pinned at u = 20: the executed action is exactly the box's corner.
    let (lm, ls, am, als) = ([0.0f32], [0.0f32], [20.0f32], [-10.0f32]);
    let o = sampled(
        g(&lm, &ls),
        g(&am, &als),
        64,
        &mut rng,
        &mut scratch,
        &mut out[..1],
    );
    assert_eq!((o.source, out[0]), (Source::Advisor, 1.0));
    // Learner z-scores of 1e30 / 2e-9: overflow to inf for every candidate.
    let (lm, ls, am, als) = ([0.0f32], [-20.0f32], [1e30f32], [0.0f32]);
    let o = sampled(
        g(&lm, &ls),
        g(&am, &als),
        64,
        &mut rng,
        &mut scratch,
        &mut out[..1],
    );
    assert_eq!((o.source, o.examined), (Source::Learner, 64));
    assert!(out[0].abs() < 1e-6);
}

#[test]
fn scratch_reuse_keeps_buffers_and_odd_sizes_work() {
    // Candidate counts that are not multiples of the kernel's block, dimensions 1..=9, and
    // back-to-back queries of different sizes through one Scratch.
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut scratch = Scratch::default();
    for d in 1..=9 {
        let lm: Vec<f32> = (0..d).map(|k| 0.1 * k as f32).collect();
        let ls = vec![-0.5f32; d];
        let mut out = vec![0.0; d];
        for n in [1usize, 2, 31, 33, 257, 1000] {
            for method in [Method::Sampled, Method::Min] {
                let params = Params {
                    method,
                    candidates: n,
                    psi: 0.1,
                };
                let o = intersect(
                    &params,
                    g(&lm, &ls),
                    g(&lm, &ls),
                    &mut rng,
                    &mut scratch,
                    &mut out,
                );
                assert_eq!(o.source, Source::Advisor);
                assert!(o.accepted_index.unwrap() < n as u32);
            }
        }
    }
    // Reaching the same size again does not grow the buffers.
    let caps = (scratch.normals.capacity(), scratch.score.capacity());
    let (lm, ls) = ([0.0f32; 9], [-0.5f32; 9]);
    let mut out = [0.0; 9];
    sampled(
        g(&lm, &ls),
        g(&lm, &ls),
        1000,
        &mut rng,
        &mut scratch,
        &mut out,
    );
    assert_eq!(caps, (scratch.normals.capacity(), scratch.score.capacity()));
}

/// `accepted_argmax` marks the candidate whose possibility is 1. With one candidate it is
/// every accepted one; with a learner as broad as the advisor the scan stops long before the
/// argmax (the first candidates' possibilities are about 0.7); with a learner far narrower
/// than the advisor every candidate but the few near its mean is rejected.
#[test]
fn accepted_argmax_marks_the_learners_best_candidate() {
    let argmax_share = |l_std: f32, n: usize| {
        let (l_mean, l_ls, a_mean, a_ls) = ([0.0f32], [l_std.ln()], [0.0f32], [0.3f32.ln()]);
        let (_, outcomes) = run(
            Method::Sampled,
            g(&l_mean, &l_ls),
            g(&a_mean, &a_ls),
            n,
            2000,
        );
        let accepted: Vec<&Outcome> = outcomes
            .iter()
            .filter(|o| o.accepted_index.is_some())
            .collect();
        assert!(
            outcomes
                .iter()
                .all(|o| o.accepted_index.is_some() || !o.accepted_argmax)
        );
        accepted.iter().filter(|o| o.accepted_argmax).count() as f64 / accepted.len() as f64
    };
    assert_eq!(argmax_share(0.3, 1), 1.0);
    let broad = argmax_share(0.3, 4096);
    assert!(broad < 0.01, "learner as broad as the advisor: {broad}");
    // About ten candidates fall within 3 learner deviations of its mean at 1000x (share near
    // 0.25 in a simulation of Algorithm 1); about one at 10,000x (share near 0.9).
    let narrower = argmax_share(0.0003, 4096);
    assert!(
        (0.1..0.45).contains(&narrower),
        "learner 1000x narrower: {narrower}"
    );
    let narrowest = argmax_share(0.00003, 4096);
    assert!(narrowest > 0.8, "learner 10,000x narrower: {narrowest}");
}
