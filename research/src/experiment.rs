//! `selftransfer experiment SPEC.toml`: a grid of environments x methods x parameter variations
//! x seeds, run as parallel `selftransfer train` processes, one run folder each, resumable, with
//! a manifest recording the exact command, git revision and resolved configuration of every run.
//!
//! A spec looks like this (see experiments/*.toml):
//!
//! ```toml
//! name = "pendulum"
//! envs = ["pendulum"]
//! seeds = [0, 1, 2, 3, 4]
//! steps = 20000
//! preset = "sb3"
//! threads = 1
//! args = { checkpoint-every-steps = 5000 }   # flags of every run
//!
//! [env_args.hopper]                          # flags of one environment's runs
//! steps = 30000
//!
//! [[method]]
//! method = "st-ppr"
//! advisor-episodes = 20
//! psi = [0.1, 0.2]                           # an array is a grid axis: one variant per value
//! envs = ["pendulum"]                        # optional: only these environments
//! ```
//!
//! Keys are `selftransfer train` flags without the leading `--`; `true` passes a switch. A
//! variant's label is the method and its flags (`st-ppr I=20 psi=0.1`) unless `label` is set.

use std::collections::VecDeque;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

use selftransfer_learner::config::TrainConfig;

mod spec;

pub use spec::{ExperimentSpec, MethodSpec, PlannedRun};

/// Where a run stands on disk.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RunStatus {
    Pending,
    Running,
    Done,
    Failed,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ManifestRun {
    #[serde(flatten)]
    pub run: PlannedRun,
    /// The exact command line of the run's last start.
    pub command: Vec<String>,
    pub status: RunStatus,
    #[serde(default)]
    pub exit_code: Option<i32>,
    #[serde(default)]
    pub wall_s: Option<f64>,
    #[serde(default)]
    pub summary: Option<serde_json::Value>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Manifest {
    pub name: String,
    pub description: String,
    /// The spec, verbatim.
    pub spec: String,
    pub git_revision: String,
    pub binary_version: String,
    pub jobs: usize,
    pub started_unix_s: u64,
    pub updated_unix_s: u64,
    pub runs: Vec<ManifestRun>,
}

impl Manifest {
    /// The labels of the experiment's methods, each once, in the spec's order: a label's place
    /// is its colour in every panel and figure.
    pub fn labels(&self) -> Vec<&str> {
        let mut labels: Vec<&str> = Vec::new();
        for r in &self.runs {
            if !labels.contains(&r.run.label.as_str()) {
                labels.push(&r.run.label);
            }
        }
        labels
    }

    pub fn load(dir: &Path) -> Result<Self> {
        let path = dir.join("manifest.json");
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("reading {}", path.display()))?;
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
    }

    fn save(&mut self, dir: &Path) -> Result<()> {
        self.updated_unix_s = unix_now();
        let text = serde_json::to_string_pretty(self)?;
        let path = dir.join("manifest.json");
        selftransfer_policy::io::write_atomic(&path, text.as_bytes())
            .with_context(|| format!("writing {}", path.display()))
    }
}

fn unix_now() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0)
}

/// `git describe`-like revision of the working tree the binary runs from (`+dirty` when it has
/// uncommitted changes), or "unknown" outside a git checkout.
fn git_revision() -> String {
    let out = |args: &[&str]| {
        Command::new("git")
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned())
    };
    match out(&["rev-parse", "HEAD"]) {
        Some(rev) => {
            let dirty = out(&["status", "--porcelain", "--untracked-files=no"])
                .is_some_and(|s| !s.is_empty());
            if dirty { format!("{rev}+dirty") } else { rev }
        }
        None => "unknown".into(),
    }
}

pub struct ExperimentOptions {
    pub out: PathBuf,
    pub jobs: usize,
    pub dry_run: bool,
    pub progress: bool,
}

