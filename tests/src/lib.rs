//! Helpers for the end-to-end tests in `tests/`: they run the real `selftransfer` binary.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};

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

/// A service process of the binary (`advisor`, ...) listening on a loopback port; killed on
/// drop.
pub struct Service {
    pub child: Child,
    /// `host:port` it serves on.
    pub addr: String,
}

impl Service {
    /// Starts `selftransfer <args>` (which must include `--listen 127.0.0.1:0`) and waits for
    /// the JSON line on stdout that says where it listens.
    pub fn start(args: &[&str]) -> Service {
        let mut child = Command::new(binary())
            .args(args)
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("starting selftransfer");
        let stdout = child.stdout.take().expect("piped stdout");
        let mut reader = BufReader::new(stdout);
        let mut line = String::new();
        reader
            .read_line(&mut line)
            .expect("reading the service's first line");
        // Keep reading, so that the service never writes into a closed pipe.
        std::thread::spawn(move || {
            for line in reader.lines().map_while(Result::ok) {
                println!("[service] {line}");
            }
        });
        let event: serde_json::Value = serde_json::from_str(&line)
            .unwrap_or_else(|e| panic!("selftransfer {args:?} did not start ({e}): {line:?}"));
        assert_eq!(event["event"], "listening", "{event}");
        let addr = event["addr"].as_str().expect("addr").to_owned();
        Service { child, addr }
    }

    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// Sends SIGKILL and waits.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Service {
    fn drop(&mut self) {
        self.kill();
    }
}

