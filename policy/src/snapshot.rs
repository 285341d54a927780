//! Versioned, checksummed files holding weights or other binary state.
//!
//! Layout: the magic line `SELFTRANSFER-BUNDLE\n`, a little-endian `u32` header length, a JSON
//! header `{format, kind, meta, payload_len, sha256}`, then the payload. A wrong magic, kind,
//! length or checksum is reported as such rather than surfacing as a libtorch parse error.

use std::io::Cursor;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use tch::Device;

use crate::{ActorConfig, GaussianActor, io};

pub(crate) const MAGIC: &[u8] = b"SELFTRANSFER-BUNDLE\n";
/// Bumped when the layout changes; older readers refuse newer files.
pub const FORMAT_VERSION: u32 = 1;
/// Headers larger than this are refused (protects against reading garbage as a length).
const MAX_HEADER: usize = 1 << 20;

#[derive(Debug, thiserror::Error)]
pub enum SnapshotError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not a selftransfer file (bad magic)")]
    NotABundle { path: PathBuf },
    #[error("{path}: holds a {found:?}, expected a {expected:?}")]
    WrongKind {
        path: PathBuf,
        found: String,
        expected: String,
    },
    #[error(
        "{path}: format version {found} is newer than this build understands ({FORMAT_VERSION})"
    )]
    UnsupportedVersion { path: PathBuf, found: u32 },
    #[error("{path}: corrupt: {reason}")]
    Corrupt { path: PathBuf, reason: String },
    #[error("{path}: invalid actor metadata: {reason}")]
    Invalid { path: PathBuf, reason: String },
    #[error("{path}: weights do not fit: {source}")]
    Torch {
        path: PathBuf,
        source: tch::TchError,
    },
}

#[derive(Serialize, Deserialize)]
struct Header {
    format: u32,
    kind: String,
    meta: serde_json::Value,
    payload_len: u64,
    sha256: String,
}

/// Writes a bundle atomically.
pub fn write_bundle(
    path: &Path,
    kind: &str,
    meta: serde_json::Value,
    payload: &[u8],
) -> Result<(), SnapshotError> {
    io::write_atomic(path, &bundle_bytes(kind, meta, payload)).map_err(|source| SnapshotError::Io {
        path: path.to_owned(),
        source,
    })
}

/// A bundle in memory: magic, header length, JSON header (with the payload's SHA-256), payload.
pub fn bundle_bytes(kind: &str, meta: serde_json::Value, payload: &[u8]) -> Vec<u8> {
    let header = Header {
        format: FORMAT_VERSION,
        kind: kind.to_owned(),
        meta,
        payload_len: payload.len() as u64,
        sha256: hex::encode(Sha256::digest(payload)),
    };
    let header = serde_json::to_vec(&header).expect("header serialises");
    let mut bytes = Vec::with_capacity(MAGIC.len() + 4 + header.len() + payload.len());
    bytes.extend_from_slice(MAGIC);
    bytes.extend_from_slice(&(header.len() as u32).to_le_bytes());
    bytes.extend_from_slice(&header);
    bytes.extend_from_slice(payload);
    bytes
}

/// Reads and verifies a bundle of the expected kind: returns its metadata and payload.
pub fn read_bundle(path: &Path, kind: &str) -> Result<(serde_json::Value, Vec<u8>), SnapshotError> {
    let bytes = std::fs::read(path).map_err(|source| SnapshotError::Io {
        path: path.to_owned(),
        source,
    })?;
    parse_bundle(path, &bytes, kind)
}

