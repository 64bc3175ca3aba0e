//! The experiment hub: the queue of experiments in memory (each stored by [`Store`] as it
//! changes), their watchers, and which runs are in progress ([`ActiveRun`], with its actor
//! sessions and batches; up to [`HubOptions::max_concurrent_runs`] at once, seeds of one
//! experiment and runs of several). The scheduler loop (`driver::run_scheduler`) takes runs from
//! here and records how they ended; the gRPC services (`service`) are thin adapters over this.

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use etmapg_common::config::ExperimentConfig;
use etmapg_proto as proto;
use tokio::sync::broadcast;

use crate::active_run::{ActiveRun, Session};
use crate::error::LearnerError;
use crate::metrics::MetricsRow;
use crate::run::Summary;
use crate::store::Store;
pub use crate::store::{ExperimentRecord, State};

/// How a hub runs.
#[derive(Debug, Clone)]
pub struct HubOptions {
    /// Where experiments persist; `None` keeps them in memory (the embedded mode).
    pub data: Option<PathBuf>,
    /// A session without an RPC for this long is closed.
    pub session_timeout: Duration,
    /// The most environment instances one actor session may step.
    pub max_envs_per_session: u32,
    /// The most runs in progress at once (seeds of one experiment and runs of several), each
    /// with its own actors, policy server and update threads (its config's
    /// `train.update_threads`).
    pub max_concurrent_runs: usize,
    /// The most actor sessions one run takes (0: no limit). An actor registers with the open run
    /// that has the fewest sessions, oldest first, among those below the limit, and idles when
    /// every run is full; with 1, every run is served by one actor, as when run alone.
    pub max_sessions_per_run: usize,
}

impl Default for HubOptions {
    fn default() -> Self {
        Self {
            data: None,
            session_timeout: Duration::from_secs(30),
            max_envs_per_session: etmapg_common::config::MAX_NUM_ENVS as u32,
            max_concurrent_runs: 1,
            max_sessions_per_run: 0,
        }
    }
}

/// How a run ended.
#[derive(Debug)]
pub enum Outcome {
    /// The run finished; its summary.json holds this.
    Finished(Box<Summary>),
    Cancelled,
    /// The learner is shutting down; the run checkpointed and resumes on restart.
    Shutdown,
    Failed(anyhow::Error),
}

/// The live counters of one run in progress.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Progress {
    pub env_steps: u64,
    pub updates: u64,
    pub policy_version: u64,
    #[serde(deserialize_with = "crate::run::null_as_nan")]
    pub latest_return: f64,
    #[serde(deserialize_with = "crate::run::null_as_nan")]
    pub latest_trigger_rate: f64,
    pub accounting: proto::Accounting,
}

struct Entry {
    record: ExperimentRecord,
    /// Of every run that has reported, by run.
    progress: BTreeMap<u32, Progress>,
    /// The length of each run in env steps.
    total_env_steps: u64,
    /// Watchers' channel, dropped once the experiment has ended (and told them).
    events: Option<broadcast::Sender<proto::WatchEvent>>,
}

struct Inner {
    experiments: BTreeMap<String, Entry>,
    /// The runs open to actors, in the order they opened.
    active: Vec<Arc<ActiveRun>>,
    /// The runs a driver has taken (experiment, run), open to actors or still being set up.
    driving: BTreeSet<(String, u32)>,
    next_id: u64,
}

impl Inner {
    /// The open runs of experiment `id`.
    fn runs_of<'a>(&'a self, id: &'a str) -> impl Iterator<Item = &'a ActiveRun> + 'a {
        self.active
            .iter()
            .filter(move |run| run.experiment_id == id)
            .map(|run| &**run)
    }

    /// Run `run` of experiment `id` as the API shows it now: its counters with the live ones of
    /// the run if it is open.
    fn shown_progress(&self, id: &str, run: u32) -> Progress {
        self.experiments[id].progress_live(run, self.runs_of(id).find(|a| a.run == run))
    }
}

