//! `selftransfer plot`: mean learning curves of several runs, grouped by method, with 95%
//! confidence bands across seeds.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

use crate::config::TrainConfig;
use crate::metrics::{EpisodeRow, read_rows};
use crate::plot::{Band, Panel, figure, moving_average};
use crate::stats::mean_ci95;

pub fn run(runs: &[PathBuf], out: &Path, window: usize, title: Option<&str>) -> Result<()> {
    // (env, method) -> per-seed smoothed returns; plus the switch episodes.
    let mut groups: BTreeMap<String, Vec<Vec<f64>>> = BTreeMap::new();
    let mut markers = Vec::new();
    let mut envs = std::collections::BTreeSet::new();
    for run in runs {
        let cfg = TrainConfig::load(&run.join("config.toml"))?;
        let rows: Vec<EpisodeRow> = read_rows(&run.join("metrics.csv"))?;
        let returns: Vec<f64> = rows.iter().map(|r| r.episode_return).collect();
        if cfg.method.intersection().is_some() && cfg.advisor.is_none() {
            let switch = cfg.self_transfer.advisor_episodes as f64 + 0.5;
            if !markers.contains(&switch) {
                markers.push(switch);
            }
        }
        envs.insert(cfg.env.clone());
        groups
            .entry(cfg.method.name().to_owned())
            .or_default()
            .push(moving_average(&returns, window));
    }
    if groups.is_empty() {
        bail!("no runs given");
    }
    let mut table = String::from("method,episode,mean_return,ci95_half_width,seeds\n");
    let mut curves = Vec::new();
    for (color, (label, seeds)) in groups.iter().enumerate() {
        let episodes = seeds.iter().map(Vec::len).min().unwrap_or(0);
        let (mut mean, mut half_width) = (Vec::new(), Vec::new());
        for e in 0..episodes {
            let xs: Vec<f64> = seeds.iter().map(|s| s[e]).collect();
            let (m, h) = mean_ci95(&xs);
            table.push_str(&format!("{label},{},{m},{h},{}\n", e + 1, xs.len()));
            mean.push(m);
            half_width.push(h);
        }
        curves.push(Band {
            label: label.clone(),
            color,
            x0: 1.0,
            dx: 1.0,
            mean,
            half_width,
            seeds: seeds.len(),
        });
    }
    let env_names: Vec<_> = envs.into_iter().collect();
    let title = title
        .map(str::to_owned)
        .unwrap_or_else(|| format!("{}: mean return over seeds", env_names.join(", ")));
    let caption = format!(
        "Shaded: 95% Student-t confidence interval of the mean across seeds. Each run's returns are smoothed by a moving mean over {window} episodes. Dashed: the Self-Transfer switch."
    );
    let panel = Panel {
        title: String::new(),
        x_desc: "episode".into(),
        y_desc: "episode return".into(),
        bands: curves,
        markers: markers.into_iter().map(|m| (m, 7)).collect(),
        zero_line: false,
    };
    if out.extension().is_none_or(|e| e != "png") {
        bail!("--out must name a .png file (an .svg is written beside it)");
    }
    figure(&out.with_extension(""), &title, &caption, &[panel])
        .with_context(|| format!("writing {}", out.display()))?;
    selftransfer_policy::io::write_atomic(&out.with_extension("csv"), table.as_bytes())?;
    Ok(())
}
