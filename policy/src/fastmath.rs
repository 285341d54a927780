//! Lane-parallel building blocks of the intersection kernel (`crate::kernel`): a generator of
//! `W` independent xoshiro128+ streams, the Box–Muller normal transform and the polynomial
//! `ln`, `exp`, `sin` and `cos` it needs, each restricted to the domain the kernel uses.
//!
//! Everything here is written as scalar code over `[T; W]` arrays in plain loops, with no
//! branches inside a lane, so that LLVM vectorises it for whatever target features the calling
//! function is compiled with (AVX-512, AVX2 or the portable baseline, see `crate::kernel`). The
//! `FMA` parameter chooses fused multiply-adds (`f32::mul_add`), which the caller only sets when
//! the CPU has them: without hardware FMA, `mul_add` is a slow library call.
//!
//! Accuracy (checked by the tests at the bottom against `f64` references):
//! `ln_pos` 2 ulp relative on positive normal floats, `exp_le0` 2 ulp relative on [-87, 0],
//! `sin`/`cos` of the Box–Muller angle 1e-7 absolute. The `exp`, `sin` and `cos` polynomials are
//! Cephes' (S. Moshier) single-precision minimax fits; `ln`'s is our lower-degree refit (`LN_P`)
//! and `2^y`'s our degree-5 fit.

// Lane loops index several arrays by the lane number: the idiom LLVM vectorises best.
#![allow(clippy::needless_range_loop)]

/// Lanes per vector: 16 `f32` fill one AVX-512 register (two AVX2 registers). The AVX2 build
/// runs the same 16 lanes: running the normals' lanes 8 at a time (one register each, a
/// quarter of the stack accesses) measured slower, 0.92x in the median of 10 alternating runs
/// of `sampled` and `min` at d = 8 (forced AVX2 on an AMD EPYC Zen 5), and the scores' loops
/// at 8 lanes made LLVM vectorise across blocks instead (0.60-0.72x in three alternating runs).
pub const W: usize = 16;

/// `a * b + c`, fused when `FMA`.
#[inline(always)]
pub fn fma<const FMA: bool>(a: f32, b: f32, c: f32) -> f32 {
    if FMA { a.mul_add(b, c) } else { a * b + c }
}

/// `P` of `ln(1 + f) = f - f^2 / 2 + f^3 P(f)` on `f` in [sqrt(1/2) - 1, sqrt(2) - 1], highest
/// degree first: a degree-6 minimax fit (Lawson's algorithm on the relative error of the log,
/// 3.1e-8 = 0.26 ulp before rounding), two terms fewer than Cephes' degree 8 (0.006 ulp), which
/// is more than f32 can hold.
const LN_P: [f32; 7] = [
    0.087_004_72,
    -0.142_675_44,
    0.149_147_81,
    -0.165_775_79,
    0.199_630_62,
    -0.250_013_38,
    0.333_339_1,
];

/// Natural log of a positive, normal, finite `x` (no checks: the kernel only passes values in
/// [2^-32, 1] and [1, 2^64]). `x = m 2^e` with `m` in [sqrt(1/2), sqrt(2)), then Cephes' `logf`
/// scheme: the polynomial `LN_P` in `f = m - 1` and `e ln 2` in two parts.
#[inline(always)]
pub fn ln_pos<const FMA: bool>(x: f32) -> f32 {
    // Offsetting the bits by those of sqrt(1/2) puts the mantissa in [sqrt(1/2), sqrt(2)).
    let t = x.to_bits().wrapping_sub(0x3f35_04f3);
    let e = ((t as i32) >> 23) as f32;
    let m = f32::from_bits((t & 0x007f_ffff).wrapping_add(0x3f35_04f3));
    let f = m - 1.0;
    let z = f * f;
    let mut p = LN_P[0];
    for &c in &LN_P[1..] {
        p = fma::<FMA>(p, f, c);
    }
    let mut y = p * f * z;
    y = fma::<FMA>(e, -2.121_944_4e-4, y);
    y = fma::<FMA>(z, -0.5, y);
    fma::<FMA>(e, 0.693_359_4, f + y)
}

