//! A frozen advisor: any policy that maps a batch of observations to the pre-tanh Gaussian
//! `(mean, log_std)`. Either one of our actors (a snapshot) or a TorchScript module from any
//! source whose `forward(obs [B, obs_dim])` returns the tuple `(mean, log_std)` (the layout of
//! Stable-Baselines3's SAC actor) or one tensor `[B, 2 act_dim]` holding mean then log_std
//! (what `selftransfer export` writes: a traced module has a single output).

use std::path::Path;

use tch::{CModule, Device, IValue, Kind, Tensor};

use crate::actor::copy_to_slice;
use crate::{GaussianActor, SnapshotError, TorchScriptMetadata};

/// The environment variable that sets the libtorch threads of the advisor's forward pass.
pub const ADVISOR_THREADS_ENV: &str = "SELFTRANSFER_ADVISOR_THREADS";

/// libtorch threads for the advisor's forward pass, wherever it runs (the advisor service's
/// engine, `advise --snapshot`, the rollout worker): `SELFTRANSFER_ADVISOR_THREADS`, default 1.
/// One value for every path, because the thread count can change the last bits of a matrix
/// product, and the paths must answer alike. One thread is also the fastest for the service: a
/// batch's forward is small and the intersections run on their own threads.
pub fn advisor_torch_threads() -> Result<i32, String> {
    match std::env::var(ADVISOR_THREADS_ENV) {
        Err(_) => Ok(1),
        Ok(v) => match v.trim().parse::<i32>() {
            Ok(n) if (1..=1024).contains(&n) => Ok(n),
            _ => Err(format!(
                "{ADVISOR_THREADS_ENV}={v:?}: must be a whole number of threads from 1 to 1024"
            )),
        },
    }
}

/// Anything that maps observations to the pre-tanh Gaussian `(mean, log_std)`: our actor, or
/// a loaded advisor (snapshot or TorchScript). What `eval` and `render` act with.
pub trait GaussianPolicy {
    fn obs_dim(&self) -> usize;
    fn act_dim(&self) -> usize;
    /// Writes `(mean, log_std)` for a row-major batch of observations.
    fn gaussian_params(&self, obs: &[f32], mean: &mut [f32], log_std: &mut [f32]);
}

impl GaussianPolicy for GaussianActor {
    fn obs_dim(&self) -> usize {
        self.config.obs_dim
    }
    fn act_dim(&self) -> usize {
        self.config.act_dim
    }
    fn gaussian_params(&self, obs: &[f32], mean: &mut [f32], log_std: &mut [f32]) {
        GaussianActor::gaussian_params(self, obs, mean, log_std)
    }
}

impl GaussianPolicy for AdvisorPolicy {
    fn obs_dim(&self) -> usize {
        AdvisorPolicy::obs_dim(self)
    }
    fn act_dim(&self) -> usize {
        AdvisorPolicy::act_dim(self)
    }
    fn gaussian_params(&self, obs: &[f32], mean: &mut [f32], log_std: &mut [f32]) {
        AdvisorPolicy::gaussian_params(self, obs, mean, log_std)
    }
}

pub enum AdvisorPolicy {
    Native(GaussianActor),
    TorchScript {
        module: CModule,
        obs_dim: usize,
        act_dim: usize,
        device: Device,
        /// What the module says about itself, where it does.
        metadata: Option<TorchScriptMetadata>,
    },
}

#[derive(Debug, thiserror::Error)]
pub enum AdvisorError {
    #[error(transparent)]
    Snapshot(#[from] SnapshotError),
    #[error("{path}: not a selftransfer snapshot, and not loadable as TorchScript: {source}")]
    NotTorchScript { path: String, source: tch::TchError },
    #[error("{path}: {reason}")]
    BadShape { path: String, reason: String },
}

impl AdvisorPolicy {
    /// Loads a snapshot of ours or a TorchScript module; checks it against `obs_dim`.
    pub fn load(path: &Path, obs_dim: usize, device: Device) -> Result<Self, AdvisorError> {
        let bytes = std::fs::read(path).map_err(|source| SnapshotError::Io {
            path: path.to_owned(),
            source,
        })?;
        Self::from_bytes(&bytes, &path.display().to_string(), obs_dim, device)
    }

    /// Parses the bytes of a snapshot of ours or of a TorchScript module (e.g. received over
    /// gRPC); `origin` names them in errors. Checks the advisor against `obs_dim`.
    pub fn from_bytes(
        bytes: &[u8],
        origin: &str,
        obs_dim: usize,
        device: Device,
    ) -> Result<Self, AdvisorError> {
        let advisor = if bytes.starts_with(crate::snapshot::MAGIC) {
            let (actor, _) = GaussianActor::load_snapshot_bytes(bytes, device)?;
            AdvisorPolicy::Native(actor)
        } else {
            Self::torchscript_from_bytes(bytes, origin, obs_dim, device)?
        };
        if advisor.obs_dim() != obs_dim {
            return Err(AdvisorError::BadShape {
                path: origin.to_owned(),
                reason: format!(
                    "advisor expects {}-dimensional observations, the env has {obs_dim}",
                    advisor.obs_dim()
                ),
            });
        }
        Ok(advisor)
    }

