//! `PolicyService.Act`: actions for triggered agents, answered inline on the stream.

use std::sync::Arc;
use std::sync::atomic::Ordering;

use etmapg_common::policy::{ActRequest, ActResponse};
use etmapg_proto::{self as proto, policy_service_server::PolicyService};
use tokio_stream::StreamExt;
use tonic::{Request, Response, Status, Streaming};

use crate::error::LearnerError;
use crate::hub::Hub;

use super::Stream_;

pub(super) struct Policy(pub(super) Arc<Hub>);

#[tonic::async_trait]
impl PolicyService for Policy {
    type ActStream = Stream_<proto::ActResponse>;

    async fn act(
        &self,
        request: Request<Streaming<proto::ActRequest>>,
    ) -> Result<Response<Self::ActStream>, Status> {
        // Answered inline as the response stream is polled: no task or channel in between.
        let hub = self.0.clone();
        let mut failed = false;
        let answers = request
            .into_inner()
            .map(move |request| request.and_then(|request| answer(&hub, request)))
            .take_while(move |answer| {
                let go = !failed;
                failed |= answer.is_err();
                go
            });
        Ok(Response::new(Box::pin(answers)))
    }
}

fn answer(hub: &Hub, request: proto::ActRequest) -> Result<proto::ActResponse, Status> {
    let session = request.session_id;
    act(hub, session, &request.into()).map(proto::ActResponse::from)
}

/// The policy server's answer to one Act request of `session`: what `PolicyService.Act` does
/// with each message, and what the embedded mode calls directly.
pub fn act(hub: &Hub, session: u64, request: &ActRequest) -> Result<ActResponse, Status> {
    let started = std::time::Instant::now();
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