/// `-ln x` for `x` in (0, 1] (half Box–Muller's squared radius): the same reduction and
/// polynomial as `ln_pos`, rearranged as `-ln x = -e ln 2 - f + f^2 (1/2 - f P(f))`.
#[inline(always)]
pub fn neg_ln<const FMA: bool>(x: f32) -> f32 {
    let t = x.to_bits().wrapping_sub(0x3f35_04f3);
    let e = ((t as i32) >> 23) as f32;
    let m = f32::from_bits((t & 0x007f_ffff).wrapping_add(0x3f35_04f3));
    let f = m - 1.0;
    let z = f * f;
    // -P(f): the coefficients negated.
    let mut p = -LN_P[0];
    for &c in &LN_P[1..] {
        p = fma::<FMA>(p, f, -c);
    }
    let w = fma::<FMA>(p, f, 0.5);
    let a = fma::<FMA>(e, -std::f32::consts::LN_2, -f);
    fma::<FMA>(z, w, a)
}

/// `exp(x)` for `x <= 0` (no checks): `x` is clamped to -87 (so the result stays a normal
/// float, at least 1.6e-38); then `x = k ln 2 + r`, `|r| <= ln 2 / 2`, Cephes' `expf` polynomial for `e^r`
/// and `2^k` put into the exponent bits.
#[inline(always)]
pub fn exp_le0<const FMA: bool>(x: f32) -> f32 {
    const MAGIC: f32 = 12_582_912.0; // 1.5 * 2^23: adding it rounds to an integer
    let x = x.max(-87.0);
    let kf = fma::<FMA>(x, std::f32::consts::LOG2_E, MAGIC);
    let k_bits = kf.to_bits().wrapping_sub(MAGIC.to_bits()); // k as a two's-complement int
    let k = kf - MAGIC;
    let r = fma::<FMA>(k, -0.693_359_4, x);
    let r = fma::<FMA>(k, 2.121_944_4e-4, r);
    let mut p = 1.987_569_1e-4;
    p = fma::<FMA>(p, r, 1.398_199_9e-3);
    p = fma::<FMA>(p, r, 8.333_452e-3);
    p = fma::<FMA>(p, r, 4.166_579_6e-2);
    p = fma::<FMA>(p, r, 1.666_666_5e-1);
    p = fma::<FMA>(p, r, 5e-1);
    let y = fma::<FMA>(p, r * r, r) + 1.0;
    y * f32::from_bits(k_bits.wrapping_add(127) << 23)
}

/// `2^y` for `y <= 0` (no checks), cheaper and less accurate than `exp_le0`: `y` is clamped to
/// -126, split as `k + f` with `k` the nearest integer and `|f| <= 1/2`, and `2^f` is a degree-5
/// minimax polynomial (relative error 9.2e-8 before rounding). The kernel uses it for the
/// Jacobian factors `1 + e^{-2|u|}`, where it is added to 1.
#[cfg(test)]
#[inline(always)]
pub fn exp2_le0<const FMA: bool>(y: f32) -> f32 {
    let (p, scale) = exp2_parts::<FMA>(y);
    p * scale
}

/// `1 + 2^y` for `y <= 0`, as `exp2_le0` with the addition fused.
#[inline(always)]
pub fn one_plus_exp2_le0<const FMA: bool>(y: f32) -> f32 {
    let (p, scale) = exp2_parts::<FMA>(y);
    fma::<FMA>(p, scale, 1.0)
}

