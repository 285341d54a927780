//! The distributed system end to end: real `selftransfer advisor`, `learner` and `actor`
//! processes on loopback ports. Actors are killed with SIGKILL, the advisor is stopped and
//! restarted, the learner is killed and resumed from its checkpoint. Peers that hang (SIGSTOP)
//! are tests/tests/hangs.rs.

use std::path::Path;
use std::time::{Duration, Instant};

use selftransfer_e2e::{KillOnDrop, Service, free_port, learner_status as status};
use selftransfer_proto::v1 as pb;
use selftransfer_proto::v1::advisor_service_client::AdvisorServiceClient;
use selftransfer_proto::v1::learner_service_client::LearnerServiceClient;
use tonic::Code;

fn advisor(port: u16, token: &Path) -> Service {
    selftransfer_e2e::start_pendulum_advisor(&format!("127.0.0.1:{port}"), token, &[])
}

/// Steps of the first learner: far more than the test's phases take on any machine, so the run
/// never ends under the test; the test ends it by resuming with a budget just past the resume.
const OPEN_ENDED_STEPS: u64 = 10_000_000;

fn learner(
    port: u16,
    advisor_port: u16,
    token: &Path,
    out: &Path,
    steps: u64,
    extra: &[&str],
) -> Service {
    let listen = format!("127.0.0.1:{port}");
    let advisor_addr = format!("127.0.0.1:{advisor_port}");
    let steps = steps.to_string();
    let mut args = vec![
        "learner",
        "--listen",
        &listen,
        "--advisor-addr",
        &advisor_addr,
        "--admin-token-file",
        token.to_str().unwrap(),
        "--env",
        "pendulum",
        "--method",
        "st-pi",
        "--preset",
        "sb3",
        "--seed",
        "5",
        "--steps",
        &steps,
        "--advisor-episodes",
        "4",
        "--candidates",
        "512",
        "--hidden",
        "64,64",
        "--threads",
        "1",
        // 7 does not divide Pendulum's 200-step episodes, so a batch rarely ends exactly at an
        // episode's end and a killed actor almost always leaves an unfinished episode behind.
        "--batch-transitions",
        "7",
        "--actor-timeout-s",
        "2",
        "--checkpoint-every-steps",
        "400",
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    Service::start(&args)
}

fn actor(learner_port: u16, advisor_port: u16, envs: &str, name: &str) -> KillOnDrop {
    actor_with(learner_port, advisor_port, envs, name, &[])
}

fn actor_with(
    learner_port: u16,
    advisor_port: u16,
    envs: &str,
    name: &str,
    extra: &[&str],
) -> KillOnDrop {
    let child = std::process::Command::new(selftransfer_e2e::binary())
        .args([
            "actor",
            "--learner",
            &format!("127.0.0.1:{learner_port}"),
            "--advisor",
            &format!("127.0.0.1:{advisor_port}"),
            "--envs",
            envs,
            "--name",
            name,
        ])
        .args(extra)
        .env("RUST_LOG", "error")
        .stdout(std::process::Stdio::null())
        .spawn()
        .expect("starting an actor");
    KillOnDrop(child)
}

/// Polls the learner's status until `done` holds (panics with the last status after 120 s).
async fn wait_for(
    port: u16,
    what: &str,
    done: impl Fn(&pb::StatusResponse) -> bool,
) -> pb::StatusResponse {
    selftransfer_e2e::wait_for_status(port, what, Duration::from_secs(120), done).await
}

async fn advisor_version(port: u16) -> Option<u64> {
    let mut c = AdvisorServiceClient::connect(format!("http://127.0.0.1:{port}"))
        .await
        .ok()?;
    Some(
        c.info(pb::InfoRequest {})
            .await
            .ok()?
            .into_inner()
            .advisor_version,
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cluster_survives_dead_actors_a_lost_advisor_and_a_learner_restart() {
    let dir = tempfile::tempdir().unwrap();
    let token = dir.path().join("token");
    std::fs::write(&token, "cluster-token").unwrap();
    let out = dir.path().join("run");
    let (advisor_port, learner_port) = (free_port(), free_port());
    let (learner_metrics, actor_metrics) = (
        format!("127.0.0.1:{}", free_port()),
        format!("127.0.0.1:{}", free_port()),
    );
    let mut advisor_service = advisor(advisor_port, &token);
    let mut learner_service = learner(
        learner_port,
        advisor_port,
        &token,
        &out,
        OPEN_ENDED_STEPS,
        &["--metrics-listen", &learner_metrics],
    );
    let mut a1 = actor_with(
        learner_port,
        advisor_port,
        "2",
        "a1",
        &["--metrics-listen", &actor_metrics],
    );
    let a2_metrics = format!("127.0.0.1:{}", free_port());
    let mut a2 = actor_with(
        learner_port,
        advisor_port,
        "1",
        "a2",
        &["--metrics-listen", &a2_metrics],
    );

    // Self-Transfer: after 4 episodes the advisor service serves the frozen actor (a2 may
    // still be starting when a1 alone has played them).
    wait_for(learner_port, "the switch and both actors", |s| {
        s.advisor_version == 1 && s.live_actors == 2
    })
    .await;

    // Both the learner and the actor serve Prometheus metrics.
    let text = selftransfer_e2e::http_get(&learner_metrics, "/metrics");
    assert!(text.starts_with("HTTP/1.1 200"), "{text}");
    assert!(
        text.contains("selftransfer_learner_advisor_version 1"),
        "{text}"
    );
    assert!(
        text.contains("selftransfer_learner_live_actors 2"),
        "{text}"
    );
    assert!(!text.contains("NaN"), "{text}");
    if let Some(types) = selftransfer_e2e::openmetrics_types(&text) {
        for (family, kind) in [
            ("selftransfer_learner_env_steps", "counter"),
            ("selftransfer_learner_episodes", "counter"),
            ("selftransfer_learner_updates", "counter"),
            ("selftransfer_learner_dropped_transitions", "counter"),
            ("selftransfer_learner_fallback_steps", "counter"),
            ("selftransfer_learner_connections", "counter"),
            ("selftransfer_learner_advisor_version", "gauge"),
            ("selftransfer_learner_live_actors", "gauge"),
            ("selftransfer_learner_build", "info"),
        ] {
            assert_eq!(
                types.get(family).map(String::as_str),
                Some(kind),
                "{family}: {types:?}"
            );
        }
    }
    let text = selftransfer_e2e::http_get(&actor_metrics, "/metrics");
    if let Some(types) = selftransfer_e2e::openmetrics_types(&text) {
        assert_eq!(types["selftransfer_actor_steps"], "counter", "{types:?}");
        assert_eq!(types["selftransfer_actor_build"], "info", "{types:?}");
    }
    let steps: f64 = text
        .lines()
        .find_map(|l| l.strip_prefix("selftransfer_actor_steps_total "))
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or_else(|| panic!("{text}"));
    assert!(steps > 0.0, "{text}");
    assert!(
        text.contains("selftransfer_actor_sessions_total 1"),
        "{text}"
    );
    let start = Instant::now();
    while advisor_version(advisor_port).await != Some(1) {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "the advisor never got version 1"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }

    // An actor dies mid-episode: its unfinished episode is dropped, training goes on, and a
    // new actor joins. a2 (one env, 200-step episodes, batches of 7) is killed at least 20 steps
    // into an episode and 20 before its end, so some of the episode has reached the learner.
    let start = Instant::now();
    loop {
        let text = selftransfer_e2e::http_get(&a2_metrics, "/metrics");
        let steps = text
            .lines()
            .find_map(|l| l.strip_prefix("selftransfer_actor_steps_total "))
            .and_then(|v| v.trim().parse::<f64>().ok())
            .unwrap_or(0.0) as u64;
        if steps > 200 && (20..180).contains(&(steps % 200)) {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "a2 never got mid-episode: {text}"
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    a2.kill();
    let s = wait_for(learner_port, "the dead actor's drop", |s| {
        s.live_actors == 1
    })
    .await;
    assert!(s.dropped_transitions > 0, "{s:?}");
    let steps = s.env_steps;
    let mut a3 = actor(learner_port, advisor_port, "1", "a3");
    wait_for(learner_port, "the new actor", |s| {
        s.live_actors == 2 && s.env_steps > steps
    })
    .await;

    // The advisor goes away: actors act alone and count it; it comes back (empty, version 0)
    // and the learner loads the current advisor into it again.
    advisor_service.kill();
    let before = status(learner_port).await.unwrap().fallback_steps;
    wait_for(learner_port, "fallback steps", |s| {
        s.fallback_steps > before
    })
    .await;
    let _advisor_again = advisor(advisor_port, &token);
    let start = Instant::now();
    while advisor_version(advisor_port).await != Some(1) {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "the advisor was not re-pushed"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }

    // The learner dies and resumes from its latest checkpoint: counters and the advisor
    // version continue; the actors register again by themselves.
    let s = wait_for(learner_port, "a checkpoint", |s| s.env_steps >= 1600).await;
    learner_service.kill();
    let latest = selftransfer_e2e::latest_checkpoint(&out).expect("a checkpoint");
    assert!(
        latest >= 400 && latest <= s.env_steps + 400,
        "{latest} vs {s:?}"
    );
    // The resumed learner's budget ends the run 1600 steps after its checkpoint (a resumed run
    // takes the budget of its command line).
    let budget = latest + 1600;
    let _learner_again = learner(
        learner_port,
        advisor_port,
        &token,
        &out,
        budget,
        &["--resume"],
    );
    let resumed = status(learner_port)
        .await
        .expect("the resumed learner answers");
    // Counters come back from the checkpoint (actors may have finished an episode since).
    assert!(
        resumed.env_steps >= latest && resumed.env_steps <= latest + 400,
        "{resumed:?} vs checkpoint {latest}"
    );
    assert_eq!(resumed.advisor_version, 1);
    assert!(resumed.updates > 0 && resumed.replay_size as u64 >= latest.min(1000));
    let done = wait_for(learner_port, "the end of the run", |s| {
        s.phase == pb::ActPhase::Done as i32
    })
    .await;
    assert!(done.env_steps >= budget, "{done:?}");
    assert!((done.updates_per_insert - 1.0).abs() < 0.05, "{done:?}");

    // The run folder is the embedded run's: one row per episode, the switch after episode 4,
    // and advised actions after it.
    let mut rows = csv::Reader::from_path(out.join("metrics.csv")).unwrap();
    let rows: Vec<csv::StringRecord> = rows.records().map(Result::unwrap).collect();
    assert_eq!(rows.len() as u64, done.episodes);
    let version = |r: &csv::StringRecord| r[7].parse::<u32>().unwrap();
    // The 4th episode still ran without the advisor; the switch follows it.
    assert_eq!(version(&rows[3]), 0);
    assert_eq!(
        version(&rows[4]),
        1,
        "the switch comes at the end of episode 4"
    );
    let advised: f64 = rows[4..].iter().map(|r| r[5].parse::<f64>().unwrap()).sum();
    assert!(advised > 0.0, "no advised actions after the switch");
    assert!(out.join("learning_curve.png").is_file());
    a1.kill();
    a3.kill();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn learner_deduplicates_batches_and_rejects_bad_ones() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let port = free_port();
    let _learner = Service::start(&[
        "learner",
        "--listen",
        &format!("127.0.0.1:{port}"),
        "--env",
        "pendulum",
        "--method",
        "sac",
        "--steps",
        "1000",
        "--hidden",
        "32,32",
        "--out",
        out.to_str().unwrap(),
    ]);
    let mut c = LearnerServiceClient::connect(format!("http://127.0.0.1:{port}"))
        .await
        .unwrap();
    let reg = c
        .register(pb::RegisterRequest {
            actor_name: "probe".into(),
            envs: 1,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(reg.env.unwrap().name, "pendulum");
    assert_eq!(reg.phase, pb::ActPhase::Random as i32);
    // A whole 3-step episode (Pendulum: obs 3, action 1).
    let batch = |sequence: u64| pb::TransitionBatch {
        run_id: reg.run_id.clone(),
        sequence,
        policy_version: 1,
        obs: vec![0.1; 9],
        actions: vec![0.5; 3],
        rewards: vec![-1.0; 3],
        next_obs: vec![0.2; 9],
        terminated: vec![false; 3],
        env_index: vec![0; 3],
        episode_end: vec![false, false, true],
        advised: vec![false; 3],
        fallback_steps: 0,
    };
    let ack = c.send_transitions(batch(0)).await.unwrap().into_inner();
    assert!(!ack.duplicate);
    let again = c.send_transitions(batch(0)).await.unwrap().into_inner();
    assert!(again.duplicate, "a retried batch is recognised");
    let s = c.status(pb::StatusRequest {}).await.unwrap().into_inner();
    assert_eq!((s.env_steps, s.episodes, s.duplicate_batches), (3, 1, 1));

    let mut ragged = batch(1);
    ragged.obs.pop();
    let status = c.send_transitions(ragged).await.unwrap_err();
    assert_eq!(status.code(), Code::InvalidArgument, "{}", status.message());
    let mut nan = batch(1);
    nan.rewards[1] = f32::NAN;
    assert_eq!(
        c.send_transitions(nan).await.unwrap_err().code(),
        Code::InvalidArgument
    );
    let mut stranger = batch(1);
    stranger.run_id = "nobody".into();
    assert_eq!(
        c.send_transitions(stranger).await.unwrap_err().code(),
        Code::NotFound
    );
    // A learner that runs no dpd has no distillation batches to give.
    let no_dpd = c
        .distill_batches(pb::DistillBatchesRequest {
            batch_size: 4,
            batches: 1,
        })
        .await
        .unwrap_err();
    assert_eq!(no_dpd.code(), Code::FailedPrecondition, "{no_dpd:?}");
    // Still serving, and the bad batches inserted nothing.
    c.send_transitions(batch(1)).await.unwrap();
    let s = c.status(pb::StatusRequest {}).await.unwrap().into_inner();
    assert_eq!((s.env_steps, s.episodes), (6, 2));

    // Hostile batches: each refused with INVALID_ARGUMENT and a message that names the fault.
    let mut cases: Vec<(&str, pb::TransitionBatch, &str)> = Vec::new();
    let mut b = batch(2);
    b.actions[1] = 5.0;
    cases.push(("an unsquashed action", b, "outside [-1, 1]"));
    let mut b = batch(2);
    b.actions[0] = -7.0;
    cases.push(("a negative unsquashed action", b, "outside [-1, 1]"));
    let mut b = batch(2);
    b.terminated[0] = true;
    cases.push((
        "terminated without an end",
        b,
        "terminated but does not end",
    ));
    let mut b = batch(2);
    b.env_index[2] = 4_000_000_000;
    cases.push((
        "an env index never registered",
        b,
        "not one of this actor's 1",
    ));
    let mut b = batch(2);
    b.fallback_steps = u64::MAX;
    cases.push(("more fallback steps than steps", b, "exceeds the batch's 3"));
    // Pendulum's episodes end at 200 steps: 201 without an end is no episode of it.
    let mut b = batch(2);
    b.obs = vec![0.1; 3 * 201];
    b.next_obs = vec![0.1; 3 * 201];
    b.actions = vec![0.0; 201];
    b.rewards = vec![-1.0; 201];
    b.terminated = vec![false; 201];
    b.env_index = vec![0; 201];
    b.episode_end = vec![false; 201];
    b.advised = vec![false; 201];
    cases.push(("an episode past the time limit", b, "past 200 steps"));
    for (what, b, says) in cases {
        let e = c.send_transitions(b).await.unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument, "{what}: {e:?}");
        assert!(e.message().contains(says), "{what}: {}", e.message());
        assert!(
            !e.message().contains('\n'),
            "{what}: one line: {}",
            e.message()
        );
    }
    let s = c.status(pb::StatusRequest {}).await.unwrap().into_inner();
    assert_eq!((s.env_steps, s.episodes, s.fallback_steps), (6, 2, 0));

    // Fallback steps add up (at most the batch's steps, so they cannot wrap).
    let mut b = batch(2);
    b.fallback_steps = 2;
    c.send_transitions(b).await.unwrap();
    let s = c.status(pb::StatusRequest {}).await.unwrap().into_inner();
    assert_eq!((s.env_steps, s.fallback_steps), (9, 2));

    // Out of order: sequence 5, then 3 (never seen) is refused, not called a duplicate, and
    // inserts nothing; 5 again is a duplicate; 6 goes in.
    assert!(
        !c.send_transitions(batch(5))
            .await
            .unwrap()
            .into_inner()
            .duplicate
    );
    let e = c.send_transitions(batch(3)).await.unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition, "{e:?}");
    assert!(e.message().contains("after sequence 5"), "{}", e.message());
    assert!(
        c.send_transitions(batch(5))
            .await
            .unwrap()
            .into_inner()
            .duplicate
    );
    assert!(
        !c.send_transitions(batch(6))
            .await
            .unwrap()
            .into_inner()
            .duplicate
    );
    let s = c.status(pb::StatusRequest {}).await.unwrap().into_inner();
    assert_eq!((s.env_steps, s.episodes, s.duplicate_batches), (15, 5, 2));

    // A registration needs 1 to 4096 environments.
    for envs in [0, 4097] {
        let e = c
            .register(pb::RegisterRequest {
                actor_name: "bad".into(),
                envs,
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument, "{envs}: {e:?}");
    }
}
