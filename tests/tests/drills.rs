//! Fault drills on the real binary: a learner killed (SIGKILL) while it writes a checkpoint,
//! and a disk that fills (a file-size limit on the process). Nothing partial is ever read, the
//! previous checkpoint survives, and `--resume` continues from the newest complete one.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use selftransfer_e2e::{KillOnDrop, binary, latest_checkpoint};

fn train_args(out: &Path, steps: u64) -> Vec<String> {
    [
        "train",
        "--env",
        "pendulum",
        "--method",
        "sac",
        "--seed",
        "4",
        "--steps",
        &steps.to_string(),
        "--hidden",
        "16,16",
        "--threads",
        "1",
        "--checkpoint-every-steps",
        "200",
        "--json",
        "--out",
        out.to_str().unwrap(),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

fn partial_checkpoints(out: &Path) -> Vec<String> {
    std::fs::read_dir(out.join("checkpoints"))
        .map(|entries| {
            entries
                .filter_map(|e| e.ok()?.file_name().into_string().ok())
                .filter(|n| n.contains(".tmp"))
                .collect()
        })
        .unwrap_or_default()
}

/// Resumes the run in `out` (its config, a new budget) to `steps`; returns its JSON summary.
fn resume(out: &Path, steps: u64) -> serde_json::Value {
    let result = Command::new(binary())
        .args(resume_args(out, steps))
        .env("RUST_LOG", "error")
        .output()
        .expect("starting the resumed run");
    assert!(
        result.status.success(),
        "the resumed run failed: {}",
        String::from_utf8_lossy(&result.stderr)
    );
    selftransfer_e2e::stdout_json(&result)
}

fn resume_args(out: &Path, steps: u64) -> Vec<String> {
    let steps = steps.to_string();
    [
        "train",
        "--resume",
        out.to_str().unwrap(),
        "--steps",
        &steps,
        "--json",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

#[test]
fn a_learner_killed_while_writing_a_checkpoint_resumes_from_the_last_complete_one() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let mut caught_writing = 0;
    for round in 0..3 {
        let args = if round == 0 {
            train_args(&out, 1_000_000)
        } else {
            resume_args(&out, 1_000_000)
        };
        let before = latest_checkpoint(&out).unwrap_or(0);
        let mut child = KillOnDrop(
            Command::new(binary())
                .args(&args)
                .env("RUST_LOG", "error")
                .stdout(Stdio::null())
                .spawn()
                .unwrap(),
        );
        // Kill it the moment a checkpoint is being written (a `.tmp` folder exists), once at
        // least two checkpoints past the start exist; if no write is caught in 60 s, kill it
        // anyway (the drill then still checks the resume).
        let start = Instant::now();
        loop {
            let written = latest_checkpoint(&out).unwrap_or(0);
            if written >= before + 400 && !partial_checkpoints(&out).is_empty() {
                child.kill();
                caught_writing += 1;
                break;
            }
            if start.elapsed() > Duration::from_secs(60) {
                child.kill();
                break;
            }
            std::thread::sleep(Duration::from_micros(200));
        }
        let latest = latest_checkpoint(&out).expect("a complete checkpoint");
        assert!(latest > before, "round {round}: {latest} after {before}");
        // The newest complete checkpoint is whole: the resumed run starts from it.
        let summary = resume(&out, latest + 200);
        assert_eq!(
            summary["env_steps"].as_u64().unwrap(),
            latest + 200,
            "round {round}: {summary}"
        );
        assert!(
            partial_checkpoints(&out).is_empty(),
            "the partial checkpoint is cleaned up: {:?}",
            partial_checkpoints(&out)
        );
    }
    eprintln!("killed while writing a checkpoint in {caught_writing} of 3 rounds");
    assert!(
        caught_writing >= 1,
        "no round caught a checkpoint being written"
    );
}

#[test]
fn a_full_disk_stops_the_run_clearly_and_keeps_the_previous_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    // Pendulum's replay grows by 36 bytes a step: with files limited to 40 KiB, checkpoints
    // fit up to about step 1100 and the one at step 1200 does not. SIGXFSZ is ignored, so the
    // write fails with EFBIG (as on a full disk, where it fails with ENOSPC).
    let args = train_args(&out, 4_000).join(" ");
    let result = Command::new("bash")
        .args([
            "-c",
            &format!("trap '' XFSZ; ulimit -f 40; exec \"$0\" {args}"),
            binary().to_str().unwrap(),
        ])
        .env("RUST_LOG", "error")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(!result.status.success(), "the run cannot finish: {stderr}");
    let last = stderr.lines().last().unwrap_or_default();
    assert!(
        last.starts_with("error: ") && last.contains("File too large"),
        "one clear line: {stderr}"
    );
    let latest = latest_checkpoint(&out).expect("the previous checkpoint is kept");
    assert!((400..4_000).contains(&latest), "{latest}");
    assert!(partial_checkpoints(&out).is_empty());
    // With room again, the run resumes from it.
    let summary = resume(&out, latest + 200);
    assert_eq!(
        summary["env_steps"].as_u64().unwrap(),
        latest + 200,
        "{summary}"
    );
}
