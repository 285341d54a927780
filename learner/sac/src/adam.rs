//! Adam (Kingma & Ba 2015) with PyTorch's update rule, over one flat parameter buffer, so that
//! a step is a few ops for a whole network and its moment estimates are plain tensors that
//! checkpoints save (tch's built-in optimiser does not expose its state).

use std::collections::HashMap;

use tch::Tensor;

pub struct Adam {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// Number of steps taken (t in the paper).
    pub step: i64,
    /// First and second moment estimates, shaped like the flat parameters.
    m: Tensor,
    v: Tensor,
}

impl Adam {
    pub fn new(like: &Tensor, lr: f64, eps: f64) -> Self {
        Self {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps,
            step: 0,
            m: like.zeros_like(),
            v: like.zeros_like(),
        }
    }

    /// `param <- param - lr m_hat / (sqrt(v_hat) + eps)` for the gradient `grad`.
    pub fn step(&mut self, param: &mut Tensor, grad: &Tensor) {
        self.begin_step().apply_flat(param, grad);
    }

    /// One step with the gradient given as the per-parameter gradients of a flat buffer's
    /// views (in order), as autograd returns them.
    pub fn step_grads(&mut self, param: &mut Tensor, grads: &[Tensor]) {
        self.begin_step().apply(param, grads);
    }

    /// Counts a step and returns it, to be applied where the gradients are (an update's
    /// critic chain steps the critics on its own thread).
    pub fn begin_step(&mut self) -> AdamStep {
        self.step += 1;
        let t = self.step as i32;
        AdamStep {
            m: self.m.shallow_clone(),
            v: self.v.shallow_clone(),
            lr: self.lr,
            beta1: self.beta1,
            beta2: self.beta2,
            eps: self.eps,
            bias1: 1.0 - self.beta1.powi(t),
            bias2_sqrt: (1.0 - self.beta2.powi(t)).sqrt(),
        }
    }

    /// The optimiser's state as named tensors (for checkpoints).
    pub fn state(&self, prefix: &str) -> Vec<(String, Tensor)> {
        vec![
            (format!("{prefix}.step"), Tensor::from(self.step)),
            (format!("{prefix}.m"), self.m.shallow_clone()),
            (format!("{prefix}.v"), self.v.shallow_clone()),
        ]
    }

    /// Restores what [`Adam::state`] saved.
    pub fn load_state(
        &mut self,
        prefix: &str,
        named: &HashMap<String, Tensor>,
    ) -> Result<(), String> {
        let get = |k: String| named.get(&k).ok_or_else(|| format!("checkpoint lacks {k}"));
        self.step = get(format!("{prefix}.step"))?.int64_value(&[]);
        tch::no_grad(|| {
            self.m
                .f_copy_(get(format!("{prefix}.m"))?)
                .map_err(|e| e.to_string())?;
            self.v
                .f_copy_(get(format!("{prefix}.v"))?)
                .map_err(|e| e.to_string())?;
            Ok(())
        })
    }
}

/// One counted Adam step ([`Adam::begin_step`]): its scalars and handles to the optimiser's
/// moments. It can move to another thread (a `Tensor` is `Send`).
pub struct AdamStep {
    m: Tensor,
    v: Tensor,
    lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
    /// The bias corrections `1 - beta1^t` and `sqrt(1 - beta2^t)`.
    bias1: f64,
    bias2_sqrt: f64,
}

impl AdamStep {
    /// The step for a flat gradient.
    pub fn apply_flat(mut self, param: &mut Tensor, grad: &Tensor) {
        let (mut m, mut v) = (self.m.shallow_clone(), self.v.shallow_clone());
        if self.fused(param, grad, &mut m, &mut v) {
            return;
        }
        tch::no_grad(|| {
            let _ = self.m.lerp_(grad, 1.0 - self.beta1);
            let _ = self
                .v
                .g_mul_scalar_(self.beta2)
                .addcmul_(grad, &(grad * (1.0 - self.beta2)));
            // addcdiv_ adds m / d; d carries the step size and the sign.
            let denom = (self.v.sqrt() / self.bias2_sqrt + self.eps) * (-self.bias1 / self.lr);
            let _ = param.addcdiv_(&self.m, &denom);
        });
    }

