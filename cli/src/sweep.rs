//! `etmapg sweep SWEEP.toml`: a hyperparameter search. A sweep file names one or more variants
//! (a base config and its overrides), a grid and/or a seeded random search over config keys,
//! and the seeds; every (variant, point, seed) is one `etmapg train` run in its own process,
//! `jobs` at a time. A run whose `summary.json` exists is not trained again, and an unfinished
//! one continues from its last checkpoint (when it has one with the actor's state and its config
//! is unchanged; else it starts again), so a stopped sweep resumes where it stopped. A finished
//! run trained with another config than the file now gives it is refused, not reported. At the
//! end (and with `--report-only`) the sweep writes `sweep.csv`
//! (one row per run), `sweep.md` (one row per variant and point, mean +- standard error over
//! seeds) and `pareto.svg` (return against trigger rate, the Pareto front marked).
//!
//! ```toml
//! name = "spread_lr"                 # runs go to runs/sweeps/spread_lr/ (or --out)
//! seeds = [0, 1, 2]
//! set = { "train.total_env_steps" = 2_000_000 }   # overrides of every run
//!
//! [[variant]]
//! name = "ippo"
//! config = "../simple_spread/ippo.toml"          # relative to the sweep file
//!
//! [[variant]]
//! name = "et_ippo"
//! config = "../simple_spread/et_ippo.toml"
//! set = { "trigger.penalty" = 0.02 }
//! seeds = [0, 1, 2, 3, 4]          # this variant's seeds instead of the sweep's
//!                                  # (a variant may be named again with other points and seeds)
//!
//! [grid]                             # every combination of these values
//! "train.lr" = [2e-3, 5e-3]
//!
//! [random]                           # and/or this many seeded random draws
//! samples = 4
//! seed = 0
//! space = { "trigger.penalty" = { log_uniform = [0.005, 0.1] }, "model.hidden" = { choice = [64, 128] } }
//! ```

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;

use anyhow::Context;
use etmapg_common::config::ExperimentConfig;
use etmapg_common::rng::Rng;
use etmapg_learner::metrics::{MetricsRow, read_metrics};
use etmapg_learner::plot::{Chart, Series};
use etmapg_learner::run::Summary;
use serde::Deserialize;

/// The sweep file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepFile {
    pub name: String,
    #[serde(default = "default_seeds")]
    pub seeds: Vec<u64>,
    /// Overrides of every run (before the variant's and the point's).
    #[serde(default)]
    pub set: BTreeMap<String, toml::Value>,
    #[serde(rename = "variant")]
    pub variants: Vec<Variant>,
    #[serde(default)]
    pub grid: BTreeMap<String, Vec<toml::Value>>,
    pub random: Option<RandomSearch>,
}

fn default_seeds() -> Vec<u64> {
    vec![0]
}

/// A base config and its overrides.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Variant {
    pub name: String,
    /// Path of the base config, relative to the sweep file.
    pub config: PathBuf,
    #[serde(default)]
    pub set: BTreeMap<String, toml::Value>,
    /// This variant's own grid, crossed with the sweep's.
    #[serde(default)]
    pub grid: BTreeMap<String, Vec<toml::Value>>,
    /// This variant's seeds instead of the sweep's. A name may come back in another `[[variant]]`
    /// with other points (and seeds): more seeds for a chosen point without retraining the rest.
    pub seeds: Option<Vec<u64>>,
}

impl Variant {
    /// The seeds of this variant's runs.
    pub fn seeds<'a>(&'a self, file: &'a SweepFile) -> &'a [u64] {
        self.seeds.as_deref().unwrap_or(&file.seeds)
    }
}

/// `samples` draws from `space`, from a generator seeded with `seed`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RandomSearch {
    pub samples: usize,
    #[serde(default)]
    pub seed: u64,
    pub space: BTreeMap<String, Distribution>,
}

/// Where a random key's values come from.
#[derive(Debug, Clone, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum Distribution {
    /// Uniform on `[low, high]`.
    Uniform([f64; 2]),
    /// `exp` of a uniform draw on `[ln low, ln high]` (both positive).
    LogUniform([f64; 2]),
    /// One of the values, each equally likely.
    Choice(Vec<toml::Value>),
}

impl Distribution {
    fn draw(&self, rng: &mut Rng) -> toml::Value {
        match self {
            Distribution::Uniform([low, high]) => {
                toml::Value::Float(low + (high - low) * rng.next_f64())
            }
            Distribution::LogUniform([low, high]) => {
                let (a, b) = (low.ln(), high.ln());
                toml::Value::Float((a + (b - a) * rng.next_f64()).exp())
            }
            Distribution::Choice(values) => {
                let i = ((rng.next_f64() * values.len() as f64) as usize).min(values.len() - 1);
                values[i].clone()
            }
        }
    }

    fn check(&self, key: &str) -> anyhow::Result<()> {
        match self {
            Distribution::Uniform([low, high]) => {
                anyhow::ensure!(
                    low <= high,
                    "random.space.{key}: low {low} above high {high}"
                )
            }
            Distribution::LogUniform([low, high]) => anyhow::ensure!(
                *low > 0.0 && low <= high,
                "random.space.{key}: log_uniform needs 0 < low <= high, got [{low}, {high}]"
            ),
            Distribution::Choice(values) => {
                anyhow::ensure!(
                    !values.is_empty(),
                    "random.space.{key}: no values to choose"
                )
            }
        }
        Ok(())
    }
}

/// One point of the search: config keys and their values, with a label for paths and tables.
#[derive(Debug, Clone, PartialEq)]
pub struct Point {
    pub label: String,
    pub values: Vec<(String, toml::Value)>,
}

