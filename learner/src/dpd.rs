//! `selftransfer train --method dpd`: Dual Policy Distillation (Lai et al. 2020) on our SAC.
//!
//! Two SAC learners with different initialisations, each with its own environment, replay
//! buffer and run folder (`learner-0/`, `learner-1/`), step in turn and split the step budget.
//! After each SAC update, a learner takes one distillation step on a batch of states from its
//! partner's replay buffer (`selftransfer_sac::dpd`). The run folder's `metrics.csv` holds
//! both learners' episodes in the order they happened, counted together (`episode`, `step`),
//! with a `learner` column: the x-axis of the figures counts both learners' experience.

use anyhow::Result;
use selftransfer_sac::{TeacherBatch, generation_seed};

use crate::config::TrainConfig;
use crate::files::{CsvLog, EpisodeRow, read_rows};
use crate::run::{RunOptions, TrainSummary, Trainer, plot_run};
use crate::train::{Worker, steps_bar};

/// Learner k's configuration: half of the steps (learner 0 takes an odd one), its own seed.
pub fn learner_config(cfg: &TrainConfig, k: u32) -> TrainConfig {
    let mut c = cfg.clone();
    c.steps = cfg.steps / 2 + u64::from(k == 0) * (cfg.steps % 2);
    c.seed = if k == 0 {
        cfg.seed
    } else {
        generation_seed(cfg.seed, 1, false)
    };
    c
}

/// Both learners' episodes on one timeline. Learners step in turn (0, then 1), so when learner
/// k ends its step n its partner has made min(n - 1 + k, partner's budget) steps.
pub fn merge(rows: [Vec<EpisodeRow>; 2], budgets: [u64; 2]) -> Vec<EpisodeRow> {
    let mut all: Vec<EpisodeRow> = Vec::new();
    for (k, rows) in rows.into_iter().enumerate() {
        for mut r in rows {
            let partner = (r.step - 1 + k as u64).min(budgets[1 - k]);
            r.step += partner;
            r.learner = k as u32;
            all.push(r);
        }
    }
    all.sort_by_key(|r| r.step);
    for (i, r) in all.iter_mut().enumerate() {
        r.episode = i as u64;
    }
    all
}

/// Both learners' episodes on one timeline when they ran as separate processes (the cluster),
/// in wall-time order: a row's step adds the partner's step at its latest episode ended by
/// then (which undercounts the partner by at most its episode in progress).
pub fn merge_by_wall(rows: [Vec<EpisodeRow>; 2]) -> Vec<EpisodeRow> {
    let mut all: Vec<EpisodeRow> = Vec::new();
    for k in 0..2 {
        let partner = &rows[1 - k];
        for r in &rows[k] {
            let ended = partner.partition_point(|p| p.wall_s <= r.wall_s);
            let mut r = r.clone();
            r.step += ended.checked_sub(1).map_or(0, |i| partner[i].step);
            r.learner = k as u32;
            all.push(r);
        }
    }
    all.sort_by(|a, b| a.wall_s.total_cmp(&b.wall_s));
    for (i, r) in all.iter_mut().enumerate() {
        r.episode = i as u64;
    }
    all
}

/// Writes the run folder's combined `metrics.csv` afresh from `rows`; the log stays open for
/// the episodes still to come.
pub fn rewrite_combined(path: &std::path::Path, rows: &[EpisodeRow]) -> Result<CsvLog<EpisodeRow>> {
    let _ = std::fs::remove_file(path);
    let mut combined = CsvLog::<EpisodeRow>::open(path, None)?;
    for r in rows {
        combined.write(r)?;
    }
    Ok(combined)
}

/// The run's summary from its two learners': counts add up, the last-10 return is the better
/// learner's.
pub fn combine(learners: Vec<TrainSummary>) -> TrainSummary {
    TrainSummary {
        episodes: learners.iter().map(|l| l.episodes).sum(),
        env_steps: learners.iter().map(|l| l.env_steps).sum(),
        updates: learners.iter().map(|l| l.updates).sum(),
        last10_mean_return: learners.iter().map(|l| l.last10_mean_return).sum::<f64>()
            / learners.len().max(1) as f64,
        wall_s: learners.iter().map(|l| l.wall_s).fold(0.0, f64::max),
        // Both learners step in the same wall time: their rates add up.
        steps_per_sec: learners.iter().map(|l| l.steps_per_sec).sum::<f64>(),
        learners,
    }
}