    /// The step for the per-parameter gradients of a flat buffer's views (in order): the
    /// fused step reads them in place, without concatenating them first.
    pub fn apply(self, param: &mut Tensor, grads: &[Tensor]) {
        let total: usize = grads.iter().map(Tensor::numel).sum();
        let fused = total == param.numel() && grads.iter().all(|g| fits_f32(g, g.numel()));
        if !fused {
            self.apply_flat(
                param,
                &selftransfer_policy::FlatParams::flatten_grads(grads),
            );
            return;
        }
        let mut offset = 0;
        for g in grads {
            let n = g.numel();
            let mut segment = param.narrow(0, offset as i64, n as i64);
            let (mut m, mut v) = (
                self.m.narrow(0, offset as i64, n as i64),
                self.v.narrow(0, offset as i64, n as i64),
            );
            let done = self.fused(&mut segment, g, &mut m, &mut v);
            debug_assert!(done, "segments of contiguous flat buffers are contiguous");
            offset += n;
        }
    }

    /// The step in one pass over four f32 buffers, for contiguous CPU tensors (the flat
    /// parameter buffers of SAC and their moments). libtorch's version is nine passes with four
    /// temporaries, each a separate dispatch and OpenMP region. Returns false (nothing done)
    /// when a tensor does not fit.
    fn fused(&self, param: &mut Tensor, grad: &Tensor, m: &mut Tensor, v: &mut Tensor) -> bool {
        let n = param.numel();
        if !(fits_f32(param, n) && fits_f32(grad, n) && fits_f32(m, n) && fits_f32(v, n)) {
            return false;
        }
        let (b1, b2, eps) = (self.beta1 as f32, self.beta2 as f32, self.eps as f32);
        let step_size = (self.lr / self.bias1) as f32;
        let inv_bias2_sqrt = (1.0 / self.bias2_sqrt) as f32;
        // SAFETY: param, m and v are disjoint (the parameters and this optimiser's own
        // moments, or same-offset slices of them) and the gradient is autograd's own tensor;
        // each holds n contiguous f32 values on the CPU, checked above, and nothing else touches
        // them during the step (an update steps the critics once both chains have read them).
        let (p, g, m, v) = unsafe {
            (
                std::slice::from_raw_parts_mut(param.data_ptr() as *mut f32, n),
                std::slice::from_raw_parts(grad.data_ptr() as *const f32, n),
                std::slice::from_raw_parts_mut(m.data_ptr() as *mut f32, n),
                std::slice::from_raw_parts_mut(v.data_ptr() as *mut f32, n),
            )
        };
        for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
            *m += (1.0 - b1) * (g - *m);
            *v = b2 * *v + (1.0 - b2) * g * g;
            *p -= step_size * *m / (v.sqrt() * inv_bias2_sqrt + eps);
        }
        true
    }
}

/// Adam for one scalar, in plain f64 (the entropy temperature `log_alpha`).
/// A contiguous f32 CPU tensor of `n` values.
fn fits_f32(t: &Tensor, n: usize) -> bool {
    t.kind() == tch::Kind::Float
        && t.device() == tch::Device::Cpu
        && t.is_contiguous()
        && t.numel() == n
}

#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ScalarAdam {
    pub step: i64,
    pub m: f64,
    pub v: f64,
}