/// Verifies a bundle held in memory (`origin` names it in errors).
pub fn parse_bundle(
    origin: &Path,
    bytes: &[u8],
    kind: &str,
) -> Result<(serde_json::Value, Vec<u8>), SnapshotError> {
    let path = origin.to_owned();
    let corrupt = |reason: String| SnapshotError::Corrupt {
        path: origin.to_owned(),
        reason,
    };
    let rest = bytes
        .strip_prefix(MAGIC)
        .ok_or_else(|| SnapshotError::NotABundle { path: path.clone() })?;
    if rest.len() < 4 {
        return Err(corrupt("truncated header length".into()));
    }
    let header_len = u32::from_le_bytes(rest[..4].try_into().unwrap()) as usize;
    if header_len > MAX_HEADER || rest.len() < 4 + header_len {
        return Err(corrupt(format!(
            "header length {header_len} does not fit the file"
        )));
    }
    let header: Header = serde_json::from_slice(&rest[4..4 + header_len])
        .map_err(|e| corrupt(format!("unreadable header: {e}")))?;
    if header.format > FORMAT_VERSION {
        return Err(SnapshotError::UnsupportedVersion {
            path,
            found: header.format,
        });
    }
    if header.kind != kind {
        return Err(SnapshotError::WrongKind {
            path,
            found: header.kind,
            expected: kind.to_owned(),
        });
    }
    let payload = &rest[4 + header_len..];
    if payload.len() as u64 != header.payload_len {
        return Err(corrupt(format!(
            "payload is {} bytes, header says {}",
            payload.len(),
            header.payload_len
        )));
    }
    if hex::encode(Sha256::digest(payload)) != header.sha256 {
        return Err(corrupt("checksum mismatch".into()));
    }
    Ok((header.meta, payload.to_vec()))
}

/// What an actor snapshot records besides its weights.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SnapshotMeta {
    pub actor: ActorConfig,
    /// Monotonic version of the policy (e.g. the learner's update count or advisor generation).
    pub policy_version: u64,
    /// Free-form provenance, e.g. the env name and run id.
    #[serde(default)]
    pub note: String,
}

const ACTOR_KIND: &str = "gaussian-actor";

/// Largest observation, action or hidden-layer width a snapshot may declare.
pub const MAX_WIDTH: usize = 1 << 16;
/// Most hidden layers a snapshot may declare.
pub const MAX_HIDDEN_LAYERS: usize = 64;

/// Checks an actor's shape from a snapshot's metadata before anything is allocated: every
/// width in `1..=MAX_WIDTH`, at most `MAX_HIDDEN_LAYERS` hidden layers, finite action bounds
/// (`low < high`, one pair per action dimension), and no more f32 parameters than
/// `payload_len` bytes can hold.
pub fn check_actor_shape(config: &ActorConfig, payload_len: usize) -> Result<(), String> {
    let width = |name: &str, w: usize| {
        if (1..=MAX_WIDTH).contains(&w) {
            Ok(())
        } else {
            Err(format!("{name} is {w}; it must be in 1..={MAX_WIDTH}"))
        }
    };
    width("obs_dim", config.obs_dim)?;
    width("act_dim", config.act_dim)?;
    if config.hidden.len() > MAX_HIDDEN_LAYERS {
        return Err(format!(
            "{} hidden layers; at most {MAX_HIDDEN_LAYERS} are allowed",
            config.hidden.len()
        ));
    }
    for (i, &h) in config.hidden.iter().enumerate() {
        width(&format!("hidden layer {i}'s width"), h)?;
    }
    let scale = &config.action_scale;
    if scale.low.len() != config.act_dim || scale.high.len() != config.act_dim {
        return Err(format!(
            "action_scale has {} low and {} high bounds for act_dim {}",
            scale.low.len(),
            scale.high.len(),
            config.act_dim
        ));
    }
    if let Some(i) = (0..config.act_dim).find(|&i| {
        let (l, h) = (scale.low[i], scale.high[i]);
        !(l.is_finite() && h.is_finite() && l < h)
    }) {
        return Err(format!(
            "action_scale bound {i} is [{}, {}]; bounds must be finite with low < high",
            scale.low[i], scale.high[i]
        ));
    }
    // The widths are bounded, so this cannot overflow (at most 65 layers of 2^16 x 2^17).
    let mut params: u64 = 0;
    let mut fan_in = config.obs_dim as u64;
    for fan_out in config.hidden.iter().copied().chain([2 * config.act_dim]) {
        params += fan_in * fan_out as u64 + fan_out as u64;
        fan_in = fan_out as u64;
    }
    if params * 4 > payload_len as u64 {
        return Err(format!(
            "the metadata describes {params} parameters ({} bytes of f32); the payload holds \
             {payload_len} bytes",
            params * 4
        ));
    }
    Ok(())
}

impl GaussianActor {
    /// Writes the weights and `meta` to `path` atomically.
    pub fn save_snapshot(
        &self,
        path: &Path,
        policy_version: u64,
        note: &str,
    ) -> Result<(), SnapshotError> {
        let bytes = self
            .snapshot_bytes(policy_version, note)
            .map_err(|source| SnapshotError::Torch {
                path: path.to_owned(),
                source,
            })?;
        io::write_atomic(path, &bytes).map_err(|source| SnapshotError::Io {
            path: path.to_owned(),
            source,
        })
    }