/// `2^f` and `2^k` of `y = k + f` (`exp2_le0`).
#[inline(always)]
#[allow(clippy::approx_constant)] // the linear coefficient is a minimax fit, not ln 2
fn exp2_parts<const FMA: bool>(y: f32) -> (f32, f32) {
    // 1.5 * 2^23 + 127: adding it rounds to an integer and leaves k + 127 in the low bits.
    const MAGIC: f32 = 12_583_039.0;
    let y = y.max(-126.0);
    let kf = y + MAGIC;
    let f = y - (kf - MAGIC);
    let mut p = 1.326_472_7e-3;
    p = fma::<FMA>(p, f, 9.671513e-3);
    p = fma::<FMA>(p, f, 5.550_733_7e-2);
    p = fma::<FMA>(p, f, 2.402_224_2e-1);
    p = fma::<FMA>(p, f, 6.93147e-1);
    p = fma::<FMA>(p, f, 1.0);
    (p, f32::from_bits(kf.to_bits() << 23))
}

/// `(sin phi, cos phi)` for `|phi| <= pi / 4`, Cephes' `sinf`/`cosf` polynomials.
#[inline(always)]
fn sincos_octant<const FMA: bool>(phi: f32) -> (f32, f32) {
    let z = phi * phi;
    let mut s = -1.951_529_6e-4;
    s = fma::<FMA>(s, z, 8.332_161e-3);
    s = fma::<FMA>(s, z, -1.666_665_5e-1);
    let s = fma::<FMA>(s * z, phi, phi);
    let mut c = 2.443_315_7e-5;
    c = fma::<FMA>(c, z, -1.388_731_6e-3);
    c = fma::<FMA>(c, z, 4.166_664_6e-2);
    let c = fma::<FMA>(c * z, z, fma::<FMA>(z, -0.5, 1.0));
    (s, c)
}

/// `sqrt(2) (cos psi, sin psi)` for a uniform angle `psi` given by 32 random bits: the low 30
/// bits, read as a signed number `r`, give `delta = (r + 1/2) pi / 2^31` in [-pi/4, pi/4)
/// and `psi0 = pi/4 + delta` in (0, pi/2); bits 31 and 30 flip the signs of the two coordinates (reflections of the quarter
/// circle onto the other three). Then `sqrt(2) cos psi0 = cos delta - sin delta` and
/// `sqrt(2) sin psi0 = cos delta + sin delta`, so only `|delta| <= pi/4` needs polynomials. As
/// `x` runs over all 2^32 values, `psi` visits the 2^32 midpoints `(j + 1/2) 2 pi / 2^32` of the
/// circle once each (up to the f32 rounding of `delta`).
#[inline(always)]
pub fn circle_point<const FMA: bool>(x: u32) -> (f32, f32) {
    // (r + 1/2) pi / 2^31 for the signed 30-bit r: the half step makes the set of angles
    // symmetric under the reflections.
    const STEP: f32 = std::f32::consts::FRAC_PI_4 / 2_147_483_648.0;
    let delta = fma::<FMA>(((x << 2) as i32) as f32, STEP, 2.0 * STEP);
    let (s, c) = sincos_octant::<FMA>(delta);
    let (a, b) = (c - s, c + s);
    let a = f32::from_bits(a.to_bits() ^ (x & 0x8000_0000));
    let b = f32::from_bits(b.to_bits() ^ ((x << 1) & 0x8000_0000));
    (a, b)
}

/// The angle `circle_point` stands for, in f64 (for tests).
#[cfg(test)]
fn circle_angle(x: u32) -> f64 {
    use std::f64::consts::{FRAC_PI_4, PI};
    let psi0 = FRAC_PI_4 + FRAC_PI_4 * (f64::from((x << 2) as i32) + 2.0) / 2_147_483_648.0;
    // Flip the cosine's sign: psi -> pi - psi; the sine's: psi -> -psi.
    let psi = if x & 0x8000_0000 != 0 {
        PI - psi0
    } else {
        psi0
    };
    if x & 0x4000_0000 != 0 { -psi } else { psi }
}

