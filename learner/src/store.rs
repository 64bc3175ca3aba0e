//! What persists of the experiments, and where: each experiment's record
//! (`DIR/experiments/<id>/experiment.json`, beside its run directories), or, for a hub without a
//! data directory, nothing but a scratch directory for the runs, removed with the store.
//!
//! The queue is plain files: a record is written under a temporary name and renamed, so a crash
//! leaves either the old or the new record; the files can be read and copied with ordinary
//! tools; and there is no C library to build. One learner owns a data directory, so nothing
//! needs a database's concurrent writers.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::hub::Progress;
use anyhow::Context;
use etmapg_proto as proto;
use serde::{Deserialize, Serialize};

/// An experiment's lifecycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum State {
    Queued,
    Running,
    Done,
    Failed,
    Cancelled,
}

impl State {
    pub fn ended(self) -> bool {
        matches!(self, State::Done | State::Failed | State::Cancelled)
    }

    pub fn to_wire(self) -> proto::ExperimentState {
        match self {
            State::Queued => proto::ExperimentState::Queued,
            State::Running => proto::ExperimentState::Running,
            State::Done => proto::ExperimentState::Done,
            State::Failed => proto::ExperimentState::Failed,
            State::Cancelled => proto::ExperimentState::Cancelled,
        }
    }

    pub fn name(self) -> &'static str {
        self.to_wire().name()
    }
}

/// What persists of an experiment (`experiment.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExperimentRecord {
    pub id: String,
    pub state: State,
    pub config_toml: String,
    pub seeds: Vec<u64>,
    pub run_dirs: Vec<PathBuf>,
    pub error: String,
    /// Sessions opened for each run so far, in seed order: session `k` of a run steps
    /// environments seeded from stream `10 + k` of the run's seed, so that no two sessions
    /// repeat the same episodes.
    #[serde(default)]
    pub sessions: Vec<u64>,
    /// The summary of each run in seed order, as JSON text; empty until that run finishes.
    #[serde(default)]
    pub summaries: Vec<String>,
    /// The counters the API showed when the experiment ended (of its run shown then, see
    /// [`ExperimentRecord::run`]), so that a restarted learner shows them too; `None` before.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ended_progress: Option<Progress>,
    /// Records written before runs could go side by side kept one count, of the run in progress
    /// (the first not finished); read into `sessions` by [`ExperimentRecord::upgrade`].
    #[serde(default, rename = "sessions_opened", skip_serializing)]
    legacy_sessions_opened: u64,
}

impl ExperimentRecord {
    /// A queued experiment's record.
    pub fn new(id: String, config_toml: String, seeds: Vec<u64>, run_dirs: Vec<PathBuf>) -> Self {
        let n = seeds.len();
        Self {
            id,
            state: State::Queued,
            config_toml,
            seeds,
            run_dirs,
            error: String::new(),
            sessions: vec![0; n],
            summaries: vec![String::new(); n],
            ended_progress: None,
            legacy_sessions_opened: 0,
        }
    }

    /// Brings a record of an earlier learner to this one's layout: one session count and one
    /// summary slot per seed (an earlier record listed only the finished runs' summaries, which
    /// were always the first ones).
    fn upgrade(&mut self) {
        let n = self.seeds.len();
        self.summaries.resize(n, String::new());
        if self.sessions.len() != n {
            self.sessions = vec![0; n];
            let run = self.run() as usize;
            if let Some(count) = self.sessions.get_mut(run) {
                *count = self.legacy_sessions_opened;
            }
        }
        self.legacy_sessions_opened = 0;
    }

    /// Index into `seeds` of the lowest-numbered run not finished (the run in progress when runs
    /// go one at a time), or of the last one.
    pub fn run(&self) -> u32 {
        let n = self.seeds.len() as u32;
        (0..n)
            .find(|&r| !self.finished(r))
            .unwrap_or(n.saturating_sub(1))
    }

    /// Whether run `run` has finished.
    pub fn finished(&self, run: u32) -> bool {
        self.summaries
            .get(run as usize)
            .is_some_and(|s| !s.is_empty())
    }
}

/// The records of one learner's experiments.
pub(crate) struct Store {
    /// `DIR/experiments`; `None` keeps the records in memory only.
    root: Option<PathBuf>,
    /// Without a data directory: where runs submitted without directories of their own go.
    scratch: Option<PathBuf>,
}

