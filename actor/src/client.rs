//! The networked actor: registers with the learner, pulls trigger-path weights by version, steps
//! its environments with a [`RolloutWorker`], sends one `PolicyService.Act` request per step
//! that has triggered agents, and uploads each finished rollout. Every RPC has a deadline; when
//! the learner goes away the actor backs off and registers again, as a new session (a rollout in
//! progress is abandoned, never merged into the next session's).

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use anyhow::Context;
use etmapg_common::config::ExperimentConfig;
use etmapg_common::worker::{RolloutWorker, WorkerStore};
use etmapg_proto::transport::ClientAuth;
use etmapg_proto::wire::{rollout_parts, weights_from_wire};
use etmapg_proto::{
    self as proto, actor_service_client::ActorServiceClient,
    policy_service_client::PolicyServiceClient,
};
use tokio::runtime::Runtime;
use tokio::sync::watch;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;

use crate::control::{ActorControl, unless_halted};
use crate::error::ActorError;
use crate::policy::{InProcessPolicy, LocalAct, RemotePolicy, SessionPolicy, open_act_stream};
use crate::weights::{KEPT_VERSIONS, WeightsState, wait_for_version};

pub(crate) type Authed = InterceptedService<Channel, ClientAuth>;

/// How an actor behaves.
#[derive(Debug, Clone)]
pub struct ActorOptions {
    /// A name for the learner's logs.
    pub name: String,
    /// Environment instances to step (0: the experiment's `train.num_envs`).
    pub num_envs: u32,
    /// Deadline of every unary RPC and of each Act answer.
    pub rpc_timeout: Duration,
    /// Longest wait for the next policy version before the actor gives the session up.
    pub weights_timeout: Duration,
    /// First and largest pause between attempts to reach the learner.
    pub backoff_min: Duration,
    pub backoff_max: Duration,
    /// Largest rollout part, in bytes.
    pub max_part_bytes: usize,
    /// Act in-process instead of over the channel's Act stream.
    pub local_act: Option<LocalAct>,
    /// Keep the worker's state here after every rollout, and start a session's worker from the
    /// state it holds (the embedded mode's checkpoints).
    pub worker_store: Option<LocalStore>,
}

/// A [`WorkerStore`] in the actor's own process.
#[derive(Clone)]
pub struct LocalStore(pub Arc<dyn WorkerStore>);

impl std::fmt::Debug for LocalStore {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("LocalStore")
    }
}

impl Default for ActorOptions {
    fn default() -> Self {
        Self {
            name: "actor".into(),
            num_envs: 0,
            rpc_timeout: Duration::from_secs(10),
            weights_timeout: Duration::from_secs(300),
            backoff_min: Duration::from_millis(100),
            backoff_max: Duration::from_secs(5),
            max_part_bytes: 4 << 20,
            local_act: None,
            worker_store: None,
        }
    }
}

/// What an actor did, for logs and tests.
#[derive(Debug, Default)]
pub struct ActorStats {
    pub sessions: AtomicU64,
    /// Rollouts the learner accepted, and the Act requests made for them.
    pub rollouts_uploaded: AtomicU64,
    pub act_requests: AtomicU64,
    pub reconnects: AtomicU64,
}

type MakeChannel = Box<dyn FnOnce() -> anyhow::Result<Channel> + Send>;

/// A rollout actor. It runs on a thread of its own with a single-threaded runtime that also
/// drives its gRPC connection, so an Act round trip wakes no other thread of the actor.
pub struct Actor {
    make_channel: MakeChannel,
    auth: ClientAuth,
    options: ActorOptions,
    control: ActorControl,
    stats: Arc<ActorStats>,
}

enum SessionEnd {
    /// The run ended or the session closed: register again.
    Closed,
    Halted,
}