/// Uniform in (0, 1] from 31 random bits, `(k + 1/2) 2^-31` rounded to `f32`: fine near 0, so
/// that Box–Muller's radius reaches 6.66 (the mass of the standard normal beyond that is 3e-11).
#[inline(always)]
fn uniform_open0<const FMA: bool>(x: u32) -> f32 {
    fma::<FMA>(
        (x >> 1) as i32 as f32,
        1.0 / (1u64 << 31) as f32,
        1.0 / (1u64 << 32) as f32,
    )
}

/// Box–Muller: two independent standard normals from two 32-bit uniforms.
#[inline(always)]
pub fn box_muller<const FMA: bool>(x1: u32, x2: u32) -> (f32, f32) {
    let r = box_muller_radius::<FMA>(x1);
    let (a, b) = circle_point::<FMA>(x2);
    (r * a, r * b)
}

/// Box–Muller's radius over `sqrt(2)`, `sqrt(-ln u1)`, from the 32 bits of `u1`
/// (`circle_point` carries the `sqrt(2)`).
#[inline(always)]
fn box_muller_radius<const FMA: bool>(x1: u32) -> f32 {
    // No guard before the root: neg_ln is >= 0 on (0, 1]. Its last step is fma(z, w, a) with
    // z = f^2, w = 1/2 - f P(f) > 0 and a = -e ln 2 - f >= 0 (e = 0 only for f <= 0), and the
    // test checks every float in [1/2, 1].
    neg_ln::<FMA>(uniform_open0::<FMA>(x1)).sqrt()
}

/// Uniform in [0, 1) on the grid `k 2^-24`, as `rand` makes an `f32` from 32 bits.
#[inline(always)]
pub fn uniform01(x: u32) -> f32 {
    (x >> 8) as f32 * (1.0 / (1u32 << 24) as f32)
}

/// SplitMix64, to expand one seed into the lanes' states (as `rand`'s `seed_from_u64` does).
fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// `W` independent xoshiro128+ generators (Blackman and Vigna), one per lane, stored
/// structure-of-arrays. Lane `j`'s state is the little-endian 128 bits of SplitMix64 outputs
/// `2j` and `2j + 1` from the seed, so lane `j` equals `rand_xoshiro::Xoshiro128Plus` seeded
/// `from_seed` with those bytes (a test checks it bit for bit).
///
/// Why `+` rather than `++`: its output is one addition instead of three operations, which is
/// 5% of a `sampled` query at d = 8. Its weakness is linear dependence in the lowest bits
/// (the authors recommend it for floating-point numbers, which use the upper ones). Here the
/// lowest bits only reach the last mantissa bits of a Box–Muller angle and of its radius's
/// uniform `u1`; they set leading bits of `u1` only below 2^-27 (radii beyond 6.1, 7e-9 of the
/// pairs). The scan's uniforms use the top 24 bits.
#[derive(Clone, Debug)]
pub struct Lanes {
    s: [[u32; W]; 4],
}

impl Lanes {
    pub fn seed_from_u64(seed: u64) -> Self {
        let mut sm = seed;
        let mut s = [[0u32; W]; 4];
        for j in 0..W {
            let (a, b) = (splitmix64(&mut sm), splitmix64(&mut sm));
            s[0][j] = a as u32;
            s[1][j] = (a >> 32) as u32;
            s[2][j] = b as u32;
            s[3][j] = (b >> 32) as u32;
            if a == 0 && b == 0 {
                s[0][j] = 1; // xoshiro's one forbidden state; unreachable in practice
            }
        }
        Self { s }
    }

    /// One output of every lane.
    #[inline(always)]
    pub fn next(&mut self) -> [u32; W] {
        let [s0, s1, s2, s3] = &mut self.s;
        let mut out = [0u32; W];
        for j in 0..W {
            out[j] = s0[j].wrapping_add(s3[j]);
            let t = s1[j] << 9;
            s2[j] ^= s0[j];
            s3[j] ^= s1[j];
            s1[j] ^= s2[j];
            s0[j] ^= s3[j];
            s2[j] ^= t;
            s3[j] = s3[j].rotate_left(11);
        }
        out
    }

