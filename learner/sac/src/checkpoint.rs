//! Checkpoints: a folder `step-NNNNNNNNNN` per checkpoint under a run's `checkpoints/`, holding
//! the agent's tensors (`agent.st`), the replay buffer (`replay.st`), counters plus RNG and
//! caller state (`state.json`), the actor alone (`actor.st`, for `eval` or as an advisor) and,
//! after a Self-Transfer reset, the frozen advisor (`advisor.st`). A folder is written under a temporary name and renamed into
//! place, so a crash leaves either the previous or the new checkpoint, never half of one.

use std::collections::HashMap;
use std::io::Cursor;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use selftransfer_policy::{GaussianActor, io::write_atomic, read_bundle, write_bundle};
use serde::{Deserialize, Serialize};
use tch::Tensor;

use crate::{Counters, Learner, ReplayBuffer};

#[derive(Serialize, Deserialize)]
struct State {
    counters: Counters,
    rng: rand_chacha::ChaCha8Rng,
    /// State the caller keeps beside the learner (its own RNGs, schedule, ...).
    extra: serde_json::Value,
}

fn step_dir_name(env_steps: u64) -> String {
    format!("step-{env_steps:010}")
}

/// Checkpoint folders under `root`, oldest first.
pub fn list(root: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(root) else {
        return Vec::new();
    };
    let mut dirs: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("step-") && !n.contains(".tmp"))
                && p.join("state.json").is_file()
        })
        .collect();
    dirs.sort();
    dirs
}

/// Removes the partial checkpoints (`step-N.tmp*`) that a process killed while writing left
/// behind. They are never read (`list` skips them); one run folder has one writer.
fn remove_partial(root: &Path) {
    let Ok(entries) = std::fs::read_dir(root) else {
        return;
    };
    for path in entries.filter_map(|e| e.ok().map(|e| e.path())) {
        let partial = path
            .file_name()
            .and_then(|n| n.to_str())
            .is_some_and(|n| n.starts_with("step-") && n.contains(".tmp"));
        if partial && let Err(e) = std::fs::remove_dir_all(&path) {
            tracing::warn!(path = %path.display(), "cannot remove a partial checkpoint: {e}");
        }
    }
}

/// The newest checkpoint under `root`.
pub fn latest(root: &Path) -> Option<PathBuf> {
    list(root).pop()
}

/// Writes a checkpoint of `learner` (plus `extra`) under `root`, keeping the newest `keep`.
pub fn save(
    root: &Path,
    learner: &Learner,
    advisor: Option<&GaussianActor>,
    extra: serde_json::Value,
    keep: usize,
) -> Result<PathBuf> {
    std::fs::create_dir_all(root).with_context(|| format!("creating {}", root.display()))?;
    remove_partial(root);
    let final_dir = root.join(step_dir_name(learner.counters.env_steps));
    let tmp = tempfile::Builder::new()
        .prefix(&format!(
            "{}.tmp",
            step_dir_name(learner.counters.env_steps)
        ))
        .tempdir_in(root)?;

    let mut agent = Vec::new();
    let mut tensors = learner.sac.named_tensors();
    if let Some(d) = &learner.distiller {
        tensors.extend(d.state());
    }
    Tensor::save_multi_to_stream(&tensors, &mut agent)?;
    write_bundle(
        &tmp.path().join("agent.st"),
        "sac-agent",
        serde_json::json!({}),
        &agent,
    )?;
    let (meta, replay) = learner.replay.to_bytes();
    write_bundle(&tmp.path().join("replay.st"), "replay", meta, &replay)?;
    let c = &learner.counters;
    learner
        .sac
        .actor
        .save_snapshot(&tmp.path().join("actor.st"), c.updates, "learner actor")?;
    if let Some(advisor) = advisor {
        advisor.save_snapshot(
            &tmp.path().join("advisor.st"),
            u64::from(c.generation),
            "frozen advisor",
        )?;
    }
    let state = State {
        counters: learner.counters.clone(),
        rng: learner.rng.clone(),
        extra,
    };
    write_atomic(
        &tmp.path().join("state.json"),
        &serde_json::to_vec_pretty(&state)?,
    )?;

    if final_dir.exists() {
        std::fs::remove_dir_all(&final_dir)?;
    }
    std::fs::rename(tmp.keep(), &final_dir)?;
    let all = list(root);
    for old in &all[..all.len().saturating_sub(keep.max(1))] {
        std::fs::remove_dir_all(old).with_context(|| format!("removing {}", old.display()))?;
    }
    Ok(final_dir)
}

/// What a checkpoint restores besides the learner.
pub struct Restored {
    pub extra: serde_json::Value,
    pub advisor: Option<GaussianActor>,
}

