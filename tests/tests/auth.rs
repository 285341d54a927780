//! The learner's actor token: calls that change the learner's state (Register,
//! SendTransitions, StreamWeights) need it once it is configured, Status stays open, an actor
//! with the wrong token stops with a clear error, and one with the right token is served.

use std::time::{Duration, Instant};

use selftransfer_e2e::Service;
use selftransfer_proto::v1 as pb;
use selftransfer_proto::v1::learner_service_client::LearnerServiceClient;
use tonic::Code;

fn with_token<T>(message: T, token: &str) -> tonic::Request<T> {
    with_header(message, &format!("Bearer {token}"))
}

fn with_header<T>(message: T, authorization: &str) -> tonic::Request<T> {
    let mut r = tonic::Request::new(message);
    r.metadata_mut()
        .insert("authorization", authorization.parse().unwrap());
    r
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn state_changing_learner_calls_need_the_actor_token() {
    let dir = tempfile::tempdir().unwrap();
    let token = dir.path().join("actor.token");
    std::fs::write(&token, "actor-secret\n").unwrap();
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
        "100000",
        "--hidden",
        "32,32",
        "--threads",
        "1",
        "--out",
        out.to_str().unwrap(),
        "--actor-token-file",
        token.to_str().unwrap(),
    ]);
    let mut client = LearnerServiceClient::connect(learner.url()).await.unwrap();
    let register = || pb::RegisterRequest {
        actor_name: "t".into(),
        envs: 1,
    };
    let e = client.register(register()).await.unwrap_err();
    assert_eq!(e.code(), Code::Unauthenticated, "{e}");
    assert!(e.message().contains("actor token"), "{e}");
    let e = client
        .register(with_token(register(), "wrong"))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::Unauthenticated);
    let e = client
        .send_transitions(pb::TransitionBatch::default())
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::Unauthenticated);
    let e = client
        .stream_weights(pb::WeightsRequest::default())
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::Unauthenticated);
    // Status is a query: open.
    client.status(pb::StatusRequest {}).await.unwrap();
    let reg = client
        .register(with_token(register(), "actor-secret"))
        .await
        .unwrap()
        .into_inner();
    assert!(!reg.run_id.is_empty());
    // The scheme is case-insensitive (RFC 7235); the token is not.
    for header in [
        "bearer actor-secret",
        "BEARER actor-secret",
        "Bearer  actor-secret",
    ] {
        client
            .register(with_header(register(), header))
            .await
            .unwrap_or_else(|e| panic!("{header:?}: {e:?}"));
    }
    for header in ["Bearer ACTOR-SECRET", "Basic actor-secret", "actor-secret"] {
        let e = client
            .register(with_header(register(), header))
            .await
            .unwrap_err();
        assert_eq!(e.code(), Code::Unauthenticated, "{header:?}");
    }

    // An actor with a wrong token stops at once with a clear error.
    let wrong = dir.path().join("wrong.token");
    std::fs::write(&wrong, "nope").unwrap();
    let refused = std::process::Command::new(selftransfer_e2e::binary())
        .args(["actor", "--learner", &learner.addr, "--actor-token-file"])
        .arg(&wrong)
        .output()
        .unwrap();
    assert!(!refused.status.success());
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(
        err.contains("refused this actor") && err.contains("token is wrong"),
        "{err}"
    );

    // With the right token (from the environment) it is served and its steps arrive.
    let _actor = selftransfer_e2e::KillOnDrop(
        std::process::Command::new(selftransfer_e2e::binary())
            .args(["actor", "--learner", &learner.addr])
            .env("SELFTRANSFER_ACTOR_TOKEN", "actor-secret")
            .env("RUST_LOG", "error")
            .spawn()
            .unwrap(),
    );
    let start = Instant::now();
    loop {
        let s = client
            .status(pb::StatusRequest {})
            .await
            .unwrap()
            .into_inner();
        if s.env_steps > 0 {
            assert!(s.live_actors >= 1, "{s:?}");
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "no steps arrived"
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}
