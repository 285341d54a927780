//! `selftransfer train`, `eval` and `--resume` end to end, on a short Pendulum run.

use std::path::Path;

use selftransfer_e2e::{run, run_ok, stdout_json};

fn metrics(dir: &Path) -> Vec<csv::StringRecord> {
    let mut r = csv::Reader::from_path(dir.join("metrics.csv")).unwrap();
    let header: Vec<&str> = r.headers().unwrap().iter().collect();
    assert_eq!(
        header[..5],
        ["episode", "step", "return", "length", "wall_s"]
    );
    r.records().map(Result::unwrap).collect()
}

fn train(out: &Path, steps: &str, extra: &[&str]) -> serde_json::Value {
    let mut args = vec![
        "train",
        "--env",
        "pendulum",
        "--preset",
        "sb3",
        "--seed",
        "3",
        "--steps",
        steps,
        "--out",
        out.to_str().unwrap(),
        "--checkpoint-every-steps",
        "400",
        "--diagnostics-every-updates",
        "50",
        "--hidden",
        "64,64",
        "--json",
    ];
    args.extend_from_slice(extra);
    stdout_json(&run_ok(&args))
}

#[test]
fn a_run_leaves_every_artifact_and_evaluates() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let summary = train(&out, "1000", &[]);
    assert_eq!(summary["env_steps"], 1000);
    assert_eq!(summary["episodes"], 5);
    assert_eq!(
        summary["updates"], 900,
        "one update per step after the first 100"
    );

    let cfg: toml::Table =
        toml::from_str(&std::fs::read_to_string(out.join("config.toml")).unwrap()).unwrap();
    assert_eq!(cfg["env"].as_str(), Some("pendulum"));
    assert_eq!(cfg["sac"]["hidden"].as_array().unwrap().len(), 2);
    assert_eq!(cfg["sac"]["actor_lr"].as_float(), Some(3e-4));

    let rows = metrics(&out);
    assert_eq!(rows.len(), 5);
    assert!(rows.iter().all(|r| &r[3] == "200"));
    // Pendulum never terminates: every episode is cut by the time limit.
    let mut reader = csv::Reader::from_path(out.join("metrics.csv")).unwrap();
    let header: Vec<String> = reader
        .headers()
        .unwrap()
        .iter()
        .map(str::to_owned)
        .collect();
    let column = |name: &str| header.iter().position(|h| h == name).unwrap();
    let (terminated, truncated) = (column("terminated"), column("truncated"));
    assert!(
        rows.iter()
            .all(|r| &r[terminated] == "false" && &r[truncated] == "true")
    );
    let diag = std::fs::read_to_string(out.join("diagnostics.csv")).unwrap();
    assert!(diag.starts_with("update,step,critic_loss,actor_loss,alpha_loss,alpha,entropy,q_mean"));
    assert_eq!(diag.lines().count(), 1 + 900 / 50);
    let tb = std::fs::read_dir(out.join("tb")).unwrap().count();
    assert_eq!(tb, 1);
    let png = std::fs::read(out.join("learning_curve.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let ckpts: Vec<_> = std::fs::read_dir(out.join("checkpoints"))
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert!(
        ckpts.len() <= 3 && ckpts.iter().any(|n| n == "step-0000001000"),
        "{ckpts:?}"
    );

    // No --env: the run folder's config.toml says pendulum.
    let eval = stdout_json(&run_ok(&[
        "eval",
        "--checkpoint",
        out.to_str().unwrap(),
        "--episodes",
        "2",
        "--deterministic",
        "--json",
    ]));
    assert_eq!(eval["episodes"], 2);
    assert_eq!(eval["mean_length"], 200.0);
    assert!(eval["mean_return"].as_f64().unwrap() < 0.0);
    assert!(eval["std_return"].as_f64().unwrap() >= 0.0);

    // The same actor exported as TorchScript evaluates to the same episodes.
    let pt = dir.path().join("actor.pt");
    run_ok(&[
        "export",
        "--checkpoint",
        out.to_str().unwrap(),
        "--out",
        pt.to_str().unwrap(),
    ]);
    // The module carries its metadata, and eval reads the environment from it.
    let pt_copy = dir.path().join("elsewhere.pt");
    std::fs::copy(&pt, &pt_copy).unwrap();
    let meta = selftransfer_policy::TorchScriptMetadata::read(&pt_copy)
        .unwrap()
        .expect("metadata in the exported module");
    assert_eq!(meta.env.as_deref(), Some("pendulum"));
    assert_eq!((meta.obs_dim, meta.act_dim), (3, 1));
    assert_eq!(
        (meta.action_low.clone(), meta.action_high.clone()),
        (vec![-2.0], vec![2.0])
    );
    let trace = dir.path().join("trace.csv");
    let eval_pt = stdout_json(&run_ok(&[
        "eval",
        "--checkpoint",
        pt_copy.to_str().unwrap(),
        "--episodes",
        "2",
        "--deterministic",
        "--trace",
        trace.to_str().unwrap(),
        "--json",
    ]));
    // The trace holds every step: 2 episodes of 200, each reward, observation and action.
    let mut steps = csv::Reader::from_path(&trace).unwrap();
    let header: Vec<String> = steps.headers().unwrap().iter().map(str::to_owned).collect();
    assert_eq!(
        header,
        [
            "episode",
            "t",
            "reward",
            "terminated",
            "truncated",
            "obs0",
            "obs1",
            "obs2",
            "action0"
        ]
    );
    let steps: Vec<csv::StringRecord> = steps.records().map(Result::unwrap).collect();
    assert_eq!(steps.len(), 400);
    assert_eq!((&steps[399][0], &steps[399][1]), ("1", "199"));
    // Only each episode's last step is truncated; no step terminates.
    let cut: Vec<usize> = (0..400).filter(|&i| &steps[i][4] == "true").collect();
    assert_eq!(cut, [199, 399]);
    assert!(steps.iter().all(|r| &r[3] == "false"));
    let traced: f64 = steps[..200]
        .iter()
        .map(|r| r[2].parse::<f64>().unwrap())
        .sum();
    let returns = |v: &serde_json::Value| -> Vec<f64> {
        v["returns"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r.as_f64().unwrap())
            .collect()
    };
    for (a, b) in returns(&eval).iter().zip(returns(&eval_pt)) {
        assert!((a - b).abs() < 1e-3 * a.abs().max(1.0), "{a} vs {b}");
    }
    let first = returns(&eval_pt)[0];
    assert!(
        (traced - first).abs() < 1e-6 * first.abs(),
        "{traced} vs {first}"
    );

    // The run's curve against episodes and against steps (window 1: the returns themselves).
    let returns: Vec<f64> = rows.iter().map(|r| r[2].parse().unwrap()).collect();
    for (axis, x_name) in [("episodes", "episode"), ("steps", "step")] {
        let png = dir.path().join(format!("curve-{axis}.png"));
        let (run_s, png_s) = (out.to_str().unwrap(), png.to_str().unwrap());
        run_ok(&["plot", run_s, "--out", png_s, "--window", "1", "--x", axis]);
        let mut table = csv::Reader::from_path(png.with_extension("csv")).unwrap();
        assert_eq!(&table.headers().unwrap()[1], x_name);
        let points: Vec<(f64, f64)> = table
            .records()
            .map(|r| {
                let r = r.unwrap();
                (r[1].parse().unwrap(), r[2].parse().unwrap())
            })
            .collect();
        for &(x, mean) in &points {
            // Episode k ended at step 200 k: the latest finished episode at step x.
            let k = match axis {
                "episodes" => x as usize,
                _ => (x / 200.0).floor() as usize,
            };
            assert!(
                (mean - returns[k - 1]).abs() < 1e-9,
                "{axis} at {x}: {mean}"
            );
        }
        let (first, last) = (points[0].0, points.last().unwrap().0);
        match axis {
            "episodes" => assert_eq!((first, last, points.len()), (1.0, 5.0, 5)),
            _ => assert!(first == 200.0 && (last - 1000.0).abs() < 1e-6 && points.len() == 200),
        }
    }

    // A second run into the same folder is refused rather than mixed in.
    let again = run(&[
        "train",
        "--env",
        "pendulum",
        "--steps",
        "10",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("--resume"));
}

#[test]
fn resume_gives_the_counters_of_an_uninterrupted_run() {
    let dir = tempfile::tempdir().unwrap();
    let (whole, split) = (dir.path().join("whole"), dir.path().join("split"));
    let eval = ["--eval-every-steps", "400", "--eval-episodes", "2"];
    let a = train(&whole, "1200", &eval);
    train(&split, "800", &eval);
    let b = stdout_json(&run_ok(&[
        "train",
        "--resume",
        split.to_str().unwrap(),
        "--steps",
        "1200",
        "--json",
    ]));
    for k in ["env_steps", "episodes", "updates"] {
        assert_eq!(a[k], b[k], "{k}");
    }
    let (ra, rb) = (metrics(&whole), metrics(&split));
    assert_eq!(ra.len(), rb.len());
    for (x, y) in ra.iter().zip(&rb) {
        assert_eq!((&x[0], &x[1], &x[3]), (&y[0], &y[1], &y[3]));
    }
    // The first episodes, before the interruption, are bit-identical: same seeds, same data.
    assert_eq!(&ra[0][2], &rb[0][2]);

    // The learner's evaluations: at 400, 800 and the last step, once each, the resume
    // included; those before the interruption are the same numbers.
    let evaluations = |run: &Path| -> Vec<csv::StringRecord> {
        let mut r = csv::Reader::from_path(run.join("evaluations.csv")).unwrap();
        assert_eq!(
            r.headers().unwrap().iter().collect::<Vec<_>>(),
            [
                "step",
                "episode",
                "mean_return",
                "std_return",
                "mean_length",
                "episodes",
                "returns"
            ]
        );
        r.records().map(Result::unwrap).collect()
    };
    let (ea, eb) = (evaluations(&whole), evaluations(&split));
    let steps = |e: &[csv::StringRecord]| e.iter().map(|r| r[0].to_owned()).collect::<Vec<_>>();
    assert_eq!(steps(&ea), ["400", "800", "1200"]);
    assert_eq!(steps(&eb), steps(&ea));
    assert_eq!(ea[..2], eb[..2]);
    for r in &ea {
        assert_eq!(&r[5], "2");
        assert_eq!(r[6].split(';').count(), 2);
        assert_eq!(
            r[4].parse::<f64>().unwrap(),
            200.0,
            "deterministic pendulum episodes run to the limit"
        );
    }
}

/// Every event of a run's TensorBoard folder, file by file in name order (TensorBoard's order).
fn tensorboard_events(run: &Path) -> Vec<selftransfer_proto::tensorboard::Event> {
    use prost::Message;
    let mut paths: Vec<_> = std::fs::read_dir(run.join("tb"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    paths.sort();
    let mut events = Vec::new();
    for path in paths {
        let bytes = std::fs::read(path).unwrap();
        let mut rest = &bytes[..];
        while !rest.is_empty() {
            let len = u64::from_le_bytes(rest[..8].try_into().unwrap()) as usize;
            events
                .push(selftransfer_proto::tensorboard::Event::decode(&rest[12..12 + len]).unwrap());
            rest = &rest[16 + len..];
        }
    }
    events
}

/// A run stopped after its last checkpoint (its newest checkpoint removed: the folder as
/// `kill -9` leaves it, with metrics and events past the checkpoint on disk) and resumed: the
/// CSV and the TensorBoard events hold each step once, the restart is marked as TensorBoard
/// expects, and the switch, the advice scalars and the configuration are there.
#[test]
fn a_resumed_run_has_each_step_once_in_tensorboard() {
    use selftransfer_proto::tensorboard::event::What;
    use selftransfer_proto::tensorboard::summary::value::Value;
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    train(
        &out,
        "1200",
        &[
            "--method",
            "st-pi",
            "--advisor-episodes",
            "3",
            "--candidates",
            "64",
        ],
    );
    let newest = out.join("checkpoints/step-0000001200");
    std::fs::remove_dir_all(&newest).unwrap();
    let before = tensorboard_events(&out);
    let returns_before = before
        .iter()
        .filter(|e| e.step > 800)
        .filter(|e| matches!(&e.what, Some(What::Summary(s)) if s.value.iter().any(|v| v.tag == "charts/episode_return")))
        .count();
    assert!(
        returns_before > 0,
        "events past the checkpoint at 800 are on disk"
    );

    stdout_json(&run_ok(&[
        "train",
        "--resume",
        out.to_str().unwrap(),
        "--steps",
        "1600",
        "--json",
    ]));
    let rows = metrics(&out);
    let steps: Vec<u64> = rows.iter().map(|r| r[1].parse().unwrap()).collect();
    assert!(steps.windows(2).all(|w| w[0] < w[1]), "{steps:?}");

    let events = tensorboard_events(&out);
    let mut seen = std::collections::BTreeMap::<(String, i64), usize>::new();
    let mut starts = Vec::new();
    let mut texts = Vec::new();
    for e in &events {
        match &e.what {
            Some(What::Summary(s)) => {
                for v in &s.value {
                    *seen.entry((v.tag.clone(), e.step)).or_default() += 1;
                    if let Some(Value::Tensor(t)) = &v.value {
                        texts.push((
                            v.tag.clone(),
                            String::from_utf8_lossy(&t.string_val[0]).into_owned(),
                        ));
                    }
                }
            }
            Some(What::SessionLog(log)) => starts.push((e.step, log.status)),
            _ => {}
        }
    }
    let twice: Vec<_> = seen
        .iter()
        .filter(|(k, n)| **n > 1 && k.0 != "config")
        .collect();
    assert!(twice.is_empty(), "steps written twice: {twice:?}");
    assert_eq!(starts, [(801, 1)], "SessionLog START at the first new step");
    let returns: Vec<i64> = seen
        .keys()
        .filter(|(tag, _)| tag == "charts/episode_return")
        .map(|(_, step)| *step)
        .collect();
    assert_eq!(returns.len(), rows.len(), "one return per metrics.csv row");
    for tag in [
        "charts/advisor_share",
        "charts/advisor_version",
        "charts/mean_accepted_index",
    ] {
        assert!(seen.keys().any(|(t, _)| t == tag), "{tag}");
    }
    let generations: Vec<f32> = events
        .iter()
        .filter_map(|e| match &e.what {
            Some(What::Summary(s)) => s.value.iter().find(|v| v.tag == "charts/advisor_version"),
            _ => None,
        })
        .filter_map(|v| match v.value {
            Some(Value::SimpleValue(x)) => Some(x),
            _ => None,
        })
        .collect();
    assert_eq!(generations.first(), Some(&0.0));
    assert_eq!(
        generations.last(),
        Some(&1.0),
        "the switch shows as a step to 1"
    );
    assert!(
        texts
            .iter()
            .any(|(tag, t)| tag == "config" && t.contains("st-pi")),
        "{texts:?}"
    );
    assert!(
        texts.iter().any(|(tag, _)| tag == "self_transfer"),
        "{texts:?}"
    );
}

#[test]
fn bad_input_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nothing-here");
    let out = run(&[
        "eval",
        "--env",
        "pendulum",
        "--checkpoint",
        missing.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("nothing-here"), "{err}");
    assert_eq!(err.lines().count(), 1, "one line: {err}");
    assert_eq!(err.matches("os error 2").count(), 1, "said once: {err}");

    let bogus = dir.path().join("bogus.st");
    std::fs::write(&bogus, b"not a snapshot").unwrap();
    let out = run(&[
        "eval",
        "--env",
        "pendulum",
        "--checkpoint",
        bogus.to_str().unwrap(),
    ]);
    // A file is either our snapshot or TorchScript; this is neither, and the error says so.
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("not a selftransfer snapshot, and not loadable as TorchScript"),
        "{err}"
    );
    assert!(
        !err.contains("Exception raised from"),
        "no C++ backtrace: {err}"
    );
    assert!(err.lines().count() <= 2, "{err}");
    assert!(
        !err.contains("\x1b["),
        "no colour codes off a terminal: {err}"
    );

    let out = run(&[
        "train",
        "--env",
        "mars",
        "--out",
        dir.path().join("x").to_str().unwrap(),
    ]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown environment"));
    let out = run(&[
        "train",
        "--gamma",
        "7",
        "--out",
        dir.path().join("y").to_str().unwrap(),
    ]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("gamma"));
}

#[test]
fn env_and_bench_commands_print_machine_readable_output() {
    let list = String::from_utf8(run_ok(&["env", "list"]).stdout).unwrap();
    assert!(list.lines().any(|l| l == "pendulum"));
    let info = stdout_json_all(&run_ok(&["env", "info", "pendulum"]));
    assert_eq!(info["max_episode_steps"], 200);
    assert_eq!(info["action_space"]["high"][0], 2.0);
    let bench = stdout_json(&run_ok(&[
        "bench",
        "sac",
        "--updates",
        "20",
        "--warmup",
        "2",
        "--json",
    ]));
    assert!(bench["updates_per_sec"].as_f64().unwrap() > 0.0);
    // The CPU update is the hand-written one, whose products `ProductClock` times: some time,
    // at most the update's on each of its chains' threads.
    assert_eq!(bench["backward"], "manual");
    let chain_threads = if bench["chains"] == "parallel" {
        2.0
    } else {
        1.0
    };
    let product_ms = bench["product_ms_per_update"].as_f64().unwrap();
    let update_ms = bench["update_ms"].as_f64().unwrap();
    assert!(
        product_ms > 0.0 && product_ms <= chain_threads * update_ms,
        "{bench}"
    );
    assert!(
        bench["products_per_update"].as_f64().unwrap() >= 1.0,
        "{bench}"
    );
    // `--precision auto`, the default: bf16 only where the CPU has native bf16 units.
    let flags = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let native_bf16 = flags
        .lines()
        .find(|l| l.starts_with("flags"))
        .is_some_and(|l| l.split_whitespace().any(|f| f == "avx512_bf16"));
    assert_eq!(bench["precision"], if native_bf16 { "bf16" } else { "f32" });
    let bf16 = stdout_json(&run_ok(&[
        "bench",
        "sac",
        "--updates",
        "5",
        "--warmup",
        "1",
        "--precision",
        "bf16",
        "--json",
    ]));
    assert_eq!(bf16["precision"], "bf16", "the learner updates in bf16");
}

fn stdout_json_all(out: &std::process::Output) -> serde_json::Value {
    serde_json::from_slice(&out.stdout).unwrap()
}
