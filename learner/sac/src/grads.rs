//! The gradients of one SAC update, written out by hand (CPU; f32 or bf16 matrix products).
//!
//! Autograd records every op of the three losses and replays a backward node for each; at
//! SAC's sizes on a CPU (batch 256, 256-wide layers) the per-op cost of that (dispatch,
//! allocation, OpenMP fork and join on small tensors, gradient accumulation) is a large share of
//! an update. Here the backward pass is the chain rule spelled out: the matrix products go
//! to libtorch, the small per-action arithmetic (tanh squashing, log-probabilities, the
//! Bellman target, the min of the twin critics) runs in plain Rust over the batch.
//!
//! The work splits into two chains that share nothing but the weights and `a'`: the policy
//! chain (one actor pass over `[s; s']`, the critics at `(s, a~)`, `L_pi`'s backward through
//! the critics' inputs to the actor's parameters) and the critic chain (the critics at `(s, a)`,
//! the targets at `(s', a')`, `L_Q`'s backward to the critics' parameters), run one after the
//! other or side by side (`SacConfig::chains`).
//!
//! With `u = mean + std eps`, `y = tanh u` and
//! `log pi = sum_k (-eps_k^2/2 - log std_k - log sqrt(2 pi) - log(1 - y_k^2))`
//! (the z-score of `u` is `eps` for every parameter value, so it carries no gradient):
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
//! `dL_Q / dQ_j(s_b, a_b) = (Q_j - y_b) / B`. A test in `sac.rs` checks every gradient against
//! autograd's.

use std::sync::mpsc;

use selftransfer_policy::distribution::LOG_SQRT_2PI;
use selftransfer_policy::{LOG_STD_MAX, LOG_STD_MIN};
use tch::{Kind, Tensor};

use crate::Batch;
use crate::adam::AdamStep;
use crate::products::{self, Gemm};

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
    /// The library of the large f32 products (`products.rs`).
    pub gemm: Gemm,
}

/// The floating-point operations (two per multiply-add) of the matrix products of one update
/// of `gradients`, for an actor `obs_dim -> hidden -> 2 act_dim`, twin critics
/// `obs_dim + act_dim -> hidden -> 1` and `batch` rows: the measure of an update's work that
/// `bench sac` turns into GFLOPS. The per-element work (activations, squashing, Adam) is not
/// counted. A test counts the products `gradients` runs.
pub fn update_flops(obs_dim: usize, act_dim: usize, hidden: &[usize], batch: usize) -> u64 {
    // Sum over layers of in x out, all layers and all but the first.
    let sums = |widths: Vec<usize>| {
        let pairs: Vec<u64> = widths.windows(2).map(|w| (w[0] * w[1]) as u64).collect();
        (pairs.iter().sum::<u64>(), pairs[1..].iter().sum::<u64>())
    };
    let with_ends = |first: usize, last: usize| {
        let mut w = vec![first];
        w.extend_from_slice(hidden);
        w.push(last);
        w
    };
    let (actor, actor_deep) = sums(with_ends(obs_dim, 2 * act_dim));
    let (critic, critic_deep) = sums(with_ends(obs_dim + act_dim, 1));
    let first_width = *hidden.first().unwrap_or(&1) as u64;
    // Per row of the batch and per multiply-add: the actor's pass over [s; s'] (2 rows each),
    // its weight and input gradients; each of the two critics at (s, a~), (s, a) and the
    // targets at (s', a'), then dL_pi/da~ through its inputs (the first layer's action
    // columns only) and dL_Q's weight and input gradients.
    let per_row = 2 * actor
        + actor
        + actor_deep
        + 2 * (3 * critic + critic_deep + act_dim as u64 * first_width + critic + critic_deep);
    2 * batch as u64 * per_row
}

/// `ln(1 + e^x)` as PyTorch's softplus computes it (linear above 20).
fn softplus(x: f32) -> f32 {
    if x > 20.0 { x } else { x.exp().ln_1p() }
}

/// A tensor's values as f32.
fn values(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(&t.to_kind(Kind::Float).contiguous().view([-1]))
        .expect("a CPU tensor of floats")
}