pub fn run(cfg: &TrainConfig, opts: &RunOptions) -> Result<TrainSummary> {
    std::fs::create_dir_all(&opts.out)?;
    selftransfer_policy::io::write_atomic(&opts.out.join("config.toml"), cfg.to_toml().as_bytes())?;
    let configs = [learner_config(cfg, 0), learner_config(cfg, 1)];
    let mut trainers = Vec::new();
    for (k, c) in configs.iter().enumerate() {
        trainers.push(Trainer::open(
            c,
            &RunOptions {
                out: opts.out.join(format!("learner-{k}")),
                resume: opts.resume,
                progress: false,
            },
        )?);
    }
    let budgets = [configs[0].steps, configs[1].steps];
    // The combined log, rebuilt from the learners' own (already cut back on resume).
    let merged_path = opts.out.join("metrics.csv");
    let rows = |k: usize| read_rows::<EpisodeRow>(&trainers[k].out.join("metrics.csv"));
    let merged = merge([rows(0)?, rows(1)?], budgets);
    let mut combined = rewrite_combined(&merged_path, &merged)?;
    let mut episodes = merged.len() as u64;

    let mut workers = [Worker::new(&trainers[0])?, Worker::new(&trainers[1])?];
    let bar = steps_bar(cfg.steps, opts.progress);
    let steps = |t: &[Trainer]| t.iter().map(|t| t.learner.counters.env_steps).sum::<u64>();
    bar.set_position(steps(&trainers));
    while trainers.iter().any(|t| !t.done()) {
        for k in 0..2 {
            if trainers[k].done() {
                continue;
            }
            let updates_before = trainers[k].learner.counters.updates;
            let ended = workers[k].step(&mut trainers[k])?;
            let (first, second) = trainers.split_at_mut(1);
            let (me, partner) = if k == 0 {
                (&mut first[0], &mut second[0])
            } else {
                (&mut second[0], &mut first[0])
            };
            for _ in updates_before..me.learner.counters.updates {
                let batch = TeacherBatch::sample(
                    &mut partner.learner,
                    cfg.dpd.batch_size,
                    &mut me.learner.rng,
                );
                if let Some(batch) = batch {
                    me.learner.distill(&batch);
                }
            }
            if let Some(end) = ended {
                let episode_return = end.episode_return;
                let own_step = me.learner.counters.env_steps;
                let partner_steps = partner.learner.counters.env_steps;
                combined.write(&EpisodeRow {
                    episode: episodes,
                    step: own_step + partner_steps,
                    episode_return,
                    length: end.length,
                    wall_s: me.wall_s(),
                    advisor_share: 0.0,
                    mean_accepted_index: None,
                    advisor_version: 0,
                    learner: k as u32,
                    argmax_share: None,
                    terminated: !end.truncated,
                    truncated: end.truncated,
                })?;
                episodes += 1;
                bar.set_message(format!(
                    "ep {episodes} | learner {k} return {episode_return:.1} | last 10: {:.1} / {:.1}",
                    trainers[0].last_mean_return(10),
                    trainers[1].last_mean_return(10),
                ));
            }
            bar.set_position(steps(&trainers));
        }
    }
    bar.finish();
    drop(combined);
    let learners = vec![trainers[0].finish()?, trainers[1].finish()?];
    plot_run(
        &opts.out,
        &format!("{} / dpd (both learners) / seed {}", cfg.env, cfg.seed),
    )?;
    Ok(combine(learners))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(step: u64, ret: f64) -> EpisodeRow {
        EpisodeRow {
            episode: 0,
            step,
            episode_return: ret,
            length: 1,
            wall_s: 0.0,
            advisor_share: 0.0,
            mean_accepted_index: None,
            advisor_version: 0,
            learner: 0,
            argmax_share: None,
            terminated: false,
            truncated: true,
        }
    }

    #[test]
    fn the_cluster_timeline_follows_wall_time() {
        let at = |step, wall_s| EpisodeRow {
            wall_s,
            ..row(step, 0.0)
        };
        // Learner 0 ends episodes at steps 5 and 9 (wall 1.0, 3.0), learner 1 at 4 and 8
        // (wall 2.0, 4.0): 0@5 -> 5 (partner has none), 1@4 -> 4+5 = 9, 0@9 -> 9+4 = 13,
        // 1@8 -> 8+9 = 17.
        let m = merge_by_wall([vec![at(5, 1.0), at(9, 3.0)], vec![at(4, 2.0), at(8, 4.0)]]);
        let got: Vec<_> = m.iter().map(|r| (r.episode, r.learner, r.step)).collect();
        assert_eq!(got, [(0, 0, 5), (1, 1, 9), (2, 0, 13), (3, 1, 17)]);
    }

    #[test]
    fn merged_timeline_counts_both_learners() {
        // Learner 0 ends episodes at its steps 3 and 10, learner 1 at 4 and 6; budgets 10, 6.
        // Combined steps: 0@3 -> 3+2 = 5, 0@10 -> 10+6 = 16 (partner done), 1@4 -> 4+4 = 8,
        // 1@6 -> 6+6 = 12.
        let m = merge(
            [
                vec![row(3, 1.0), row(10, 2.0)],
                vec![row(4, 3.0), row(6, 4.0)],
            ],
            [10, 6],
        );
        let got: Vec<_> = m
            .iter()
            .map(|r| (r.episode, r.step, r.learner, r.episode_return))
            .collect();
        assert_eq!(
            got,
            [
                (0, 5, 0, 1.0),
                (1, 8, 1, 3.0),
                (2, 12, 1, 4.0),
                (3, 16, 0, 2.0)
            ]
        );
    }

    #[test]
    fn learners_split_the_budget_with_their_own_seeds() {
        let args = <crate::config::TrainArgs as clap::FromArgMatches>::from_arg_matches(
            &<crate::config::TrainArgs as clap::Args>::augment_args(clap::Command::new("t"))
                .get_matches_from([
                    "t", "--env", "pendulum", "--method", "dpd", "--steps", "101",
                ]),
        )
        .unwrap();
        let cfg = TrainConfig::resolve(&args).unwrap();
        let (a, b) = (learner_config(&cfg, 0), learner_config(&cfg, 1));
        assert_eq!((a.steps, b.steps), (51, 50));
        assert_ne!(a.seed, b.seed);
    }

    #[test]
    fn each_learner_keeps_only_its_own_transitions() {
        let dir = tempfile::tempdir().unwrap();
        let args = <crate::config::TrainArgs as clap::FromArgMatches>::from_arg_matches(
            &<crate::config::TrainArgs as clap::Args>::augment_args(clap::Command::new("t"))
                .get_matches_from([
                    "t",
                    "--env",
                    "pendulum",
                    "--method",
                    "dpd",
                    "--steps",
                    "400",
                    "--hidden",
                    "16,16",
                    "--dpd-batch-size",
                    "32",
                    "--threads",
                    "1",
                ]),
        )
        .unwrap();
        let cfg = TrainConfig::resolve(&args).unwrap();
        let opts = RunOptions {
            out: dir.path().to_owned(),
            resume: false,
            progress: false,
        };
        let summary = run(&cfg, &opts).unwrap();
        assert_eq!(summary.env_steps, 400);
        let rows = |k: u32| {
            let c = learner_config(&cfg, k);
            let spec = selftransfer_envs::make("pendulum").unwrap().spec().clone();
            let scale = selftransfer_policy::ActionScale::new(
                spec.action_space.low.clone(),
                spec.action_space.high.clone(),
            );
            let mut l =
                selftransfer_sac::Learner::new(c.sac.clone(), 3, scale, c.seed, tch::Device::Cpu);
            let ckpt = selftransfer_sac::checkpoint::latest(
                &dir.path().join(format!("learner-{k}/checkpoints")),
            )
            .unwrap();
            selftransfer_sac::checkpoint::load(&ckpt, &mut l).unwrap();
            assert_eq!(l.counters.env_steps, 200);
            (0..l.replay.len())
                .map(|i| {
                    l.replay
                        .get(i)
                        .obs
                        .iter()
                        .map(|x| x.to_bits())
                        .collect::<Vec<u32>>()
                })
                .collect::<std::collections::HashSet<_>>()
        };
        let (a, b) = (rows(0), rows(1));
        assert_eq!(
            (a.len(), b.len()),
            (200, 200),
            "200 distinct own states each"
        );
        assert!(
            a.is_disjoint(&b),
            "no transition of one learner in the other's replay"
        );
    }
}