    /// Fills `out` (whose length is a multiple of `2 W`) with independent standard normals:
    /// each Box–Muller step makes `2 W`, the cosines into the first `W`, the sines after them.
    ///
    /// `STAGED` makes them in three passes over `out`: the random bits, the radii, then the
    /// points on the circle times the radii, each pass a loop of short, independent
    /// iterations (which build uses it, and why, is at `isa!` in kernel.rs). The numbers are
    /// the same either way.
    #[inline(always)]
    pub fn fill_normals<const FMA: bool, const STAGED: bool>(&mut self, out: &mut [f32]) {
        debug_assert_eq!(out.len() % (2 * W), 0);
        if !STAGED {
            for pair in out.chunks_exact_mut(2 * W) {
                let (x1, x2) = (self.next(), self.next());
                let (lo, hi) = pair.split_at_mut(W);
                for j in 0..W {
                    let (a, b) = box_muller::<FMA>(x1[j], x2[j]);
                    lo[j] = a;
                    hi[j] = b;
                }
            }
            return;
        }
        for pair in out.chunks_exact_mut(2 * W) {
            let (x1, x2) = (self.next(), self.next());
            let (lo, hi) = pair.split_at_mut(W);
            for j in 0..W {
                lo[j] = f32::from_bits(x1[j]);
                hi[j] = f32::from_bits(x2[j]);
            }
        }
        for pair in out.chunks_exact_mut(2 * W) {
            for x in &mut pair[..W] {
                *x = box_muller_radius::<FMA>(x.to_bits());
            }
        }
        for pair in out.chunks_exact_mut(2 * W) {
            let (lo, hi) = pair.split_at_mut(W);
            for j in 0..W {
                let (a, b) = circle_point::<FMA>(hi[j].to_bits());
                let r = lo[j];
                lo[j] = r * a;
                hi[j] = r * b;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Relative error in units of f32 epsilon.
    fn ulps(got: f32, want: f64) -> f64 {
        ((f64::from(got) - want) / want.abs().max(f64::MIN_POSITIVE)).abs()
            / f64::from(f32::EPSILON)
    }

    /// Deterministic spread of test points: every `step`-th bit pattern of an f32 range.
    /// (`0 <= lo < hi`; negate the items for a negative range.)
    fn float_range(lo: f32, hi: f32, count: u32) -> impl Iterator<Item = f32> {
        assert!(0.0 <= lo && lo < hi);
        let (a, b) = (lo.to_bits(), hi.to_bits());
        let step = ((b - a) / count).max(1);
        (a..=b).step_by(step as usize).map(f32::from_bits)
    }

    #[test]
    fn ln_pos_is_within_2_ulp_of_f64_ln_over_the_kernels_domain() {
        for fma_on in [false, true] {
            let mut worst = 0.0f64;
            // [2^-32, 2^64]: Box–Muller's uniforms and the per-candidate Jacobian products.
            for x in float_range(2.0f32.powi(-32), 2.0f32.powi(64), 3_000_000) {
                let got = if fma_on {
                    ln_pos::<true>(x)
                } else {
                    ln_pos::<false>(x)
                };
                let want = f64::from(x).ln();
                // Near x = 1 the result is near 0: measure the error against ulp(x - 1) there.
                let err = if want.abs() < 0.5 {
                    (f64::from(got) - want).abs()
                        / (f64::from(f32::EPSILON) * want.abs().max(1e-30))
                } else {
                    ulps(got, want)
                };
                worst = worst.max(err);
            }
            assert!(worst < 2.0, "fma {fma_on}: ln worst {worst} ulp");
            // -ln x on Box–Muller's (0, 1]: relative error, and 0 at 1.
            let mut worst = 0.0f64;
            for x in float_range(2.0f32.powi(-32), 1.0, 3_000_000) {
                let got = if fma_on {
                    neg_ln::<true>(x)
                } else {
                    neg_ln::<false>(x)
                };
                assert!(got >= 0.0, "{x}");
                let want = -f64::from(x).ln();
                if want > 0.0 {
                    worst = worst.max(ulps(got, want));
                }
            }
            assert!(worst < 2.5, "fma {fma_on}: -2 ln worst {worst} ulp");
        }
        assert_eq!(ln_pos::<true>(1.0), 0.0);
        assert_eq!(neg_ln::<true>(1.0), 0.0);
        // Box–Muller takes the root of neg_ln unguarded: every float in [1/2, 1], where the
        // result is smallest, gives a non-negative value.
        for bits in 0.5f32.to_bits()..=1.0f32.to_bits() {
            let x = f32::from_bits(bits);
            assert!(neg_ln::<true>(x) >= 0.0 && neg_ln::<false>(x) >= 0.0, "{x}");
        }
    }

    #[test]
    fn exp_le0_is_within_2_ulp_of_f64_exp_on_minus_87_to_0() {
        for fma_on in [false, true] {
            let mut worst = 0.0f64;
            for x in float_range(1e-45, 87.0, 2_000_000).map(|x| -x) {
                let got = if fma_on {
                    exp_le0::<true>(x)
                } else {
                    exp_le0::<false>(x)
                };
                worst = worst.max(ulps(got, f64::from(x).exp()));
            }
            assert!(worst < 2.0, "fma {fma_on}: exp worst {worst} ulp");
        }
        assert_eq!(exp_le0::<true>(0.0), 1.0);
        assert_eq!(exp_le0::<true>(-0.0), 1.0);
        // Below -87 (and -inf) it stays at e^-87: positive, normal, finite.
        for x in [-88.0f32, -1e30, f32::NEG_INFINITY] {
            let y = exp_le0::<true>(x);
            assert!(y > 0.0 && y.is_normal() && y < 2e-38, "{x} -> {y}");
        }
    }

    #[test]
    fn exp2_le0_is_within_3_ulp_of_f64_on_minus_126_to_0() {
        for fma_on in [false, true] {
            let mut worst = 0.0f64;
            let ys = float_range(1e-45, 126.0, 2_000_000).map(|y| -y);
            for y in ys.chain([0.0, -0.5, -1.0, -125.5]) {
                let got = if fma_on {
                    exp2_le0::<true>(y)
                } else {
                    exp2_le0::<false>(y)
                };
                worst = worst.max(ulps(got, 2f64.powf(f64::from(y))));
            }
            assert!(worst < 3.0, "fma {fma_on}: exp2 worst {worst} ulp");
        }
        assert_eq!(exp2_le0::<true>(0.0), 1.0);
        for y in [
            0.0f32, -1e-9, -0.3, -1.0, -7.5, -24.0, -60.0, -126.0, -200.0,
        ] {
            let want = 1.0 + 2f64.powf(f64::from(y.max(-126.0)));
            for got in [one_plus_exp2_le0::<true>(y), one_plus_exp2_le0::<false>(y)] {
                assert!(ulps(got, want) <= 1.0, "{y}: {got} vs {want}");
            }
        }
        for y in [-127.0f32, -1e30, f32::NEG_INFINITY] {
            let v = exp2_le0::<true>(y);
            assert!(v > 0.0 && v.is_normal() && v < 1.2e-38, "{y} -> {v}");
        }
    }

    #[test]
    fn circle_point_matches_f64_cos_and_sin_of_its_angle() {
        let mut worst = 0.0f64;
        let mut check = |x: u32| {
            let a = circle_angle(x);
            let (want_c, want_s) = (2f64.sqrt() * a.cos(), 2f64.sqrt() * a.sin());
            for (c, s) in [circle_point::<true>(x), circle_point::<false>(x)] {
                worst = worst
                    .max((f64::from(c) - want_c).abs())
                    .max((f64::from(s) - want_s).abs());
            }
        };
        // Every 4093rd input plus the edges of the quarters and of delta's range.
        for e in [
            0u32,
            1,
            1 << 29,
            (1 << 29) - 1,
            1 << 30,
            3 << 30,
            u32::MAX,
            1 << 31,
        ] {
            check(e);
        }
        let mut x = 0u32;
        while let Some(next) = x.checked_add(4093) {
            check(next);
            x = next;
        }
        assert!(worst < 2.5e-7, "worst abs error {worst}");
        // The angles of 2^16 evenly spread inputs cover the circle uniformly: each of 64 arcs
        // gets exactly 1024.
        let mut arcs = [0u32; 64];
        for i in 0..(1u32 << 16) {
            let a = circle_angle(i << 16).rem_euclid(std::f64::consts::TAU);
            arcs[((a / std::f64::consts::TAU * 64.0) as usize).min(63)] += 1;
        }
        assert!(arcs.iter().all(|&c| c == 1024), "{arcs:?}");
    }

    #[test]
    fn box_muller_extremes_are_finite_and_bounded() {
        for x1 in [0u32, 1, 2, 3, u32::MAX, u32::MAX - 1, 1 << 31] {
            for x2 in [0u32, 1 << 30, u32::MAX, 12345] {
                let (a, b) = box_muller::<true>(x1, x2);
                assert!(a.is_finite() && b.is_finite());
                // The largest radius, from x1 < 2: sqrt(-2 ln 2^-32) = 6.66.
                assert!(a.hypot(b) <= 6.67, "{x1} {x2}: {a} {b}");
            }
        }
        // x2 = 2^29 is the angle next to 0: the whole radius on the first coordinate.
        let (a, _) = box_muller::<true>(0, 1 << 29);
        assert!((a - 6.660_3).abs() < 1e-3, "{a}");
    }

    #[test]
    fn lanes_are_xoshiro128plus_seeded_by_splitmix64() {
        use rand::{RngCore, SeedableRng};
        use rand_xoshiro::Xoshiro128Plus;
        let seed = 0xdead_beef_1234_5678u64;
        let mut lanes = Lanes::seed_from_u64(seed);
        let mut sm = seed;
        let mut refs: Vec<Xoshiro128Plus> = (0..W)
            .map(|_| {
                let mut bytes = [0u8; 16];
                bytes[..8].copy_from_slice(&splitmix64(&mut sm).to_le_bytes());
                bytes[8..].copy_from_slice(&splitmix64(&mut sm).to_le_bytes());
                Xoshiro128Plus::from_seed(bytes)
            })
            .collect();
        for _ in 0..1000 {
            let got = lanes.next();
            for (j, r) in refs.iter_mut().enumerate() {
                assert_eq!(got[j], r.next_u32(), "lane {j}");
            }
        }
    }

    /// Standard normal CDF (Abramowitz–Stegun 7.1.26 is too coarse; use erfc via libm-free
    /// series: `0.5 erfc(-x / sqrt 2)` computed with a high-order continued fraction).
    fn phi(x: f64) -> f64 {
        0.5 * erfc(-x / std::f64::consts::SQRT_2)
    }

    /// erfc to ~1e-14 (Numerical Recipes' erfcc Chebyshev form is 1.2e-7; use the exact
    /// series for |x| < 3 and the continued fraction beyond).
    pub fn erfc(x: f64) -> f64 {
        if x < 0.0 {
            return 2.0 - erfc(-x);
        }
        if x < 3.0 {
            // erf(x) = 2/sqrt(pi) sum (-1)^n x^(2n+1) / (n! (2n+1))
            let mut term = x;
            let mut sum = x;
            let mut n = 0.0;
            while term.abs() > 1e-17 * sum.abs() {
                n += 1.0;
                term *= -x * x / n;
                sum += term / (2.0 * n + 1.0);
            }
            1.0 - 2.0 / std::f64::consts::PI.sqrt() * sum
        } else {
            // Lentz continued fraction for erfc.
            let mut f = 0.0;
            for k in (1..200).rev() {
                f = (k as f64 / 2.0) / (x + f);
            }
            (-x * x).exp() / std::f64::consts::PI.sqrt() / (x + f)
        }
    }

    #[test]
    fn normals_have_standard_moments_ks_and_tails() {
        for fma_on in [true, false] {
            let mut lanes = Lanes::seed_from_u64(42 + u64::from(fma_on));
            let n = 1 << 21;
            let (mut xs, mut staged) = (vec![0.0f32; n], vec![0.0f32; n]);
            let mut lanes2 = lanes.clone();
            if fma_on {
                lanes.fill_normals::<true, false>(&mut xs);
                lanes2.fill_normals::<true, true>(&mut staged);
            } else {
                lanes.fill_normals::<false, false>(&mut xs);
                lanes2.fill_normals::<false, true>(&mut staged);
            }
            // The staged passes compute the same numbers.
            assert!(
                xs.iter()
                    .zip(&staged)
                    .all(|(a, b)| a.to_bits() == b.to_bits())
            );
            assert!(xs.iter().all(|x| x.is_finite()));
            let nf = n as f64;
            let m = xs.iter().map(|&x| f64::from(x)).sum::<f64>() / nf;
            let c = |k: i32| xs.iter().map(|&x| (f64::from(x) - m).powi(k)).sum::<f64>() / nf;
            let (v, s3, k4) = (c(2), c(3), c(4));
            // Standard errors: mean 1/sqrt(n) = 7e-4, var sqrt(2/n) = 1e-3, skew sqrt(6/n) =
            // 1.7e-3, kurtosis sqrt(24/n) = 3.4e-3 (about); 5 sigma bounds.
            assert!(m.abs() < 3.5e-3, "mean {m}");
            assert!((v - 1.0).abs() < 5e-3, "var {v}");
            assert!((s3 / v.powf(1.5)).abs() < 8.5e-3, "skew");
            assert!(
                (k4 / (v * v) - 3.0).abs() < 1.7e-2,
                "kurtosis {}",
                k4 / (v * v)
            );
            // Odd and even lanes and halves (cos and sin outputs) must be uncorrelated.
            let mut cs = 0.0;
            for pair in xs.chunks_exact(2 * W) {
                for j in 0..W {
                    cs += f64::from(pair[j]) * f64::from(pair[W + j]);
                }
            }
            assert!((cs / (nf / 2.0)).abs() < 5e-3, "cos-sin correlation");
            // Kolmogorov–Smirnov against Phi: critical value at alpha = 1e-3 is 1.95 / sqrt(n).
            let mut sorted: Vec<f64> = xs.iter().map(|&x| f64::from(x)).collect();
            sorted.sort_by(f64::total_cmp);
            let d = sorted
                .iter()
                .enumerate()
                .map(|(i, &x)| {
                    let f = phi(x);
                    (f - i as f64 / nf)
                        .abs()
                        .max(((i + 1) as f64 / nf - f).abs())
                })
                .fold(0.0, f64::max);
            assert!(d < 1.95 / nf.sqrt(), "KS {d}");
            // Tails: P(|Z| > 4) = 6.33e-5, so about 133 of 2^21; Poisson sd 11.5.
            let tail = xs.iter().filter(|x| x.abs() > 4.0).count() as f64;
            let want = 2.0 * phi(-4.0) * nf;
            assert!(
                (tail - want).abs() < 5.0 * want.sqrt(),
                "tail {tail} vs {want}"
            );
        }
    }

    #[test]
    fn erfc_reference_is_accurate() {
        // Known values: erfc(0.5) = 0.4795001221869535, erfc(3.5) = 7.430983723414128e-7.
        assert!((erfc(0.5) - 0.479_500_122_186_953_5).abs() < 1e-13);
        assert!((erfc(3.5) / 7.430_983_723_414_128e-7 - 1.0).abs() < 1e-10);
        assert!((erfc(2.9) - 4.109_787_809_945_886e-5).abs() < 1e-13);
    }
}
