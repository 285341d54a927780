//! Random-policy and zero-action returns (30 episodes each) and single-thread steps/s of the
//! locomotion environments, for docs/ENVIRONMENTS.md.
//!
//! cargo run --release -p selftransfer-envs --example baselines [-- ENV...]

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use selftransfer_envs::locomotion::{
    MAX_EPISODE_STEPS, Walker, ant, halfcheetah, hopper, walker2d,
};
use selftransfer_envs::{Env, make};

const EPISODES: u64 = 30;
const BENCH_STEPS: usize = 50_000;

type Build = fn() -> Walker;

#[derive(Clone, Copy)]
enum Policy {
    Random,
    Zero,
}

/// Mean and standard deviation of the returns, the mean length, and the per-episode mean of
/// each reward term [alive, progress, electricity, joints at limit].
fn evaluate(build: Build, policy: Policy) -> (f64, f64, f64, [f64; 4]) {
    let mut env = build();
    let mut obs = vec![0.0; env.spec().obs_dim()];
    let mut action = vec![0.0; env.spec().act_dim()];
    let mut rng = ChaCha8Rng::seed_from_u64(12345);
    let (mut returns, mut lengths, mut terms) = (Vec::new(), 0.0, [0.0; 4]);
    for episode in 0..EPISODES {
        env.reset(Some(episode), &mut obs);
        let mut total = 0.0;
        for t in 1..=MAX_EPISODE_STEPS {
            if let Policy::Random = policy {
                action
                    .iter_mut()
                    .for_each(|a| *a = rng.random_range(-1.0..1.0));
            }
            let outcome = env.step(&action, &mut obs);
            let r = env.reward_terms();
            for (sum, term) in
                terms
                    .iter_mut()
                    .zip([r.alive, r.progress, r.electricity, r.joints_at_limit])
            {
                *sum += term / EPISODES as f64;
            }
            total += outcome.reward;
            if outcome.terminated || t == MAX_EPISODE_STEPS {
                lengths += f64::from(t) / EPISODES as f64;
                break;
            }
        }
        returns.push(total);
    }
    let mean = returns.iter().sum::<f64>() / returns.len() as f64;
    let var = returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / returns.len() as f64;
    (mean, var.sqrt(), lengths, terms)
}

/// Seconds this thread has run on a CPU (Linux's schedstat), to tell the simulation's own speed
/// from time lost to other processes on a shared machine.
fn thread_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let nanos: f64 = stat.split_whitespace().next()?.parse().ok()?;
    Some(nanos * 1e-9)
}

/// Env steps per wall-clock second and per CPU second of the registered env (time limit
/// included) under random actions, resets included, on this thread.
fn steps_per_sec(name: &str) -> (f64, Option<f64>) {
    let mut env = make(name).expect("registered");
    let mut obs = vec![0.0; env.spec().obs_dim()];
    let mut action = vec![0.0; env.spec().act_dim()];
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    env.reset(Some(0), &mut obs);
    let start = Instant::now();
    let cpu_start = thread_cpu_seconds();
    for _ in 0..BENCH_STEPS {
        action
            .iter_mut()
            .for_each(|a| *a = rng.random_range(-1.0..1.0));
        if env.step(&action, &mut obs).done() {
            env.reset(None, &mut obs);
        }
    }
    let wall = BENCH_STEPS as f64 / start.elapsed().as_secs_f64();
    let cpu = cpu_start
        .zip(thread_cpu_seconds())
        .map(|(a, b)| BENCH_STEPS as f64 / (b - a));
    (wall, cpu)
}

fn main() {
    let envs: [(&str, Build); 4] = [
        ("hopper", hopper),
        ("walker2d", walker2d),
        ("halfcheetah", halfcheetah),
        ("ant", ant),
    ];
    let wanted: Vec<String> = std::env::args().skip(1).collect();
    println!(
        "env | random return (len) [alive, progress, electricity, limits] | zero return (len) [terms] | steps/s wall (per CPU s)"
    );
    for (name, build) in envs {
        if !wanted.is_empty() && !wanted.iter().any(|w| w == name) {
            continue;
        }
        let (rm, rs, rl, rt) = evaluate(build, Policy::Random);
        let (zm, zs, zl, zt) = evaluate(build, Policy::Zero);
        let (wall, cpu) = steps_per_sec(name);
        let cpu = cpu.map_or_else(|| "?".to_owned(), |c| format!("{c:.0}"));
        println!(
            "{name} | {rm:.1} ± {rs:.1} ({rl:.1}) [{:.1}, {:.1}, {:.1}, {:.1}] | {zm:.1} ± {zs:.1} ({zl:.1}) [{:.1}, {:.1}, {:.1}, {:.1}] | {wall:.0} ({cpu})",
            rt[0], rt[1], rt[2], rt[3], zt[0], zt[1], zt[2], zt[3]
        );
    }
}