/// One training run of the sweep.
#[derive(Debug, Clone)]
pub struct Run {
    pub variant: String,
    pub point: Point,
    pub seed: u64,
    pub config: PathBuf,
    /// Every override, in the order applied: the sweep's, the variant's, the point's, the seed.
    pub overrides: Vec<String>,
    pub dir: PathBuf,
}

/// A sweep file read and expanded into its runs.
#[derive(Debug)]
pub struct Sweep {
    pub file: SweepFile,
    pub out: PathBuf,
    /// Each variant's points, in variant order.
    pub points: Vec<(String, Vec<Point>)>,
    pub runs: Vec<Run>,
    /// Where finished runs leave their records (see [`Sweep::with_records`]).
    pub records: Option<PathBuf>,
}

/// Rows of `metrics.csv` a record keeps at most.
pub const RECORD_ROWS: usize = 500;
/// The final updates a record keeps in full (the sweep's tables average over them).
const RECORD_TAIL: usize = 10;

/// A value as TOML text (what `--set` takes).
fn toml_text(value: &toml::Value) -> String {
    match value {
        toml::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// A value as a short label: floats with four significant digits.
fn short(value: &toml::Value) -> String {
    match value {
        toml::Value::Float(f) => {
            let text = format!("{f:.3e}");
            let (mantissa, exponent) = text.split_once('e').unwrap_or((&text, "0"));
            let mantissa = mantissa.trim_end_matches('0').trim_end_matches('.');
            let exponent: i32 = exponent.parse().unwrap_or(0);
            let plain = format!("{f}");
            if (-3..4).contains(&exponent) && plain.len() <= 8 {
                plain
            } else {
                format!("{mantissa}e{exponent}")
            }
        }
        other => toml_text(other),
    }
}

/// `lr=0.005_penalty=0.04`: each key by its last segment, `default` for no keys.
fn label(values: &[(String, toml::Value)]) -> String {
    if values.is_empty() {
        return "default".into();
    }
    values
        .iter()
        .map(|(key, value)| {
            let name = key.rsplit('.').next().unwrap_or(key);
            format!("{name}={}", short(value))
        })
        .collect::<Vec<_>>()
        .join("_")
}

impl Sweep {
    /// Reads `path` and lays out its runs under `out` (default `runs/sweeps/<name>`).
    pub fn load(path: &Path, out: Option<PathBuf>) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let file: SweepFile = toml::from_str(&text)
            .map_err(|err| anyhow::anyhow!("{}: {}", path.display(), err.to_string().trim()))?;
        Self::new(file, path.parent().unwrap_or(Path::new(".")), out)
    }

    /// The runs of `file`, whose config paths are relative to `base`.
    pub fn new(file: SweepFile, base: &Path, out: Option<PathBuf>) -> anyhow::Result<Self> {
        anyhow::ensure!(
            !file.name.is_empty()
                && file
                    .name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c)),
            "name: use letters, digits, '-', '_' and '.', got {:?}",
            file.name
        );
        anyhow::ensure!(!file.variants.is_empty(), "variant: at least one is needed");
        anyhow::ensure!(!file.seeds.is_empty(), "seeds: at least one is needed");
        let mut points = Vec::new();
        let mut labels = std::collections::BTreeSet::new();
        for variant in &file.variants {
            anyhow::ensure!(
                !variant.seeds(&file).is_empty(),
                "variant {}: seeds: at least one is needed",
                variant.name
            );
            let variant_points = variant_points(&file, variant)?;
            for point in &variant_points {
                anyhow::ensure!(
                    labels.insert((variant.name.clone(), point.label.clone())),
                    "variant {:?} has point {} twice",
                    variant.name,
                    point.label
                );
            }
            points.push((variant.name.clone(), variant_points));
        }
        let out = out.unwrap_or_else(|| PathBuf::from("runs/sweeps").join(&file.name));
        let as_set = |map: &BTreeMap<String, toml::Value>| -> Vec<String> {
            map.iter()
                .map(|(k, v)| format!("{k}={}", toml_text(v)))
                .collect()
        };
        let mut runs = Vec::new();
        for (variant, (_, variant_points)) in file.variants.iter().zip(&points) {
            let config = base.join(&variant.config);
            let text = std::fs::read_to_string(&config).with_context(|| {
                format!("variant {}: cannot read {}", variant.name, config.display())
            })?;
            for point in variant_points {
                let mut overrides = as_set(&file.set);
                overrides.extend(as_set(&variant.set));
                overrides.extend(
                    point
                        .values
                        .iter()
                        .map(|(k, v)| format!("{k}={}", toml_text(v))),
                );
                for &seed in variant.seeds(&file) {
                    let mut overrides = overrides.clone();
                    overrides.push(format!("train.seed={seed}"));
                    // Every run's config must load before anything trains.
                    ExperimentConfig::load(&text, &overrides).map_err(|err| {
                        anyhow::anyhow!(
                            "variant {} at {} seed {seed}: {err}",
                            variant.name,
                            point.label
                        )
                    })?;
                    runs.push(Run {
                        variant: variant.name.clone(),
                        point: point.clone(),
                        seed,
                        config: config.clone(),
                        overrides,
                        dir: out
                            .join(&variant.name)
                            .join(&point.label)
                            .join(format!("seed{seed}")),
                    });
                }
            }
        }
        Ok(Self {
            file,
            out,
            points,
            runs,
            records: None,
        })
    }

    /// Finished runs also leave a record under `dir` (`<variant>/<point>/seed<S>/`: the resolved
    /// `config.toml`, `summary.json`, and `metrics.csv` thinned to at most 500 rows with the last
    /// 10 updates whole), small enough to commit; the tables and chart are then written there,
    /// from the records, so that they can be rebuilt where the runs themselves are gone.
    pub fn with_records(mut self, dir: PathBuf) -> Self {
        self.records = Some(dir);
        self
    }

    /// A run's record directory, if the sweep keeps records.
    pub fn record_dir(&self, run: &Run) -> Option<PathBuf> {
        let relative = run.dir.strip_prefix(&self.out).ok()?;
        Some(self.records.as_ref()?.join(relative))
    }

    /// Whether the run is finished: its summary exists in its run or record directory.
    pub fn finished(&self, run: &Run) -> bool {
        run.dir.join("summary.json").exists()
            || self
                .record_dir(run)
                .is_some_and(|d| d.join("summary.json").exists())
    }

    /// Writes the record of a finished run (nothing without records or when it exists).
    pub(crate) fn record(&self, run: &Run) -> anyhow::Result<()> {
        let Some(dir) = self.record_dir(run) else {
            return Ok(());
        };
        if dir.join("summary.json").exists() || !run.dir.join("summary.json").exists() {
            return Ok(());
        }
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        std::fs::copy(run.dir.join("config.toml"), dir.join("config.toml"))?;
        let metrics = std::fs::read_to_string(run.dir.join("metrics.csv"))
            .with_context(|| format!("reading {}/metrics.csv", run.dir.display()))?;
        std::fs::write(dir.join("metrics.csv"), thin_metrics(&metrics))?;
        // The evaluation's first episodes step by step, for the report's event figures.
        let trace = run.dir.join("eval_trace.json");
        if trace.exists() {
            std::fs::copy(&trace, dir.join("eval_trace.json"))?;
        }
        // The summary last: its presence says the record is whole.
        std::fs::copy(run.dir.join("summary.json"), dir.join("summary.json"))?;
        Ok(())
    }

    /// Where the sweep's tables and chart go: the records' directory, else the runs'.
    pub fn report_dir(&self) -> &Path {
        self.records.as_deref().unwrap_or(&self.out)
    }

    /// Trains every run without a `summary.json`, `jobs` at a time, each as `exe train` in its
    /// own process with its output in `<run dir>.log`. A run directory left by an interrupted
    /// run (no summary) is removed and trained again. `progress` hears of each finished run.
    pub fn train(
        &self,
        exe: &Path,
        jobs: usize,
        progress: &(dyn Fn(&Run, &anyhow::Result<Summary>) + Sync),
    ) -> anyhow::Result<()> {
        let queue = Mutex::new(self.pending()?.into_iter());
        let failures = Mutex::new(Vec::new());
        std::thread::scope(|scope| {
            for _ in 0..jobs.max(1) {
                scope.spawn(|| {
                    loop {
                        let next = queue.lock().expect("queue lock").next();
                        let Some(run) = next else { break };
                        let result = train_one(exe, run).and_then(|s| self.record(run).map(|()| s));
                        progress(run, &result);
                        if let Err(err) = result {
                            failures
                                .lock()
                                .expect("failures lock")
                                .push(format!("{}: {err:#}", run.dir.display()));
                        }
                    }
                });
            }
        });
        none_failed(failures.into_inner().expect("failures lock"))
    }

    /// The runs still to train, after recording the finished ones (a run finished outside the
    /// sweep's last pass may not have its record yet).
    pub(crate) fn pending(&self) -> anyhow::Result<Vec<&Run>> {
        for run in &self.runs {
            self.record(run)?;
        }
        Ok(self.runs.iter().filter(|r| !self.finished(r)).collect())
    }

    /// Where a finished run's results are: its record, when the sweep keeps them, else the run
    /// itself; `None` while it is not finished.
    fn finished_dir(&self, run: &Run) -> Option<PathBuf> {
        let dir = match self.record_dir(run) {
            Some(dir) if dir.join("summary.json").exists() => dir,
            _ => run.dir.clone(),
        };
        dir.join("summary.json").exists().then_some(dir)
    }

    /// Refuses the sweep when a finished run (or its record) was trained with another config
    /// than the sweep file gives it now ([`same_config`]), naming every such run: it would be
    /// neither trained again nor reported for what it is. Checked before training and before
    /// reporting.
    pub fn check_configs(&self) -> anyhow::Result<()> {
        let changed: Vec<String> = self
            .runs
            .iter()
            .filter_map(|run| {
                let dir = self.finished_dir(run)?;
                same_config(run, &dir).err().map(|err| format!("{err:#}"))
            })
            .collect();
        anyhow::ensure!(
            changed.is_empty(),
            "{} finished runs were trained with another config than the sweep gives them now:\n{}",
            changed.len(),
            changed.join("\n")
        );
        Ok(())
    }

    /// The finished runs' results.
    pub fn results(&self) -> anyhow::Result<Vec<RunResult>> {
        self.check_configs()?;
        let mut out = Vec::new();
        for run in &self.runs {
            let Some(dir) = self.finished_dir(run) else {
                continue;
            };
            let path = dir.join("summary.json");
            let summary: Summary = serde_json::from_slice(
                &std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?,
            )
            .with_context(|| format!("parsing {}", path.display()))?;
            let health = Health::of(&read_metrics(&dir.join("metrics.csv"))?);
            let agent_steps = summary.env_steps as f64 * n_agents(&dir)? as f64;
            out.push(RunResult {
                run: run.clone(),
                explained_variance: health.explained_variance,
                approx_kl: health.approx_kl,
                clipfrac: health.clipfrac,
                calls_per_agent_step: summary.policy_calls as f64 / agent_steps.max(1.0),
                messages_per_agent_step: summary.messages as f64 / agent_steps.max(1.0),
                summary,
            });
        }
        Ok(out)
    }

    /// Writes `sweep.csv`, `sweep.md` and `pareto.svg` into the sweep's directory from the
    /// finished runs; returns the Markdown.
    pub fn report(&self) -> anyhow::Result<String> {
        let results = self.results()?;
        let dir = self.report_dir();
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        std::fs::write(dir.join("sweep.csv"), runs_csv(self, &results))?;
        let rows = aggregate(&self.file, &self.points, &results);
        let markdown = table_markdown(&self.file.name, &rows);
        std::fs::write(dir.join("sweep.md"), &markdown)?;
        std::fs::write(dir.join("pareto.svg"), pareto_chart(&rows).to_svg())?;
        Ok(markdown)
    }
}

