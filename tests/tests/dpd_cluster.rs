//! Dual Policy Distillation in the cluster: two real `selftransfer learner --method dpd`
//! processes, each with its own actor, feed each other's distillation over gRPC
//! (`LearnerService.DistillBatches`). One partner is killed and resumed: the other goes on
//! training (counting the updates it could not distil) and picks up again.

use std::path::Path;
use std::time::Duration;

use selftransfer_e2e::{KillOnDrop, Service, free_port, learner_status as status};
use selftransfer_proto::v1 as pb;
use selftransfer_proto::v1::learner_service_client::LearnerServiceClient;
use tonic::Code;

/// Steps of both learners together (method dpd gives each half) until the test ends the runs:
/// far more than the test's phases take on any machine. The test ends each run by resuming it
/// with a budget just past its checkpoint.
const OPEN_ENDED_STEPS: u64 = 20_000_000;

/// The `--steps` (both learners together) that ends a learner's run 800 steps after its
/// latest checkpoint.
fn budget_past_checkpoint(out: &Path) -> u64 {
    2 * (selftransfer_e2e::latest_checkpoint(out).expect("a checkpoint") + 800)
}

fn learner(k: u32, port: u16, partner: u16, out: &Path, steps: u64, extra: &[&str]) -> Service {
    let (listen, partner) = (format!("127.0.0.1:{port}"), format!("127.0.0.1:{partner}"));
    let (k, steps) = (k.to_string(), steps.to_string());
    let mut args = vec![
        "learner",
        "--listen",
        &listen,
        "--dpd-partner",
        &partner,
        "--dpd-learner",
        &k,
        "--env",
        "pendulum",
        "--method",
        "dpd",
        "--preset",
        "sb3",
        "--seed",
        "3",
        "--steps",
        &steps,
        "--hidden",
        "32,32",
        "--batch-size",
        "64",
        "--dpd-batch-size",
        "64",
        "--threads",
        "1",
        "--batch-transitions",
        "20",
        "--checkpoint-every-steps",
        "400",
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    Service::start(&args)
}

fn actor(learner_port: u16, name: &str) -> KillOnDrop {
    let child = std::process::Command::new(selftransfer_e2e::binary())
        .args([
            "actor",
            "--learner",
            &format!("127.0.0.1:{learner_port}"),
            "--envs",
            "1",
            "--name",
            name,
        ])
        .env("RUST_LOG", "error")
        .stdout(std::process::Stdio::null())
        .spawn()
        .expect("starting an actor");
    KillOnDrop(child)
}

async fn client(port: u16) -> LearnerServiceClient<tonic::transport::Channel> {
    LearnerServiceClient::connect(format!("http://127.0.0.1:{port}"))
        .await
        .expect("connecting to the learner")
        .max_decoding_message_size(64 << 20)
}

/// Polls the learner's status until `done` holds (panics with the last status after 180 s).
async fn wait_for(
    port: u16,
    what: &str,
    done: impl Fn(&pb::StatusResponse) -> bool,
) -> pb::StatusResponse {
    selftransfer_e2e::wait_for_status(port, what, Duration::from_secs(180), done).await
}

async fn distill_batches(
    port: u16,
    batch_size: u32,
    batches: u32,
) -> Result<pb::DistillBatchesResponse, tonic::Status> {
    client(port)
        .await
        .distill_batches(pb::DistillBatchesRequest {
            batch_size,
            batches,
        })
        .await
        .map(|r| r.into_inner())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_learners_distil_from_each_other_and_survive_a_partner_restart() {
    let dir = tempfile::tempdir().unwrap();
    let (p0, p1) = (free_port(), free_port());
    let (out0, out1) = (dir.path().join("learner-0"), dir.path().join("learner-1"));
    let mut l0 = learner(0, p0, p1, &out0, OPEN_ENDED_STEPS, &[]);
    let mut l1 = learner(1, p1, p0, &out1, OPEN_ENDED_STEPS, &[]);

    // Before any transition there is nothing to serve; bad sizes are refused.
    let e = distill_batches(p0, 64, 1).await.unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition, "{e:?}");
    assert!(e.message().contains("empty"), "{e:?}");
    for (b, k) in [(0, 1), (64, 0), (512, 200)] {
        let e = distill_batches(p0, b, k).await.unwrap_err();
        assert_eq!(e.code(), Code::OutOfRange, "{b} x {k}: {e:?}");
    }

    let _a0 = actor(p0, "a0");
    let mut a1 = actor(p1, "a1");
    // Both distil: each update past the start takes its partner's batch.
    let s0 = wait_for(p0, "learner 0 to distil", |s| s.distill_steps >= 200).await;
    // (and learner 1 has written a checkpoint to resume from: every 400 steps)
    let s1 = wait_for(p1, "learner 1 to distil", |s| {
        s.distill_steps >= 200 && s.env_steps >= 600
    })
    .await;
    assert!(s0.partner_env_steps > 0 && s1.partner_env_steps > 0);
    // Each learner's replay holds only its own transitions (the partner's states are read,
    // never inserted): with a buffer far from full, its size is its own step count.
    for s in [&s0, &s1] {
        assert_eq!(s.replay_size, s.env_steps, "{s:?}");
    }
    // A served batch: K x B states of Pendulum with actions in [-1, 1] and finite Q.
    let r = distill_batches(p1, 32, 3).await.unwrap();
    assert_eq!((r.obs_dim, r.act_dim, r.batch_size), (3, 1, 32));
    assert_eq!((r.obs.len(), r.actions.len(), r.q.len()), (288, 96, 96));
    assert!(r.actions.iter().all(|a| a.abs() <= 1.0));
    assert!(r.q.iter().all(|q| q.is_finite()));

    // Learner 1 dies: learner 0 keeps training and counts the updates it could not distil.
    l1.kill();
    a1.kill();
    let before = status(p0).await.expect("learner 0 answers");
    let during = wait_for(p0, "learner 0 to go on alone", |s| {
        s.env_steps >= before.env_steps + 200 && s.distill_skipped >= before.distill_skipped + 100
    })
    .await;
    assert!(during.updates > before.updates);

    // It comes back from its checkpoint (distillation optimiser included) and both distil again.
    // Its run now ends 800 steps after the checkpoint; a finished learner still serves its
    // partner.
    let budget1 = budget_past_checkpoint(&out1);
    let _l1 = learner(1, p1, p0, &out1, budget1, &["--resume"]);
    let _a1 = actor(p1, "a1-again");
    let resumed = wait_for(p1, "learner 1 to resume", |s| s.env_steps > 0).await;
    assert!(
        resumed.env_steps >= 400,
        "resumed from a checkpoint: {resumed:?}"
    );
    let again = status(p0).await.unwrap().distill_steps;
    wait_for(p0, "learner 0 to distil again", |s| {
        s.distill_steps >= again + 100
    })
    .await;

    // Learner 0 is restarted with a budget that ends its run too (its actor registers again by
    // itself); both finish and write their run folders.
    l0.kill();
    let budget0 = budget_past_checkpoint(&out0);
    let _l0 = learner(0, p0, p1, &out0, budget0, &["--resume"]);
    for port in [p0, p1] {
        wait_for(port, "the run to finish", |s| {
            s.phase == pb::ActPhase::Done as i32
        })
        .await;
    }
    for (out, budget) in [(&out0, budget0), (&out1, budget1)] {
        let metrics = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
        assert!(metrics.lines().count() > 5, "{metrics}");
        let config = std::fs::read_to_string(out.join("config.toml")).unwrap();
        let half = format!("steps = {}", budget / 2);
        assert!(config.contains(&half), "{half}: {config}");
    }
}