impl Actor {
    /// An actor whose channel `make_channel` opens (on the actor's own runtime).
    pub fn new(
        make_channel: impl FnOnce() -> anyhow::Result<Channel> + Send + 'static,
        auth: ClientAuth,
        options: ActorOptions,
    ) -> Self {
        Self {
            make_channel: Box::new(make_channel),
            auth,
            options,
            control: ActorControl::default(),
            stats: Arc::default(),
        }
    }

    /// Runs the actor on a new thread.
    pub fn spawn(self) -> std::thread::JoinHandle<Result<(), ActorError>> {
        std::thread::Builder::new()
            .name(format!("actor {}", self.options.name))
            .spawn(move || self.run())
            .expect("spawning the actor thread")
    }

    pub fn control(&self) -> ActorControl {
        self.control.clone()
    }

    pub fn stats(&self) -> Arc<ActorStats> {
        self.stats.clone()
    }

    /// Serves experiments until stopped, on the calling thread (which must not be driving an
    /// async runtime).
    pub fn run(self) -> Result<(), ActorError> {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .context("starting the actor's runtime")
            .map_err(ActorError::Start)?;
        let Actor {
            make_channel,
            auth,
            options,
            control,
            stats,
        } = self;
        // Entered for the actor's lifetime: deadlines (timers) are made outside `block_on`.
        let _entered = runtime.enter();
        let channel = make_channel().map_err(ActorError::Start)?;
        let mut actor = Connected {
            runtime: &runtime,
            actors: ActorServiceClient::with_interceptor(channel.clone(), auth.clone())
                .max_decoding_message_size(64 << 20)
                .max_encoding_message_size(64 << 20),
            policy: PolicyServiceClient::with_interceptor(channel, auth)
                .max_decoding_message_size(16 << 20)
                .max_encoding_message_size(16 << 20),
            options,
            control,
            stats,
        };
        actor.serve()
    }
}

/// An actor with its runtime and clients.
struct Connected<'a> {
    runtime: &'a Runtime,
    actors: ActorServiceClient<Authed>,
    policy: PolicyServiceClient<Authed>,
    options: ActorOptions,
    control: ActorControl,
    stats: Arc<ActorStats>,
}