    /// The snapshot file's bytes, in memory (e.g. to send over gRPC).
    pub fn snapshot_bytes(
        &self,
        policy_version: u64,
        note: &str,
    ) -> Result<Vec<u8>, tch::TchError> {
        let mut weights = Vec::new();
        self.vs.save_to_stream(&mut weights)?;
        let meta = SnapshotMeta {
            actor: self.config.clone(),
            policy_version,
            note: note.to_owned(),
        };
        Ok(bundle_bytes(
            ACTOR_KIND,
            serde_json::to_value(meta).expect("metadata serialises"),
            &weights,
        ))
    }

    /// Loads an actor snapshot written by [`GaussianActor::save_snapshot`].
    pub fn load_snapshot(
        path: &Path,
        device: Device,
    ) -> Result<(Self, SnapshotMeta), SnapshotError> {
        let (meta, weights) = read_bundle(path, ACTOR_KIND)?;
        Self::from_snapshot_parts(path, meta, &weights, device)
    }

    /// Loads an actor snapshot from bytes in memory (e.g. received over gRPC).
    pub fn load_snapshot_bytes(
        bytes: &[u8],
        device: Device,
    ) -> Result<(Self, SnapshotMeta), SnapshotError> {
        let origin = Path::new("<bytes>");
        let (meta, weights) = parse_bundle(origin, bytes, ACTOR_KIND)?;
        Self::from_snapshot_parts(origin, meta, &weights, device)
    }

    fn from_snapshot_parts(
        path: &Path,
        meta: serde_json::Value,
        weights: &[u8],
        device: Device,
    ) -> Result<(Self, SnapshotMeta), SnapshotError> {
        let meta: SnapshotMeta =
            serde_json::from_value(meta).map_err(|e| SnapshotError::Corrupt {
                path: path.to_owned(),
                reason: format!("bad actor metadata: {e}"),
            })?;
        check_actor_shape(&meta.actor, weights.len()).map_err(|reason| SnapshotError::Invalid {
            path: path.to_owned(),
            reason,
        })?;
        let mut actor = GaussianActor::new(meta.actor.clone(), device);
        actor
            .vs
            .load_from_stream(Cursor::new(weights))
            .map_err(|source| SnapshotError::Torch {
                path: path.to_owned(),
                source,
            })?;
        Ok((actor, meta))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{ActionScale, with_torch_seed};

    fn actor(seed: u64) -> GaussianActor {
        let config = ActorConfig::new(4, 2, ActionScale::new(vec![-1.0; 2], vec![1.0; 2]));
        with_torch_seed(seed, || GaussianActor::new(config, Device::Cpu))
    }

    fn params(a: &GaussianActor) -> Vec<f32> {
        let (mut m, mut l) = (vec![0.0; 2], vec![0.0; 2]);
        a.gaussian_params(&[0.5, -0.5, 0.25, 1.0], &mut m, &mut l);
        m.into_iter().chain(l).collect()
    }

    #[test]
    fn round_trip_keeps_weights_and_meta() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("actor.st");
        let a = actor(1);
        a.save_snapshot(&path, 42, "test").unwrap();
        let (b, meta) = GaussianActor::load_snapshot(&path, Device::Cpu).unwrap();
        assert_eq!(params(&a), params(&b));
        assert_eq!(meta.policy_version, 42);
        assert_eq!(meta.actor, a.config);
        let bytes = std::fs::read(&path).unwrap();
        let (c, _) = GaussianActor::load_snapshot_bytes(&bytes, Device::Cpu).unwrap();
        assert_eq!(params(&a), params(&c));
    }

    #[test]
    fn corrupt_files_are_clear_errors() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("actor.st");
        actor(2).save_snapshot(&path, 1, "").unwrap();
        let mut bytes = std::fs::read(&path).unwrap();

        let last = bytes.len() - 10;
        bytes[last] ^= 0xff;
        std::fs::write(&path, &bytes).unwrap();
        let err = GaussianActor::load_snapshot(&path, Device::Cpu)
            .err()
            .unwrap();
        assert!(err.to_string().contains("checksum mismatch"), "{err}");

        std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
        let err = GaussianActor::load_snapshot(&path, Device::Cpu)
            .err()
            .unwrap();
        assert!(err.to_string().contains("payload is"), "{err}");

