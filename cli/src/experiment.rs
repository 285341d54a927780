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

use std::collections::BTreeMap;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Parser;
use serde::{Deserialize, Serialize};

use crate::config::{TrainArgs, TrainConfig};

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentSpec {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub envs: Vec<String>,
    pub seeds: Vec<u64>,
    pub steps: u64,
    #[serde(default = "default_preset")]
    pub preset: String,
    /// libtorch threads per run (the runner's default `--jobs` is cores / threads).
    #[serde(default = "default_threads")]
    pub threads: usize,
    /// Flags of every run.
    #[serde(default)]
    pub args: toml::Table,
    /// Flags of one environment's runs (they override `args`; a method's own flags override
    /// these).
    #[serde(default)]
    pub env_args: BTreeMap<String, toml::Table>,
    #[serde(rename = "method")]
    pub methods: Vec<MethodSpec>,
}

fn default_preset() -> String {
    "sb3".into()
}

fn default_threads() -> usize {
    1
}

fn default_command() -> String {
    "train".into()
}

#[derive(Clone, Debug, Deserialize)]
pub struct MethodSpec {
    pub method: String,
    #[serde(default)]
    pub label: Option<String>,
    /// Only these environments (default: all of the spec's).
    #[serde(default)]
    pub envs: Option<Vec<String>>,
    /// How each run is made: "train" (embedded, the default) or "cluster" (the services on
    /// loopback ports: `selftransfer cluster`, which also takes `actors` and `envs-per-actor`).
    #[serde(default = "default_command")]
    pub command: String,
    /// `train` flags; array values are grid axes.
    #[serde(flatten)]
    pub args: toml::Table,
}

/// One run of the grid.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PlannedRun {
    /// `env/label-slug/seedS`, also the run folder relative to the experiment folder.
    pub id: String,
    pub env: String,
    /// The variant's label (the curve's name in the figures).
    pub label: String,
    pub method: String,
    pub seed: u64,
    /// The subcommand that makes the run: `train` or `cluster`.
    #[serde(default = "default_command")]
    pub subcommand: String,
    /// `train` flags (without the binary, `--out` and `--json`).
    pub args: Vec<String>,
    pub config: TrainConfig,
}

/// Short names of the flags that usually vary, as the paper writes them.
fn short_name(flag: &str) -> &str {
    match flag {
        "advisor-episodes" => "I",
        "candidates" => "N",
        other => other,
    }
}

fn value_to_arg(v: &toml::Value) -> Result<Option<String>> {
    Ok(match v {
        toml::Value::String(s) => Some(s.clone()),
        toml::Value::Integer(i) => Some(i.to_string()),
        toml::Value::Float(f) => Some(f.to_string()),
        toml::Value::Boolean(_) => None,
        toml::Value::Array(a) => Some(
            a.iter()
                .map(|x| value_to_arg(x)?.context("a list flag holds a non-scalar"))
                .collect::<Result<Vec<_>>>()?
                .join(","),
        ),
        other => bail!("flag value {other} is not a string, number, boolean or list"),
    })
}

fn flags(table: &BTreeMap<String, toml::Value>) -> Result<Vec<String>> {
    let mut out = Vec::new();
    for (key, value) in table {
        if key.starts_with('-') {
            bail!("write flag `{key}` without its leading dashes");
        }
        match value {
            toml::Value::Boolean(true) => out.push(format!("--{key}")),
            toml::Value::Boolean(false) => {}
            v => {
                out.push(format!("--{key}"));
                out.push(value_to_arg(v)?.expect("non-boolean"));
            }
        }
    }
    Ok(out)
}

fn slug(label: &str) -> String {
    label
        .chars()
        .filter_map(|c| match c {
            'a'..='z' | 'A'..='Z' | '0'..='9' | '-' | '.' => Some(c),
            '=' => None,
            _ => Some('_'),
        })
        .collect::<String>()
        .replace("__", "_")
}

/// Only parses `train`'s flags, to check and resolve a run's configuration before it starts.
#[derive(Parser)]
#[command(no_binary_name = true)]
struct TrainFlags {
    #[command(flatten)]
    args: TrainArgs,
}

