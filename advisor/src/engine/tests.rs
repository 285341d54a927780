use super::failures::non_finite_row;
use super::*;
use selftransfer_policy::{ActionScale, ActorConfig, GaussianActor, with_torch_seed};
use tch::Device;

fn actor(hidden: Vec<usize>) -> GaussianActor {
    let mut config = ActorConfig::new(3, 2, ActionScale::new(vec![-1.0; 2], vec![1.0; 2]));
    config.hidden = hidden;
    with_torch_seed(0, || GaussianActor::new(config, Device::Cpu))
}

fn fill(actor: &GaussianActor, value: f64) {
    tch::no_grad(|| {
        let _ = actor.params.flat.shallow_clone().fill_(value);
    });
}

/// A TorchScript advisor for 3 observations and 1 action, traced from `forward` (obs
/// [B, 3] to one [B, 2] tensor: mean | log_std, our exporter's layout).
fn traced(forward: impl Fn(&tch::Tensor) -> tch::Tensor) -> AdvisorPolicy {
    let example = tch::Tensor::zeros([2, 3], (tch::Kind::Float, Device::Cpu));
    let module = tch::CModule::create_by_tracing("Traced", "forward", &[example], &mut |x| {
        vec![forward(&x[0])]
    })
    .unwrap();
    AdvisorPolicy::TorchScript {
        module,
        obs_dim: 3,
        act_dim: 1,
        device: Device::Cpu,
        metadata: None,
    }
}

/// Queues a deterministic `Act` job for `obs`; its answer arrives on the receiver.
fn act(engine: &EngineHandle, obs: Vec<f32>) -> oneshot::Receiver<Answer> {
    let (reply, answer) = oneshot::channel();
    let job = Job {
        obs,
        query: Query::Act {
            deterministic: true,
        },
        seed: Some(1),
        reply,
        enqueued: Instant::now(),
    };
    engine.submit(job).unwrap();
    answer
}

#[test]
fn probe_refuses_an_advisor_with_non_finite_outputs() {
    let a = actor(vec![16, 16]);
    let advisor = AdvisorPolicy::Native(a);
    assert_eq!(probe(&advisor), Ok(()));
    if let AdvisorPolicy::Native(a) = &advisor {
        fill(a, f64::NAN);
    }
    let err = probe(&advisor).unwrap_err();
    assert!(err.contains("not finite"), "{err}");
}

#[test]
fn a_non_finite_output_fails_its_own_job_only() {
    // All weights 1: an observation of 3e38 overflows to an infinite mean, 0.1 does not.
    let a = actor(vec![4]);
    fill(&a, 1.0);
    let config = EngineConfig {
        max_batch_wait: Duration::from_millis(200),
        workers: 1,
        ..EngineConfig::default()
    };
    let metrics = Arc::new(Metrics::default());
    let engine = start(AdvisorPolicy::Native(a), 0, "init", config, metrics).unwrap();
    let ask = |obs: Vec<f32>| act(&engine, obs);
    let huge = ask([0.1, 0.1, 0.1, 3e38, 3e38, 3e38].to_vec());
    let fine = ask(vec![0.1; 3]);
    match huge.blocking_recv().unwrap() {
        Answer::Failed { code, message } => {
            assert_eq!(code, tonic::Code::InvalidArgument);
            assert!(message.contains("state 1"), "{message}");
        }
        other => panic!("expected a failure, got {other:?}"),
    }
    match fine.blocking_recv().unwrap() {
        Answer::Act { actions, mean, .. } => {
            assert!(actions.iter().chain(&mean).all(|v| v.is_finite()));
        }
        other => panic!("expected an answer, got {other:?}"),
    }
}

#[test]
fn a_poison_job_fails_alone() {
    // A TorchScript advisor (one [B, 2] output: mean | log_std) that raises for an
    // observation whose first value is 4 or more (an index out of range) and answers the
    // others: batched with good jobs, only its own job fails.
    let advisor = traced(|x| {
        let table = tch::Tensor::zeros([4, 2], (tch::Kind::Float, Device::Cpu));
        let index = x
            .narrow(1, 0, 1)
            .abs()
            .floor()
            .to_kind(tch::Kind::Int64)
            .view([-1]);
        table.index_select(0, &index)
    });
    let config = EngineConfig {
        max_batch_wait: Duration::from_millis(200),
        workers: 1,
        ..EngineConfig::default()
    };
    let engine = start(
        advisor,
        0,
        "torchscript",
        config,
        Arc::new(Metrics::default()),
    )
    .unwrap();
    let ask = |first: f32| act(&engine, vec![first, 0.0, 0.0]);
    let poison = ask(5.0);
    let good: Vec<_> = (0..10).map(|i| ask(i as f32 * 0.3)).collect();
    match poison.blocking_recv().unwrap() {
        Answer::Failed { code, message } => {
            assert_eq!(code, tonic::Code::Internal);
            assert!(!message.contains('\n'), "{message}");
        }
        other => panic!("expected a failure, got {other:?}"),
    }
    for answer in good {
        match answer.blocking_recv().unwrap() {
            Answer::Act { actions, .. } => assert_eq!(actions, [0.0]),
            other => panic!("a good job failed: {other:?}"),
        }
    }
}

#[test]
fn probe_refuses_a_torchscript_advisor_whose_mean_is_nan() {
    let advisor = traced(|x| x.narrow(1, 0, 2) * f64::NAN);
    let err = probe(&advisor).unwrap_err();
    assert!(err.contains("not finite"), "{err}");
}

#[test]
fn non_finite_rows_are_found() {
    assert_eq!(non_finite_row(&[0.0, 1.0, 2.0, 3.0], 2), None);
    assert_eq!(non_finite_row(&[0.0, 1.0, 2.0, f32::NAN], 2), Some(1));
    assert_eq!(non_finite_row(&[f32::INFINITY, 1.0], 2), Some(0));
}