    /// Loads a TorchScript module and probes its output layout with one zero observation;
    /// where the module carries metadata, its dimensions must be the module's and the env's.
    pub fn torchscript_from_bytes(
        bytes: &[u8],
        origin: &str,
        obs_dim: usize,
        device: Device,
    ) -> Result<Self, AdvisorError> {
        let bad_shape = |reason: String| AdvisorError::BadShape {
            path: origin.to_owned(),
            reason,
        };
        let metadata = TorchScriptMetadata::from_bytes(bytes).map_err(bad_shape)?;
        if let Some(m) = &metadata
            && m.obs_dim != obs_dim
        {
            return Err(bad_shape(format!(
                "its metadata says {}-dimensional observations, the env has {obs_dim}",
                m.obs_dim
            )));
        }
        let module = CModule::load_data_on_device(&mut std::io::Cursor::new(bytes), device)
            .map_err(|source| AdvisorError::NotTorchScript {
                path: origin.to_owned(),
                source,
            })?;
        let probe = Tensor::zeros([1, obs_dim as i64], (Kind::Float, device));
        let (mean, log_std) =
            tch::no_grad(|| torchscript_forward(&module, &probe)).map_err(bad_shape)?;
        if log_std.size() != mean.size() {
            return Err(bad_shape("mean and log_std differ in shape".into()));
        }
        let act_dim = mean.size()[1] as usize;
        if let Some(m) = &metadata
            && m.act_dim != act_dim
        {
            return Err(bad_shape(format!(
                "its metadata says {} action dimensions, its forward gives {act_dim}",
                m.act_dim
            )));
        }
        Ok(AdvisorPolicy::TorchScript {
            module,
            obs_dim,
            act_dim,
            device,
            metadata,
        })
    }

    /// The metadata of a TorchScript advisor that carries it.
    pub fn metadata(&self) -> Option<&TorchScriptMetadata> {
        match self {
            Self::TorchScript { metadata, .. } => metadata.as_ref(),
            Self::Native(_) => None,
        }
    }

    pub fn obs_dim(&self) -> usize {
        match self {
            Self::Native(a) => a.config.obs_dim,
            Self::TorchScript { obs_dim, .. } => *obs_dim,
        }
    }

    pub fn act_dim(&self) -> usize {
        match self {
            Self::Native(a) => a.config.act_dim,
            Self::TorchScript { act_dim, .. } => *act_dim,
        }
    }

    /// Writes the advisor's `(mean, log_std)` for a row-major batch of observations; panics
    /// where [`AdvisorPolicy::try_gaussian_params`] fails.
    pub fn gaussian_params(&self, obs: &[f32], mean: &mut [f32], log_std: &mut [f32]) {
        if let Err(e) = self.try_gaussian_params(obs, mean, log_std) {
            panic!("the advisor's forward pass failed: {e}");
        }
    }

