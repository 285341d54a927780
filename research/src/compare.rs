//! `selftransfer plot`: mean learning curves of several runs, grouped by method, with 95%
//! confidence bands across seeds.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

use crate::stats::mean_ci95;
use selftransfer_learner::config::TrainConfig;
use selftransfer_learner::files::{EpisodeRow, read_rows};
use selftransfer_render::chart::{Band, Panel, figure, moving_average};

/// What a run-folder plot's x axis counts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum XAxis {
    /// Episodes (every seed's k-th episode averaged together).
    Episodes,
    /// Environment steps (each seed's latest finished episode at each step): the fair axis
    /// where episode lengths differ, as on the locomotion tasks.
    Steps,
}

/// Points on the steps axis.
const STEP_POINTS: usize = 200;

/// One run's smoothed returns and the steps at which its episodes ended.
struct Curve {
    smoothed: Vec<f64>,
    steps: Vec<u64>,
}

impl Curve {
    /// The smoothed return of the latest episode finished by step `x` (None before the first).
    fn at_step(&self, x: f64) -> Option<f64> {
        match self.steps.partition_point(|&s| s as f64 <= x) {
            0 => None,
            ended => Some(self.smoothed[ended - 1]),
        }
    }
}

/// The runs read for the plot: per method, its seeds' curves; the switch in episodes and in
/// steps; and the environments named.
struct Loaded {
    groups: BTreeMap<String, Vec<Curve>>,
    switch_episodes: Vec<f64>,
    switch_steps: Vec<f64>,
    envs: BTreeSet<String>,
}

pub fn run(
    runs: &[PathBuf],
    out: &Path,
    window: usize,
    x_axis: XAxis,
    title: Option<&str>,
) -> Result<()> {
    if out.extension().is_none_or(|e| e != "png") {
        bail!("--out must name a .png file (an .svg is written beside it)");
    }
    let loaded = load_runs(runs, window)?;
    let (curves, table) = mean_curves(&loaded.groups, x_axis);
    let env_names: Vec<_> = loaded.envs.iter().cloned().collect();
    let title = title
        .map(str::to_owned)
        .unwrap_or_else(|| format!("{}: mean return over seeds", env_names.join(", ")));
    let (panel, caption) = panel_and_caption(curves, &loaded, window, x_axis);
    figure(&out.with_extension(""), &title, &caption, &[panel])
        .with_context(|| format!("writing {}", out.display()))?;
    selftransfer_policy::io::write_atomic(&out.with_extension("csv"), table.as_bytes())?;
    Ok(())
}

/// Reads each run's config and metrics into its method's group.
fn load_runs(runs: &[PathBuf], window: usize) -> Result<Loaded> {
    let mut loaded = Loaded {
        groups: BTreeMap::new(),
        switch_episodes: Vec::new(),
        switch_steps: Vec::new(),
        envs: BTreeSet::new(),
    };
    for run in runs {
        let cfg = TrainConfig::load(&run.join("config.toml"))?;
        let rows: Vec<EpisodeRow> = read_rows(&run.join("metrics.csv"))?;
        if rows.is_empty() {
            bail!("{} has no finished episode", run.display());
        }
        let returns: Vec<f64> = rows.iter().map(|r| r.episode_return).collect();
        if cfg.method.self_transfers() && cfg.advisor.is_none() {
            let switch = cfg.self_transfer.advisor_episodes;
            let episode = switch as f64 + 0.5;
            if !loaded.switch_episodes.contains(&episode) {
                loaded.switch_episodes.push(episode);
            }
            if let Some(row) = (switch as usize).checked_sub(1).and_then(|i| rows.get(i)) {
                loaded.switch_steps.push(row.step as f64);
            }
        }
        loaded.envs.insert(cfg.env.clone());
        loaded
            .groups
            .entry(cfg.method.name().to_owned())
            .or_default()
            .push(Curve {
                smoothed: moving_average(&returns, window),
                steps: rows.iter().map(|r| r.step).collect(),
            });
    }
    if loaded.groups.is_empty() {
        bail!("no runs given");
    }
    Ok(loaded)
}

