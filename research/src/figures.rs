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
//! - Where the runs evaluate themselves ([`crate::evaluation`]): Figure 4 (`figure4.png`/`.svg`,
//!   the learner's own evaluation against steps), `evaluation.md` (scores, the comparisons
//!   paired by seed with Holm-corrected p-values, the intersection diagnostics) and its CSVs
//!   (`evaluation_scores.csv`, `evaluation_comparisons.csv`, `evaluation_diagnostics.csv`).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use crate::evaluation;
pub use crate::evaluation::Comparison;
use crate::stats::{Welch, mean_ci95, welch};
use selftransfer_render::chart::{Band, Panel, figure};

/// Episodes averaged for a run's final return.
pub const FINAL_EPISODES: usize = 10;

mod runs;

use runs::{Group, final_and_auc, load};

pub struct PlotOptions {
    pub out: PathBuf,
    /// Moving-mean window (episodes); `None`: per environment, a twentieth of its episodes.
    pub window: Option<usize>,
    pub baseline: String,
    /// Also plot runs that have not finished (by default only finished ones count).
    pub include_unfinished: bool,
    /// The evaluation report's comparisons (empty: every method against `baseline`).
    pub comparisons: Vec<Comparison>,
    /// Other experiment folders whose comparisons join the evaluation report's Holm family.
    pub family: Vec<PathBuf>,
}

/// What `plot` wrote.
pub struct Written {
    pub files: Vec<PathBuf>,
    pub summary_markdown: String,
}

/// Points of Figure 3's steps axis.
const STEP_POINTS: usize = 100;

fn auto_window(episodes: usize) -> usize {
    (episodes / 20).clamp(1, 50)
}

/// A mean with its 95% half-width, to one decimal (see [`fmt_ci_digits`]).
pub(crate) fn fmt_ci(m: f64, h: f64) -> String {
    fmt_ci_digits(m, h, 1)
}

/// A mean with its 95% half-width to `digits` decimals (the mean alone without a half-width;
/// nothing without a mean).
pub(crate) fn fmt_ci_digits(m: f64, h: f64, digits: usize) -> String {
    if !m.is_finite() {
        String::new()
    } else if h.is_finite() {
        format!("{m:.digits$} ± {h:.digits$}")
    } else {
        format!("{m:.digits$}")
    }
}

/// What `run` gathers, environment by environment, before it writes anything.
struct Report {
    fig1: Vec<Panel>,
    fig2: Vec<Panel>,
    fig3: Vec<Panel>,
    curves_csv: String,
    csv: String,
    md: String,
    /// Each environment's moving-mean window, as `env: W`.
    windows: Vec<String>,
}

pub fn run(dir: &Path, opts: &PlotOptions) -> Result<Written> {
    let (manifest, envs) = load(dir, opts.include_unfinished)?;
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("creating {}", opts.out.display()))?;
    let mut report = Report::new(&manifest.name, &opts.baseline);
    for (env, groups) in &envs {
        report.add_env(env, groups, opts)?;
    }
    let mut files = report.draw_figures(&manifest.name, opts)?;
    files.extend(report.write_tables(&opts.out)?);
    let mut summary_markdown = report.md;
    if let Some(eval) = evaluation::report(
        dir,
        &manifest,
        &opts.family,
        &opts.comparisons,
        &opts.baseline,
        opts.include_unfinished,
    )? {
        files.extend(write_evaluation(&manifest.name, &eval, &opts.out)?);
        summary_markdown.push('\n');
        summary_markdown.push_str(&eval.markdown);
    }
    Ok(Written {
        files,
        summary_markdown,
    })
}