/// Values from Rust as a `shape` tensor of `kind` (the update's precision).
fn tensor(v: &[f32], shape: &[i64], kind: Kind) -> Tensor {
    Tensor::from_slice(v).view(shape).to_kind(kind)
}

/// The kind of the layers' weights: the precision of the update's matrix products.
fn kind_of(layers: &[(Tensor, Tensor)]) -> Kind {
    layers[0].0.kind()
}

/// A gradient for the optimiser: f32 and contiguous whatever the update's precision.
fn f32_grad(t: Tensor) -> Tensor {
    t.to_kind(Kind::Float).contiguous()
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
            log_pi += -0.5 * eps * eps - log_std - LOG_SQRT_2PI as f32 - log_det;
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
    let mut acts = vec![x.to_kind(kind_of(layers))];
    for (i, (w, b)) in layers.iter().enumerate() {
        let z = linear(acts.last().unwrap(), w, b);
        acts.push(if i + 1 < layers.len() { z.relu() } else { z });
    }
    acts
}

/// An actor layer, `b + h w^T` (`w [out, in]`).
fn actor_linear(gemm: Gemm) -> impl Fn(&Tensor, &Tensor, &Tensor) -> Tensor {
    move |h, w, b| products::addmm(gemm, b, h, &w.tr())
}

/// Both critics' layer, `b_j + h_j w_j` (`w [2, in, out]`).
fn critic_linear(gemm: Gemm) -> impl Fn(&Tensor, &Tensor, &Tensor) -> Tensor {
    move |h, w, b| products::baddbmm(gemm, b, h, w)
}

/// The optimiser steps of an update, each applied by the chain that computes its gradient as
/// soon as it may: the actor's after the policy chain, the critics' (with the Polyak step of
/// their targets) after the critic chain, once the policy chain has read the critics for the
/// last time. Side by side, each runs on its chain's thread, so neither waits for the other.
pub(crate) struct Steps {
    pub actor: ActorStep,
    pub critic: CriticStep,
}

/// The actor's Adam step and its flat parameters.
pub(crate) struct ActorStep {
    pub adam: AdamStep,
    pub params: Tensor,
}

/// The critics' Adam step, their flat parameters and their targets'.
pub(crate) struct CriticStep {
    pub adam: AdamStep,
    pub params: Tensor,
    pub target: Tensor,
    pub tau: f64,
}

impl Steps {
    /// Both steps, after gradients computed elsewhere (autograd's).
    pub(crate) fn apply(self, actor_grads: &[Tensor], critic_grads: &[Tensor]) {
        self.actor.apply(actor_grads);
        self.critic.apply(critic_grads);
    }
}

impl ActorStep {
    fn apply(mut self, grads: &[Tensor]) {
        products::phase("actor step", || self.adam.apply(&mut self.params, grads));
    }
}

impl CriticStep {
    /// `theta <- Adam(theta, grads)`, then `theta' <- (1 - tau) theta' + tau theta`.
    fn apply(mut self, grads: &[Tensor]) {
        products::phase("critic step", || {
            self.adam.apply(&mut self.params, grads);
            crate::critic::polyak(&mut self.target, &self.params, self.tau);
        });
    }
}

/// The gradients of one update: the policy chain, then the critic chain, or both at once when a
/// `ChainWorker` is given (`SacConfig::chains`); with `steps`, each network is stepped as soon
/// as its gradient is made.
pub(crate) fn gradients(
    inp: &Inputs,
    worker: Option<&ChainWorker>,
    steps: Option<Steps>,
) -> Gradients {
    let (actor_step, critic_step) = steps.map(|s| (s.actor, s.critic)).unzip();
    let (policy, critic) = match worker {
        Some(worker) => parallel_chains(inp, worker, actor_step, critic_step),
        None => tch::no_grad(|| {
            let mut next = None;
            let policy = products::phase("policy chain", || {
                policy_chain(inp, |n| next = Some(n), || {})
            });
            if let Some(step) = actor_step {
                step.apply(&policy.grads);
            }
            let critic = products::phase("critic chain", || {
                critic_chain(&CriticInputs::of(inp), || next.take().expect("sent"))
            });
            if let Some(step) = critic_step {
                step.apply(&critic.grads);
            }
            (policy, critic)
        }),
    };
    Gradients {
        actor: policy.grads,
        critic: critic.grads,
        mean_log_pi: policy.mean_log_pi,
        critic_loss: critic.loss,
        actor_loss: policy.loss,
        q_mean: critic.q_mean,
    }
}

