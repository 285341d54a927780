//! `selftransfer cluster`: the distributed system on one machine in one command. It starts the
//! advisor service (for the Self-Transfer methods), the learner service and a pool of actor
//! processes on loopback ports, runs one training run to its end and stops them (for dpd: two
//! learners that name each other, each with its own actors, and no advisor). It takes
//! `train`'s flags and leaves the same run folder (plus each process's log), so the experiment
//! runner can put cluster runs beside embedded ones (`command = "cluster"` in a spec).

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Args;

use crate::config::{TrainArgs, TrainConfig};

mod bench;

pub use bench::{ClusterBench, bench};

#[derive(Args, Clone, Debug)]
pub struct PoolArgs {
    /// Actor processes.
    #[arg(long, default_value_t = 2)]
    pub actors: u32,
    /// Environments each actor steps.
    #[arg(long, default_value_t = 1)]
    pub envs_per_actor: u32,
}

#[derive(Args)]
pub struct ClusterArgs {
    #[command(flatten)]
    pub train: TrainArgs,
    #[command(flatten)]
    pub pool: PoolArgs,
    /// Run folder (the same files as `train`, plus advisor.log, learner.log, actor-K.log).
    #[arg(long, default_value = "runs/cluster-local")]
    pub out: PathBuf,
    /// Continue the run in this folder from its latest checkpoint (`--steps` may extend it).
    #[arg(long, value_name = "DIR", conflicts_with = "out")]
    pub resume: Option<PathBuf>,
    /// Print the summary as JSON instead of a progress bar.
    #[arg(long)]
    pub json: bool,
}

/// The cluster's processes, stopped (SIGTERM, then SIGKILL) when dropped.
#[derive(Default)]
struct Processes {
    children: Vec<(String, Child)>,
}

impl Processes {
    /// At the run's end: the actors see the Done phase and leave by themselves (given up to
    /// 10 s); then everything is stopped.
    fn finish(&mut self) {
        let deadline = Instant::now() + Duration::from_secs(10);
        for (name, child) in &mut self.children {
            while name.starts_with("actor")
                && Instant::now() < deadline
                && matches!(child.try_wait(), Ok(None))
            {
                std::thread::sleep(Duration::from_millis(100));
            }
        }
        self.stop();
    }