/// Ok when no run failed, else every failure, one per line.
pub(crate) fn none_failed(failures: Vec<String>) -> anyhow::Result<()> {
    anyhow::ensure!(
        failures.is_empty(),
        "{} run(s) failed:\n{}",
        failures.len(),
        failures.join("\n")
    );
    Ok(())
}

/// The points of `variant`: every combination of the sweep's and the variant's grid values,
/// crossed with the random draws (the same draws for every variant).
fn variant_points(file: &SweepFile, variant: &Variant) -> anyhow::Result<Vec<Point>> {
    let mut grid = file.grid.clone();
    for (key, values) in &variant.grid {
        anyhow::ensure!(
            grid.insert(key.clone(), values.clone()).is_none(),
            "variant {}: grid.{key} is also in the sweep's grid",
            variant.name
        );
    }
    for (key, values) in &grid {
        anyhow::ensure!(!values.is_empty(), "grid.{key}: no values");
    }
    let mut points: Vec<Vec<(String, toml::Value)>> = vec![Vec::new()];
    for (key, values) in &grid {
        points = points
            .into_iter()
            .flat_map(|point| {
                values.iter().map(move |value| {
                    let mut point = point.clone();
                    point.push((key.clone(), value.clone()));
                    point
                })
            })
            .collect();
    }
    if let Some(random) = &file.random {
        anyhow::ensure!(random.samples > 0, "random.samples: at least 1");
        for (key, distribution) in &random.space {
            anyhow::ensure!(
                !grid.contains_key(key),
                "{key} is both in the grid and in the random space"
            );
            distribution.check(key)?;
        }
        let mut rng = Rng::stream(random.seed, 0x5eed);
        let draws: Vec<Vec<(String, toml::Value)>> = (0..random.samples)
            .map(|_| {
                random
                    .space
                    .iter()
                    .map(|(key, d)| (key.clone(), d.draw(&mut rng)))
                    .collect()
            })
            .collect();
        points = points
            .into_iter()
            .flat_map(|point| {
                draws.iter().map(move |draw| {
                    let mut point = point.clone();
                    point.extend(draw.iter().cloned());
                    point
                })
            })
            .collect();
    }
    let random = file.random.is_some();
    Ok(points
        .into_iter()
        .enumerate()
        .map(|(i, values)| Point {
            // Random draws can round to the same label: their index tells them apart.
            label: if random {
                format!("r{i:02}_{}", label(&values))
            } else {
                label(&values)
            },
            values,
        })
        .collect())
}

