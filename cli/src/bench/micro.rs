//! `selftransfer bench`: throughput numbers printed as JSON lines.

use std::time::Instant;

use anyhow::Result;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use selftransfer_policy::ActionScale;
use selftransfer_sac::{Learner, ProductClock, SacConfig, Transition};
use tch::Device;

pub struct SacBench {
    /// libtorch threads of the updates (0: one per core).
    pub threads: usize,
    pub chains: selftransfer_sac::Chains,
    pub precision: selftransfer_policy::Precision,
    pub backward: selftransfer_sac::Backward,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub batch_size: usize,
    pub warmup: u64,
    pub updates: u64,
}

/// Fills a replay buffer with random transitions and times gradient updates only.
pub fn sac(b: &SacBench) -> Result<serde_json::Value> {
    let mut cfg = SacConfig {
        batch_size: b.batch_size,
        buffer_size: 100_000,
        update_after: 0,
        precision: b.precision,
        backward: b.backward,
        chains: b.chains,
        ..SacConfig::default()
    };
    cfg.validate().map_err(anyhow::Error::msg)?;
    selftransfer_sac::set_update_threads(&mut cfg, b.threads);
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
    ProductClock::start();
    run(b.updates);
    let clock = ProductClock::stop();
    let by_shape = clock.products;
    let secs = t.elapsed().as_secs_f64();
    let updates_per_sec = b.updates as f64 / secs;
    let hidden = &learner.sac.config.hidden;
    let update_flops =
        selftransfer_sac::update_flops(b.obs_dim, b.act_dim, hidden, b.batch_size) as f64;
    // The hand-written update's products (autograd's do not go through `ProductClock`): their
    // time per update summed over the chains' threads, and the rate of a thread inside them,
    // in all and per shape, the most time first.
    let manual = learner.sac.manual_backward();
    let per_update = |t: std::time::Duration| t.as_secs_f64() / b.updates as f64;
    let product_secs: f64 = by_shape.iter().map(|(_, t)| per_update(t.time)).sum();
    let products: u64 = by_shape.iter().map(|(_, t)| t.calls).sum();
    let mut shapes: Vec<_> = by_shape.iter().collect();
    shapes.sort_by_key(|(_, t)| std::cmp::Reverse(t.time));
    let shapes: Vec<serde_json::Value> = shapes
        .into_iter()
        .map(|(shape, t)| {
            serde_json::json!({
                "op": shape.op,
                "c_m_k_n": shape.cmkn,
                "transposed": shape.transposed,
                "route": shape.route,
                "per_update": t.calls as f64 / b.updates as f64,
                "us_per_call": t.time.as_secs_f64() * 1e6 / t.calls as f64,
                "share_of_products": per_update(t.time) / product_secs,
                "gflops": (shape.flops() * t.calls) as f64 / t.time.as_secs_f64() / 1e9,
            })
        })
        .collect();
    Ok(serde_json::json!({
        "bench": "sac",
        "updates_per_sec": updates_per_sec,
        // The matrix products' work (`update_flops`), against `bench peak`'s.
        "gflop_per_update": update_flops / 1e9,
        "gflops": updates_per_sec * update_flops / 1e9,
        "update_ms": 1e3 / updates_per_sec,
        "product_ms_per_update": manual.then_some(product_secs * 1e3),
        "products_per_update": manual.then_some(products as f64 / b.updates as f64),
        "product_gflops": manual.then_some(update_flops / product_secs / 1e9),
        "product_shapes": manual.then_some(shapes),
        // Wall time per update of each phase on the thread that ran it (`ClockTotals::phases`):
        // side by side, the longer chain and the waits say how even the two threads are.
        "phase_ms_per_update": clock
            .phases
            .iter()
            .map(|(name, t)| (name.to_string(), serde_json::json!(per_update(t.time) * 1e3)))
            .collect::<serde_json::Map<_, _>>(),
        "updates": b.updates,
        "obs_dim": b.obs_dim,
        "act_dim": b.act_dim,
        "batch_size": b.batch_size,
        "hidden": hidden,
        // libtorch threads of each chain's thread.
        "threads": tch::get_num_threads(),
        "chains": if learner.sac.parallel_chains() { "parallel" } else { "serial" },
        // What the learner ran with, not what was asked for.
        "precision": learner.sac.config.precision,
        "backward": if manual { "manual" } else { "autograd" },
        // The f32 products' library of the hand-written update (none with autograd's).
        "gemm": manual.then(|| selftransfer_sac::Gemm::current().name()),
    }))
}

