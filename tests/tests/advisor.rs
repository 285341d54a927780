//! The advisor service end to end: the real `selftransfer advisor` process on a loopback
//! port, called over gRPC by the generated client.

use std::io::{Read, Write};
use std::path::Path;
use std::time::Duration;

use selftransfer_e2e::{Service, run_ok};
use selftransfer_proto::v1 as pb;
use selftransfer_proto::v1::advisor_service_client::AdvisorServiceClient;
use tonic::transport::Channel;
use tonic::{Code, Request};

const TOKEN: &str = "test-admin-token-123";

async fn client(service: &Service) -> AdvisorServiceClient<Channel> {
    AdvisorServiceClient::connect(service.url())
        .await
        .expect("connecting to the advisor")
        .max_decoding_message_size(64 << 20)
        .max_encoding_message_size(64 << 20)
}

fn start_advisor(dir: &Path, extra: &[&str]) -> Service {
    let token_file = dir.join("admin.token");
    std::fs::write(&token_file, format!("{TOKEN}\n")).unwrap();
    selftransfer_e2e::start_pendulum_advisor("127.0.0.1:0", &token_file, extra)
}

/// Pendulum: 3-dimensional observations, 1-dimensional actions.
fn query(states: usize, method: pb::IntersectionMethod, seed: Option<u64>) -> pb::IntersectRequest {
    pb::IntersectRequest {
        observations: (0..states * 3).map(|i| (i as f32 * 0.37).sin()).collect(),
        learner_mean: (0..states).map(|i| (i as f32 * 0.11).cos() - 0.5).collect(),
        learner_log_std: vec![-0.5; states],
        method: method as i32,
        candidates: Some(1024),
        psi: None,
        seed,
        request_id: 7,
    }
}