/// How well a run learned, from its metrics rows (a record's thinned rows keep the last updates
/// whole): the critic's explained variance over the last [`Health::LAST`] updates, approx KL and
/// clip fraction over all rows; non-finite values are skipped.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Health {
    pub explained_variance: f64,
    pub approx_kl: f64,
    pub clipfrac: f64,
}

impl Health {
    pub const LAST: usize = 10;

    pub fn of(rows: &[MetricsRow]) -> Self {
        let mean = |value: fn(&MetricsRow) -> f64, tail: usize| {
            let values: Vec<f64> = rows[rows.len().saturating_sub(tail)..]
                .iter()
                .map(value)
                .filter(|v| v.is_finite())
                .collect();
            values.iter().sum::<f64>() / values.len().max(1) as f64
        };
        Self {
            explained_variance: mean(|r| r.explained_variance, Self::LAST),
            approx_kl: mean(|r| r.approx_kl, usize::MAX),
            clipfrac: mean(|r| r.clipfrac, usize::MAX),
        }
    }
}

/// `metrics.csv` text with at most [`RECORD_ROWS`] rows: every k-th of the rows before the last
/// [`RECORD_TAIL`], then those whole.
pub fn thin_metrics(text: &str) -> String {
    let mut lines = text.lines().filter(|l| !l.is_empty());
    let Some(header) = lines.next() else {
        return String::new();
    };
    let rows: Vec<&str> = lines.collect();
    let split = rows.len().saturating_sub(RECORD_TAIL);
    let (head, tail) = rows.split_at(split);
    let room = RECORD_ROWS - RECORD_TAIL;
    let stride = head.len().div_ceil(room).max(1);
    let mut out = format!("{header}\n");
    for line in head.iter().step_by(stride).chain(tail) {
        out.push_str(line);
        out.push('\n');
    }
    out
}

fn n_agents(dir: &Path) -> anyhow::Result<usize> {
    let text = std::fs::read_to_string(dir.join("config.toml"))
        .with_context(|| format!("reading {}/config.toml", dir.display()))?;
    let config = ExperimentConfig::load(&text, &[])
        .map_err(|err| anyhow::anyhow!("{}/config.toml: {err}", dir.display()))?;
    Ok(config.env.build().spec().n_agents)
}

/// The config the sweep file gives `run` now, resolved.
fn wanted_config(run: &Run) -> anyhow::Result<ExperimentConfig> {
    let text = std::fs::read_to_string(&run.config)
        .with_context(|| format!("reading {}", run.config.display()))?;
    ExperimentConfig::load(&text, &run.overrides)
        .map_err(|err| anyhow::anyhow!("{}: {err}", run.config.display()))
}