/// Microseconds per state of each intersection method, one state at a time on one thread.
pub fn intersect(candidates: usize, act_dims: &[usize], queries: usize) -> Vec<serde_json::Value> {
    use selftransfer_policy::intersection::{
        DEFAULT_PSI, Method, Params, Scratch, SquashedGaussian, intersect,
    };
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
                psi: DEFAULT_PSI,
            };
            let mut scratch = Scratch::default();
            let mut action = vec![0.0f32; d];
            let mut query = || {
                let outcome = intersect(
                    &params,
                    learner,
                    advisor,
                    &mut rng,
                    &mut scratch,
                    &mut action,
                );
                u64::from(outcome.examined)
            };
            for _ in 0..20 {
                query();
            }
            let t = Instant::now();
            let examined: u64 = (0..queries).map(|_| query()).sum();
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

/// Environment steps per second of each named environment: uniformly random actions, one
/// thread, episode resets included (timed for `seconds` after a short warm-up).
pub fn envs(names: &[String], seconds: f64) -> Result<Vec<serde_json::Value>> {
    if !(seconds > 0.0 && seconds.is_finite()) {
        anyhow::bail!("--seconds must be positive");
    }
    let mut out = Vec::new();
    for name in names {
        let mut env = selftransfer_envs::make(name)?;
        let spec = env.spec().clone();
        let (low, high) = (&spec.action_space.low, &spec.action_space.high);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut obs = vec![0.0f32; spec.obs_dim()];
        let mut action = vec![0.0f32; spec.act_dim()];
        env.reset(Some(0), &mut obs);
        // Chunks of steps between clock reads; returns (steps, episodes ended, their steps).
        let mut length = 0u64;
        let mut run = |until: Instant| {
            let (mut steps, mut episodes, mut ended) = (0u64, 0u64, 0u64);
            while Instant::now() < until {
                for _ in 0..64 {
                    for (k, a) in action.iter_mut().enumerate() {
                        let (l, h) = (low[k], high[k]);
                        let u: f32 = rng.random();
                        *a = if l.is_finite() && h.is_finite() {
                            l + (h - l) * u
                        } else {
                            2.0 * u - 1.0
                        };
                    }
                    steps += 1;
                    length += 1;
                    if env.step(&action, &mut obs).done() {
                        env.reset(None, &mut obs);
                        episodes += 1;
                        ended += length;
                        length = 0;
                    }
                }
            }
            (steps, episodes, ended)
        };
        let warmup = std::time::Duration::from_secs_f64((0.1 * seconds).min(0.5));
        run(Instant::now() + warmup);
        let t = Instant::now();
        let (steps, episodes, ended) = run(t + std::time::Duration::from_secs_f64(seconds));
        let secs = t.elapsed().as_secs_f64();
        out.push(serde_json::json!({
            "bench": "envs",
            "env": spec.name,
            "steps_per_sec": steps as f64 / secs,
            "steps": steps,
            "episodes": episodes,
            "mean_episode_length": (episodes > 0).then(|| ended as f64 / episodes as f64),
            "seconds": secs,
            "obs_dim": spec.obs_dim(),
            "act_dim": spec.act_dim(),
            "threads": 1,
        }));
    }
    Ok(out)
}

/// `bench envs` results as an aligned table.
pub fn envs_table(rows: &[serde_json::Value]) -> String {
    let mut s = format!(
        "{:<14} {:>12} {:>10} {:>9} {:>8}\n",
        "env", "steps/s", "steps", "episodes", "mean len"
    );
    for r in rows {
        let len = r["mean_episode_length"]
            .as_f64()
            .map_or("-".to_owned(), |l| format!("{l:.1}"));
        s += &format!(
            "{:<14} {:>12.0} {:>10} {:>9} {:>8}\n",
            r["env"].as_str().unwrap_or("?"),
            r["steps_per_sec"].as_f64().unwrap_or(0.0),
            r["steps"].as_u64().unwrap_or(0),
            r["episodes"].as_u64().unwrap_or(0),
            len
        );
    }
    s
}

#[cfg(test)]
mod tests {
    #[test]
    fn env_bench_counts_steps_and_resets() {
        let rows = super::envs(&["pendulum".to_owned()], 0.05).unwrap();
        assert_eq!(rows.len(), 1);
        let r = &rows[0];
        assert_eq!(r["env"], "pendulum");
        assert!(r["steps_per_sec"].as_f64().unwrap() > 0.0);
        assert!(r["steps"].as_u64().unwrap() >= 64);
        let table = super::envs_table(&rows);
        assert!(
            table.lines().nth(1).unwrap().starts_with("pendulum"),
            "{table}"
        );
        assert!(super::envs(&["nope".to_owned()], 0.05).is_err());
        assert!(super::envs(&["pendulum".to_owned()], 0.0).is_err());
    }
}
