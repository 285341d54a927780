//! Property tests of every RPC's decoding and validation against the real services: random
//! bytes (and mutations of valid messages) sent as the request body, and random field values
//! (NaN, infinities, huge and negative numbers, ragged lengths, unknown enums). For every case
//! the answer is OK or one of the codes docs/API.md lists for that RPC, its message is one line,
//! an OK answer holds only finite numbers, and a valid query is answered right after each block.

use std::time::Duration;

use proptest::prelude::*;
use proptest::test_runner::{Config, TestCaseError, TestRunner};
use selftransfer_e2e::Service;
use selftransfer_proto::v1 as pb;
use tonic::Code;
use tonic::codec::{Codec, DecodeBuf, Decoder, EncodeBuf, Encoder};
use tonic::transport::Channel;

/// Cases per RPC and kind (bytes, fields).
const CASES: u32 = 1_000;

/// Sends and receives message bodies as raw bytes, so that any bytes can be sent.
#[derive(Clone, Default)]
struct RawCodec;

struct RawEncoder;
struct RawDecoder;

impl Encoder for RawEncoder {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn encode(&mut self, item: Vec<u8>, dst: &mut EncodeBuf<'_>) -> Result<(), tonic::Status> {
        use bytes::BufMut;
        dst.put_slice(&item);
        Ok(())
    }
}

impl Decoder for RawDecoder {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn decode(&mut self, src: &mut DecodeBuf<'_>) -> Result<Option<Vec<u8>>, tonic::Status> {
        use bytes::Buf;
        let mut out = vec![0; src.remaining()];
        src.copy_to_slice(&mut out);
        Ok(Some(out))
    }
}

impl Codec for RawCodec {
    type Encode = Vec<u8>;
    type Decode = Vec<u8>;
    type Encoder = RawEncoder;
    type Decoder = RawDecoder;
    fn encoder(&mut self) -> RawEncoder {
        RawEncoder
    }
    fn decoder(&mut self) -> RawDecoder {
        RawDecoder
    }
}

/// One unary call of `path` with `body` as the request's bytes: the response's bytes or the
/// status.
async fn raw_call(
    channel: &Channel,
    path: &'static str,
    body: Vec<u8>,
    token: Option<&str>,
) -> Result<Vec<u8>, tonic::Status> {
    let mut grpc = tonic::client::Grpc::new(channel.clone());
    grpc.ready()
        .await
        .map_err(|e| tonic::Status::unavailable(e.to_string()))?;
    let mut request = tonic::Request::new(body);
    request.set_timeout(Duration::from_secs(30));
    if let Some(t) = token {
        request
            .metadata_mut()
            .insert("authorization", format!("Bearer {t}").parse().unwrap());
    }
    grpc.unary(
        request,
        tonic::codegen::http::uri::PathAndQuery::from_static(path),
        RawCodec,
    )
    .await
    .map(tonic::Response::into_inner)
}

/// The codes an RPC may answer with besides OK (docs/API.md). INTERNAL is the code every gRPC
/// implementation gives a request body that does not decode as the message.
fn allowed(path: &str) -> &'static [Code] {
    match path {
        "/selftransfer.v1.AdvisorService/Info" | "/selftransfer.v1.LearnerService/Status" => {
            &[Code::Internal]
        }
        "/selftransfer.v1.AdvisorService/Intersect"
        | "/selftransfer.v1.AdvisorService/SampleActions"
        | "/selftransfer.v1.AdvisorService/Act" => &[
            Code::InvalidArgument,
            Code::OutOfRange,
            Code::ResourceExhausted,
            Code::Internal,
        ],
        "/selftransfer.v1.AdvisorService/LoadAdvisor" => &[
            Code::InvalidArgument,
            Code::FailedPrecondition,
            Code::Unauthenticated,
            Code::Internal,
        ],
        "/selftransfer.v1.LearnerService/Register" => &[Code::InvalidArgument, Code::Internal],
        "/selftransfer.v1.LearnerService/SendTransitions" => &[
            Code::InvalidArgument,
            Code::NotFound,
            Code::FailedPrecondition,
            Code::Internal,
        ],
        "/selftransfer.v1.LearnerService/DistillBatches" => {
            &[Code::OutOfRange, Code::FailedPrecondition, Code::Internal]
        }
        _ => &[],
    }
}

