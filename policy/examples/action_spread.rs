//! How far the actions that `sampled` executes spread, against the learner's own samples, on
//! the states of an evaluation trace (results/hopper-100k). Usage:
//! `action_spread ADVISOR LEARNER TRACE.csv OBS_DIM [EVERY] [DRAWS]`, where ADVISOR and LEARNER
//! are snapshots (`advisor.st` of a checkpoint, the run's `actor.st`) and TRACE.csv is
//! `selftransfer eval --trace` output. Prints one JSON line.
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use selftransfer_policy::AdvisorPolicy;
use selftransfer_policy::intersection::{Scratch, Source, SquashedGaussian, sampled};
use std::path::Path;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 5 {
        return Err(
            "usage: action_spread ADVISOR LEARNER TRACE.csv OBS_DIM [EVERY] [DRAWS]".into(),
        );
    }
    let obs_dim: usize = args[4].parse()?;
    let every: usize = args.get(5).map_or(Ok(10), |s| s.parse())?;
    let draws: usize = args.get(6).map_or(Ok(200), |s| s.parse())?;
    let advisor = AdvisorPolicy::load(Path::new(&args[1]), obs_dim, tch::Device::Cpu)?;
    let learner = AdvisorPolicy::load(Path::new(&args[2]), obs_dim, tch::Device::Cpu)?;
    let d = learner.act_dim();
    let trace = std::fs::read_to_string(&args[3])?;
    let mut lines = trace.lines();
    let header: Vec<&str> = lines.next().ok_or("empty trace")?.split(',').collect();
    let obs0 = header
        .iter()
        .position(|h| *h == "obs0")
        .ok_or("no obs0 column")?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut scratch = Scratch::default();
    let (mut lm, mut ll, mut am, mut al) = (vec![0.0; d], vec![0.0; d], vec![0.0; d], vec![0.0; d]);
    let mut out = vec![0.0f32; d];
    // Sums over states and dimensions of: the executed / own samples' standard deviation, and
    // their mean absolute distance from the learner's deterministic action tanh(mean).
    let (mut sd_exec, mut sd_own, mut dist_exec, mut dist_own) = (0.0, 0.0, 0.0, 0.0);
    let (mut states, mut advised, mut total) = (0usize, 0usize, 0usize);
    for line in lines.step_by(every) {
        let cols: Vec<&str> = line.split(',').collect();
        let obs = cols
            .get(obs0..obs0 + obs_dim)
            .ok_or_else(|| format!("a trace row has fewer than {obs_dim} observations: {line}"))?
            .iter()
            .map(|c| c.parse::<f32>())
            .collect::<Result<Vec<_>, _>>()?;
        let obs = &obs[..];
        learner.gaussian_params(obs, &mut lm, &mut ll);
        advisor.gaussian_params(obs, &mut am, &mut al);
        let (l, a) = (
            SquashedGaussian {
                mean: &lm,
                log_std: &ll,
            },
            SquashedGaussian {
                mean: &am,
                log_std: &al,
            },
        );
        let (mut exec, mut own) = (vec![Vec::new(); d], vec![Vec::new(); d]);
        for _ in 0..draws {
            let o = sampled(l, a, 4096, &mut rng, &mut scratch, &mut out);
            advised += usize::from(o.source == Source::Advisor);
            total += 1;
            for k in 0..d {
                exec[k].push(f64::from(out[k]));
                let e: f64 = StandardNormal.sample(&mut rng);
                own[k].push((f64::from(lm[k]) + f64::from(ll[k]).exp() * e).tanh());
            }
        }
        for k in 0..d {
            let det = f64::from(lm[k]).tanh();
            sd_exec += sd(&exec[k]);
            sd_own += sd(&own[k]);
            dist_exec += exec[k].iter().map(|x| (x - det).abs()).sum::<f64>() / draws as f64;
            dist_own += own[k].iter().map(|x| (x - det).abs()).sum::<f64>() / draws as f64;
        }
        states += 1;
    }
    let n = (states * d) as f64;
    println!(
        "{{\"states\":{states},\"draws\":{draws},\"advisor_share\":{:.4},\"sd_executed\":{:.4},\"sd_learner\":{:.4},\"dist_executed\":{:.4},\"dist_learner\":{:.4}}}",
        advised as f64 / total as f64,
        sd_exec / n,
        sd_own / n,
        dist_exec / n,
        dist_own / n
    );
    Ok(())
}

fn sd(xs: &[f64]) -> f64 {
    let m = xs.iter().sum::<f64>() / xs.len() as f64;
    (xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (xs.len() - 1) as f64).sqrt()
}