/// Restores `learner` from a checkpoint folder.
pub fn load(dir: &Path, learner: &mut Learner) -> Result<Restored> {
    let state_path = dir.join("state.json");
    let state: State = serde_json::from_slice(
        &std::fs::read(&state_path).with_context(|| format!("reading {}", state_path.display()))?,
    )
    .with_context(|| format!("parsing {}", state_path.display()))?;

    let (_, agent) = read_bundle(&dir.join("agent.st"), "sac-agent")?;
    let named: HashMap<String, Tensor> = Tensor::load_multi_from_stream(Cursor::new(agent))?
        .into_iter()
        .collect();
    learner
        .sac
        .load_named_tensors(&named)
        .map_err(anyhow::Error::msg)?;
    if let Some(d) = &mut learner.distiller {
        d.load_state(&named)
            .map_err(|e| anyhow::anyhow!("{}: {e} (not a dpd checkpoint?)", dir.display()))?;
    }

    let (meta, replay) = read_bundle(&dir.join("replay.st"), "replay")?;
    let replay = ReplayBuffer::from_bytes(&meta, &replay).map_err(anyhow::Error::msg)?;
    if (replay.obs_dim, replay.act_dim) != (learner.replay.obs_dim, learner.replay.act_dim) {
        bail!(
            "{}: replay holds another environment's shapes",
            dir.display()
        );
    }
    learner.replay = replay;
    learner.counters = state.counters;
    learner.rng = state.rng;
    let advisor_path = dir.join("advisor.st");
    let advisor = if advisor_path.is_file() {
        Some(GaussianActor::load_snapshot(&advisor_path, learner.device)?.0)
    } else {
        None
    };
    Ok(Restored {
        extra: state.extra,
        advisor,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{SacConfig, Transition};
    use selftransfer_policy::ActionScale;
    use tch::Device;

    fn learner() -> Learner {
        let cfg = SacConfig {
            hidden: vec![8],
            batch_size: 4,
            buffer_size: 50,
            update_after: 5,
            ..SacConfig::default()
        };
        Learner::new(
            cfg,
            2,
            ActionScale::new(vec![-1.0], vec![1.0]),
            0,
            Device::Cpu,
        )
    }

    fn feed(l: &mut Learner, n: usize) {
        for k in 0..n {
            let x = k as f32 * 0.1;
            l.insert(&Transition {
                obs: &[x, 1.0],
                action: &[0.3],
                reward: x,
                next_obs: &[1.0, x],
                terminated: k % 7 == 0,
            });
            l.train_due(false);
        }
    }

    #[test]
    fn resume_continues_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let mut a = learner();
        feed(&mut a, 20);
        let advisor = a.sac.actor.deep_copy();
        save(
            dir.path(),
            &a,
            Some(&advisor),
            serde_json::json!({"note": 1}),
            3,
        )
        .unwrap();
        let mut b = learner();
        let restored = load(&latest(dir.path()).unwrap(), &mut b).unwrap();
        assert_eq!(restored.extra["note"], 1);
        assert!(restored.advisor.is_some());
        assert_eq!(a.counters, b.counters);
        feed(&mut a, 10);
        feed(&mut b, 10);
        let p = |l: &Learner| {
            let (mut m, mut s) = ([0.0f32], [0.0f32]);
            l.sac.actor.gaussian_params(&[0.5, 0.5], &mut m, &mut s);
            (m, s)
        };
        assert_eq!(p(&a), p(&b), "resumed run diverged");
    }

    #[test]
    fn resume_restores_the_distillation_optimiser() {
        let with_distiller = || {
            let mut l = learner();
            l.distiller = Some(crate::Distiller::new(crate::DpdConfig::default(), &l.sac));
            l
        };
        let teacher = {
            let mut t = learner();
            t.sac = crate::Sac::new(
                t.sac.config.clone(),
                2,
                ActionScale::new(vec![-1.0], vec![1.0]),
                7,
                Device::Cpu,
            );
            t
        };
        let batch = || {
            let obs = Tensor::from_slice(&[0.1f32, 0.2, -0.3, 0.4, 0.9, -0.8]).reshape([3, 2]);
            crate::TeacherBatch::label(&teacher.sac, obs)
        };
        let distill = |l: &mut Learner, n: usize| {
            for _ in 0..n {
                l.distill(&batch()).unwrap();
            }
        };
        let dir = tempfile::tempdir().unwrap();
        let mut a = with_distiller();
        feed(&mut a, 10);
        distill(&mut a, 5);
        save(dir.path(), &a, None, serde_json::Value::Null, 1).unwrap();
        let mut b = with_distiller();
        load(&latest(dir.path()).unwrap(), &mut b).unwrap();
        // Fresh moments would take a different step from here.
        let mut c = with_distiller();
        load(&latest(dir.path()).unwrap(), &mut c).unwrap();
        c.distiller = Some(crate::Distiller::new(crate::DpdConfig::default(), &c.sac));
        distill(&mut a, 3);
        distill(&mut b, 3);
        distill(&mut c, 3);
        assert!(a.sac.actor.params.flat.equal(&b.sac.actor.params.flat));
        assert!(!a.sac.actor.params.flat.equal(&c.sac.actor.params.flat));
        // A plain SAC checkpoint cannot resume a dpd learner.
        let plain = tempfile::tempdir().unwrap();
        save(plain.path(), &learner(), None, serde_json::Value::Null, 1).unwrap();
        let err = load(&latest(plain.path()).unwrap(), &mut with_distiller())
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("distill_opt"), "{err}");
    }

    #[test]
    fn keeps_only_the_newest_and_reports_corruption() {
        let dir = tempfile::tempdir().unwrap();
        let mut a = learner();
        for _ in 0..4 {
            feed(&mut a, 3);
            save(dir.path(), &a, None, serde_json::Value::Null, 2).unwrap();
        }
        let all = list(dir.path());
        assert_eq!(all.len(), 2);
        assert!(all[1].ends_with("step-0000000012"));
        std::fs::write(all[1].join("agent.st"), b"garbage").unwrap();
        let err = load(&all[1], &mut learner()).err().unwrap().to_string();
        assert!(err.contains("bad magic"), "{err}");
    }
}
