//! The compose smoke test: build the image, bring the cluster up (advisor, learner, 2 actors)
//! on Pendulum with st-pi, wait for the advisor version to switch, read the learner's
//! `Status`, take the cluster down and up again and see it resume from its checkpoint, tear
//! everything down. Runs when a Docker engine and docker-compose are available, and says that
//! it was skipped when not.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

const PROJECT: &str = "selftransfer-e2e";
const IMAGE: &str = "selftransfer:e2e";

fn deploy() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy")
}

fn ok(cmd: &mut Command) -> Output {
    let out = cmd.output().expect("starting a command");
    assert!(
        out.status.success(),
        "{cmd:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

struct Cluster {
    dir: tempfile::TempDir,
}

impl Cluster {
    fn compose(&self) -> Command {
        let mut c = Command::new("docker-compose");
        c.args(["-p", PROJECT, "-f"])
            .arg(self.dir.path().join("docker-compose.yml"))
            .env("SELFTRANSFER_IMAGE", IMAGE)
            .env("SELFTRANSFER_ENV", "pendulum")
            .env("SELFTRANSFER_METHOD", "st-pi")
            .env("SELFTRANSFER_STEPS", "20000")
            .env("SELFTRANSFER_ADVISOR_EPISODES", "2")
            .env("SELFTRANSFER_CHECKPOINT_EVERY_STEPS", "400")
            .env("SELFTRANSFER_ACTOR_ENVS", "1")
            .env("RUST_LOG", "warn");
        c
    }

    fn status(&self) -> Option<serde_json::Value> {
        let out = self
            .compose()
            .args(["exec", "-T", "learner", "selftransfer", "status"])
            .output()
            .ok()?;
        serde_json::from_slice(&out.stdout).ok()
    }

    fn wait_for(&self, what: &str, done: impl Fn(&serde_json::Value) -> bool) -> serde_json::Value {
        let start = Instant::now();
        loop {
            if let Some(s) = self.status()
                && done(&s)
            {
                return s;
            }
            if start.elapsed() > Duration::from_secs(300) {
                let logs = self
                    .compose()
                    .args(["logs", "--tail", "40"])
                    .output()
                    .unwrap();
                panic!(
                    "timed out waiting for {what}; last status {:?}\n{}",
                    self.status(),
                    String::from_utf8_lossy(&logs.stdout)
                );
            }
            std::thread::sleep(Duration::from_secs(2));
        }
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let _ = self
            .compose()
            .args(["down", "-v", "--timeout", "5"])
            .output();
    }
}

fn docker_available() -> bool {
    let ok = |c: &mut Command| c.output().is_ok_and(|o| o.status.success());
    ok(Command::new("docker").arg("info")) && ok(Command::new("docker-compose").arg("version"))
}

/// The base image: one already present, else built locally (deploy/build-base-image).
fn base_image() -> String {
    for tag in ["debian:bookworm-slim", "selftransfer/debian:bookworm-slim"] {
        if Command::new("docker")
            .args(["image", "inspect", tag])
            .output()
            .is_ok_and(|o| o.status.success())
        {
            return tag.into();
        }
    }
    ok(&mut Command::new(deploy().join("build-base-image")));
    "selftransfer/debian:bookworm-slim".into()
}

#[test]
fn the_compose_cluster_trains_switches_and_resumes() {
    if !docker_available() {
        eprintln!(
            "SKIPPED: no Docker engine or docker-compose here; the compose cluster was not tested"
        );
        return;
    }
    let base = base_image();
    let built = Instant::now();
    ok(Command::new(deploy().join("build-image")).args(["--base", &base, "--tag", IMAGE]));
    println!(
        "image {IMAGE} built in {:.0}s",
        built.elapsed().as_secs_f64()
    );
    let size =
        ok(Command::new("docker").args(["image", "inspect", "--format", "{{.Size}}", IMAGE]));
    println!(
        "image size: {} bytes",
        String::from_utf8_lossy(&size.stdout).trim()
    );

    let dir = tempfile::tempdir().unwrap();
    for f in ["docker-compose.yml", "config/train.toml"] {
        let dst = dir.path().join(f);
        std::fs::create_dir_all(dst.parent().unwrap()).unwrap();
        std::fs::copy(deploy().join(f), dst).unwrap();
    }
    std::fs::write(dir.path().join("admin.token"), "e2e-admin-token\n").unwrap();
    std::fs::write(dir.path().join("actor.token"), "e2e-actor-token\n").unwrap();
    let cluster = Cluster { dir };
    let _ = cluster.compose().args(["down", "-v"]).output();
    ok(cluster.compose().args(["up", "-d", "--scale", "actor=2"]));

    let switched = cluster.wait_for("the advisor switch", |s| s["advisor_version"] == 1);
    println!("switched: {switched}");
    assert!(switched["episodes"].as_u64().unwrap() >= 2);
    let live = cluster.wait_for("two live actors", |s| s["live_actors"] == 2);
    println!("status: {live}");
    let before = cluster.wait_for("a checkpoint after the switch", |s| {
        s["env_steps"].as_u64().unwrap() >= 1200
    });
    let logs = ok(cluster.compose().args(["logs", "learner", "advisor"]));
    let logs = String::from_utf8_lossy(&logs.stdout);
    assert!(
        !logs.contains("e2e-admin-token") && !logs.contains("e2e-actor-token"),
        "the tokens never appear in logs"
    );

    // Down and up again: the learner resumes from its checkpoint in the volume.
    ok(cluster.compose().args(["down", "--timeout", "5"]));
    ok(cluster.compose().args(["up", "-d", "--scale", "actor=2"]));
    let resumed = cluster.wait_for("the resumed learner", |s| {
        s["env_steps"].as_u64().unwrap() > 0
    });
    println!("resumed: {resumed} (before the restart: {before})");
    assert_eq!(
        resumed["advisor_version"], 1,
        "the switch survives the restart"
    );
    assert!(
        resumed["env_steps"].as_u64().unwrap() >= 800,
        "it continues from a checkpoint"
    );
}
