use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor, nn, nn::Module};

use crate::ActionScale;

/// SB3 and the SAC paper clamp the log standard deviation to this range.
pub const LOG_STD_MIN: f64 = -20.0;
pub const LOG_STD_MAX: f64 = 2.0;

/// Shape of the actor network.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActorConfig {
    pub obs_dim: usize,
    pub act_dim: usize,
    /// Hidden layer widths, ReLU after each (default: 256, 256).
    pub hidden: Vec<usize>,
    /// The env's action bounds; the squashed action is mapped onto them.
    pub action_scale: ActionScale,
}

impl ActorConfig {
    pub fn new(obs_dim: usize, act_dim: usize, action_scale: ActionScale) -> Self {
        assert_eq!(
            action_scale.dim(),
            act_dim,
            "action bounds do not match act_dim"
        );
        Self {
            obs_dim,
            act_dim,
            hidden: vec![256, 256],
            action_scale,
        }
    }
}

/// The tanh-squashed diagonal-Gaussian actor `pi(a|s)`: an MLP trunk, then linear heads for the
/// pre-tanh mean and log standard deviation.
pub struct GaussianActor {
    pub config: ActorConfig,
    pub vs: nn::VarStore,
    trunk: nn::Sequential,
    mean_head: nn::Linear,
    log_std_head: nn::Linear,
}

impl GaussianActor {
    /// A freshly initialised actor (PyTorch's default Linear initialisation); seed libtorch
    /// first, e.g. with [`crate::with_torch_seed`], for reproducible weights.
    pub fn new(config: ActorConfig, device: Device) -> Self {
        let vs = nn::VarStore::new(device);
        let root = vs.root();
        let mut trunk = nn::seq();
        let mut width = config.obs_dim as i64;
        for (i, &h) in config.hidden.iter().enumerate() {
            trunk = trunk
                .add(nn::linear(
                    &root / format!("fc{i}"),
                    width,
                    h as i64,
                    Default::default(),
                ))
                .add_fn(|x| x.relu());
            width = h as i64;
        }
        let act = config.act_dim as i64;
        let mean_head = nn::linear(&root / "mean", width, act, Default::default());
        let log_std_head = nn::linear(&root / "log_std", width, act, Default::default());
        Self {
            config,
            vs,
            trunk,
            mean_head,
            log_std_head,
        }
    }

    pub fn device(&self) -> Device {
        self.vs.device()
    }

    /// Pre-tanh `(mean, log_std)` for a batch of observations `[B, obs_dim]`.
    pub fn forward(&self, obs: &Tensor) -> (Tensor, Tensor) {
        let h = self.trunk.forward(obs);
        let mean = self.mean_head.forward(&h);
        let log_std = self
            .log_std_head
            .forward(&h)
            .clamp(LOG_STD_MIN, LOG_STD_MAX);
        (mean, log_std)
    }

    /// Writes `(mean, log_std)` for `obs` (a row-major batch of observations) without
    /// recording gradients.
    pub fn gaussian_params(&self, obs: &[f32], mean_out: &mut [f32], log_std_out: &mut [f32]) {
        let batch = (obs.len() / self.config.obs_dim) as i64;
        let (mean, log_std) = tch::no_grad(|| {
            let x = Tensor::from_slice(obs)
                .view([batch, self.config.obs_dim as i64])
                .to_device(self.device());
            self.forward(&x)
        });
        copy_to_slice(&mean, mean_out);
        copy_to_slice(&log_std, log_std_out);
    }

    /// Copies every weight of `other` (same shape) into this actor.
    pub fn copy_from(&mut self, other: &GaussianActor) -> Result<(), tch::TchError> {
        self.vs.copy(&other.vs)
    }

    /// A deep copy with its own weights (e.g. to freeze the actor into an advisor).
    pub fn deep_copy(&self) -> Self {
        let mut copy = Self::new(self.config.clone(), self.device());
        copy.copy_from(self).expect("same architecture");
        copy
    }
}

pub(crate) fn copy_to_slice(t: &Tensor, out: &mut [f32]) {
    let t = t.to_kind(Kind::Float).to_device(Device::Cpu).contiguous();
    t.copy_data(out, out.len());
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::with_torch_seed;

    fn config() -> ActorConfig {
        ActorConfig::new(3, 2, ActionScale::new(vec![-2.0, -1.0], vec![2.0, 1.0]))
    }

    #[test]
    fn shapes_and_log_std_clamp() {
        let actor = with_torch_seed(0, || GaussianActor::new(config(), Device::Cpu));
        let obs = Tensor::from_slice(&[1e6f32, -1e6, 1e6, 0.0, 0.0, 0.0]).view([2, 3]);
        let (mean, log_std) = actor.forward(&obs);
        assert_eq!(mean.size(), [2, 2]);
        assert_eq!(log_std.size(), [2, 2]);
        let max = log_std.max().double_value(&[]);
        let min = log_std.min().double_value(&[]);
        assert!(max <= LOG_STD_MAX && min >= LOG_STD_MIN, "{min} {max}");
    }

    #[test]
    fn seeded_initialisation_is_reproducible_and_deep_copy_is_independent() {
        let a = with_torch_seed(7, || GaussianActor::new(config(), Device::Cpu));
        let b = with_torch_seed(7, || GaussianActor::new(config(), Device::Cpu));
        let obs = [0.1f32, 0.2, 0.3];
        let (mut ma, mut la, mut mb, mut lb) = ([0.0; 2], [0.0; 2], [0.0; 2], [0.0; 2]);
        a.gaussian_params(&obs, &mut ma, &mut la);
        b.gaussian_params(&obs, &mut mb, &mut lb);
        assert_eq!((ma, la), (mb, lb));

        let copy = a.deep_copy();
        tch::no_grad(|| {
            for (_, mut v) in a.vs.variables() {
                let _ = v.fill_(0.0);
            }
        });
        let (mut mc, mut lc) = ([0.0; 2], [0.0; 2]);
        copy.gaussian_params(&obs, &mut mc, &mut lc);
        assert_eq!((mc, lc), (mb, lb), "the copy must not share storage");
    }
}
