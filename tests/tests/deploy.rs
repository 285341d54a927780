//! The deployment files: the Kubernetes manifests validate against the Kubernetes schemas
//! (kubernetes-validate, strict), and the compose file is well-formed for docker-compose.
//!
//! Needs `$SELFTRANSFER_PYTHON` with kubernetes-validate (scripts/test sets it up); the compose
//! check needs docker-compose. Each test says when it was skipped.

use std::path::{Path, PathBuf};
use std::process::Command;

fn deploy() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy")
}

const MANIFESTS: [&str; 6] = [
    "configmap.yaml",
    "advisor.yaml",
    "learner.yaml",
    "actor.yaml",
    "actor-hpa.yaml",
    "secret.example.yaml",
];

fn validate(py: &Path, files: &[PathBuf]) -> std::process::Output {
    Command::new(py)
        .args([
            "-m",
            "kubernetes_validate",
            "--strict",
            "--kubernetes-version",
            "1.30.0",
        ])
        .args(files)
        .output()
        .expect("running kubernetes-validate")
}

#[test]
fn kubernetes_manifests_validate_against_the_schemas() {
    let Some(py) = std::env::var_os("SELFTRANSFER_PYTHON").map(PathBuf::from) else {
        eprintln!("SKIPPED: SELFTRANSFER_PYTHON is not set (scripts/test sets it up)");
        return;
    };
    let files: Vec<PathBuf> = MANIFESTS
        .iter()
        .map(|f| deploy().join("k8s").join(f))
        .collect();
    let out = validate(&py, &files);
    let text =
        String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    println!("{text}");
    assert!(out.status.success(), "{text}");
    // Every resource of every file was checked: 2 in advisor.yaml and learner.yaml, 1 elsewhere.
    assert_eq!(text.matches(" passed for resource ").count(), 8, "{text}");
    // The kustomization lists every manifest but the example secret.
    let kustomization = std::fs::read_to_string(deploy().join("k8s/kustomization.yaml")).unwrap();
    for f in &MANIFESTS[..5] {
        assert!(kustomization.contains(f), "kustomization.yaml lacks {f}");
    }

    // The validator does catch a broken manifest (a string where an integer belongs, and a
    // misspelt field).
    let tmp = tempfile::tempdir().unwrap();
    let broken = tmp.path().join("actor.yaml");
    let text = std::fs::read_to_string(&files[3]).unwrap();
    std::fs::write(&broken, text.replace("replicas: 3", "replicas: three")).unwrap();
    assert!(
        !validate(&py, std::slice::from_ref(&broken))
            .status
            .success()
    );
    let text = std::fs::read_to_string(&files[1]).unwrap();
    std::fs::write(&broken, text.replace("containerPort", "containerPrt")).unwrap();
    assert!(!validate(&py, &[broken]).status.success());
}

#[test]
fn the_compose_file_is_well_formed() {
    if Command::new("docker-compose")
        .arg("version")
        .output()
        .is_err()
    {
        eprintln!("SKIPPED: docker-compose is not installed");
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    // A copy beside a token file, so that the secret's file exists.
    for f in ["docker-compose.yml", "config/train.toml"] {
        let dst = tmp.path().join(f);
        std::fs::create_dir_all(dst.parent().unwrap()).unwrap();
        std::fs::copy(deploy().join(f), dst).unwrap();
    }
    std::fs::write(tmp.path().join("admin.token"), "test-token\n").unwrap();
    std::fs::write(tmp.path().join("actor.token"), "test-actor-token\n").unwrap();
    let out = Command::new("docker-compose")
        .args([
            "-f",
            tmp.path().join("docker-compose.yml").to_str().unwrap(),
            "config",
        ])
        .env("SELFTRANSFER_ENV", "pendulum")
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for needle in [
        "advisor:",
        "learner:",
        "actor:",
        "--env=pendulum",
        "service_healthy",
        "admin_token",
        "--actor-token-file=/run/secrets/actor_token",
    ] {
        assert!(text.contains(needle), "{needle} not in\n{text}");
    }
}
