//! The `selftransfer.v1.AdvisorService` handlers: validate, queue a job for the engine, answer.

use std::pin::Pin;
use std::sync::Arc;
use std::time::Instant;

use selftransfer_envs::EnvSpec;
use selftransfer_policy::AdvisorPolicy;
use selftransfer_policy::intersection::{self, Method, Source};
use selftransfer_proto::v1 as pb;
use tch::Device;
use tokio::sync::oneshot;
use tokio_stream::Stream;
use tokio_stream::wrappers::ReceiverStream;
use tonic::metadata::MetadataMap;
use tonic::{Request, Response, Status, Streaming};

use crate::engine::{self, Answer, EngineHandle, Job, Query, SubmitError, Swap};
use crate::metrics::Metrics;
use crate::validate::{self, Limits};

/// The service; cheap to clone (handlers share one engine).
#[derive(Clone)]
pub struct AdvisorServer {
    inner: Arc<Inner>,
}

struct Inner {
    engine: EngineHandle,
    env: EnvSpec,
    limits: Limits,
    /// Required (as `authorization: Bearer <token>`) by calls that change state.
    admin_token: Option<String>,
    metrics: Arc<Metrics>,
    device: Device,
    /// Serialises advisor loads, so versions only ever increase.
    load_lock: tokio::sync::Mutex<()>,
}

impl AdvisorServer {
    pub fn new(
        engine: EngineHandle,
        env: EnvSpec,
        limits: Limits,
        admin_token: Option<String>,
        metrics: Arc<Metrics>,
        device: Device,
    ) -> Self {
        Self {
            inner: Arc::new(Inner {
                engine,
                env,
                limits,
                admin_token,
                metrics,
                device,
                load_lock: tokio::sync::Mutex::new(()),
            }),
        }
    }
}

/// An env's spec as the protocol carries it (Info here, Register in the learner service).
pub fn env_spec_to_proto(spec: &EnvSpec) -> pb::EnvSpec {
    let space = |s: &selftransfer_envs::BoxSpace| pb::BoxSpace {
        low: s.low.clone(),
        high: s.high.clone(),
    };
    pb::EnvSpec {
        name: spec.name.to_owned(),
        observation_space: Some(space(&spec.observation_space)),
        action_space: Some(space(&spec.action_space)),
        max_episode_steps: spec.max_episode_steps,
    }
}

fn source_to_proto(source: Source) -> pb::ActionSource {
    match source {
        Source::Advisor => pb::ActionSource::Advisor,
        Source::Learner => pb::ActionSource::Learner,
        Source::Product => pb::ActionSource::Product,
    }
}

impl Inner {
    async fn call(&self, obs: Vec<f32>, query: Query, seed: Option<u64>) -> Result<Answer, Status> {
        let (reply, answer) = oneshot::channel();
        let job = Job {
            obs,
            query,
            seed,
            reply,
            enqueued: Instant::now(),
        };
        self.engine.submit(job).map_err(|e| match e {
            SubmitError::Full { .. } => {
                self.metrics.shed.inc();
                Status::resource_exhausted(e.to_string())
            }
            SubmitError::Stopped => Status::unavailable(e.to_string()),
        })?;
        match answer.await {
            Ok(Answer::Failed { code, message }) => Err(Status::new(code, message)),
            Ok(answer) => Ok(answer),
            Err(_) => Err(Status::internal(
                "the advisor engine stopped before answering (see the server log)",
            )),
        }
    }

    async fn intersect(&self, r: pb::IntersectRequest) -> Result<pb::IntersectResponse, Status> {
        let (obs_dim, act_dim) = (self.engine.obs_dim, self.engine.act_dim);
        let limits = &self.limits;
        let states = validate::batch(
            "observations",
            &r.observations,
            obs_dim,
            limits.max_states_per_request,
        )?;
        validate::rows_of("learner_mean", &r.learner_mean, states, act_dim)?;
        validate::rows_of("learner_log_std", &r.learner_log_std, states, act_dim)?;
        validate::log_std("learner_log_std", &r.learner_log_std)?;
        let method = validate::method(r.method, limits)?;
        let candidates = match method {
            Method::Sampled | Method::Min => validate::count("candidates", r.candidates, limits)?,
            Method::GaussianProduct | Method::Ppr => 0,
        };
        validate::work(states, candidates, limits)?;
        let psi = validate::psi(r.psi, limits)?;
        let query = Query::Intersect {
            learner_mean: r.learner_mean,
            learner_log_std: r.learner_log_std,
            params: intersection::Params {
                method,
                candidates,
                psi,
            },
        };
        let Answer::Intersect {
            actions,
            sources,
            accepted_index,
            examined,
            accepted_argmax,
            version,
        } = self.call(r.observations, query, r.seed).await?
        else {
            unreachable!("an intersect job gets an intersect answer")
        };
        self.metrics.states.inc_by(states as u64);
        Ok(pb::IntersectResponse {
            actions,
            sources: sources
                .into_iter()
                .map(|s| source_to_proto(s) as i32)
                .collect(),
            accepted_index,
            examined,
            advisor_version: version,
            request_id: r.request_id,
            accepted_argmax,
        })
    }

