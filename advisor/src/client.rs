//! A typed client of the advisor service for rollout workers and external Rust controllers:
//! errors that say which side failed, a deadline on every attempt (a peer that hangs without
//! closing its connection is given up on), and retries with exponential backoff for the
//! transient failures (UNAVAILABLE, RESOURCE_EXHAUSTED, DEADLINE_EXCEEDED).

use std::time::Duration;

use selftransfer_proto::v1 as pb;
use selftransfer_proto::v1::advisor_service_client::AdvisorServiceClient;
use tonic::transport::{Channel, Endpoint};
use tonic::{Code, Request, Status};

#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error("bad advisor address {addr:?}: {source}")]
    Address {
        addr: String,
        source: tonic::transport::Error,
    },
    #[error("cannot connect to the advisor at {addr}: {source}")]
    Connect {
        addr: String,
        source: tonic::transport::Error,
    },
    /// The request was wrong (or not allowed); retrying it would not help.
    #[error("the advisor refused the request ({code:?}): {message}")]
    Rejected { code: Code, message: String },
    /// The advisor stayed unreachable or overloaded for every attempt.
    #[error("the advisor was unavailable for {attempts} attempts ({code:?}): {message}")]
    Unavailable {
        attempts: u32,
        code: Code,
        message: String,
    },
}

impl ClientError {
    /// The gRPC code behind the error, if the server answered.
    pub fn code(&self) -> Option<Code> {
        match self {
            Self::Rejected { code, .. } | Self::Unavailable { code, .. } => Some(*code),
            _ => None,
        }
    }
}

/// How often and how patiently to retry transient failures.
#[derive(Clone, Copy, Debug)]
pub struct RetryPolicy {
    /// Attempts in all (1: no retry).
    pub attempts: u32,
    pub first_backoff: Duration,
    pub max_backoff: Duration,
    /// Each attempt's deadline (sent as `grpc-timeout` and enforced here).
    pub deadline: Duration,
}

impl Default for RetryPolicy {
    fn default() -> Self {
        Self {
            attempts: 5,
            first_backoff: Duration::from_millis(10),
            max_backoff: Duration::from_secs(1),
            deadline: Duration::from_secs(10),
        }
    }
}

#[derive(Clone)]
pub struct AdvisorClient {
    inner: AdvisorServiceClient<Channel>,
    retry: RetryPolicy,
    admin_token: Option<String>,
}

/// [`selftransfer_service::endpoint`], with a bad address as a [`ClientError`].
pub fn endpoint(addr: &str) -> Result<Endpoint, ClientError> {
    selftransfer_service::endpoint(addr).map_err(|source| ClientError::Address {
        addr: addr.to_owned(),
        source,
    })
}

impl AdvisorClient {
    /// Connects now (fails fast if nobody listens at `addr`, e.g. `127.0.0.1:50051`).
    pub async fn connect(addr: &str) -> Result<Self, ClientError> {
        let channel = endpoint(addr)?
            .connect()
            .await
            .map_err(|source| ClientError::Connect {
                addr: addr.to_owned(),
                source,
            })?;
        Ok(Self::from_channel(channel))
    }

    /// Connects on first use and reconnects by itself after failures (for long-lived workers).
    pub fn connect_lazy(addr: &str) -> Result<Self, ClientError> {
        Ok(Self::from_channel(endpoint(addr)?.connect_lazy()))
    }

    pub fn from_channel(channel: Channel) -> Self {
        Self {
            inner: AdvisorServiceClient::new(channel)
                .max_decoding_message_size(selftransfer_service::MAX_MESSAGE_BYTES)
                .max_encoding_message_size(selftransfer_service::MAX_MESSAGE_BYTES),
            retry: RetryPolicy::default(),
            admin_token: None,
        }
    }

    pub fn with_retry(mut self, retry: RetryPolicy) -> Self {
        self.retry = retry;
        self
    }

    /// The token sent with admin calls (`LoadAdvisor`).
    pub fn with_admin_token(mut self, token: impl Into<String>) -> Self {
        self.admin_token = Some(token.into());
        self
    }

    /// The generated client, for calls this wrapper does not cover (e.g. the stream).
    pub fn raw(&self) -> AdvisorServiceClient<Channel> {
        self.inner.clone()
    }

    async fn with_retries<T, F, Fut>(&self, mut call: F) -> Result<T, ClientError>
    where
        F: FnMut(AdvisorServiceClient<Channel>) -> Fut,
        Fut: Future<Output = Result<tonic::Response<T>, Status>>,
    {
        let mut backoff = self.retry.first_backoff;
        let attempts = self.retry.attempts.max(1);
        for attempt in 1..=attempts {
            let answer = tokio::time::timeout(self.retry.deadline, call(self.inner.clone()))
                .await
                .unwrap_or_else(|_| {
                    Err(Status::deadline_exceeded(format!(
                        "no answer within {:?}",
                        self.retry.deadline
                    )))
                });
            match answer {
                Ok(response) => return Ok(response.into_inner()),
                Err(status) if is_transient(status.code()) => {
                    if attempt == attempts {
                        return Err(ClientError::Unavailable {
                            attempts,
                            code: status.code(),
                            message: status.message().to_owned(),
                        });
                    }
                    tracing::debug!(attempt, code = ?status.code(), "advisor call failed; retrying");
                    tokio::time::sleep(jittered(backoff)).await;
                    backoff = (backoff * 2).min(self.retry.max_backoff);
                }
                Err(status) => {
                    return Err(ClientError::Rejected {
                        code: status.code(),
                        message: status.message().to_owned(),
                    });
                }
            }
        }
        unreachable!("the loop returns on its last attempt")
    }

    pub async fn info(&self) -> Result<pb::InfoResponse, ClientError> {
        self.with_retries(|mut c| async move { c.info(pb::InfoRequest {}).await })
            .await
    }

    pub async fn intersect(
        &self,
        request: pb::IntersectRequest,
    ) -> Result<pb::IntersectResponse, ClientError> {
        self.with_retries(|mut c| {
            let request = request.clone();
            async move { c.intersect(request).await }
        })
        .await
    }

    pub async fn sample_actions(
        &self,
        request: pb::SampleActionsRequest,
    ) -> Result<pb::SampleActionsResponse, ClientError> {
        self.with_retries(|mut c| {
            let request = request.clone();
            async move { c.sample_actions(request).await }
        })
        .await
    }

    pub async fn act(&self, request: pb::ActRequest) -> Result<pb::ActResponse, ClientError> {
        self.with_retries(|mut c| {
            let request = request.clone();
            async move { c.act(request).await }
        })
        .await
    }

    /// Replaces the advisor (needs the admin token).
    pub async fn load_advisor(
        &self,
        request: pb::LoadAdvisorRequest,
    ) -> Result<pb::LoadAdvisorResponse, ClientError> {
        let token = self.admin_token.clone();
        self.with_retries(|mut c| {
            let mut request = Request::new(request.clone());
            if let Some(token) = &token
                && let Ok(value) = format!("Bearer {token}").parse()
            {
                request.metadata_mut().insert("authorization", value);
            }
            async move { c.load_advisor(request).await }
        })
        .await
    }
}

fn is_transient(code: Code) -> bool {
    matches!(
        code,
        Code::Unavailable | Code::ResourceExhausted | Code::DeadlineExceeded
    )
}

/// Backoff times a factor in [0.5, 1.5), so that many clients do not retry in lockstep.
fn jittered(backoff: Duration) -> Duration {
    backoff.mul_f64(0.5 + rand::random::<f64>())
}
