//! The primary measure of the pre-registered experiments (results/halfcheetah-300k/PLAN.md),
//! from each run's `evaluations.csv` (the learner's own mean action, no advisor, at fixed
//! seeds) and, for the intersection diagnostics, its `metrics.csv`.
//!
//! - A run's **score** is the mean return of its last [`SCORE_EVALUATIONS`] evaluations.
//! - Each **comparison** `treatment:control` pairs the two methods' runs by seed and gives the
//!   mean difference of the scores with three intervals and tests: a paired bootstrap 95%
//!   interval ([`BOOTSTRAP_RESAMPLES`] resamples), Welch's t on the two sets of scores (of the
//!   seeds both have), and the paired t. The comparisons of the report's experiment and of the
//!   experiments named as its family (`--family`: Ant's beside HalfCheetah's) form one family
//!   of tests, Holm-corrected, reported beside the raw p-values, with the effect the design
//!   detects and a verdict.
//! - **Figure 4**: the mean evaluation return against environment steps, 95% bands.
//! - The **diagnostics** of the advised steps after the switch: advisor share, mean accepted
//!   index and argmax share (docs/ALGORITHMS.md), per run, then across seeds.
//!
//! Dual Policy Distillation's two learners each evaluate (`learner-k/evaluations.csv`); its
//! evaluation is the mean of the two learners' at each evaluation.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use anyhow::{Result, bail};

use crate::experiment::Manifest;
use crate::figures::{fmt_ci, fmt_ci_digits};
use crate::stats::{
    bootstrap_mean_ci95, holm, mean_ci95, mean_var, paired_detectable_effect, paired_t, welch,
};
use selftransfer_learner::files::{EpisodeRow, EvaluationRow, read_rows};
use selftransfer_render::chart::{Band, Panel};

/// Evaluations averaged for a run's score (the PLAN's "last three": 250k, 275k and 300k).
pub const SCORE_EVALUATIONS: usize = 3;
/// Resamples of the paired bootstrap.
pub const BOOTSTRAP_RESAMPLES: usize = 10_000;
/// The bootstrap's seed, fixed so that a table is reproducible.
const BOOTSTRAP_SEED: u64 = 0;
/// The family-wise level and the power of the detectable-effect column.
const ALPHA: f64 = 0.05;
const POWER: f64 = 0.8;

/// `TREATMENT:CONTROL`: each a method's label (as in the figures), its folder name (the run
/// id's middle part, e.g. `st-pi_I20_N4096`) or its method (`st-pi`, where an environment has
/// one variant of it), so that one comparison names the same arms in several experiments.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Comparison {
    pub treatment: String,
    pub control: String,
}

impl FromStr for Comparison {
    type Err = String;

    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s.split_once(':') {
            Some((t, c)) if !t.trim().is_empty() && !c.trim().is_empty() => Ok(Comparison {
                treatment: t.trim().into(),
                control: c.trim().into(),
            }),
            _ => Err(format!("{s:?} is not TREATMENT:CONTROL")),
        }
    }
}

/// One run's evaluations and episodes.
struct EvalRun {
    seed: u64,
    /// Mean return of each evaluation, in order, and the step it was due at.
    returns: Vec<f64>,
    due_steps: Vec<u64>,
    episodes: Vec<EpisodeRow>,
}

impl EvalRun {
    fn score(&self) -> Option<f64> {
        (self.returns.len() >= SCORE_EVALUATIONS).then(|| {
            let tail = &self.returns[self.returns.len() - SCORE_EVALUATIONS..];
            tail.iter().sum::<f64>() / tail.len() as f64
        })
    }
}

/// One method on one environment.
struct Method {
    label: String,
    color: usize,
    runs: Vec<EvalRun>,
}

