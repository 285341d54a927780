//! Continuous Policy Intersection and the other ways of letting a frozen advisor shape the
//! learner's actions, as plain functions over the two policies' pre-tanh diagonal Gaussians
//! for one state. Actions are squashed, in [-1, 1]^n. See docs/ALGORITHMS.md.
//!
//! The hot loops use caller-owned scratch space and never allocate. The candidate methods
//! (`sampled`, `min`) run on the SIMD kernel of `crate::kernel` (AVX-512, AVX2 or portable,
//! chosen at run time); see docs/ALGORITHMS.md ("Implementation") for its design.

use crate::fastmath::{Lanes, W};
use crate::kernel::{self, Level, Query};
use rand::Rng;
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
    /// The accepted candidate is the one of the `N` with the highest learner density (its
    /// possibility is 1): how often this holds tells whether the method acts as the product
    /// of the two policies or as "the learner's best of N advisor samples".
    pub accepted_argmax: bool,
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

/// N, the advisor candidates of a `sampled` or `min` query: the paper's 4096.
pub const DEFAULT_CANDIDATES: usize = 4096;

/// psi, the probability that PPR reuses the advisor's action.
pub const DEFAULT_PSI: f64 = 0.1;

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
            candidates: DEFAULT_CANDIDATES,
            psi: DEFAULT_PSI,
        }
    }
}

/// Reusable buffers for `candidates x act_dim` advisor samples and their scores.
#[derive(Default)]
pub struct Scratch {
    /// The candidates' standard normals, column-major: `normals[k * n_pad + i]` is the `eps`
    /// of dimension `k` of candidate `i` (whose pre-tanh action is `mean_A + std_A eps`);
    /// `n_pad` is the candidate count rounded up to the kernel's `2 W`.
    normals: Vec<f32>,
    /// Learner scores (`log pi_L` up to a constant) and, for `min`, advisor scores.
    score: Vec<f32>,
    score_a: Vec<f32>,
    /// Per-dimension constants of the current query.
    std_a: Vec<f32>,
    inv_std_l: Vec<f32>,
}

impl Scratch {
    /// Sizes the buffers for `n` candidates (reusing their capacity) and returns `n_pad`.
    fn prepare(
        &mut self,
        learner: SquashedGaussian,
        advisor: SquashedGaussian,
        n: usize,
        with_advisor_score: bool,
    ) -> usize {
        let d = learner.mean.len();
        assert!(
            learner.log_std.len() == d && advisor.mean.len() == d && advisor.log_std.len() == d,
            "learner and advisor must have the same action dimension"
        );
        self.std_a.clear();
        self.std_a.extend(advisor.log_std.iter().map(|ls| ls.exp()));
        self.inv_std_l.clear();
        self.inv_std_l
            .extend(learner.log_std.iter().map(|ls| (-ls).exp()));
        let n_pad = n.div_ceil(2 * W) * 2 * W;
        self.normals.resize(d * n_pad, 0.0);
        self.score.resize(n_pad, 0.0);
        if with_advisor_score {
            self.score_a.resize(n_pad, 0.0);
        }
        n_pad
    }

    /// Draws and scores `n` advisor candidates with the kernel; the padding past `n` gets
    /// score `-inf`. Returns `n_pad`.
    fn draw(
        &mut self,
        learner: SquashedGaussian,
        advisor: SquashedGaussian,
        n: usize,
        with_advisor_score: bool,
        level: Level,
        lanes: &mut Lanes,
    ) -> usize {
        let n_pad = self.prepare(learner, advisor, n, with_advisor_score);
        let q = Query {
            adv_mean: advisor.mean,
            adv_std: &self.std_a,
            learner_mean: learner.mean,
            learner_inv_std: &self.inv_std_l,
        };
        let score_a = with_advisor_score.then_some(&mut self.score_a[..]);
        kernel::draw_and_score(
            level,
            lanes,
            &q,
            &mut self.normals,
            &mut self.score,
            score_a,
        );
        self.score[n..].fill(f32::NEG_INFINITY);
        if with_advisor_score {
            self.score_a[n..].fill(f32::NEG_INFINITY);
        }
        n_pad
    }

