//! A run in progress, as the services and the driver share it: its actor sessions (opened at
//! registration, kept alive by every RPC, closed when silent too long), the rollouts waiting in
//! batches for the updates (with their staleness rule), the policy server, the weights actors
//! pull, and the run's counters.

use std::collections::HashMap;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use etmapg_common::FieldError;
use etmapg_common::config::ExperimentConfig;
use etmapg_common::env::EnvSpec;
use etmapg_common::trajectory::{Rollout, RolloutShape};
use etmapg_proto as proto;
use tokio::sync::watch;

use crate::checkpoint::ActorState;
use crate::hub::Hub;
use crate::policy_server::PolicyServer;
use etmapg_common::worker::{RolloutWorker, WorkerState, WorkerStore};

/// An actor's session on the active run.
#[derive(Debug, Clone)]
pub struct Session {
    pub name: String,
    pub num_envs: usize,
    pub last_seen: Instant,
    /// The `rollout_seq` the session's next upload must carry: its rollouts count from 0, one
    /// per upload the learner took (accepted or stale).
    pub next_seq: u64,
}

/// Rollouts waiting for updates.
#[derive(Default)]
pub struct BatchState {
    /// The learner's policy version.
    pub version: u64,
    /// Whether an update from `version` is in progress (the first waiting batch will train the
    /// version after it).
    pub updating: bool,
    /// Batches being filled, oldest first: `batches[k]` trains version
    /// `version + updating + k`. Each holds whole rollouts, at least a batch's env steps once full.
    pub batches: std::collections::VecDeque<(Vec<Rollout>, usize)>,
}

impl BatchState {
    /// The first batch, if it is full.
    pub fn take_full(&mut self, needed: usize) -> Option<Vec<Rollout>> {
        if self
            .batches
            .front()
            .is_some_and(|(_, steps)| *steps >= needed)
        {
            self.batches.pop_front().map(|(rollouts, _)| rollouts)
        } else {
            None
        }
    }
}

/// What the learner answers to an accepted (or stale) rollout.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ack {
    pub next_policy_version: u64,
    pub stale: bool,
    /// The run's last batch is already full: the rollout is not needed.
    pub run_over: bool,
}

/// A run in progress: what the services need to answer actors.
pub struct ActiveRun {
    pub experiment_id: String,
    pub run: u32,
    pub seed: u64,
    pub config: ExperimentConfig,
    pub config_toml: String,
    pub env_spec: EnvSpec,
    pub policy: Mutex<PolicyServer>,
    /// The trigger-path weights actors pull; `None` once the run ended.
    pub weights: watch::Sender<Option<Arc<proto::Weights>>>,
    pub sessions: Mutex<HashMap<u64, Session>>,
    pub batch: Mutex<BatchState>,
    pub batch_ready: Condvar,
    pub cancel: AtomicBool,
    pub ended: AtomicBool,
    pub counters: Mutex<proto::Accounting>,
    /// The embedded mode's actor: its state after its latest rollout (taken by the driver with
    /// the batch, for the checkpoints), and the state a resumed run's actor starts from.
    pub actor_saved: Mutex<Option<ActorState>>,
    pub actor_resume: Mutex<Option<ActorState>>,
}

impl ActiveRun {
    /// Run `run` of experiment `experiment_id`, with seed `seed`: no sessions, no rollouts, no
    /// weights published yet.
    pub fn new(
        experiment_id: &str,
        run: u32,
        seed: u64,
        config: &ExperimentConfig,
        policy: PolicyServer,
    ) -> Self {
        Self {
            experiment_id: experiment_id.to_string(),
            run,
            seed,
            config_toml: config.to_toml(),
            env_spec: policy.env_spec().clone(),
            policy: Mutex::new(policy),
            weights: watch::channel(None).0,
            sessions: Mutex::default(),
            batch: Mutex::new(BatchState::default()),
            batch_ready: Condvar::new(),
            cancel: AtomicBool::new(false),
            ended: AtomicBool::new(false),
            counters: Mutex::default(),
            actor_saved: Mutex::default(),
            actor_resume: Mutex::default(),
            config: config.clone(),
        }
    }

