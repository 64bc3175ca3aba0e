//! The files of a training run, the same for `etmapg train` and for experiments the learner
//! serves: `config.toml` (the resolved config), `metrics.csv` (one row per update, flushed as it
//! is written, so a crash loses nothing that was logged), `summary.json` (the final evaluation),
//! `checkpoints/` and the plots `return.svg` and `trigger_rate.svg`.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::Context;
use etmapg_common::config::ExperimentConfig;
use etmapg_common::plot::{Chart, Series};
use serde::Serialize;

/// One row of `metrics.csv`: per-update values (counts are those of the update's rollout).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct MetricsRow {
    pub update: u64,
    /// Environment steps so far, summed over instances.
    pub env_steps: u64,
    /// Mean per-agent environment return of the episodes that ended in this rollout.
    pub episode_return: f64,
    /// The same with the trigger penalty subtracted.
    pub penalised_return: f64,
    /// Episodes that ended in this rollout.
    pub episodes: u64,
    /// Events / agent-steps, forced events included.
    pub trigger_rate: f64,
    /// Decisions made by the policy server (events).
    pub policy_calls: u64,
    /// Act requests (actor steps with at least one event).
    pub act_requests: u64,
    /// AET messages: events x (agents - 1).
    pub messages: u64,
    /// Payload bytes of the Act requests and of their responses.
    pub bytes_up: u64,
    pub bytes_down: u64,
    pub inter_event_mean: f64,
    pub inter_event_min: f64,
    pub inter_event_max: f64,
    pub policy_loss: f64,
    pub value_loss: f64,
    pub action_entropy: f64,
    pub trigger_entropy: f64,
    pub approx_kl: f64,
    pub clipfrac: f64,
    pub explained_variance: f64,
    /// Norms of the policy's and the critic's gradients before clipping (averaged over the
    /// update's gradient steps).
    pub grad_norm: f64,
    pub value_grad_norm: f64,
    pub lr: f64,
    /// Largest policy-version lag of a decision in the batch.
    pub policy_lag: u64,
    pub policy_version: u64,
    /// Training throughput of this update (rollout and update).
    pub env_steps_per_s: f64,
    /// Wall-clock seconds since the run started.
    pub wall_s: f64,
}

/// The column names of `metrics.csv`, in order.
pub const METRICS_COLUMNS: [&str; 28] = [
    "update",
    "env_steps",
    "episode_return",
    "penalised_return",
    "episodes",
    "trigger_rate",
    "policy_calls",
    "act_requests",
    "messages",
    "bytes_up",
    "bytes_down",
    "inter_event_mean",
    "inter_event_min",
    "inter_event_max",
    "policy_loss",
    "value_loss",
    "action_entropy",
    "trigger_entropy",
    "approx_kl",
    "clipfrac",
    "explained_variance",
    "grad_norm",
    "value_grad_norm",
    "lr",
    "policy_lag",
    "policy_version",
    "env_steps_per_s",
    "wall_s",
];

/// Every row of a `metrics.csv`, read by its header: columns the file lacks (a record written
/// before they existed) read as empty fields, columns it has beyond these are ignored.
pub fn read_metrics(path: &Path) -> anyhow::Result<Vec<MetricsRow>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    parse_metrics(&text).with_context(|| format!("reading {}", path.display()))
}

/// A whole `metrics.csv` of `rows`: the header, then a line per row.
pub fn metrics_csv(rows: &[MetricsRow]) -> String {
    let mut text = METRICS_COLUMNS.join(",");
    text.push('\n');
    for row in rows {
        text.push_str(&row.fields().join(","));
        text.push('\n');
    }
    text
}