/// What a finished experiment did.
#[derive(Debug, Serialize)]
pub struct ExperimentSummary {
    pub runs: usize,
    pub skipped: usize,
    pub finished: usize,
    pub failed: Vec<String>,
    pub wall_s: f64,
    pub out: String,
}

/// Steps the run had reached: the `step` column of the last row of its metrics.csv.
fn steps_done(run_dir: &Path) -> u64 {
    let Ok(mut f) = std::fs::File::open(run_dir.join("metrics.csv")) else {
        return 0;
    };
    let len = f.metadata().map(|m| m.len()).unwrap_or(0);
    let _ = f.seek(SeekFrom::Start(len.saturating_sub(4096)));
    let mut tail = String::new();
    if f.read_to_string(&mut tail).is_err() {
        return 0;
    }
    tail.lines()
        .rev()
        .find_map(|l| l.split(',').nth(1)?.parse().ok())
        .unwrap_or(0)
}

/// Whether the run folder holds a checkpoint to resume from (a DPD run keeps one per learner).
fn has_checkpoint(run_dir: &Path) -> bool {
    ["checkpoints", "learner-0/checkpoints"]
        .iter()
        .any(|d| selftransfer_sac::checkpoint::latest(&run_dir.join(d)).is_some())
}

/// A run is finished once its summary is on disk (written by the runner after a clean exit).
fn is_done(run_dir: &Path) -> bool {
    run_dir.join("summary.json").is_file()
}

struct Running {
    index: usize,
    child: Child,
    started: Instant,
    base_steps: u64,
}

pub fn run(spec_path: &Path, opts: &ExperimentOptions) -> Result<ExperimentSummary> {
    let spec_text = std::fs::read_to_string(spec_path)
        .with_context(|| format!("reading {}", spec_path.display()))?;
    let spec = ExperimentSpec::load(spec_path)?;
    let planned = spec.plan()?;
    let out = &opts.out;
    if opts.dry_run {
        return Ok(print_plan(&planned, out));
    }
    let mut manifest = open_manifest(&spec, spec_text, &planned, out, opts.jobs)?;
    let exe = std::env::current_exe().context("locating the selftransfer binary")?;
    manifest.save(out)?;

    let total_steps: u64 = planned.iter().map(|r| r.config.steps).sum();
    let skipped = manifest
        .runs
        .iter()
        .filter(|r| r.status == RunStatus::Done)
        .count();
    let done_steps: u64 = manifest
        .runs
        .iter()
        .filter(|r| r.status == RunStatus::Done)
        .map(|r| r.run.config.steps)
        .sum();
    let bar = selftransfer_learner::train::steps_bar(total_steps - done_steps, opts.progress);
    let started = Instant::now();
    let mut queue = seed_major_queue(&spec, &manifest);
    let mut running: Vec<Running> = Vec::new();
    let mut tally = Tally::default();
    loop {
        while running.len() < opts.jobs.max(1)
            && let Some(i) = queue.pop_front()
        {
            running.push(start_run(&mut manifest.runs[i], i, out, &exe)?);
            manifest.save(out)?;
        }
        if running.is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(500));
        collect_ended(&mut running, &mut manifest, out, &bar, &mut tally)?;
        show_progress(&bar, &running, &manifest, out, &tally, skipped);
    }
    bar.finish_and_clear();
    Ok(ExperimentSummary {
        runs: manifest.runs.len(),
        skipped,
        finished: tally.finished,
        failed: tally.failed,
        wall_s: started.elapsed().as_secs_f64(),
        out: out.display().to_string(),
    })
}

/// `--dry-run`: prints each planned run's command line and starts nothing.
fn print_plan(planned: &[PlannedRun], out: &Path) -> ExperimentSummary {
    for r in planned {
        println!(
            "{}: selftransfer {} {}",
            r.id,
            r.subcommand,
            r.args.join(" ")
        );
    }
    ExperimentSummary {
        runs: planned.len(),
        skipped: 0,
        finished: 0,
        failed: vec![],
        wall_s: 0.0,
        out: out.display().to_string(),
    }
}

