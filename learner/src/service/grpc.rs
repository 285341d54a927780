//! The `selftransfer.v1.LearnerService` handlers: check the actor token, hand the request to the
//! core thread, answer.

use std::pin::Pin;
use std::sync::{Arc, mpsc};

use selftransfer_proto::v1 as pb;
use tokio::sync::{oneshot, watch};
use tokio_stream::Stream;
use tonic::{Request, Response, Status};

use super::MAX_ACTOR_ENVS;
use super::core::{Command, DistillRequest};
use super::heartbeat::{Heartbeats, InFlight};

/// The service; cheap to clone (handlers share the core's channels).
#[derive(Clone)]
pub(super) struct LearnerServer {
    pub(super) commands: mpsc::Sender<Command>,
    /// Method dpd: the partner's calls (`None`: this learner does not distil).
    pub(super) distill: Option<mpsc::Sender<DistillRequest>>,
    pub(super) heartbeats: Heartbeats,
    pub(super) weights: watch::Receiver<(u64, Vec<u8>)>,
    /// Required from actors when set.
    pub(super) actor_token: Option<Arc<String>>,
}

impl LearnerServer {
    /// The actor token check of the calls that change the learner's state.
    pub(super) fn authorize<T>(&self, request: &Request<T>) -> Result<(), Status> {
        match &self.actor_token {
            Some(token) => selftransfer_service::check_bearer(request.metadata(), token, "actor"),
            None => Ok(()),
        }
    }

    pub(super) async fn ask<T>(
        &self,
        make: impl FnOnce(oneshot::Sender<T>) -> Command,
    ) -> Result<T, Status> {
        let (tx, rx) = oneshot::channel();
        self.commands
            .send(make(tx))
            .map_err(|_| Status::unavailable("the learner has stopped"))?;
        rx.await
            .map_err(|_| Status::internal("the learner failed (see its log)"))
    }
}

pub(super) type WeightsStream = Pin<Box<dyn Stream<Item = Result<pb::Weights, Status>> + Send>>;

#[tonic::async_trait]
impl pb::learner_service_server::LearnerService for LearnerServer {
    async fn register(
        &self,
        request: Request<pb::RegisterRequest>,
    ) -> Result<Response<pb::RegisterResponse>, Status> {
        self.authorize(&request)?;
        let r = request.into_inner();
        let name = if r.actor_name.is_empty() {
            "actor".to_owned()
        } else {
            r.actor_name
                .chars()
                .filter(|c| c.is_ascii_alphanumeric() || *c == '-')
                .take(40)
                .collect()
        };
        let envs = r.envs;
        if !(1..=MAX_ACTOR_ENVS).contains(&envs) {
            return Err(Status::invalid_argument(format!(
                "envs is {envs}: an actor registers with 1 to {MAX_ACTOR_ENVS} environments"
            )));
        }
        self.ask(|reply| Command::Register { name, envs, reply })
            .await
            .map(Response::new)
    }

    async fn send_transitions(
        &self,
        request: Request<pb::TransitionBatch>,
    ) -> Result<Response<pb::TransitionAck>, Status> {
        self.authorize(&request)?;
        let batch = request.into_inner();
        let _in_flight = InFlight::start(&self.heartbeats, &batch.run_id);
        self.ask(|reply| Command::Batch {
            batch: Box::new(batch),
            reply,
        })
        .await?
        .map(Response::new)
    }

    type StreamWeightsStream = WeightsStream;

    async fn stream_weights(
        &self,
        request: Request<pb::WeightsRequest>,
    ) -> Result<Response<WeightsStream>, Status> {
        self.authorize(&request)?;
        let mut weights = self.weights.clone();
        let (tx, rx) = tokio::sync::mpsc::channel(2);
        tokio::spawn(async move {
            loop {
                let (version, snapshot) = weights.borrow_and_update().clone();
                if version > 0
                    && tx
                        .send(Ok(pb::Weights { version, snapshot }))
                        .await
                        .is_err()
                {
                    break;
                }
                if weights.changed().await.is_err() {
                    break;
                }
            }
        });
        Ok(Response::new(Box::pin(
            tokio_stream::wrappers::ReceiverStream::new(rx),
        )))
    }

    async fn distill_batches(
        &self,
        request: Request<pb::DistillBatchesRequest>,
    ) -> Result<Response<pb::DistillBatchesResponse>, Status> {
        self.authorize(&request)?;
        let Some(distill) = &self.distill else {
            return Err(Status::failed_precondition(
                "this learner runs no --method dpd: it has no partner to serve",
            ));
        };
        let (reply, answer) = oneshot::channel();
        distill
            .send(DistillRequest {
                request: request.into_inner(),
                reply,
            })
            .map_err(|_| Status::unavailable("the learner has stopped"))?;
        answer
            .await
            .map_err(|_| Status::internal("the learner failed (see its log)"))?
            .map(Response::new)
    }

    async fn status(
        &self,
        _: Request<pb::StatusRequest>,
    ) -> Result<Response<pb::StatusResponse>, Status> {
        self.ask(|reply| Command::Status { reply })
            .await
            .map(Response::new)
    }
}
