//! The SIMD kernel of the candidate-based intersection methods (`sampled`, `min`): draw the
//! advisor's candidates, score them under the learner (and, for `min`, the advisor), and the
//! acceptance scan. Candidates are stored column-major (`cand[k * n_pad + i]`: dimension `k`,
//! candidate `i`), processed in chunks of `CHUNK` candidates (first the chunk's normals, then
//! its scores) so that the working set stays in L1, `W` candidates to a vector.
//!
//! The code is written once, generic over `FMA`, and compiled three times: for AVX-512
//! (`avx512f/bw/dq/vl` + FMA), for AVX2 + FMA and for the target's baseline; `Level::detect`
//! picks the best the CPU has at run time (once, cached), or the level `SELFTRANSFER_KERNEL`
//! names (`avx512`, `avx2`, `portable`). The AVX-512 and AVX2 builds compute
//! bit-identical results (same operations in the same order, no reassociation); the portable
//! one differs from them in the last bits where it has no FMA.

// Lane loops index several arrays by the lane number: the idiom LLVM vectorises best.
#![allow(clippy::needless_range_loop)]

use crate::fastmath::{Lanes, W, exp_le0, fma, ln_pos, one_plus_exp2_le0, uniform01};

/// Candidates per chunk: with `d = 8` the chunk's columns are 8 KiB.
const CHUNK: usize = 256;

/// Dimensions per product of Jacobian factors `(1 + e^{-2|u|})`, each in [1, 2]: the product
/// stays below 2^64, far from overflow, before it is folded into one `ln`.
const JAC_GROUP: usize = 64;

/// Instruction sets the kernel is compiled for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub(crate) enum Level {
    /// AVX-512 F/BW/DQ/VL with FMA (x86-64).
    Avx512,
    /// AVX2 with FMA (x86-64).
    Avx2,
    /// The compilation target's baseline (SSE2 on x86-64, NEON on aarch64).
    Portable,
}

/// Whether the portable build may use `mul_add` (hardware FMA in the baseline).
const PORTABLE_FMA: bool = cfg!(target_feature = "fma") || cfg!(target_arch = "aarch64");

/// The environment variable that forces a kernel level (`avx512`, `avx2` or `portable`), so
/// that a machine with AVX-512 also runs the AVX2 and portable paths end to end.
pub const KERNEL_ENV: &str = "SELFTRANSFER_KERNEL";

impl Level {
    /// Every level the kernel is compiled for, best first.
    pub(crate) const ALL: [Level; 3] = [Level::Avx512, Level::Avx2, Level::Portable];