    fn stop(&mut self) {
        for (_, child) in &mut self.children {
            // SIGTERM first: the services shut down cleanly (their logs end properly).
            unsafe {
                libc::kill(child.id() as libc::pid_t, libc::SIGTERM);
            }
        }
        let deadline = Instant::now() + Duration::from_secs(5);
        for (_, child) in &mut self.children {
            while Instant::now() < deadline && matches!(child.try_wait(), Ok(None)) {
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = child.kill();
            let _ = child.wait();
        }
        self.children.clear();
    }
}

impl Drop for Processes {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Starts `selftransfer <args>` with stderr into `log`; its stdout lines arrive on the receiver.
fn spawn(args: &[String], log: &Path) -> Result<(Child, mpsc::Receiver<String>)> {
    let exe = std::env::current_exe().context("locating the selftransfer binary")?;
    let log_file =
        std::fs::File::create(log).with_context(|| format!("creating {}", log.display()))?;
    let mut child = Command::new(exe)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(log_file)
        .spawn()
        .with_context(|| format!("starting selftransfer {}", args.join(" ")))?;
    let stdout = child.stdout.take().expect("piped stdout");
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    Ok((child, rx))
}

/// Waits for a service's `{"event": "listening", "addr": ...}` line.
fn listening_addr(lines: &mpsc::Receiver<String>, what: &str, log: &Path) -> Result<String> {
    let line = lines
        .recv_timeout(Duration::from_secs(120))
        .map_err(|_| anyhow::anyhow!("the {what} did not start; see {}", log.display()))?;
    let event: serde_json::Value = serde_json::from_str(&line)
        .with_context(|| format!("the {what} printed {line:?}; see {}", log.display()))?;
    event["addr"]
        .as_str()
        .map(str::to_owned)
        .with_context(|| format!("the {what} printed no address: {line}"))
}

pub fn cluster(args: ClusterArgs) -> Result<serde_json::Value> {
    let (cfg, out) = config_and_folder(&args)?;
    if args.pool.actors == 0 || args.pool.envs_per_actor == 0 {
        bail!("--actors and --envs-per-actor must be at least 1");
    }
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    // The learner reads the resolved configuration from a file, so that it is exactly this one.
    let resolved = out.join("cluster-train.toml");
    selftransfer_policy::io::write_atomic(&resolved, cfg.to_toml().as_bytes())?;
    if cfg.method == crate::config::Method::Dpd {
        return dpd_cluster(&args, &cfg, &out, &resolved);
    }
    let mut processes = Processes::default();
    let advisor = match cfg.method.intersection() {
        Some(_) => Some(start_advisor(&mut processes, &cfg, &out)?),
        None => None,
    };
    let log = out.join("learner.log");
    let (child, learner_lines) = spawn(
        &learner_args(&args, &cfg, &out, &resolved, advisor.as_ref()),
        &log,
    )?;
    processes.children.push(("learner".to_owned(), child));
    let learner_addr = listening_addr(&learner_lines, "learner", &log)?;
    let advisor_addr = advisor.as_ref().map(|a| a.addr.as_str());
    start_actors(
        &mut processes,
        &args.pool,
        &learner_addr,
        advisor_addr,
        "actor-",
        &out,
    )?;
    let learner = Learner {
        lines: &learner_lines,
        addr: &learner_addr,
        log: &log,
    };
    let (summary, last_status, progress) =
        watch_run(&mut processes, &learner, cfg.steps, !args.json, &out)?;
    processes.finish();
    if let Some(advisor) = advisor {
        let _ = std::fs::remove_file(advisor.token);
    }
    let mut summary = summary;
    summary["cluster"] = serde_json::json!({
        "actors": args.pool.actors,
        "envs_per_actor": args.pool.envs_per_actor,
        "fallback_steps": last_status.as_ref().map(|s| s.fallback_steps),
        "dropped_transitions": last_status.as_ref().map(|s| s.dropped_transitions),
        "duplicate_batches": last_status.as_ref().map(|s| s.duplicate_batches),
        "mean_policy_lag": last_status.as_ref().map(|s| s.mean_policy_lag),
        "progress": progress,
    });
    Ok(summary)
}

/// The run's configuration and folder: a resumed run's own (with `--steps` applied), or the
/// one the flags resolve to.
fn config_and_folder(args: &ClusterArgs) -> Result<(TrainConfig, PathBuf)> {
    Ok(match &args.resume {
        Some(dir) => {
            let mut cfg = TrainConfig::load(&dir.join("config.toml"))?;
            if let Some(steps) = args.train.steps {
                cfg.steps = steps;
            }
            (cfg, dir.clone())
        }
        None => (TrainConfig::resolve(&args.train)?, args.out.clone()),
    })
}

/// The advisor service of a run, with the admin token file the learner loads it with.
struct AdvisorProcess {
    addr: String,
    token: PathBuf,
}

/// Starts the advisor service with a fresh admin token.
fn start_advisor(
    processes: &mut Processes,
    cfg: &TrainConfig,
    out: &Path,
) -> Result<AdvisorProcess> {
    let s = |x: &str| x.to_owned();
    let token = tempfile::NamedTempFile::new()?;
    std::fs::write(token.path(), format!("{:032x}", rand::random::<u128>()))?;
    let (token_file, token_path) = token.keep()?;
    drop(token_file);
    let log = out.join("advisor.log");
    let (child, lines) = spawn(
        &[
            s("advisor"),
            s("--listen"),
            s("127.0.0.1:0"),
            s("--env"),
            cfg.env.clone(),
            s("--admin-token-file"),
            token_path.display().to_string(),
            s("--workers"),
            cfg.threads.max(1).to_string(),
        ],
        &log,
    )?;
    processes.children.push((s("advisor"), child));
    let addr = listening_addr(&lines, "advisor", &log)?;
    Ok(AdvisorProcess {
        addr,
        token: token_path,
    })
}

/// The learner service's command line: the run folder, the configuration (or `--resume`) and
/// the advisor it loads snapshots into.
fn learner_args(
    args: &ClusterArgs,
    cfg: &TrainConfig,
    out: &Path,
    resolved: &Path,
    advisor: Option<&AdvisorProcess>,
) -> Vec<String> {
    let s = |x: &str| x.to_owned();
    let mut learner_args = vec![s("learner"), s("--listen"), s("127.0.0.1:0")];
    learner_args.extend([s("--out"), out.display().to_string()]);
    match &args.resume {
        Some(_) => learner_args.extend([s("--resume"), s("--steps"), cfg.steps.to_string()]),
        None => learner_args.extend([s("--config"), resolved.display().to_string()]),
    }
    if let Some(advisor) = advisor {
        learner_args.extend([s("--advisor-addr"), advisor.addr.clone()]);
        learner_args.extend([s("--admin-token-file"), advisor.token.display().to_string()]);
    }
    learner_args
}

/// A running learner service: its stdout lines, its address and its log.
struct Learner<'a> {
    lines: &'a mpsc::Receiver<String>,
    addr: &'a str,
    log: &'a Path,
}

/// The learner's env steps by wall time since the actors started, for throughput.
type Progress = Vec<(f64, u64)>;

/// Shows the learner's progress until it prints its summary; fails if the learner or every
/// actor exits first. Returns the summary, the learner's last status and the progress.
fn watch_run(
    processes: &mut Processes,
    learner: &Learner,
    steps: u64,
    visible: bool,
    out: &Path,
) -> Result<(
    serde_json::Value,
    Option<selftransfer_proto::v1::StatusResponse>,
    Progress,
)> {
    let bar = crate::train::steps_bar(steps, visible);
    let mut last_status = None;
    let started = Instant::now();
    let mut progress: Progress = Vec::new();
    let summary: serde_json::Value = loop {
        match learner.lines.recv_timeout(Duration::from_millis(250)) {
            Ok(line) => {
                if let Ok(v) = serde_json::from_str::<serde_json::Value>(&line)
                    && v.get("env_steps").is_some()
                {
                    break v;
                }
            }
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                bail!(
                    "the learner exited before the run finished; see {}",
                    learner.log.display()
                )
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
        }
        if let Ok(status) = crate::client::status(learner.addr, 2.0) {
            progress.push((started.elapsed().as_secs_f64(), status.env_steps));
            bar.set_position(status.env_steps);
            bar.set_message(format!(
                "ep {} | advisor v{} | actors {} | last return {:.1}",
                status.episodes,
                status.advisor_version,
                status.live_actors,
                status.last_episode_return
            ));
            last_status = Some(status);
        }
        let actors_alive = processes
            .children
            .iter_mut()
            .any(|(name, child)| name.starts_with("actor") && matches!(child.try_wait(), Ok(None)));
        if !actors_alive {
            bail!(
                "every actor exited before the run finished; see {}/actor-*.log",
                out.display()
            );
        }
    };
    bar.finish();
    Ok((summary, last_status, progress))
}

/// Starts one learner's actor pool.
fn start_actors(
    processes: &mut Processes,
    pool: &PoolArgs,
    learner_addr: &str,
    advisor_addr: Option<&str>,
    prefix: &str,
    out: &Path,
) -> Result<()> {
    for k in 0..pool.actors {
        let name = format!("{prefix}{k}");
        let mut actor_args = vec![
            "actor".to_owned(),
            "--learner".into(),
            learner_addr.to_owned(),
            "--envs".into(),
            pool.envs_per_actor.to_string(),
            "--name".into(),
            name.clone(),
        ];
        if let Some(addr) = advisor_addr {
            actor_args.extend(["--advisor".into(), addr.to_owned()]);
        }
        let (child, _) = spawn(&actor_args, &out.join(format!("{name}.log")))?;
        processes.children.push((name, child));
    }
    Ok(())
}

/// A free loopback port (the partner of each dpd learner must be known before it starts).
fn free_port() -> Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// Method dpd: two learner processes (`learner-0/`, `learner-1/` of the run folder, as in the
/// embedded run) that feed each other's distillation, each with `--actors` actors.
fn dpd_cluster(
    args: &ClusterArgs,
    cfg: &TrainConfig,
    out: &Path,
    resolved: &Path,
) -> Result<serde_json::Value> {
    let mut processes = Processes::default();
    let (addrs, lines) = start_dpd_learners(&mut processes, args, cfg, out, resolved)?;
    for (k, addr) in addrs.iter().enumerate() {
        start_actors(
            &mut processes,
            &args.pool,
            addr,
            None,
            &format!("actor-{k}-"),
            out,
        )?;
    }
    let (summaries, last_statuses) = watch_dpd_run(&addrs, &lines, cfg.steps, !args.json, out)?;
    processes.finish();
    write_combined_log(cfg, out)?;
    let learners = summaries.into_iter().flatten().collect();
    let mut summary = serde_json::to_value(crate::dpd::combine(learners))?;
    let per_learner = |f: fn(&selftransfer_proto::v1::StatusResponse) -> u64| {
        last_statuses
            .iter()
            .map(|s| s.as_ref().map(f))
            .collect::<Vec<_>>()
    };
    summary["cluster"] = serde_json::json!({
        "actors_per_learner": args.pool.actors,
        "envs_per_actor": args.pool.envs_per_actor,
        // From each learner's last status before its end (a few updates short of the final).
        "distill_steps": per_learner(|s| s.distill_steps),
        "distill_skipped": per_learner(|s| s.distill_skipped),
    });
    Ok(summary)
}

/// Starts the two dpd learners on free ports, each naming the other as its partner. Returns
/// their addresses and stdout lines.
fn start_dpd_learners(
    processes: &mut Processes,
    args: &ClusterArgs,
    cfg: &TrainConfig,
    out: &Path,
    resolved: &Path,
) -> Result<(Vec<String>, Vec<mpsc::Receiver<String>>)> {
    let ports = [free_port()?, free_port()?];
    let mut lines = Vec::new();
    let mut addrs = Vec::new();
    for k in 0..2 {
        let dir = out.join(format!("learner-{k}"));
        let mut learner_args: Vec<String> = vec![
            "learner".into(),
            "--listen".into(),
            format!("127.0.0.1:{}", ports[k]),
            "--dpd-learner".into(),
            k.to_string(),
            "--dpd-partner".into(),
            format!("127.0.0.1:{}", ports[1 - k]),
            "--out".into(),
            dir.display().to_string(),
        ];
        match &args.resume {
            Some(_) => {
                learner_args.extend(["--resume".into(), "--steps".into(), cfg.steps.to_string()])
            }
            None => learner_args.extend(["--config".into(), resolved.display().to_string()]),
        }
        let log = out.join(format!("learner-{k}.log"));
        let (child, learner_lines) = spawn(&learner_args, &log)?;
        processes.children.push((format!("learner-{k}"), child));
        addrs.push(listening_addr(&learner_lines, "learner", &log)?);
        lines.push(learner_lines);
    }
    Ok((addrs, lines))
}

/// Each dpd learner's summary and last status.
type DpdEnds = (
    [Option<crate::run::TrainSummary>; 2],
    [Option<selftransfer_proto::v1::StatusResponse>; 2],
);

/// Shows both learners' progress until each has printed its summary; fails if one exits first.
fn watch_dpd_run(
    addrs: &[String],
    lines: &[mpsc::Receiver<String>],
    steps: u64,
    visible: bool,
    out: &Path,
) -> Result<DpdEnds> {
    let bar = crate::train::steps_bar(steps, visible);
    let mut summaries: [Option<crate::run::TrainSummary>; 2] = [None, None];
    let mut last_statuses = [None, None];
    while summaries.iter().any(Option::is_none) {
        for k in 0..2 {
            if summaries[k].is_some() {
                continue;
            }
            match lines[k].recv_timeout(Duration::from_millis(500)) {
                Ok(line) => {
                    if let Ok(s) = serde_json::from_str::<crate::run::TrainSummary>(&line) {
                        summaries[k] = Some(s);
                    }
                }
                Err(mpsc::RecvTimeoutError::Disconnected) => bail!(
                    "learner {k} exited before the run finished; see {}/learner-{k}.log",
                    out.display()
                ),
                Err(mpsc::RecvTimeoutError::Timeout) => {}
            }
        }
        for (k, addr) in addrs.iter().enumerate() {
            if let Ok(s) = crate::client::status(addr, 2.0) {
                last_statuses[k] = Some(s);
            }
        }
        let statuses: Vec<_> = last_statuses.iter().flatten().collect();
        bar.set_position(statuses.iter().map(|s| s.env_steps).sum());
        bar.set_message(format!(
            "distillation steps {} (skipped {})",
            statuses.iter().map(|s| s.distill_steps).sum::<u64>(),
            statuses.iter().map(|s| s.distill_skipped).sum::<u64>()
        ));
    }
    bar.finish();
    Ok((summaries, last_statuses))
}

/// The combined log, as the embedded dpd run writes it (here on the wall-time timeline), and
/// its plot.
fn write_combined_log(cfg: &TrainConfig, out: &Path) -> Result<()> {
    use crate::files::{EpisodeRow, read_rows};
    let rows = |k: usize| read_rows::<EpisodeRow>(&out.join(format!("learner-{k}/metrics.csv")));
    let merged = crate::dpd::merge_by_wall([rows(0)?, rows(1)?]);
    drop(crate::dpd::rewrite_combined(
        &out.join("metrics.csv"),
        &merged,
    )?);
    crate::run::plot_run(
        out,
        &format!("{} / dpd in the cluster / seed {}", cfg.env, cfg.seed),
    )?;
    Ok(())
}