/// The experiments of one learner.
pub struct Hub {
    options: HubOptions,
    store: Store,
    inner: Mutex<Inner>,
    /// Signalled when an experiment is queued, cancelled, or the hub shuts down.
    wake: Condvar,
    shutdown: AtomicBool,
    next_session: AtomicU64,
}

/// Events buffered per experiment for its watchers: one slower than this skips rows (never the
/// end).
const WATCH_BUFFER: usize = 64;

/// The most experiments a learner holds queued or running at once.
pub const MAX_PENDING_EXPERIMENTS: usize = 1000;

impl Hub {
    /// A hub over `options.data`, reloading the experiments it holds. Experiments that were
    /// running when the learner stopped are resumed from their last checkpoint.
    pub fn open(options: HubOptions) -> anyhow::Result<Arc<Self>> {
        let (store, records, next_id) = Store::open(options.data.as_deref())?;
        let mut experiments = BTreeMap::new();
        for record in records {
            let mut entry = Entry::new(record);
            entry.restore_progress();
            experiments.insert(entry.record.id.clone(), entry);
        }
        // Session ids are unique across restarts of a learner, so a stale actor's old session is
        // never mistaken for a new one: each learner counts from a random start of its own (the
        // standard library's randomly keyed hasher, seeded by the operating system), leaving
        // 2^20 sessions before two starts could meet, with odds of about 2^-42 per pair of starts.
        let epoch = {
            use std::hash::{BuildHasher, Hasher};
            let random = std::collections::hash_map::RandomState::new()
                .build_hasher()
                .finish();
            random >> 21
        };
        Ok(Arc::new(Self {
            options,
            store,
            inner: Mutex::new(Inner {
                experiments,
                active: Vec::new(),
                driving: BTreeSet::new(),
                next_id,
            }),
            wake: Condvar::new(),
            shutdown: AtomicBool::new(false),
            next_session: AtomicU64::new((epoch << 20) + 1),
        }))
    }

    pub fn options(&self) -> &HubOptions {
        &self.options
    }

