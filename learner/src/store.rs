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
    /// Index into `seeds` of the run in progress, or of the last one.
    pub run: u32,
    pub run_dirs: Vec<PathBuf>,
    pub error: String,
    /// Sessions opened for the current run so far: session `k` steps environments seeded from
    /// stream `10 + k` of the run's seed, so that no two sessions repeat the same episodes.
    pub sessions_opened: u64,
    /// The summary of each finished run, in seed order, as JSON text.
    #[serde(default)]
    pub summaries: Vec<String>,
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
            let record = match std::fs::read(&path)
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