/// Refuses a finished run in `dir` (a record or the run itself) that was trained with another
/// config than the one the sweep file gives it now (a changed config file, sweep file or
/// default), naming the lines that differ: its results would be reported as something they are
/// not. Both sides are read by this build, so a key added since the run, at its default, is not
/// a difference, nor is a key the run's trigger mode never reads
/// ([`ExperimentConfig::as_read`]).
fn same_config(run: &Run, dir: &Path) -> anyhow::Result<()> {
    let path = dir.join("config.toml");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let trained = ExperimentConfig::load(&text, &[])
        .map_err(|err| anyhow::anyhow!("{}: {err}", path.display()))?
        .as_read()
        .to_toml();
    let wanted = wanted_config(run)?.as_read().to_toml();
    if trained == wanted {
        return Ok(());
    }
    // Each `key = value` line under its table's name, so that a changed line is named in full.
    let lines = |t: &str| {
        let mut table = String::new();
        let mut out = Vec::new();
        for line in t.lines().map(str::trim).filter(|l| !l.is_empty()) {
            match line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
                Some(name) => table = format!("{name}."),
                None => out.push(format!("{table}{line}")),
            }
        }
        out
    };
    let (trained, wanted) = (lines(&trained), lines(&wanted));
    let only = |a: &[String], b: &[String]| {
        a.iter()
            .filter(|l| !b.contains(l))
            .cloned()
            .collect::<Vec<_>>()
            .join(", ")
    };
    anyhow::bail!(
        "{} was trained with [{}] where the sweep now gives [{}]: train it again, or pin those \
         keys in its variant",
        path.display(),
        only(&trained, &wanted),
        only(&wanted, &trained)
    )
}

/// Whether the unfinished run in `run.dir` continues from its checkpoint with the same bits as
/// a run never stopped: it has a checkpoint with the actor's state (`etmapg train` writes one
/// every `train.checkpoint_every` updates and on Ctrl-C), and its config is the one the sweep
/// file gives the run now.
fn resumes(run: &Run) -> bool {
    let Ok(saved) = crate::train::resume_config(&run.dir) else {
        return false;
    };
    let wanted = wanted_config(run).ok();
    wanted.is_some_and(|wanted| wanted.to_toml() == saved.to_toml())
        && crate::train::resumes_exactly(&run.dir).unwrap_or(false)
}

/// Trains one run in its own process: continues it from its checkpoint when [`resumes`] says it
/// can, else trains it from the start.
fn train_one(exe: &Path, run: &Run) -> anyhow::Result<Summary> {
    let resume = resumes(run);
    if run.dir.exists() && !resume {
        std::fs::remove_dir_all(&run.dir)
            .with_context(|| format!("removing the unfinished run {}", run.dir.display()))?;
    }
    let parent = run.dir.parent().context("a run directory has a parent")?;
    std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    let log_path = run.dir.with_extension("log");
    let log = std::fs::OpenOptions::new()
        .create(true)
        .write(true)
        .append(resume)
        .truncate(!resume)
        .open(&log_path)
        .with_context(|| format!("opening {}", log_path.display()))?;
    let mut command = Command::new(exe);
    if resume {
        command.arg("train").arg("--resume").arg(&run.dir);
    } else {
        command.arg("train").arg(&run.config);
        for o in &run.overrides {
            command.arg("--set").arg(o);
        }
        command.arg("--out").arg(&run.dir);
    }
    command.stdout(log.try_clone()?).stderr(log);
    let status = command
        .status()
        .with_context(|| format!("starting {}", exe.display()))?;
    anyhow::ensure!(
        status.success(),
        "training exited with {status}; see {}",
        log_path.display()
    );
    let summary = std::fs::read(run.dir.join("summary.json")).context("reading summary.json")?;
    serde_json::from_slice(&summary).context("parsing summary.json")
}

/// One finished run and what the sweep reports of it.
#[derive(Debug, Clone)]
pub struct RunResult {
    pub run: Run,
    pub summary: Summary,
    /// Mean of the last 10 updates.
    pub explained_variance: f64,
    /// Means over all updates.
    pub approx_kl: f64,
    pub clipfrac: f64,
    pub calls_per_agent_step: f64,
    pub messages_per_agent_step: f64,
}

fn runs_csv(sweep: &Sweep, results: &[RunResult]) -> String {
    let mut out = String::from(
        "variant,point,seed,eval_episodes,eval_return_mean,eval_return_se,eval_trigger_rate,\
         inter_event_mean,inter_event_min,explained_variance_last10,approx_kl_mean,clipfrac_mean,\
         policy_calls_per_agent_step,messages_per_agent_step,env_steps,wall_s,dir\n",
    );
    for r in results {
        let s = &r.summary;
        out.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
            r.run.variant,
            r.run.point.label,
            r.run.seed,
            s.eval_episodes,
            s.eval_return_mean,
            s.eval_return_se,
            s.eval_trigger_rate,
            s.inter_event_mean,
            s.inter_event_min,
            r.explained_variance,
            r.approx_kl,
            r.clipfrac,
            r.calls_per_agent_step,
            r.messages_per_agent_step,
            s.env_steps,
            s.wall_s,
            sweep
                .record_dir(&r.run)
                .unwrap_or(r.run.dir.clone())
                .display()
        ));
    }
    out
}

/// Mean and standard error (0 for one value) of `values`.
pub fn mean_se(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n.max(1.0);
    if values.len() < 2 {
        return (mean, 0.0);
    }
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, (var / n).sqrt())
}

/// One variant at one point, over its finished seeds.
#[derive(Debug, Clone)]
pub struct Aggregate {
    pub variant: String,
    pub point: String,
    pub seeds: usize,
    pub seeds_wanted: usize,
    pub eval_return: (f64, f64),
    pub trigger_rate: (f64, f64),
    pub explained_variance: f64,
    pub approx_kl: f64,
    pub clipfrac: f64,
    pub calls_per_agent_step: f64,
    pub pareto: bool,
}