/// The thread that runs the critic chain of parallel updates, one per agent for its lifetime
/// (libtorch and MKL keep per-thread state, so it is not made anew for each update).
pub(crate) struct ChainWorker {
    jobs: Option<mpsc::Sender<Box<dyn FnOnce() + Send>>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl ChainWorker {
    pub(crate) fn start() -> ChainWorker {
        let (jobs, queue) = mpsc::channel::<Box<dyn FnOnce() + Send>>();
        let thread = std::thread::Builder::new()
            .name("sac-critic-chain".into())
            .spawn(move || {
                for job in queue {
                    job();
                }
            })
            .expect("starting the critic chain's thread");
        ChainWorker {
            jobs: Some(jobs),
            thread: Some(thread),
        }
    }

    /// Runs `f` on the worker; its result arrives on the returned channel (which closes
    /// without one if `f` panics).
    fn spawn<T: Send + 'static>(
        &self,
        f: impl FnOnce() -> T + Send + 'static,
    ) -> mpsc::Receiver<T> {
        let (tx, rx) = mpsc::sync_channel(1);
        let job = Box::new(move || {
            let _ = tx.send(f());
        });
        self.jobs
            .as_ref()
            .expect("a running worker")
            .send(job)
            .expect("the critic chain's thread is alive");
        rx
    }
}

