//! The learner's gRPC services over the hub: experiments for clients; assignments, weights and
//! trajectory uploads for actors; the policy server's Act stream; health and reflection. Every
//! service sits behind the token check.

use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use etmapg_common::policy::{ActRequest, ActResponse};
use etmapg_proto::transport::Auth;
use etmapg_proto::wire::{RolloutAssembler, values_in};
use etmapg_proto::{
    self as proto, actor_service_server::ActorService,
    experiment_service_server::ExperimentService, policy_service_server::PolicyService,
};
use tokio::sync::{broadcast, mpsc};
use tokio_stream::wrappers::ReceiverStream;
use tokio_stream::{Stream, StreamExt};
use tonic::service::interceptor::InterceptedService;
use tonic::transport::server::Router;
use tonic::{Request, Response, Status, Streaming};

use crate::error::LearnerError;
use crate::hub::{Hub, Watch};
use crate::metrics::{MetricsRow, parse_metrics};

/// The largest message the learner decodes (one rollout part, or one Act request).
pub const MAX_MESSAGE_BYTES: usize = 16 << 20;
/// The most float values one uploaded rollout may hold (about 256 MiB of observations).
pub const MAX_ROLLOUT_VALUES: usize = 64 << 20;

type Stream_<T> = Pin<Box<dyn Stream<Item = Result<T, Status>> + Send + 'static>>;