    pub fn sessions_lock(&self) -> MutexGuard<'_, HashMap<u64, Session>> {
        lock(&self.sessions)
    }

    pub fn counters_lock(&self) -> MutexGuard<'_, proto::Accounting> {
        lock(&self.counters)
    }

    pub fn batch_lock(&self) -> MutexGuard<'_, BatchState> {
        lock(&self.batch)
    }

    /// Whether session `id` is open on this run.
    pub fn has_session(&self, id: u64) -> bool {
        self.sessions_lock().contains_key(&id)
    }

    /// Marks session `id` as alive; its instance count if it is open.
    pub fn touch(&self, id: u64) -> Option<usize> {
        let mut sessions = self.sessions_lock();
        let session = sessions.get_mut(&id)?;
        session.last_seen = Instant::now();
        Some(session.num_envs)
    }

    /// Takes rollout `seq` of session `id`, sampled with policy versions up to `newest`, if it
    /// is the session's next and no version is newer than the learner's; `Err` says why not
    /// (the session's count does not move then). The learner's version is the batch's, which
    /// `driver::publish` sets before the policy server answers with it.
    pub fn take_seq(&self, id: u64, seq: u64, newest: u64) -> Result<(), FieldError> {
        let published = self.batch_lock().version;
        if newest > published {
            return Err(FieldError::new(
                "policy_version",
                format!("{newest} is newer than the learner's {published}"),
            ));
        }
        let mut sessions = self.sessions_lock();
        let session = sessions
            .get_mut(&id)
            .ok_or_else(|| FieldError::whole(format!("session {id} is not open")))?;
        match seq.cmp(&session.next_seq) {
            std::cmp::Ordering::Equal => {
                session.next_seq += 1;
                Ok(())
            }
            std::cmp::Ordering::Less => Err(FieldError::new(
                "rollout_seq",
                format!(
                    "rollout {seq} of session {id} was taken already (next is {})",
                    session.next_seq
                ),
            )),
            std::cmp::Ordering::Greater => Err(FieldError::new(
                "rollout_seq",
                format!(
                    "expected rollout {} of session {id}, got {seq}",
                    session.next_seq
                ),
            )),
        }
    }

    /// The shape a rollout of session `id` must have.
    pub fn rollout_shape(&self, num_envs: usize) -> RolloutShape {
        RolloutShape::new(
            &self.env_spec,
            self.config.train.rollout_len,
            num_envs,
            self.config.trigger.mode == etmapg_common::config::TriggerMode::Attention,
        )
    }

    /// Takes a validated rollout of an open session into the pending batch, or drops it as
    /// stale.
    pub fn submit(&self, rollout: Rollout) -> Ack {
        let needed = self.config.batch_env_steps();
        let mut batch = self.batch_lock();
        // The first batch with room; a new one after the last if all are full.
        let k = batch
            .batches
            .iter()
            .position(|(_, steps)| *steps < needed)
            .unwrap_or(batch.batches.len());
        let target = batch.version + u64::from(batch.updating) + k as u64;
        // Version `v` is trained by update `v + 1`; the run has `num_updates` of them.
        if target >= self.config.num_updates() {
            return Ack {
                next_policy_version: target,
                stale: false,
                run_over: true,
            };
        }
        let oldest = rollout
            .policy_version
            .iter()
            .copied()
            .min()
            .unwrap_or(target);
        if target.saturating_sub(oldest) > self.config.train.max_policy_lag {
            self.counters_lock().rollouts_stale += 1;
            return Ack {
                next_policy_version: target,
                stale: true,
                run_over: false,
            };
        }
        if k == batch.batches.len() {
            batch.batches.push_back((Vec::new(), 0));
        }
        let (rollouts, steps) = &mut batch.batches[k];
        *steps += rollout.env_steps();
        rollouts.push(rollout);
        let full = *steps >= needed;
        drop(batch);
        if full {
            self.batch_ready.notify_all();
        }
        Ack {
            next_policy_version: if full { target + 1 } else { target },
            stale: false,
            run_over: false,
        }
    }

    /// How long until the next open session has been silent for `timeout` (`timeout` when none
    /// is open).
    pub fn until_next_expiry(&self, timeout: Duration) -> Duration {
        self.sessions_lock()
            .values()
            .map(|s| timeout.saturating_sub(s.last_seen.elapsed()))
            .min()
            .unwrap_or(timeout)
            .max(Duration::from_millis(1))
    }

    /// Closes sessions silent for longer than `timeout`, and their message boards.
    pub fn reap(&self, timeout: Duration) {
        let expired: Vec<u64> = self
            .sessions_lock()
            .iter()
            .filter(|(_, s)| s.last_seen.elapsed() > timeout)
            .map(|(&id, _)| id)
            .collect();
        self.counters_lock().sessions_expired += expired.len() as u64;
        for id in expired {
            self.close_session(id);
            tracing::warn!(session_id = id, "actor session expired");
        }
    }

    pub fn close_session(&self, id: u64) {
        self.sessions_lock().remove(&id);
        self.policy
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .end_session(id);
    }
}

/// The embedded mode's [`WorkerStore`]: the actor's state goes into the active run, beside the
/// policy server's for the same session, and a resumed run's actor gets the checkpoint's back.
pub struct ActiveRunStore(pub Arc<Hub>);

impl WorkerStore for ActiveRunStore {
    fn save(&self, session: u64, worker: &RolloutWorker) {
        let Some(active) = self.0.run_of(session) else {
            return;
        };
        let policy = lock(&active.policy).session_state(session);
        *lock(&active.actor_saved) = Some(ActorState {
            policy_version: worker.policy_version(),
            worker: worker.state(),
            policy,
        });
    }

    fn restore(&self, session: u64) -> Option<WorkerState> {
        let active = self.0.run_of(session)?;
        let state = lock(&active.actor_resume).take()?;
        match lock(&active.policy).restore_session(session, &state.policy) {
            Ok(()) => Some(state.worker),
            Err(err) => {
                tracing::warn!("the checkpoint's policy-server state does not fit: {err:#}");
                None
            }
        }
    }
}

fn lock<T>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(|p| p.into_inner())
}