impl Method {
    /// The due steps of the evaluations its scores average, as `first-last` (ranges of
    /// different runs joined by `, `), so that an unfinished run's score says where it stands.
    fn scored_steps(&self) -> String {
        let mut ranges: Vec<String> = self
            .runs
            .iter()
            .filter(|r| r.score().is_some())
            .map(|r| {
                let tail = &r.due_steps[r.due_steps.len() - SCORE_EVALUATIONS..];
                format!("{}-{}", tail[0], tail[tail.len() - 1])
            })
            .collect();
        ranges.dedup();
        ranges.join(", ")
    }

    /// Per seed, the run's score (runs with too few evaluations have none).
    fn scores(&self) -> BTreeMap<u64, f64> {
        self.runs
            .iter()
            .filter_map(|r| r.score().map(|s| (r.seed, s)))
            .collect()
    }
}

/// What the evaluation report found: its tables (markdown and CSV) and Figure 4's panels.
pub struct EvaluationReport {
    pub markdown: String,
    pub scores_csv: String,
    pub comparisons_csv: String,
    pub diagnostics_csv: String,
    pub figure4: Vec<Panel>,
}

/// The evaluation report of an experiment folder, or `None` when no run has evaluations.
/// `comparisons` empty: every method against `baseline`.
/// `family`: other experiment folders whose comparisons (the same `comparisons`) join this
/// report's table and its Holm family.
pub fn report(
    dir: &Path,
    manifest: &Manifest,
    family: &[PathBuf],
    comparisons: &[Comparison],
    baseline: &str,
    include_unfinished: bool,
) -> Result<Option<EvaluationReport>> {
    let mut envs = load(dir, manifest, include_unfinished)?;
    if envs.values().all(|ms| {
        ms.iter()
            .all(|m| m.runs.iter().all(|r| r.returns.is_empty()))
    }) {
        return Ok(None);
    }
    let mut pairs = comparison_pairs(manifest, comparisons, baseline)?;
    let mut family_envs = BTreeMap::new();
    for other in family {
        let other_manifest = Manifest::load(other)?;
        let other_envs = load(other, &other_manifest, include_unfinished)?;
        pairs.extend(comparison_pairs(&other_manifest, comparisons, baseline)?);
        for (env, methods) in other_envs {
            if envs.contains_key(&env) || family_envs.insert(env.clone(), methods).is_some() {
                bail!("--family {} repeats env {env}", other.display());
            }
        }
    }
    let mut md = format!(
        "# {}: the learner's own evaluation\n\nScore of a run: the mean return of its last {SCORE_EVALUATIONS} deterministic evaluations (evaluations.csv: the learner's mean action, no advisor, at fixed seeds; dpd: the mean of its two learners', at their combined steps), due at the steps shown. ± is the 95% Student-t interval of the mean across seeds.\n\n| env | method | seeds | score | scored at steps | per seed |\n|---|---|---|---|---|---|\n",
        manifest.name
    );
    let mut scores_csv = String::from("env,method,seed,score\n");
    let mut figure4 = Vec::new();
    for (env, methods) in &envs {
        for m in methods {
            let scores = m.scores();
            let values: Vec<f64> = scores.values().copied().collect();
            let (mean, half) = mean_ci95(&values);
            let per_seed: Vec<String> =
                scores.iter().map(|(s, v)| format!("{s}: {v:.1}")).collect();
            writeln!(
                md,
                "| {env} | {} | {} | {} | {} | {} |",
                m.label,
                values.len(),
                fmt_ci(mean, half),
                m.scored_steps(),
                per_seed.join(", ")
            )?;
            for (s, v) in &scores {
                writeln!(scores_csv, "{env},{},{s},{v}", m.label)?;
            }
        }
        figure4.push(evaluation_panel(env, methods));
    }
    let mut diagnostics_md = String::new();
    let diagnostics_csv = write_diagnostics(&mut diagnostics_md, &envs)?;
    envs.extend(family_envs);
    let comparisons_csv = write_comparisons(&mut md, &envs, &pairs)?;
    md.push_str(&diagnostics_md);
    Ok(Some(EvaluationReport {
        markdown: md,
        scores_csv,
        comparisons_csv,
        diagnostics_csv,
        figure4,
    }))
}