/// The runs still to do, seed-major: an experiment stopped early still has every method at its
/// first seeds.
fn seed_major_queue(spec: &ExperimentSpec, manifest: &Manifest) -> VecDeque<usize> {
    let mut order: Vec<usize> = (0..manifest.runs.len())
        .filter(|&i| manifest.runs[i].status != RunStatus::Done)
        .collect();
    order.sort_by_key(|&i| {
        spec.seeds
            .iter()
            .position(|&s| s == manifest.runs[i].run.seed)
    });
    order.into()
}

/// The runs this invocation ended: how many finished, which failed, and the steps they made.
#[derive(Default)]
struct Tally {
    finished: usize,
    failed: Vec<String>,
    finished_steps: u64,
}

/// Books every run whose process has ended, and saves the manifest after each.
fn collect_ended(
    running: &mut Vec<Running>,
    manifest: &mut Manifest,
    out: &Path,
    bar: &indicatif::ProgressBar,
    tally: &mut Tally,
) -> Result<()> {
    let mut k = 0;
    while k < running.len() {
        let Some(status) = running[k].child.try_wait()? else {
            k += 1;
            continue;
        };
        let job = running.swap_remove(k);
        let r = &mut manifest.runs[job.index];
        if collect_run(r, &job, status, out, bar)? {
            tally.finished += 1;
        } else {
            tally.failed.push(r.run.id.clone());
        }
        tally.finished_steps += r.run.config.steps - job.base_steps;
        manifest.save(out)?;
    }
    Ok(())
}

/// The bar at the steps of the ended runs and those the running ones have made so far.
fn show_progress(
    bar: &indicatif::ProgressBar,
    running: &[Running],
    manifest: &Manifest,
    out: &Path,
    tally: &Tally,
    skipped: usize,
) {
    let live: u64 = running
        .iter()
        .map(|j| steps_done(&out.join(&manifest.runs[j.index].run.id)).saturating_sub(j.base_steps))
        .sum();
    bar.set_position(tally.finished_steps + live);
    bar.set_message(format!(
        "runs {}/{} done, {} running, {} failed",
        tally.finished + skipped,
        manifest.runs.len(),
        running.len(),
        tally.failed.len()
    ));
}

/// The experiment folder's manifest for `planned` (created, or checked against the one there:
/// the same experiment, and every run folder on disk with the spec's configuration), saved.
fn open_manifest(
    spec: &ExperimentSpec,
    spec_text: String,
    planned: &[PlannedRun],
    out: &Path,
    jobs: usize,
) -> Result<Manifest> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let previous = Manifest::load(out).ok();
    if let Some(old) = &previous
        && old.name != spec.name
    {
        bail!(
            "{} holds experiment {:?}, not {:?}: choose another --out",
            out.display(),
            old.name,
            spec.name
        );
    }
    let mut manifest = Manifest {
        name: spec.name.clone(),
        description: spec.description.clone(),
        spec: spec_text,
        git_revision: git_revision(),
        binary_version: env!("CARGO_PKG_VERSION").into(),
        jobs,
        started_unix_s: unix_now(),
        updated_unix_s: 0,
        runs: Vec::new(),
    };
    // A run folder already on disk must hold the same configuration (its step budget may grow).
    for r in planned {
        let dir = out.join(&r.id);
        if let Ok(existing) = TrainConfig::load(&dir.join("config.toml")) {
            let mut a = existing.clone();
            a.steps = r.config.steps;
            if a != r.config {
                bail!(
                    "{} holds a run with another configuration than the spec's; move it away or restore the spec",
                    dir.display()
                );
            }
            // A larger budget than the finished run's: it resumes from its last checkpoint.
            if is_done(&dir) && existing.steps < r.config.steps {
                std::fs::remove_file(dir.join("summary.json"))?;
            }
        }
        let summary = std::fs::read_to_string(dir.join("summary.json"))
            .ok()
            .and_then(|s| serde_json::from_str(&s).ok());
        let status = if is_done(&dir) {
            RunStatus::Done
        } else {
            RunStatus::Pending
        };
        // A finished run keeps the record of the invocation that ran it.
        let earlier = previous
            .as_ref()
            .and_then(|m| m.runs.iter().find(|x| x.run.id == r.id))
            .filter(|_| status == RunStatus::Done);
        manifest.runs.push(ManifestRun {
            run: r.clone(),
            command: earlier.map(|e| e.command.clone()).unwrap_or_default(),
            status,
            exit_code: earlier.and_then(|e| e.exit_code),
            wall_s: earlier.and_then(|e| e.wall_s),
            summary,
        });
    }
    manifest.save(out)?;
    Ok(manifest)
}

