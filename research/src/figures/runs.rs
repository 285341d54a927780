//! The runs of an experiment folder as curves: per environment, per method, each seed's
//! returns, with the statistics the figures and the summary take from them.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Result, bail};

use super::FINAL_EPISODES;
use crate::experiment::Manifest;
use selftransfer_learner::files::{EpisodeRow, read_rows};
use selftransfer_render::chart::moving_average;

/// One seed's episode returns, in the order they happened, and which learner ran each (all 0
/// except for Dual Policy Distillation's two learners).
pub(super) struct SeedRun {
    pub(super) returns: Vec<f64>,
    pub(super) learners: Vec<u32>,
    /// Environment steps (of both learners, for dpd) when each episode ended.
    pub(super) steps: Vec<u64>,
}

impl SeedRun {
    fn two_learners(&self) -> bool {
        self.learners.iter().any(|&l| l != 0)
    }

    /// Returns of learner k, in order, with their positions on the combined timeline.
    fn of_learner(&self, k: u32) -> (Vec<usize>, Vec<f64>) {
        self.learners
            .iter()
            .zip(&self.returns)
            .enumerate()
            .filter(|(_, (l, _))| **l == k)
            .map(|(i, (_, r))| (i, *r))
            .unzip()
    }

    /// Per episode, the moving mean over `window` episodes; for two learners, the mean of the
    /// two learners' own moving means at that point of the combined timeline (a learner with
    /// no episode yet does not count). The mean, not the better of the two: picking the better
    /// learner per seed would bias Dual Policy Distillation upward.
    pub(super) fn smoothed(&self, window: usize) -> Vec<f64> {
        if !self.two_learners() {
            return moving_average(&self.returns, window);
        }
        let (mut sum, mut count) = (
            vec![0.0; self.returns.len()],
            vec![0u32; self.returns.len()],
        );
        for k in 0..2 {
            let (at, returns) = self.of_learner(k);
            let smooth = moving_average(&returns, window);
            for (j, &i) in at.iter().enumerate() {
                let until = at.get(j + 1).copied().unwrap_or(self.returns.len());
                for p in i..until {
                    sum[p] += smooth[j];
                    count[p] += 1;
                }
            }
        }
        sum.iter()
            .zip(&count)
            .map(|(s, &c)| s / f64::from(c.max(1)))
            .collect()
    }

    /// At each step of `grid`, the smoothed return of the last episode that had ended by then
    /// (NaN before the first).
    pub(super) fn smoothed_at_steps(&self, window: usize, grid: &[f64]) -> Vec<f64> {
        let smooth = self.smoothed(window);
        grid.iter()
            .map(|&x| match self.steps.partition_point(|&s| s as f64 <= x) {
                0 => f64::NAN,
                ended => smooth[ended - 1],
            })
            .collect()
    }

    /// The run's final return (mean of its last episodes) and its mean return over the first
    /// `horizon` episodes of the timeline; for two learners, the mean of the two learners'.
    fn final_and_auc(&self, horizon: usize) -> (f64, f64) {
        let stats = |returns: &[f64], head: usize| {
            let tail = &returns[returns.len().saturating_sub(FINAL_EPISODES)..];
            let head = &returns[..head.min(returns.len()).max(1)];
            (
                tail.iter().sum::<f64>() / tail.len() as f64,
                head.iter().sum::<f64>() / head.len() as f64,
            )
        };
        if !self.two_learners() {
            return stats(&self.returns, horizon);
        }
        let (mut fin, mut auc) = (0.0, 0.0);
        for k in 0..2 {
            let (at, returns) = self.of_learner(k);
            let (f, a) = stats(&returns, at.iter().filter(|&&i| i < horizon).count());
            fin += f / 2.0;
            auc += a / 2.0;
        }
        (fin, auc)
    }
}

/// One method (variant) on one environment.
pub(super) struct Group {
    pub(super) color: usize,
    /// Episodes at which the advisor switched (Self-Transfer methods).
    pub(super) switches: Vec<f64>,
    /// Per seed, the step of the first switch (Self-Transfer methods).
    pub(super) switch_steps: Vec<f64>,
    pub(super) seeds: Vec<SeedRun>,
}

impl Group {
    /// Episodes that every seed reached.
    pub(super) fn common_episodes(&self) -> usize {
        self.seeds
            .iter()
            .map(|s| s.returns.len())
            .min()
            .unwrap_or(0)
    }

    /// Per episode, each seed's smoothed return.
    pub(super) fn smoothed(&self, window: usize) -> Vec<Vec<f64>> {
        self.seeds.iter().map(|s| s.smoothed(window)).collect()
    }
}

/// Per environment, per method label, the runs' curves.
pub(super) type Groups = BTreeMap<String, BTreeMap<String, Group>>;