    pub(crate) fn name(self) -> &'static str {
        match self {
            Level::Avx512 => "avx512",
            Level::Avx2 => "avx2",
            Level::Portable => "portable",
        }
    }

    fn parse(name: &str) -> Option<Level> {
        Self::ALL.into_iter().find(|l| l.name() == name.trim())
    }

    /// The CPU features this level needs that this CPU lacks (empty: it can run).
    pub(crate) fn missing_features(self) -> Vec<&'static str> {
        let needs: &[&str] = match self {
            Level::Avx512 => &["avx512f", "avx512bw", "avx512dq", "avx512vl", "avx2", "fma"],
            Level::Avx2 => &["avx2", "fma"],
            Level::Portable => &[],
        };
        needs.iter().copied().filter(|&f| !cpu_has(f)).collect()
    }

    /// The level the kernel runs at: `SELFTRANSFER_KERNEL` when set, else the best level this
    /// CPU supports. Decided once per process; `selected` reports a bad override as an error,
    /// and `detect` panics on one (binaries call `selected` at start-up).
    pub(crate) fn detect() -> Level {
        match Self::selected() {
            Ok(level) => level,
            Err(e) => panic!("{e}"),
        }
    }

    /// The level the kernel runs at, or why `SELFTRANSFER_KERNEL` cannot be honoured.
    pub(crate) fn selected() -> Result<Level, String> {
        static SELECTED: std::sync::OnceLock<Result<Level, String>> = std::sync::OnceLock::new();
        SELECTED
            .get_or_init(|| match std::env::var(KERNEL_ENV) {
                Err(_) => Ok(Self::supported()[0]),
                Ok(name) => Self::forced(&name),
            })
            .clone()
    }

    fn forced(name: &str) -> Result<Level, String> {
        let level = Self::parse(name).ok_or_else(|| {
            format!("{KERNEL_ENV}={name:?}: not a kernel level (avx512, avx2 or portable)")
        })?;
        let missing = level.missing_features();
        if missing.is_empty() {
            Ok(level)
        } else {
            Err(format!(
                "{KERNEL_ENV}={}: this CPU lacks {}",
                level.name(),
                missing.join(", ")
            ))
        }
    }

    /// Every level this CPU supports, best first, whatever `SELFTRANSFER_KERNEL` says.
    fn supported() -> Vec<Level> {
        Self::ALL
            .into_iter()
            .filter(|l| l.missing_features().is_empty())
            .collect()
    }

    /// The levels the tests run: the selected level and every supported level below it (so a
    /// forced `avx2` keeps AVX-512 out of the whole suite). Each level left out is reported on
    /// stderr with the reason.
    #[cfg(test)]
    pub(crate) fn available() -> Vec<Level> {
        let top = Self::detect();
        let mut levels = Vec::with_capacity(3);
        for level in Self::ALL {
            let missing = level.missing_features();
            if !missing.is_empty() {
                eprintln!(
                    "kernel level {} skipped: the CPU lacks {}",
                    level.name(),
                    missing.join(", ")
                );
            } else if level < top {
                eprintln!(
                    "kernel level {} skipped: {KERNEL_ENV} selects {}",
                    level.name(),
                    top.name()
                );
            } else {
                levels.push(level);
            }
        }
        levels
    }
}

/// Whether this CPU has an x86 feature (never, on other architectures).
fn cpu_has(feature: &str) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        match feature {
            "avx512f" => std::arch::is_x86_feature_detected!("avx512f"),
            "avx512bw" => std::arch::is_x86_feature_detected!("avx512bw"),
            "avx512dq" => std::arch::is_x86_feature_detected!("avx512dq"),
            "avx512vl" => std::arch::is_x86_feature_detected!("avx512vl"),
            "avx2" => std::arch::is_x86_feature_detected!("avx2"),
            "fma" => std::arch::is_x86_feature_detected!("fma"),
            _ => false,
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = feature;
        false
    }
}

/// Whether this CPU has every feature of the AVX-512 level (`avx512f/bw/dq/vl` with AVX2 and
/// FMA), whatever `SELFTRANSFER_KERNEL` says.
pub fn cpu_has_avx512() -> bool {
    Level::Avx512.missing_features().is_empty()
}

/// The kernel level in use and the levels this CPU supports, for start-up checks and logs.
pub fn describe() -> Result<String, String> {
    let level = Level::selected()?;
    let supported: Vec<&str> = Level::supported().iter().map(|l| l.name()).collect();
    let how = if std::env::var_os(KERNEL_ENV).is_some() {
        format!("forced by {KERNEL_ENV}")
    } else {
        "the best this CPU supports".to_owned()
    };
    let unsupported: Vec<String> = Level::ALL
        .into_iter()
        .filter_map(|l| {
            let missing = l.missing_features();
            (!missing.is_empty())
                .then(|| format!("{} (the CPU lacks {})", l.name(), missing.join(", ")))
        })
        .collect();
    let skipped = if unsupported.is_empty() {
        String::new()
    } else {
        format!("; its tests skip {}", unsupported.join(", "))
    };
    Ok(format!(
        "intersection kernel: {} ({how}; supported: {}{skipped})",
        level.name(),
        supported.join(", ")
    ))
}