/// Tells the scratch directories of the stores of one process apart.
static SCRATCH: AtomicU64 = AtomicU64::new(0);

impl Drop for Store {
    fn drop(&mut self) {
        if let Some(scratch) = &self.scratch {
            let _ = std::fs::remove_dir_all(scratch);
        }
    }
}

impl Store {
    /// The store of data directory `data` (in memory if `None`), with the records it holds and
    /// the next free experiment number. A record that does not read (damaged by hand or by the
    /// disk) is left where it is and skipped: no experiment can keep the learner from starting.
    /// Numbers count on past every directory, readable or not, so that none is reused.
    pub fn open(data: Option<&Path>) -> anyhow::Result<(Self, Vec<ExperimentRecord>, u64)> {
        let mut records = Vec::new();
        let mut next_id = 1;
        let Some(data) = data else {
            let scratch = std::env::temp_dir().join(format!(
                "etmapg-hub-{}-{}",
                std::process::id(),
                SCRATCH.fetch_add(1, Ordering::SeqCst)
            ));
            let store = Self {
                root: None,
                scratch: Some(scratch),
            };
            return Ok((store, records, next_id));
        };
        let root = data.join("experiments");
        std::fs::create_dir_all(&root).with_context(|| format!("creating {}", root.display()))?;
        check_writable(&root)?;
        let number = |id: &str| id.strip_prefix("exp-").and_then(|n| n.parse::<u64>().ok());
        for entry in std::fs::read_dir(&root)? {
            let experiment_dir = entry?.path();
            let path = experiment_dir.join("experiment.json");
            if !path.exists() {
                continue;
            }
            if let Some(n) = experiment_dir
                .file_name()
                .and_then(|name| number(name.to_str()?))
            {
                next_id = next_id.max(n + 1);
            }
            let mut record = match std::fs::read(&path)
                .map_err(anyhow::Error::from)
                .and_then(|text| Ok(serde_json::from_slice::<ExperimentRecord>(&text)?))
            {
                Ok(record) => record,
                Err(err) => {
                    tracing::error!("skipping {}: {err:#}", path.display());
                    continue;
                }
            };
            if let Some(n) = number(&record.id) {
                next_id = next_id.max(n + 1);
            }
            record.upgrade();
            records.push(record);
        }
        let store = Self {
            root: Some(root),
            scratch: None,
        };
        Ok((store, records, next_id))
    }

    /// The directory of experiment `id` under the data directory.
    fn experiment_dir(&self, id: &str) -> Option<PathBuf> {
        self.root.as_ref().map(|root| root.join(id))
    }

    /// Where the runs of experiment `id` go when it was submitted without run directories.
    pub fn runs_dir(&self, id: &str) -> PathBuf {
        match (self.experiment_dir(id), &self.scratch) {
            (Some(dir), _) => dir,
            (None, Some(scratch)) => scratch.join(id),
            (None, None) => unreachable!("a store has a data or a scratch directory"),
        }
    }

    /// Writes `record` whole in place of the one stored (nothing without a data directory).
    pub fn persist(&self, record: &ExperimentRecord) -> anyhow::Result<()> {
        let Some(dir) = self.experiment_dir(&record.id) else {
            return Ok(());
        };
        std::fs::create_dir_all(&dir)?;
        let tmp = dir.join(".experiment.json.tmp");
        std::fs::write(&tmp, serde_json::to_vec_pretty(record)?)?;
        std::fs::rename(&tmp, dir.join("experiment.json"))?;
        Ok(())
    }

    /// [`Store::persist`] for a change of state already made in memory: a failure to store it
    /// (a disk that filled or went read-only since the start) is logged, and the learner goes
    /// on; after a restart the experiment is as its last stored record says.
    pub fn persist_or_log(&self, record: &ExperimentRecord) {
        if let Err(err) = self.persist(record) {
            tracing::error!(
                experiment = %record.id,
                "cannot store the experiment's {} state: {err:#}",
                record.state.name()
            );
        }
    }
}

