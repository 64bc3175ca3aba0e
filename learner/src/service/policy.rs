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
        .run_of(session)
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
/// embedded mode calls directly. The policy server's thread answers its batches with the same
/// [`answer_all`].
pub fn act(hub: &Hub, session: u64, request: &ActRequest) -> Result<ActResponse, Status> {
    let started = std::time::Instant::now();
    let active = session_run(hub, session, request)?;
    let answer = answer_all(&active, &[(session, request)])
        .pop()
        .expect("one answer per request");
    if answer.is_ok() {
        crate::telemetry::record_act_latency(started.elapsed());
    }
    answer
}

/// The answers to `requests` (each with its session) of run `active`, with its policy server
/// held: a request whose session closed meanwhile, or that is malformed, is refused on its own;
/// the others share one forward pass. Once the run has ended nothing more is sampled.
pub(crate) fn answer_all(
    active: &ActiveRun,
    requests: &[(u64, &ActRequest)],
) -> Vec<Result<ActResponse, Status>> {
    let mut policy = active.policy.lock().unwrap_or_else(|p| p.into_inner());
    let ended = active.ended.load(Ordering::SeqCst);
    let mut answers: Vec<Option<Result<ActResponse, Status>>> = Vec::with_capacity(requests.len());
    let mut sampled = Vec::with_capacity(requests.len());
    for &(session, request) in requests {
        // A closed session gets no board made again.
        let refusal = if ended || active.touch(session).is_none() {
            Some(LearnerError::NoSession(session))
        } else {
            policy.check(request).err().map(LearnerError::Invalid)
        };
        if refusal.is_none() {
            sampled.push((session, request));
        }
        answers.push(refusal.map(|err| Err(err.into())));
    }
    // The requests are well-formed: a failure from here on is the learner's own.
    let responses: Vec<Result<ActResponse, Status>> = if sampled.is_empty() {
        Vec::new()
    } else {
        match policy.act_many(&sampled) {
            Ok(responses) => responses.into_iter().map(Ok).collect(),
            Err(err) => {
                tracing::error!("Act failed: {err:#}");
                let status = LearnerError::Internal(format!("sampling actions: {err:#}"));
                sampled.iter().map(|_| Err(status.clone().into())).collect()
            }
        }
    };
    let mut responses = responses.into_iter();
    drop(policy);
    let mut served = 0;
    let answers: Vec<_> = answers
        .into_iter()
        .map(|answer| {
            answer.unwrap_or_else(|| {
                let response = responses.next().expect("one response per sampled request");
                if let Ok(response) = &response {
                    // One log-probability per decision, of a discrete or a continuous action.
                    served += response.logps.len() as u64;
                }
                response
            })
        })
        .collect();
    active.counters_lock().decisions_served += served;
    answers
}