/// Checks one answer of `path`: an allowed code with a one-line message, or an OK answer whose
/// numbers are all finite.
fn check(path: &str, answer: &Result<Vec<u8>, tonic::Status>) -> Result<(), TestCaseError> {
    use prost::Message;
    match answer {
        Err(s) => {
            prop_assert!(
                allowed(path).contains(&s.code()),
                "{path}: {:?} is not a documented code ({})",
                s.code(),
                s.message()
            );
            prop_assert!(!s.message().contains('\n'), "{path}: {}", s.message());
            prop_assert!(s.message().len() <= 400, "{path}: {}", s.message());
        }
        Ok(bytes) => {
            let finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
            match path {
                "/selftransfer.v1.AdvisorService/Intersect" => {
                    let r = pb::IntersectResponse::decode(&bytes[..]).unwrap();
                    prop_assert!(finite(&r.actions), "{r:?}");
                    prop_assert!(r.actions.iter().all(|a| a.abs() <= 1.0), "{r:?}");
                }
                "/selftransfer.v1.AdvisorService/SampleActions" => {
                    let r = pb::SampleActionsResponse::decode(&bytes[..]).unwrap();
                    prop_assert!(finite(&r.actions), "{r:?}");
                }
                "/selftransfer.v1.AdvisorService/Act" => {
                    let r = pb::ActResponse::decode(&bytes[..]).unwrap();
                    prop_assert!(finite(&r.actions) && finite(&r.mean) && finite(&r.log_std));
                }
                _ => {}
            }
        }
    }
    Ok(())
}

fn float() -> impl Strategy<Value = f32> {
    prop_oneof![
        4 => -3.0f32..3.0,
        1 => Just(0.0f32),
        1 => Just(f32::NAN),
        1 => Just(f32::INFINITY),
        1 => Just(f32::NEG_INFINITY),
        1 => Just(3e38f32),
        1 => Just(-3e38f32),
        1 => Just(-25.0f32),
        1 => any::<f32>(),
    ]
}

fn floats(max: usize) -> impl Strategy<Value = Vec<f32>> {
    prop::collection::vec(float(), 0..max)
}

fn small_u32() -> impl Strategy<Value = u32> {
    prop_oneof![4 => 0u32..80, 1 => any::<u32>()]
}

fn intersect_request() -> impl Strategy<Value = pb::IntersectRequest> {
    (
        floats(16),
        floats(8),
        floats(8),
        prop_oneof![4 => 0i32..5, 1 => any::<i32>()],
        prop::option::of(small_u32()),
        prop::option::of(prop_oneof![
            0.0f64..1.0,
            Just(f64::NAN),
            Just(-1.0),
            Just(2.0)
        ]),
        prop::option::of(any::<u64>()),
    )
        .prop_map(
            |(observations, learner_mean, learner_log_std, method, candidates, psi, seed)| {
                pb::IntersectRequest {
                    observations,
                    learner_mean,
                    learner_log_std,
                    method,
                    candidates,
                    psi,
                    seed,
                    request_id: 7,
                }
            },
        )
}

fn transition_batch(run_id: String) -> impl Strategy<Value = pb::TransitionBatch> {
    (
        0u64..4,
        floats(12),
        floats(4),
        floats(4),
        floats(12),
        prop::collection::vec(any::<bool>(), 0..4),
        prop::collection::vec(prop_oneof![3 => 0u32..2, 1 => any::<u32>()], 0..4),
        prop::collection::vec(any::<bool>(), 0..4),
        prop_oneof![3 => 0u64..4, 1 => any::<u64>()],
    )
        .prop_map(
            move |(
                sequence,
                obs,
                actions,
                rewards,
                next_obs,
                terminated,
                env_index,
                episode_end,
                fallback_steps,
            )| {
                let n = episode_end.len();
                pb::TransitionBatch {
                    run_id: run_id.clone(),
                    sequence,
                    policy_version: 0,
                    obs,
                    actions,
                    rewards,
                    next_obs,
                    terminated,
                    env_index,
                    episode_end,
                    advised: vec![false; n],
                    fallback_steps,
                }
            },
        )
}