pub(super) fn load(dir: &Path, include_unfinished: bool) -> Result<(Manifest, Groups)> {
    let manifest = Manifest::load(dir)?;
    let labels = manifest.labels();
    let mut envs: Groups = BTreeMap::new();
    for r in &manifest.runs {
        let metrics = dir.join(&r.run.id).join("metrics.csv");
        let finished = dir.join(&r.run.id).join("summary.json").is_file();
        if !metrics.is_file() || !(finished || include_unfinished) {
            continue;
        }
        let rows: Vec<EpisodeRow> = read_rows(&metrics)?;
        if rows.is_empty() {
            continue;
        }
        let color = labels
            .iter()
            .position(|l| *l == r.run.label)
            .expect("label listed");
        let group = envs
            .entry(r.run.env.clone())
            .or_default()
            .entry(r.run.label.clone())
            .or_insert_with(|| Group {
                color,
                switches: Vec::new(),
                switch_steps: Vec::new(),
                seeds: Vec::new(),
            });
        let cfg = &r.run.config;
        if cfg.method.self_transfers() && cfg.advisor.is_none() {
            let st = &cfg.self_transfer;
            for g in 1..=st.generations.max(1) as u64 {
                let e = (g * st.advisor_episodes) as f64 + 0.5;
                if !group.switches.contains(&e) {
                    group.switches.push(e);
                }
            }
            if let Some(row) = rows.get(st.advisor_episodes.max(1) as usize - 1) {
                group.switch_steps.push(row.step as f64);
            }
        }
        group.seeds.push(SeedRun {
            returns: rows.iter().map(|r| r.episode_return).collect(),
            learners: rows.iter().map(|r| r.learner).collect(),
            steps: rows.iter().map(|r| r.step).collect(),
        });
    }
    if envs.is_empty() {
        bail!(
            "{} holds no finished run yet (--include-unfinished plots the runs in progress)",
            dir.display()
        );
    }
    Ok((manifest, envs))
}

/// Per-seed values for the summary: the mean of the last episodes, and the mean over
/// episodes 1..=horizon (the area under the curve divided by its width).
pub(super) fn final_and_auc(g: &Group, horizon: usize) -> (Vec<f64>, Vec<f64>) {
    g.seeds.iter().map(|s| s.final_and_auc(horizon)).unzip()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::figures::auto_window;

    fn group(seeds: &[&[f64]]) -> Group {
        Group {
            color: 0,
            switches: vec![],
            switch_steps: vec![],
            seeds: seeds
                .iter()
                .map(|r| SeedRun {
                    returns: r.to_vec(),
                    learners: vec![0; r.len()],
                    steps: (1..=r.len() as u64).map(|k| 10 * k).collect(),
                })
                .collect(),
        }
    }

    #[test]
    fn final_return_and_auc_by_hand() {
        // 12 episodes: the final return is the mean of episodes 3..=12; AUC over 4 episodes.
        let a: Vec<f64> = (1..=12).map(f64::from).collect();
        let g = group(&[&a, &[2.0; 12]]);
        let (fin, auc) = final_and_auc(&g, 4);
        assert_eq!(fin, [7.5, 2.0]);
        assert_eq!(auc, [2.5, 2.0]);
        assert_eq!(g.common_episodes(), 12);
        assert_eq!(auto_window(12), 1);
        assert_eq!(auto_window(400), 20);
        assert_eq!(auto_window(100_000), 50);
    }

    /// Learner 0 returns 1, 3 at positions 0, 2; learner 1 returns 10, 0, 0 at positions 1,
    /// 3, 4; the episodes end at steps 5, 9, 12, 20, 30.
    fn two_learner_run() -> SeedRun {
        SeedRun {
            returns: vec![1.0, 10.0, 3.0, 0.0, 0.0],
            learners: vec![0, 1, 0, 1, 1],
            steps: vec![5, 9, 12, 20, 30],
        }
    }

    #[test]
    fn two_learners_report_their_mean() {
        // Timeline: learner 0 returns 1, 3 at positions 0, 2; learner 1 returns 10, 0, 0 at
        // positions 1, 3, 4. Window 1, the mean of each learner's latest: 1 (learner 1 has
        // none yet), (1 + 10) / 2, (3 + 10) / 2, (3 + 0) / 2, (3 + 0) / 2.
        let run = two_learner_run();
        assert_eq!(run.smoothed(1), [1.0, 5.5, 6.5, 1.5, 1.5]);
        // Window 2: learner 0 is 1, 2; learner 1 is 10, 5, 0.
        assert_eq!(run.smoothed(2), [1.0, 5.5, 6.0, 3.5, 1.0]);
        // Final: learner 0's mean 2, learner 1's 10/3; AUC over 2 timeline episodes:
        // learner 0 has [1] -> 1, learner 1 has [10] -> 10.
        let (fin, auc) = run.final_and_auc(2);
        assert!((fin - (2.0 + 10.0 / 3.0) / 2.0).abs() < 1e-12 && auc == 5.5);
    }

    #[test]
    fn the_steps_axis_holds_the_latest_finished_episode() {
        // Episodes end at steps 5, 9, 12, 20, 30; window 1 (the learners' mean: 1, 5.5, 6.5,
        // 1.5, 1.5).
        let run = two_learner_run();
        let at = run.smoothed_at_steps(1, &[4.0, 5.0, 11.0, 19.0, 20.0, 40.0]);
        assert!(at[0].is_nan());
        assert_eq!(&at[1..], [1.0, 5.5, 6.5, 1.5, 1.5]);
    }
}
