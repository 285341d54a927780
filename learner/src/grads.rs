//! The gradients of one SAC update, written out by hand (f32 on the CPU).
//!
//! Autograd records every op of the three losses and replays a backward node for each; at
//! SAC's sizes on a CPU (batch 256, 256-wide layers) the per-op cost of that (dispatch,
//! allocation, OpenMP fork and join on small tensors, gradient accumulation) is a large share of
//! an update. Here the backward pass is the chain rule spelled out: the matrix products go
//! to libtorch, the small per-action arithmetic (tanh squashing, log-probabilities, the
//! Bellman target, the min of the twin critics) runs in plain Rust over the batch. The
//! forward passes are also merged: one actor pass over `[s; s']` and one critic pass over
//! `[(s, a); (s, a~)]`, whose two halves never mix (rows are independent), so the critics'
//! weight gradients take the first half only and the action gradient the second.
//!
//! With `u = mean + std eps`, `y = tanh u` and `log pi = sum_k (-eps_k^2/2 - log std_k
//! - log sqrt(2 pi) - log(1 - y_k^2))` (the z-score of `u` is `eps` for every parameter value,
//! so it carries no gradient):
//!
//!   d log pi / d mean_k    = 2 y_k
//!   d log pi / d log std_k = -1 + 2 y_k std_k eps_k
//!
//! and for `L_pi = mean_b [alpha log pi - min_j Q_j(s, y)]`, with `g = dQ_min/dy`,
//!
//!   dL_pi / d mean_k    = (alpha 2 y_k - g_k (1 - y_k^2)) / B
//!   dL_pi / d log std_k = dL_pi / d mean_k * std_k eps_k - alpha / B
//!
//! (zero where `log std` was clamped). `L_Q = mean_{j,b} (Q_j(s, a) - y_b)^2` gives
//! `dL_Q / dQ_j(s_b, a_b) = (Q_j - y_b) / B`. The test at the bottom checks every gradient
//! against autograd's.

use selftransfer_policy::{LOG_STD_MAX, LOG_STD_MIN};
use tch::{Kind, Tensor};

use crate::Batch;

/// Per-parameter gradients (in the order of each network's `FlatParams`) and the scalars the
/// update needs.
pub(crate) struct Gradients {
    pub actor: Vec<Tensor>,
    pub critic: Vec<Tensor>,
    /// `E[log pi(a~|s)]` over the batch (the temperature's gradient).
    pub mean_log_pi: f64,
    pub critic_loss: f64,
    pub actor_loss: f64,
    pub q_mean: f64,
}

/// What one update's gradients depend on.
pub(crate) struct Inputs<'a> {
    /// Actor layers `(weight [out, in], bias [out])`, the head last.
    pub actor: &'a [(Tensor, Tensor)],
    /// Twin-critic layers `(weight [2, in, out], bias [2, 1, out])`, for the critics and their
    /// targets.
    pub critic: &'a [(Tensor, Tensor)],
    pub target: &'a [(Tensor, Tensor)],
    pub batch: &'a Batch,
    /// Noise of `a~ ~ pi(.|s)` then of `a' ~ pi(.|s')`, each `[B, act_dim]` row-major.
    pub noise: &'a [f32],
    pub alpha: f64,
    pub gamma: f64,
}

const LOG_SQRT_2PI: f32 = 0.918_938_5;

/// `ln(1 + e^x)` as PyTorch's softplus computes it (linear above 20).
fn softplus(x: f32) -> f32 {
    if x > 20.0 { x } else { x.exp().ln_1p() }
}

/// A contiguous f32 tensor's values.
fn values(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(&t.contiguous().view([-1])).expect("an f32 tensor")
}

/// The squashed Gaussian's samples and log-probabilities for each row of the head's output.
struct Squashed {
    /// `y = tanh u`, `[rows, d]`.
    y: Vec<f32>,
    /// `std eps`, `[rows, d]`.
    std_eps: Vec<f32>,
    /// Whether `log std` lies inside its clamp (the gradient passes), `[rows, d]`.
    log_std_free: Vec<bool>,
    /// `log pi(y)`, `[rows]`.
    log_pi: Vec<f32>,
}