    fn lock(&self) -> MutexGuard<'_, Inner> {
        self.inner
            .lock()
            .unwrap_or_else(|poison| poison.into_inner())
    }

    /// Queues an experiment of `config_toml` for `seeds` (the config's seed if empty). Its runs
    /// go under the data directory, or into `run_dirs` when given (the embedded mode).
    pub fn submit(
        &self,
        config_toml: &str,
        seeds: &[u64],
        run_dirs: Option<Vec<PathBuf>>,
    ) -> Result<String, LearnerError> {
        let config = ExperimentConfig::load(config_toml, &[]).map_err(LearnerError::from)?;
        let seeds = if seeds.is_empty() {
            vec![config.train.seed]
        } else {
            seeds.to_vec()
        };
        let mut seen = std::collections::HashSet::new();
        if let Some(dup) = seeds.iter().find(|s| !seen.insert(**s)) {
            return Err(LearnerError::invalid(
                "seeds",
                format!("{dup} is listed twice"),
            ));
        }
        if seeds.len() > 1000 {
            return Err(LearnerError::invalid("seeds", "at most 1000"));
        }
        let mut inner = self.lock();
        let pending = inner
            .experiments
            .values()
            .filter(|e| !e.record.state.ended())
            .count();
        if pending >= MAX_PENDING_EXPERIMENTS {
            return Err(LearnerError::Exhausted(format!(
                "{pending} experiments are queued or running, the most this learner holds: wait for some to end or cancel them"
            )));
        }
        let id = format!("exp-{:04}", inner.next_id);
        inner.next_id += 1;
        let run_dirs = match run_dirs {
            Some(dirs) if dirs.len() == seeds.len() => dirs,
            Some(_) => {
                return Err(LearnerError::invalid(
                    "",
                    "one run directory per seed is needed",
                ));
            }
            None => {
                let base = self.store.runs_dir(&id);
                seeds
                    .iter()
                    .map(|s| base.join(format!("seed{s}")))
                    .collect()
            }
        };
        let record = ExperimentRecord::new(id.clone(), config.to_toml(), seeds, run_dirs);
        if let Err(err) = self.store.persist(&record) {
            return Err(LearnerError::Internal(format!(
                "cannot store the experiment: {err:#}"
            )));
        }
        inner.experiments.insert(id.clone(), Entry::new(record));
        drop(inner);
        self.wake.notify_all();
        Ok(id)
    }

    /// The experiment as the API shows it.
    pub fn get(&self, id: &str) -> Option<proto::Experiment> {
        let inner = self.lock();
        inner.experiments.get(id).map(|e| e.to_wire(&inner))
    }

    /// A page of at most `size` experiments, oldest first, from the one after id `after` (the
    /// first page when empty); with the id to continue after, if more follow.
    pub fn list(&self, after: &str, size: usize) -> (Vec<proto::Experiment>, Option<String>) {
        let inner = self.lock();
        let mut rest = inner
            .experiments
            .range::<str, _>((
                if after.is_empty() {
                    std::ops::Bound::Unbounded
                } else {
                    std::ops::Bound::Excluded(after)
                },
                std::ops::Bound::Unbounded,
            ))
            .map(|(_, e)| e);
        let page: Vec<proto::Experiment> = rest
            .by_ref()
            .take(size)
            .map(|e| e.to_wire(&inner))
            .collect();
        let next = match (rest.next(), page.last()) {
            (Some(_), Some(last)) => Some(last.id.clone()),
            _ => None,
        };
        (page, next)
    }

    /// Cancels a queued or running experiment; `Err` says why not.
    pub fn cancel(&self, id: &str) -> Result<proto::Experiment, LearnerError> {
        let mut inner = self.lock();
        let state = inner
            .experiments
            .get(id)
            .ok_or_else(|| LearnerError::NoExperiment(id.to_string()))?
            .record
            .state;
        if state.ended() {
            return Err(LearnerError::Ended {
                id: id.to_string(),
                state: state.name(),
            });
        }
        // The experiment is cancelled from now on, in its record too: a learner restarted before
        // its runs in progress have stopped does not resume them. They stop after their updates
        // in progress.
        let runs: Vec<Arc<ActiveRun>> = inner
            .active
            .iter()
            .filter(|run| run.experiment_id == id)
            .cloned()
            .collect();
        for run in &runs {
            run.cancel.store(true, Ordering::SeqCst);
        }
        let wire = Self::end_experiment(&mut inner, &self.store, id, State::Cancelled);
        drop(inner);
        self.wake.notify_all();
        for run in runs {
            run.batch_ready.notify_all();
        }
        Ok(wire)
    }

    /// Events of experiment `id` from now on, with the experiment as it is now.
    pub fn watch(&self, id: &str) -> Option<Watch> {
        let inner = self.lock();
        let entry = inner.experiments.get(id)?;
        // An ended experiment has no channel: its watchers get it as it is, and the end.
        let events = match &entry.events {
            Some(events) => events.subscribe(),
            None => broadcast::channel(1).1,
        };
        let now = entry.to_wire(&inner);
        let record = &entry.record;
        // The rows so far of every run in progress; of run `run` when none is (the last run of
        // an ended experiment).
        let runs: Vec<u32> = match now.runs.as_slice() {
            [] => vec![record.run()],
            runs => runs.iter().map(|r| r.run).collect(),
        };
        let metrics = runs
            .into_iter()
            .filter_map(|run| {
                let dir = record.run_dirs.get(run as usize)?;
                Some((run, dir.join("metrics.csv")))
            })
            .collect();
        Some(Watch {
            now,
            metrics,
            events,
        })
    }

    /// Stops the scheduler: the runs in progress checkpoint and stay `running`, to be resumed
    /// when a learner opens the data directory again.
    pub fn shutdown(&self) {
        self.shutdown.store(true, Ordering::SeqCst);
        let active = self.lock().active.clone();
        for run in active {
            run.batch_ready.notify_all();
        }
        self.wake.notify_all();
    }

    pub fn is_shutting_down(&self) -> bool {
        self.shutdown.load(Ordering::SeqCst)
    }

    /// The runs open to actors now, in the order they opened.
    pub fn active_runs(&self) -> Vec<Arc<ActiveRun>> {
        self.lock().active.clone()
    }

    /// The open run on which session `session` is open, if any.
    pub fn run_of(&self, session: u64) -> Option<Arc<ActiveRun>> {
        let inner = self.lock();
        inner
            .active
            .iter()
            .find(|run| !run.ended.load(Ordering::SeqCst) && run.has_session(session))
            .cloned()
    }

    /// The one open run, when exactly one is open: what an upload that failed before saying
    /// its session is counted against.
    pub fn sole_run(&self) -> Option<Arc<ActiveRun>> {
        let inner = self.lock();
        match inner.active.as_slice() {
            [run] => Some(run.clone()),
            _ => None,
        }
    }

    /// Opens a session for an actor stepping `num_envs` instances (0: the config's
    /// `train.num_envs`) on the open run with the fewest sessions, the oldest of those, among
    /// the runs below [`HubOptions::max_sessions_per_run`]. `None` when no run takes actors.
    pub fn register(
        &self,
        name: &str,
        num_envs: u32,
    ) -> Result<Option<proto::Assignment>, LearnerError> {
        if num_envs > self.options.max_envs_per_session {
            return Err(LearnerError::invalid(
                "num_envs",
                format!(
                    "at most {} per actor, got {num_envs}",
                    self.options.max_envs_per_session
                ),
            ));
        }
        let mut inner = self.lock();
        let limit = match self.options.max_sessions_per_run {
            0 => usize::MAX,
            n => n,
        };
        let Some(run) = inner
            .active
            .iter()
            .filter(|run| !run.ended.load(Ordering::SeqCst))
            .map(|run| (run.sessions_lock().len(), run))
            .filter(|(sessions, _)| *sessions < limit)
            .min_by_key(|(sessions, _)| *sessions)
            .map(|(_, run)| run.clone())
        else {
            return Ok(None);
        };
        let entry = inner
            .experiments
            .get_mut(&run.experiment_id)
            .expect("an open run's experiment is known");
        let index = entry.record.sessions[run.run as usize];
        entry.record.sessions[run.run as usize] += 1;
        self.store.persist_or_log(&entry.record);
        let num_envs = if num_envs == 0 {
            run.config.train.num_envs as u32
        } else {
            num_envs
        };
        let session_id = self.next_session.fetch_add(1, Ordering::SeqCst);
        let seed = etmapg_common::rng::Rng::stream(run.seed, 10 + index).next_u64();
        run.sessions_lock().insert(
            session_id,
            Session {
                name: name.to_string(),
                num_envs: num_envs as usize,
                last_seen: Instant::now(),
                next_seq: 0,
            },
        );
        tracing::info!(session_id, name, num_envs, experiment = %run.experiment_id, "actor registered");
        Ok(Some(proto::Assignment {
            idle: false,
            retry_after_ms: 0,
            session_id,
            experiment_id: run.experiment_id.clone(),
            run: run.run,
            config_toml: run.config_toml.clone(),
            seed,
            num_envs,
            rollout_len: run.config.train.rollout_len as u32,
            session_timeout_ms: self.options.session_timeout.as_millis() as u32,
        }))
    }

    /// Records how run `run` of experiment `id` ended, and closes it to actors: its summary is
    /// kept, and once every run has finished the experiment is done (a failure ends it at once,
    /// cancelling its other runs) and its watchers hear of it. A shutdown leaves it `running`, to
    /// resume on restart.
    pub(crate) fn end_run(&self, id: &str, run: u32, outcome: Outcome) {
        let mut inner = self.lock();
        inner.driving.remove(&(id.to_string(), run));
        // A cancel (or another run's failure) during the run's last update already ended the
        // experiment; that update's report came after, and what is kept to show is brought up to
        // it.
        let record = &inner.experiments[id].record;
        if record.state.ended() {
            if record.run() == run {
                let shown = inner.shown_progress(id, run);
                let entry = inner.experiments.get_mut(id).expect("known experiment");
                entry.record.ended_progress = Some(shown);
                self.store.persist_or_log(&entry.record);
            }
            drop(inner);
            self.wake.notify_all();
            return;
        }
        let entry = inner.experiments.get_mut(id).expect("known experiment");
        match outcome {
            Outcome::Finished(summary) => {
                let record = &mut entry.record;
                record.summaries[run as usize] =
                    serde_json::to_string(&summary).expect("a summary serialises");
                // What is shown is the runs not finished and, once all are, the last one
                // (`ExperimentRecord::run`): the other finished runs' counters go.
                let last = record.seeds.len() as u32 - 1;
                entry
                    .progress
                    .retain(|&r, _| r == last || !entry.record.finished(r));
                if (0..entry.record.seeds.len() as u32).all(|r| entry.record.finished(r)) {
                    Self::end_experiment(&mut inner, &self.store, id, State::Done);
                } else {
                    self.store.persist_or_log(&entry.record);
                }
            }
            Outcome::Cancelled => {
                Self::end_experiment(&mut inner, &self.store, id, State::Cancelled);
            }
            Outcome::Shutdown => {}
            Outcome::Failed(err) => {
                tracing::error!(experiment = %id, run, "run failed: {err:#}");
                entry.record.error = format!("{err:#}");
                for other in inner.active.iter().filter(|a| a.experiment_id == id) {
                    other.cancel.store(true, Ordering::SeqCst);
                    other.batch_ready.notify_all();
                }
                Self::end_experiment(&mut inner, &self.store, id, State::Failed);
            }
        }
        drop(inner);
        self.wake.notify_all();
    }

    /// Ends experiment `id` as `state`, stores it and tells its watchers (who then hear no more).
    fn end_experiment(
        inner: &mut Inner,
        store: &Store,
        id: &str,
        state: State,
    ) -> proto::Experiment {
        let shown = inner.shown_progress(id, inner.experiments[id].record.run());
        let entry = inner.experiments.get_mut(id).expect("known experiment");
        entry.record.state = state;
        entry.record.ended_progress = Some(shown);
        store.persist_or_log(&entry.record);
        Self::send_state(inner, id)
    }

    /// Tells experiment `id`'s watchers the experiment as it is now (after its end they hear no
    /// more), and returns it.
    fn send_state(inner: &mut Inner, id: &str) -> proto::Experiment {
        let wire = inner.experiments[id].to_wire(inner);
        let entry = inner.experiments.get_mut(id).expect("known experiment");
        entry.send(wire.clone());
        wire
    }

    /// Waits for the next run to drive and takes it, while fewer than
    /// [`HubOptions::max_concurrent_runs`] are taken: the unfinished runs of running
    /// experiments first (resumed from their checkpoints, or the next seeds), then those of the
    /// oldest queued one, in seed order. `None` on shutdown.
    pub(crate) fn next_runnable(&self) -> Option<(String, u32)> {
        let mut inner = self.lock();
        loop {
            if self.is_shutting_down() {
                return None;
            }
            if inner.driving.len() < self.options.max_concurrent_runs.max(1) {
                let untaken = |e: &&Entry| {
                    (0..e.record.seeds.len() as u32)
                        .find(|&r| {
                            !e.record.finished(r)
                                && !inner.driving.contains(&(e.record.id.clone(), r))
                        })
                        .map(|r| (e.record.id.clone(), r))
                };
                let experiments = || inner.experiments.values();
                let pick = experiments()
                    .filter(|e| e.record.state == State::Running)
                    .chain(experiments().filter(|e| e.record.state == State::Queued))
                    .find_map(|e| untaken(&e));
                if let Some(pick) = pick {
                    inner.driving.insert(pick.clone());
                    return Some(pick);
                }
            }
            // Woken by a submission, a cancellation, a run's end or the shutdown.
            inner = self.wake.wait(inner).unwrap_or_else(|p| p.into_inner());
        }
    }

    /// The record of experiment `id`.
    pub fn record(&self, id: &str) -> Option<ExperimentRecord> {
        self.lock().experiments.get(id).map(|e| e.record.clone())
    }

    /// Closes `run` to actors (the driver's last step, for every run it set up; [`Hub::end_run`]
    /// then records its end).
    pub(crate) fn close_run(&self, run: &ActiveRun) {
        self.lock().active.retain(|a| !std::ptr::eq(&**a, run));
    }

    /// Opens `run` to actors and marks its experiment running, at once: an experiment is
    /// `running` exactly while actors can be assigned to it. `false` if it was cancelled while
    /// the run was being set up.
    pub(crate) fn open_run(&self, run: Arc<ActiveRun>) -> bool {
        let mut inner = self.lock();
        let id = run.experiment_id.clone();
        if inner.experiments[&id].record.state.ended() {
            return false;
        }
        inner.active.push(run);
        let entry = inner.experiments.get_mut(&id).expect("known experiment");
        if entry.record.state != State::Running {
            entry.record.state = State::Running;
            self.store.persist_or_log(&entry.record);
        }
        Self::send_state(&mut inner, &id);
        true
    }

    /// Publishes the progress of run `run` of experiment `id`, with a metrics row if one was
    /// logged.
    pub(crate) fn report(&self, id: &str, run: u32, progress: Progress, row: Option<&MetricsRow>) {
        let mut inner = self.lock();
        let Some(entry) = inner.experiments.get_mut(id) else {
            return;
        };
        entry.progress.insert(run, progress);
        if let Some(row) = row
            && let Some(events) = &entry.events
        {
            let _ = events.send(proto::WatchEvent {
                event: Some(proto::watch_event::Event::Metrics(row.to_wire(run))),
            });
        }
    }
}

