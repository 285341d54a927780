//! TLS on the gRPC endpoints: an advisor and a learner serve TLS with a certificate signed by a
//! test CA; clients that trust the CA get answers, plaintext clients and clients trusting
//! another CA are refused, and bad certificate files are clear errors at start-up.

use selftransfer_e2e::{Service, run, run_ok, stdout_json};

#[test]
fn services_serve_tls_and_clients_verify_it() {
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
        "--tls-cert",
        &cert,
        "--tls-key",
        &key,
    ]);
    // A client that trusts the CA is served.
    let health = run_ok(&["health", "--addr", &advisor.addr, "--tls-ca", &ca]);
    assert_eq!(String::from_utf8_lossy(&health.stdout).trim(), "SERVING");
    let answer = stdout_json(&run_ok(&[
        "advise",
        "--addr",
        &advisor.addr,
        "--tls-ca",
        &ca,
        "--obs",
        "[1,0,0]",
        "--mean",
        "[0.2]",
        "--log-std",
        "[-1]",
        "--seed",
        "3",
    ]));
    assert_eq!(answer["actions"].as_array().unwrap().len(), 1, "{answer}");
    // The name in the certificate is checked: "localhost" is in it, "example.org" is not.
    let localhost = advisor.addr.replace("127.0.0.1", "localhost");
    assert!(
        run(&["health", "--addr", &localhost, "--tls-ca", &ca])
            .status
            .success()
    );
    let wrong_name = run(&[
        "health",
        "--addr",
        &advisor.addr,
        "--tls-ca",
        &ca,
        "--tls-domain",
        "example.org",
    ]);
    assert!(!wrong_name.status.success());
    // Plaintext, and a client that trusts another CA, are refused.
    assert!(
        !run(&["health", "--addr", &advisor.addr, "--timeout-s", "2"])
            .status
            .success()
    );
    let untrusted = run(&["health", "--addr", &advisor.addr, "--tls-ca", &other_ca]);
    assert!(!untrusted.status.success());
    // The same flags come from the environment.
    let via_env = std::process::Command::new(selftransfer_e2e::binary())
        .args(["health", "--addr", &advisor.addr])
        .env("SELFTRANSFER_TLS_CA", &ca)
        .output()
        .unwrap();
    assert!(via_env.status.success());

    // The learner serves TLS too.
    let out = dir.path().join("run");
    let learner = Service::start(&[
        "learner",
        "--listen",
        "127.0.0.1:0",
        "--env",
        "pendulum",
        "--method",
        "sac",
        "--steps",
        "1000",
        "--out",
        out.to_str().unwrap(),
        "--tls-cert",
        &cert,
        "--tls-key",
        &key,
    ]);
    let status = stdout_json(&run_ok(&[
        "status",
        "--learner",
        &learner.addr,
        "--tls-ca",
        &ca,
    ]));
    assert_eq!(status["env_steps"], 0);
    assert!(
        !run(&["status", "--learner", &learner.addr, "--timeout-s", "2"])
            .status
            .success()
    );
}

#[test]
fn bad_tls_files_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let garbage = dir.path().join("garbage.pem");
    std::fs::write(&garbage, "not a certificate").unwrap();
    let g = garbage.to_str().unwrap();
    let half = run(&["advisor", "--listen", "127.0.0.1:0", "--tls-cert", g]);
    assert!(String::from_utf8_lossy(&half.stderr).contains("--tls-cert and --tls-key go together"));
    let bad = run(&[
        "advisor",
        "--listen",
        "127.0.0.1:0",
        "--tls-cert",
        g,
        "--tls-key",
        g,
    ]);
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(
        !bad.status.success() && err.contains("not a PEM file"),
        "{err}"
    );
    let missing = run(&["health", "--tls-ca", "/nonexistent/ca.pem"]);
    let err = String::from_utf8_lossy(&missing.stderr);
    assert!(
        !missing.status.success() && err.contains("/nonexistent/ca.pem"),
        "{err}"
    );
}
