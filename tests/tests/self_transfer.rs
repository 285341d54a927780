//! Self-Transfer end to end: the switch at episode I, the advisor's share of actions, the
//! advisor in checkpoints, and advisors loaded from files (snapshot and TorchScript).

use std::path::Path;

use selftransfer_e2e::{run, run_ok, stdout_json};

fn read_rows(dir: &Path) -> Vec<csv::StringRecord> {
    let mut r = csv::Reader::from_path(dir.join("metrics.csv")).unwrap();
    let h = r.headers().unwrap().clone();
    assert_eq!(&h[5], "advisor_share");
    assert_eq!(&h[6], "mean_accepted_index");
    assert_eq!(&h[7], "advisor_version");
    r.records().map(Result::unwrap).collect()
}

fn train(out: &Path, method: &str, steps: &str, extra: &[&str]) -> serde_json::Value {
    let mut args = vec![
        "train",
        "--env",
        "pendulum",
        "--method",
        method,
        "--seed",
        "1",
        "--steps",
        steps,
        "--advisor-episodes",
        "2",
        "--candidates",
        "256",
        "--hidden",
        "32,32",
        "--out",
        out.to_str().unwrap(),
        "--checkpoint-every-steps",
        "400",
        "--json",
    ];
    args.extend_from_slice(extra);
    stdout_json(&run_ok(&args))
}

#[test]
fn st_pi_switches_at_episode_i_and_the_advisor_shapes_actions() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("st");
    train(&out, "st-pi", "1200", &[]);
    let rows = read_rows(&out);
    assert_eq!(rows.len(), 6);
    for (i, r) in rows.iter().enumerate() {
        let share: f64 = r[5].parse().unwrap();
        let version: u32 = r[7].parse().unwrap();
        if i < 2 {
            assert_eq!(
                (share, version),
                (0.0, 0),
                "episode {i}: plain SAC before the switch"
            );
            assert_eq!(&r[6], "");
        } else {
            assert_eq!(version, 1, "episode {i}");
            // Algorithm 1 accepts an advisor candidate for every state (see docs/ALGORITHMS.md).
            assert_eq!(share, 1.0, "episode {i}");
            let idx: f64 = r[6].parse().unwrap();
            assert!((0.0..256.0).contains(&idx));
        }
    }
    let cfg = std::fs::read_to_string(out.join("config.toml")).unwrap();
    assert!(
        cfg.contains("method = \"st-pi\"") && cfg.contains("advisor_episodes = 2"),
        "{cfg}"
    );
    let latest = out.join("checkpoints/step-0000001200");
    assert!(latest.join("advisor.st").is_file() && latest.join("actor.st").is_file());

    // Resuming keeps the advisor: the episodes after the resume are still advised.
    let more = stdout_json(&run_ok(&[
        "train",
        "--resume",
        out.to_str().unwrap(),
        "--steps",
        "1600",
        "--json",
    ]));
    assert_eq!(more["episodes"], 8);
    let rows = read_rows(&out);
    assert_eq!(&rows[7][7], "1");
    assert_eq!(rows[7][5].parse::<f64>().unwrap(), 1.0);
}

/// The reset-only control: the same freeze and reset at episode I as st-pi, then the fresh
/// agent acts alone. Until the reset it is plain SAC, episode for episode.
#[test]
fn st_reset_freezes_and_resets_without_advice() {
    let dir = tempfile::tempdir().unwrap();
    let (reset, sac) = (dir.path().join("reset"), dir.path().join("sac"));
    train(&reset, "st-reset", "1200", &[]);
    train(&sac, "sac", "1200", &[]);
    let (rows, plain) = (read_rows(&reset), read_rows(&sac));
    assert_eq!(rows.len(), 6);
    for (i, r) in rows.iter().enumerate() {
        let share: f64 = r[5].parse().unwrap();
        let version: u32 = r[7].parse().unwrap();
        assert_eq!(share, 0.0, "episode {i}: no advice");
        assert_eq!(&r[6], "", "episode {i}");
        assert_eq!(
            version,
            u32::from(i >= 2),
            "episode {i}: the freeze after episode 2"
        );
    }
    assert_eq!(&rows[0][2], &plain[0][2], "plain SAC before the reset");
    assert_eq!(&rows[1][2], &plain[1][2], "plain SAC before the reset");
    assert_ne!(
        rows[2..].iter().map(|r| &r[2]).collect::<Vec<_>>(),
        plain[2..].iter().map(|r| &r[2]).collect::<Vec<_>>(),
        "the fresh agent acts with new networks"
    );
    let latest = reset.join("checkpoints/step-0000001200");
    assert!(
        latest.join("advisor.st").is_file(),
        "the frozen actor is kept"
    );
}

#[test]
fn ppr_reuses_the_advisor_about_psi_of_the_time() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ppr");
    train(&out, "st-ppr", "2000", &["--psi", "0.3"]);
    let rows = read_rows(&out);
    let after: Vec<f64> = rows[2..].iter().map(|r| r[5].parse().unwrap()).collect();
    let mean = after.iter().sum::<f64>() / after.len() as f64;
    // 1600 advised steps, Binomial(1600, 0.3): sd ~ 0.011; allow 5 sd.
    assert!((mean - 0.3).abs() < 0.06, "advisor share {mean}");
}

#[test]
fn an_advisor_from_a_file_advises_from_the_first_step() {
    let dir = tempfile::tempdir().unwrap();
    let first = dir.path().join("first");
    train(&first, "sac", "600", &[]);
    let ts = dir.path().join("advisor.pt");
    run_ok(&[
        "export",
        "--checkpoint",
        first.to_str().unwrap(),
        "--out",
        ts.to_str().unwrap(),
    ]);
    for (name, advisor) in [("snap", first.join("actor.st")), ("ts", ts.clone())] {
        let out = dir.path().join(name);
        train(
            &out,
            "st-gauss",
            "400",
            &["--advisor", advisor.to_str().unwrap()],
        );
        let rows = read_rows(&out);
        // Gaussian product: every action comes from the product, none from the advisor alone,
        // and the advisor version stays 0 (no Self-Transfer freeze with an external advisor).
        assert!(
            rows.iter()
                .all(|r| r[5].parse::<f64>().unwrap() == 0.0 && &r[7] == "0")
        );
    }
    let out = run(&[
        "train",
        "--method",
        "sac",
        "--advisor",
        ts.to_str().unwrap(),
        "--out",
        dir.path().join("bad").to_str().unwrap(),
    ]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("needs a Self-Transfer method"));
    let junk = dir.path().join("junk.pt");
    std::fs::write(&junk, b"junk").unwrap();
    let out = run(&[
        "train",
        "--method",
        "st-pi",
        "--advisor",
        junk.to_str().unwrap(),
        "--out",
        dir.path().join("bad2").to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("not loadable as TorchScript"));
}

#[test]
fn bench_intersect_prints_one_line_per_case() {
    let out = run_ok(&[
        "bench",
        "intersect",
        "--candidates",
        "64",
        "--queries",
        "5",
        "--json",
    ]);
    let text = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 16);
    for l in &lines {
        assert!(l["us_per_state"].as_f64().unwrap() > 0.0);
        assert_eq!(l["candidates"], 64);
    }
    let dims: std::collections::BTreeSet<u64> = lines
        .iter()
        .map(|l| l["act_dim"].as_u64().unwrap())
        .collect();
    assert_eq!(dims.into_iter().collect::<Vec<_>>(), [1, 3, 6, 8]);
}