/// A small real training run leaves an actor snapshot to load as a new advisor.
fn trained_snapshot(dir: &Path) -> Vec<u8> {
    let out = dir.join("run");
    run_ok(&[
        "train",
        "--env",
        "pendulum",
        "--steps",
        "300",
        "--random-steps",
        "100",
        "--hidden",
        "256,256",
        "--checkpoint-every-steps",
        "300",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    let checkpoints = out.join("checkpoints");
    let step = std::fs::read_dir(&checkpoints)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.join("actor.st").is_file())
        .expect("a checkpoint with actor.st");
    std::fs::read(step.join("actor.st")).unwrap()
}

fn with_token<T>(message: T, token: &str) -> Request<T> {
    let mut request = Request::new(message);
    request
        .metadata_mut()
        .insert("authorization", format!("Bearer {token}").parse().unwrap());
    request
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn answers_every_rpc_and_queries_are_reproducible() {
    let dir = tempfile::tempdir().unwrap();
    let service = start_advisor(dir.path(), &[]);
    let mut c = client(&service).await;

    let info = c.info(pb::InfoRequest {}).await.unwrap().into_inner();
    assert_eq!((info.obs_dim, info.act_dim), (3, 1));
    assert_eq!(info.advisor_version, 0);
    assert_eq!(info.advisor_origin, "init");
    assert_eq!(info.env.unwrap().name, "pendulum");
    assert_eq!(info.methods.len(), 4);
    assert_eq!(info.default_candidates, 4096);
    assert_eq!(info.max_candidates_per_request, 4096 * 4096);

    let sampled = pb::IntersectionMethod::Sampled;
    let a = c
        .intersect(query(5, sampled, Some(42)))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(a.actions.len(), 5);
    assert!(a.actions.iter().all(|x| (-1.0..=1.0).contains(x)));
    assert_eq!(a.sources.len(), 5);
    assert_eq!(a.accepted_index.len(), 5);
    assert_eq!(a.request_id, 7);
    for (i, (&source, &index)) in a.sources.iter().zip(&a.accepted_index).enumerate() {
        let examined = a.examined[i];
        assert!((1..=1024).contains(&examined));
        if source == pb::ActionSource::Advisor as i32 {
            assert_eq!(index as u32 + 1, examined, "state {i}");
        } else {
            assert_eq!(
                (source, index, examined),
                (pb::ActionSource::Learner as i32, -1, 1024)
            );
        }
    }
    let again = c
        .intersect(query(5, sampled, Some(42)))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        a.actions, again.actions,
        "the same seed gives the same answer"
    );
    let other = c
        .intersect(query(5, sampled, Some(43)))
        .await
        .unwrap()
        .into_inner();
    assert_ne!(
        a.actions, other.actions,
        "another seed gives another answer"
    );

    let product = c
        .intersect(query(3, pb::IntersectionMethod::GaussianProduct, None))
        .await
        .unwrap()
        .into_inner();
    assert!(
        product
            .sources
            .iter()
            .all(|&s| s == pb::ActionSource::Product as i32)
    );
    for (psi, expected) in [
        (1.0, pb::ActionSource::Advisor),
        (0.0, pb::ActionSource::Learner),
    ] {
        let mut q = query(8, pb::IntersectionMethod::Ppr, None);
        q.psi = Some(psi);
        let r = c.intersect(q).await.unwrap().into_inner();
        assert!(r.sources.iter().all(|&s| s == expected as i32), "psi {psi}");
    }

    let samples = c
        .sample_actions(pb::SampleActionsRequest {
            observation: vec![0.1, 0.2, 0.3],
            count: Some(500),
            seed: Some(1),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(samples.actions.len(), 500);
    let mean = samples.actions.iter().sum::<f32>() / 500.0;
    let act = c
        .act(pb::ActRequest {
            observations: vec![0.1, 0.2, 0.3],
            deterministic: true,
            seed: None,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        (act.actions.len(), act.mean.len(), act.log_std.len()),
        (1, 1, 1)
    );
    assert_eq!(act.actions[0], act.mean[0].tanh());
    // The advisor's samples scatter around its own action (a fresh actor is wide).
    let std = (-0.0f32).max(act.log_std[0]).exp().max(1.0);
    assert!(
        (mean - act.actions[0]).abs() < std,
        "{mean} vs {}",
        act.actions[0]
    );
}

/// The service and the in-process advisor (`advise --snapshot`, the `Advise` code the embedded
/// `train` acts through) give the same answer for the same snapshot, query and seed: the
/// embedded run and the cluster intersect alike.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_service_answers_as_the_in_process_advisor() {
    let dir = tempfile::tempdir().unwrap();
    let snapshot = dir.path().join("advisor.st");
    std::fs::write(&snapshot, trained_snapshot(dir.path())).unwrap();
    let service = start_advisor(dir.path(), &["--snapshot", snapshot.to_str().unwrap()]);
    let mut c = client(&service).await;
    let as_json = |v: &[f32]| serde_json::to_string(v).unwrap();
    for (method, name, psi) in [
        (pb::IntersectionMethod::Sampled, "sampled", None),
        (pb::IntersectionMethod::Min, "min", None),
        (pb::IntersectionMethod::Ppr, "ppr", Some(0.5)),
        (
            pb::IntersectionMethod::GaussianProduct,
            "gaussian-product",
            None,
        ),
    ] {
        let mut q = query(6, method, Some(2024));
        q.psi = psi;
        let remote = c.intersect(q.clone()).await.unwrap().into_inner();
        let mut args = vec![
            "advise".to_owned(),
            "--snapshot".into(),
            snapshot.to_str().unwrap().into(),
            "--env".into(),
            "pendulum".into(),
            "--obs".into(),
            as_json(&q.observations),
            "--mean".into(),
            as_json(&q.learner_mean),
            "--log-std".into(),
            as_json(&q.learner_log_std),
            "--method".into(),
            name.into(),
            "--candidates".into(),
            "1024".into(),
            "--seed".into(),
            "2024".into(),
        ];
        if let Some(p) = psi {
            args.extend(["--psi".into(), p.to_string()]);
        }
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let local = selftransfer_e2e::stdout_json(&run_ok(&args));
        let local_actions: Vec<f32> = local["actions"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap() as f32)
            .collect();
        assert_eq!(local_actions, remote.actions, "{name}: actions");
        let local_index: Vec<i32> = local["accepted_index"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_i64().unwrap() as i32)
            .collect();
        assert_eq!(
            local_index, remote.accepted_index,
            "{name}: accepted indices"
        );
        let local_sources: Vec<i32> = local["sources"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| match x.as_str().unwrap() {
                "advisor" => pb::ActionSource::Advisor as i32,
                "product" => pb::ActionSource::Product as i32,
                _ => pb::ActionSource::Learner as i32,
            })
            .collect();
        assert_eq!(local_sources, remote.sources, "{name}: sources");
        if method == pb::IntersectionMethod::Sampled {
            assert!(
                remote.sources.contains(&(pb::ActionSource::Advisor as i32)),
                "some advisor candidate is accepted, so the comparison covers the scan"
            );
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_input_gets_the_right_code_and_the_service_keeps_serving() {
    let dir = tempfile::tempdir().unwrap();
    let service = start_advisor(dir.path(), &["--max-message-mib", "1"]);
    let mut c = client(&service).await;
    let sampled = pb::IntersectionMethod::Sampled;

    let mut cases: Vec<(&str, pb::IntersectRequest, Code)> = Vec::new();
    let mut q = query(2, sampled, None);
    q.observations.pop();
    cases.push(("ragged observations", q, Code::InvalidArgument));
    let mut q = query(2, sampled, None);
    q.learner_mean.push(0.0);
    cases.push(("too long a mean", q, Code::InvalidArgument));
    let mut q = query(2, sampled, None);
    q.observations[4] = f32::NAN;
    cases.push(("NaN observation", q, Code::InvalidArgument));
    let mut q = query(2, sampled, None);
    q.learner_log_std[1] = f32::INFINITY;
    cases.push(("infinite log_std", q, Code::InvalidArgument));
    let mut q = query(2, sampled, None);
    q.learner_log_std[0] = -30.0;
    cases.push(("log_std below -20", q, Code::OutOfRange));
    let mut q = query(1, sampled, None);
    (q.observations, q.learner_mean, q.learner_log_std) = (vec![], vec![], vec![]);
    cases.push(("empty batch", q, Code::InvalidArgument));
    let mut q = query(1, sampled, None);
    q.candidates = Some(0);
    cases.push(("zero candidates", q, Code::OutOfRange));
    let mut q = query(1, sampled, None);
    q.candidates = Some(70_000);
    cases.push(("too many candidates", q, Code::OutOfRange));
    let mut q = query(1, sampled, None);
    q.method = 9;
    cases.push(("unknown method", q, Code::InvalidArgument));
    let mut q = query(1, pb::IntersectionMethod::Ppr, None);
    q.psi = Some(1.5);
    cases.push(("psi above 1", q, Code::OutOfRange));
    // 100k states of 3 floats: about 1.6 MB with the means, above the 1 MiB limit.
    cases.push((
        "oversized message",
        query(100_000, sampled, None),
        Code::OutOfRange,
    ));
    for (what, request, code) in cases {
        let status = c.intersect(request).await.expect_err(what);
        assert_eq!(status.code(), code, "{what}: {}", status.message());
        assert!(!status.message().is_empty(), "{what}");
    }
    let too_many_states = c
        .intersect(query(5000, pb::IntersectionMethod::Ppr, None))
        .await;
    assert_eq!(too_many_states.unwrap_err().code(), Code::OutOfRange);
    let bad_sample = c
        .sample_actions(pb::SampleActionsRequest {
            observation: vec![0.0; 4],
            count: None,
            seed: None,
        })
        .await
        .unwrap_err();
    assert_eq!(bad_sample.code(), Code::InvalidArgument);

    // A stream survives a bad message: its reply carries the error, the next one is answered.
    let mut bad = query(1, sampled, None);
    bad.observations[0] = f32::NAN;
    bad.request_id = 2;
    let mut good = query(1, sampled, None);
    good.request_id = 3;
    let requests = vec![query(1, sampled, None), bad, good];
    let mut replies = c
        .intersect_stream(tokio_stream::iter(requests))
        .await
        .unwrap()
        .into_inner();
    let mut outcomes = Vec::new();
    while let Some(reply) = replies.message().await.unwrap() {
        outcomes.push((reply.request_id, reply.outcome.unwrap()));
    }
    assert_eq!(outcomes.len(), 3);
    assert!(matches!(
        outcomes[0].1,
        pb::intersect_stream_response::Outcome::Response(_)
    ));
    match &outcomes[1] {
        (2, pb::intersect_stream_response::Outcome::Error(e)) => {
            assert_eq!(e.code, Code::InvalidArgument as i32);
            assert!(e.message.contains("NaN"), "{}", e.message);
        }
        other => panic!("expected the error for request 2, got {other:?}"),
    }
    assert!(matches!(
        outcomes[2],
        (3, pb::intersect_stream_response::Outcome::Response(_))
    ));

    // Still serving.
    let r = c
        .intersect(query(2, sampled, None))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.actions.len(), 2);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn load_advisor_needs_the_token_and_swaps_without_dropping_queries() {
    let dir = tempfile::tempdir().unwrap();
    let snapshot = trained_snapshot(dir.path());
    let service = start_advisor(dir.path(), &[]);
    let mut c = client(&service).await;
    let load = |version: u64| pb::LoadAdvisorRequest {
        advisor: Some(pb::load_advisor_request::Advisor::Snapshot(
            snapshot.clone(),
        )),
        version,
    };

    let refused = c.load_advisor(load(1)).await.unwrap_err();
    assert_eq!(
        refused.code(),
        Code::Unauthenticated,
        "{}",
        refused.message()
    );
    let wrong = c
        .load_advisor(with_token(load(1), "guess"))
        .await
        .unwrap_err();
    assert_eq!(wrong.code(), Code::Unauthenticated);
    let garbage = pb::LoadAdvisorRequest {
        advisor: Some(pb::load_advisor_request::Advisor::Snapshot(
            b"not a snapshot".to_vec(),
        )),
        version: 1,
    };
    let status = c
        .load_advisor(with_token(garbage, TOKEN))
        .await
        .unwrap_err();
    assert_eq!(status.code(), Code::InvalidArgument, "{}", status.message());
    let not_torchscript = pb::LoadAdvisorRequest {
        advisor: Some(pb::load_advisor_request::Advisor::Torchscript(vec![0; 64])),
        version: 1,
    };
    let status = c
        .load_advisor(with_token(not_torchscript, TOKEN))
        .await
        .unwrap_err();
    assert_eq!(status.code(), Code::InvalidArgument, "{}", status.message());
    assert_eq!(
        c.info(pb::InfoRequest {})
            .await
            .unwrap()
            .into_inner()
            .advisor_version,
        0
    );

    // Callers query without pause while the advisor is replaced: none fails, and each sees
    // the version change from 0 to 5 once. Each caller goes on until it has seen version 0,
    // the swap has returned, and it has asked 10 times since.
    let sampled = pb::IntersectionMethod::Sampled;
    let swap_done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let (first_answers_tx, mut first_answers) = tokio::sync::mpsc::channel::<()>(4);
    let callers: Vec<_> = (0..4)
        .map(|_| {
            let mut c = c.clone();
            let swap_done = swap_done.clone();
            let first_answer = first_answers_tx.clone();
            tokio::spawn(async move {
                let mut versions = Vec::new();
                let mut after_swap = 0;
                while after_swap < 10 {
                    if swap_done.load(std::sync::atomic::Ordering::Acquire) {
                        after_swap += 1;
                    }
                    let r = c
                        .intersect(query(2, sampled, None))
                        .await
                        .expect("query during swap");
                    versions.push(r.into_inner().advisor_version);
                    if versions.len() == 1 {
                        let _ = first_answer.send(()).await;
                    }
                    tokio::time::sleep(Duration::from_millis(2)).await;
                }
                versions
            })
        })
        .collect();
    for _ in 0..4 {
        first_answers
            .recv()
            .await
            .expect("every caller answers before the swap");
    }
    let swapped = c
        .load_advisor(with_token(load(5), TOKEN))
        .await
        .unwrap()
        .into_inner();
    assert_eq!((swapped.advisor_version, swapped.previous_version), (5, 0));
    swap_done.store(true, std::sync::atomic::Ordering::Release);
    for caller in callers {
        let versions = caller.await.unwrap();
        assert_eq!(versions[0], 0, "{versions:?}");
        assert!(versions.windows(2).all(|w| w[0] <= w[1]), "{versions:?}");
        assert_eq!(*versions.last().unwrap(), 5, "{versions:?}");
    }
    let info = c.info(pb::InfoRequest {}).await.unwrap().into_inner();
    assert_eq!(
        (info.advisor_version, info.advisor_origin.as_str()),
        (5, "snapshot")
    );
    let stale = c
        .load_advisor(with_token(load(3), TOKEN))
        .await
        .unwrap_err();
    assert_eq!(
        stale.code(),
        Code::FailedPrecondition,
        "{}",
        stale.message()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sheds_load_when_the_queue_is_full_then_recovers() {
    let dir = tempfile::tempdir().unwrap();
    let service = start_advisor(
        dir.path(),
        &[
            "--queue-capacity",
            "2",
            "--workers",
            "1",
            "--max-batch-states",
            "1",
        ],
    );
    let c = client(&service).await;
    // 48 heavy requests at once (64 states x 65,536 candidates each) overflow a queue of 2.
    let heavy = || {
        let mut q = query(64, pb::IntersectionMethod::Sampled, None);
        q.candidates = Some(65_536);
        q
    };
    let calls: Vec<_> = (0..48)
        .map(|_| {
            let mut c = c.clone();
            let q = heavy();
            tokio::spawn(async move { c.intersect(q).await.map(|_| ()).map_err(|s| s.code()) })
        })
        .collect();
    let mut codes = Vec::new();
    for call in calls {
        codes.push(call.await.unwrap());
    }
    let shed = codes
        .iter()
        .filter(|c| **c == Err(Code::ResourceExhausted))
        .count();
    let ok = codes.iter().filter(|c| c.is_ok()).count();
    assert!(shed > 0, "nothing was shed: {codes:?}");
    assert!(ok > 0, "nothing was answered: {codes:?}");
    assert_eq!(
        shed + ok,
        48,
        "only RESOURCE_EXHAUSTED or success: {codes:?}"
    );
    let mut c = c.clone();
    assert!(
        c.intersect(query(1, pb::IntersectionMethod::Sampled, None))
            .await
            .is_ok()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_reflection_and_metrics_are_served() {
    let dir = tempfile::tempdir().unwrap();
    let metrics_port = {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        l.local_addr().unwrap().port()
    };
    let metrics_addr = format!("127.0.0.1:{metrics_port}");
    let service = start_advisor(dir.path(), &["--metrics-listen", &metrics_addr]);
    let channel = Channel::from_shared(service.url())
        .unwrap()
        .connect()
        .await
        .unwrap();

    let mut health = tonic_health::pb::health_client::HealthClient::new(channel.clone());
    let status = health
        .check(tonic_health::pb::HealthCheckRequest {
            service: "selftransfer.v1.AdvisorService".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        status.status,
        tonic_health::pb::health_check_response::ServingStatus::Serving as i32
    );

    use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
    use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
    use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;
    let mut reflection = ServerReflectionClient::new(channel.clone());
    let request = tonic_reflection::pb::v1::ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::ListServices(String::new())),
    };
    let mut replies = reflection
        .server_reflection_info(tokio_stream::iter([request]))
        .await
        .unwrap()
        .into_inner();
    let reply = replies.message().await.unwrap().unwrap();
    let Some(MessageResponse::ListServicesResponse(list)) = reply.message_response else {
        panic!("expected a service list");
    };
    let mut names: Vec<_> = list.service.iter().map(|s| s.name.as_str()).collect();
    names.sort_unstable();
    assert_eq!(
        names,
        [
            "grpc.health.v1.Health",
            "grpc.reflection.v1.ServerReflection",
            "grpc.reflection.v1alpha.ServerReflection",
            "selftransfer.v1.AdvisorService",
        ],
        "the services this server answers, and only those"
    );

    // The older reflection version, which grpcurl before 1.8.8 and Python's stock client use.
    use tonic_reflection::pb::v1alpha as alpha;
    let mut reflection =
        alpha::server_reflection_client::ServerReflectionClient::new(channel.clone());
    let request = alpha::ServerReflectionRequest {
        host: String::new(),
        message_request: Some(
            alpha::server_reflection_request::MessageRequest::FileContainingSymbol(
                "selftransfer.v1.AdvisorService".into(),
            ),
        ),
    };
    let mut replies = reflection
        .server_reflection_info(tokio_stream::iter([request]))
        .await
        .unwrap()
        .into_inner();
    let reply = replies.message().await.unwrap().unwrap();
    let Some(alpha::server_reflection_response::MessageResponse::FileDescriptorResponse(files)) =
        reply.message_response
    else {
        panic!("expected the file that defines AdvisorService: {reply:?}");
    };
    assert!(!files.file_descriptor_proto.is_empty());

    let mut c = AdvisorServiceClient::new(channel);
    c.intersect(query(3, pb::IntersectionMethod::Sampled, None))
        .await
        .unwrap();
    let mut http = std::net::TcpStream::connect(&metrics_addr).unwrap();
    write!(
        http,
        "GET /metrics HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut text = String::new();
    http.read_to_string(&mut text).unwrap();
    assert!(text.starts_with("HTTP/1.1 200"), "{text}");
    assert!(
        text.contains(r#"selftransfer_advisor_requests_total{rpc="Intersect",code="ok"} 1"#),
        "{text}"
    );
    assert!(
        text.contains("selftransfer_advisor_states_total 3"),
        "{text}"
    );
    assert!(
        text.contains("selftransfer_advisor_batch_states_bucket"),
        "{text}"
    );
    if let Some(types) = selftransfer_e2e::openmetrics_types(&text) {
        for (family, kind) in [
            ("selftransfer_advisor_requests", "counter"),
            ("selftransfer_advisor_states", "counter"),
            ("selftransfer_advisor_latency_seconds", "histogram"),
            ("selftransfer_advisor_version", "gauge"),
            ("selftransfer_advisor_build", "info"),
        ] {
            assert_eq!(
                types.get(family).map(String::as_str),
                Some(kind),
                "{family}: {types:?}"
            );
        }
    }
}

/// `bench advisor` (its own in-process server on a loopback port): closed loop, then a fixed
/// offered rate, which the load generator must keep.
#[test]
fn bench_advisor_measures_closed_and_open_loop() {
    let bench = |extra: &[&str]| -> serde_json::Value {
        let mut args = vec![
            "bench",
            "advisor",
            "--env",
            "pendulum",
            "--candidates",
            "64",
            "--concurrency",
            "4",
            "--seconds",
            "1",
            "--json",
        ];
        args.extend_from_slice(extra);
        let out = selftransfer_e2e::run_ok(&args);
        serde_json::from_slice(&out.stdout).unwrap()
    };
    let closed = bench(&[]);
    assert!(closed["offered_qps"].is_null());
    assert_eq!(closed["errors"], 0);
    assert!(closed["requests"].as_u64().unwrap() > 0);
    let (p50, p99) = (
        closed["p50_us"].as_u64().unwrap(),
        closed["p99_us"].as_u64().unwrap(),
    );
    assert!(0 < p50 && p50 <= p99, "{closed}");

    let open = bench(&["--rate", "200"]);
    assert_eq!(open["offered_qps"], 200.0);
    assert_eq!(open["errors"], 0);
    // One second at 200/s: the schedule holds 200 requests, and the open loop never sends
    // more (closed, the same callers send as fast as they are answered). A caller still waiting
    // at the end of the second stops, so how many fewer a loaded machine answers is not fixed.
    let requests = open["requests"].as_u64().unwrap();
    assert!((1..=200).contains(&requests), "{open}");

    let bad = selftransfer_e2e::run(&["bench", "advisor", "--rate", "0", "--json"]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("not a positive request rate"));
}

/// A snapshot's bytes with its metadata changed by `edit` (payload and checksum kept), as a
/// hostile or broken writer would send them.
fn with_meta(snapshot: &[u8], edit: impl FnOnce(&mut serde_json::Value)) -> Vec<u8> {
    const MAGIC: &[u8] = b"SELFTRANSFER-BUNDLE\n";
    let rest = snapshot.strip_prefix(MAGIC).expect("a bundle");
    let len = u32::from_le_bytes(rest[..4].try_into().unwrap()) as usize;
    let mut header: serde_json::Value = serde_json::from_slice(&rest[4..4 + len]).unwrap();
    edit(&mut header["meta"]["actor"]);
    let header = serde_json::to_vec(&header).unwrap();
    [
        MAGIC,
        &(header.len() as u32).to_le_bytes(),
        &header,
        &rest[4 + len..],
    ]
    .concat()
}

fn is_one_short_line(message: &str) -> bool {
    !message.contains('\n') && message.len() < 300 && !message.contains("frame #")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_input_gets_a_clear_error_and_never_a_nan() {
    let dir = tempfile::tempdir().unwrap();
    let snapshot = trained_snapshot(dir.path());
    let path = dir.path().join("advisor.st");
    std::fs::write(&path, &snapshot).unwrap();
    let service = start_advisor(dir.path(), &["--snapshot", path.to_str().unwrap()]);
    let mut c = client(&service).await;

    // Snapshots whose sizes are absurd are refused before anything is allocated.
    type MetaEdit = Box<dyn Fn(&mut serde_json::Value)>;
    let hostile: [(&str, MetaEdit); 5] = [
        (
            "hidden [2^40]",
            Box::new(|a| a["hidden"] = serde_json::json!([1u64 << 40])),
        ),
        (
            "hidden [2^62, 2^62]",
            Box::new(|a| a["hidden"] = serde_json::json!([1u64 << 62, 1u64 << 62])),
        ),
        (
            "hidden [0, 0]",
            Box::new(|a| a["hidden"] = serde_json::json!([0, 0])),
        ),
        (
            "hidden [4096, 4096] (more weights than the payload holds)",
            Box::new(|a| a["hidden"] = serde_json::json!([4096, 4096])),
        ),
        (
            "three action bounds for one action dimension",
            Box::new(|a| {
                a["action_scale"]["low"] = serde_json::json!([-2.0, -2.0, -2.0]);
                a["action_scale"]["high"] = serde_json::json!([2.0, 2.0, 2.0]);
            }),
        ),
    ];
    for (i, (what, edit)) in hostile.into_iter().enumerate() {
        let bytes = with_meta(&snapshot, edit);
        let request = pb::LoadAdvisorRequest {
            advisor: Some(pb::load_advisor_request::Advisor::Snapshot(bytes)),
            version: 10 + i as u64,
        };
        let e = c
            .load_advisor(with_token(request, TOKEN))
            .await
            .unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument, "{what}: {e:?}");
        assert!(is_one_short_line(e.message()), "{what}: {}", e.message());
    }

    // Finite but huge observations: the advisor's Gaussian overflows. Each such request gets
    // INVALID_ARGUMENT, never an OK holding NaN; good requests sent at the same time (and so
    // batched with them) are answered.
    let huge = |method: pb::IntersectionMethod| {
        let mut q = query(2, method, Some(3));
        q.observations = vec![3e38, -3e38, 3e38, 1e38, 3e38, -3e38];
        q
    };
    let mut refused = 0;
    let mut tasks = Vec::new();
    for method in [
        pb::IntersectionMethod::Sampled,
        pb::IntersectionMethod::GaussianProduct,
        pb::IntersectionMethod::Ppr,
        pb::IntersectionMethod::Min,
    ] {
        for _ in 0..5 {
            let (mut bad, mut good) = (c.clone(), c.clone());
            tasks.push(tokio::spawn(async move {
                let (bad, good) = tokio::join!(
                    bad.intersect(huge(method)),
                    good.intersect(query(2, method, Some(4)))
                );
                (bad.map(|r| r.into_inner()), good.unwrap().into_inner())
            }));
        }
    }
    for task in tasks {
        let (bad, good) = task.await.unwrap();
        assert!(good.actions.iter().all(|a| a.is_finite() && a.abs() <= 1.0));
        match bad {
            Ok(r) => assert!(r.actions.iter().all(|a| a.is_finite()), "{r:?}"),
            Err(e) => {
                assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");
                assert!(e.message().contains("not finite"), "{}", e.message());
                refused += 1;
            }
        }
    }
    assert!(refused > 0, "no huge observation overflowed the advisor");
    let act = c
        .act(pb::ActRequest {
            observations: vec![3e38, -3e38, 3e38],
            deterministic: false,
            seed: Some(1),
        })
        .await;
    match act {
        Ok(r) => {
            let r = r.into_inner();
            assert!(
                r.actions
                    .iter()
                    .chain(&r.mean)
                    .chain(&r.log_std)
                    .all(|v| v.is_finite())
            );
        }
        Err(e) => assert_eq!(e.code(), Code::InvalidArgument, "{e:?}"),
    }
    let sample = c
        .sample_actions(pb::SampleActionsRequest {
            observation: vec![3e38, -3e38, 3e38],
            count: Some(8),
            seed: Some(1),
        })
        .await;
    match sample {
        Ok(r) => assert!(r.into_inner().actions.iter().all(|v| v.is_finite())),
        Err(e) => assert_eq!(e.code(), Code::InvalidArgument, "{e:?}"),
    }

    // One request's work is capped (Info reports the cap): 4,096 states at N = 65,536 is
    // refused at once.
    let cap = c.info(pb::InfoRequest {}).await.unwrap().into_inner();
    assert_eq!(cap.max_candidates_per_request, 16_777_216);
    let mut q = query(4096, pb::IntersectionMethod::Sampled, Some(1));
    q.candidates = Some(65_536);
    let e = c.intersect(q).await.unwrap_err();
    assert_eq!(e.code(), Code::OutOfRange, "{e:?}");
    assert!(e.message().contains("16777216"), "{}", e.message());

    // And the service still answers as before.
    let r = c
        .intersect(query(3, pb::IntersectionMethod::Sampled, Some(2)))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.actions.len(), 3);
    assert!(r.actions.iter().all(|a| a.is_finite() && a.abs() <= 1.0));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_small_query_is_not_held_up_behind_a_large_one() {
    let dir = tempfile::tempdir().unwrap();
    let service = start_advisor(dir.path(), &[]);
    let c = client(&service).await;
    // The largest request the cap allows (4,096 states at N = 4,096) is answered in pieces;
    // one-state queries sent after it are answered between them, before it.
    let mut large = query(4096, pb::IntersectionMethod::Sampled, Some(1));
    large.candidates = Some(4096);
    let order = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    let (mut lc, log) = (c.clone(), order.clone());
    let big = tokio::spawn(async move {
        let r = lc.intersect(large).await.unwrap().into_inner();
        log.lock().unwrap().push("large");
        r
    });
    // The large request is queued first (its 4,096 states take far longer to answer than the
    // few milliseconds this waits).
    tokio::time::sleep(Duration::from_millis(20)).await;
    let mut sc = c.clone();
    let small = sc
        .intersect(query(1, pb::IntersectionMethod::Sampled, Some(2)))
        .await
        .unwrap()
        .into_inner();
    order.lock().unwrap().push("small");
    let big = big.await.unwrap();
    assert_eq!(*order.lock().unwrap(), ["small", "large"]);
    assert_eq!((small.actions.len(), big.actions.len()), (1, 4096));
    // Answered in pieces, the large request answers as it would whole: its first state's
    // answer is a one-state query's with the same seed and inputs.
    let mut first = query(4096, pb::IntersectionMethod::Sampled, Some(1));
    first.observations.truncate(3);
    first.learner_mean.truncate(1);
    first.learner_log_std.truncate(1);
    first.candidates = Some(4096);
    let alone = sc.intersect(first).await.unwrap().into_inner();
    assert_eq!(alone.accepted_index[0], big.accepted_index[0]);
    assert!((alone.actions[0] - big.actions[0]).abs() < 1e-5);
}
