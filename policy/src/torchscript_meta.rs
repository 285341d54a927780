//! What a TorchScript advisor says about itself: `extra/selftransfer.json` in its archive, the
//! place `torch.jit.save(..., _extra_files=...)` writes and `torch.jit.load(...,
//! _extra_files=...)` reads. `selftransfer export` and `scripts/import-sb3` write it;
//! `eval` takes the environment from it and loading checks the dimensions against it.

use std::io::{Read, Seek, Write};
use std::path::Path;

use serde::{Deserialize, Serialize};

/// The extra file's name inside the archive's `extra/` folder.
pub const METADATA_FILE: &str = "selftransfer.json";
/// The `format` field's value.
pub const METADATA_FORMAT: &str = "selftransfer-advisor";
/// The `version` field of what this build writes (and the newest it reads).
pub const METADATA_VERSION: u32 = 1;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TorchScriptMetadata {
    /// Always [`METADATA_FORMAT`].
    pub format: String,
    /// [`METADATA_VERSION`] when written by this build.
    pub version: u32,
    pub obs_dim: usize,
    pub act_dim: usize,
    /// The env's action bounds, onto which the tanh-squashed action is mapped.
    pub action_low: Vec<f32>,
    pub action_high: Vec<f32>,
    /// The environment trained on, as the registry names it (where known).
    pub env: Option<String>,
    /// What wrote the module, e.g. `selftransfer 0.1.0 export of runs/p1`.
    pub source: String,
}

/// The archive's top folder (every entry of a TorchScript file lives under one).
fn archive_root<R: Read + Seek>(zip: &zip::ZipArchive<R>) -> Option<String> {
    zip.file_names()
        .next()
        .and_then(|n| n.split_once('/'))
        .map(|(root, _)| root.to_owned())
}

impl TorchScriptMetadata {
    /// The metadata of a TorchScript file's bytes: `Ok(None)` where it has none (any module
    /// saved without it), an error where it is there but unreadable or of a newer version.
    pub fn from_bytes(bytes: &[u8]) -> Result<Option<Self>, String> {
        let Ok(mut zip) = zip::ZipArchive::new(std::io::Cursor::new(bytes)) else {
            return Ok(None);
        };
        let Some(root) = archive_root(&zip) else {
            return Ok(None);
        };
        let mut text = String::new();
        match zip.by_name(&format!("{root}/extra/{METADATA_FILE}")) {
            Ok(mut f) => f
                .read_to_string(&mut text)
                .map_err(|e| format!("reading extra/{METADATA_FILE}: {e}"))?,
            Err(_) => return Ok(None),
        };
        let meta: Self = serde_json::from_str(&text)
            .map_err(|e| format!("extra/{METADATA_FILE} is not valid metadata: {e}"))?;
        if meta.format != METADATA_FORMAT || meta.version > METADATA_VERSION {
            return Err(format!(
                "extra/{METADATA_FILE} is format {:?} version {}; this build reads {METADATA_FORMAT:?} up to version {METADATA_VERSION}",
                meta.format, meta.version
            ));
        }
        if meta.action_low.len() != meta.act_dim || meta.action_high.len() != meta.act_dim {
            return Err(format!(
                "extra/{METADATA_FILE}: action bounds of {} and {} values for {} action dimensions",
                meta.action_low.len(),
                meta.action_high.len(),
                meta.act_dim
            ));
        }
        Ok(Some(meta))
    }

    /// The metadata of the TorchScript file at `path` (see [`Self::from_bytes`]).
    pub fn read(path: &Path) -> Result<Option<Self>, String> {
        let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
        Self::from_bytes(&bytes)
    }

    /// Adds this metadata to the TorchScript file at `path` (one written by libtorch, which
    /// cannot write extra files itself), stored uncompressed as libtorch writes its records.
    pub fn append_to(&self, path: &Path) -> std::io::Result<()> {
        let invalid =
            |e: zip::result::ZipError| std::io::Error::new(std::io::ErrorKind::InvalidData, e);
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(path)?;
        let root =
            archive_root(&zip::ZipArchive::new(&file).map_err(invalid)?).ok_or_else(|| {
                std::io::Error::new(std::io::ErrorKind::InvalidData, "an empty archive")
            })?;
        let mut zip = zip::ZipWriter::new_append(file).map_err(invalid)?;
        let options =
            zip::write::FileOptions::default().compression_method(zip::CompressionMethod::Stored);
        zip.start_file(format!("{root}/extra/{METADATA_FILE}"), options)
            .map_err(invalid)?;
        zip.write_all(serde_json::to_string_pretty(self)?.as_bytes())?;
        zip.finish().map_err(invalid)?.sync_all()
    }
}
