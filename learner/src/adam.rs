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
        self.step += 1;
        let t = self.step as i32;
        let bias1 = 1.0 - self.beta1.powi(t);
        let bias2_sqrt = (1.0 - self.beta2.powi(t)).sqrt();
        tch::no_grad(|| {
            let _ = self.m.lerp_(grad, 1.0 - self.beta1);
            let _ = self
                .v
                .g_mul_scalar_(self.beta2)
                .addcmul_(grad, &(grad * (1.0 - self.beta2)));
            // addcdiv_ adds m / d; d carries the step size and the sign.
            let denom = (self.v.sqrt() / bias2_sqrt + self.eps) * (-bias1 / self.lr);
            let _ = param.addcdiv_(&self.m, &denom);
        });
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

/// Adam for one scalar, in plain f64 (the entropy temperature `log_alpha`).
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