/// Per method, the mean curve with its band, and the CSV table of every point.
fn mean_curves(groups: &BTreeMap<String, Vec<Curve>>, x_axis: XAxis) -> (Vec<Band>, String) {
    let x_name = match x_axis {
        XAxis::Episodes => "episode",
        XAxis::Steps => "step",
    };
    let mut table = format!("method,{x_name},mean_return,ci95_half_width,seeds\n");
    let mut curves = Vec::new();
    for (color, (label, seeds)) in groups.iter().enumerate() {
        let (x0, dx, columns) = match x_axis {
            XAxis::Episodes => episode_columns(seeds),
            XAxis::Steps => step_columns(seeds),
        };
        let (mut mean, mut half_width) = (Vec::new(), Vec::new());
        for (i, xs) in columns.iter().enumerate() {
            let (m, h) = mean_ci95(xs);
            let x = x0 + i as f64 * dx;
            table.push_str(&format!("{label},{x},{m},{h},{}\n", xs.len()));
            mean.push(m);
            half_width.push(h);
        }
        curves.push(Band {
            label: label.clone(),
            color,
            x0,
            dx,
            mean,
            half_width,
            seeds: seeds.len(),
        });
    }
    (curves, table)
}

/// The episodes axis (x0, dx) and, per episode that every seed reached, every seed's value.
fn episode_columns(seeds: &[Curve]) -> (f64, f64, Vec<Vec<f64>>) {
    let episodes = seeds.iter().map(|s| s.smoothed.len()).min().unwrap_or(0);
    let columns = (0..episodes)
        .map(|e| seeds.iter().map(|s| s.smoothed[e]).collect())
        .collect();
    (1.0, 1.0, columns)
}

/// The steps axis (x0, dx) and, per point, every seed's value there: from the step at which
/// every seed has finished an episode to the step that every seed reached.
fn step_columns(seeds: &[Curve]) -> (f64, f64, Vec<Vec<f64>>) {
    let first = seeds.iter().map(|s| s.steps[0]).max().unwrap_or(0) as f64;
    let last = seeds.iter().filter_map(|s| s.steps.last()).min().copied();
    let last = last.unwrap_or(0) as f64;
    let span = (last - first).max(0.0);
    let (dx, points) = if span >= (STEP_POINTS - 1) as f64 {
        (span / (STEP_POINTS - 1) as f64, STEP_POINTS)
    } else {
        (1.0, span as usize + 1)
    };
    let columns = (0..points)
        .map(|i| {
            let x = first + i as f64 * dx;
            seeds.iter().filter_map(|s| s.at_step(x)).collect()
        })
        .collect();
    (first, dx, columns)
}

/// The one panel, with the switch markers of its axis, and the figure's caption.
fn panel_and_caption(
    curves: Vec<Band>,
    loaded: &Loaded,
    window: usize,
    x_axis: XAxis,
) -> (Panel, String) {
    let (x_desc, at, markers) = match x_axis {
        XAxis::Episodes => ("episode", "", loaded.switch_episodes.clone()),
        XAxis::Steps => {
            let mean = |xs: &[f64]| xs.iter().sum::<f64>() / xs.len() as f64;
            let markers = if loaded.switch_steps.is_empty() {
                vec![]
            } else {
                vec![mean(&loaded.switch_steps)]
            };
            (
                "environment steps",
                " At each step, each run's smoothed return of its latest finished episode.",
                markers,
            )
        }
    };
    let dashed = match (markers.is_empty(), x_axis) {
        (true, _) => "",
        (false, XAxis::Episodes) => " Dashed: the Self-Transfer switch.",
        (false, XAxis::Steps) => " Dashed: the Self-Transfer switch (mean step).",
    };
    let caption = format!(
        "Shaded: 95% Student-t confidence interval of the mean across seeds. Each run's returns are smoothed by a moving mean over {window} episodes.{at}{dashed}"
    );
    let panel = Panel {
        title: String::new(),
        x_desc: x_desc.into(),
        y_desc: "episode return".into(),
        bands: curves,
        markers: markers.into_iter().map(|m| (m, 7)).collect(),
        zero_line: false,
    };
    (panel, caption)
}