/// Random bytes: short and long, and valid encodings with bytes flipped, cut or appended.
fn body(valid: Vec<u8>) -> impl Strategy<Value = Vec<u8>> {
    let mutated = (
        Just(valid.clone()),
        prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..4),
        any::<prop::sample::Index>(),
        prop::collection::vec(any::<u8>(), 0..8),
    )
        .prop_map(|(mut v, flips, cut, tail)| {
            if !v.is_empty() {
                for (i, b) in flips {
                    let i = i.index(v.len());
                    v[i] ^= b | 1;
                }
                v.truncate(cut.index(v.len() + 1));
            }
            v.extend(tail);
            v
        });
    prop_oneof![
        prop::collection::vec(any::<u8>(), 0..64),
        prop::collection::vec(any::<u8>(), 0..2048),
        mutated,
    ]
}

fn runner() -> TestRunner {
    TestRunner::new(Config {
        cases: CASES,
        failure_persistence: None,
        ..Config::default()
    })
}

/// Runs `CASES` cases of `strategy` against `path`: `request` turns each into the request's
/// body and the admin token to send; each answer is checked.
fn property<S: Strategy>(
    runtime: &tokio::runtime::Runtime,
    channel: &Channel,
    path: &'static str,
    strategy: S,
    request: impl Fn(S::Value) -> (Vec<u8>, Option<&'static str>),
) {
    runner()
        .run(&strategy, |value| {
            let (body, token) = request(value);
            let answer = runtime.block_on(raw_call(channel, path, body, token));
            check(path, &answer)
        })
        .unwrap_or_else(|e| panic!("{path}: {e}"));
    eprintln!("{path}: {CASES} cases");
}

fn encode(m: &impl prost::Message) -> Vec<u8> {
    m.encode_to_vec()
}

#[test]
fn every_advisor_rpc_answers_random_input_with_documented_codes() {
    use prost::Message;
    let dir = tempfile::tempdir().unwrap();
    let token = dir.path().join("admin.token");
    std::fs::write(&token, "admin-secret").unwrap();
    let service = selftransfer_e2e::start_pendulum_advisor("127.0.0.1:0", &token, &[]);
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let channel = runtime
        .block_on(Channel::from_shared(service.url()).unwrap().connect())
        .unwrap();
    let valid = pb::IntersectRequest {
        observations: vec![0.1, -0.2, 0.3],
        learner_mean: vec![0.2],
        learner_log_std: vec![-0.5],
        method: pb::IntersectionMethod::Sampled as i32,
        candidates: Some(64),
        psi: None,
        seed: Some(1),
        request_id: 1,
    };
    let still_serving = || {
        let answer = runtime
            .block_on(raw_call(
                &channel,
                "/selftransfer.v1.AdvisorService/Intersect",
                encode(&valid),
                None,
            ))
            .expect("a valid query after the block");
        let r = pb::IntersectResponse::decode(&answer[..]).unwrap();
        assert_eq!(r.actions.len(), 1);
        assert!(r.actions[0].is_finite() && r.actions[0].abs() <= 1.0);
    };
    let sample = pb::SampleActionsRequest {
        observation: vec![0.1, 0.2, 0.3],
        count: Some(3),
        seed: Some(2),
    };
    let act = pb::ActRequest {
        observations: vec![0.1, 0.2, 0.3],
        deterministic: false,
        seed: Some(3),
    };
    let load = pb::LoadAdvisorRequest {
        advisor: Some(pb::load_advisor_request::Advisor::Snapshot(vec![1, 2, 3])),
        version: 1,
    };
    let paths_and_valid: [(&'static str, Vec<u8>); 5] = [
        ("/selftransfer.v1.AdvisorService/Info", vec![]),
        ("/selftransfer.v1.AdvisorService/Intersect", encode(&valid)),
        (
            "/selftransfer.v1.AdvisorService/SampleActions",
            encode(&sample),
        ),
        ("/selftransfer.v1.AdvisorService/Act", encode(&act)),
        ("/selftransfer.v1.AdvisorService/LoadAdvisor", encode(&load)),
    ];
    for (path, valid_bytes) in paths_and_valid {
        property(&runtime, &channel, path, body(valid_bytes), |bytes| {
            (bytes, Some("admin-secret"))
        });
        still_serving();
    }

    // Random field values.
    property(
        &runtime,
        &channel,
        "/selftransfer.v1.AdvisorService/Intersect",
        intersect_request(),
        move |q| (encode(&q), None),
    );
    still_serving();
    property(
        &runtime,
        &channel,
        "/selftransfer.v1.AdvisorService/SampleActions",
        (
            floats(6),
            prop::option::of(small_u32()),
            prop::option::of(any::<u64>()),
        ),
        move |(observation, count, seed)| {
            let m = pb::SampleActionsRequest {
                observation,
                count,
                seed,
            };
            (encode(&m), None)
        },
    );
    still_serving();
    property(
        &runtime,
        &channel,
        "/selftransfer.v1.AdvisorService/Act",
        (floats(12), any::<bool>(), prop::option::of(any::<u64>())),
        move |(observations, deterministic, seed)| {
            let m = pb::ActRequest {
                observations,
                deterministic,
                seed,
            };
            (encode(&m), None)
        },
    );
    still_serving();
    property(
        &runtime,
        &channel,
        "/selftransfer.v1.AdvisorService/LoadAdvisor",
        (
            prop::collection::vec(any::<u8>(), 0..512),
            any::<bool>(),
            any::<u64>(),
            any::<bool>(),
        ),
        move |(bytes, torchscript, version, with_token)| {
            let advisor = if torchscript {
                pb::load_advisor_request::Advisor::Torchscript(bytes)
            } else {
                pb::load_advisor_request::Advisor::Snapshot(bytes)
            };
            let m = pb::LoadAdvisorRequest {
                advisor: Some(advisor),
                version,
            };
            (encode(&m), with_token.then_some("admin-secret"))
        },
    );
    still_serving();
}

#[test]
fn every_learner_rpc_answers_random_input_with_documented_codes() {
    use prost::Message;
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let service = Service::start(&[
        "learner",
        "--listen",
        "127.0.0.1:0",
        "--env",
        "pendulum",
        "--method",
        "sac",
        "--steps",
        "1000000",
        "--hidden",
        "16,16",
        "--threads",
        "1",
        // Far more than the test's transitions: no update runs, so no case waits on one.
        "--update-after",
        "1000000",
        // The registered actor must not be timed out while bad batches are all it sends.
        "--actor-timeout-s",
        "100000",
        "--out",
        out.to_str().unwrap(),
    ]);
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let channel = runtime
        .block_on(Channel::from_shared(service.url()).unwrap().connect())
        .unwrap();
    let register = pb::RegisterRequest {
        actor_name: "fuzz".into(),
        envs: 2,
    };
    let reg = runtime
        .block_on(raw_call(
            &channel,
            "/selftransfer.v1.LearnerService/Register",
            encode(&register),
            None,
        ))
        .unwrap();
    let run_id = pb::RegisterResponse::decode(&reg[..]).unwrap().run_id;
    let still_serving = || {
        let answer = runtime
            .block_on(raw_call(
                &channel,
                "/selftransfer.v1.LearnerService/Status",
                vec![],
                None,
            ))
            .expect("Status after the block");
        pb::StatusResponse::decode(&answer[..]).unwrap();
    };
    let batch = pb::TransitionBatch {
        run_id: run_id.clone(),
        sequence: 1_000_000,
        obs: vec![0.1; 3],
        actions: vec![0.5],
        rewards: vec![-1.0],
        next_obs: vec![0.2; 3],
        terminated: vec![false],
        env_index: vec![0],
        episode_end: vec![false],
        advised: vec![false],
        ..Default::default()
    };
    let distill = pb::DistillBatchesRequest {
        batch_size: 4,
        batches: 1,
    };
    let paths_and_valid: [(&'static str, Vec<u8>); 4] = [
        ("/selftransfer.v1.LearnerService/Status", vec![]),
        (
            "/selftransfer.v1.LearnerService/Register",
            encode(&register),
        ),
        (
            "/selftransfer.v1.LearnerService/SendTransitions",
            encode(&batch),
        ),
        (
            "/selftransfer.v1.LearnerService/DistillBatches",
            encode(&distill),
        ),
    ];
    for (path, valid_bytes) in paths_and_valid {
        property(&runtime, &channel, path, body(valid_bytes), |bytes| {
            (bytes, None)
        });
        still_serving();
    }
    property(
        &runtime,
        &channel,
        "/selftransfer.v1.LearnerService/SendTransitions",
        transition_batch(run_id.clone()),
        move |b| (encode(&b), None),
    );
    still_serving();
    property(
        &runtime,
        &channel,
        "/selftransfer.v1.LearnerService/DistillBatches",
        (small_u32(), small_u32()),
        move |(batch_size, batches)| {
            let m = pb::DistillBatchesRequest {
                batch_size,
                batches,
            };
            (encode(&m), None)
        },
    );
    still_serving();
    // Whatever was accepted, the counters did not wrap: each accepted batch adds at most its
    // 3 transitions' fallback steps.
    let answer = runtime
        .block_on(raw_call(
            &channel,
            "/selftransfer.v1.LearnerService/Status",
            vec![],
            None,
        ))
        .unwrap();
    let s = pb::StatusResponse::decode(&answer[..]).unwrap();
    assert!(s.fallback_steps <= 3 * 6 * u64::from(CASES), "{s:?}");
}

#[test]
fn an_undecodable_stream_frame_ends_the_stream_with_a_status_that_says_so() {
    use prost::Message;
    let service = Service::start(&["advisor", "--listen", "127.0.0.1:0", "--env", "pendulum"]);
    let runtime = tokio::runtime::Runtime::new().unwrap();
    runtime.block_on(async {
        let channel = Channel::from_shared(service.url())
            .unwrap()
            .connect()
            .await
            .unwrap();
        let valid = |request_id| {
            pb::IntersectRequest {
                observations: vec![0.1, -0.2, 0.3],
                learner_mean: vec![0.2],
                learner_log_std: vec![-0.5],
                method: pb::IntersectionMethod::Sampled as i32,
                candidates: Some(64),
                psi: None,
                seed: Some(1),
                request_id,
            }
            .encode_to_vec()
        };
        // A valid frame, bytes that are no IntersectRequest (field 1 with wire type 7), a valid
        // frame.
        let frames = vec![valid(1), vec![0x0f, 0xff, 0xff], valid(3)];
        let mut grpc = tonic::client::Grpc::new(channel);
        grpc.ready().await.unwrap();
        let mut replies = grpc
            .streaming(
                tonic::Request::new(tokio_stream::iter(frames)),
                tonic::codegen::http::uri::PathAndQuery::from_static(
                    "/selftransfer.v1.AdvisorService/IntersectStream",
                ),
                RawCodec,
            )
            .await
            .unwrap()
            .into_inner();
        let first = replies
            .message()
            .await
            .unwrap()
            .expect("an answer to frame 1");
        let first = pb::IntersectStreamResponse::decode(&first[..]).unwrap();
        assert_eq!(first.request_id, 1);
        assert!(matches!(
            first.outcome,
            Some(pb::intersect_stream_response::Outcome::Response(_))
        ));
        let end = replies.message().await.unwrap_err();
        assert_eq!(end.code(), Code::InvalidArgument, "{end:?}");
        assert!(
            end.message().starts_with("frame 2 could not be decoded"),
            "{}",
            end.message()
        );
    });
}