/// All of the learner's services on one router, behind `auth`; with `open_health`, the health
/// service answers without the token (for an orchestrator's probes). The reporter sets what
/// health says.
pub fn router(
    hub: Arc<Hub>,
    auth: Auth,
    open_health: bool,
) -> anyhow::Result<(Router, tonic_health::server::HealthReporter)> {
    let (reporter, health) = tonic_health::server::health_reporter();
    let reflection = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(proto::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()?;
    let experiments =
        proto::experiment_service_server::ExperimentServiceServer::new(Experiments(hub.clone()))
            .max_decoding_message_size(MAX_MESSAGE_BYTES);
    let actors = proto::actor_service_server::ActorServiceServer::new(Actors(hub.clone()))
        .max_decoding_message_size(MAX_MESSAGE_BYTES);
    let policy = proto::policy_service_server::PolicyServiceServer::new(Policy(hub))
        .max_decoding_message_size(MAX_MESSAGE_BYTES);
    let health = InterceptedService::new(
        health,
        if open_health {
            Auth::default()
        } else {
            auth.clone()
        },
    );
    let router = tonic::transport::Server::builder()
        .http2_keepalive_interval(Some(Duration::from_secs(10)))
        .http2_keepalive_timeout(Some(Duration::from_secs(20)))
        .add_service(health)
        .add_service(InterceptedService::new(reflection, auth.clone()))
        .add_service(InterceptedService::new(experiments, auth.clone()))
        .add_service(InterceptedService::new(actors, auth.clone()))
        .add_service(InterceptedService::new(policy, auth));
    Ok((router, reporter))
}

struct Experiments(Arc<Hub>);

#[tonic::async_trait]
impl ExperimentService for Experiments {
    async fn submit(
        &self,
        request: Request<proto::SubmitRequest>,
    ) -> Result<Response<proto::SubmitResponse>, Status> {
        let request = request.into_inner();
        let id = self.0.submit(&request.config_toml, &request.seeds, None)?;
        tracing::info!(experiment = %id, "submitted");
        Ok(Response::new(proto::SubmitResponse { id }))
    }

    async fn get(
        &self,
        request: Request<proto::ExperimentRef>,
    ) -> Result<Response<proto::Experiment>, Status> {
        let id = request.into_inner().id;
        let experiment = self.0.get(&id).ok_or(LearnerError::NoExperiment(id))?;
        Ok(Response::new(experiment))
    }

    async fn list(
        &self,
        request: Request<proto::ListRequest>,
    ) -> Result<Response<proto::ListResponse>, Status> {
        let request = request.into_inner();
        let size = match request.page_size {
            0 => 100,
            n @ 1..=1000 => n as usize,
            n => {
                return Err(
                    LearnerError::invalid("page_size", format!("at most 1000, got {n}")).into(),
                );
            }
        };
        // A page token is the id of the last experiment of the page before.
        let after = request.page_token;
        if !after.is_empty() && self.0.get(&after).is_none() {
            return Err(LearnerError::invalid(
                "page_token",
                format!("{after:?} is not a token of this learner"),
            )
            .into());
        }
        let (experiments, next) = self.0.list(&after, size);
        Ok(Response::new(proto::ListResponse {
            experiments,
            next_page_token: next.unwrap_or_default(),
        }))
    }

    async fn cancel(
        &self,
        request: Request<proto::ExperimentRef>,
    ) -> Result<Response<proto::Experiment>, Status> {
        let id = request.into_inner().id;
        Ok(Response::new(self.0.cancel(&id)?))
    }

    type WatchMetricsStream = Stream_<proto::WatchEvent>;

    async fn watch_metrics(
        &self,
        request: Request<proto::ExperimentRef>,
    ) -> Result<Response<Self::WatchMetricsStream>, Status> {
        let id = request.into_inner().id;
        let Watch {
            now,
            run,
            metrics,
            mut events,
        } = self.0.watch(&id).ok_or(LearnerError::NoExperiment(id))?;
        let (tx, rx) = mpsc::channel(64);
        tokio::spawn(async move {
            let ended = |e: &proto::Experiment| {
                matches!(
                    e.state(),
                    proto::ExperimentState::Done
                        | proto::ExperimentState::Failed
                        | proto::ExperimentState::Cancelled
                )
            };
            let over = ended(&now);
            let first = proto::WatchEvent {
                event: Some(proto::watch_event::Event::Experiment(now)),
            };
            if tx.send(Ok(first)).await.is_err() {
                return;
            }
            // The rows so far, from the run's metrics.csv (none before its first update).
            let logged = match metrics {
                Some(path) => tokio::task::spawn_blocking(move || logged_rows(&path))
                    .await
                    .unwrap_or_default(),
                None => Vec::new(),
            };
            let replayed = logged.last().map(|row| (run, row.update));
            for row in &logged {
                let event = proto::WatchEvent {
                    event: Some(proto::watch_event::Event::Metrics(row.to_wire(run))),
                };
                if tx.send(Ok(event)).await.is_err() {
                    return;
                }
            }
            if over {
                return;
            }
            loop {
                match events.recv().await {
                    Ok(event) => {
                        let last = matches!(
                            &event.event,
                            Some(proto::watch_event::Event::Experiment(e)) if ended(e)
                        );
                        // A row logged while the file was read came both ways: sent once.
                        if let Some(proto::watch_event::Event::Metrics(row)) = &event.event
                            && replayed.is_some_and(|seen| (row.run, row.update) <= seen)
                        {
                            continue;
                        }
                        if tx.send(Ok(event)).await.is_err() || last {
                            return;
                        }
                    }
                    // A slow watcher misses rows, never the end.
                    Err(broadcast::error::RecvError::Lagged(_)) => continue,
                    Err(broadcast::error::RecvError::Closed) => return,
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }
}

/// The whole rows of a run's metrics.csv: none before the file exists, and a last line still
/// being written is left to the live stream.
fn logged_rows(path: &std::path::Path) -> Vec<MetricsRow> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Vec::new();
    };
    let whole = &text[..text.rfind('\n').map_or(0, |end| end + 1)];
    parse_metrics(whole).unwrap_or_else(|err| {
        tracing::warn!("replaying {}: {err:#}", path.display());
        Vec::new()
    })
}

struct Actors(Arc<Hub>);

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
            .active()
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
                    // failed: such an upload can only have been meant for it.
                    let run = active.clone().or_else(|| self.0.active());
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
                let run = self.0.active().filter(|a| !a.ended.load(Ordering::SeqCst));
                let Some(run) = run else {
                    return Err(LearnerError::NoSession(session).into());
                };
                let Some(num_envs) = run.touch(session) else {
                    count(&run, |c| c.rollouts_rejected += 1);
                    return Err(LearnerError::NoSession(session).into());
                };
                let expected = run.rollout_shape(num_envs);
                let values = expected.steps
                    * expected.num_envs
                    * expected.n_agents
                    * expected.obs_dim.max(1);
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

struct Policy(Arc<Hub>);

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
