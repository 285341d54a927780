//! The experiment spec (a TOML file) and its grid of planned runs, each resolved and checked
//! as `train` would.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result, bail};
use clap::Parser;
use serde::{Deserialize, Serialize};

use selftransfer_learner::config::{TrainArgs, TrainConfig};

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
    _pool: selftransfer_learner::cluster::PoolArgs,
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