/// Per-dimension constants of one query.
pub(crate) struct Query<'a> {
    /// Advisor's means and standard deviations (the proposal).
    pub adv_mean: &'a [f32],
    pub adv_std: &'a [f32],
    /// Learner's means and inverse standard deviations.
    pub learner_mean: &'a [f32],
    pub learner_inv_std: &'a [f32],
}

/// Draws `n_pad = score_l.len()` candidates `u_i = mean_A + std_A eps_i`, storing their standard
/// normals `eps_i` in `cand` (column major, `d x n_pad`; `candidate` turns one into its `u`),
/// and writes each one's learner score into `score_l` and, when `score_a` is given, its advisor
/// score. The score is `log pi(tanh u)` less the Gaussian's normaliser and
/// `-2 d ln 2` (constants common to all candidates): `sum_k -z_k^2 / 2 + 2 |u_k| +
/// 2 ln(1 + e^{-2 |u_k|})`, the last two terms being the Jacobian `2 log cosh u_k + 2 ln 2`;
/// the logs of the Jacobian factors are taken once per candidate, of their product.
pub(crate) fn draw_and_score(
    level: Level,
    lanes: &mut Lanes,
    q: &Query,
    cand: &mut [f32],
    score_l: &mut [f32],
    score_a: Option<&mut [f32]>,
) {
    let n_pad = score_l.len();
    assert_eq!(n_pad % (2 * W), 0);
    assert_eq!(cand.len(), q.adv_mean.len() * n_pad);
    let d = q.adv_mean.len();
    assert!(q.adv_std.len() == d && q.learner_mean.len() == d && q.learner_inv_std.len() == d);
    let mut empty: [f32; 0] = [];
    let (min, score_a) = match score_a {
        Some(a) => {
            assert_eq!(a.len(), n_pad);
            (true, a)
        }
        None => (false, &mut empty[..]),
    };
    // SAFETY: a `Level` other than `Portable` is only selected (detected, or forced and checked)
    // when the CPU has its features.
    unsafe {
        match (level, min) {
            #[cfg(target_arch = "x86_64")]
            (Level::Avx512, false) => draw_impl::<Avx512, false>(lanes, q, cand, score_l, score_a),
            #[cfg(target_arch = "x86_64")]
            (Level::Avx512, true) => draw_impl::<Avx512, true>(lanes, q, cand, score_l, score_a),
            #[cfg(target_arch = "x86_64")]
            (Level::Avx2, false) => draw_impl::<Avx2, false>(lanes, q, cand, score_l, score_a),
            #[cfg(target_arch = "x86_64")]
            (Level::Avx2, true) => draw_impl::<Avx2, true>(lanes, q, cand, score_l, score_a),
            (_, false) => draw_impl::<Portable, false>(lanes, q, cand, score_l, score_a),
            (_, true) => draw_impl::<Portable, true>(lanes, q, cand, score_l, score_a),
        }
    }
}

/// Per-candidate accumulators of one chunk: the sums of squared learner and advisor z-scores
/// and of `|y| = 2 log2(e) |u|`, the running product of Jacobian factors and the sum of their
/// logs.
struct ChunkAcc {
    zz_l: [f32; CHUNK],
    zz_a: [f32; CHUNK],
    abs_y: [f32; CHUNK],
    jac: [f32; CHUNK],
    ln_jac: [f32; CHUNK],
}

/// Constants of one dimension, for `u = ma + sa eps` (advisor's mean and std): the learner's
/// z-score of `u` as `z0 + z1 eps` (`z0 = (ma - ml) / sl`, `z1 = sa / sl`) and the Jacobian's
/// exponent `y = 2 log2(e) u` as `y0 + y1 eps`. The candidate `u` itself is only formed for the
/// one executed.
#[derive(Clone, Copy)]
struct Dim {
    z0: f32,
    z1: f32,
    y0: f32,
    y1: f32,
}

/// `2 log2(e)`: `e^{-2|u|} = 2^{-|y|}` with `y = 2 log2(e) u`.
const TWO_LOG2_E: f32 = 2.0 * std::f32::consts::LOG2_E;