/// A watcher's start: the experiment now, where the rows so far of its runs in progress are
/// (run, `metrics.csv`), and the events from the moment `now` was taken (so a row can be both in
/// a file and in `events`).
pub struct Watch {
    pub now: proto::Experiment,
    pub metrics: Vec<(u32, PathBuf)>,
    pub events: broadcast::Receiver<proto::WatchEvent>,
}

impl Entry {
    fn new(record: ExperimentRecord) -> Self {
        let events = (!record.state.ended()).then(|| broadcast::channel(WATCH_BUFFER).0);
        let total_env_steps = ExperimentConfig::load(&record.config_toml, &[])
            .map(|c| c.num_updates() * c.batch_env_steps() as u64)
            .unwrap_or(0);
        Self {
            record,
            progress: BTreeMap::new(),
            total_env_steps,
            events,
        }
    }

    /// The counters of run `run`: as last reported, or those of a run not yet started.
    fn progress_of(&self, run: u32) -> Progress {
        self.progress.get(&run).cloned().unwrap_or(Progress {
            latest_return: f64::NAN,
            latest_trigger_rate: f64::NAN,
            ..Progress::default()
        })
    }

    /// Runs that were in progress show their checkpoints' counters until their drivers report,
    /// and an ended experiment what it showed when it ended: a restarted learner never shows a
    /// resumed run as starting from zero, nor an ended one as never started.
    fn restore_progress(&mut self) {
        if let Some(shown) = &self.record.ended_progress {
            self.progress.insert(self.record.run(), shown.clone());
        }
        if self.record.state != State::Running {
            return;
        }
        for run in 0..self.record.seeds.len() as u32 {
            if self.record.finished(run) {
                continue;
            }
            let Some(dir) = self.record.run_dirs.get(run as usize) else {
                continue;
            };
            let Ok(text) = std::fs::read(dir.join("checkpoints").join("state.json")) else {
                continue;
            };
            if let Ok(state) = serde_json::from_slice::<crate::checkpoint::CheckpointState>(&text) {
                let mut progress = self.progress_of(run);
                progress.updates = state.updates;
                progress.env_steps = state.env_steps;
                progress.policy_version = state.policy_version;
                self.progress.insert(run, progress);
            }
        }
    }