/// The same for `cluster`, which also takes the actor pool's size.
#[derive(Parser)]
#[command(no_binary_name = true)]
struct ClusterFlags {
    #[command(flatten)]
    args: TrainArgs,
    #[command(flatten)]
    _pool: crate::local_cluster::PoolArgs,
}

impl ExperimentSpec {
    pub fn load(path: &Path) -> Result<Self> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))
    }

    /// Every run of the grid, each resolved and checked as `train` would.
    pub fn plan(&self) -> Result<Vec<PlannedRun>> {
        if self.envs.is_empty() || self.seeds.is_empty() || self.methods.is_empty() {
            bail!("an experiment needs at least one env, one seed and one [[method]]");
        }
        for env in self.env_args.keys() {
            if !self.envs.contains(env) {
                bail!("[env_args.{env}] names an environment that is not in `envs`");
            }
        }
        let mut runs = Vec::new();
        let mut ids = std::collections::HashSet::new();
        for m in &self.methods {
            if !matches!(m.command.as_str(), "train" | "cluster") {
                bail!(
                    "method {}: command is \"train\" or \"cluster\", not {:?}",
                    m.method,
                    m.command
                );
            }
            let envs = m.envs.as_ref().unwrap_or(&self.envs);
            for variant in expand(&m.args) {
                let label = m.label.clone().unwrap_or_else(|| {
                    std::iter::once(m.method.clone())
                        .chain(variant.iter().map(|(k, v)| match v {
                            toml::Value::Boolean(true) => k.clone(),
                            v => format!(
                                "{}={}",
                                short_name(k),
                                value_to_arg(v).ok().flatten().unwrap_or_default()
                            ),
                        }))
                        .chain((m.command == "cluster").then(|| "cluster".to_owned()))
                        .collect::<Vec<_>>()
                        .join(" ")
                });
                for env in envs {
                    if !self.envs.contains(env) {
                        bail!("method {label} names env {env}, which is not in `envs`");
                    }
                    for &seed in &self.seeds {
                        let mut table: BTreeMap<String, toml::Value> = BTreeMap::new();
                        table.insert("preset".into(), self.preset.clone().into());
                        table.insert("steps".into(), (self.steps as i64).into());
                        table.insert("threads".into(), (self.threads as i64).into());
                        table.extend(self.args.clone());
                        table.extend(self.env_args.get(env).cloned().unwrap_or_default());
                        table.extend(variant.clone());
                        table.insert("env".into(), env.clone().into());
                        table.insert("method".into(), m.method.clone().into());
                        table.insert("seed".into(), (seed as i64).into());
                        let args = flags(&table)?;
                        let id = format!("{env}/{}/seed{seed}", slug(&label));
                        if !ids.insert(id.clone()) {
                            bail!("two runs would share the folder {id}: give the methods labels");
                        }
                        let parsed = if m.command == "cluster" {
                            ClusterFlags::try_parse_from(&args).map(|f| f.args)
                        } else {
                            TrainFlags::try_parse_from(&args).map(|f| f.args)
                        }
                        .map_err(|e| anyhow::anyhow!("run {id}: {e}"))?;
                        let config =
                            TrainConfig::resolve(&parsed).with_context(|| format!("run {id}"))?;
                        runs.push(PlannedRun {
                            id,
                            env: env.clone(),
                            label: label.clone(),
                            method: m.method.clone(),
                            seed,
                            subcommand: m.command.clone(),
                            args,
                            config,
                        });
                    }
                }
            }
        }
        Ok(runs)
    }
}