/// Starts run `index` of the manifest as a child `selftransfer` process (resuming it from its
/// checkpoint when it has one), its stdout the run's partial summary, its stderr `train.log`.
fn start_run(r: &mut ManifestRun, index: usize, out: &Path, exe: &Path) -> Result<Running> {
    let dir = out.join(&r.run.id);
    let resume = has_checkpoint(&dir);
    if !resume && dir.exists() {
        // Interrupted before its first checkpoint: start it again from nothing.
        std::fs::remove_dir_all(&dir).with_context(|| format!("clearing {}", dir.display()))?;
    }
    std::fs::create_dir_all(&dir)?;
    let mut command = vec![exe.display().to_string(), r.run.subcommand.clone()];
    if resume {
        command.extend([
            "--resume".into(),
            dir.display().to_string(),
            "--steps".into(),
            r.run.config.steps.to_string(),
        ]);
    } else {
        command.extend(r.run.args.iter().cloned());
        command.extend(["--out".into(), dir.display().to_string()]);
    }
    command.push("--json".into());
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(dir.join("train.log"))?;
    {
        use std::io::Write as _;
        writeln!(
            log,
            "# selftransfer experiment, at unix time {}, runs: {}",
            unix_now(),
            command.join(" ")
        )?;
    }
    let stdout = std::fs::File::create(dir.join("summary.json.partial"))?;
    let child = Command::new(&command[0])
        .args(&command[1..])
        .stdin(Stdio::null())
        .stdout(stdout)
        .stderr(log)
        .spawn()
        .with_context(|| format!("starting {}", r.run.id))?;
    r.command = command;
    r.status = RunStatus::Running;
    Ok(Running {
        index,
        child,
        started: Instant::now(),
        base_steps: if resume { steps_done(&dir) } else { 0 },
    })
}

/// Books a run whose process ended: done (its summary written atomically) when it exited
/// cleanly with a summary, else failed (said on the progress bar). True when done.
fn collect_run(
    r: &mut ManifestRun,
    job: &Running,
    status: std::process::ExitStatus,
    out: &Path,
    bar: &indicatif::ProgressBar,
) -> Result<bool> {
    let dir = out.join(&r.run.id);
    r.exit_code = status.code();
    r.wall_s = Some(job.started.elapsed().as_secs_f64());
    let summary = std::fs::read_to_string(dir.join("summary.json.partial"))
        .ok()
        .and_then(|s| serde_json::from_str::<serde_json::Value>(&s).ok());
    match (status.success(), summary) {
        (true, Some(summary)) => {
            selftransfer_policy::io::write_atomic(
                &dir.join("summary.json"),
                serde_json::to_string_pretty(&summary)?.as_bytes(),
            )?;
            std::fs::remove_file(dir.join("summary.json.partial"))?;
            r.summary = Some(summary);
            r.status = RunStatus::Done;
            Ok(true)
        }
        _ => {
            r.status = RunStatus::Failed;
            bar.println(format!(
                "run {} failed ({status}); its log: {}",
                r.run.id,
                dir.join("train.log").display()
            ));
            Ok(false)
        }
    }
}

#[cfg(test)]
mod tests;
