//! `selftransfer cluster`: the whole distributed system for one run (advisor, learner and actor
//! processes on loopback ports), embedded-style. These tests run one at a time: the processes
//! they start take ports that the other end-to-end tests' pre-picked free ports could collide
//! with, so they live in their own test binary (test binaries run one after another).

use std::sync::Mutex;

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// `selftransfer cluster`: advisor, learner and two actor processes for one run, stopped at its
/// end; `--resume` extends it.
#[test]
fn the_cluster_command_runs_a_run_to_its_end_and_resumes_it() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let args = [
        "cluster",
        "--env",
        "pendulum",
        "--method",
        "st-pi",
        "--preset",
        "sb3",
        "--seed",
        "2",
        "--steps",
        "1200",
        "--advisor-episodes",
        "2",
        "--candidates",
        "256",
        "--hidden",
        "32,32",
        "--threads",
        "1",
        "--checkpoint-every-steps",
        "400",
        "--actors",
        "2",
        "--json",
        "--out",
    ];
    let mut first: Vec<&str> = args.to_vec();
    first.push(out.to_str().unwrap());
    let summary = selftransfer_e2e::stdout_json(&selftransfer_e2e::run_ok(&first));
    assert!(summary["env_steps"].as_u64().unwrap() >= 1200, "{summary}");
    assert_eq!(summary["cluster"]["actors"], 2, "{summary}");
    for log in ["advisor.log", "learner.log", "actor-0.log", "actor-1.log"] {
        assert!(out.join(log).is_file(), "{log}");
    }
    // The advisor switched after episode 2: later episodes carry version 1.
    let metrics = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    let header: Vec<&str> = metrics.lines().next().unwrap().split(',').collect();
    let version = header.iter().position(|h| *h == "advisor_version").unwrap();
    let versions: Vec<&str> = metrics
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(version).unwrap())
        .collect();
    assert_eq!(&versions[..2], ["0", "0"], "{metrics}");
    assert!(versions[2..].iter().all(|v| *v == "1"), "{metrics}");

    let resumed = selftransfer_e2e::stdout_json(&selftransfer_e2e::run_ok(&[
        "cluster",
        "--resume",
        out.to_str().unwrap(),
        "--steps",
        "1600",
        "--json",
    ]));
    assert!(resumed["env_steps"].as_u64().unwrap() >= 1600, "{resumed}");
    let rows = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    assert!(rows.lines().count() > metrics.lines().count());
}

/// `selftransfer cluster --method dpd`: both learners and their actors for one run; the run
/// folder holds each learner's folder and the combined timeline, as the embedded run's does.
#[test]
fn the_cluster_command_runs_dpd_with_two_learners() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let summary = selftransfer_e2e::stdout_json(&selftransfer_e2e::run_ok(&[
        "cluster",
        "--env",
        "pendulum",
        "--method",
        "dpd",
        "--preset",
        "sb3",
        "--steps",
        "1600",
        "--hidden",
        "32,32",
        "--batch-size",
        "64",
        "--dpd-batch-size",
        "64",
        "--threads",
        "1",
        "--actors",
        "1",
        "--json",
        "--out",
        out.to_str().unwrap(),
    ]));
    assert_eq!(
        summary["learners"].as_array().unwrap().len(),
        2,
        "{summary}"
    );
    assert!(summary["env_steps"].as_u64().unwrap() >= 1600, "{summary}");
    let metrics = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    let header: Vec<&str> = metrics.lines().next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (step, learner) = (col("step"), col("learner"));
    let rows: Vec<Vec<&str>> = metrics
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    // Both learners' episodes (800 steps of 200-step episodes each), on one timeline whose
    // step counts both learners and never goes back.
    assert_eq!(rows.len(), 8, "{metrics}");
    assert!(rows.iter().any(|r| r[learner] == "0") && rows.iter().any(|r| r[learner] == "1"));
    let steps: Vec<u64> = rows.iter().map(|r| r[step].parse().unwrap()).collect();
    assert!(steps.windows(2).all(|w| w[0] <= w[1]), "{steps:?}");
    assert!(*steps.last().unwrap() > 800, "{steps:?}");
    for k in 0..2 {
        assert!(out.join(format!("learner-{k}/checkpoints")).is_dir());
        assert!(out.join(format!("actor-{k}-0.log")).is_file());
    }
}

/// `bench cluster`: one JSON line per (update ratio, actor count), measured in the steady state;
/// the learner's rate limit holds (one update per step beyond the warm-up, none at ratio 0).
#[test]
fn bench_cluster_reports_each_case() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let out = selftransfer_e2e::run_ok(&[
        "bench",
        "cluster",
        "--env",
        "pendulum",
        "--actors",
        "1,2",
        "--updates-per-step",
        "1,0",
        "--steps",
        "800",
        "--collection-steps",
        "20000",
        "--warmup-steps",
        "200",
        "--json",
    ]);
    let lines: Vec<serde_json::Value> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let cases: Vec<(f64, u64)> = lines
        .iter()
        .map(|l| {
            (
                l["updates_per_step"].as_f64().unwrap(),
                l["actors"].as_u64().unwrap(),
            )
        })
        .collect();
    assert_eq!(cases, [(1.0, 1), (1.0, 2), (0.0, 1), (0.0, 2)]);
    for l in &lines {
        let steps = l["env_steps"].as_u64().unwrap();
        let updates = l["updates"].as_u64().unwrap();
        // The steady window needs two status polls past the warm-up: a run too short (a fast
        // machine) has none, and says so with null.
        assert!(l["run_steps_per_sec"].as_f64().unwrap() > 0.0, "{l}");
        match &l["steady_steps_per_sec"] {
            serde_json::Value::Null => assert!(l["steady_window_s"].is_null(), "{l}"),
            rate => assert!(rate.as_f64().unwrap() > 0.0, "{l}"),
        }
        if l["updates_per_step"] == 1.0 {
            assert!(steps >= 800, "{l}");
            assert_eq!(
                updates,
                steps - 200,
                "one update per step past the warm-up: {l}"
            );
        } else {
            assert!(steps >= 20_000, "{l}");
            assert_eq!(updates, 0, "{l}");
        }
        assert_eq!(l["dropped_transitions"], 0, "{l}");
    }
}
