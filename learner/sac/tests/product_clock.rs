//! `ProductClock` over real updates. A test binary of its own: the clock is process-wide, so no
//! other test's products may run beside it.

use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use selftransfer_policy::ActionScale;
use selftransfer_sac::{Chains, Learner, ProductClock, SacConfig, Transition};
use tch::Device;

fn learner(chains: Chains) -> Learner {
    let (obs_dim, act_dim) = (5, 2);
    let mut cfg = SacConfig {
        batch_size: 64,
        buffer_size: 1_000,
        update_after: 0,
        hidden: vec![64, 64],
        chains,
        ..SacConfig::default()
    };
    selftransfer_sac::set_update_threads(&mut cfg, 2);
    let scale = ActionScale::new(vec![-1.0; act_dim], vec![1.0; act_dim]);
    let mut learner = Learner::new(cfg, obs_dim, scale, 0, Device::Cpu);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut uniform =
        |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(-1.0..1.0)).collect() };
    for _ in 0..500 {
        let (obs, next, action) = (uniform(obs_dim), uniform(obs_dim), uniform(act_dim));
        learner.replay.push(&Transition {
            obs: &obs,
            action: &action,
            reward: 0.5,
            next_obs: &next,
            terminated: false,
        });
    }
    learner
}

fn updates(learner: &mut Learner, n: usize) {
    for _ in 0..n {
        let batch = learner.replay.sample(64, &mut learner.rng, Device::Cpu);
        learner.sac.update(&batch, &mut learner.rng, false);
    }
}

/// Off, nothing is counted; on, one update's shapes make `update_flops`' flops, every update
/// runs the same products, and the time in them is positive and at most the wall time of each
/// thread that runs a chain; every phase is timed once an update, the chains and the optimiser
/// steps within the gradients.
#[test]
fn product_clock_counts_each_updates_products() {
    for chains in [Chains::Serial, Chains::Parallel] {
        let mut learner = learner(chains);
        assert!(
            learner.sac.manual_backward(),
            "the CPU update is the hand-written one"
        );
        assert_eq!(learner.sac.parallel_chains(), chains == Chains::Parallel);
        let threads: u32 = if chains == Chains::Parallel { 2 } else { 1 };
        ProductClock::start();
        ProductClock::stop();
        updates(&mut learner, 3);
        assert!(
            ProductClock::stop().products.is_empty(),
            "{chains}: counted while off"
        );

        ProductClock::start();
        updates(&mut learner, 1);
        let one = ProductClock::stop().products;
        let wall = Instant::now();
        ProductClock::start();
        updates(&mut learner, 10);
        let clock = ProductClock::stop();
        let wall = wall.elapsed();
        let ten = clock.products;
        // Every product of the manual update, by the flop count of `update_flops`.
        let flops: u64 = one.iter().map(|(s, t)| s.flops() * t.calls).sum();
        assert_eq!(
            flops,
            selftransfer_sac::update_flops(5, 2, &[64, 64], 64),
            "{chains}: {one:?}"
        );
        assert_eq!(
            ten.len(),
            one.len(),
            "{chains}: the same shapes each update"
        );
        for ((shape, t1), (shape10, t10)) in one.iter().zip(&ten) {
            assert_eq!(shape, shape10);
            assert_eq!(t10.calls, 10 * t1.calls, "{chains}: {shape:?} calls vary");
            assert!(!t10.time.is_zero(), "{chains}: {shape:?} took no time");
        }
        let time: Duration = ten.iter().map(|(_, t)| t.time).sum();
        assert!(
            time <= wall * threads,
            "{chains}: {time:?} in products in {wall:?}"
        );

        // Each phase once an update; the chains and the steps run inside `gradients`, and the
        // updating thread's phases inside the wall time.
        let mut names = vec![
            "actor step",
            "critic chain",
            "critic step",
            "gradients",
            "noise",
            "policy chain",
        ];
        if chains == Chains::Parallel {
            names.extend([
                "critic chain waits for a'",
                "policy chain waits for the critic chain",
            ]);
            names.sort();
        }
        let phases: Vec<&str> = clock.phases.iter().map(|(name, _)| *name).collect();
        assert_eq!(phases, names, "{chains}");
        let time_of = |name: &str| {
            let (_, t) = clock.phases.iter().find(|(n, _)| *n == name).unwrap();
            assert_eq!(t.calls, 10, "{chains}: {name} calls");
            t.time
        };
        for part in ["policy chain", "critic chain", "actor step", "critic step"] {
            assert!(
                time_of(part) <= time_of("gradients"),
                "{chains}: {part} outlasts the gradients"
            );
        }
        let updating = time_of("gradients") + time_of("noise");
        assert!(
            updating <= wall,
            "{chains}: {updating:?} of phases in {wall:?}"
        );
    }
}
