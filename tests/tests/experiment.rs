//! `selftransfer experiment` and `selftransfer plot EXPERIMENT_DIR` end to end: a small grid
//! (Pendulum x sac, st-ppr, dpd x 2 seeds) runs as parallel processes, a second invocation
//! skips what is finished, an interrupted run resumes from its checkpoint, and the figures and
//! summary table come out.

use std::path::Path;

use selftransfer_e2e::{run, run_ok, stdout_json};

const SPEC: &str = r#"
name = "e2e"
envs = ["pendulum"]
seeds = [0, 1]
steps = 600
threads = 1
args = { checkpoint-every-steps = 200, hidden = [32, 32], eval-every-steps = 200, eval-episodes = 1 }

[[method]]
method = "sac"

[[method]]
method = "st-ppr"
advisor-episodes = 1
psi = 0.5

[[method]]
method = "dpd"
label = "dpd"
dpd-batch-size = 64
"#;

fn manifest(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("manifest.json")).unwrap()).unwrap()
}

#[test]
fn a_grid_runs_resumes_and_plots() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = tmp.path().join("e2e.toml");
    std::fs::write(&spec, SPEC).unwrap();
    let out = tmp.path().join("exp");
    let args = [
        "experiment",
        spec.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--jobs",
        "2",
        "--json",
    ];
    let summary = stdout_json(&run_ok(&args));
    assert_eq!(summary["runs"], 6);
    assert_eq!(summary["finished"], 6);
    assert_eq!(summary["skipped"], 0);

    let m = manifest(&out);
    let runs = m["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 6);
    assert!(!m["git_revision"].as_str().unwrap().is_empty());
    assert!(m["spec"].as_str().unwrap().contains("name = \"e2e\""));
    for r in runs {
        assert_eq!(r["status"], "done", "{r}");
        let dir = out.join(r["id"].as_str().unwrap());
        assert!(dir.join("summary.json").is_file() && dir.join("metrics.csv").is_file());
        let command: Vec<&str> = r["command"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_str().unwrap())
            .collect();
        assert_eq!(command[1], "train");
        assert!(command.contains(&"--seed"));
        assert_eq!(r["config"]["steps"], 600);
        assert_eq!(r["config"]["threads"], 1);
    }
    let ppr = runs
        .iter()
        .find(|r| r["label"] == "st-ppr I=1 psi=0.5")
        .unwrap();
    assert_eq!(ppr["config"]["psi"], 0.5);
    assert_eq!(ppr["config"]["self_transfer"]["advisor_episodes"], 1);

    // DPD: two learners splitting the steps, their episodes on one timeline.
    let dpd = out.join("pendulum/dpd/seed0");
    let d = stdout_json(&run_ok(&[
        "eval",
        "--env",
        "pendulum",
        "--checkpoint",
        dpd.join("learner-1").to_str().unwrap(),
        "--episodes",
        "1",
        "--json",
    ]));
    assert!(d["mean_return"].as_f64().unwrap().is_finite());
    let dsum: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dpd.join("summary.json")).unwrap()).unwrap();
    assert_eq!(dsum["env_steps"], 600);
    assert_eq!(dsum["learners"][0]["env_steps"], 300);
    assert_eq!(dsum["learners"][1]["env_steps"], 300);
    let merged = std::fs::read_to_string(dpd.join("metrics.csv")).unwrap();
    let mut rows = csv::Reader::from_reader(merged.as_bytes());
    let learner = rows
        .headers()
        .unwrap()
        .iter()
        .position(|h| h == "learner")
        .unwrap();
    let learners: Vec<String> = rows
        .records()
        .map(|r| r.unwrap()[learner].to_owned())
        .collect();
    assert_eq!(learners, ["0", "1"], "one 200-step episode each:\n{merged}");

    // A finished run as results/ commits it, its small files only (no checkpoints, no
    // TensorBoard events), is done too: a grid continues on another machine.
    let committed = out.join("pendulum/sac/seed1");
    std::fs::remove_dir_all(committed.join("checkpoints")).unwrap();
    std::fs::remove_dir_all(committed.join("tb")).unwrap();

    // A second invocation skips every finished run.
    let again = stdout_json(&run_ok(&args));
    assert_eq!(
        (again["finished"].as_u64(), again["skipped"].as_u64()),
        (Some(0), Some(6))
    );

    // An interrupted run (no summary yet, checkpoints on disk) resumes from its checkpoint,
    // and a larger budget in the spec extends finished runs.
    let sac0 = out.join("pendulum/sac/seed0");
    std::fs::remove_file(sac0.join("summary.json")).unwrap();
    let resumed = stdout_json(&run_ok(&args));
    assert_eq!(resumed["finished"], 1);
    let log = std::fs::read_to_string(sac0.join("train.log")).unwrap();
    let starts: Vec<&str> = log
        .lines()
        .filter(|l| l.starts_with("# selftransfer experiment"))
        .collect();
    assert_eq!(starts.len(), 2, "{log}");
    assert!(
        !starts[0].contains("--resume") && starts[1].contains("train --resume"),
        "{log}"
    );
    let rows = std::fs::read_to_string(sac0.join("metrics.csv")).unwrap();
    assert_eq!(
        rows.lines().count(),
        1 + 3,
        "3 episodes, none twice:\n{rows}"
    );
    let evals = std::fs::read_to_string(sac0.join("evaluations.csv")).unwrap();
    assert_eq!(
        evals.lines().count(),
        1 + 3,
        "evaluations at 200, 400 and 600, none twice:\n{evals}"
    );

    // The figures and the summary table.
    let out_s = out.to_str().unwrap();
    let plot = run_ok(&["plot", out_s]);
    let table = String::from_utf8(plot.stdout).unwrap();
    for label in [
        "| pendulum | sac | 2 |",
        "| pendulum | st-ppr I=1 psi=0.5 | 2 |",
        "| pendulum | dpd | 2 |",
    ] {
        assert!(table.contains(label), "{table}");
    }
    for f in [
        "figure1.png",
        "figure1.svg",
        "figure2.png",
        "figure2.svg",
        "figure3.png",
        "figure3.svg",
        "summary.md",
        "summary.csv",
    ] {
        let path = out.join("figures").join(f);
        assert!(
            std::fs::metadata(&path).unwrap().len() > 100,
            "{}",
            path.display()
        );
    }
    let csv = std::fs::read_to_string(out.join("figures/summary.csv")).unwrap();
    assert_eq!(csv.lines().count(), 4, "{csv}");

    // The evaluation report: scores from the last three evaluations (dpd's two learners have
    // two each, so no score), each method against the baseline, paired by seed.
    let report = std::fs::read_to_string(out.join("figures/evaluation.md")).unwrap();
    assert!(table.contains(&report), "plot prints the evaluation report");
    for row in [
        "| pendulum | sac | 2 | ",
        "| pendulum | st-ppr I=1 psi=0.5 | 2 | ",
        "| pendulum | dpd | 0 | ",
        "| pendulum | st-ppr I=1 psi=0.5 | sac | 2 |",
        "| pendulum | dpd | sac | 0 |",
    ] {
        assert!(report.contains(row), "{row} in\n{report}");
    }
    assert!(
        report.contains("| 200-600 |"),
        "sac's scored evaluations:\n{report}"
    );
    for f in ["figure4.png", "figure4.svg"] {
        assert!(out.join("figures").join(f).is_file(), "{f}");
    }
    let scores = std::fs::read_to_string(out.join("figures/evaluation_scores.csv")).unwrap();
    assert_eq!(scores.lines().count(), 1 + 4, "{scores}");
    // The two default comparisons are one Holm family of 2: st-ppr's has a test, dpd's (no
    // scores) none, yet counts.
    let comparisons =
        std::fs::read_to_string(out.join("figures/evaluation_comparisons.csv")).unwrap();
    let mut rows = csv::Reader::from_reader(comparisons.as_bytes());
    let header = rows.headers().unwrap().clone();
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    let rows: Vec<csv::StringRecord> = rows.records().map(|r| r.unwrap()).collect();
    assert_eq!(rows.len(), 2, "{comparisons}");
    let ppr = rows
        .iter()
        .find(|r| &r[col("treatment")] == "st-ppr I=1 psi=0.5")
        .unwrap();
    let (raw, holm): (f64, f64) = (
        ppr[col("welch_p")].parse().unwrap(),
        ppr[col("welch_p_holm")].parse().unwrap(),
    );
    assert!((0.0..=1.0).contains(&raw), "{comparisons}");
    assert!((holm - (2.0 * raw).min(1.0)).abs() < 1e-12, "{comparisons}");
    // An explicit comparison by folder name; a name that is no method is refused.
    let figures2 = tmp.path().join("figures2");
    let named = run_ok(&[
        "plot",
        out_s,
        "--out",
        figures2.to_str().unwrap(),
        "--compare",
        "sac:st-ppr_I1_psi0.5",
    ]);
    let named = String::from_utf8(named.stdout).unwrap();
    assert!(
        named.contains("| pendulum | sac | st-ppr I=1 psi=0.5 | 2 |"),
        "{named}"
    );
    assert!(!named.contains("| pendulum | dpd | sac |"), "{named}");
    // A family member must bring other environments.
    let repeated = run(&[
        "plot",
        out_s,
        "--family",
        out_s,
        "--out",
        figures2.to_str().unwrap(),
    ]);
    assert!(!repeated.status.success());
    let err = String::from_utf8_lossy(&repeated.stderr);
    assert!(err.contains("repeats env pendulum"), "{err}");
    let refused = run(&["plot", out_s, "--compare", "st-pi:sac"]);
    assert!(!refused.status.success());
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(err.contains("no method of the experiment"), "{err}");

    // A spec whose runs differ from what the folder holds is refused, nothing is touched.
    std::fs::write(
        &spec,
        SPEC.replace("psi = 0.5", "psi = 0.25").replace(
            "st-ppr\"\nadvisor",
            "st-ppr\"\nlabel = \"st-ppr I=1 psi=0.5\"\nadvisor",
        ),
    )
    .unwrap();
    let refused = run(&args);
    assert!(!refused.status.success());
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(err.contains("another configuration"), "{err}");
}

#[test]
fn bad_specs_fail_before_anything_runs() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = tmp.path().join("bad.toml");
    std::fs::write(&spec, SPEC.replace("psi = 0.5", "psi = 5.0")).unwrap();
    let out = tmp.path().join("exp");
    let r = run(&[
        "experiment",
        spec.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!r.status.success());
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(err.contains("psi"), "{err}");
    assert!(!out.exists(), "nothing was created");
    let missing = run(&["experiment", "/nonexistent/spec.toml"]);
    assert!(String::from_utf8_lossy(&missing.stderr).contains("/nonexistent/spec.toml"));
}
