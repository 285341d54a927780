//! Twin Q critics `Q_1, Q_2` fused into one batched network: each layer's weights are stacked
//! as `[2, in, out]` and applied with one `baddbmm`, so both critics cost one call per layer.

use selftransfer_policy::{FlatParams, Precision, cast_layers};
use tch::{Device, Kind, Tensor, nn};

pub struct TwinCritic {
    pub vs: nn::VarStore,
    /// Per layer: weights `[2, in, out]` and biases `[2, 1, out]`.
    layers: Vec<(Tensor, Tensor)>,
    pub params: FlatParams,
}

impl TwinCritic {
    /// Both critics initialised as PyTorch initialises `nn.Linear` (uniform in +-1/sqrt(in)).
    pub fn new(obs_dim: usize, act_dim: usize, hidden: &[usize], device: Device) -> Self {
        let vs = nn::VarStore::new(device);
        let root = vs.root();
        let mut widths = vec![(obs_dim + act_dim) as i64];
        widths.extend(hidden.iter().map(|&h| h as i64));
        widths.push(1);
        let layers: Vec<(Tensor, Tensor)> = widths
            .windows(2)
            .enumerate()
            .map(|(i, w)| {
                let bound = 1.0 / (w[0] as f64).sqrt();
                let init = nn::Init::Uniform {
                    lo: -bound,
                    up: bound,
                };
                let layer = &root / format!("fc{i}");
                (
                    layer.var("weight", &[2, w[0], w[1]], init),
                    layer.var("bias", &[2, 1, w[1]], init),
                )
            })
            .collect();
        let params = FlatParams::adopt(
            layers
                .iter()
                .flat_map(|(w, b)| [w.shallow_clone(), b.shallow_clone()])
                .collect(),
        );
        Self { vs, layers, params }
    }

    /// `[Q_1(s, a), Q_2(s, a)]` as a `[2, B]` tensor.
    pub fn forward(&self, obs: &Tensor, act: &Tensor) -> Tensor {
        Self::forward_layers(&self.layers, obs, act)
    }

    /// The weights in `precision` (cast once per update and shared by the forward passes).
    pub fn layers_as(&self, precision: Precision) -> Vec<(Tensor, Tensor)> {
        cast_layers(&self.layers, precision)
    }

    /// Weights cut out of the graph: a forward with these sends gradients to the action
    /// (hence to the actor) but computes none for the critics' weights.
    pub fn frozen(layers: &[(Tensor, Tensor)]) -> Vec<(Tensor, Tensor)> {
        layers
            .iter()
            .map(|(w, b)| (w.detach(), b.detach()))
            .collect()
    }

    /// The forward pass with given weights; the result is f32 `[2, B]`.
    pub fn forward_layers(layers: &[(Tensor, Tensor)], obs: &Tensor, act: &Tensor) -> Tensor {
        let kind = layers[0].0.kind();
        let x = Tensor::cat(&[obs, act], 1).to_kind(kind);
        let batch = x.size()[0];
        let mut h = x.unsqueeze(0).expand([2, batch, -1], false);
        let last = layers.len() - 1;
        for (i, (w, b)) in layers.iter().enumerate() {
            h = b.baddbmm(&h, w, 1, 1);
            if i < last {
                h = h.relu();
            }
        }
        h.squeeze_dim(-1).to_kind(Kind::Float)
    }

    pub fn parameters(&self) -> Vec<Tensor> {
        self.params
            .params
            .iter()
            .map(Tensor::shallow_clone)
            .collect()
    }
}

/// The Polyak step of the critics' targets, `target <- (1 - tau) target + tau critic`, in
/// place over their flat parameter buffers.
pub(crate) fn polyak(target: &mut Tensor, critic: &Tensor, tau: f64) {
    tch::no_grad(|| {
        let _ = target.lerp_(critic, tau);
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fused_critics_equal_two_separate_mlps() {
        selftransfer_policy::with_torch_seed(0, || {
            let critic = TwinCritic::new(3, 2, &[8, 8], Device::Cpu);
            let obs = Tensor::randn([5, 3], (Kind::Float, Device::Cpu));
            let act = Tensor::randn([5, 2], (Kind::Float, Device::Cpu));
            let q = critic.forward(&obs, &act);
            assert_eq!(q.size(), [2, 5]);
            let x = Tensor::cat(&[&obs, &act], 1);
            for k in 0..2 {
                let mut h = x.shallow_clone();
                for (i, (w, b)) in critic.layers.iter().enumerate() {
                    h = h.matmul(&w.get(k)) + b.get(k);
                    if i < 2 {
                        h = h.relu();
                    }
                }
                let diff = (h.squeeze_dim(-1) - q.get(k)).abs().max().double_value(&[]);
                assert!(diff < 1e-5, "critic {k}: {diff}");
            }
            let q16 = TwinCritic::forward_layers(&critic.layers_as(Precision::Bf16), &obs, &act);
            assert!((q16 - &q).abs().max().double_value(&[]) < 0.05);
        })
    }

    #[test]
    fn frozen_forward_gives_no_weight_gradients() {
        let critic = TwinCritic::new(3, 1, &[4], Device::Cpu);
        let obs = Tensor::ones([2, 3], (Kind::Float, Device::Cpu));
        let act = Tensor::ones([2, 1], (Kind::Float, Device::Cpu)).set_requires_grad(true);
        TwinCritic::forward_layers(&TwinCritic::frozen(&critic.layers), &obs, &act)
            .sum(Kind::Float)
            .backward();
        assert!(act.grad().defined());
        assert!(critic.parameters().iter().all(|p| !p.grad().defined()));
    }

    #[test]
    fn polyak_moves_target_by_tau() {
        let critic = TwinCritic::new(1, 1, &[2], Device::Cpu);
        let mut target = TwinCritic::new(1, 1, &[2], Device::Cpu);
        let before: Vec<Tensor> = target.parameters().iter().map(|t| t.copy()).collect();
        polyak(&mut target.params.flat, &critic.params.flat, 0.25);
        for ((t, b), s) in target
            .parameters()
            .iter()
            .zip(before)
            .zip(critic.parameters())
        {
            let want = &b * 0.75 + &s * 0.25;
            assert!((t - want).abs().max().double_value(&[]) < 1e-6);
        }
    }
}