fn aggregate(
    file: &SweepFile,
    points: &[(String, Vec<Point>)],
    results: &[RunResult],
) -> Vec<Aggregate> {
    let mut rows = Vec::new();
    for ((variant, points), entry) in points.iter().zip(&file.variants) {
        for point in points {
            let runs: Vec<&RunResult> = results
                .iter()
                .filter(|r| r.run.variant == *variant && r.run.point.label == point.label)
                .collect();
            if runs.is_empty() {
                continue;
            }
            let of = |f: fn(&RunResult) -> f64| runs.iter().map(|r| f(r)).collect::<Vec<_>>();
            let mean = |f: fn(&RunResult) -> f64| mean_se(&of(f)).0;
            rows.push(Aggregate {
                variant: variant.clone(),
                point: point.label.clone(),
                seeds: runs.len(),
                seeds_wanted: entry.seeds(file).len(),
                eval_return: mean_se(&of(|r| r.summary.eval_return_mean)),
                trigger_rate: mean_se(&of(|r| r.summary.eval_trigger_rate)),
                explained_variance: mean(|r| r.explained_variance),
                approx_kl: mean(|r| r.approx_kl),
                clipfrac: mean(|r| r.clipfrac),
                calls_per_agent_step: mean(|r| r.calls_per_agent_step),
                pareto: false,
            });
        }
    }
    mark_pareto(&mut rows);
    rows
}

/// Marks the rows that no other row beats in both return (higher) and trigger rate (lower).
fn mark_pareto(rows: &mut [Aggregate]) {
    let points: Vec<(f64, f64)> = rows
        .iter()
        .map(|r| (r.trigger_rate.0, r.eval_return.0))
        .collect();
    for (row, front) in rows.iter_mut().zip(pareto_front(&points)) {
        row.pareto = front;
    }
}

/// The Pareto front of `(trigger rate, return)` points as a line, from the lowest rate up.
pub fn front_series(points: &[(f64, f64)]) -> Series {
    let mut front: Vec<(f64, f64)> = points
        .iter()
        .zip(pareto_front(points))
        .filter_map(|(&p, on)| on.then_some(p))
        .collect();
    front.sort_by(|a, b| a.0.total_cmp(&b.0));
    Series {
        label: "Pareto front".into(),
        points: front,
        markers: false,
        band: Vec::new(),
    }
}

/// For each `(trigger rate, return)` point, whether no other point beats it on both (a lower or
/// equal rate with a higher or equal return, better on at least one).
pub fn pareto_front(points: &[(f64, f64)]) -> Vec<bool> {
    points
        .iter()
        .enumerate()
        .map(|(i, &(rate, ret))| {
            !points
                .iter()
                .enumerate()
                .any(|(j, &(t, r))| j != i && r >= ret && t <= rate && (r > ret || t < rate))
        })
        .collect()
}

fn table_markdown(name: &str, rows: &[Aggregate]) -> String {
    let mut out = format!(
        "# Sweep `{name}`\n\nPer variant and point, over its finished seeds: the final evaluation's \
         per-agent return and trigger rate (mean +- standard error over seeds), the critic's \
         explained variance (mean of the last 10 updates), approx KL and clip fraction (means \
         over all updates), policy calls per agent-step in training. `*` marks the Pareto front \
         of return against trigger rate.\n\n\
         | variant | point | seeds | return | trigger rate | EV | KL | clipfrac | calls/agent-step | front |\n\
         |---|---|---|---|---|---|---|---|---|---|\n"
    );
    for r in rows {
        out.push_str(&format!(
            "| {} | {} | {}/{} | {:.3} +- {:.3} | {:.3} +- {:.3} | {:.2} | {:.4} | {:.3} | {:.3} | {} |\n",
            r.variant,
            r.point,
            r.seeds,
            r.seeds_wanted,
            r.eval_return.0,
            r.eval_return.1,
            r.trigger_rate.0,
            r.trigger_rate.1,
            r.explained_variance,
            r.approx_kl,
            r.clipfrac,
            r.calls_per_agent_step,
            if r.pareto { "*" } else { "" }
        ));
    }
    out
}