/// `GET path` over plain HTTP/1.1 (for /metrics endpoints); the whole response, headers
/// included.
pub fn http_get(addr: &str, path: &str) -> String {
    use std::io::{Read, Write};
    let mut http = std::net::TcpStream::connect(addr).expect("connecting for HTTP");
    write!(
        http,
        "GET {path} HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut text = String::new();
    http.read_to_string(&mut text).unwrap();
    text
}

/// Each metric family of a `/metrics` response (headers included) and its type, as the
/// reference parser reads it: the OpenMetrics parser of Python's `prometheus_client`, which
/// rejects what the format does not allow. `None` (and a line saying it was skipped) without
/// `$SELFTRANSFER_PYTHON`, which `scripts/test` sets up.
pub fn openmetrics_types(response: &str) -> Option<std::collections::BTreeMap<String, String>> {
    let Some(python) = std::env::var_os("SELFTRANSFER_PYTHON") else {
        eprintln!("SKIPPED: SELFTRANSFER_PYTHON is not set; the metrics were not parsed");
        return None;
    };
    let body = response
        .split_once("\r\n\r\n")
        .map_or(response, |(_, body)| body);
    const PARSE: &str = "import json, sys\n\
        from prometheus_client.openmetrics.parser import text_string_to_metric_families\n\
        families = text_string_to_metric_families(sys.stdin.read())\n\
        print(json.dumps({f.name: f.type for f in families}))\n";
    let mut child = Command::new(python)
        .args(["-c", PARSE])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("starting the Python metrics parser");
    use std::io::Write;
    child
        .stdin
        .take()
        .expect("stdin")
        .write_all(body.as_bytes())
        .expect("writing to the parser");
    let out = child.wait_with_output().expect("the parser's output");
    assert!(
        out.status.success(),
        "the OpenMetrics parser refused the exposition: {}\n{body}",
        String::from_utf8_lossy(&out.stderr)
    );
    Some(serde_json::from_slice(&out.stdout).expect("the parser's JSON"))
}

/// A child process killed (SIGKILL) when dropped, so a failing test leaves nothing running.
pub struct KillOnDrop(pub Child);

impl KillOnDrop {
    pub fn kill(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        self.kill();
    }
}

/// `selftransfer advisor` for Pendulum listening on `listen` (`127.0.0.1:0` for any port), its
/// admin token in `token_file`, with `extra` flags.
pub fn start_pendulum_advisor(listen: &str, token_file: &Path, extra: &[&str]) -> Service {
    let mut args = vec![
        "advisor",
        "--listen",
        listen,
        "--env",
        "pendulum",
        "--admin-token-file",
        token_file.to_str().expect("a UTF-8 path"),
    ];
    args.extend_from_slice(extra);
    Service::start(&args)
}

/// Sends `kill -SIG` to process `pid` (`STOP`, `CONT`, ...).
pub fn signal(pid: u32, sig: &str) {
    let ok = Command::new("kill")
        .args([&format!("-{sig}"), &pid.to_string()])
        .status()
        .expect("running kill")
        .success();
    assert!(ok, "kill -{sig} {pid}");
}

/// A free loopback port (for a service whose address another must know before it starts).
///
/// Taken below Linux's ephemeral range (32768-60999 by default), which the kernel hands out to
/// outgoing connections: a service restarted on its port during a test (while its clients
/// keep dialling it) can then never find the port taken by one of those connections.
pub fn free_port() -> u16 {
    use std::sync::atomic::{AtomicU32, Ordering};
    const FIRST: u32 = 20_000;
    const COUNT: u32 = 12_000;
    // Each test process starts at its own place in the range; tests within it take turns.
    static NEXT: AtomicU32 = AtomicU32::new(0);
    let start = std::process::id().wrapping_mul(2_654_435_761) % COUNT;
    for _ in 0..COUNT {
        let port = (FIRST + (start + NEXT.fetch_add(1, Ordering::Relaxed)) % COUNT) as u16;
        if std::net::TcpListener::bind(("127.0.0.1", port)).is_ok() {
            return port;
        }
    }
    panic!("no free loopback port in {FIRST}..{}", FIRST + COUNT)
}

/// The learner service's `Status` on a loopback port (`None` while it does not answer).
pub async fn learner_status(port: u16) -> Option<selftransfer_proto::v1::StatusResponse> {
    use selftransfer_proto::v1 as pb;
    let mut c = pb::learner_service_client::LearnerServiceClient::connect(format!(
        "http://127.0.0.1:{port}"
    ))
    .await
    .ok()?;
    c.status(pb::StatusRequest {})
        .await
        .ok()
        .map(|r| r.into_inner())
}

/// Polls the learner's status until `done` holds (panics with the last status after
/// `timeout`).
pub async fn wait_for_status(
    port: u16,
    what: &str,
    timeout: std::time::Duration,
    done: impl Fn(&selftransfer_proto::v1::StatusResponse) -> bool,
) -> selftransfer_proto::v1::StatusResponse {
    let start = std::time::Instant::now();
    let mut last = None;
    while start.elapsed() < timeout {
        if let Some(s) = learner_status(port).await {
            if done(&s) {
                return s;
            }
            last = Some(s);
        }
        tokio::time::sleep(std::time::Duration::from_millis(200)).await;
    }
    panic!("timed out waiting for {what}; last status {last:?}");
}

/// The step of the latest checkpoint in a run folder (`checkpoints/step-N`), if any.
pub fn latest_checkpoint(run: &Path) -> Option<u64> {
    std::fs::read_dir(run.join("checkpoints"))
        .ok()?
        .filter_map(|e| {
            let name = e.ok()?.file_name().into_string().ok()?;
            name.strip_prefix("step-")?.parse().ok()
        })
        .max()
}

/// Writes `{prefix}ca.pem` (a test CA) and `{prefix}server.pem` / `{prefix}server.key` (a
/// certificate for localhost and 127.0.0.1 that it signs) into `dir`.
pub fn make_certs(dir: &Path, prefix: &str) {
    // Distinct subject names: BoringSSL (gRPC's TLS) takes a leaf whose subject equals its
    // issuer for self-signed, and rcgen gives every certificate the same default name.
    let mut ca_params = rcgen::CertificateParams::new(Vec::<String>::new()).unwrap();
    ca_params.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Unconstrained);
    ca_params.distinguished_name.push(
        rcgen::DnType::CommonName,
        format!("selftransfer test {prefix}CA"),
    );
    let ca = rcgen::CertifiedIssuer::self_signed(ca_params, rcgen::KeyPair::generate().unwrap())
        .unwrap();
    let key = rcgen::KeyPair::generate().unwrap();
    let mut server_params =
        rcgen::CertificateParams::new(vec!["localhost".to_owned(), "127.0.0.1".to_owned()])
            .unwrap();
    server_params
        .distinguished_name
        .push(rcgen::DnType::CommonName, "localhost");
    let cert = server_params.signed_by(&key, &ca).unwrap();
    std::fs::write(dir.join(format!("{prefix}ca.pem")), ca.pem()).unwrap();
    std::fs::write(dir.join(format!("{prefix}server.pem")), cert.pem()).unwrap();
    std::fs::write(dir.join(format!("{prefix}server.key")), key.serialize_pem()).unwrap();
}