/// The grid of a method's flags: one table per combination of its array values (in key order).
fn expand(args: &toml::Table) -> Vec<BTreeMap<String, toml::Value>> {
    let mut out = vec![BTreeMap::new()];
    for (key, value) in args {
        let choices = match value {
            toml::Value::Array(a) => a.clone(),
            v => vec![v.clone()],
        };
        out = out
            .into_iter()
            .flat_map(|t| {
                choices.iter().map(move |c| {
                    let mut t = t.clone();
                    t.insert(key.clone(), c.clone());
                    t
                })
            })
            .collect();
    }
    out
}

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
        .any(|d| selftransfer_learner::checkpoint::latest(&run_dir.join(d)).is_some())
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
        for r in &planned {
            println!(
                "{}: selftransfer {} {}",
                r.id,
                r.subcommand,
                r.args.join(" ")
            );
        }
        return Ok(ExperimentSummary {
            runs: planned.len(),
            skipped: 0,
            finished: 0,
            failed: vec![],
            wall_s: 0.0,
            out: out.display().to_string(),
        });
    }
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
    let exe = std::env::current_exe().context("locating the selftransfer binary")?;
    let mut manifest = Manifest {
        name: spec.name.clone(),
        description: spec.description.clone(),
        spec: spec_text,
        git_revision: git_revision(),
        binary_version: env!("CARGO_PKG_VERSION").into(),
        jobs: opts.jobs,
        started_unix_s: unix_now(),
        updated_unix_s: 0,
        runs: Vec::new(),
    };
    // A run folder already on disk must hold the same configuration (its step budget may grow).
    for r in &planned {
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
    let bar = crate::train::steps_bar(total_steps - done_steps, opts.progress);
    let started = Instant::now();
    // Seed-major order: an experiment stopped early still has every method at its first seeds.
    let mut order: Vec<usize> = (0..manifest.runs.len())
        .filter(|&i| manifest.runs[i].status != RunStatus::Done)
        .collect();
    order.sort_by_key(|&i| {
        spec.seeds
            .iter()
            .position(|&s| s == manifest.runs[i].run.seed)
    });
    let mut queue: std::collections::VecDeque<usize> = order.into();
    let mut running: Vec<Running> = Vec::new();
    let mut finished_steps = 0u64;
    let (mut finished, mut failed) = (0usize, Vec::new());
    loop {
        while running.len() < opts.jobs.max(1)
            && let Some(i) = queue.pop_front()
        {
            let r = &mut manifest.runs[i];
            let dir = out.join(&r.run.id);
            let resume = has_checkpoint(&dir);
            if !resume && dir.exists() {
                // Interrupted before its first checkpoint: start it again from nothing.
                std::fs::remove_dir_all(&dir)
                    .with_context(|| format!("clearing {}", dir.display()))?;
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
            running.push(Running {
                index: i,
                child,
                started: Instant::now(),
                base_steps: if resume { steps_done(&dir) } else { 0 },
            });
            manifest.save(out)?;
        }
        if running.is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(500));
        let mut k = 0;
        while k < running.len() {
            let Some(status) = running[k].child.try_wait()? else {
                k += 1;
                continue;
            };
            let job = running.swap_remove(k);
            let r = &mut manifest.runs[job.index];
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
                    finished += 1;
                }
                _ => {
                    r.status = RunStatus::Failed;
                    bar.println(format!(
                        "run {} failed ({status}); its log: {}",
                        r.run.id,
                        dir.join("train.log").display()
                    ));
                    failed.push(r.run.id.clone());
                }
            }
            finished_steps += r.run.config.steps - job.base_steps;
            manifest.save(out)?;
        }
        let live: u64 = running
            .iter()
            .map(|j| {
                steps_done(&out.join(&manifest.runs[j.index].run.id)).saturating_sub(j.base_steps)
            })
            .sum();
        bar.set_position(finished_steps + live);
        bar.set_message(format!(
            "runs {}/{} done, {} running, {} failed",
            finished + skipped,
            manifest.runs.len(),
            running.len(),
            failed.len()
        ));
    }
    bar.finish_and_clear();
    Ok(ExperimentSummary {
        runs: manifest.runs.len(),
        skipped,
        finished,
        failed,
        wall_s: started.elapsed().as_secs_f64(),
        out: out.display().to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(text: &str) -> ExperimentSpec {
        toml::from_str(text).unwrap()
    }

    #[test]
    fn the_grid_is_the_product_of_envs_variants_and_seeds() {
        let s = spec(
            r#"
            name = "t"
            envs = ["pendulum"]
            seeds = [0, 1]
            steps = 500
            args = { checkpoint-every-steps = 100 }
            [[method]]
            method = "sac"
            [[method]]
            method = "st-ppr"
            advisor-episodes = 2
            psi = [0.1, 0.2]
            "#,
        );
        let runs = s.plan().unwrap();
        assert_eq!(runs.len(), 6);
        let labels: Vec<_> = runs.iter().map(|r| r.label.as_str()).collect();
        assert_eq!(
            labels,
            [
                "sac",
                "sac",
                "st-ppr I=2 psi=0.1",
                "st-ppr I=2 psi=0.1",
                "st-ppr I=2 psi=0.2",
                "st-ppr I=2 psi=0.2"
            ]
        );
        let r = &runs[5];
        assert_eq!(r.id, "pendulum/st-ppr_I2_psi0.2/seed1");
        assert_eq!(r.config.psi, 0.2);
        assert_eq!(r.config.self_transfer.advisor_episodes, 2);
        assert_eq!(r.config.seed, 1);
        assert_eq!(r.config.steps, 500);
        assert_eq!(r.config.threads, 1);
        assert_eq!(r.config.checkpoint_every_steps, 100);
    }

    #[test]
    fn env_args_apply_to_their_env_and_methods_can_be_limited_to_envs() {
        let s = spec(
            r#"
            name = "t"
            envs = ["pendulum", "hopper"]
            seeds = [3]
            steps = 500
            [env_args.hopper]
            steps = 900
            [[method]]
            method = "sac"
            [[method]]
            method = "st-pi"
            envs = ["hopper"]
            same-init = true
            "#,
        );
        let runs = s.plan().unwrap();
        let steps: Vec<_> = runs
            .iter()
            .map(|r| (r.id.as_str(), r.config.steps))
            .collect();
        assert_eq!(
            steps,
            [
                ("pendulum/sac/seed3", 500),
                ("hopper/sac/seed3", 900),
                ("hopper/st-pi_same-init/seed3", 900)
            ]
        );
        assert!(runs[2].config.self_transfer.same_init);
    }

    #[test]
    fn cluster_runs_are_planned_with_their_pool_and_labelled() {
        let s = spec(
            r#"
            name = "t"
            envs = ["pendulum"]
            seeds = [0]
            steps = 500
            [[method]]
            method = "st-pi"
            [[method]]
            method = "st-pi"
            command = "cluster"
            actors = 2
            "#,
        );
        let runs = s.plan().unwrap();
        let got: Vec<_> = runs
            .iter()
            .map(|r| (r.id.as_str(), r.subcommand.as_str(), r.label.as_str()))
            .collect();
        assert_eq!(
            got,
            [
                ("pendulum/st-pi/seed0", "train", "st-pi"),
                (
                    "pendulum/st-pi_actors2_cluster/seed0",
                    "cluster",
                    "st-pi actors=2 cluster"
                )
            ]
        );
        assert!(runs[1].args.windows(2).any(|w| w == ["--actors", "2"]));
        // A pool flag is not a `train` flag, and an unknown command is refused.
        let embedded_pool = spec(
            r#"
            name = "t"
            envs = ["pendulum"]
            seeds = [0]
            steps = 500
            [[method]]
            method = "sac"
            actors = 2
            "#,
        );
        assert!(embedded_pool.plan().is_err());
        let unknown = spec(
            r#"
            name = "t"
            envs = ["pendulum"]
            seeds = [0]
            steps = 500
            [[method]]
            method = "sac"
            command = "serve"
            "#,
        );
        let e = unknown.plan().unwrap_err().to_string();
        assert!(e.contains("\"cluster\""), "{e}");
    }

    #[test]
    fn bad_specs_are_clear_errors() {
        let bad_flag = spec(
            r#"
            name = "t"
            envs = ["pendulum"]
            seeds = [0]
            steps = 500
            [[method]]
            method = "sac"
            no-such-flag = 3
            "#,
        );
        let e = format!("{:#}", bad_flag.plan().unwrap_err());
        assert!(e.contains("no-such-flag"), "{e}");
        let bad_env = spec(
            r#"
            name = "t"
            envs = ["nowhere"]
            seeds = [0]
            steps = 500
            [[method]]
            method = "sac"
            "#,
        );
        assert!(bad_env.plan().is_err());
        let bad_method = spec(
            r#"
            name = "t"
            envs = ["pendulum"]
            seeds = [0]
            steps = 500
            [[method]]
            method = "st-nothing"
            "#,
        );
        assert!(bad_method.plan().is_err());
    }

    #[test]
    fn steps_done_reads_the_last_metrics_row() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(steps_done(dir.path()), 0);
        std::fs::write(
            dir.path().join("metrics.csv"),
            "episode,step,return\n1,200,-5\n2,400,-4\n",
        )
        .unwrap();
        assert_eq!(steps_done(dir.path()), 400);
    }
}
