//! Calls to a learner service.

use anyhow::Result;
use selftransfer_proto::v1 as pb;
use selftransfer_proto::v1::learner_service_client::LearnerServiceClient;

/// The learner service's `Status` (`timeout_s` on the connection and on the call).
pub fn status(addr: &str, timeout_s: f64) -> Result<pb::StatusResponse> {
    selftransfer_service::channel::call(addr, timeout_s, "Status", |channel| async move {
        let reply = LearnerServiceClient::new(channel)
            .status(pb::StatusRequest {})
            .await?;
        Ok(reply.into_inner())
    })
}
