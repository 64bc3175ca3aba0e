//! The files of a training run, the same for `etmapg train` and for experiments the learner
//! serves: `config.toml` (the resolved config), `metrics.csv` (one row per update, flushed as it
//! is written, so a crash loses nothing that was logged), `summary.json` (the final evaluation),
//! `checkpoints/` and the plots `return.svg` and `trigger_rate.svg`.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::plot::{Chart, Series};
use anyhow::Context;
use etmapg_common::config::ExperimentConfig;
use serde::Serialize;

use crate::metrics::{MetricsRow, metrics_csv, metrics_header};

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
        writeln!(metrics, "{}", metrics_header())?;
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
        writeln!(self.metrics, "{}", row.line())?;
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
            y_include: Vec::new(),
            series: vec![
                series("environment return", |r| r.episode_return),
                series("penalised return", |r| r.penalised_return),
            ],
        };
        let triggers = Chart {
            title: "Trigger rate (events / agent-steps)".into(),
            x_label: "environment steps".into(),
            y_label: "trigger rate".into(),
            y_include: Vec::new(),
            series: vec![series("trigger rate", |r| r.trigger_rate)],
        };
        std::fs::write(self.dir.join("return.svg"), returns.to_svg())
            .context("writing return.svg")?;
        std::fs::write(self.dir.join("trigger_rate.svg"), triggers.to_svg())
            .context("writing trigger_rate.svg")?;
        Ok(())
    }
}
