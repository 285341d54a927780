//! The Python client (clients/python) against live advisors: the examples query the advisor
//! every control step (blocking and asyncio, plaintext and TLS), numpy arrays go in and come
//! out, every RPC works (the stream, sample_actions, act, load_advisor with and without the
//! admin token), bad input maps to the right status codes, retries are gRPC's own, the stock
//! Python reflection client resolves the service, and the client under test is the installed
//! package with committed generated modules that match the proto files.
//!
//! Needs a Python with the client installed (grpcio, protobuf, numpy, grpcio-reflection):
//! `$SELFTRANSFER_PYTHON`, which `scripts/test` sets up with `scripts/bootstrap-python-client`
//! (a cached venv). Without it, each test says that it was skipped. The scripts it runs are in
//! clients/python/tests/; each prints one JSON line.

use std::path::{Path, PathBuf};
use std::process::Command;

use selftransfer_e2e::{Service, run_ok};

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

/// Runs `py` on `script` (a path under clients/python) with `args`; panics with its output if
/// it fails, else returns the JSON line it printed last.
fn run_python(py: &Path, script: &str, args: &[&str]) -> serde_json::Value {
    let out = Command::new(py)
        .arg(client_dir().join(script))
        .args(args)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{script}: {stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    println!("{script}: {stdout}");
    let line = stdout.lines().last().unwrap_or_default();
    serde_json::from_str(line).unwrap_or_else(|e| panic!("{script}: not JSON ({e}): {stdout}"))
}

#[test]
fn the_example_controller_is_advised_every_step() {
    let Some(py) = python() else { return };
    let service = advisor();
    let r = run_python(
        &py,
        "examples/controller.py",
        &["--addr", &service.addr, "--steps", "100", "--seed", "1"],
    );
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

#[test]
fn the_async_example_advises_a_fleet_over_one_channel() {
    let Some(py) = python() else { return };
    let service = advisor();
    let r = run_python(
        &py,
        "examples/async_pendulums.py",
        &["--addr", &service.addr, "--pendulums", "4", "--steps", "25"],
    );
    assert_eq!(r["env"], "pendulum");
    assert_eq!(
        r["act_shape"],
        serde_json::json!([4, 1]),
        "one Act for the fleet"
    );
    let returns = r["returns"].as_array().unwrap();
    assert_eq!(returns.len(), 4);
    assert!(
        returns.iter().all(|x| x.as_f64().unwrap().is_finite()),
        "{r}"
    );
    let share = r["advisor_share"].as_f64().unwrap();
    assert!(share > 0.0 && share <= 1.0, "{share}");
}

#[test]
fn bad_input_raises_the_servers_status_codes() {
    let Some(py) = python() else { return };
    let service = advisor();
    let dead = format!("127.0.0.1:{}", selftransfer_e2e::free_port());
    let r = run_python(&py, "tests/errors.py", &[&service.addr, &dead]);
    assert_eq!(r["nan"], "INVALID_ARGUMENT");
    assert_eq!(r["too_many"], "OUT_OF_RANGE");
    assert_eq!(r["bad_log_std"], "OUT_OF_RANGE");
    // Checked before sending.
    assert_eq!(r["width"], "ValueError");
    assert_eq!(r["rows"], "ValueError");
    assert_eq!(r["method"], "ValueError");
    assert_eq!(r["sample_width"], "ValueError");
    assert_eq!(r["load_neither"], "ValueError");
    assert_eq!(r["ok"], "OK");
    assert_eq!(r["reproducible"], true);
    assert_eq!(r["dead"], "UNAVAILABLE", "nothing listens there");
}

#[test]
fn numpy_arrays_go_in_one_dimensional_or_batched_and_come_out() {
    let Some(py) = python() else { return };
    let service = advisor();
    let r = run_python(&py, "tests/arrays.py", &[&service.addr]);
    assert_eq!(
        r["info"],
        serde_json::json!(["pendulum", 3, 1, [-2.0], [2.0], true])
    );
    // A 1-D observation is one state; the results are rows all the same.
    assert_eq!(
        r["one"],
        serde_json::json!([[1, 1], "float32", 1, [1], "int32"])
    );
    assert_eq!(r["one_is_a_row"], true, "1-D, a 2-D row and lists agree");
    assert_eq!(r["batch"], serde_json::json!([[5, 1], 5, [5], true]));
    for m in ["sampled", "gaussian-product", "min", "ppr", "default"] {
        assert_eq!(r["methods"][m], serde_json::json!([5, 1]), "{m}");
    }
    assert_eq!(
        r["act"],
        serde_json::json!([[5, 1], [5, 1], [5, 1], true, true])
    );
    assert_eq!(r["act_one"], serde_json::json!([1, 1]));
    assert_eq!(r["samples"], serde_json::json!([[64, 1], true, true, 0]));
    assert_eq!(r["samples_of_two"], "ValueError");
    assert_eq!(r["three_d"], "ValueError");
    assert_eq!(r["ragged"], "ValueError");
    assert_eq!(r["scaled"], serde_json::json!([-2.0, 0.0, 2.0]));
}

#[test]
fn intersect_stream_answers_in_order_and_survives_a_refused_query() {
    let Some(py) = python() else { return };
    let service = advisor();
    let r = run_python(&py, "tests/stream.py", &[&service.addr]);
    // Request ids default to the query's position; one given is echoed.
    assert_eq!(r["ids"], serde_json::json!([0, 1, 42, 3]));
    assert_eq!(
        r["errors"],
        serde_json::json!([null, "INVALID_ARGUMENT", null, null])
    );
    assert_eq!(
        r["shapes"],
        serde_json::json!([[2, 1], null, [1, 1], [2, 1]])
    );
    assert_eq!(r["same_as_unary"], true);
    assert_eq!(r["nan_message"], true);
    assert_eq!(r["taken"], true, "a stream left early is cancelled");
    let bad = r["bad_width"].as_str().unwrap();
    assert!(bad.starts_with("ValueError after [0]"), "{bad}");
    assert_eq!(r["still_serving"], serde_json::json!([1, 1]));
}

#[test]
fn the_async_client_makes_every_call() {
    let Some(py) = python() else { return };
    let service = advisor();
    let r = run_python(&py, "tests/async_client.py", &[&service.addr]);
    assert_eq!(r["info"], serde_json::json!(["pendulum", 3, 1]));
    assert_eq!(r["intersect"][0], serde_json::json!([3, 1]));
    assert_eq!(r["one"], serde_json::json!([1, 1]));
    assert_eq!(r["concurrent"], 16);
    assert_eq!(r["act"], serde_json::json!([[3, 1], [3, 1]]));
    assert_eq!(r["samples"], serde_json::json!([32, 1]));
    assert_eq!(
        r["stream"],
        serde_json::json!([
            [0, "OK"],
            [1, "OK"],
            [2, "INVALID_ARGUMENT"],
            [3, "OK"],
            [4, "OK"]
        ])
    );
    assert_eq!(
        r["stream_of_a_list"],
        serde_json::json!([[3, 1], [3, 1], [3, 1]])
    );
    assert_eq!(r["nan"], "INVALID_ARGUMENT");
    assert_eq!(r["width"], "ValueError");
    assert_eq!(r["unauthenticated"], "UNAUTHENTICATED");
    assert_eq!(r["same_as_sync"], true);
    assert_eq!(r["same_act"], true);
}

#[test]
fn the_python_client_verifies_a_live_advisors_tls() {
    let Some(py) = python() else { return };
    let dir = tempfile::tempdir().unwrap();
    selftransfer_e2e::make_certs(dir.path(), "");
    selftransfer_e2e::make_certs(dir.path(), "other-");
    let p = |f: &str| dir.path().join(f).to_str().unwrap().to_owned();
    let (cert, key, ca, other_ca) = (
        p("server.pem"),
        p("server.key"),
        p("ca.pem"),
        p("other-ca.pem"),
    );
    let advisor = Service::start(&[
        "advisor",
        "--listen",
        "127.0.0.1:0",
        "--env",
        "pendulum",
        "--seed",
        "3",
        "--tls-cert",
        &cert,
        "--tls-key",
        &key,
    ]);
    let r = run_python(&py, "tests/tls.py", &[&advisor.addr, &ca, &other_ca]);
    for trusted in ["ca_path", "ca_pathlib", "ca_bytes", "ca_text", "localhost"] {
        assert_eq!(r[trusted], "OK", "{trusted}: {r}");
    }
    // The name in the certificate is checked; plaintext and other CAs are refused.
    for refused in ["wrong_name", "plaintext", "system_cas", "other_ca"] {
        assert!(
            matches!(
                r[refused].as_str(),
                Some("UNAVAILABLE" | "DEADLINE_EXCEEDED")
            ),
            "{refused}: {r}"
        );
    }
    assert_eq!(r["key_without_chain"], "ValueError");
    assert_eq!(r["async"], "pendulum (2, 1)");

    // The example controller over TLS.
    let c = run_python(
        &py,
        "examples/controller.py",
        &["--addr", &advisor.addr, "--steps", "20", "--tls-ca", &ca],
    );
    assert_eq!(c["steps"], 20);
    assert!(c["return"].as_f64().unwrap().is_finite());
}

#[test]
fn load_advisor_needs_the_admin_token() {
    let Some(py) = python() else { return };
    let dir = tempfile::tempdir().unwrap();
    // A small real training run (one episode) leaves an actor snapshot to load.
    let out = dir.path().join("run");
    run_ok(&[
        "train",
        "--env",
        "pendulum",
        "--steps",
        "200",
        "--random-steps",
        "200",
        "--hidden",
        "32,32",
        "--checkpoint-every-steps",
        "200",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    let snapshot = std::fs::read_dir(out.join("checkpoints"))
        .unwrap()
        .map(|e| e.unwrap().path().join("actor.st"))
        .find(|p| p.is_file())
        .expect("a checkpoint with actor.st");
    let token = "python-admin-token-456";
    let token_file = dir.path().join("admin.token");
    std::fs::write(&token_file, format!("{token}\n")).unwrap();
    let service = selftransfer_e2e::start_pendulum_advisor("127.0.0.1:0", &token_file, &[]);
    let r = run_python(
        &py,
        "tests/load_advisor.py",
        &[&service.addr, token, snapshot.to_str().unwrap()],
    );
    assert_eq!(r["no_token"], "UNAUTHENTICATED");
    assert_eq!(r["wrong_token"], "UNAUTHENTICATED");
    assert_eq!(r["garbage"], "INVALID_ARGUMENT", "the token was accepted");
    assert_eq!(r["version_before"], 0);
    assert_eq!(r["loaded"], serde_json::json!([5, 0]));
    assert_eq!(r["info"], serde_json::json!([5, "snapshot"]));
    assert_eq!(r["answer_version"], 5);
    assert_eq!(r["stale"], "FAILED_PRECONDITION");
    assert_eq!(r["bytes"], serde_json::json!([6, 5]));
}

#[test]
fn retries_are_grpcs_own_service_config() {
    let Some(py) = python() else { return };
    // Against a stand-in service in the script's own process: "OK after N" is N attempts.
    let r = run_python(&py, "tests/retries.py", &[]);
    assert_eq!(r["unavailable_twice"], "OK after 3");
    assert_eq!(r["exhausted_four_times"], "OK after 5");
    assert_eq!(r["exhausted_always"], "RESOURCE_EXHAUSTED after 5");
    assert_eq!(r["no_retries"], "RESOURCE_EXHAUSTED after 1");
    assert_eq!(r["two_retries"], "UNAVAILABLE after 3");
    assert_eq!(
        r["invalid_argument"], "INVALID_ARGUMENT after 1",
        "not retried"
    );
    assert_eq!(r["async_exhausted_twice"], "OK after 3");
    assert_eq!(
        r["too_many_retries"], "ValueError",
        "gRPC allows 5 attempts"
    );
    assert_eq!(r["authorization"], serde_json::json!(["Bearer t0ken"]));
}

#[test]
fn pythons_stock_reflection_client_resolves_the_advisor_service() {
    let Some(py) = python() else { return };
    let service = advisor();
    // grpcio-reflection's ProtoReflectionDescriptorDatabase speaks reflection v1alpha.
    let r = run_python(&py, "tests/reflection.py", &[&service.addr]);
    let services = r["services"].as_array().unwrap();
    assert!(
        services.contains(&serde_json::json!("selftransfer.v1.AdvisorService")),
        "{r}"
    );
    assert_eq!(r["file"], "selftransfer/v1/advisor.proto");
    let methods = &r["methods"];
    assert_eq!(
        methods["Intersect"],
        serde_json::json!([
            "selftransfer.v1.IntersectRequest",
            "selftransfer.v1.IntersectResponse",
            false,
            false
        ])
    );
    assert_eq!(
        methods["IntersectStream"],
        serde_json::json!([
            "selftransfer.v1.IntersectRequest",
            "selftransfer.v1.IntersectStreamResponse",
            true,
            true
        ])
    );
    for m in ["Info", "SampleActions", "Act", "LoadAdvisor"] {
        assert!(methods[m].is_array(), "{m}: {r}");
    }
    assert_eq!(methods.as_object().unwrap().len(), 6);
    assert!(
        r["intersect_request_fields"]
            .as_array()
            .unwrap()
            .contains(&serde_json::json!("learner_log_std"))
    );
}

#[test]
fn the_client_under_test_is_the_installed_package() {
    let Some(py) = python() else { return };
    let r = run_python(&py, "tests/installed.py", &[client_dir().to_str().unwrap()]);
    assert_eq!(r["from_source_tree"], false, "{r}");
    assert_eq!(
        r["same_as_source"],
        serde_json::json!([]),
        "the installed client is stale: run scripts/bootstrap-python-client"
    );
    assert_eq!(r["typed"], serde_json::json!([true, true, true]));
    assert_eq!(r["pb_next_to_client"], true);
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
    for f in [
        "common_pb2.py",
        "common_pb2.pyi",
        "advisor_pb2.py",
        "advisor_pb2.pyi",
        "advisor_pb2_grpc.py",
    ] {
        let fresh = std::fs::read_to_string(tmp.path().join("selftransfer/v1").join(f)).unwrap();
        let committed =
            std::fs::read_to_string(client_dir().join("selftransfer/v1").join(f)).unwrap();
        assert!(
            fresh == committed,
            "clients/python/selftransfer/v1/{f} is stale: run clients/python/generate.py"
        );
    }
}