/// A table cell: `x` formatted by `text`, empty where there is no number (NaN: no test).
fn cell(x: f64, text: impl FnOnce(f64) -> String) -> String {
    if x.is_finite() {
        text(x)
    } else {
        String::new()
    }
}

fn p(x: f64) -> String {
    cell(x, |x| format!("{x:.3}"))
}

/// Per environment, the methods (in the manifest's order) with their runs' evaluations.
fn load(
    dir: &Path,
    manifest: &Manifest,
    include_unfinished: bool,
) -> Result<BTreeMap<String, Vec<Method>>> {
    let labels = manifest.labels();
    let mut envs: BTreeMap<String, Vec<Method>> = BTreeMap::new();
    for r in &manifest.runs {
        let run_dir = dir.join(&r.run.id);
        if !(include_unfinished || run_dir.join("summary.json").is_file()) {
            continue;
        }
        let Some((returns, due_steps)) = read_evaluations(&run_dir, r.run.config.eval_every_steps)?
        else {
            continue;
        };
        let metrics = run_dir.join("metrics.csv");
        let episodes = if metrics.is_file() {
            read_rows(&metrics)?
        } else {
            Vec::new()
        };
        let methods = envs.entry(r.run.env.clone()).or_default();
        let color = labels
            .iter()
            .position(|l| *l == r.run.label)
            .expect("label listed");
        let method = match methods.iter().position(|m| m.label == r.run.label) {
            Some(i) => &mut methods[i],
            None => {
                methods.push(Method {
                    label: r.run.label.clone(),
                    color,
                    runs: Vec::new(),
                });
                methods.last_mut().expect("just pushed")
            }
        };
        method.runs.push(EvalRun {
            seed: r.run.seed,
            returns,
            due_steps,
            episodes,
        });
    }
    Ok(envs)
}

/// A run's evaluation returns and the step each was due at: an evaluation runs at the first
/// episode end past a multiple of `every`, so it was due at the multiple below the step it ran
/// at, except the run's last, which runs at the run's end. For two learners (dpd), each of
/// which evaluates at its own steps, the mean of the two learners' k-th evaluations, as far as
/// both reach, due at twice the step (the combined steps of metrics.csv). `None` without an
/// evaluations file; an error with one learner's file only.
fn read_evaluations(run_dir: &Path, every: u64) -> Result<Option<(Vec<f64>, Vec<u64>)>> {
    let own = run_dir.join("evaluations.csv");
    let files: Vec<_> = if own.is_file() {
        vec![own.clone()]
    } else {
        (0..2)
            .map(|k| run_dir.join(format!("learner-{k}/evaluations.csv")))
            .filter(|f| f.is_file())
            .collect()
    };
    match files.len() {
        0 => return Ok(None),
        1 if !own.is_file() => bail!(
            "{} holds one learner's evaluations.csv of two",
            run_dir.display()
        ),
        _ => {}
    }
    let per_file: Vec<Vec<EvaluationRow>> =
        files.iter().map(|f| read_rows(f)).collect::<Result<_>>()?;
    let n = per_file.iter().map(Vec::len).min().unwrap_or(0);
    let returns = (0..n)
        .map(|i| per_file.iter().map(|rows| rows[i].mean_return).sum::<f64>() / files.len() as f64)
        .collect();
    let first = &per_file[0];
    let learners = files.len() as u64;
    let due_steps = (0..n)
        .map(|i| {
            let ran = first[i].step;
            let due = match every {
                0 => ran,
                _ if i + 1 == first.len() => ran,
                e => ran / e * e,
            };
            due * learners
        })
        .collect();
    Ok(Some((returns, due_steps)))
}