impl ScalarAdam {
    pub fn step(&mut self, x: f64, grad: f64, lr: f64, eps: f64) -> f64 {
        let (b1, b2) = (0.9, 0.999);
        self.step += 1;
        self.m = b1 * self.m + (1.0 - b1) * grad;
        self.v = b2 * self.v + (1.0 - b2) * grad * grad;
        let m_hat = self.m / (1.0 - b1.powi(self.step as i32));
        let v_hat = self.v / (1.0 - b2.powi(self.step as i32));
        x - lr * m_hat / (v_hat.sqrt() + eps)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fused_f32_step_equals_the_tensor_step() {
        selftransfer_policy::with_torch_seed(3, || {
            let x0 = Tensor::randn([1000], (tch::Kind::Float, tch::Device::Cpu));
            let (mut fused_x, mut plain_x) = (x0.copy(), x0.to_kind(tch::Kind::Double));
            let mut fused = Adam::new(&fused_x, 3e-3, 1e-8);
            let mut plain = Adam::new(&plain_x, 3e-3, 1e-8); // f64: the tensor path
            for _ in 0..50 {
                let grad = Tensor::randn([1000], (tch::Kind::Float, tch::Device::Cpu));
                fused.step(&mut fused_x, &grad);
                plain.step(&mut plain_x, &grad.to_kind(tch::Kind::Double));
            }
            let diff = (fused_x.to_kind(tch::Kind::Double) - &plain_x)
                .abs()
                .max()
                .double_value(&[]);
            let moved = (plain_x - x0.to_kind(tch::Kind::Double))
                .abs()
                .max()
                .double_value(&[]);
            assert!(moved > 0.05, "the parameters moved {moved}");
            assert!(
                diff < 1e-5,
                "fused f32 and tensor f64 steps differ by {diff}"
            );
            let named: HashMap<_, _> = fused.state("opt").into_iter().collect();
            assert_eq!(named["opt.step"].int64_value(&[]), 50);
        })
    }

    #[test]
    fn a_step_on_per_parameter_gradients_equals_one_on_their_concatenation() {
        selftransfer_policy::with_torch_seed(4, || {
            let x0 = Tensor::randn([30], (tch::Kind::Float, tch::Device::Cpu));
            let (mut a, mut b) = (x0.copy(), x0.copy());
            let (mut opt_a, mut opt_b) = (Adam::new(&a, 1e-2, 1e-8), Adam::new(&b, 1e-2, 1e-8));
            for _ in 0..5 {
                let grads = [
                    Tensor::randn([4, 5], (tch::Kind::Float, tch::Device::Cpu)),
                    Tensor::randn([10], (tch::Kind::Float, tch::Device::Cpu)),
                ];
                let flat = Tensor::cat(&[grads[0].flatten(0, -1), grads[1].shallow_clone()], 0);
                opt_a.step_grads(&mut a, &grads);
                opt_b.step(&mut b, &flat);
            }
            assert_eq!(
                Vec::<f32>::try_from(&a).unwrap(),
                Vec::<f32>::try_from(&b).unwrap()
            );
            assert_eq!(opt_a.step, 5);
        })
    }

    #[test]
    fn matches_pytorch_adam_by_hand() {
        // One parameter x = 1 with loss x^2 (gradient 2x), lr 0.1, two steps.
        // Step 1: g = 2, m_hat = 2, v_hat = 4, x = 1 - 0.1 * 2 / (2 + eps) = 0.9.
        // Step 2: g = 1.8, m = 0.9*0.2 + 0.1*1.8 = 0.36, v = 0.999*0.004 + 0.001*3.24 = 0.007236,
        //         x = 0.9 - 0.1 (0.36/0.19) / sqrt(0.007236/0.001999).
        let m_hat: f64 = 0.36 / 0.19;
        let v_hat: f64 = 0.007236 / (1.0 - 0.999f64.powi(2));
        let x1 = 1.0 - 0.1 * 2.0 / (2.0 + 1e-8);
        let expected = [x1, x1 - 0.1 * m_hat / (v_hat.sqrt() + 1e-8)];

        let mut x = Tensor::from_slice(&[1.0f64]);
        let mut adam = Adam::new(&x, 0.1, 1e-8);
        let mut scalar = ScalarAdam::default();
        let mut xs = 1.0;
        for want in expected {
            let grad = &x * 2.0;
            adam.step(&mut x, &grad);
            xs = scalar.step(xs, 2.0 * xs, 0.1, 1e-8);
            let got = x.double_value(&[0]);
            assert!((got - want).abs() < 1e-9, "{got} vs {want}");
            assert!((xs - want).abs() < 1e-9, "{xs} vs {want}");
        }
        let named: HashMap<_, _> = adam.state("opt").into_iter().collect();
        let mut fresh = Adam::new(&x, 0.1, 1e-8);
        fresh.load_state("opt", &named).unwrap();
        assert_eq!(fresh.step, 2);
        assert_eq!(fresh.m.double_value(&[0]), adam.m.double_value(&[0]));
    }
}
