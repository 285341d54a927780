//! `selftransfer plot EXPERIMENT_DIR`: the paper's two figures and a summary table, from the
//! runs of an experiment folder (its manifest.json and each run's metrics.csv).
//!
//! - Figure 1 (`figure1.png`/`.svg`): per environment, the mean return against episodes of each
//!   method, 95% confidence bands across seeds, dashed lines at the advisor switch.
//! - Figure 2 (`figure2.png`/`.svg`): per environment, each method's gain over the baseline
//!   (mean return minus the baseline's) with its 95% Welch interval.
//! - Figure 3 (`figure3.png`/`.svg`, not in the paper): Figure 1 against environment steps,
//!   which reads better where episode lengths change by orders of magnitude (Hopper's falls).
//! - `summary.md` / `summary.csv`: final return, area under the curve, and the gain over the
//!   baseline of both, with 95% Welch intervals and p-values.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

use crate::experiment::Manifest;
use crate::metrics::{EpisodeRow, read_rows};
use crate::plot::{Band, Panel, figure, moving_average};
use crate::stats::{mean_ci95, welch};

/// Episodes averaged for a run's final return.
pub const FINAL_EPISODES: usize = 10;

/// One seed's episode returns, in the order they happened, and which learner ran each (all 0
/// except for Dual Policy Distillation's two learners).
struct SeedRun {
    returns: Vec<f64>,
    learners: Vec<u32>,
    /// Environment steps (of both learners, for dpd) when each episode ended.
    steps: Vec<u64>,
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

    /// Per episode, the moving mean over `window` episodes; for two learners, the better of
    /// the two learners' own moving means at that point of the combined timeline (a learner
    /// with no episode yet does not count).
    fn smoothed(&self, window: usize) -> Vec<f64> {
        if !self.two_learners() {
            return moving_average(&self.returns, window);
        }
        let mut best = vec![f64::NEG_INFINITY; self.returns.len()];
        for k in 0..2 {
            let (at, returns) = self.of_learner(k);
            let smooth = moving_average(&returns, window);
            for (j, &i) in at.iter().enumerate() {
                let until = at.get(j + 1).copied().unwrap_or(self.returns.len());
                for b in &mut best[i..until] {
                    *b = b.max(smooth[j]);
                }
            }
        }
        best
    }

    /// At each step of `grid`, the smoothed return of the last episode that had ended by then
    /// (NaN before the first).
    fn smoothed_at_steps(&self, window: usize, grid: &[f64]) -> Vec<f64> {
        let smooth = self.smoothed(window);
        grid.iter()
            .map(|&x| match self.steps.partition_point(|&s| s as f64 <= x) {
                0 => f64::NAN,
                ended => smooth[ended - 1],
            })
            .collect()
    }

    /// The run's final return (mean of its last episodes) and its mean return over the first
    /// `horizon` episodes of the timeline; for two learners, those of the better learner.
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
        let (mut fin, mut auc) = (f64::NEG_INFINITY, f64::NEG_INFINITY);
        for k in 0..2 {
            let (at, returns) = self.of_learner(k);
            let (f, a) = stats(&returns, at.iter().filter(|&&i| i < horizon).count());
            fin = fin.max(f);
            auc = auc.max(a);
        }
        (fin, auc)
    }
}

/// One method (variant) on one environment.
struct Group {
    color: usize,
    /// Episodes at which the advisor switched (Self-Transfer methods).
    switches: Vec<f64>,
    /// Per seed, the step of the first switch (Self-Transfer methods).
    switch_steps: Vec<f64>,
    seeds: Vec<SeedRun>,
}

impl Group {
    /// Episodes that every seed reached.
    fn common_episodes(&self) -> usize {
        self.seeds
            .iter()
            .map(|s| s.returns.len())
            .min()
            .unwrap_or(0)
    }

    /// Per episode, each seed's smoothed return.
    fn smoothed(&self, window: usize) -> Vec<Vec<f64>> {
        self.seeds.iter().map(|s| s.smoothed(window)).collect()
    }
}

pub struct PlotOptions {
    pub out: PathBuf,
    /// Moving-mean window (episodes); `None`: per environment, a twentieth of its episodes.
    pub window: Option<usize>,
    pub baseline: String,
    /// Also plot runs that have not finished (by default only finished ones count).
    pub include_unfinished: bool,
}

/// What `plot` wrote.
pub struct Written {
    pub files: Vec<PathBuf>,
    pub summary_markdown: String,
}

/// Per environment, per method label, the runs' curves.
type Groups = BTreeMap<String, BTreeMap<String, Group>>;