    /// The counters of run `run` with the live ones of `open` (the run, if open): refusals count
    /// the moment they happen, not at the next update's report.
    fn progress_live(&self, run: u32, open: Option<&ActiveRun>) -> Progress {
        let mut p = self.progress_of(run);
        if let Some(open) = open {
            let live = open.counters_lock();
            let accounting = &mut p.accounting;
            accounting.rollouts_stale = live.rollouts_stale;
            accounting.rollouts_rejected = live.rollouts_rejected;
            accounting.uploads_incomplete = live.uploads_incomplete;
            accounting.decisions_served = live.decisions_served;
            accounting.sessions_expired = live.sessions_expired;
        }
        p
    }

    /// Run `run` as the API shows it, with the live counters of `open` (the run, if open).
    fn run_to_wire(&self, run: u32, open: Option<&ActiveRun>) -> proto::RunProgress {
        let p = self.progress_live(run, open);
        let accounting = p.accounting;
        proto::RunProgress {
            run,
            env_steps: p.env_steps,
            updates: p.updates,
            policy_version: p.policy_version,
            latest_return: p.latest_return,
            latest_trigger_rate: p.latest_trigger_rate,
            accounting: Some(accounting),
            sessions: open.map_or(0, |a| a.sessions_lock().len() as u32),
        }
    }