/// Candidate `i`'s pre-tanh coordinate `u = mean_A + std_A eps` from its normal `eps` (the
/// kernel stores the normals).
pub(crate) fn candidate(adv_mean: f32, adv_std: f32, eps: f32) -> f32 {
    adv_std.mul_add(eps, adv_mean)
}

/// The kernel's inner loops, compiled once per instruction set. Each is a separate function
/// (not inlined into the driver) so that the register allocator sees one loop at a time.
trait Isa {
    /// Fills `out` with standard normals.
    ///
    /// # Safety
    /// The CPU must support the instruction set.
    unsafe fn normals(lanes: &mut Lanes, out: &mut [f32]);
    /// Adds the score terms of the candidates whose normals are in `col` to `acc`.
    ///
    /// # Safety
    /// As for `normals`.
    unsafe fn score_column<const MIN: bool>(dim: Dim, col: &[f32], acc: &mut ChunkAcc);
    /// Folds the Jacobian product into its log and resets the product.
    ///
    /// # Safety
    /// As for `normals`.
    unsafe fn fold_jacobian(acc: &mut ChunkAcc, len: usize);
    /// Writes the chunk's scores.
    ///
    /// # Safety
    /// As for `normals`.
    unsafe fn finish<const MIN: bool>(acc: &ChunkAcc, score_l: &mut [f32], score_a: &mut [f32]);
}

