//! TorchScript advisors that misbehave, loaded into the real `selftransfer advisor` process
//! over gRPC: one whose outputs are NaN is refused by `LoadAdvisor`'s probe, and one that
//! raises for some observations fails those queries alone, never the good ones batched with
//! them.

use std::path::Path;

use selftransfer_e2e::{Service, start_pendulum_advisor};
use selftransfer_proto::v1 as pb;
use selftransfer_proto::v1::advisor_service_client::AdvisorServiceClient;
use tch::{CModule, Device, Kind, Tensor};
use tonic::transport::Channel;
use tonic::{Code, Request};

const TOKEN: &str = "torchscript-admin-token";

fn start_advisor(dir: &Path, extra: &[&str]) -> Service {
    let token_file = dir.join("admin.token");
    std::fs::write(&token_file, TOKEN).unwrap();
    start_pendulum_advisor("127.0.0.1:0", &token_file, extra)
}

async fn client(service: &Service) -> AdvisorServiceClient<Channel> {
    AdvisorServiceClient::connect(service.url())
        .await
        .expect("connecting to the advisor")
}

/// The bytes of a TorchScript module for Pendulum (observations [B, 3]) traced from
/// `forward`, which returns one [B, 2] tensor: mean | log_std, the exporter's layout.
fn traced(dir: &Path, name: &str, forward: impl Fn(&Tensor) -> Tensor) -> Vec<u8> {
    let example = Tensor::zeros([2, 3], (Kind::Float, Device::Cpu));
    let module = CModule::create_by_tracing("Traced", "forward", &[example], &mut |x| {
        vec![forward(&x[0])]
    })
    .unwrap();
    let path = dir.join(format!("{name}.pt"));
    module.save(&path).unwrap();
    std::fs::read(path).unwrap()
}

async fn load(
    c: &mut AdvisorServiceClient<Channel>,
    module: Vec<u8>,
    version: u64,
) -> Result<pb::LoadAdvisorResponse, tonic::Status> {
    let mut request = Request::new(pb::LoadAdvisorRequest {
        advisor: Some(pb::load_advisor_request::Advisor::Torchscript(module)),
        version,
    });
    request
        .metadata_mut()
        .insert("authorization", format!("Bearer {TOKEN}").parse().unwrap());
    c.load_advisor(request).await.map(|r| r.into_inner())
}

fn act(first: f32) -> pb::ActRequest {
    pb::ActRequest {
        observations: vec![first, 0.0, 0.0],
        deterministic: true,
        seed: Some(1),
    }
}

fn product(first: f32) -> pb::IntersectRequest {
    pb::IntersectRequest {
        observations: vec![first, 0.5, -0.5],
        learner_mean: vec![0.2],
        learner_log_std: vec![-0.5],
        method: pb::IntersectionMethod::GaussianProduct as i32,
        candidates: None,
        psi: None,
        seed: Some(3),
        request_id: 1,
    }
}

/// A short status message: one line, no C++ backtrace.
fn assert_brief(status: &tonic::Status) {
    let message = status.message();
    assert!(
        !message.contains('\n') && message.len() < 400,
        "{} bytes: {message}",
        message.len()
    );
    assert!(!message.contains("Exception raised from"), "{message}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_torchscript_advisor_with_nan_outputs_is_refused_and_the_old_one_serves_on() {
    let dir = tempfile::tempdir().unwrap();
    let service = start_advisor(dir.path(), &[]);
    let mut c = client(&service).await;
    let before = c.act(act(0.3)).await.unwrap().into_inner();

    // Its mean is NaN for every observation.
    let nan = traced(dir.path(), "nan", |x| x.narrow(1, 0, 2) * f64::NAN);
    let refused = load(&mut c, nan, 1).await.unwrap_err();
    assert_eq!(refused.code(), Code::InvalidArgument, "{refused:?}");
    assert!(refused.message().contains("not finite"), "{refused:?}");
    assert_brief(&refused);

    // The advisor it started with still serves, unchanged, and finite.
    let info = c.info(pb::InfoRequest {}).await.unwrap().into_inner();
    assert_eq!(
        (info.advisor_version, info.advisor_origin.as_str()),
        (0, "init")
    );
    let after = c.act(act(0.3)).await.unwrap().into_inner();
    assert_eq!(after.actions, before.actions);
    let p = c.intersect(product(0.1)).await.unwrap().into_inner();
    assert!(
        p.actions.iter().all(|a| a.is_finite() && a.abs() <= 1.0),
        "{p:?}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_query_on_which_the_advisor_raises_fails_alone_among_forty_good_ones() {
    let dir = tempfile::tempdir().unwrap();
    // A batch window of 20 ms: the concurrent queries below share batches.
    let service = start_advisor(dir.path(), &["--batch-wait-us", "20000"]);
    let mut c = client(&service).await;

    // It raises (an index out of range) for an observation whose first value is 4 or more in
    // magnitude and answers mean 0, log_std 0 for the others (LoadAdvisor's probe included).
    let poison = traced(dir.path(), "poison", |x| {
        let table = Tensor::zeros([4, 2], (Kind::Float, Device::Cpu));
        let index = x
            .narrow(1, 0, 1)
            .abs()
            .floor()
            .to_kind(Kind::Int64)
            .view([-1]);
        table.index_select(0, &index)
    });
    let loaded = load(&mut c, poison, 1).await.unwrap();
    assert_eq!(loaded.advisor_version, 1);

    for round in 0..3 {
        let poisoned = {
            let mut c = c.clone();
            tokio::spawn(async move { c.act(act(5.0)).await })
        };
        let good: Vec<_> = (0..40)
            .map(|i| {
                let mut c = c.clone();
                let first = (i % 13) as f32 * 0.25;
                tokio::spawn(async move {
                    if i % 2 == 0 {
                        c.act(act(first)).await.map(|r| r.into_inner().actions)
                    } else {
                        c.intersect(product(first))
                            .await
                            .map(|r| r.into_inner().actions)
                    }
                })
            })
            .collect();
        let failed = poisoned.await.unwrap().unwrap_err();
        assert_eq!(failed.code(), Code::Internal, "round {round}: {failed:?}");
        assert_brief(&failed);
        for (i, answer) in good.into_iter().enumerate() {
            let actions = answer
                .await
                .unwrap()
                .unwrap_or_else(|e| panic!("round {round}: good query {i} failed: {e:?}"));
            assert_eq!(actions.len(), 1);
            assert!(
                actions[0].is_finite() && actions[0].abs() <= 1.0,
                "{actions:?}"
            );
            if i % 2 == 0 {
                // The advisor's deterministic action: tanh(0).
                assert_eq!(actions, [0.0], "round {round}: query {i}");
            }
        }
    }

    // The service answers as before, and says it is serving.
    let info = c.info(pb::InfoRequest {}).await.unwrap().into_inner();
    assert_eq!(
        (info.advisor_version, info.advisor_origin.as_str()),
        (1, "torchscript")
    );
}
