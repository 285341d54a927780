//! The checks of incoming messages that need no learner state: a `TransitionBatch` against
//! the actor's registration, and a partner's `DistillBatches` answer cut into teacher batches.

use selftransfer_proto::v1 as pb;
use selftransfer_sac::TeacherBatch;
use tonic::Status;

/// The checks of one `TransitionBatch` that need no state beyond the actor's registration:
/// shapes, finite values, squashed actions, flags and counts.
pub(super) fn validate_batch(
    b: &pb::TransitionBatch,
    obs_dim: usize,
    act_dim: usize,
    envs: u32,
) -> Result<(), Status> {
    let n = b.rewards.len();
    let bad = |msg: String| Err(Status::invalid_argument(msg));
    if b.obs.len() != n * obs_dim
        || b.next_obs.len() != n * obs_dim
        || b.actions.len() != n * act_dim
        || b.terminated.len() != n
        || b.env_index.len() != n
        || b.episode_end.len() != n
        || b.advised.len() != n
    {
        return bad(format!(
            "a batch of {n} transitions needs obs and next_obs of {n} x {obs_dim}, actions of {n} x {act_dim} and {n} of each flag"
        ));
    }
    if !b
        .obs
        .iter()
        .chain(&b.next_obs)
        .chain(&b.rewards)
        .all(|v| v.is_finite())
    {
        return bad("the batch holds NaN or infinite values".into());
    }
    if let Some(a) = b.actions.iter().find(|a| !(-1.0..=1.0).contains(*a)) {
        return bad(format!(
            "action value {a} is outside [-1, 1]: actions are sent squashed, before scaling to the environment's bounds"
        ));
    }
    if let Some(i) = (0..n).find(|&i| b.terminated[i] && !b.episode_end[i]) {
        return bad(format!(
            "transition {i} is terminated but does not end its episode"
        ));
    }
    if let Some(&e) = b.env_index.iter().find(|&&e| e >= envs) {
        return bad(format!(
            "env_index {e} is not one of this actor's {envs} environments"
        ));
    }
    if b.fallback_steps > n as u64 {
        return bad(format!(
            "fallback_steps {} exceeds the batch's {n} transitions",
            b.fallback_steps
        ));
    }
    Ok(())
}

/// Cuts a `DistillBatches` answer into its K teacher batches, checking every shape and value.
pub(super) fn split_batches(
    r: &pb::DistillBatchesResponse,
    obs_dim: usize,
    act_dim: usize,
) -> Result<Vec<TeacherBatch>, String> {
    if (r.obs_dim as usize, r.act_dim as usize) != (obs_dim, act_dim) {
        return Err(format!(
            "the partner's states are {} x {} (obs x action), this learner's {obs_dim} x {act_dim}: is it training the same environment?",
            r.obs_dim, r.act_dim
        ));
    }
    let b = r.batch_size as usize;
    if b == 0 || !r.q.len().is_multiple_of(b) {
        return Err(format!("{} states do not make batches of {b}", r.q.len()));
    }
    (0..r.q.len() / b)
        .map(|k| {
            // Batch k's rows of a field with d values per state (short fields give short rows,
            // which from_rows refuses).
            let rows = |d: usize| k * b * d..(k + 1) * b * d;
            TeacherBatch::from_rows(
                r.obs.get(rows(obs_dim)).unwrap_or(&[]),
                r.actions.get(rows(act_dim)).unwrap_or(&[]),
                r.q.get(rows(1)).unwrap_or(&[]),
                obs_dim,
                act_dim,
                tch::Device::Cpu,
            )
        })
        .collect()
}