/// Figure 4's panel of one environment: per method, the mean evaluation return across seeds at
/// each evaluation that every seed reached, with its 95% interval.
fn evaluation_panel(env: &str, methods: &[Method]) -> Panel {
    let mut bands = Vec::new();
    for m in methods {
        let common = m.runs.iter().map(|r| r.returns.len()).min().unwrap_or(0);
        if common == 0 {
            continue;
        }
        let (mean, half_width): (Vec<f64>, Vec<f64>) = (0..common)
            .map(|i| mean_ci95(&m.runs.iter().map(|r| r.returns[i]).collect::<Vec<_>>()))
            .unzip();
        let steps = &m.runs[0].due_steps;
        let x0 = steps[0] as f64;
        let dx = if common > 1 {
            (steps[1] - steps[0]) as f64
        } else {
            1.0
        };
        bands.push(Band {
            label: m.label.clone(),
            color: m.color,
            x0,
            dx,
            mean,
            half_width,
            seeds: m.runs.len(),
        });
    }
    Panel {
        title: format!("{env}: the learner's own evaluation"),
        x_desc: "environment steps".into(),
        y_desc: "mean evaluation return".into(),
        bands,
        markers: Vec::new(),
        zero_line: false,
    }
}

/// One row of the comparisons table: an environment and the labels of its two arms.
struct Pair {
    env: String,
    treatment: String,
    control: String,
}

/// The comparisons an experiment plans, from its manifest (so that a family keeps its size
/// while runs are missing): per environment, each `comparisons` entry whose two arms it has
/// (empty: every method against `baseline`). A name that is no method of the experiment, or
/// that names two variants of one environment, is an error.
fn comparison_pairs(
    manifest: &Manifest,
    comparisons: &[Comparison],
    baseline: &str,
) -> Result<Vec<Pair>> {
    let mut labels: BTreeMap<&str, Vec<(&str, &str, &str)>> = BTreeMap::new();
    for r in &manifest.runs {
        let arms = labels.entry(r.run.env.as_str()).or_default();
        let folder = r.run.id.split('/').nth(1).unwrap_or_default();
        if !arms.iter().any(|(l, _, _)| *l == r.run.label) {
            arms.push((&r.run.label, folder, &r.run.method));
        }
    }
    let find = |arms: &[(&str, &str, &str)], name: &str| -> Result<Option<String>> {
        let hits: Vec<&str> = arms
            .iter()
            .filter(|(l, f, m)| *l == name || *f == name || *m == name)
            .map(|(l, _, _)| *l)
            .collect();
        match hits.as_slice() {
            [] => Ok(None),
            [one] => Ok(Some((*one).to_owned())),
            _ => bail!("--compare names {name:?}, which is several methods: {hits:?}"),
        }
    };
    let mut pairs = Vec::new();
    for (env, arms) in &labels {
        let mut add = |t: String, c: String| {
            pairs.push(Pair {
                env: (*env).to_owned(),
                treatment: t,
                control: c,
            })
        };
        if comparisons.is_empty()
            && let Some(c) = find(arms, baseline)?
        {
            for (l, _, _) in arms.iter().filter(|(l, _, _)| *l != c) {
                add((*l).to_owned(), c.clone());
            }
        }
        for cmp in comparisons {
            if let (Some(t), Some(c)) = (find(arms, &cmp.treatment)?, find(arms, &cmp.control)?) {
                add(t, c);
            }
        }
    }
    for cmp in comparisons {
        for name in [&cmp.treatment, &cmp.control] {
            let mut known = false;
            for arms in labels.values() {
                known |= find(arms, name)?.is_some();
            }
            if !known {
                bail!("--compare names {name:?}, which is no method of the experiment");
            }
        }
    }
    Ok(pairs)
}

/// One comparison's numbers before the correction.
struct Tested {
    pairs: usize,
    diff: f64,
    /// The difference in standard deviations of the per-seed differences.
    standardized: f64,
    boot: (f64, f64),
    welch_half: f64,
    welch_p: f64,
    paired_half: f64,
    paired_p: f64,
    detectable: f64,
}

