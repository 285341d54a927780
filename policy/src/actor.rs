use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor, nn};

use crate::{ActionScale, FlatParams};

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

/// Arithmetic of the networks in SAC updates. `Bf16` runs every layer in bfloat16 from bf16
/// copies of the f32 master weights, which receive the gradients ("mixed precision"); losses,
/// log-probabilities and the optimiser stay f32. `Auto` is bf16 on a CPU with native bf16
/// arithmetic and f32 everywhere else (see [`Precision::resolve`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    #[default]
    Auto,
    F32,
    Bf16,
}

impl Precision {
    /// The name used on the command line and in configs.
    pub fn name(self) -> &'static str {
        match self {
            Self::Auto => "auto",
            Self::F32 => "f32",
            Self::Bf16 => "bf16",
        }
    }

    /// The precision an update on `device` runs in: `Auto` becomes `Bf16` on a CPU with native
    /// bf16 arithmetic ([`cpu_has_native_bf16`]) and `F32` otherwise (on accelerators too: bf16
    /// learning is shown equal only on the CPU, results/pendulum-bf16). Without native units
    /// a bf16 update runs over 30x slower than f32 (docs/ARCHITECTURE.md, "What bounds each part").
    pub fn resolve(self, device: Device) -> Self {
        match self {
            Self::Auto if device == Device::Cpu && cpu_has_native_bf16() => Self::Bf16,
            Self::Auto => Self::F32,
            chosen => chosen,
        }
    }

    /// The tensor kind of the layers (`Auto` as resolved for the CPU).
    pub fn kind(self) -> Kind {
        match self.resolve(Device::Cpu) {
            Self::Bf16 => Kind::BFloat16,
            _ => Kind::Float,
        }
    }
}

/// Whether this CPU has bf16 dot products in hardware (AVX512-BF16; every CPU with AMX-BF16 has
/// it too, and oneDNN then uses the AMX tiles).
pub fn cpu_has_native_bf16() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512bf16")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

impl std::fmt::Display for Precision {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Precision {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(Self::Auto),
            "f32" | "fp32" => Ok(Self::F32),
            "bf16" => Ok(Self::Bf16),
            _ => Err(format!(
                "unknown precision {s:?}: expected auto, f32 or bf16"
            )),
        }
    }
}

/// Layer weights `(weight, bias)` in one precision; casting is differentiable, so gradients
/// of a bf16 forward reach the f32 master weights.
pub fn cast_layers(layers: &[(Tensor, Tensor)], precision: Precision) -> Vec<(Tensor, Tensor)> {
    let k = precision.kind();
    layers
        .iter()
        .map(|(w, b)| {
            if w.kind() == k {
                (w.shallow_clone(), b.shallow_clone())
            } else {
                (w.to_kind(k), b.to_kind(k))
            }
        })
        .collect()
}

/// PyTorch's `nn.Linear` initialisation: weights and biases uniform in +-1/sqrt(fan_in).
pub(crate) fn linear_vars(path: nn::Path, fan_in: i64, fan_out: i64) -> (Tensor, Tensor) {
    let bound = 1.0 / (fan_in as f64).sqrt();
    let init = nn::Init::Uniform {
        lo: -bound,
        up: bound,
    };
    (
        path.var("weight", &[fan_out, fan_in], init),
        path.var("bias", &[fan_out], init),
    )
}

/// The tanh-squashed diagonal-Gaussian actor `pi(a|s)`: an MLP trunk, then one linear head
/// whose outputs are the pre-tanh mean and log standard deviation.
pub struct GaussianActor {
    pub config: ActorConfig,
    pub vs: nn::VarStore,
    /// Trunk layers `(weight [out, in], bias [out])`, then the head.
    layers: Vec<(Tensor, Tensor)>,
    pub params: FlatParams,
}

impl GaussianActor {
    /// A freshly initialised actor; seed libtorch first, e.g. with [`crate::with_torch_seed`],
    /// for reproducible weights.
    pub fn new(config: ActorConfig, device: Device) -> Self {
        let vs = nn::VarStore::new(device);
        let root = vs.root();
        let mut layers = Vec::new();
        let mut width = config.obs_dim as i64;
        for (i, &h) in config.hidden.iter().enumerate() {
            layers.push(linear_vars(&root / format!("fc{i}"), width, h as i64));
            width = h as i64;
        }
        layers.push(linear_vars(
            &root / "head",
            width,
            2 * config.act_dim as i64,
        ));
        let params = FlatParams::adopt(
            layers
                .iter()
                .flat_map(|(w, b)| [w.shallow_clone(), b.shallow_clone()])
                .collect(),
        );
        Self {
            config,
            vs,
            layers,
            params,
        }
    }

    pub fn device(&self) -> Device {
        self.vs.device()
    }

    /// Pre-tanh `(mean, log_std)` for a batch of observations `[B, obs_dim]`, in f32.
    pub fn forward(&self, obs: &Tensor) -> (Tensor, Tensor) {
        self.forward_layers(&self.layers, obs)
    }

    /// The weights in `precision`, to pass to [`GaussianActor::forward_layers`] (cast once per
    /// update, used for s and s').
    pub fn layers_as(&self, precision: Precision) -> Vec<(Tensor, Tensor)> {
        cast_layers(&self.layers, precision)
    }

    /// The forward pass with given weights (e.g. bf16 copies); `(mean, log_std)` are f32.
    pub fn forward_layers(&self, layers: &[(Tensor, Tensor)], obs: &Tensor) -> (Tensor, Tensor) {
        let (head, trunk) = layers.split_last().expect("at least a head");
        let mut h = obs.to_kind(head.0.kind());
        for (w, b) in trunk {
            h = h.linear(w, Some(b)).relu();
        }
        let out = h.linear(&head.0, Some(&head.1)).to_kind(Kind::Float);
        let parts = out.chunk(2, -1);
        (
            parts[0].shallow_clone(),
            parts[1].clamp(LOG_STD_MIN, LOG_STD_MAX),
        )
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
        tch::no_grad(|| self.params.flat.f_copy_(&other.params.flat))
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
    fn bf16_forward_stays_close_to_f32() {
        let actor = with_torch_seed(1, || GaussianActor::new(config(), Device::Cpu));
        let obs = Tensor::from_slice(&[0.3f32, -0.2, 0.9]).view([1, 3]);
        let (m32, l32) = actor.forward(&obs);
        let (m16, l16) = actor.forward_layers(&actor.layers_as(Precision::Bf16), &obs);
        assert_eq!(m16.kind(), Kind::Float);
        let diff = (m32 - m16)
            .abs()
            .max()
            .double_value(&[])
            .max((l32 - l16).abs().max().double_value(&[]));
        assert!(diff < 0.02, "bf16 deviates by {diff}");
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
            let _ = a.params.flat.shallow_clone().fill_(0.0);
        });
        let (mut mc, mut lc) = ([0.0; 2], [0.0; 2]);
        copy.gaussian_params(&obs, &mut mc, &mut lc);
        assert_eq!((mc, lc), (mb, lb), "the copy must not share storage");
        a.gaussian_params(&obs, &mut ma, &mut la);
        assert_eq!(ma, [0.0, 0.0], "VarStore variables live in the flat buffer");
    }
}
