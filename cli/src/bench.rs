//! `selftransfer bench`: throughput numbers printed as JSON lines.

use std::time::Instant;

use anyhow::Result;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use selftransfer_learner::{Learner, SacConfig, Transition};
use selftransfer_policy::ActionScale;
use tch::Device;

pub struct SacBench {
    pub precision: selftransfer_policy::Precision,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub batch_size: usize,
    pub warmup: u64,
    pub updates: u64,
}

/// Fills a replay buffer with random transitions and times gradient updates only.
pub fn sac(b: &SacBench) -> Result<serde_json::Value> {
    let cfg = SacConfig {
        batch_size: b.batch_size,
        buffer_size: 100_000,
        update_after: 0,
        ..SacConfig::default()
    };
    let scale = ActionScale::new(vec![-1.0; b.act_dim], vec![1.0; b.act_dim]);
    let mut learner = Learner::new(cfg, b.obs_dim, scale, 0, Device::Cpu);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let (mut obs, mut next, mut act) = (
        vec![0.0; b.obs_dim],
        vec![0.0; b.obs_dim],
        vec![0.0; b.act_dim],
    );
    for _ in 0..50_000 {
        obs.iter_mut()
            .chain(next.iter_mut())
            .for_each(|v| *v = rng.random_range(-1.0..1.0));
        act.iter_mut()
            .for_each(|v| *v = rng.random_range(-1.0..1.0));
        learner.replay.push(&Transition {
            obs: &obs,
            action: &act,
            reward: rng.random(),
            next_obs: &next,
            terminated: rng.random_bool(0.01),
        });
    }
    let mut run = |n: u64| {
        for _ in 0..n {
            let batch = learner
                .replay
                .sample(b.batch_size, &mut learner.rng, Device::Cpu);
            learner.sac.update(&batch, &mut learner.rng, false);
        }
    };
    run(b.warmup);
    let t = Instant::now();
    run(b.updates);
    let secs = t.elapsed().as_secs_f64();
    Ok(serde_json::json!({
        "bench": "sac",
        "updates_per_sec": b.updates as f64 / secs,
        "updates": b.updates,
        "obs_dim": b.obs_dim,
        "act_dim": b.act_dim,
        "batch_size": b.batch_size,
        "hidden": [256, 256],
        "threads": tch::get_num_threads(),
        "precision": b.precision,
    }))
}

/// Microseconds per state of each intersection method, one state at a time on one thread.
pub fn intersect(candidates: usize, act_dims: &[usize], queries: usize) -> Vec<serde_json::Value> {
    use selftransfer_policy::intersection::{Method, Params, Scratch, SquashedGaussian, intersect};
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut out = Vec::new();
    for &d in act_dims {
        // Learner and advisor that overlap partly, as after a Self-Transfer switch.
        let lm: Vec<f32> = (0..d).map(|k| 0.1 * k as f32).collect();
        let am: Vec<f32> = (0..d).map(|k| 0.1 * k as f32 + 0.3).collect();
        let (ls, als) = (vec![-0.5f32; d], vec![-0.7f32; d]);
        let (learner, advisor) = (
            SquashedGaussian {
                mean: &lm,
                log_std: &ls,
            },
            SquashedGaussian {
                mean: &am,
                log_std: &als,
            },
        );
        for method in Method::ALL {
            let params = Params {
                method,
                candidates,
                psi: 0.1,
            };
            let mut scratch = Scratch::default();
            let mut action = vec![0.0f32; d];
            let mut examined = 0u64;
            for _ in 0..20 {
                intersect(
                    &params,
                    learner,
                    advisor,
                    &mut rng,
                    &mut scratch,
                    &mut action,
                );
            }
            let t = Instant::now();
            for _ in 0..queries {
                examined += u64::from(
                    intersect(
                        &params,
                        learner,
                        advisor,
                        &mut rng,
                        &mut scratch,
                        &mut action,
                    )
                    .examined,
                );
            }
            let us = t.elapsed().as_secs_f64() * 1e6 / queries as f64;
            out.push(serde_json::json!({
                "bench": "intersect",
                "method": method.name(),
                "act_dim": d,
                "candidates": candidates,
                "us_per_state": us,
                "mean_examined": examined as f64 / queries as f64,
            }));
        }
    }
    out
}