/// Figure 4 and the evaluation report's tables.
fn write_evaluation(
    name: &str,
    eval: &evaluation::EvaluationReport,
    out: &Path,
) -> Result<Vec<PathBuf>> {
    let stem = out.join("figure4");
    figure(
        &stem,
        &format!("{name}: the learner's own evaluation"),
        &format!(
            "Mean return of the deterministic evaluations (the learner's mean action, no advisor, fixed seeds) across seeds, at the step each was due; shaded: 95% Student-t interval. A run's score is the mean of its last {} evaluations.",
            evaluation::SCORE_EVALUATIONS
        ),
        &eval.figure4,
    )?;
    let mut files = vec![stem.with_extension("png"), stem.with_extension("svg")];
    files.extend(write_texts(
        out,
        &[
            ("evaluation.md", &eval.markdown),
            ("evaluation_scores.csv", &eval.scores_csv),
            ("evaluation_comparisons.csv", &eval.comparisons_csv),
            ("evaluation_diagnostics.csv", &eval.diagnostics_csv),
        ],
    )?);
    Ok(files)
}

/// Writes each `(file name, text)` into `out` atomically; returns the paths.
fn write_texts(out: &Path, texts: &[(&str, &String)]) -> Result<Vec<PathBuf>> {
    texts
        .iter()
        .map(|(name, text)| {
            let path = out.join(name);
            selftransfer_policy::io::write_atomic(&path, text.as_bytes())?;
            Ok(path)
        })
        .collect()
}

/// The method the gains are against, with its per-seed final returns and AUCs (empty where
/// the environment has no run of it).
struct Baseline<'a> {
    label: &'a str,
    group: Option<&'a Group>,
    finals: &'a [f64],
    aucs: &'a [f64],
}

/// One cell pair of the summary table: the gain with its interval, and its p-value.
/// A single seed per method has a difference but no interval or test: those cells stay empty.
fn gain_cells(w: Option<Welch>) -> (String, String) {
    match w {
        Some(w) if w.half_width.is_finite() => (
            format!(
                "{:+.1} [{:+.1}, {:+.1}]",
                w.diff,
                w.diff - w.half_width,
                w.diff + w.half_width
            ),
            format!("{:.3}", w.p_value),
        ),
        Some(w) => (format!("{:+.1}", w.diff), "".into()),
        None => ("".into(), "".into()),
    }
}

/// Group `g`'s band on the episodes axis (1, 2, ...).
fn episode_band(label: String, g: &Group, mean: Vec<f64>, half_width: Vec<f64>) -> Band {
    Band {
        label,
        color: g.color,
        x0: 1.0,
        dx: 1.0,
        mean,
        half_width,
        seeds: g.seeds.len(),
    }
}

/// One number of the summary CSV from a Welch test, empty without one.
fn welch_number(w: Option<Welch>, f: fn(&Welch) -> f64) -> String {
    w.map(|w| f(&w).to_string()).unwrap_or_default()
}

impl Report {
    fn new(name: &str, baseline: &str) -> Self {
        Report {
            fig1: Vec::new(),
            fig2: Vec::new(),
            fig3: Vec::new(),
            curves_csv: String::from("figure,env,method,episode,mean,ci95_half_width,seeds\n"),
            csv: String::from(
                "env,method,seeds,episodes_common,final_return,final_ci95,auc,auc_ci95,gain_final,gain_final_ci95,p_final,gain_auc,gain_auc_ci95,p_auc\n",
            ),
            md: format!(
                "# {}: summary\n\nFinal return: mean of each seed's last {FINAL_EPISODES} training episodes. AUC: mean return over the episodes that every run of the environment reached (1..E), i.e. the area under the learning curve divided by E. For Dual Policy Distillation (two learners) every number is the mean of its two learners' (the better one per seed would bias it upward), and the timeline counts both learners' episodes. Gains are against `{}`, with 95% Welch intervals and two-sided Welch t-test p-values. ± is the 95% Student-t interval of the mean across seeds.\n\n| env | method | seeds | final return | AUC (episodes 1..E) | gain final [95% CI] | p | gain AUC [95% CI] | p |\n|---|---|---|---|---|---|---|---|---|\n",
                name, baseline
            ),
            windows: Vec::new(),
        }
    }