    fn authorize(&self, metadata: &MetadataMap) -> Result<(), Status> {
        let Some(expected) = &self.admin_token else {
            return Err(Status::unauthenticated(
                "this is an admin call, and the server has no admin token configured \
                 (start it with --admin-token-file)",
            ));
        };
        selftransfer_service::check_bearer(metadata, expected, "admin")
    }

    async fn load(&self, r: pb::LoadAdvisorRequest) -> Result<pb::LoadAdvisorResponse, Status> {
        let _serialised = self.load_lock.lock().await;
        let current = self.engine.version();
        if r.version <= current {
            return Err(Status::failed_precondition(format!(
                "version {} does not increase the current version {current}",
                r.version
            )));
        }
        let (obs_dim, act_dim, device) = (self.engine.obs_dim, self.engine.act_dim, self.device);
        let (bytes, origin) = match r.advisor {
            Some(pb::load_advisor_request::Advisor::Snapshot(b)) => (b, "snapshot"),
            Some(pb::load_advisor_request::Advisor::Torchscript(b)) => (b, "torchscript"),
            None => {
                return Err(Status::invalid_argument(
                    "no advisor: set `snapshot` or `torchscript`",
                ));
            }
        };
        let advisor = tokio::task::spawn_blocking(move || {
            let parsed = if origin == "snapshot" {
                if !bytes.starts_with(b"SELFTRANSFER-BUNDLE") {
                    return Err(Status::invalid_argument(
                        "`snapshot` does not hold a selftransfer actor snapshot",
                    ));
                }
                AdvisorPolicy::from_bytes(&bytes, "snapshot", obs_dim, device)
            } else {
                AdvisorPolicy::torchscript_from_bytes(&bytes, "torchscript", obs_dim, device)
            };
            let advisor = parsed.map_err(|e| match e {
                selftransfer_policy::AdvisorError::BadShape { .. } => {
                    Status::failed_precondition(validate::brief(&e.to_string()))
                }
                _ => Status::invalid_argument(validate::brief(&e.to_string())),
            })?;
            if advisor.obs_dim() != obs_dim || advisor.act_dim() != act_dim {
                return Err(Status::failed_precondition(format!(
                    "the advisor maps {} observations to {} actions; this service's env has {obs_dim} and {act_dim}",
                    advisor.obs_dim(),
                    advisor.act_dim()
                )));
            }
            engine::probe(&advisor).map_err(Status::invalid_argument)?;
            Ok(advisor)
        })
        .await
        .map_err(|e| {
            Status::internal(format!(
                "loading the advisor failed: {}",
                validate::brief(&e.to_string())
            ))
        })??;
        let (done, previous) = oneshot::channel();
        self.engine
            .swap(Swap {
                advisor,
                version: r.version,
                origin,
                done,
            })
            .map_err(|e| Status::unavailable(e.to_string()))?;
        let previous = previous
            .await
            .map_err(|_| Status::internal("the advisor engine stopped during the swap"))?;
        Ok(pb::LoadAdvisorResponse {
            advisor_version: r.version,
            previous_version: previous,
        })
    }
}

/// The status that ends a stream whose `frame`-th inbound message could not be read. tonic
/// reports a frame that does not decode as INTERNAL; it is the client's error.
fn inbound_error(frame: u64, status: &Status) -> Status {
    let message = validate::brief(status.message());
    match status.code() {
        tonic::Code::Internal => {
            Status::invalid_argument(format!("frame {frame} could not be decoded: {message}"))
        }
        code => Status::new(code, format!("frame {frame} could not be read: {message}")),
    }
}

fn code_of<T>(result: &Result<T, Status>) -> tonic::Code {
    result
        .as_ref()
        .map_or_else(|s| s.code(), |_| tonic::Code::Ok)
}

type IntersectStream =
    Pin<Box<dyn Stream<Item = Result<pb::IntersectStreamResponse, Status>> + Send>>;

#[tonic::async_trait]
impl pb::advisor_service_server::AdvisorService for AdvisorServer {
    async fn info(
        &self,
        _: Request<pb::InfoRequest>,
    ) -> Result<Response<pb::InfoResponse>, Status> {
        let inner = &self.inner;
        Ok(Response::new(pb::InfoResponse {
            env: Some(env_spec_to_proto(&inner.env)),
            obs_dim: inner.engine.obs_dim as u32,
            act_dim: inner.engine.act_dim as u32,
            advisor_version: inner.engine.version(),
            methods: Method::ALL
                .iter()
                .map(|m| validate::to_proto(*m) as i32)
                .collect(),
            default_candidates: inner.limits.default_candidates,
            max_candidates: inner.limits.max_candidates,
            max_states_per_request: inner.limits.max_states_per_request,
            max_message_bytes: inner.limits.max_message_bytes as u64,
            advisor_origin: inner.engine.origin().to_owned(),
            max_candidates_per_request: inner.limits.max_candidates_per_request,
        }))
    }

