//! Adam (Kingma & Ba 2015) with PyTorch's update rule, over plain tensors, so that its moment
//! estimates are ordinary named tensors that checkpoints can save and restore (tch's built-in
//! optimiser does not expose its state).

use tch::Tensor;

pub struct Adam {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// Number of steps taken (t in the paper).
    pub step: i64,
    params: Vec<Tensor>,
    /// First and second moment estimates, one per parameter.
    m: Vec<Tensor>,
    v: Vec<Tensor>,
}

impl Adam {
    pub fn new(params: Vec<Tensor>, lr: f64, eps: f64) -> Self {
        let m = params.iter().map(Tensor::zeros_like).collect();
        let v = params.iter().map(Tensor::zeros_like).collect();
        Self {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps,
            step: 0,
            params,
            m,
            v,
        }
    }

    pub fn zero_grad(&mut self) {
        for p in &mut self.params {
            p.zero_grad();
        }
    }

    /// One Adam step from the gradients accumulated in the parameters.
    pub fn step(&mut self) {
        self.step += 1;
        let t = self.step as i32;
        let bias1 = 1.0 - self.beta1.powi(t);
        let bias2_sqrt = (1.0 - self.beta2.powi(t)).sqrt();
        tch::no_grad(|| {
            for ((p, m), v) in self.params.iter_mut().zip(&mut self.m).zip(&mut self.v) {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                let _ = m.lerp_(&g, 1.0 - self.beta1);
                let _ = v
                    .g_mul_scalar_(self.beta2)
                    .addcmul_(&g, &(&g * (1.0 - self.beta2)));
                // p -= lr / bias1 * m / (sqrt(v) / bias2_sqrt + eps); addcdiv_ adds m / d.
                let denom = (v.sqrt() / bias2_sqrt + self.eps) * (-bias1 / self.lr);
                let _ = p.addcdiv_(m, &denom);
            }
        });
    }

    /// The optimiser's state as named tensors (for checkpoints).
    pub fn state(&self, prefix: &str) -> Vec<(String, Tensor)> {
        let mut out = vec![(format!("{prefix}.step"), Tensor::from(self.step))];
        for (i, (m, v)) in self.m.iter().zip(&self.v).enumerate() {
            out.push((format!("{prefix}.m{i}"), m.shallow_clone()));
            out.push((format!("{prefix}.v{i}"), v.shallow_clone()));
        }
        out
    }

    /// Restores what [`Adam::state`] saved.
    pub fn load_state(
        &mut self,
        prefix: &str,
        named: &std::collections::HashMap<String, Tensor>,
    ) -> Result<(), String> {
        let get = |k: String| named.get(&k).ok_or_else(|| format!("checkpoint lacks {k}"));
        self.step = get(format!("{prefix}.step"))?.int64_value(&[]);
        tch::no_grad(|| {
            for (i, (m, v)) in self.m.iter_mut().zip(&mut self.v).enumerate() {
                m.f_copy_(get(format!("{prefix}.m{i}"))?)
                    .map_err(|e| e.to_string())?;
                v.f_copy_(get(format!("{prefix}.v{i}"))?)
                    .map_err(|e| e.to_string())?;
            }
            Ok(())
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_pytorch_adam_by_hand() {
        // One parameter x = 1 with loss x^2 (gradient 2x), lr 0.1, two steps.
        // Step 1: g = 2, m = 0.2, v = 0.004, m_hat = 2, v_hat = 4, x = 1 - 0.1 * 2 / (2 + eps) = 0.9.
        // Step 2: g = 1.8, m = 0.18 + 0.18 = 0.36, v = 0.003996 + 0.00324 = 0.007236,
        //         m_hat = 0.36 / 0.19, v_hat = 0.007236 / 0.001999, x = 0.9 - 0.1 m_hat / sqrt(v_hat).
        let x = Tensor::from_slice(&[1.0f64]).set_requires_grad(true);
        let mut adam = Adam::new(vec![x.shallow_clone()], 0.1, 1e-8);
        let mut expected = vec![0.9];
        let m_hat: f64 = 0.36 / 0.19;
        let v_hat: f64 = 0.007236 / (1.0 - 0.999f64.powi(2));
        expected.push(0.9 - 0.1 * m_hat / (v_hat.sqrt() + 1e-8));
        for want in expected {
            adam.zero_grad();
            (&x * &x).sum(tch::Kind::Double).backward();
            adam.step();
            let got = x.double_value(&[0]);
            assert!((got - want).abs() < 1e-9, "{got} vs {want}");
        }
        let state = adam.state("opt");
        let named = state.into_iter().collect();
        let mut fresh = Adam::new(vec![x.shallow_clone()], 0.1, 1e-8);
        fresh.load_state("opt", &named).unwrap();
        assert_eq!(fresh.step, 2);
    }
}