    /// Writes the advisor's `(mean, log_std)` for a row-major batch of observations. A
    /// TorchScript module that raises, or returns other shapes than `[B, act_dim]`, is an
    /// error. The values are not checked for finiteness.
    pub fn try_gaussian_params(
        &self,
        obs: &[f32],
        mean: &mut [f32],
        log_std: &mut [f32],
    ) -> Result<(), String> {
        match self {
            Self::Native(a) => {
                a.gaussian_params(obs, mean, log_std);
                Ok(())
            }
            Self::TorchScript {
                module,
                obs_dim,
                act_dim,
                device,
                ..
            } => {
                let batch = (obs.len() / obs_dim) as i64;
                let x = Tensor::from_slice(obs)
                    .view([batch, *obs_dim as i64])
                    .to_device(*device);
                let (m, l) = tch::no_grad(|| torchscript_forward(module, &x))?;
                let expected = [batch, *act_dim as i64];
                if m.size() != expected || l.size() != expected {
                    return Err(format!(
                        "forward returned mean {:?} and log_std {:?} for {batch} observations; \
                         expected {expected:?}",
                        m.size(),
                        l.size()
                    ));
                }
                let l = l
                    .f_clamp(crate::LOG_STD_MIN, crate::LOG_STD_MAX)
                    .map_err(|e| format!("clamping log_std failed: {e}"))?;
                copy_to_slice(&m, mean);
                copy_to_slice(&l, log_std);
                Ok(())
            }
        }
    }
}

fn torchscript_forward(module: &CModule, obs: &Tensor) -> Result<(Tensor, Tensor), String> {
    let out = module
        .forward_is(&[IValue::Tensor(obs.shallow_clone())])
        .map_err(|e| format!("forward failed: {e}"))?;
    match out {
        IValue::Tuple(mut v) if v.len() == 2 => match (v.remove(0), v.remove(0)) {
            (IValue::Tensor(m), IValue::Tensor(l)) if m.dim() == 2 => {
                Ok((m.to_kind(Kind::Float), l.to_kind(Kind::Float)))
            }
            _ => Err("forward must return two [B, act_dim] tensors".into()),
        },
        // The layout our exporter writes (a traced method returns one tensor).
        IValue::Tensor(t) if t.dim() == 2 && t.size()[1] % 2 == 0 => {
            let parts = t.to_kind(Kind::Float).chunk(2, -1);
            Ok((parts[0].shallow_clone(), parts[1].shallow_clone()))
        }
        _ => Err("forward must return a (mean, log_std) tuple or one [B, 2 act_dim] tensor".into()),
    }
}

impl GaussianActor {
    /// Exports the actor as TorchScript: `forward(obs [B, obs_dim]) -> [B, 2 act_dim]`, the
    /// pre-tanh mean then log_std, with its metadata (dimensions, action bounds, `env` where
    /// known, `source`) as the extra file `selftransfer.json`. The weights are constants of the
    /// traced graph, on the CPU.
    pub fn export_torchscript(
        &self,
        path: &Path,
        env: Option<&str>,
        source: &str,
    ) -> Result<(), tch::TchError> {
        let probe = Tensor::zeros(
            [1, self.config.obs_dim as i64],
            (Kind::Float, self.device()),
        );
        // Weights enter the trace as constants, so they must not require gradients; detach
        // them before tracing starts (a detach inside the trace is itself recorded).
        let frozen: Vec<(Tensor, Tensor)> = self
            .layers_as(crate::Precision::F32)
            .iter()
            .map(|(w, b)| (w.detach(), b.detach()))
            .collect();
        let module = tch::no_grad(|| {
            CModule::create_by_tracing("SelfTransferActor", "forward", &[probe], &mut |inputs| {
                let (mean, log_std) = self.forward_layers(&frozen, &inputs[0]);
                vec![Tensor::cat(&[mean, log_std], -1)]
            })
        })?;
        let tmp = path.with_extension("tmp.pt");
        module.save(&tmp)?;
        let scale = &self.config.action_scale;
        TorchScriptMetadata {
            format: crate::METADATA_FORMAT.into(),
            version: crate::METADATA_VERSION,
            obs_dim: self.config.obs_dim,
            act_dim: self.config.act_dim,
            action_low: scale.low.clone(),
            action_high: scale.high.clone(),
            env: env.map(str::to_owned),
            source: source.to_owned(),
        }
        .append_to(&tmp)
        .map_err(tch::TchError::Io)?;
        std::fs::rename(&tmp, path).map_err(tch::TchError::Io)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{ActionScale, ActorConfig, with_torch_seed};

    #[test]
    fn snapshot_and_torchscript_advisors_agree_with_the_actor() {
        let dir = tempfile::tempdir().unwrap();
        let config = ActorConfig::new(3, 2, ActionScale::new(vec![-1.0; 2], vec![1.0; 2]));
        let actor = with_torch_seed(5, || GaussianActor::new(config, Device::Cpu));
        let (snap, ts) = (dir.path().join("a.st"), dir.path().join("a.pt"));
        actor.save_snapshot(&snap, 1, "").unwrap();
        actor
            .export_torchscript(&ts, Some("pendulum"), "test")
            .unwrap();
        let meta = crate::TorchScriptMetadata::read(&ts).unwrap().unwrap();
        assert_eq!((meta.obs_dim, meta.act_dim), (3, 2));
        assert_eq!(meta.action_high, [1.0, 1.0]);
        assert_eq!(meta.env.as_deref(), Some("pendulum"));
        assert!(crate::TorchScriptMetadata::read(&snap).unwrap().is_none());

        let obs = [0.2f32, -0.4, 0.9, 1.0, 0.0, -1.0];
        let (mut m0, mut l0) = ([0.0; 4], [0.0; 4]);
        actor.gaussian_params(&obs, &mut m0, &mut l0);
        for path in [&snap, &ts] {
            let adv = AdvisorPolicy::load(path, 3, Device::Cpu).unwrap();
            assert_eq!((adv.obs_dim(), adv.act_dim()), (3, 2));
            let (mut m, mut l) = ([0.0; 4], [0.0; 4]);
            adv.gaussian_params(&obs, &mut m, &mut l);
            for k in 0..4 {
                assert!(
                    (m[k] - m0[k]).abs() < 1e-5 && (l[k] - l0[k]).abs() < 1e-5,
                    "{path:?}"
                );
            }
        }
        let err = AdvisorPolicy::load(&snap, 4, Device::Cpu)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("3-dimensional"), "{err}");
        let err = AdvisorPolicy::load(&ts, 4, Device::Cpu)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("metadata says 3-dimensional"), "{err}");
        std::fs::write(dir.path().join("junk.pt"), b"junk").unwrap();
        let err = AdvisorPolicy::load(&dir.path().join("junk.pt"), 3, Device::Cpu)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("not loadable as TorchScript"), "{err}");
    }
}
