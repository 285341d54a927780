//! Times SAC updates and their parts (development aid).
use rand::SeedableRng;
use selftransfer_policy::{ActionScale, Precision};
use selftransfer_sac::{Learner, SacConfig, Transition};
use std::time::Instant;
use tch::{Device, Kind, Tensor};

fn main() {
    for precision in [Precision::F32, Precision::Bf16] {
        let cfg = SacConfig {
            update_after: 0,
            buffer_size: 10_000,
            precision,
            ..SacConfig::default()
        };
        let mut l = Learner::new(
            cfg,
            15,
            ActionScale::new(vec![-1.0; 3], vec![1.0; 3]),
            0,
            Device::Cpu,
        );
        let o = [0.1f32; 15];
        for _ in 0..5000 {
            l.replay.push(&Transition {
                obs: &o,
                action: &[0.2; 3],
                reward: 1.0,
                next_obs: &o,
                terminated: false,
            });
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let batch = l.replay.sample(256, &mut rng, Device::Cpu);
        for _ in 0..20 {
            l.sac.update(&batch, &mut rng, false);
        }
        let n = 200;
        let t = Instant::now();
        for _ in 0..n {
            l.sac.update(&batch, &mut rng, false);
        }
        println!(
            "{precision:?} update: {:.0} us",
            t.elapsed().as_secs_f64() * 1e6 / n as f64
        );
        let t = Instant::now();
        for _ in 0..n {
            let _ = l.replay.sample(256, &mut rng, Device::Cpu);
        }
        println!(
            "{precision:?} sample: {:.0} us",
            t.elapsed().as_secs_f64() * 1e6 / n as f64
        );
        let t = Instant::now();
        for _ in 0..n {
            tch::no_grad(|| {
                let _ = l
                    .sac
                    .actor
                    .forward_layers(&l.sac.actor.layers_as(precision), &batch.obs);
            });
        }
        println!(
            "{precision:?} actor fwd: {:.0} us",
            t.elapsed().as_secs_f64() * 1e6 / n as f64
        );
        let t = Instant::now();
        for _ in 0..n {
            tch::no_grad(|| {
                let _ = selftransfer_sac::TwinCritic::forward_layers(
                    &l.sac.critic.layers_as(precision),
                    &batch.obs,
                    &batch.action,
                );
            });
        }
        println!(
            "{precision:?} critic fwd: {:.0} us",
            t.elapsed().as_secs_f64() * 1e6 / n as f64
        );
        let t = Instant::now();
        for _ in 0..n {
            let q = selftransfer_sac::TwinCritic::forward_layers(
                &l.sac.critic.layers_as(precision),
                &batch.obs,
                &batch.action,
            )
            .sum(Kind::Float);
            let _ = Tensor::run_backward(
                &[q],
                &l.sac.critic.params.params.iter().collect::<Vec<_>>(),
                false,
                false,
            );
        }
        println!(
            "{precision:?} critic fwd+bwd: {:.0} us",
            t.elapsed().as_secs_f64() * 1e6 / n as f64
        );
    }
}