    async fn intersect(
        &self,
        request: Request<pb::IntersectRequest>,
    ) -> Result<Response<pb::IntersectResponse>, Status> {
        let start = Instant::now();
        let result = self.inner.intersect(request.into_inner()).await;
        self.inner
            .metrics
            .record("Intersect", code_of(&result), start.elapsed());
        result.map(Response::new)
    }

    type IntersectStreamStream = IntersectStream;

    async fn intersect_stream(
        &self,
        request: Request<Streaming<pb::IntersectRequest>>,
    ) -> Result<Response<IntersectStream>, Status> {
        let mut inbound = request.into_inner();
        let inner = self.inner.clone();
        let (tx, rx) = tokio::sync::mpsc::channel(4);
        tokio::spawn(async move {
            // Ends when the client closes its side or stops reading; a frame that cannot be
            // read ends the stream with a status that says why.
            let mut frame: u64 = 0;
            loop {
                frame += 1;
                let message = match inbound.message().await {
                    Ok(Some(message)) => message,
                    Ok(None) => break,
                    Err(status) => {
                        let status = inbound_error(frame, &status);
                        tracing::debug!(
                            code = ?status.code(),
                            message = status.message(),
                            "IntersectStream ended on an unreadable frame"
                        );
                        let _ = tx.send(Err(status)).await;
                        break;
                    }
                };
                let start = Instant::now();
                let request_id = message.request_id;
                let result = inner.intersect(message).await;
                inner
                    .metrics
                    .record("IntersectStream", code_of(&result), start.elapsed());
                let outcome = match result {
                    Ok(response) => pb::intersect_stream_response::Outcome::Response(response),
                    Err(status) => pb::intersect_stream_response::Outcome::Error(pb::StreamError {
                        code: status.code() as i32,
                        message: status.message().to_owned(),
                    }),
                };
                let reply = pb::IntersectStreamResponse {
                    request_id,
                    outcome: Some(outcome),
                };
                if tx.send(Ok(reply)).await.is_err() {
                    break;
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    async fn sample_actions(
        &self,
        request: Request<pb::SampleActionsRequest>,
    ) -> Result<Response<pb::SampleActionsResponse>, Status> {
        let start = Instant::now();
        let inner = &self.inner;
        let result = async {
            let r = request.into_inner();
            validate::batch("observation", &r.observation, inner.engine.obs_dim, 1)?;
            let count = validate::count("count", r.count, &inner.limits)?;
            validate::work(1, count, &inner.limits)?;
            match inner
                .call(r.observation, Query::Sample { count }, r.seed)
                .await?
            {
                Answer::Sample { actions, version } => Ok(pb::SampleActionsResponse {
                    actions,
                    advisor_version: version,
                }),
                _ => unreachable!("a sample job gets a sample answer"),
            }
        }
        .await;
        inner
            .metrics
            .record("SampleActions", code_of(&result), start.elapsed());
        result.map(Response::new)
    }

    async fn act(
        &self,
        request: Request<pb::ActRequest>,
    ) -> Result<Response<pb::ActResponse>, Status> {
        let start = Instant::now();
        let inner = &self.inner;
        let result = async {
            let r = request.into_inner();
            let states = validate::batch(
                "observations",
                &r.observations,
                inner.engine.obs_dim,
                inner.limits.max_states_per_request,
            )?;
            let query = Query::Act {
                deterministic: r.deterministic,
            };
            match inner.call(r.observations, query, r.seed).await? {
                Answer::Act {
                    actions,
                    mean,
                    log_std,
                    version,
                } => {
                    inner.metrics.states.inc_by(states as u64);
                    Ok(pb::ActResponse {
                        actions,
                        mean,
                        log_std,
                        advisor_version: version,
                    })
                }
                _ => unreachable!("an act job gets an act answer"),
            }
        }
        .await;
        inner
            .metrics
            .record("Act", code_of(&result), start.elapsed());
        result.map(Response::new)
    }

    async fn load_advisor(
        &self,
        request: Request<pb::LoadAdvisorRequest>,
    ) -> Result<Response<pb::LoadAdvisorResponse>, Status> {
        let start = Instant::now();
        let inner = &self.inner;
        let result = match inner.authorize(request.metadata()) {
            Ok(()) => inner.load(request.into_inner()).await,
            Err(status) => Err(status),
        };
        if let Err(status) = &result {
            tracing::warn!(code = ?status.code(), message = status.message(), "LoadAdvisor refused");
        }
        inner
            .metrics
            .record("LoadAdvisor", code_of(&result), start.elapsed());
        result.map(Response::new)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tonic::Code;

    #[test]
    fn an_unreadable_frame_names_itself() {
        let decode = Status::internal("failed to decode Protobuf message: invalid wire type\nmore");
        let status = inbound_error(2, &decode);
        assert_eq!(status.code(), Code::InvalidArgument);
        assert_eq!(
            status.message(),
            "frame 2 could not be decoded: failed to decode Protobuf message: invalid wire type"
        );
        let large = Status::out_of_range("Error, decoded message length too large");
        assert_eq!(inbound_error(5, &large).code(), Code::OutOfRange);
    }
}