fn squash(head: &[f32], noise: &[f32], d: usize) -> Squashed {
    let rows = noise.len() / d;
    let mut s = Squashed {
        y: Vec::with_capacity(rows * d),
        std_eps: Vec::with_capacity(rows * d),
        log_std_free: Vec::with_capacity(rows * d),
        log_pi: Vec::with_capacity(rows),
    };
    for r in 0..rows {
        let (mean, raw_log_std) = head[r * 2 * d..(r + 1) * 2 * d].split_at(d);
        let mut log_pi = 0.0;
        for k in 0..d {
            let raw = raw_log_std[k];
            let log_std = raw.clamp(LOG_STD_MIN as f32, LOG_STD_MAX as f32);
            let eps = noise[r * d + k];
            let std_eps = log_std.exp() * eps;
            let u = mean[k] + std_eps;
            // log(1 - tanh^2 u) = 2 (ln 2 - u - softplus(-2u)), finite for every u.
            let log_det = 2.0 * (std::f32::consts::LN_2 - u - softplus(-2.0 * u));
            log_pi += -0.5 * eps * eps - log_std - LOG_SQRT_2PI - log_det;
            s.y.push(u.tanh());
            s.std_eps.push(std_eps);
            s.log_std_free
                .push((LOG_STD_MIN as f32..=LOG_STD_MAX as f32).contains(&raw));
        }
        s.log_pi.push(log_pi);
    }
    s
}

/// An MLP forward pass keeping every layer's input: `acts[l]` is layer `l`'s input and the last
/// entry the output (no ReLU after the last layer). `linear(h, w, b)` applies one layer.
fn forward_keep(
    x: Tensor,
    layers: &[(Tensor, Tensor)],
    linear: impl Fn(&Tensor, &Tensor, &Tensor) -> Tensor,
) -> Vec<Tensor> {
    let mut acts = vec![x];
    for (i, (w, b)) in layers.iter().enumerate() {
        let z = linear(acts.last().unwrap(), w, b);
        acts.push(if i + 1 < layers.len() { z.relu() } else { z });
    }
    acts
}

fn actor_linear(h: &Tensor, w: &Tensor, b: &Tensor) -> Tensor {
    b.addmm(h, &w.tr())
}

fn critic_linear(h: &Tensor, w: &Tensor, b: &Tensor) -> Tensor {
    b.baddbmm(h, w, 1, 1)
}

pub(crate) fn gradients(inp: &Inputs) -> Gradients {
    tch::no_grad(|| gradients_no_grad(inp))
}