    /// One environment's panels of the three figures and its rows of the tables.
    fn add_env(
        &mut self,
        env: &str,
        groups: &BTreeMap<String, Group>,
        opts: &PlotOptions,
    ) -> Result<()> {
        let horizon = groups
            .values()
            .map(Group::common_episodes)
            .min()
            .unwrap_or(0);
        let window = opts.window.unwrap_or_else(|| auto_window(horizon)).max(1);
        self.windows.push(format!("{env}: {window}"));
        let markers = self.add_episodes_panel(env, groups, window)?;
        self.add_steps_panel(env, groups, window)?;
        self.add_gains_and_summary(env, groups, window, horizon, markers, opts)
    }

    /// Figure 1: the mean return against episodes. Returns the panel's switch markers.
    fn add_episodes_panel(
        &mut self,
        env: &str,
        groups: &BTreeMap<String, Group>,
        window: usize,
    ) -> Result<Vec<(f64, usize)>> {
        let mut bands = Vec::new();
        let mut markers = Vec::new();
        for (label, g) in groups {
            let smoothed = g.smoothed(window);
            let (mean, half): (Vec<f64>, Vec<f64>) = (0..g.common_episodes())
                .map(|e| mean_ci95(&smoothed.iter().map(|s| s[e]).collect::<Vec<_>>()))
                .unzip();
            for (e, (m, h)) in mean.iter().zip(&half).enumerate() {
                writeln!(
                    self.curves_csv,
                    "1,{env},{label},{},{m},{h},{}",
                    e + 1,
                    g.seeds.len()
                )?;
            }
            bands.push(episode_band(label.clone(), g, mean, half));
            markers.extend(g.switches.iter().map(|&s| (s, g.color)));
        }
        self.fig1.push(Panel {
            title: format!("{env} (moving mean over {window} episodes)"),
            x_desc: "episode".into(),
            y_desc: "episode return".into(),
            bands,
            markers: markers.clone(),
            zero_line: false,
        });
        Ok(markers)
    }

    /// Figure 3: Figure 1 against environment steps.
    fn add_steps_panel(
        &mut self,
        env: &str,
        groups: &BTreeMap<String, Group>,
        window: usize,
    ) -> Result<()> {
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
                    self.curves_csv,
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
        self.fig3.push(Panel {
            title: format!("{env} (moving mean over {window} episodes)"),
            x_desc: "environment steps".into(),
            y_desc: "episode return".into(),
            bands,
            markers: step_markers,
            zero_line: false,
        });
        Ok(())
    }

