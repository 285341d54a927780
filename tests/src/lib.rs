//! Helpers for the end-to-end tests in `tests/`: they run the real `selftransfer` binary.

use std::path::PathBuf;
use std::process::{Command, Output};

/// The binary under test: `$SELFTRANSFER_BIN` (set by `scripts/test`), else the release or
/// debug build next to this test executable.
pub fn binary() -> PathBuf {
    if let Some(p) = std::env::var_os("SELFTRANSFER_BIN") {
        return PathBuf::from(p);
    }
    let exe = std::env::current_exe().expect("test executable path");
    let profile_dir = exe
        .parent()
        .and_then(|deps| deps.parent())
        .expect("target/<profile>/deps");
    for candidate in [
        profile_dir.join("../release/selftransfer"),
        profile_dir.join("selftransfer"),
    ] {
        if candidate.is_file() {
            return candidate;
        }
    }
    panic!(
        "no selftransfer binary found: run the suite with scripts/test (or set SELFTRANSFER_BIN)"
    );
}

/// Runs the binary with `args`; panics with its output if it fails.
pub fn run_ok(args: &[&str]) -> Output {
    let out = run(args);
    assert!(
        out.status.success(),
        "selftransfer {args:?} failed: {}\nstdout: {}\nstderr: {}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

pub fn run(args: &[&str]) -> Output {
    Command::new(binary())
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .expect("starting selftransfer")
}

pub fn stdout_json(out: &Output) -> serde_json::Value {
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text.lines().last().unwrap_or_default();
    serde_json::from_str(line).unwrap_or_else(|e| panic!("not JSON ({e}): {text}"))
}