/// The verdict of the plans: the treatment wins (or loses) where the Holm-corrected Welch p is
/// below [`ALPHA`] and the bootstrap interval excludes 0 on the same side; else the difference
/// is not detected at this power.
fn verdict(t: &Tested, holm_p: f64) -> &'static str {
    let significant = holm_p < ALPHA; // false for NaN: no test
    if !significant {
        "not detected"
    } else if t.diff > 0.0 && t.boot.0 > 0.0 {
        "treatment better"
    } else if t.diff < 0.0 && t.boot.1 < 0.0 {
        "treatment worse"
    } else {
        "not detected"
    }
}

/// The comparisons' table (markdown and CSV), Holm-corrected as one family of all its rows
/// (a row without a test yet counts in the family's size, as a p-value of 1 would).
fn write_comparisons(
    md: &mut String,
    envs: &BTreeMap<String, Vec<Method>>,
    pairs: &[Pair],
) -> Result<String> {
    let mut csv = String::from(
        "env,treatment,control,pairs,diff,standardized_diff,bootstrap_lo,bootstrap_hi,welch_ci95,welch_p,welch_p_holm,paired_ci95,paired_p,paired_p_holm,detectable_diff,verdict\n",
    );
    if pairs.is_empty() {
        return Ok(csv);
    }
    let scores = |env: &str, label: &str| {
        envs.get(env)
            .and_then(|ms| ms.iter().find(|m| m.label == label))
            .map(Method::scores)
            .unwrap_or_default()
    };
    let level = ALPHA / pairs.len() as f64;
    let tested: Vec<Tested> = pairs
        .iter()
        .map(|pair| {
            let (st, sc) = (
                scores(&pair.env, &pair.treatment),
                scores(&pair.env, &pair.control),
            );
            let (a, b): (Vec<f64>, Vec<f64>) = st
                .iter()
                .filter_map(|(seed, x)| sc.get(seed).map(|y| (*x, *y)))
                .unzip();
            let diffs: Vec<f64> = a.iter().zip(&b).map(|(x, y)| x - y).collect();
            let w = welch(&a, &b);
            let pt = paired_t(&a, &b);
            Tested {
                pairs: a.len(),
                diff: pt.diff,
                standardized: pt.diff / pt.sd,
                boot: bootstrap_mean_ci95(&diffs, BOOTSTRAP_RESAMPLES, BOOTSTRAP_SEED),
                welch_half: w.half_width,
                welch_p: w.p_value,
                paired_half: pt.half_width,
                paired_p: pt.p_value,
                detectable: paired_detectable_effect(a.len(), level, POWER) * pt.sd,
            }
        })
        .collect();
    let welch_holm = holm(&tested.iter().map(|t| t.welch_p).collect::<Vec<_>>());
    let paired_holm = holm(&tested.iter().map(|t| t.paired_p).collect::<Vec<_>>());
    write!(
        md,
        "\n## Comparisons, paired by seed\n\nDifference of the scores (treatment - control) over the seeds both have, also in standard deviations of the per-seed differences (sd): a paired bootstrap 95% interval ({BOOTSTRAP_RESAMPLES} resamples, seed {BOOTSTRAP_SEED}), Welch's t on the two arms' scores of those seeds and the paired t, each with its raw two-sided p and Holm's correction across the {m} comparisons of this table (a row without a test yet counts in the {m}). Detectable: the mean difference a paired t at the first Holm level ({ALPHA} / {m}) finds with {power:.0}% power, given the observed spread of the differences. Verdict: better or worse where the Holm-corrected Welch p is below {ALPHA} and the bootstrap interval excludes 0; else not detected at this power.\n\n| env | treatment | control | pairs | difference | sd | bootstrap 95% CI | Welch 95% CI | Welch p | Welch p (Holm) | paired 95% CI | paired p | paired p (Holm) | detectable | verdict |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
        m = pairs.len(),
        power = POWER * 100.0
    )?;
    for (i, (pair, r)) in pairs.iter().zip(&tested).enumerate() {
        let interval = |h: f64| cell(h, |h| format!("[{:+.1}, {:+.1}]", r.diff - h, r.diff + h));
        let boot = cell(r.boot.0, |lo| format!("[{lo:+.1}, {:+.1}]", r.boot.1));
        let standardized = cell(r.standardized, |x| format!("{x:+.2}"));
        let verdict = verdict(r, welch_holm[i]);
        writeln!(
            md,
            "| {} | {} | {} | {} | {} | {standardized} | {boot} | {} | {} | {} | {} | {} | {} | {} | {verdict} |",
            pair.env,
            pair.treatment,
            pair.control,
            r.pairs,
            cell(r.diff, |x| format!("{x:+.1}")),
            interval(r.welch_half),
            p(r.welch_p),
            p(welch_holm[i]),
            interval(r.paired_half),
            p(r.paired_p),
            p(paired_holm[i]),
            cell(r.detectable, |x| format!("{x:.1}")),
        )?;
        writeln!(
            csv,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{verdict}",
            pair.env,
            pair.treatment,
            pair.control,
            r.pairs,
            r.diff,
            r.standardized,
            r.boot.0,
            r.boot.1,
            r.welch_half,
            r.welch_p,
            welch_holm[i],
            r.paired_half,
            r.paired_p,
            paired_holm[i],
            r.detectable
        )?;
    }
    Ok(csv)
}