    /// Figure 2 and the summary rows, against the baseline.
    fn add_gains_and_summary(
        &mut self,
        env: &str,
        groups: &BTreeMap<String, Group>,
        window: usize,
        horizon: usize,
        markers: Vec<(f64, usize)>,
        opts: &PlotOptions,
    ) -> Result<()> {
        let base = groups.get(&opts.baseline);
        let (base_final, base_auc) = base.map(|b| final_and_auc(b, horizon)).unwrap_or_default();
        let baseline = Baseline {
            label: &opts.baseline,
            group: base,
            finals: &base_final,
            aucs: &base_auc,
        };
        let mut gains = Vec::new();
        for (label, g) in groups {
            self.add_summary_rows(env, label, g, &baseline, horizon)?;
            if let (Some(b), true) = (base, label != &opts.baseline) {
                gains.push(self.gain_band(env, label, g, b, window, &opts.baseline)?);
            }
        }
        if !gains.is_empty() {
            self.fig2.push(Panel {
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
        Ok(())
    }

    /// One method's row of summary.md and of summary.csv.
    fn add_summary_rows(
        &mut self,
        env: &str,
        label: &str,
        g: &Group,
        base: &Baseline,
        horizon: usize,
    ) -> Result<()> {
        let (fin, auc) = final_and_auc(g, horizon);
        let (fm, fh) = mean_ci95(&fin);
        let (am, ah) = mean_ci95(&auc);
        let vs = |mine: &[f64], theirs: &[f64]| {
            (base.group.is_some() && label != base.label).then(|| welch(mine, theirs))
        };
        let (gf, ga) = (vs(&fin, base.finals), vs(&auc, base.aucs));
        let ((gfs, pfs), (gas, pas)) = (gain_cells(gf), gain_cells(ga));
        writeln!(
            self.md,
            "| {env} | {label} | {} | {} | {} | {gfs} | {pfs} | {gas} | {pas} |",
            g.seeds.len(),
            fmt_ci(fm, fh),
            fmt_ci(am, ah)
        )?;
        writeln!(
            self.csv,
            "{env},{label},{},{horizon},{fm},{fh},{am},{ah},{},{},{},{},{},{}",
            g.seeds.len(),
            welch_number(gf, |w| w.diff),
            welch_number(gf, |w| w.half_width),
            welch_number(gf, |w| w.p_value),
            welch_number(ga, |w| w.diff),
            welch_number(ga, |w| w.half_width),
            welch_number(ga, |w| w.p_value),
        )?;
        Ok(())
    }

    /// One method's gain curve over the baseline `b` (Figure 2).
    fn gain_band(
        &mut self,
        env: &str,
        label: &str,
        g: &Group,
        b: &Group,
        window: usize,
        baseline: &str,
    ) -> Result<Band> {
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
                self.curves_csv,
                "2,{env},{label},{},{m},{h},{}",
                e + 1,
                g.seeds.len()
            )?;
        }
        Ok(episode_band(format!("{label} - {baseline}"), g, mean, half))
    }

    /// Figures 1, 2 (where there is a baseline to gain over) and 3, as PNG and SVG.
    fn draw_figures(&self, name: &str, opts: &PlotOptions) -> Result<Vec<PathBuf>> {
        let windows = self.windows.join(", ");
        let mut files = Vec::new();
        let stem1 = opts.out.join("figure1");
        figure(
            &stem1,
            &format!("{name}: mean return over seeds"),
            &format!(
                "Shaded: 95% Student-t interval of the mean across seeds. Each run is smoothed by a moving mean over the last W episodes (W = {windows}; dpd: the mean of its two learners'). Dashed: advisor switch."
            ),
            &self.fig1,
        )?;
        files.extend([stem1.with_extension("png"), stem1.with_extension("svg")]);
        if !self.fig2.is_empty() {
            let stem2 = opts.out.join("figure2");
            figure(
                &stem2,
                &format!("{name}: gain over {}", opts.baseline),
                &format!(
                    "Mean return minus the baseline's; shaded: 95% Welch interval of the difference. Moving mean over W episodes (W = {windows}). Dashed: advisor switch."
                ),
                &self.fig2,
            )?;
            files.extend([stem2.with_extension("png"), stem2.with_extension("svg")]);
        }
        let stem3 = opts.out.join("figure3");
        figure(
            &stem3,
            &format!("{name}: mean return over seeds, against environment steps"),
            &format!(
                "Figure 1 against environment steps (both learners' for dpd): at each of {STEP_POINTS} points, each run's moving mean (W = {windows} episodes) at its latest finished episode; shaded: 95% Student-t interval across seeds. Dashed: the mean step of the advisor switch."
            ),
            &self.fig3,
        )?;
        files.extend([stem3.with_extension("png"), stem3.with_extension("svg")]);
        Ok(files)
    }

    /// summary.md, summary.csv and curves.csv.
    fn write_tables(&self, out: &Path) -> Result<Vec<PathBuf>> {
        write_texts(
            out,
            &[
                ("summary.md", &self.md),
                ("summary.csv", &self.csv),
                ("curves.csv", &self.curves_csv),
            ],
        )
    }
}