    fn to_wire(&self, inner: &Inner) -> proto::Experiment {
        let r = &self.record;
        let open = |run: u32| inner.runs_of(&r.id).find(|a| a.run == run);
        let runs: Vec<proto::RunProgress> = (0..r.seeds.len() as u32)
            .filter(|&run| {
                !r.finished(run) && (open(run).is_some() || self.progress.contains_key(&run))
            })
            .filter(|_| !r.state.ended())
            .map(|run| self.run_to_wire(run, open(run)))
            .collect();
        let current = self.run_to_wire(r.run(), open(r.run()));
        proto::Experiment {
            id: r.id.clone(),
            state: r.state.to_wire() as i32,
            config_toml: r.config_toml.clone(),
            seeds: r.seeds.clone(),
            run: r.run(),
            env_steps: current.env_steps,
            total_env_steps: self.total_env_steps,
            updates: current.updates,
            policy_version: current.policy_version,
            latest_return: current.latest_return,
            latest_trigger_rate: current.latest_trigger_rate,
            accounting: current.accounting,
            sessions: runs.iter().map(|run| run.sessions).sum(),
            error: r.error.clone(),
            run_dirs: r.run_dirs.iter().map(|d| d.display().to_string()).collect(),
            summaries: r.summaries.clone(),
            runs,
        }
    }