/// The rows of a `metrics.csv`'s text, by its header (see [`read_metrics`]).
pub fn parse_metrics(text: &str) -> anyhow::Result<Vec<MetricsRow>> {
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().context("no header")?.split(',').collect();
    let positions: Vec<Option<usize>> = METRICS_COLUMNS
        .iter()
        .map(|name| header.iter().position(|h| h == name))
        .collect();
    let mut rows = Vec::new();
    for (n, line) in lines.enumerate().filter(|(_, l)| !l.is_empty()) {
        let fields: Vec<&str> = line.split(',').collect();
        let ordered: Vec<&str> = positions
            .iter()
            .map(|p| p.and_then(|i| fields.get(i).copied()).unwrap_or(""))
            .collect();
        let row =
            MetricsRow::parse(&ordered.join(",")).with_context(|| format!("line {}", n + 2))?;
        rows.push(row);
    }
    Ok(rows)
}

impl MetricsRow {
    /// Parses a line of `metrics.csv` (the inverse of the writer; an empty field is NaN, or 0
    /// for a count).
    pub fn parse(line: &str) -> anyhow::Result<Self> {
        let fields: Vec<&str> = line.split(',').collect();
        anyhow::ensure!(
            fields.len() == METRICS_COLUMNS.len(),
            "{} fields where metrics.csv has {}",
            fields.len(),
            METRICS_COLUMNS.len()
        );
        let mut i = 0;
        let mut next = || {
            i += 1;
            fields[i - 1]
        };
        let int = |s: &str| {
            if s.is_empty() {
                Ok(0)
            } else {
                s.parse::<u64>()
                    .with_context(|| format!("integer field {s:?}"))
            }
        };
        let float = |s: &str| {
            if s.is_empty() {
                Ok(f64::NAN)
            } else {
                s.parse::<f64>()
                    .with_context(|| format!("number field {s:?}"))
            }
        };
        Ok(Self {
            update: int(next())?,
            env_steps: int(next())?,
            episode_return: float(next())?,
            penalised_return: float(next())?,
            episodes: int(next())?,
            trigger_rate: float(next())?,
            policy_calls: int(next())?,
            act_requests: int(next())?,
            messages: int(next())?,
            bytes_up: int(next())?,
            bytes_down: int(next())?,
            inter_event_mean: float(next())?,
            inter_event_min: float(next())?,
            inter_event_max: float(next())?,
            policy_loss: float(next())?,
            value_loss: float(next())?,
            action_entropy: float(next())?,
            trigger_entropy: float(next())?,
            approx_kl: float(next())?,
            clipfrac: float(next())?,
            explained_variance: float(next())?,
            grad_norm: float(next())?,
            value_grad_norm: float(next())?,
            lr: float(next())?,
            policy_lag: int(next())?,
            policy_version: int(next())?,
            env_steps_per_s: float(next())?,
            wall_s: float(next())?,
        })
    }

    /// The row as CSV fields, in [`METRICS_COLUMNS`] order; a NaN (nothing to measure) is empty.
    fn fields(&self) -> Vec<String> {
        let f = |x: f64| {
            if x.is_finite() {
                format!("{x}")
            } else {
                String::new()
            }
        };
        vec![
            self.update.to_string(),
            self.env_steps.to_string(),
            f(self.episode_return),
            f(self.penalised_return),
            self.episodes.to_string(),
            f(self.trigger_rate),
            self.policy_calls.to_string(),
            self.act_requests.to_string(),
            self.messages.to_string(),
            self.bytes_up.to_string(),
            self.bytes_down.to_string(),
            f(self.inter_event_mean),
            f(self.inter_event_min),
            f(self.inter_event_max),
            f(self.policy_loss),
            f(self.value_loss),
            f(self.action_entropy),
            f(self.trigger_entropy),
            f(self.approx_kl),
            f(self.clipfrac),
            f(self.explained_variance),
            f(self.grad_norm),
            f(self.value_grad_norm),
            f(self.lr),
            self.policy_lag.to_string(),
            self.policy_version.to_string(),
            f(self.env_steps_per_s),
            f(self.wall_s),
        ]
    }
}

/// An open run directory.
pub struct RunOutput {
    dir: PathBuf,
    metrics: BufWriter<File>,
    rows: Vec<MetricsRow>,
}