/// A run's diagnostics after the switch: the means over its advised episodes (advisor version
/// 1 or more) of the advisor share, the mean accepted index and the argmax share, and the
/// argmax share over the first and the last tenth of those episodes.
#[derive(Clone, Copy)]
struct Diagnostics {
    episodes: usize,
    advisor_share: f64,
    accepted_index: f64,
    argmax_share: f64,
    argmax_first_tenth: f64,
    argmax_last_tenth: f64,
}

/// The mean of `xs` (NaN for none).
fn mean_of(xs: impl Iterator<Item = f64>) -> f64 {
    mean_var(&xs.collect::<Vec<_>>()).0
}

/// `None` for a run with no episode after a switch, or whose advisor never acted (st-reset).
fn diagnostics(episodes: &[EpisodeRow]) -> Option<Diagnostics> {
    let advised: Vec<&EpisodeRow> = episodes.iter().filter(|e| e.advisor_version >= 1).collect();
    if advised.iter().all(|e| e.advisor_share == 0.0) {
        return None;
    }
    let tenth = advised.len().div_ceil(10);
    let argmax = |rows: &[&EpisodeRow]| mean_of(rows.iter().filter_map(|e| e.argmax_share));
    Some(Diagnostics {
        episodes: advised.len(),
        advisor_share: mean_of(advised.iter().map(|e| e.advisor_share)),
        accepted_index: mean_of(advised.iter().filter_map(|e| e.mean_accepted_index)),
        argmax_share: argmax(&advised),
        argmax_first_tenth: argmax(&advised[..tenth]),
        argmax_last_tenth: argmax(&advised[advised.len() - tenth..]),
    })
}

