//! The learner's background tasks that talk to other services: the advisor pusher and, for
//! method dpd, the partner fetcher.

use std::time::Duration;

use selftransfer_advisor::AdvisorClient;
use selftransfer_proto::v1 as pb;
use tokio::sync::watch;

/// Method dpd: keeps a few of the partner's batches ready, reconnecting with backoff.
pub(super) async fn partner_fetcher(
    addr: String,
    token: Option<selftransfer_service::Bearer>,
    request: pb::DistillBatchesRequest,
    ready: tokio::sync::mpsc::Sender<pb::DistillBatchesResponse>,
) {
    let channel = match selftransfer_service::endpoint(&addr) {
        Ok(e) => e.connect_lazy(),
        Err(e) => {
            tracing::error!(%addr, "bad --dpd-partner address: {e}");
            return;
        }
    };
    let mut client = pb::learner_service_client::LearnerServiceClient::new(channel)
        .max_decoding_message_size(selftransfer_service::MAX_MESSAGE_BYTES);
    let (mut backoff, mut failures) = (Duration::from_millis(100), 0u64);
    loop {
        let call = selftransfer_service::authed(request, token.as_ref());
        match client.distill_batches(call).await {
            Ok(response) => {
                if failures > 0 {
                    tracing::info!(%addr, "partner learner answering again");
                }
                (backoff, failures) = (Duration::from_millis(100), 0);
                if ready.send(response.into_inner()).await.is_err() {
                    return;
                }
            }
            Err(status) => {
                // (quiet for the first second or so: the partner may still be starting)
                if failures >= 4 && failures.is_power_of_two() {
                    tracing::warn!(%addr, failures, "partner learner: {}", status.message());
                }
                failures += 1;
                tokio::time::sleep(backoff).await;
                backoff = (backoff * 2).min(Duration::from_secs(5));
            }
        }
    }
}

/// Keeps the advisor service on the newest frozen advisor: loads it after each switch, and
/// again whenever the service reports an older version (e.g. after it restarted).
pub(super) async fn advisor_pusher(
    addr: String,
    token: Option<String>,
    mut pending: watch::Receiver<Option<(u64, Vec<u8>)>>,
) {
    let Ok(client) = AdvisorClient::connect_lazy(&addr) else {
        tracing::error!(%addr, "bad advisor address");
        return;
    };
    let client = match token {
        Some(t) => client.with_admin_token(t),
        None => client,
    };
    loop {
        let current = pending.borrow_and_update().clone();
        if let Some((version, bytes)) = current {
            match client.info().await {
                Ok(info) if info.advisor_version >= version => {}
                Ok(_) | Err(_) => {
                    let request = pb::LoadAdvisorRequest {
                        advisor: Some(pb::load_advisor_request::Advisor::Snapshot(bytes)),
                        version,
                    };
                    match client.load_advisor(request).await {
                        Ok(r) => tracing::info!(
                            version = r.advisor_version,
                            "advisor service loaded the frozen advisor"
                        ),
                        Err(e) => tracing::warn!("pushing advisor version {version} failed: {e}"),
                    }
                }
            }
        }
        tokio::select! {
            changed = pending.changed() => if changed.is_err() { return },
            _ = tokio::time::sleep(Duration::from_secs(1)) => {}
        }
    }
}
