//! `ActorService`: register actors, stream them weights, take their trajectory uploads.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use etmapg_proto::wire::{RolloutAssembler, values_in};
use etmapg_proto::{self as proto, actor_service_server::ActorService};
use tokio::sync::mpsc;
use tokio_stream::StreamExt;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};

use crate::error::LearnerError;
use crate::hub::Hub;

use super::{MAX_MESSAGE_BYTES, MAX_ROLLOUT_VALUES, Stream_};

pub(super) struct Actors(pub(super) Arc<Hub>);

#[tonic::async_trait]
impl ActorService for Actors {
    async fn register(
        &self,
        request: Request<proto::RegisterRequest>,
    ) -> Result<Response<proto::Assignment>, Status> {
        let request = request.into_inner();
        let assignment = self.0.register(&request.name, request.num_envs)?;
        Ok(Response::new(assignment.unwrap_or(proto::Assignment {
            idle: true,
            retry_after_ms: 500,
            ..proto::Assignment::default()
        })))
    }

    type WatchWeightsStream = Stream_<proto::Weights>;

    async fn watch_weights(
        &self,
        request: Request<proto::WatchWeightsRequest>,
    ) -> Result<Response<Self::WatchWeightsStream>, Status> {
        let session = request.into_inner().session_id;
        let active = self
            .0
            .run_of(session)
            .filter(|a| a.touch(session).is_some())
            .ok_or(LearnerError::NoSession(session))?;
        let mut weights = active.weights.subscribe();
        let (tx, rx) = mpsc::channel(2);
        tokio::spawn(async move {
            loop {
                let current = weights.borrow_and_update().clone();
                let Some(current) = current else { return };
                if tx.send(Ok((*current).clone())).await.is_err() {
                    return;
                }
                // While the actor waits for the next version, its open stream keeps the session
                // alive (a dead peer is found by HTTP/2 keepalive, which closes the stream).
                loop {
                    match tokio::time::timeout(Duration::from_secs(2), weights.changed()).await {
                        Ok(Ok(())) => break,
                        Ok(Err(_)) => return,
                        Err(_) if tx.is_closed() || active.touch(session).is_none() => return,
                        Err(_) => {}
                    }
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    async fn upload_trajectories(
        &self,
        request: Request<Streaming<proto::RolloutPart>>,
    ) -> Result<Response<proto::UploadAck>, Status> {
        let mut parts = request.into_inner();
        let mut assembler = RolloutAssembler::default();
        let mut active: Option<Arc<crate::active_run::ActiveRun>> = None;
        let mut shape = None;
        loop {
            let part = match parts.next().await {
                Some(Ok(part)) => part,
                Some(Err(status)) => {
                    // Counted against the run in progress even when the first part is what
                    // failed, if only one is open: such an upload can only have been meant for
                    // it.
                    let run = active.clone().or_else(|| self.0.sole_run());
                    // The transport refuses a part over the size limit as OUT_OF_RANGE; the
                    // contract's name for a request too large is RESOURCE_EXHAUSTED.
                    if status.code() == tonic::Code::OutOfRange {
                        if let Some(run) = &run {
                            count(run, |c| c.rollouts_rejected += 1);
                        }
                        return Err(LearnerError::Exhausted(format!(
                            "a rollout part over the {MAX_MESSAGE_BYTES}-byte limit: {}",
                            status.message()
                        ))
                        .into());
                    }
                    if let Some(run) = &run {
                        count(run, |c| c.uploads_incomplete += 1);
                    }
                    return Err(status);
                }
                None => break,
            };
            if active.is_none() {
                let session = part.session_id;
                let Some(run) = self.0.run_of(session).or_else(|| self.0.sole_run()) else {
                    return Err(LearnerError::NoSession(session).into());
                };
                let Some(num_envs) = run.touch(session) else {
                    count(&run, |c| c.rollouts_rejected += 1);
                    return Err(LearnerError::NoSession(session).into());
                };
                let expected = run.rollout_shape(num_envs);
                // A run's own shape is small enough to count (its config is sized).
                let values = expected.values().unwrap_or(usize::MAX);
                let claimed = values_in(&part).unwrap_or(usize::MAX);
                if claimed > MAX_ROLLOUT_VALUES {
                    count(&run, |c| c.rollouts_rejected += 1);
                    return Err(LearnerError::Exhausted(format!(
                        "a rollout of {} x {} x {} x {} values is larger than the {MAX_ROLLOUT_VALUES} accepted",
                        part.total_steps, part.num_envs, part.n_agents, part.obs_dim.max(1)
                    )).into());
                }
                if claimed != values {
                    count(&run, |c| c.rollouts_rejected += 1);
                    return Err(LearnerError::invalid("shape", format!(
                        "expected {} steps x {} instances x {} agents x {} obs, got {} x {} x {} x {}",
                        expected.steps,
                        expected.num_envs,
                        expected.n_agents,
                        expected.obs_dim,
                        part.total_steps,
                        part.num_envs,
                        part.n_agents,
                        part.obs_dim
                    )).into());
                }
                shape = Some(expected);
                active = Some(run);
            }
            let run = active.as_ref().expect("set above");
            // The assembler refuses a part of another session or rollout, too.
            if let Err(why) = assembler.push(part) {
                count(run, |c| c.rollouts_rejected += 1);
                return Err(LearnerError::from(why).into());
            }
        }
        let Some(run) = active else {
            return Err(LearnerError::invalid("", "an upload with no parts").into());
        };
        let session = assembler.session_id();
        let seq = assembler.rollout_seq();
        let Some(rollout) = assembler.finish() else {
            count(&run, |c| c.uploads_incomplete += 1);
            return Err(LearnerError::invalid(
                "",
                "the upload ended before the rollout's last part",
            )
            .into());
        };
        if let Err(why) = rollout.validate(&shape.expect("set with the run")) {
            count(&run, |c| c.rollouts_rejected += 1);
            tracing::warn!(session_id = session, "rejected a rollout: {why}");
            return Err(LearnerError::from(why).into());
        }
        if run.ended.load(Ordering::SeqCst) || run.touch(session).is_none() {
            return Err(LearnerError::NoSession(session).into());
        }
        let newest = rollout.policy_version.iter().copied().max().unwrap_or(0);
        if let Err(why) = run.take_seq(session, seq, newest) {
            count(&run, |c| c.rollouts_rejected += 1);
            tracing::warn!(session_id = session, "rejected a rollout: {why}");
            return Err(LearnerError::from(why).into());
        }
        let env_steps = rollout.env_steps() as u64;
        let ack = run.submit(rollout);
        let taken = !ack.stale && !ack.run_over;
        Ok(Response::new(proto::UploadAck {
            accepted_env_steps: if taken { env_steps } else { 0 },
            next_policy_version: ack.next_policy_version,
            session_ended: ack.run_over,
            stale: ack.stale,
        }))
    }
}

fn count(run: &crate::active_run::ActiveRun, f: impl FnOnce(&mut proto::Accounting)) {
    f(&mut run.counters_lock());
}
