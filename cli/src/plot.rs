//! `selftransfer plot`: an experiment's figures and table, or run folders side by side.

use std::path::PathBuf;

use anyhow::{Context, Result};
use selftransfer_research::{compare, figures};

#[derive(clap::Args)]
pub struct Args {
    /// An experiment folder, or run folders (each with config.toml and metrics.csv).
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// Where to write: a folder for an experiment (default EXPERIMENT_DIR/figures), a
    /// .png file for run folders (an .svg and a .csv are written beside it).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Moving-mean window over episodes, applied to each run before averaging (default:
    /// 5 for run folders; a twentieth of the episodes, 1 to 50, per experiment env).
    #[arg(long)]
    window: Option<usize>,
    /// The method the gains are measured against (experiments).
    #[arg(long, default_value = "sac")]
    baseline: String,
    /// A comparison of the evaluation report, TREATMENT:CONTROL (a method's label or folder
    /// name, e.g. `st-pi_I20_N4096:sac`), paired by seed; repeat it for several, which are
    /// Holm-corrected together (default: every method against --baseline).
    #[arg(long = "compare", value_name = "TREATMENT:CONTROL")]
    comparisons: Vec<figures::Comparison>,
    /// Another experiment folder whose comparisons (the same --compare, names matched by
    /// label, folder or method) join the evaluation report's table and its Holm family, as
    /// a plan that corrects across environments asks (repeatable).
    #[arg(long, value_name = "EXPERIMENT_DIR")]
    family: Vec<PathBuf>,
    /// Also plot an experiment's unfinished runs (by default only finished runs count).
    #[arg(long)]
    include_unfinished: bool,
    /// The figure's title (default: the run folders' names).
    #[arg(long)]
    title: Option<String>,
    /// The x axis of a run-folder plot: `episodes`, or `steps` (fair where episode
    /// lengths differ, as on the locomotion tasks).
    #[arg(long, value_enum, default_value = "episodes")]
    x: compare::XAxis,
}

pub fn run(a: Args) -> Result<()> {
    if let [dir] = a.runs.as_slice()
        && dir.join("manifest.json").is_file()
    {
        let opts = figures::PlotOptions {
            out: a.out.unwrap_or_else(|| dir.join("figures")),
            window: a.window,
            baseline: a.baseline,
            include_unfinished: a.include_unfinished,
            comparisons: a.comparisons,
            family: a.family,
        };
        let written = figures::run(dir, &opts)?;
        print!("{}", written.summary_markdown);
        for f in written.files {
            eprintln!("wrote {}", f.display());
        }
    } else {
        let out = a
            .out
            .context("--out is required when plotting run folders")?;
        compare::run(
            &a.runs,
            &out,
            a.window.unwrap_or(5).max(1),
            a.x,
            a.title.as_deref(),
        )?;
        println!("{}", out.display());
    }
    Ok(())
}