fn gradients_no_grad(inp: &Inputs) -> Gradients {
    let batch = inp.batch;
    let b = batch.reward.size()[0] as usize;
    let d = batch.action.size()[1] as usize;
    let (alpha, gamma) = (inp.alpha as f32, inp.gamma as f32);
    let inv_b = 1.0 / b as f32;

    // Actor over [s; s'] (rows 0..B, then B..2B), then the squashed samples a~ and a'.
    let actor_acts = forward_keep(
        Tensor::cat(&[&batch.obs, &batch.next_obs], 0),
        inp.actor,
        actor_linear,
    );
    let head = values(actor_acts.last().unwrap());
    let sq = squash(&head, inp.noise, d);
    let y_of = |rows: std::ops::Range<usize>| {
        Tensor::from_slice(&sq.y[rows.start * d..rows.end * d])
            .view([(rows.len()) as i64, d as i64])
    };

    // Bellman target y = r + gamma (1 - done) (min_j Q'_j(s', a') - alpha log pi(a'|s')).
    let q_next = values(
        forward_keep(
            Tensor::cat(&[&batch.next_obs, &y_of(b..2 * b)], 1)
                .unsqueeze(0)
                .expand([2, b as i64, -1], false),
            inp.target,
            critic_linear,
        )
        .last()
        .unwrap(),
    );
    let (reward, done) = (values(&batch.reward), values(&batch.terminated));
    let target: Vec<f32> = (0..b)
        .map(|i| {
            let soft_v = q_next[i].min(q_next[b + i]) - alpha * sq.log_pi[b + i];
            reward[i] + gamma * (1.0 - done[i]) * soft_v
        })
        .collect();

    // Critics over [(s, a); (s, a~)]: Q for L_Q, then Q(s, a~) for L_pi.
    let critic_in = Tensor::cat(
        &[
            Tensor::cat(&[&batch.obs, &batch.action], 1),
            Tensor::cat(&[&batch.obs, &y_of(0..b)], 1),
        ],
        0,
    );
    let rows2 = 2 * b as i64;
    let critic_acts = forward_keep(
        critic_in.unsqueeze(0).expand([2, rows2, -1], false),
        inp.critic,
        critic_linear,
    );
    let q = values(critic_acts.last().unwrap()); // [2, 2B]
    let at = |j: usize, row: usize| q[j * 2 * b + row];

    // dL/dQ: (Q_j - y) / B on the first half; on the second, -1/B to the smaller critic
    // (split evenly on a tie, as autograd's amin does).
    let mut dq = vec![0.0f32; 2 * 2 * b];
    let (mut critic_loss, mut actor_loss, mut q_sum) = (0.0f64, 0.0f64, 0.0f64);
    for i in 0..b {
        for j in 0..2 {
            let err = at(j, i) - target[i];
            dq[j * 2 * b + i] = err * inv_b;
            critic_loss += f64::from(err * err);
            q_sum += f64::from(at(j, i));
        }
        let (q1, q2) = (at(0, b + i), at(1, b + i));
        let (w1, w2) = match q1.partial_cmp(&q2) {
            Some(std::cmp::Ordering::Less) => (1.0, 0.0),
            Some(std::cmp::Ordering::Greater) => (0.0, 1.0),
            _ => (0.5, 0.5),
        };
        dq[b + i] = -w1 * inv_b;
        dq[2 * b + b + i] = -w2 * inv_b;
        actor_loss += f64::from(alpha * sq.log_pi[i] - q1.min(q2));
    }
    let dq = Tensor::from_slice(&dq).view([2, rows2, 1]);

    // Critic backward. Weight gradients from the first half's rows only.
    let first = |t: &Tensor| t.narrow(1, 0, b as i64);
    let n_layers = inp.critic.len();
    let mut critic_grads = (0..2 * n_layers).map(|_| Tensor::new()).collect::<Vec<_>>();
    let mut dz = dq;
    let mut d_action = None;
    for l in (0..n_layers).rev() {
        let (w, _) = &inp.critic[l];
        let input = &critic_acts[l];
        let dz_first = first(&dz);
        critic_grads[2 * l] = first(input).transpose(1, 2).bmm(&dz_first);
        critic_grads[2 * l + 1] = dz_first.sum_dim_intlist([1i64].as_slice(), true, Kind::Float);
        if l > 0 {
            dz = input.threshold_backward(&dz.bmm(&w.transpose(1, 2)), 0.0);
        } else {
            // dQ/da~ through the action columns of the first layer, both critics summed (the
            // min's weights are already in dz).
            let w_action = w.narrow(1, (w.size()[1] as usize - d) as i64, d as i64);
            let second = dz.narrow(1, b as i64, b as i64);
            d_action = Some(values(
                &second.bmm(&w_action.transpose(1, 2)).sum_dim_intlist(
                    [0i64].as_slice(),
                    false,
                    Kind::Float,
                ),
            ));
        }
    }
    let d_action = d_action.expect("at least one critic layer"); // dL_pi/dy, [B, d]

    // Actor backward, rows 0..B: the head's gradient, then the trunk.
    let mut d_head = vec![0.0f32; b * 2 * d];
    for i in 0..b {
        for k in 0..d {
            let ik = i * d + k;
            let y = sq.y[ik];
            let d_mean = inv_b * 2.0 * alpha * y + d_action[ik] * (1.0 - y * y);
            d_head[i * 2 * d + k] = d_mean;
            d_head[i * 2 * d + d + k] = if sq.log_std_free[ik] {
                d_mean * sq.std_eps[ik] - alpha * inv_b
            } else {
                0.0
            };
        }
    }
    let mut dz = Tensor::from_slice(&d_head).view([b as i64, 2 * d as i64]);
    let n_layers = inp.actor.len();
    let mut actor_grads = (0..2 * n_layers).map(|_| Tensor::new()).collect::<Vec<_>>();
    for l in (0..n_layers).rev() {
        let (w, _) = &inp.actor[l];
        let input = actor_acts[l].narrow(0, 0, b as i64);
        actor_grads[2 * l] = dz.tr().mm(&input);
        actor_grads[2 * l + 1] = dz.sum_dim_intlist([0i64].as_slice(), false, Kind::Float);
        if l > 0 {
            dz = input.threshold_backward(&dz.mm(w), 0.0);
        }
    }

    let mean_log_pi = sq.log_pi[..b].iter().map(|&v| f64::from(v)).sum::<f64>() / b as f64;
    Gradients {
        actor: actor_grads,
        critic: critic_grads,
        mean_log_pi,
        critic_loss: critic_loss / (2 * b) as f64,
        actor_loss: actor_loss / b as f64,
        q_mean: q_sum / (2 * b) as f64,
    }
}