impl RunOutput {
    /// Creates the run directory and writes `config.toml` and the metrics header. Refuses a
    /// directory that already holds a run.
    pub fn create(dir: &Path, config: &ExperimentConfig) -> anyhow::Result<Self> {
        std::fs::create_dir_all(dir.join("checkpoints"))
            .with_context(|| format!("creating {}", dir.display()))?;
        let metrics_path = dir.join("metrics.csv");
        anyhow::ensure!(
            !metrics_path.exists(),
            "{} already holds a run (metrics.csv exists)",
            dir.display()
        );
        std::fs::write(dir.join("config.toml"), config.to_toml()).context("writing config.toml")?;
        let mut metrics =
            BufWriter::new(File::create(&metrics_path).context("creating metrics.csv")?);
        writeln!(metrics, "{}", METRICS_COLUMNS.join(","))?;
        metrics.flush()?;
        Ok(Self {
            dir: dir.to_path_buf(),
            metrics,
            rows: Vec::new(),
        })
    }

    /// Reopens a run that stopped after its checkpoint at `updates` updates: rows logged after
    /// the checkpoint are dropped (their updates will be done again), the rest are kept.
    pub fn resume(dir: &Path, updates: u64) -> anyhow::Result<Self> {
        let metrics_path = dir.join("metrics.csv");
        let text = std::fs::read_to_string(&metrics_path)
            .with_context(|| format!("reading {}", metrics_path.display()))?;
        let mut rows = Vec::new();
        for (n, line) in text.lines().enumerate().skip(1) {
            if line.is_empty() {
                continue;
            }
            match MetricsRow::parse(line) {
                Ok(row) if row.update <= updates => rows.push(row),
                Ok(_) => {}
                // A line torn by a crash can only be the last one.
                Err(err) if n + 1 == text.lines().count() => {
                    let _ = err;
                }
                Err(err) => return Err(err.context(format!("metrics.csv line {}", n + 1))),
            }
        }
        let tmp = dir.join(".metrics.csv.tmp");
        std::fs::write(&tmp, metrics_csv(&rows)).context("rewriting metrics.csv")?;
        std::fs::rename(&tmp, &metrics_path).context("replacing metrics.csv")?;
        let metrics = BufWriter::new(
            std::fs::OpenOptions::new()
                .append(true)
                .open(&metrics_path)
                .context("opening metrics.csv")?,
        );
        Ok(Self {
            dir: dir.to_path_buf(),
            metrics,
            rows,
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn checkpoint_dir(&self) -> PathBuf {
        self.dir.join("checkpoints")
    }

    /// Appends a row to `metrics.csv` and flushes it.
    pub fn log(&mut self, row: MetricsRow) -> anyhow::Result<()> {
        writeln!(self.metrics, "{}", row.fields().join(","))?;
        self.metrics.flush()?;
        self.rows.push(row);
        Ok(())
    }

    pub fn rows(&self) -> &[MetricsRow] {
        &self.rows
    }

    /// Writes `summary.json` and the plots.
    pub fn finish(&mut self, summary: &impl Serialize) -> anyhow::Result<()> {
        std::fs::write(
            self.dir.join("summary.json"),
            serde_json::to_vec_pretty(summary)?,
        )
        .context("writing summary.json")?;
        let series = |label: &str, value: fn(&MetricsRow) -> f64| Series {
            label: label.to_string(),
            points: self
                .rows
                .iter()
                .map(|r| (r.env_steps as f64, value(r)))
                .collect(),
            markers: false,
            band: Vec::new(),
        };
        let returns = Chart {
            title: "Return per agent".into(),
            x_label: "environment steps".into(),
            y_label: "return".into(),
            series: vec![
                series("environment return", |r| r.episode_return),
                series("penalised return", |r| r.penalised_return),
            ],
        };
        let triggers = Chart {
            title: "Trigger rate (events / agent-steps)".into(),
            x_label: "environment steps".into(),
            y_label: "trigger rate".into(),
            series: vec![series("trigger rate", |r| r.trigger_rate)],
        };
        std::fs::write(self.dir.join("return.svg"), returns.to_svg())
            .context("writing return.svg")?;
        std::fs::write(self.dir.join("trigger_rate.svg"), triggers.to_svg())
            .context("writing trigger_rate.svg")?;
        Ok(())
    }
}