        std::fs::write(&path, b"hello").unwrap();
        let err = GaussianActor::load_snapshot(&path, Device::Cpu)
            .err()
            .unwrap();
        assert!(matches!(err, SnapshotError::NotABundle { .. }), "{err}");

        let err = GaussianActor::load_snapshot(&dir.path().join("missing"), Device::Cpu)
            .err()
            .unwrap();
        assert!(matches!(err, SnapshotError::Io { .. }), "{err}");
    }

    #[test]
    fn wrong_kind_and_wrong_shape_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.st");
        write_bundle(&path, "replay", serde_json::json!({}), b"abc").unwrap();
        let err = GaussianActor::load_snapshot(&path, Device::Cpu)
            .err()
            .unwrap();
        assert!(matches!(err, SnapshotError::WrongKind { .. }), "{err}");

        // Metadata claiming another shape than the weights hold.
        let a = actor(3);
        let mut weights = Vec::new();
        a.vs.save_to_stream(&mut weights).unwrap();
        let meta = SnapshotMeta {
            actor: a.config.clone(),
            policy_version: 0,
            note: String::new(),
        };
        let load_with_obs_dim = |obs_dim: usize| {
            let mut meta = meta.clone();
            meta.actor.obs_dim = obs_dim;
            write_bundle(
                &path,
                ACTOR_KIND,
                serde_json::to_value(&meta).unwrap(),
                &weights,
            )
            .unwrap();
            GaussianActor::load_snapshot(&path, Device::Cpu)
                .err()
                .unwrap()
        };
        // More parameters than the payload holds: refused before any network is built.
        let err = load_with_obs_dim(9);
        assert!(matches!(err, SnapshotError::Invalid { .. }), "{err}");
        // Fewer: the weights do not fit the network.
        let err = load_with_obs_dim(2);
        assert!(matches!(err, SnapshotError::Torch { .. }), "{err}");
    }

    fn changed(
        config: &ActorConfig,
        payload_len: usize,
        change: fn(&mut ActorConfig),
    ) -> Result<(), String> {
        let mut config = config.clone();
        change(&mut config);
        check_actor_shape(&config, payload_len)
    }

    #[test]
    fn impossible_shapes_are_refused_before_allocating() {
        let a = actor(4);
        let mut weights = Vec::new();
        a.vs.save_to_stream(&mut weights).unwrap();
        assert_eq!(check_actor_shape(&a.config, weights.len()), Ok(()));

        let (config, len) = (&a.config, weights.len());
        let hidden: [fn(&mut ActorConfig); 4] = [
            |c| c.hidden = vec![1 << 40],
            |c| c.hidden = vec![1 << 62, 1 << 62],
            |c| c.hidden = vec![0, 0],
            |c| c.hidden = vec![8; 65],
        ];
        for change in hidden {
            let err = changed(config, len, change).unwrap_err();
            assert!(err.contains("hidden"), "{err}");
        }
        let err = changed(config, len, |c| c.hidden = vec![4096, 4096]).unwrap_err();
        assert!(err.contains("payload holds"), "{err}");
        assert!(changed(config, len, |c| c.obs_dim = 0).is_err());
        assert!(changed(config, len, |c| c.act_dim = 1 << 20).is_err());
        let err = changed(config, len, |c| {
            c.act_dim = 3;
            c.action_scale = ActionScale {
                low: vec![-1.0],
                high: vec![1.0],
            };
        })
        .unwrap_err();
        assert!(err.contains("action_scale"), "{err}");
        let err = changed(config, len, |c| c.action_scale.high[1] = f32::NAN).unwrap_err();
        assert!(err.contains("bound 1"), "{err}");

        // Through the loader: one short line, no libtorch error.
        let mut meta = SnapshotMeta {
            actor: a.config.clone(),
            policy_version: 0,
            note: String::new(),
        };
        meta.actor.hidden = vec![1 << 62, 1 << 62];
        let bytes = bundle_bytes(ACTOR_KIND, serde_json::to_value(meta).unwrap(), &weights);
        let err = GaussianActor::load_snapshot_bytes(&bytes, Device::Cpu)
            .err()
            .unwrap();
        assert!(matches!(err, SnapshotError::Invalid { .. }), "{err}");
        assert_eq!(err.to_string().lines().count(), 1, "{err}");
    }
}