    /// Tells watchers the experiment as `wire` shows it; after its end, drops their channel.
    fn send(&mut self, wire: proto::Experiment) {
        if let Some(events) = &self.events {
            let _ = events.send(proto::WatchEvent {
                event: Some(proto::watch_event::Event::Experiment(wire)),
            });
        }
        if self.record.state.ended() {
            self.events = None;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_hub_holds_a_bounded_number_of_pending_experiments_and_forgets_ended_watchers() {
        let hub = Hub::open(HubOptions::default()).expect("hub");
        let text = "[env]\nname = \"matrix_game\"\n";
        let ids: Vec<String> = (0..MAX_PENDING_EXPERIMENTS)
            .map(|_| hub.submit(text, &[], None).expect("room"))
            .collect();
        let err = hub.submit(text, &[], None).expect_err("full");
        assert!(matches!(err, LearnerError::Exhausted(_)), "{err:?}");
        assert_eq!(
            tonic::Status::from(err).code(),
            tonic::Code::ResourceExhausted
        );
        // Cancelling one makes room, and drops its watchers' channel.
        hub.cancel(&ids[0]).expect("cancel");
        assert!(hub.lock().experiments[&ids[0]].events.is_none());
        let Watch {
            now, mut events, ..
        } = hub.watch(&ids[0]).expect("known");
        assert_eq!(now.state(), proto::ExperimentState::Cancelled);
        assert!(events.try_recv().is_err());
        hub.submit(text, &[], None).expect("room again");
    }

    #[test]
    fn a_damaged_record_is_skipped_and_its_id_never_reused() {
        let data_tmp = tempfile::tempdir().expect("a temporary directory");
        let data = data_tmp.path().to_path_buf();
        let options = HubOptions {
            data: Some(data.clone()),
            ..HubOptions::default()
        };
        let text = "[env]\nname = \"matrix_game\"\n";
        let (kept, damaged) = {
            let hub = Hub::open(options.clone()).expect("hub");
            let kept = hub.submit(text, &[], None).expect("submit");
            (kept, hub.submit(text, &[], None).expect("submit"))
        };
        let record = data
            .join("experiments")
            .join(&damaged)
            .join("experiment.json");
        std::fs::write(&record, b"{\"id\": \"exp-0").expect("damage");
        let hub = Hub::open(options).expect("the learner starts");
        assert!(hub.get(&kept).is_some());
        assert!(hub.get(&damaged).is_none(), "the damaged record is skipped");
        let next = hub.submit(text, &[], None).expect("submit");
        assert!(next > damaged, "{next} comes after {damaged}");
        assert_eq!(
            std::fs::read(&record).expect("left in place"),
            b"{\"id\": \"exp-0"
        );
    }

    #[test]
    fn a_data_directory_that_cannot_be_written_is_refused_at_the_start() {
        let data_tmp = tempfile::tempdir().expect("a temporary directory");
        let data = data_tmp.path().to_path_buf();
        let experiments = data.join("experiments");
        std::fs::create_dir_all(&experiments).expect("dir");
        // Read-only even for root: the immutable flag (where the file system has it), else the
        // permission bits.
        let immutable = std::process::Command::new("chattr")
            .arg("+i")
            .arg(&experiments)
            .status()
            .is_ok_and(|s| s.success());
        if !immutable {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&experiments, std::fs::Permissions::from_mode(0o555))
                .expect("chmod");
        }
        let denied = std::fs::write(experiments.join("try"), b"").is_err();
        let opened = Hub::open(HubOptions {
            data: Some(data.clone()),
            ..HubOptions::default()
        });
        if immutable {
            std::process::Command::new("chattr")
                .arg("-i")
                .arg(&experiments)
                .status()
                .expect("chattr");
        }
        if !denied {
            eprintln!("this machine lets the test write into a read-only directory: not checked");
            return;
        }
        let err = opened.err().expect("refused");
        assert!(format!("{err:#}").contains("is not writable"), "{err:#}");
    }

    #[test]
    fn learners_started_in_the_same_second_open_different_sessions() {
        let data_tmp = tempfile::tempdir().expect("a temporary directory");
        let data = data_tmp.path().to_path_buf();
        let options = HubOptions {
            data: Some(data.clone()),
            ..HubOptions::default()
        };
        let starts: Vec<u64> = (0..8)
            .map(|_| {
                let hub = Hub::open(options.clone()).expect("hub");
                hub.next_session.load(Ordering::SeqCst)
            })
            .collect();
        for (i, a) in starts.iter().enumerate() {
            for b in &starts[i + 1..] {
                assert!(a.abs_diff(*b) >= 1 << 20, "{a} and {b} would meet");
            }
        }
    }

    #[test]
    fn an_in_memory_hub_puts_runs_without_a_directory_in_scratch_space_it_removes() {
        let hub = Hub::open(HubOptions::default()).expect("hub");
        let id = hub
            .submit("[env]\nname = \"matrix_game\"\n", &[0, 4], None)
            .expect("submitted");
        let dirs = hub.record(&id).expect("the experiment").run_dirs;
        let scratch = dirs[0]
            .parent()
            .expect("the experiment's directory")
            .to_path_buf();
        assert!(
            scratch.starts_with(std::env::temp_dir()),
            "{}",
            scratch.display()
        );
        assert_eq!(dirs[1], scratch.join("seed4"));
        // What a run would write there goes with the hub.
        std::fs::create_dir_all(&dirs[0]).expect("a run directory");
        drop(hub);
        assert!(!scratch.exists(), "{} is left behind", scratch.display());
    }
}