/// Refuses a data directory the learner cannot write: it could store neither experiments nor
/// checkpoints, and every run would fail on its first checkpoint.
fn check_writable(dir: &Path) -> anyhow::Result<()> {
    let probe = dir.join(".write-probe");
    std::fs::write(&probe, b"")
        .and_then(|()| std::fs::remove_file(&probe))
        .with_context(|| format!("the data directory {} is not writable", dir.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_record_of_an_earlier_learner_reads_with_a_count_and_a_slot_per_seed() {
        // Written before runs went side by side: one session count, of run `run`, and the
        // summaries of the finished runs only.
        let old = r#"{"id": "exp-0003", "state": "running", "config_toml": "", "seeds": [1, 2, 3],
            "run": 1, "run_dirs": ["a", "b", "c"], "error": "", "sessions_opened": 4,
            "summaries": ["{}"]}"#;
        let dir = tempfile::tempdir().expect("dir");
        let at = dir.path().join("experiments/exp-0003");
        std::fs::create_dir_all(&at).expect("mkdir");
        std::fs::write(at.join("experiment.json"), old).expect("write");
        let (_store, records, next_id) = Store::open(Some(dir.path())).expect("open");
        assert_eq!(next_id, 4);
        let record = &records[0];
        assert_eq!(record.sessions, vec![0, 4, 0]);
        assert_eq!(
            record.summaries,
            vec!["{}".to_string(), String::new(), String::new()]
        );
        assert!(record.finished(0) && !record.finished(1) && !record.finished(2));
        // Stored again, it has the new layout only.
        let text = serde_json::to_value(record).expect("json");
        assert!(text.get("sessions_opened").is_none(), "{text}");
        assert_eq!(text["sessions"], serde_json::json!([0, 4, 0]));
    }

    #[test]
    fn an_ended_experiments_counters_are_stored_and_read_back() {
        // Cancelled before its first episode ended: no return yet (NaN, `null` in JSON).
        let dir = tempfile::tempdir().expect("dir");
        let (store, _, _) = Store::open(Some(dir.path())).expect("open");
        let mut record = ExperimentRecord::new("exp-0001".into(), String::new(), vec![5], vec![]);
        record.state = State::Cancelled;
        record.ended_progress = Some(Progress {
            env_steps: 512,
            updates: 2,
            policy_version: 2,
            latest_return: f64::NAN,
            latest_trigger_rate: 0.25,
            accounting: proto::Accounting {
                policy_calls: 300,
                sessions_expired: 1,
                ..Default::default()
            },
        });
        store.persist(&record).expect("persist");
        let text = std::fs::read_to_string(dir.path().join("experiments/exp-0001/experiment.json"))
            .expect("read");
        let json: serde_json::Value = serde_json::from_str(&text).expect("json");
        assert_eq!(
            json["ended_progress"]["latest_return"],
            serde_json::Value::Null
        );
        assert_eq!(json["ended_progress"]["accounting"]["policy_calls"], 300);
        let (_, records, _) = Store::open(Some(dir.path())).expect("reopen");
        let read = records[0].ended_progress.as_ref().expect("kept");
        assert!(read.latest_return.is_nan());
        assert_eq!(read.latest_trigger_rate, 0.25);
        assert_eq!(
            (read.env_steps, read.updates, read.policy_version),
            (512, 2, 2)
        );
        assert_eq!(read.accounting.policy_calls, 300);
        assert_eq!(read.accounting.sessions_expired, 1);
        // A record of an earlier learner has none.
        let earlier = r#"{"id": "exp-0002", "state": "done", "config_toml": "", "seeds": [1],
            "run_dirs": ["a"], "error": "", "sessions": [1], "summaries": ["{}"]}"#;
        let record: ExperimentRecord = serde_json::from_str(earlier).expect("earlier record");
        assert!(record.ended_progress.is_none());
    }

    #[test]
    fn a_state_has_one_name_in_experiment_json_on_the_wire_and_in_print() {
        let states = [
            (State::Queued, "queued"),
            (State::Running, "running"),
            (State::Done, "done"),
            (State::Failed, "failed"),
            (State::Cancelled, "cancelled"),
        ];
        for (state, name) in states {
            assert_eq!(state.name(), name);
            assert_eq!(
                serde_json::to_string(&state).expect("json"),
                format!("\"{name}\"")
            );
        }
    }
}