impl Drop for ChainWorker {
    fn drop(&mut self) {
        drop(self.jobs.take());
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// The two chains at once: the critic chain on the worker, which starts with the critics at
/// `(s, a)` while this thread runs the actor, and takes `a'` from it through a channel; it
/// steps the critics once this thread has read them for the last time (a second channel), while
/// this thread finishes the actor's backward pass and steps the actor.
/// Both chains use the libtorch threads each thread has (`set_update_threads` halves them).
fn parallel_chains(
    inp: &Inputs,
    worker: &ChainWorker,
    actor_step: Option<ActorStep>,
    critic_step: Option<CriticStep>,
) -> (PolicyOut, CriticOut) {
    // Handles of the worker's own (a `Tensor` is `Send`, not `Sync`).
    let shallow = |layers: &[(Tensor, Tensor)]| -> Vec<(Tensor, Tensor)> {
        layers
            .iter()
            .map(|(w, b)| (w.shallow_clone(), b.shallow_clone()))
            .collect()
    };
    let (critic, target) = (shallow(inp.critic), shallow(inp.target));
    let batch = inp.batch.shallow_clone();
    let (alpha, gamma, gemm) = (inp.alpha, inp.gamma, inp.gemm);
    let (next_tx, next_rx) = mpsc::sync_channel::<NextSamples>(1);
    let (critics_read_tx, critics_read_rx) = mpsc::sync_channel::<()>(1);
    let critic_out = worker.spawn(move || {
        tch::no_grad(|| {
            let ci = CriticInputs {
                critic: &critic,
                target: &target,
                batch: &batch,
                alpha,
                gamma,
                gemm,
            };
            let out = products::phase("critic chain", || {
                critic_chain(&ci, || {
                    products::phase("critic chain waits for a'", || {
                        next_rx.recv().expect("the policy chain sends a'")
                    })
                })
            });
            // No message: the policy chain failed, and the update with it.
            if let Some(step) = critic_step
                && critics_read_rx.recv().is_ok()
            {
                step.apply(&out.grads);
            }
            out
        })
    });
    let policy = tch::no_grad(|| {
        products::phase("policy chain", || {
            policy_chain(
                inp,
                |n| next_tx.send(n).expect("the critic chain waits for a'"),
                // Unheard (an error) where no step waits for it.
                || {
                    let _ = critics_read_tx.send(());
                },
            )
        })
    });
    if let Some(step) = actor_step {
        step.apply(&policy.grads);
    }
    let critic = products::phase("policy chain waits for the critic chain", || {
        critic_out.recv().expect("the critic chain failed")
    });
    (policy, critic)
}

struct PolicyOut {
    grads: Vec<Tensor>,
    mean_log_pi: f64,
    loss: f64,
}

/// What the critic chain's target takes from the actor: `a' = tanh u'` (`[B, d]`) and
/// `log pi(a'|s')` (`[B]`).
struct NextSamples {
    y: Vec<f32>,
    log_pi: Vec<f32>,
}

/// The policy chain: the actor over `[s; s']`, the critics at `(s, a~)`, and the backward pass
/// of `L_pi` to the actor's parameters. `send_next` gets the squashed samples of the `s'` rows
/// (the critic chain's target) as soon as the actor's forward pass has made them, and
/// `critics_read` is called once the critics' weights are read for the last time.
fn policy_chain(
    inp: &Inputs,
    send_next: impl FnOnce(NextSamples),
    critics_read: impl FnOnce(),
) -> PolicyOut {
    let (obs, next_obs) = (&inp.batch.obs, &inp.batch.next_obs);
    let b = obs.size()[0] as usize;
    let d = inp.noise.len() / (2 * b);
    let (alpha, inv_b) = (inp.alpha as f32, 1.0 / b as f32);

    let gemm = inp.gemm;
    let acts = forward_keep(
        Tensor::cat(&[obs, next_obs], 0),
        inp.actor,
        actor_linear(gemm),
    );
    let sq = squash(&values(acts.last().unwrap()), inp.noise, d);
    send_next(NextSamples {
        y: sq.y[b * d..].to_vec(),
        log_pi: sq.log_pi[b..].to_vec(),
    });

    // min_j Q_j(s, a~), and dL_pi/dQ_j = -1/B on the smaller critic (split evenly on a
    // tie, as autograd's amin does).
    let kind = kind_of(inp.actor);
    let y_pi = Tensor::from_slice(&sq.y[..b * d]).view([b as i64, d as i64]);
    let critic_acts = forward_keep(
        Tensor::cat(&[obs, &y_pi], 1)
            .unsqueeze(0)
            .expand([2, b as i64, -1], false),
        inp.critic,
        critic_linear(gemm),
    );
    let q = values(critic_acts.last().unwrap()); // [2, B]
    let mut dq = vec![0.0f32; 2 * b];
    let mut loss = 0.0f64;
    for i in 0..b {
        let (q1, q2) = (q[i], q[b + i]);
        let (w1, w2) = match q1.partial_cmp(&q2) {
            Some(std::cmp::Ordering::Less) => (1.0, 0.0),
            Some(std::cmp::Ordering::Greater) => (0.0, 1.0),
            _ => (0.5, 0.5),
        };
        dq[i] = -w1 * inv_b;
        dq[b + i] = -w2 * inv_b;
        loss += f64::from(alpha * sq.log_pi[i] - q1.min(q2));
    }

    // dL_pi/da~ through the critics (inputs only: their weights get no gradient from L_pi),
    // both critics summed (the min's weights are in dq).
    let mut dz = tensor(&dq, &[2, b as i64, 1], kind);
    for l in (1..inp.critic.len()).rev() {
        let w = &inp.critic[l].0;
        dz = critic_acts[l].threshold_backward(&products::bmm(gemm, &dz, &w.transpose(1, 2)), 0.0);
    }
    let w0 = &inp.critic[0].0;
    let w_action = w0.narrow(1, w0.size()[1] - d as i64, d as i64);
    let d_action = values(
        &products::bmm(gemm, &dz, &w_action.transpose(1, 2)).sum_dim_intlist(
            [0i64].as_slice(),
            false,
            Kind::Float,
        ),
    ); // [B, d]
    critics_read();

    // The actor's head, rows of s only, then its trunk.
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
    let mut dz = tensor(&d_head, &[b as i64, 2 * d as i64], kind);
    let n_layers = inp.actor.len();
    let mut grads: Vec<Tensor> = (0..2 * n_layers).map(|_| Tensor::new()).collect();
    for l in (0..n_layers).rev() {
        let input = acts[l].narrow(0, 0, b as i64);
        grads[2 * l] = f32_grad(products::mm(gemm, &dz.tr(), &input));
        grads[2 * l + 1] = dz.sum_dim_intlist([0i64].as_slice(), false, Kind::Float);
        if l > 0 {
            dz = input.threshold_backward(&products::mm(gemm, &dz, &inp.actor[l].0), 0.0);
        }
    }
    let mean_log_pi = sq.log_pi[..b].iter().map(|&v| f64::from(v)).sum::<f64>() / b as f64;
    PolicyOut {
        grads,
        mean_log_pi,
        loss: loss / b as f64,
    }
}

struct CriticOut {
    grads: Vec<Tensor>,
    loss: f64,
    q_mean: f64,
}

/// What the critic chain reads (its own handles, so that it can run on another thread).
struct CriticInputs<'a> {
    critic: &'a [(Tensor, Tensor)],
    target: &'a [(Tensor, Tensor)],
    batch: &'a Batch,
    alpha: f64,
    gamma: f64,
    gemm: Gemm,
}

impl<'a> CriticInputs<'a> {
    fn of(inp: &Inputs<'a>) -> Self {
        CriticInputs {
            critic: inp.critic,
            target: inp.target,
            batch: inp.batch,
            alpha: inp.alpha,
            gamma: inp.gamma,
            gemm: inp.gemm,
        }
    }
}

/// The critic chain: the critics at `(s, a)`, the Bellman target from the policy chain's `a'`
/// (`next`, asked for only after the critics' forward pass), and the backward pass of `L_Q` to
/// the critics' parameters.
fn critic_chain(inp: &CriticInputs, next: impl FnOnce() -> NextSamples) -> CriticOut {
    let batch = inp.batch;
    let b = batch.reward.size()[0] as usize;
    let d = batch.action.size()[1] as usize;
    let (alpha, gamma, gemm) = (inp.alpha as f32, inp.gamma as f32, inp.gemm);
    let expand = |x: Tensor| x.unsqueeze(0).expand([2, b as i64, -1], false);

    let acts = forward_keep(
        expand(Tensor::cat(&[&batch.obs, &batch.action], 1)),
        inp.critic,
        critic_linear(gemm),
    );
    let q = values(acts.last().unwrap()); // [2, B]

    // y = r + gamma (1 - done) (min_j Q'_j(s', a') - alpha log pi(a'|s')).
    let samples = next();
    let a_next = Tensor::from_slice(&samples.y).view([b as i64, d as i64]);
    let q_next = values(
        forward_keep(
            expand(Tensor::cat(&[&batch.next_obs, &a_next], 1)),
            inp.target,
            critic_linear(gemm),
        )
        .last()
        .unwrap(),
    );
    let (reward, done) = (values(&batch.reward), values(&batch.terminated));

    // dL_Q/dQ_j(s_i, a_i) = (Q_j - y_i) / B.
    let mut dq = vec![0.0f32; 2 * b];
    let (mut loss, mut q_sum) = (0.0f64, 0.0f64);
    for i in 0..b {
        let soft_v = q_next[i].min(q_next[b + i]) - alpha * samples.log_pi[i];
        let y = reward[i] + gamma * (1.0 - done[i]) * soft_v;
        for j in 0..2 {
            let err = q[j * b + i] - y;
            dq[j * b + i] = err / b as f32;
            loss += f64::from(err * err);
            q_sum += f64::from(q[j * b + i]);
        }
    }

    let n_layers = inp.critic.len();
    let mut grads: Vec<Tensor> = (0..2 * n_layers).map(|_| Tensor::new()).collect();
    let mut dz = tensor(&dq, &[2, b as i64, 1], kind_of(inp.critic));
    for l in (0..n_layers).rev() {
        let input = &acts[l];
        grads[2 * l] = f32_grad(products::bmm(gemm, &input.transpose(1, 2), &dz));
        grads[2 * l + 1] = dz.sum_dim_intlist([1i64].as_slice(), true, Kind::Float);
        if l > 0 {
            let w = &inp.critic[l].0;
            dz = input.threshold_backward(&products::bmm(gemm, &dz, &w.transpose(1, 2)), 0.0);
        }
    }
    CriticOut {
        grads,
        loss: loss / (2 * b) as f64,
        q_mean: q_sum / (2 * b) as f64,
    }
}
