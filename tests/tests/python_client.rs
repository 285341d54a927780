//! The Python client (clients/python) against a live advisor: the example controller queries
//! `Intersect` every control step, bad input maps to the right status codes, and the committed
//! generated modules match the proto files.
//!
//! Needs a Python with grpcio and protobuf: `$SELFTRANSFER_PYTHON`, which `scripts/test` sets up
//! (a cached venv). Without it, each test says that it was skipped.

use std::path::{Path, PathBuf};
use std::process::Command;

use selftransfer_e2e::Service;

fn python() -> Option<PathBuf> {
    match std::env::var_os("SELFTRANSFER_PYTHON") {
        Some(p) => Some(PathBuf::from(p)),
        None => {
            eprintln!(
                "SKIPPED: SELFTRANSFER_PYTHON is not set (scripts/test sets it up); the Python client was not tested"
            );
            None
        }
    }
}

fn client_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../clients/python")
}

fn advisor() -> Service {
    Service::start(&[
        "advisor",
        "--listen",
        "127.0.0.1:0",
        "--env",
        "pendulum",
        "--seed",
        "3",
    ])
}

#[test]
fn the_example_controller_is_advised_every_step() {
    let Some(py) = python() else { return };
    let service = advisor();
    let out = Command::new(&py)
        .arg(client_dir().join("examples/controller.py"))
        .args(["--addr", &service.addr, "--steps", "100", "--seed", "1"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    println!("controller: {stdout}");
    let r: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(r["env"], "pendulum");
    assert_eq!(r["steps"], 100);
    assert_eq!(r["advisor_version"], 0);
    let share = r["advisor_share"].as_f64().unwrap();
    assert!(
        share > 0.0 && share <= 1.0,
        "some actions came from the advisor: {share}"
    );
    assert!(r["mean_accepted_index"].as_f64().unwrap() >= 0.0);
    assert!(r["return"].as_f64().unwrap().is_finite());
}

const ERRORS: &str = r#"
import json, math, sys
sys.path.insert(0, sys.argv[2])
from selftransfer_client import AdvisorClient, AdvisorError
c = AdvisorClient(sys.argv[1], retries=0)
out = {}
def code(f):
    try:
        f()
        return "OK"
    except AdvisorError as e:
        return e.code.name
    except ValueError as e:
        return "ValueError"
out["nan"] = code(lambda: c.intersect([[math.nan, 0, 0]], [[0.0]], [[0.0]]))
out["too_many"] = code(lambda: c.intersect([[1, 0, 0]], [[0.0]], [[0.0]], candidates=10**7))
out["width"] = code(lambda: c.intersect([[1, 0]], [[0.0]], [[0.0]]))
out["ok"] = code(lambda: c.intersect([[1, 0, 0]], [[0.0]], [[0.0]], seed=7))
a = c.intersect([[1, 0, 0]] * 3, [[0.0]] * 3, [[-1.0]] * 3, seed=7)
b = c.intersect([[1, 0, 0]] * 3, [[0.0]] * 3, [[-1.0]] * 3, seed=7)
out["reproducible"] = a.actions == b.actions and len(a.actions) == 3
out["act"] = len(c.act([[1, 0, 0]], deterministic=True)[0])
print(json.dumps(out))
"#;

#[test]
fn bad_input_raises_the_servers_status_codes() {
    let Some(py) = python() else { return };
    let service = advisor();
    let out = Command::new(&py)
        .args(["-c", ERRORS, &service.addr, client_dir().to_str().unwrap()])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(r["nan"], "INVALID_ARGUMENT");
    assert_eq!(r["too_many"], "OUT_OF_RANGE");
    assert_eq!(r["width"], "ValueError", "checked before sending");
    assert_eq!(r["ok"], "OK");
    assert_eq!(r["reproducible"], true);
    assert_eq!(r["act"], 1);
}

#[test]
fn the_committed_modules_match_the_protos() {
    let Some(py) = python() else { return };
    let tmp = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(tmp.path().join("selftransfer/v1")).unwrap();
    let out = Command::new(&py)
        .arg(client_dir().join("generate.py"))
        .args(["--out", tmp.path().to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for f in ["common_pb2.py", "advisor_pb2.py", "advisor_pb2_grpc.py"] {
        let fresh = std::fs::read_to_string(tmp.path().join("selftransfer/v1").join(f)).unwrap();
        let committed =
            std::fs::read_to_string(client_dir().join("selftransfer/v1").join(f)).unwrap();
        assert!(
            fresh == committed,
            "clients/python/selftransfer/v1/{f} is stale: run clients/python/generate.py"
        );
    }
}
