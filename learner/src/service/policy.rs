//! `PolicyService.Act`: actions for triggered agents. A stream's requests go, one at a time, to
//! the policy server's thread (`crate::inference`), which batches the requests of all streams.

use std::sync::Arc;
use std::sync::atomic::Ordering;

use etmapg_common::policy::{ActRequest, ActResponse};
use etmapg_proto::{self as proto, policy_service_server::PolicyService};
use tokio_stream::StreamExt;
use tonic::{Request, Response, Status, Streaming};

use crate::active_run::ActiveRun;
use crate::error::LearnerError;
use crate::hub::Hub;
use crate::inference::Inference;

use super::Stream_;

pub(super) struct Policy(pub(super) Arc<Hub>, pub(super) Inference);

#[tonic::async_trait]
impl PolicyService for Policy {
    type ActStream = Stream_<proto::ActResponse>;

    async fn act(
        &self,
        request: Request<Streaming<proto::ActRequest>>,
    ) -> Result<Response<Self::ActStream>, Status> {
        let (hub, inference) = (self.0.clone(), self.1.clone());
        let mut failed = false;
        let answers = request
            .into_inner()
            .then(move |request| {
                let (hub, inference) = (hub.clone(), inference.clone());
                async move {
                    let request = request?;
                    let session = request.session_id;
                    inference
                        .act(&hub, session, request.into())
                        .await
                        .map(proto::ActResponse::from)
                }
            })
            .take_while(move |answer| {
                let go = !failed;
                failed |= answer.is_err();
                go
            });
        Ok(Response::new(Box::pin(answers)))
    }
}

/// The run whose session `session` is, if the session is open there and `request`'s instances
/// are within its size: what is checked before a request is queued.
pub(crate) fn session_run(
    hub: &Hub,
    session: u64,
    request: &ActRequest,
) -> Result<Arc<ActiveRun>, Status> {
    let active = hub
        .active()
        .filter(|a| !a.ended.load(Ordering::SeqCst))
        .ok_or(LearnerError::NoSession(session))?;
    let num_envs = active
        .touch(session)
        .ok_or(LearnerError::NoSession(session))?;
    if let Some(&env) = request.envs.iter().find(|&&e| e as usize >= num_envs) {
        return Err(LearnerError::invalid(
            "envs",
            format!("instance {env} out of range 0..{num_envs}"),
        )
        .into());
    }
    Ok(active)
}

/// The policy server's answer to one Act request of `session`, on the caller's thread: what the
/// embedded mode calls directly. The policy server's thread makes the same checks and draws the
/// same answer for a batch of one request.
pub fn act(hub: &Hub, session: u64, request: &ActRequest) -> Result<ActResponse, Status> {
    let started = std::time::Instant::now();
    let active = session_run(hub, session, request)?;
    let mut policy = active.policy.lock().unwrap_or_else(|p| p.into_inner());
    // Checked again under the lock: once the run has ended, nothing more is sampled.
    if active.ended.load(Ordering::SeqCst) {
        return Err(LearnerError::NoSession(session).into());
    }
    policy.check(request).map_err(LearnerError::Invalid)?;
    // The request is well-formed: a failure from here on is the learner's own.
    let response = policy.act_checked(session, request).map_err(|err| {
        tracing::error!(session_id = session, "Act failed: {err:#}");
        LearnerError::Internal(format!("sampling actions: {err:#}"))
    })?;
    drop(policy);
    active.counters_lock().decisions_served += response.actions.len() as u64;
    crate::telemetry::record_act_latency(started.elapsed());
    Ok(response)
}