/// The diagnostics table (markdown and CSV, one row per run) of the methods that take advice.
fn write_diagnostics(md: &mut String, envs: &BTreeMap<String, Vec<Method>>) -> Result<String> {
    let mut csv = String::from(
        "env,method,seed,advised_episodes,advisor_share,mean_accepted_index,argmax_share,argmax_share_first_tenth,argmax_share_last_tenth\n",
    );
    let mut rows = Vec::new();
    for (env, methods) in envs {
        for m in methods {
            let per_run: Vec<(u64, Diagnostics)> = m
                .runs
                .iter()
                .filter_map(|r| diagnostics(&r.episodes).map(|d| (r.seed, d)))
                .collect();
            if per_run.is_empty() {
                continue;
            }
            for (seed, d) in &per_run {
                writeln!(
                    csv,
                    "{env},{},{seed},{},{},{},{},{},{}",
                    m.label,
                    d.episodes,
                    d.advisor_share,
                    d.accepted_index,
                    d.argmax_share,
                    d.argmax_first_tenth,
                    d.argmax_last_tenth
                )?;
            }
            let across = |f: fn(&Diagnostics) -> f64| {
                let xs: Vec<f64> = per_run
                    .iter()
                    .map(|(_, d)| f(d))
                    .filter(|x| x.is_finite())
                    .collect();
                let (mean, half) = mean_ci95(&xs);
                fmt_ci_digits(mean, half, 3)
            };
            rows.push(format!(
                "| {env} | {} | {} | {} | {} | {} | {} | {} |",
                m.label,
                per_run.len(),
                across(|d| d.advisor_share),
                across(|d| d.accepted_index),
                across(|d| d.argmax_share),
                across(|d| d.argmax_first_tenth),
                across(|d| d.argmax_last_tenth),
            ));
        }
    }
    if !rows.is_empty() {
        write!(
            md,
            "\n## Intersection diagnostics after the switch\n\nPer run, the mean over its advised episodes (advisor version 1 or more) of each episode's advisor share, mean accepted index and argmax share (the share of accepted candidates that had the highest learner density of their N; docs/ALGORITHMS.md), and the argmax share over the first and the last tenth of those episodes; then the mean across runs with its 95% interval.\n\n| env | method | runs | advisor share | mean accepted index | argmax share | argmax, first tenth | argmax, last tenth |\n|---|---|---|---|---|---|---|---|\n"
        )?;
        for r in rows {
            writeln!(md, "{r}")?;
        }
    }
    Ok(csv)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode(advisor_version: u32, argmax: Option<f64>, index: Option<f64>) -> EpisodeRow {
        EpisodeRow {
            episode: 0,
            step: 0,
            episode_return: 0.0,
            length: 1,
            wall_s: 0.0,
            advisor_share: if advisor_version > 0 { 1.0 } else { 0.0 },
            mean_accepted_index: index,
            advisor_version,
            learner: 0,
            argmax_share: argmax,
            terminated: false,
            truncated: false,
        }
    }

    #[test]
    fn a_score_is_the_mean_of_the_last_evaluations() {
        let run = EvalRun {
            seed: 0,
            returns: vec![1.0, 2.0, 3.0, 4.0, 8.0],
            due_steps: vec![],
            episodes: vec![],
        };
        assert_eq!(run.score(), Some(5.0));
        let short = EvalRun {
            returns: vec![1.0, 2.0],
            ..run
        };
        assert_eq!(short.score(), None);
    }

    #[test]
    fn diagnostics_count_only_advised_episodes() {
        // Two unadvised episodes, then 20 advised: argmax 0 in the first 10, 1 in the last 10.
        let mut eps = vec![episode(0, None, None), episode(0, None, None)];
        eps.extend(
            (0..20).map(|i| episode(1, Some(if i < 10 { 0.0 } else { 1.0 }), Some(i as f64))),
        );
        let d = diagnostics(&eps).unwrap();
        assert_eq!(d.episodes, 20);
        assert_eq!(d.advisor_share, 1.0);
        assert_eq!(d.accepted_index, 9.5);
        assert_eq!(d.argmax_share, 0.5);
        assert_eq!((d.argmax_first_tenth, d.argmax_last_tenth), (0.0, 1.0));
        assert!(diagnostics(&eps[..2]).is_none());
        // A reset without advice (st-reset): after the switch, but the advisor never acts.
        let mut reset = episode(1, None, None);
        reset.advisor_share = 0.0;
        assert!(diagnostics(&[episode(0, None, None), reset]).is_none());
    }

    #[test]
    fn comparisons_parse() {
        let c: Comparison = "st-pi_I20_N4096:sac".parse().unwrap();
        assert_eq!(
            (c.treatment.as_str(), c.control.as_str()),
            ("st-pi_I20_N4096", "sac")
        );
        assert!("st-pi".parse::<Comparison>().is_err());
        assert!(":sac".parse::<Comparison>().is_err());
    }
}