impl Connected<'_> {
    fn serve(&mut self) -> Result<(), ActorError> {
        let mut backoff = self.options.backoff_min;
        while !self.control.halted() {
            let request = proto::RegisterRequest {
                name: self.options.name.clone(),
                num_envs: self.options.num_envs,
            };
            let register =
                tokio::time::timeout(self.options.rpc_timeout, self.actors.register(request));
            let Some(registered) = unless_halted(self.runtime, &self.control, register) else {
                break;
            };
            let assignment = match registered {
                Ok(Ok(response)) => response.into_inner(),
                Ok(Err(status)) if status.code() == tonic::Code::InvalidArgument => {
                    return Err(ActorError::refused("this actor", &status));
                }
                Ok(Err(status))
                    if matches!(
                        status.code(),
                        tonic::Code::Unauthenticated | tonic::Code::PermissionDenied
                    ) =>
                {
                    return Err(ActorError::refused("the token", &status));
                }
                failed => {
                    let why = match failed {
                        Ok(Err(status)) => status.message().to_string(),
                        _ => "no answer within the deadline".into(),
                    };
                    tracing::warn!("cannot register ({why}); retrying in {backoff:?}");
                    self.stats.reconnects.fetch_add(1, Ordering::Relaxed);
                    self.pause(backoff);
                    backoff = (backoff * 2).min(self.options.backoff_max);
                    continue;
                }
            };
            backoff = self.options.backoff_min;
            if assignment.idle {
                self.pause(Duration::from_millis(u64::from(
                    assignment.retry_after_ms.max(50),
                )));
                continue;
            }
            self.stats.sessions.fetch_add(1, Ordering::Relaxed);
            let session = assignment.session_id;
            tracing::info!(
                session,
                experiment = %assignment.experiment_id,
                run = assignment.run,
                "serving"
            );
            match self.session(assignment) {
                Ok(SessionEnd::Closed) => tracing::info!(session, "session closed"),
                Ok(SessionEnd::Halted) => break,
                Err(ActorError::Lost(err)) => {
                    tracing::warn!(session, "session lost: {err:#}; registering again");
                    self.stats.reconnects.fetch_add(1, Ordering::Relaxed);
                    self.pause(backoff);
                    backoff = (backoff * 2).min(self.options.backoff_max);
                }
                Err(err) => return Err(err),
            }
        }
        Ok(())
    }

    /// Sleeps for `duration`, waking early when halted.
    fn pause(&self, duration: Duration) {
        unless_halted(self.runtime, &self.control, tokio::time::sleep(duration));
    }

    fn session(&mut self, assignment: proto::Assignment) -> Result<SessionEnd, ActorError> {
        let config = ExperimentConfig::load(&assignment.config_toml, &[])
            .map_err(|e| ActorError::Incompatible(anyhow::anyhow!("the assigned config: {e}")))?;
        let session = assignment.session_id;
        let runtime = self.runtime;
        let options = self.options.clone();
        let timeout = options.rpc_timeout;

        let watch = self.actors.watch_weights(proto::WatchWeightsRequest {
            session_id: session,
        });
        let Some(opened) =
            unless_halted(runtime, &self.control, tokio::time::timeout(timeout, watch))
        else {
            return Ok(SessionEnd::Halted);
        };
        let mut stream = opened
            .context("watching weights: no answer within the deadline")
            .map_err(ActorError::Lost)?
            .map_err(ActorError::lost)?
            .into_inner();
        let (weights_tx, mut weights_rx) = watch::channel(WeightsState::Waiting);
        let weights_task = runtime.spawn(async move {
            let mut kept = VecDeque::with_capacity(KEPT_VERSIONS);
            loop {
                let state = match stream.message().await {
                    Ok(Some(weights)) => match weights_from_wire(&weights) {
                        Ok((version, weights)) => {
                            if kept.len() == KEPT_VERSIONS {
                                kept.pop_front();
                            }
                            kept.push_back((version, Arc::new(weights)));
                            WeightsState::Ready(kept.clone())
                        }
                        Err(why) => WeightsState::Malformed(why.to_string()),
                    },
                    Ok(None) => WeightsState::Ended,
                    Err(status) if status.code() == tonic::Code::FailedPrecondition => {
                        WeightsState::Ended
                    }
                    Err(status) => WeightsState::Failed(status.message().to_string()),
                };
                let last = !matches!(state, WeightsState::Ready(..));
                if weights_tx.send(state).is_err() || last {
                    return;
                }
            }
        });
        let end = self.collect_and_upload(&config, &assignment, &mut weights_rx, &options);
        weights_task.abort();
        end
    }

    fn collect_and_upload(
        &mut self,
        config: &ExperimentConfig,
        assignment: &proto::Assignment,
        weights_rx: &mut watch::Receiver<WeightsState>,
        options: &ActorOptions,
    ) -> Result<SessionEnd, ActorError> {
        let runtime = self.runtime;
        let session = assignment.session_id;
        let mut remote;
        let mut local;
        let policy: &mut dyn SessionPolicy = match &options.local_act {
            Some(act) => {
                local = InProcessPolicy {
                    act: act.clone(),
                    session,
                    closed: false,
                    control: self.control.clone(),
                };
                &mut local
            }
            None => {
                let mut client = self.policy.clone();
                let open = tokio::time::timeout(options.rpc_timeout, open_act_stream(&mut client));
                let Some(opened) = unless_halted(runtime, &self.control, open) else {
                    return Ok(SessionEnd::Halted);
                };
                let (requests, responses) = opened
                    .context("opening the Act stream: no answer within the deadline")
                    .map_err(ActorError::Lost)?
                    .map_err(ActorError::lost)?;
                remote = RemotePolicy {
                    runtime,
                    client,
                    session,
                    requests,
                    responses,
                    timeout: options.rpc_timeout,
                    closed: false,
                    control: self.control.clone(),
                };
                &mut remote
            }
        };
        let mut worker =
            RolloutWorker::training(config, assignment.num_envs as usize, assignment.seed)
                .map_err(ActorError::Incompatible)?;
        let store = options.worker_store.as_ref().map(|store| &store.0);
        if let Some(state) = store.and_then(|store| store.restore(session)) {
            worker
                .restore(&state)
                .context("restoring the checkpoint's actor state")
                .map_err(ActorError::Incompatible)?;
        }
        let mut installed = None;
        let mut required = 0;
        let ahead = config.train.collect_ahead;
        let rollout_len = assignment.rollout_len as usize;
        let spec = worker.env_spec().clone();
        let step_bytes = assignment.num_envs as usize * spec.n_agents * (3 * spec.obs_dim + 8) * 4;
        let part_steps = (options.max_part_bytes / step_bytes.max(1)).max(1);
        let control = self.control.clone();
        for seq in 0.. {
            if control.halted() {
                return Ok(SessionEnd::Halted);
            }
            // Never back to a version older than the one installed (an actor whose rollout
            // did not fill its batch is asked for one it may have moved past).
            let wanted = installed.map_or(required, |v| required.max(v));
            let wait = wait_for_version(weights_rx, wanted, ahead > 0, options.weights_timeout);
            let (version, weights) = match unless_halted(runtime, &control, wait).transpose()? {
                None => return Ok(SessionEnd::Halted),
                Some(Some(ready)) => ready,
                Some(None) => return Ok(SessionEnd::Closed),
            };
            if installed != Some(version) {
                worker
                    .set_weights(version, &weights)
                    .map_err(ActorError::Incompatible)?;
                installed = Some(version);
            }
            let rollout = match worker.collect(rollout_len, policy.as_client()) {
                Ok(rollout) => rollout,
                Err(_) if control.halted() => return Ok(SessionEnd::Halted),
                Err(_) if policy.closed() => return Ok(SessionEnd::Closed),
                Err(err) => return Err(ActorError::Lost(err)),
            };
            if control.halted() {
                return Ok(SessionEnd::Halted);
            }
            if let Some(store) = store {
                store.save(session, &worker);
            }
            let act_requests = rollout.act_requests;
            let parts = rollout_parts(&rollout, session, seq, part_steps);
            let upload = self.actors.upload_trajectories(tokio_stream::iter(parts));
            let ack = match runtime.block_on(tokio::time::timeout(options.rpc_timeout, upload)) {
                Ok(Ok(ack)) => ack.into_inner(),
                Ok(Err(status)) if status.code() == tonic::Code::FailedPrecondition => {
                    return Ok(SessionEnd::Closed);
                }
                Ok(Err(status)) if status.code() == tonic::Code::InvalidArgument => {
                    return Err(ActorError::refused("a rollout", &status));
                }
                Ok(Err(status)) => {
                    return Err(ActorError::Lost(anyhow::anyhow!(
                        "uploading a rollout: {}",
                        status.message()
                    )));
                }
                Err(_) => {
                    return Err(ActorError::Lost(anyhow::anyhow!(
                        "uploading a rollout: no ack within the deadline"
                    )));
                }
            };
            if ack.session_ended {
                return Ok(SessionEnd::Closed);
            }
            if ack.stale {
                tracing::warn!(session, "the learner dropped a stale rollout");
            } else {
                self.stats.rollouts_uploaded.fetch_add(1, Ordering::Relaxed);
                self.stats
                    .act_requests
                    .fetch_add(act_requests, Ordering::Relaxed);
            }
            // Collecting ahead, the next rollout starts from the version `ahead` before the one
            // the ack names (the weights this rollout used, while the learner trains on it),
            // unless no update is left to train it.
            required = ack.next_policy_version;
            if required < config.num_updates() {
                required = required.saturating_sub(ahead);
            }
        }
        unreachable!("the loop returns")
    }
}