    /// Executes candidate `i` of `advisor`'s last draw: `out = tanh(u_i)`.
    fn execute(&self, i: usize, n_pad: usize, advisor: SquashedGaussian, out: &mut [f32]) {
        for (k, y) in out.iter_mut().enumerate() {
            let eps = self.normals[k * n_pad + i];
            *y = kernel::candidate(advisor.mean[k], self.std_a[k], eps).tanh();
        }
    }
}

/// The outcome of a scan that accepted candidate `i` (`argmax`: the learner's best of the
/// candidates), or of the learner's fallback after `n`.
fn scan_outcome(
    accepted: Option<(usize, bool)>,
    n: usize,
    learner: SquashedGaussian,
    rng: &mut impl Rng,
    out: &mut [f32],
) -> Outcome {
    match accepted {
        Some((i, argmax)) => Outcome {
            source: Source::Advisor,
            accepted_index: Some(i as u32),
            examined: i as u32 + 1,
            accepted_argmax: argmax,
        },
        None => {
            learner_sample(learner, rng, out);
            Outcome {
                source: Source::Learner,
                accepted_index: None,
                examined: n as u32,
                accepted_argmax: false,
            }
        }
    }
}

/// The learner's own sample, the last word of every method.
fn learner_sample(learner: SquashedGaussian, rng: &mut impl Rng, out: &mut [f32]) {
    crate::distribution::sample_squashed(learner.mean, learner.log_std, rng, out);
}

/// The generator of state `state` of a query seeded with `seed`: ChaCha8 on stream `state`.
/// The advisor service and the in-process advisor both draw from it, so an answer depends only
/// on the seed and the state's place in the query, not on how queries were batched, which
/// worker ran them, or whether they crossed the network.
pub fn state_rng(seed: u64, state: usize) -> rand_chacha::ChaCha8Rng {
    use rand::SeedableRng;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(state as u64);
    rng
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
    rejection_at::<false>(Level::detect(), learner, advisor, n, rng, scratch, out)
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
    rejection_at::<true>(Level::detect(), learner, advisor, n, rng, scratch, out)
}

/// `sampled` (`MIN = false`) or `min` (`MIN = true`) on a given kernel level (the tests run
/// every level the CPU has). The two differ only in the acceptance test: `min` also scores the
/// candidates by the advisor and accepts with `min(1, pi~_L / pi~_A)`, `sampled` with `pi~_L`.
fn rejection_at<const MIN: bool>(
    level: Level,
    learner: SquashedGaussian,
    advisor: SquashedGaussian,
    n: usize,
    rng: &mut impl Rng,
    scratch: &mut Scratch,
    out: &mut [f32],
) -> Outcome {
    if n == 0 {
        return scan_outcome(None, 0, learner, rng, out);
    }
    // The candidates' and the scan's randomness: W xoshiro128+ streams seeded by one draw of
    // the caller's generator, so a query is reproducible from the caller's seed.
    let mut lanes = Lanes::seed_from_u64(rng.random());
    // For `min`, the tanh Jacobian is common to both densities and cancels in their ratio, but
    // each possibility is normalised by its own maximum, so both scores keep it.
    let n_pad = scratch.draw(learner, advisor, n, MIN, level, &mut lanes);
    let best_l = kernel::max(&scratch.score);
    let advisor_scores = MIN.then(|| (&scratch.score_a[..], kernel::max(&scratch.score_a)));
    // A non-finite maximum (every score -inf or NaN: only for absurd inputs such as a z-score
    // overflowing f32) leaves the possibilities undefined; the learner decides.
    let finite = best_l.is_finite() && advisor_scores.is_none_or(|(_, best_a)| best_a.is_finite());
    let accepted = if finite {
        // For `min`, log min(1, pi~_L / pi~_A) per candidate, computed lazily by the scan.
        kernel::scan(level, &mut lanes, n, &scratch.score, best_l, advisor_scores)
    } else {
        None
    };
    if let Some(i) = accepted {
        scratch.execute(i, n_pad, advisor, out);
    }
    let accepted = accepted.map(|i| (i, scratch.score[i] == best_l));
    scan_outcome(accepted, n, learner, rng, out)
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
        accepted_argmax: false,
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
            accepted_argmax: false,
        }
    } else {
        learner_sample(learner, rng, out);
        Outcome {
            source: Source::Learner,
            accepted_index: None,
            examined: 0,
            accepted_argmax: false,
        }
    }
}

#[cfg(test)]
mod tests;