fn load(dir: &Path, include_unfinished: bool) -> Result<(Manifest, Groups)> {
    let manifest = Manifest::load(dir)?;
    // Colours by a label's place among its environment's labels (in the spec's order), so
    // that the few curves of one panel never share a colour.
    let mut labels: BTreeMap<&str, Vec<&str>> = BTreeMap::new();
    for r in &manifest.runs {
        let env_labels = labels.entry(&r.run.env).or_default();
        if !env_labels.contains(&r.run.label.as_str()) {
            env_labels.push(&r.run.label);
        }
    }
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
        let color = labels[r.run.env.as_str()]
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
        if cfg.method.intersection().is_some() && cfg.advisor.is_none() {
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

/// Points of Figure 3's steps axis.
const STEP_POINTS: usize = 100;

fn auto_window(episodes: usize) -> usize {
    (episodes / 20).clamp(1, 50)
}

/// Per-seed values for the summary: the mean of the last episodes, and the mean over
/// episodes 1..=horizon (the area under the curve divided by its width).
fn final_and_auc(g: &Group, horizon: usize) -> (Vec<f64>, Vec<f64>) {
    g.seeds.iter().map(|s| s.final_and_auc(horizon)).unzip()
}

fn fmt_ci(m: f64, h: f64) -> String {
    if h.is_finite() {
        format!("{m:.1} ± {h:.1}")
    } else {
        format!("{m:.1}")
    }
}

pub fn run(dir: &Path, opts: &PlotOptions) -> Result<Written> {
    let (manifest, envs) = load(dir, opts.include_unfinished)?;
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("creating {}", opts.out.display()))?;
    let mut fig1 = Vec::new();
    let mut fig2 = Vec::new();
    let mut fig3 = Vec::new();
    let mut curves_csv = String::from("figure,env,method,episode,mean,ci95_half_width,seeds\n");
    let mut csv = String::from(
        "env,method,seeds,episodes_common,final_return,final_ci95,auc,auc_ci95,gain_final,gain_final_ci95,p_final,gain_auc,gain_auc_ci95,p_auc\n",
    );
    let mut md = format!(
        "# {}: summary\n\nFinal return: mean of each seed's last {FINAL_EPISODES} training episodes. AUC: mean return over the episodes that every run of the environment reached (1..E), i.e. the area under the learning curve divided by E. For Dual Policy Distillation (two learners) every number is the better learner's, as in the DPD paper, and the timeline counts both learners' episodes. Gains are against `{}`, with 95% Welch intervals and two-sided Welch t-test p-values. ± is the 95% Student-t interval of the mean across seeds.\n\n| env | method | seeds | final return | AUC (episodes 1..E) | gain final [95% CI] | p | gain AUC [95% CI] | p |\n|---|---|---|---|---|---|---|---|---|\n",
        manifest.name, opts.baseline
    );
    let mut windows = Vec::new();
    for (env, groups) in &envs {
        let horizon = groups
            .values()
            .map(Group::common_episodes)
            .min()
            .unwrap_or(0);
        let window = opts.window.unwrap_or_else(|| auto_window(horizon)).max(1);
        windows.push(format!("{env}: {window}"));
        // Figure 1.
        let mut bands = Vec::new();
        let mut markers = Vec::new();
        for (label, g) in groups {
            let smoothed = g.smoothed(window);
            let (mean, half): (Vec<f64>, Vec<f64>) = (0..g.common_episodes())
                .map(|e| mean_ci95(&smoothed.iter().map(|s| s[e]).collect::<Vec<_>>()))
                .unzip();
            for (e, (m, h)) in mean.iter().zip(&half).enumerate() {
                writeln!(
                    curves_csv,
                    "1,{env},{label},{},{m},{h},{}",
                    e + 1,
                    g.seeds.len()
                )?;
            }
            bands.push(Band {
                label: label.clone(),
                color: g.color,
                x0: 1.0,
                dx: 1.0,
                mean,
                half_width: half,
                seeds: g.seeds.len(),
            });
            markers.extend(g.switches.iter().map(|&s| (s, g.color)));
        }
        fig1.push(Panel {
            title: format!("{env} (moving mean over {window} episodes)"),
            x_desc: "episode".into(),
            y_desc: "episode return".into(),
            bands,
            markers: markers.clone(),
            zero_line: false,
        });
        // Figure 3: Figure 1 against environment steps.
        let budget = groups
            .values()
            .flat_map(|g| g.seeds.iter().filter_map(|s| s.steps.last().copied()))
            .max()
            .unwrap_or(0) as f64;
        let dx = (budget / STEP_POINTS as f64).max(1.0);
        let grid: Vec<f64> = (1..=STEP_POINTS).map(|i| i as f64 * dx).collect();
        let mut bands = Vec::new();
        let mut step_markers = Vec::new();
        for (label, g) in groups {
            let per_seed: Vec<Vec<f64>> = g
                .seeds
                .iter()
                .map(|s| s.smoothed_at_steps(window, &grid))
                .collect();
            // From the first point at which every seed has finished an episode.
            let start = (0..grid.len())
                .find(|&i| per_seed.iter().all(|v| v[i].is_finite()))
                .unwrap_or(grid.len());
            let (mean, half): (Vec<f64>, Vec<f64>) = (start..grid.len())
                .map(|i| mean_ci95(&per_seed.iter().map(|v| v[i]).collect::<Vec<_>>()))
                .unzip();
            for (k, (m, h)) in mean.iter().zip(&half).enumerate() {
                writeln!(
                    curves_csv,
                    "3,{env},{label},{},{m},{h},{}",
                    grid[start + k],
                    g.seeds.len()
                )?;
            }
            bands.push(Band {
                label: label.clone(),
                color: g.color,
                x0: grid.get(start).copied().unwrap_or(budget),
                dx,
                mean,
                half_width: half,
                seeds: g.seeds.len(),
            });
            if !g.switch_steps.is_empty() {
                let mean_step = g.switch_steps.iter().sum::<f64>() / g.switch_steps.len() as f64;
                step_markers.push((mean_step, g.color));
            }
        }
        fig3.push(Panel {
            title: format!("{env} (moving mean over {window} episodes)"),
            x_desc: "environment steps".into(),
            y_desc: "episode return".into(),
            bands,
            markers: step_markers,
            zero_line: false,
        });
        // Figure 2 and the summary, against the baseline.
        let base = groups.get(&opts.baseline);
        let mut gains = Vec::new();
        let (base_final, base_auc) = base.map(|b| final_and_auc(b, horizon)).unwrap_or_default();
        for (label, g) in groups {
            let (fin, auc) = final_and_auc(g, horizon);
            let (fm, fh) = mean_ci95(&fin);
            let (am, ah) = mean_ci95(&auc);
            let vs = |mine: &[f64], theirs: &[f64]| {
                (base.is_some() && label != &opts.baseline).then(|| welch(mine, theirs))
            };
            let (gf, ga) = (vs(&fin, &base_final), vs(&auc, &base_auc));
            let cell = |w: Option<crate::stats::Welch>| match w {
                Some(w) => (
                    format!(
                        "{:+.1} [{:+.1}, {:+.1}]",
                        w.diff,
                        w.diff - w.half_width,
                        w.diff + w.half_width
                    ),
                    format!("{:.3}", w.p_value),
                ),
                None => ("".into(), "".into()),
            };
            let ((gfs, pfs), (gas, pas)) = (cell(gf), cell(ga));
            writeln!(
                md,
                "| {env} | {label} | {} | {} | {} | {gfs} | {pfs} | {gas} | {pas} |",
                g.seeds.len(),
                fmt_ci(fm, fh),
                fmt_ci(am, ah)
            )?;
            let num = |w: Option<crate::stats::Welch>, f: fn(&crate::stats::Welch) -> f64| {
                w.map(|w| f(&w).to_string()).unwrap_or_default()
            };
            writeln!(
                csv,
                "{env},{label},{},{horizon},{fm},{fh},{am},{ah},{},{},{},{},{},{}",
                g.seeds.len(),
                num(gf, |w| w.diff),
                num(gf, |w| w.half_width),
                num(gf, |w| w.p_value),
                num(ga, |w| w.diff),
                num(ga, |w| w.half_width),
                num(ga, |w| w.p_value),
            )?;
            // The gain curve.
            if let (Some(b), true) = (base, label != &opts.baseline) {
                let (mine, theirs) = (g.smoothed(window), b.smoothed(window));
                let episodes = g.common_episodes().min(b.common_episodes());
                let (mean, half): (Vec<f64>, Vec<f64>) = (0..episodes)
                    .map(|e| {
                        let w = welch(
                            &mine.iter().map(|s| s[e]).collect::<Vec<_>>(),
                            &theirs.iter().map(|s| s[e]).collect::<Vec<_>>(),
                        );
                        (w.diff, w.half_width)
                    })
                    .unzip();
                for (e, (m, h)) in mean.iter().zip(&half).enumerate() {
                    writeln!(
                        curves_csv,
                        "2,{env},{label},{},{m},{h},{}",
                        e + 1,
                        g.seeds.len()
                    )?;
                }
                gains.push(Band {
                    label: format!("{label} - {}", opts.baseline),
                    color: g.color,
                    x0: 1.0,
                    dx: 1.0,
                    mean,
                    half_width: half,
                    seeds: g.seeds.len(),
                });
            }
        }
        if !gains.is_empty() {
            fig2.push(Panel {
                title: format!(
                    "{env}: gain over {} (moving mean over {window} episodes)",
                    opts.baseline
                ),
                x_desc: "episode".into(),
                y_desc: format!("return - {} return", opts.baseline),
                bands: gains,
                markers,
                zero_line: true,
            });
        }
    }
    let windows = windows.join(", ");
    let mut files = Vec::new();
    let stem1 = opts.out.join("figure1");
    figure(
        &stem1,
        &format!("{}: mean return over seeds", manifest.name),
        &format!(
            "Shaded: 95% Student-t interval of the mean across seeds. Each run is smoothed by a moving mean over the last W episodes (W = {windows}; dpd: the better learner's). Dashed: advisor switch."
        ),
        &fig1,
    )?;
    files.extend([stem1.with_extension("png"), stem1.with_extension("svg")]);
    if !fig2.is_empty() {
        let stem2 = opts.out.join("figure2");
        figure(
            &stem2,
            &format!("{}: gain over {}", manifest.name, opts.baseline),
            &format!(
                "Mean return minus the baseline's; shaded: 95% Welch interval of the difference. Moving mean over W episodes (W = {windows}). Dashed: advisor switch."
            ),
            &fig2,
        )?;
        files.extend([stem2.with_extension("png"), stem2.with_extension("svg")]);
    }
    let stem3 = opts.out.join("figure3");
    figure(
        &stem3,
        &format!(
            "{}: mean return over seeds, against environment steps",
            manifest.name
        ),
        &format!(
            "Figure 1 against environment steps (both learners' for dpd): at each of {STEP_POINTS} points, each run's moving mean (W = {windows} episodes) at its latest finished episode; shaded: 95% Student-t interval across seeds. Dashed: the mean step of the advisor switch."
        ),
        &fig3,
    )?;
    files.extend([stem3.with_extension("png"), stem3.with_extension("svg")]);
    for (name, text) in [
        ("summary.md", &md),
        ("summary.csv", &csv),
        ("curves.csv", &curves_csv),
    ] {
        let path = opts.out.join(name);
        selftransfer_policy::io::write_atomic(&path, text.as_bytes())?;
        files.push(path);
    }
    Ok(Written {
        files,
        summary_markdown: md,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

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

    #[test]
    fn two_learners_report_the_better_one() {
        // Timeline: learner 0 returns 1, 3 at positions 0, 2; learner 1 returns 10, 0, 0 at
        // positions 1, 3, 4. Window 1: best so far per position = 1, 10, 10 (learner 1's 10
        // is still its latest), 3 (learner 1 now at 0, learner 0 at 3), 3.
        let run = SeedRun {
            returns: vec![1.0, 10.0, 3.0, 0.0, 0.0],
            learners: vec![0, 1, 0, 1, 1],
            steps: vec![5, 9, 12, 20, 30],
        };
        assert_eq!(run.smoothed(1), [1.0, 10.0, 10.0, 3.0, 3.0]);
        // Window 2 for learner 1: 10, 5, 0.
        assert_eq!(run.smoothed(2), [1.0, 10.0, 10.0, 5.0, 2.0]);
        // Final: learner 0's mean 2, learner 1's 10/3; AUC over 2 timeline episodes:
        // learner 0 has [1] -> 1, learner 1 has [10] -> 10.
        let (fin, auc) = run.final_and_auc(2);
        assert!((fin - 10.0 / 3.0).abs() < 1e-12 && auc == 10.0);
    }

    #[test]
    fn the_steps_axis_holds_the_latest_finished_episode() {
        // Episodes end at steps 5, 9, 12, 20, 30; window 1 (better learner: 1, 10, 10, 3, 3).
        let run = SeedRun {
            returns: vec![1.0, 10.0, 3.0, 0.0, 0.0],
            learners: vec![0, 1, 0, 1, 1],
            steps: vec![5, 9, 12, 20, 30],
        };
        let at = run.smoothed_at_steps(1, &[4.0, 5.0, 11.0, 19.0, 20.0, 40.0]);
        assert!(at[0].is_nan());
        assert_eq!(&at[1..], [1.0, 10.0, 10.0, 3.0, 3.0]);
    }
}