/// Return against trigger rate: one marker series per variant, and the Pareto front as a line.
pub fn pareto_chart(rows: &[Aggregate]) -> Chart {
    let mut series: Vec<Series> = Vec::new();
    for row in rows {
        let point = (row.trigger_rate.0, row.eval_return.0);
        match series.iter_mut().find(|s| s.label == row.variant) {
            Some(s) => s.points.push(point),
            None => series.push(Series {
                label: row.variant.clone(),
                points: vec![point],
                markers: true,
                band: Vec::new(),
            }),
        }
    }
    let points: Vec<(f64, f64)> = rows
        .iter()
        .map(|r| (r.trigger_rate.0, r.eval_return.0))
        .collect();
    series.push(front_series(&points));
    Chart {
        title: "Return against trigger rate".into(),
        x_label: "trigger rate (events per agent-step)".into(),
        y_label: "evaluation return per agent".into(),
        y_include: Vec::new(),
        series,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sweep_file(text: &str) -> SweepFile {
        toml::from_str(text).expect("sweep file")
    }

    /// A sweep file of one variant, `a`, over `base.toml` with its `set` line.
    fn one_variant(set: &str) -> String {
        format!("name = \"t\"\n[[variant]]\nname = \"a\"\nconfig = \"base.toml\"\n{set}\n")
    }

    /// The sweep of `text` in `dir`, over a base config `base.toml` of the matrix game.
    fn matrix_game_sweep(dir: &Path, text: &str) -> Sweep {
        std::fs::write(dir.join("base.toml"), "[env]\nname = \"matrix_game\"\n").expect("write");
        Sweep::new(sweep_file(text), dir, Some(dir.join("out"))).expect("sweep")
    }

    #[test]
    fn a_grid_and_seeds_expand_into_labelled_runs_with_their_overrides() {
        let dir_tmp = tempdir();
        let dir = dir_tmp.path().to_path_buf();
        let sweep = matrix_game_sweep(
            &dir,
            r#"
            name = "t"
            seeds = [0, 3]
            set = { "train.total_env_steps" = 4096 }
            [[variant]]
            name = "a"
            config = "base.toml"
            set = { "trigger.mode" = "always" }
            [grid]
            "train.lr" = [0.001, 0.005]
            "trigger.penalty" = [0.1]
            "#,
        );
        let labels: Vec<&str> = sweep.points[0].1.iter().map(|p| p.label.as_str()).collect();
        // Keys in name order (a BTreeMap): train.lr before trigger.penalty.
        assert_eq!(labels, ["lr=0.001_penalty=0.1", "lr=0.005_penalty=0.1"]);
        assert_eq!(sweep.runs.len(), 4);
        let last = &sweep.runs[3];
        assert_eq!(
            last.overrides,
            [
                "train.total_env_steps=4096",
                "trigger.mode=always",
                "train.lr=0.005",
                "trigger.penalty=0.1",
                "train.seed=3"
            ]
        );
        assert_eq!(last.dir, dir.join("out/a/lr=0.005_penalty=0.1/seed3"));
    }

    #[test]
    fn a_variant_named_twice_gives_its_chosen_point_more_seeds_and_a_repeated_point_is_refused() {
        let dir_tmp = tempdir();
        let dir = dir_tmp.path().to_path_buf();
        std::fs::write(dir.join("base.toml"), "[env]\nname = \"matrix_game\"\n").expect("write");
        let text = r#"
            name = "t"
            seeds = [0, 1]
            [[variant]]
            name = "a"
            config = "base.toml"
            grid = { "train.lr" = [0.001] }
            seeds = [0, 1, 2]
            [[variant]]
            name = "a"
            config = "base.toml"
            grid = { "train.lr" = [0.005] }
            "#;
        let sweep = Sweep::new(sweep_file(text), &dir, Some(dir.join("out"))).expect("sweep");
        let dirs: Vec<String> = sweep
            .runs
            .iter()
            .map(|r| {
                r.dir
                    .strip_prefix(dir.join("out"))
                    .expect("under out")
                    .display()
                    .to_string()
            })
            .collect();
        assert_eq!(
            dirs,
            [
                "a/lr=0.001/seed0",
                "a/lr=0.001/seed1",
                "a/lr=0.001/seed2",
                "a/lr=0.005/seed0",
                "a/lr=0.005/seed1",
            ]
        );
        let twice = text.replace("[0.005]", "[0.001]");
        let err = Sweep::new(sweep_file(&twice), &dir, None).expect_err("the same point twice");
        assert!(
            err.to_string().contains("has point lr=0.001 twice"),
            "{err}"
        );
    }

    #[test]
    fn random_draws_are_seeded_and_inside_their_ranges() {
        let dir_tmp = tempdir();
        let dir = dir_tmp.path().to_path_buf();
        std::fs::write(dir.join("base.toml"), "[env]\nname = \"matrix_game\"\n").expect("write");
        let text = r#"
            name = "r"
            [[variant]]
            name = "a"
            config = "base.toml"
            [random]
            samples = 20
            seed = 7
            space = { "train.lr" = { log_uniform = [1e-4, 1e-2] }, "model.hidden" = { choice = [32, 64] } }
            "#;
        let draws = |text: &str| {
            let sweep = Sweep::new(sweep_file(text), &dir, Some(dir.join("o"))).expect("sweep");
            sweep.points[0]
                .1
                .iter()
                .map(|p| p.values.clone())
                .collect::<Vec<_>>()
        };
        let first = draws(text);
        assert_eq!(first, draws(text), "the same seed draws the same points");
        assert_ne!(first, draws(&text.replace("seed = 7", "seed = 8")));
        let mut hidden = std::collections::BTreeSet::new();
        let mut log_lrs = Vec::new();
        for point in &first {
            let lr = point[1].1.as_float().expect("lr is a float");
            assert!((1e-4..=1e-2).contains(&lr), "{lr}");
            log_lrs.push(lr.ln());
            hidden.insert(point[0].1.as_integer().expect("hidden is an integer"));
        }
        assert_eq!(hidden, [32, 64].into_iter().collect());
        // Log-uniform, not uniform: ln(lr) is uniform on [ln 1e-4, ln 1e-2] (standard deviation
        // 4.605 / sqrt(12) = 1.33), so the mean of 20 draws lies within 1 (three standard errors)
        // of ln 1e-3, and about half of them below 1e-3. Uniform draws would put 9% below 1e-3
        // and their log-mean near ln 5e-3.
        let mean = log_lrs.iter().sum::<f64>() / log_lrs.len() as f64;
        assert!((mean - 1e-3f64.ln()).abs() < 1.0, "mean ln(lr) {mean}");
        let below = log_lrs.iter().filter(|&&l| l < 1e-3f64.ln()).count();
        assert!((5..=15).contains(&below), "{below} of 20 below 1e-3");
    }

    #[test]
    fn a_bad_sweep_names_what_is_wrong() {
        let dir_tmp = tempdir();
        let dir = dir_tmp.path().to_path_buf();
        std::fs::write(dir.join("base.toml"), "[env]\nname = \"matrix_game\"\n").expect("write");
        let err = |text: &str| {
            Sweep::new(sweep_file(text), &dir, None)
                .expect_err("invalid")
                .to_string()
        };
        let variant = "[[variant]]\nname = \"a\"\nconfig = \"base.toml\"\n";
        assert!(
            err(&format!(
                "name = \"x\"\n{variant}[grid]\n\"train.lr\" = [2.0]\n"
            ))
            .contains("train.lr")
        );
        assert!(
            err(&format!(
                "name = \"x\"\n{variant}[grid]\n\"train.lr\" = []\n"
            ))
            .contains("grid.train.lr: no values")
        );
        assert!(err(&format!("name = \"a/b\"\n{variant}")).contains("name"));
        assert!(
            err("name = \"x\"\n[[variant]]\nname = \"a\"\nconfig = \"missing.toml\"\n")
                .contains("cannot read")
        );
    }

    #[test]
    fn the_pareto_front_keeps_what_nothing_beats_on_both_axes() {
        // (rate, return): (0.2, 6) beats (0.3, 5.5); (0.1, 5) beats (0.1, 4); the first two are
        // each better on one axis.
        assert_eq!(
            pareto_front(&[(0.1, 5.0), (0.2, 6.0), (0.3, 5.5), (0.1, 4.0)]),
            [true, true, false, false]
        );
        let row = |variant: &str, ret: f64, rate: f64| Aggregate {
            variant: variant.into(),
            point: String::new(),
            seeds: 1,
            seeds_wanted: 1,
            eval_return: (ret, 0.0),
            trigger_rate: (rate, 0.0),
            explained_variance: 0.0,
            approx_kl: 0.0,
            clipfrac: 0.0,
            calls_per_agent_step: rate,
            pareto: false,
        };
        // (return, rate): (-10, 1.0) and (-12, 0.3) and (-11, 0.5) are on the front; (-13, 0.4)
        // is beaten by (-12, 0.3); (-11, 0.6) by (-11, 0.5).
        let mut rows = vec![
            row("ippo", -10.0, 1.0),
            row("et", -12.0, 0.3),
            row("et", -13.0, 0.4),
            row("et", -11.0, 0.5),
            row("et", -11.0, 0.6),
        ];
        mark_pareto(&mut rows);
        let front: Vec<bool> = rows.iter().map(|r| r.pareto).collect();
        assert_eq!(front, [true, true, false, true, false]);
        let chart = pareto_chart(&rows);
        assert_eq!(chart.series.len(), 3);
        assert_eq!(
            chart.series[2].points,
            vec![(0.3, -12.0), (0.5, -11.0), (1.0, -10.0)]
        );
        assert!(chart.series[0].markers && !chart.series[2].markers);
    }

    #[test]
    fn a_record_keeps_the_header_a_sample_of_rows_and_the_last_ten_whole() {
        let mut text = String::from("update,x\n");
        for u in 1..=2000 {
            text.push_str(&format!("{u},{}\n", u * 2));
        }
        let thinned = thin_metrics(&text);
        let lines: Vec<&str> = thinned.lines().collect();
        assert_eq!(lines[0], "update,x");
        // 1990 rows before the tail, stride ceil(1990 / 490) = 5: rows 1, 6, ..., 1986 (398),
        // then 1991..=2000.
        assert_eq!(lines.len(), 1 + 398 + 10);
        assert!(lines.len() - 1 <= RECORD_ROWS);
        assert_eq!(lines[1], "1,2");
        assert_eq!(lines[2], "6,12");
        let tail: Vec<&str> = lines[lines.len() - 10..].to_vec();
        assert_eq!(tail[0], "1991,3982");
        assert_eq!(tail[9], "2000,4000");
        // A short file is kept whole.
        assert_eq!(thin_metrics("a\n1\n2\n"), "a\n1\n2\n");
    }

    #[test]
    fn a_record_trained_with_another_config_is_refused_naming_what_changed() {
        let dir_tmp = tempdir();
        let dir = dir_tmp.path().to_path_buf();
        let sweep = matrix_game_sweep(&dir, &one_variant(r#"set = { "train.lr" = 0.002 }"#));
        let run = &sweep.runs[0];
        let record = dir.join("record");
        std::fs::create_dir_all(&record).expect("mkdir");
        let write = |config: &ExperimentConfig| {
            std::fs::write(record.join("config.toml"), config.to_toml()).expect("write")
        };
        let wanted = wanted_config(run).expect("config");
        write(&wanted);
        same_config(run, &record).expect("the config the sweep gives");
        let mut trained = wanted.clone();
        trained.train.lr = 0.005;
        write(&trained);
        let err = format!("{:#}", same_config(run, &record).expect_err("refused"));
        assert!(
            err.contains(
                "trained with [train.lr = 0.005] where the sweep now gives [train.lr = 0.002]"
            ),
            "{err}"
        );
        // A key the run's trigger mode does not read is no difference: with the trigger always
        // deciding, the penalty and its warm-up are not read.
        let sweep = matrix_game_sweep(&dir, &one_variant(r#"set = { "trigger.mode" = "always" }"#));
        let run = &sweep.runs[0];
        let mut trained = wanted_config(run).expect("config");
        trained.trigger.penalty = 0.5;
        trained.trigger.penalty_warmup = 0.25;
        write(&trained);
        same_config(run, &record).expect("keys the trigger never reads");
        trained.train.lr = 0.005;
        write(&trained);
        same_config(run, &record).expect_err("a key it reads");
    }

    #[test]
    fn mean_and_standard_error_by_hand() {
        // (1, 2, 3, 6): mean 3, sample variance (4 + 1 + 0 + 9) / 3 = 14/3, se sqrt(14/12).
        let (mean, se) = mean_se(&[1.0, 2.0, 3.0, 6.0]);
        assert_eq!(mean, 3.0);
        assert!((se - (14.0f64 / 12.0).sqrt()).abs() < 1e-12);
        assert_eq!(mean_se(&[4.0]), (4.0, 0.0));
    }

    fn tempdir() -> tempfile::TempDir {
        tempfile::tempdir().expect("a temporary directory")
    }
}