macro_rules! isa {
    ($name:ident, $fma:expr, $staged_normals:expr $(, $features:literal)?) => {
        struct $name;
        impl Isa for $name {
            $(#[target_feature(enable = $features)])?
            #[inline(never)]
            unsafe fn normals(lanes: &mut Lanes, out: &mut [f32]) {
                lanes.fill_normals::<{ $fma }, { $staged_normals }>(out)
            }
            $(#[target_feature(enable = $features)])?
            #[inline(never)]
            unsafe fn score_column<const MIN: bool>(dim: Dim, col: &[f32], acc: &mut ChunkAcc) {
                score_column::<{ $fma }, MIN>(dim, col, acc)
            }
            $(#[target_feature(enable = $features)])?
            #[inline(never)]
            unsafe fn fold_jacobian(acc: &mut ChunkAcc, len: usize) {
                for (l, j) in acc.ln_jac[..len].iter_mut().zip(&mut acc.jac[..len]) {
                    *l += ln_pos::<{ $fma }>(*j);
                    *j = 1.0;
                }
            }
            $(#[target_feature(enable = $features)])?
            #[inline(never)]
            unsafe fn finish<const MIN: bool>(
                acc: &ChunkAcc,
                score_l: &mut [f32],
                score_a: &mut [f32],
            ) {
                // 2 sum |u| + 2 sum ln(1 + e^{-2|u|}), with 2 |u| = ln(2) |y|.
                let jac = |i: usize| {
                    fma::<{ $fma }>(acc.abs_y[i], std::f32::consts::LN_2, 2.0 * acc.ln_jac[i])
                };
                for (i, s) in score_l.iter_mut().enumerate() {
                    *s = fma::<{ $fma }>(acc.zz_l[i], -0.5, jac(i));
                }
                if MIN {
                    for (i, s) in score_a.iter_mut().enumerate() {
                        *s = fma::<{ $fma }>(acc.zz_a[i], -0.5, jac(i));
                    }
                }
            }
        }
    };
}

// The third argument stages the normals (`Lanes::fill_normals`): with it the AVX2 build's
// d = 8 query is 1.06-1.08x faster on an AMD EPYC Zen 3 in alternating runs, while the
// AVX-512 build gains nothing on a Zen 5 (results/peers/amd-epyc-zen3-staged-normals).
#[cfg(target_arch = "x86_64")]
isa!(
    Avx512,
    true,
    false,
    "avx512f,avx512bw,avx512dq,avx512vl,avx2,fma"
);
#[cfg(target_arch = "x86_64")]
isa!(Avx2, true, true, "avx2,fma");
isa!(Portable, PORTABLE_FMA, false);

/// The `W`-lane block of `s` at `b`.
#[inline(always)]
fn lanes_at(s: &mut [f32], b: usize) -> &mut [f32; W] {
    (&mut s[b..b + W]).try_into().unwrap()
}

#[inline(always)]
fn score_column<const FMA: bool, const MIN: bool>(dim: Dim, col: &[f32], acc: &mut ChunkAcc) {
    let Dim { z0, z1, y0, y1 } = dim;
    for b in (0..col.len()).step_by(W) {
        let e: [f32; W] = col[b..b + W].try_into().unwrap();
        let zl = lanes_at(&mut acc.zz_l, b);
        for j in 0..W {
            let z = fma::<FMA>(e[j], z1, z0);
            zl[j] = fma::<FMA>(z, z, zl[j]);
        }
        let (ay, jc) = (lanes_at(&mut acc.abs_y, b), lanes_at(&mut acc.jac, b));
        for j in 0..W {
            let a = fma::<FMA>(e[j], y1, y0).abs();
            ay[j] += a;
            // 1 + e^{-2|u|} = 1 + 2^{-|y|}
            jc[j] *= one_plus_exp2_le0::<FMA>(-a);
        }
        if MIN {
            // The advisor's z-score of its own sample is eps.
            let za = lanes_at(&mut acc.zz_a, b);
            for j in 0..W {
                za[j] = fma::<FMA>(e[j], e[j], za[j]);
            }
        }
    }
}

/// # Safety
/// `I`'s instruction set must be supported by the CPU.
unsafe fn draw_impl<I: Isa, const MIN: bool>(
    lanes: &mut Lanes,
    q: &Query,
    cand: &mut [f32],
    score_l: &mut [f32],
    score_a: &mut [f32],
) {
    let n_pad = score_l.len();
    let d = q.adv_mean.len();
    let mut acc = ChunkAcc {
        zz_l: [0.0; CHUNK],
        zz_a: [0.0; CHUNK],
        abs_y: [0.0; CHUNK],
        jac: [1.0; CHUNK],
        ln_jac: [0.0; CHUNK],
    };
    let mut c0 = 0;
    while c0 < n_pad {
        // Chunk [c0, c0 + len): len is a multiple of 2W since n_pad and CHUNK are.
        let len = CHUNK.min(n_pad - c0);
        acc.zz_l.fill(0.0);
        acc.zz_a.fill(0.0);
        acc.abs_y.fill(0.0);
        acc.ln_jac.fill(0.0);
        for k0 in (0..d).step_by(JAC_GROUP) {
            for k in k0..d.min(k0 + JAC_GROUP) {
                let (ma, sa, il) = (q.adv_mean[k], q.adv_std[k], q.learner_inv_std[k]);
                let dim = Dim {
                    z0: (ma - q.learner_mean[k]) * il,
                    z1: sa * il,
                    y0: TWO_LOG2_E * ma,
                    y1: TWO_LOG2_E * sa,
                };
                let col = &mut cand[k * n_pad + c0..k * n_pad + c0 + len];
                // SAFETY: the caller's.
                unsafe {
                    // The column's standard normals first (a tight loop with much independent
                    // work), then their score terms.
                    I::normals(lanes, col);
                    I::score_column::<MIN>(dim, col, &mut acc);
                }
            }
            // SAFETY: the caller's.
            unsafe { I::fold_jacobian(&mut acc, len) };
        }
        let sa: &mut [f32] = if MIN {
            &mut score_a[c0..c0 + len]
        } else {
            &mut []
        };
        // SAFETY: the caller's.
        unsafe { I::finish::<MIN>(&acc, &mut score_l[c0..c0 + len], sa) };
        c0 += len;
    }
}

/// The maximum of `xs` (whose length is a multiple of `W`), ignoring NaNs; `-inf` if empty or
/// all NaN.
pub(crate) fn max(xs: &[f32]) -> f32 {
    let mut acc = [f32::NEG_INFINITY; W];
    for c in xs.chunks_exact(W) {
        for j in 0..W {
            acc[j] = acc[j].max(c[j]);
        }
    }
    let mut m = xs
        .chunks_exact(W)
        .remainder()
        .iter()
        .fold(f32::NEG_INFINITY, |a, &b| a.max(b));
    for a in acc {
        m = m.max(a);
    }
    m
}

/// The acceptance scan: for `i = 0, 1, ..., n - 1` in order, with `u_i ~ U[0, 1)` drawn from
/// `lanes` (one fresh uniform per candidate, `W` at a time), accept the first `i` whose
/// possibility `p_i = exp(log_p_i)` exceeds `u_i`, where `log_p_i = score_l[i] - max_l`, or for
/// `min`, `min(0, (score_l[i] - max_l) - (score_a[i] - max_a))`. A `log_p_i` of `-inf` (p = 0)
/// or NaN is never accepted. The slices are at least `n` rounded up to `W` long.
pub(crate) fn scan(
    level: Level,
    lanes: &mut Lanes,
    n: usize,
    score_l: &[f32],
    max_l: f32,
    score_a: Option<(&[f32], f32)>,
) -> Option<usize> {
    let n_blocks = n.div_ceil(W);
    assert!(score_l.len() >= n_blocks * W);
    match score_a {
        None => match level {
            #[cfg(target_arch = "x86_64")]
            Level::Avx512 | Level::Avx2 => unsafe {
                scan_fma::<false>(lanes, n, score_l, max_l, &[], 0.0)
            },
            _ => scan_impl::<PORTABLE_FMA, false>(lanes, n, score_l, max_l, &[], 0.0),
        },
        Some((score_a, max_a)) => {
            assert!(score_a.len() >= n_blocks * W);
            match level {
                #[cfg(target_arch = "x86_64")]
                Level::Avx512 | Level::Avx2 => unsafe {
                    scan_fma::<true>(lanes, n, score_l, max_l, score_a, max_a)
                },
                _ => scan_impl::<PORTABLE_FMA, true>(lanes, n, score_l, max_l, score_a, max_a),
            }
        }
    }
}

/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn scan_fma<const MIN: bool>(
    lanes: &mut Lanes,
    n: usize,
    score_l: &[f32],
    max_l: f32,
    score_a: &[f32],
    max_a: f32,
) -> Option<usize> {
    scan_impl::<true, MIN>(lanes, n, score_l, max_l, score_a, max_a)
}

#[inline(always)]
fn scan_impl<const FMA: bool, const MIN: bool>(
    lanes: &mut Lanes,
    n: usize,
    score_l: &[f32],
    max_l: f32,
    score_a: &[f32],
    max_a: f32,
) -> Option<usize> {
    for b in (0..n).step_by(W) {
        let x = lanes.next();
        let mut hits = 0u32;
        for j in 0..W {
            let mut lp = score_l[b + j] - max_l;
            if MIN {
                let r = lp - (score_a[b + j] - max_a);
                // min(0, r), keeping a NaN a NaN.
                lp = if r > 0.0 { 0.0 } else { r };
            }
            let accept = lp > f32::NEG_INFINITY && exp_le0::<FMA>(lp) > uniform01(x[j]);
            hits |= u32::from(accept && b + j < n) << j;
        }
        if hits != 0 {
            return Some(b + hits.trailing_zeros() as usize);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    fn query<'a>(am: &'a [f32], astd: &'a [f32], lm: &'a [f32], linv: &'a [f32]) -> Query<'a> {
        Query {
            adv_mean: am,
            adv_std: astd,
            learner_mean: lm,
            learner_inv_std: linv,
        }
    }

    /// Runs the kernel at `level` on a fixed query; returns candidates and both scores.
    fn run(level: Level, d: usize, n_pad: usize, seed: u64) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let am: Vec<f32> = (0..d).map(|k| 0.3 * k as f32 - 1.0).collect();
        let als: Vec<f32> = (0..d).map(|k| -0.7 + 0.2 * k as f32).collect();
        let astd: Vec<f32> = als.iter().map(|l| l.exp()).collect();
        let ainv: Vec<f32> = als.iter().map(|l| (-l).exp()).collect();
        let lm: Vec<f32> = (0..d).map(|k| 0.5 - 0.1 * k as f32).collect();
        let linv: Vec<f32> = (0..d).map(|k| (0.5 - 0.1 * k as f32).exp()).collect();
        let q = query(&am, &astd, &lm, &linv);
        let mut cand = vec![0.0; d * n_pad];
        let (mut sl, mut sa) = (vec![0.0; n_pad], vec![0.0; n_pad]);
        let mut lanes = Lanes::seed_from_u64(seed);
        draw_and_score(level, &mut lanes, &q, &mut cand, &mut sl, Some(&mut sa));
        let mut lanes = Lanes::seed_from_u64(seed);
        let mut sl2 = vec![0.0; n_pad];
        let mut cand2 = vec![0.0; d * n_pad];
        draw_and_score(level, &mut lanes, &q, &mut cand2, &mut sl2, None);
        // The sampled and the min variants draw the same candidates and learner scores.
        assert_eq!(cand, cand2);
        assert_eq!(sl, sl2);
        // Scores against an f64 evaluation of the same candidates.
        for i in 0..n_pad {
            let (mut want_l, mut want_a) = (0.0f64, 0.0f64);
            for k in 0..d {
                let u = f64::from(candidate(am[k], astd[k], cand[k * n_pad + i]));
                let zl = (u - f64::from(lm[k])) * f64::from(linv[k]);
                let za = (u - f64::from(am[k])) * f64::from(ainv[k]);
                // 2 log cosh u + 2 ln 2, as the kernel drops the constant.
                let jac = 2.0 * (u.abs() + (-2.0 * u.abs()).exp().ln_1p());
                want_l += -0.5 * zl * zl + jac;
                want_a += -0.5 * za * za + jac;
            }
            let tol = |w: f64| 2e-6 * (1.0 + w.abs()) * d as f64;
            assert!(
                (f64::from(sl[i]) - want_l).abs() < tol(want_l),
                "{i}: {} vs {want_l}",
                sl[i]
            );
            assert!(
                (f64::from(sa[i]) - want_a).abs() < tol(want_a),
                "{i}: {} vs {want_a}",
                sa[i]
            );
        }
        (cand, sl, sa)
    }

    #[test]
    fn kernel_scores_match_f64_log_density_at_every_level() {
        for level in Level::available() {
            for (d, n_pad) in [(1, 32), (3, 64), (8, 4096), (70, 96)] {
                run(level, d, n_pad, 7);
            }
        }
    }

    #[test]
    fn a_forced_level_is_honoured_only_where_the_cpu_has_it() {
        assert_eq!(Level::forced("portable"), Ok(Level::Portable));
        let err = Level::forced("avx9").unwrap_err();
        assert!(err.contains("not a kernel level"), "{err}");
        for level in Level::ALL {
            match Level::forced(level.name()) {
                Ok(l) => assert_eq!(l, level),
                Err(e) => {
                    assert!(!level.missing_features().is_empty(), "{e}");
                    assert!(e.contains("this CPU lacks"), "{e}");
                    eprintln!("{} cannot be forced here: {e}", level.name());
                }
            }
        }
        // The selected level is one the tests run, and nothing above it is.
        let available = Level::available();
        assert_eq!(available[0], Level::detect());
        assert_eq!(available.last(), Some(&Level::Portable));
    }

    #[test]
    fn avx512_and_avx2_builds_are_bit_identical_and_portable_is_close() {
        let levels = Level::available();
        let (d, n_pad) = (6, 1024);
        let results: Vec<_> = levels.iter().map(|&l| run(l, d, n_pad, 99)).collect();
        for (l, r) in levels.iter().zip(&results) {
            if *l != Level::Portable || PORTABLE_FMA {
                assert_eq!(r, &results[0], "{l:?} differs from {:?}", levels[0]);
            } else {
                for (a, b) in r.0.iter().zip(&results[0].0) {
                    assert!((a - b).abs() <= 1e-5 * (1.0 + b.abs()), "{a} vs {b}");
                }
            }
        }
        eprintln!("levels checked: {levels:?}");
    }

    #[test]
    fn scan_accept_index_is_geometric_for_constant_possibility() {
        // All p_i = 0.2 (score -ln 5 below the max, which is placed beyond the scanned range),
        // so the accepted index is Geometric(0.2) truncated at n: chi-square on 0..=14 + tail.
        for level in Level::available() {
            let n = 200;
            let mut s = vec![-(5.0f32.ln()); 224];
            s[210] = 0.0; // the max, past n
            let mut lanes = Lanes::seed_from_u64(5);
            let draws = 40_000;
            let mut counts = [0usize; 16];
            let mut none = 0;
            for _ in 0..draws {
                match scan(level, &mut lanes, n, &s, 0.0, None) {
                    Some(i) => counts[i.min(15)] += 1,
                    None => none += 1,
                }
            }
            assert_eq!(none, 0, "0.8^200 is 4e-20");
            let mut chi2 = 0.0;
            for (i, &c) in counts.iter().enumerate() {
                let p = if i < 15 {
                    0.2 * 0.8f64.powi(i as i32)
                } else {
                    0.8f64.powi(15)
                };
                let e = p * draws as f64;
                chi2 += (c as f64 - e).powi(2) / e;
            }
            // 15 degrees of freedom: P(chi2 > 37.7) = 0.001.
            assert!(chi2 < 37.7, "{level:?}: chi2 {chi2}, counts {counts:?}");
        }
    }

    #[test]
    fn scan_never_accepts_zero_or_nan_possibility_and_respects_n() {
        for level in Level::available() {
            let mut lanes = Lanes::seed_from_u64(6);
            let mut s = vec![f32::NEG_INFINITY; 64];
            s[40] = f32::NAN;
            s[50] = 0.0; // p = 1, but beyond n = 45
            for _ in 0..1000 {
                assert_eq!(scan(level, &mut lanes, 45, &s, 0.0, None), None);
            }
            s[44] = 0.0;
            assert_eq!(scan(level, &mut lanes, 45, &s, 0.0, None), Some(44));
            // min: log p = min(0, l - a); a candidate the advisor rates above its max is capped at
            // p = 1 and NaN differences are rejected.
            let l = vec![0.0f32; 32];
            let mut a = vec![f32::NEG_INFINITY; 32];
            a[3] = 5.0;
            let got = scan(level, &mut lanes, 32, &l, 0.0, Some((&a, 0.0)));
            assert_eq!(got, Some(0), "l - a = +inf is capped at p = 1");
            let a = vec![1.0f32; 32];
            let l = vec![-60.0f32; 32];
            // p = e^-61 per candidate: accepted only if u_i = 0 exactly (2^-24 each).
            assert_eq!(scan(level, &mut lanes, 32, &l, 0.0, Some((&a, 1.0))), None);
        }
    }

    #[test]
    fn max_ignores_nan_and_handles_remainders() {
        let mut xs = vec![f32::NEG_INFINITY; 35];
        assert_eq!(max(&xs), f32::NEG_INFINITY);
        xs[34] = -3.0;
        xs[2] = f32::NAN;
        assert_eq!(max(&xs), -3.0);
        xs[17] = 4.0;
        assert_eq!(max(&xs), 4.0);
        assert_eq!(max(&[]), f32::NEG_INFINITY);
    }
}
