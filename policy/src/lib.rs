//! The learner's and the advisor's policy: a tanh-squashed diagonal-Gaussian actor (tch),
//! its distribution maths, action scaling and versioned, checksummed weight snapshots.
//!
//! This crate knows nothing about environments or gRPC: observations and actions are tensors
//! or slices of `f32`.

mod actor;
mod advisor;
mod device;
pub mod distribution;
mod fastmath;
mod flat;
pub mod intersection;
pub mod io;
mod kernel;
mod scale;
mod snapshot;
mod torchscript_meta;

pub use actor::{
    ActorConfig, GaussianActor, LOG_STD_MAX, LOG_STD_MIN, Precision, cast_layers,
    cpu_has_native_bf16,
};
pub use advisor::{
    ADVISOR_THREADS_ENV, AdvisorError, AdvisorPolicy, GaussianPolicy, advisor_torch_threads,
};
pub use device::parse_device;
pub use flat::FlatParams;
pub use kernel::{KERNEL_ENV, cpu_has_avx512, describe as describe_kernel};
pub use scale::ActionScale;
pub use snapshot::{SnapshotError, SnapshotMeta, parse_bundle, read_bundle, write_bundle};
pub use torchscript_meta::{METADATA_FILE, METADATA_FORMAT, METADATA_VERSION, TorchScriptMetadata};

use std::sync::Mutex;

/// libtorch draws initial weights from one global generator. Building networks under this lock
/// right after seeding it makes initialisation reproducible even when tests build networks on
/// several threads at once.
static TORCH_SEED_LOCK: Mutex<()> = Mutex::new(());

/// Runs `build` with libtorch's global generator seeded by `seed`, holding a process-wide lock.
pub fn with_torch_seed<T>(seed: u64, build: impl FnOnce() -> T) -> T {
    let _guard = TORCH_SEED_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    tch::manual_seed(seed as i64);
    build()
}
