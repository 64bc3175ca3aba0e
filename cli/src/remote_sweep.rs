//! `etmapg sweep SWEEP.toml --learner URL`: a sweep trained by a running learner instead of
//! local processes. Every unfinished run is submitted as an experiment of its one seed (the
//! learner queues them and its actors train them one after another); the sweep then follows
//! each to its end and writes the same run directory a local run leaves: `config.toml`,
//! `metrics.csv` (from the experiment's metrics stream) and `summary.json` (from the finished
//! experiment), the summary last. `experiment.json` in the run directory names the learner and
//! the experiment, so a sweep stopped while the learner trains picks its experiments up again
//! instead of submitting them twice.

use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::Context;
use etmapg_common::config::ExperimentConfig;
use etmapg_learner::metrics::{MetricsRow, metrics_csv};
use etmapg_learner::run::Summary;
use etmapg_proto::{self as proto, ExperimentState, watch_event::Event};
use serde::{Deserialize, Serialize};

use crate::client;
use crate::sweep::{Run, Sweep, none_failed};

/// How long the learner may stay unreachable while a run is followed before the sweep gives up
/// (a learner restarting resumes its experiments; the sweep waits for it).
const UNREACHABLE_FOR: Duration = Duration::from_secs(600);

/// What a run directory says of the experiment that trains it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Submitted {
    learner: String,
    id: String,
}

const SUBMITTED: &str = "experiment.json";

/// Trains `sweep`'s unfinished runs on the learner at `url`; `progress` hears of each finished
/// run, in the order the learner finishes them.
pub fn train(
    sweep: &Sweep,
    url: &str,
    token: Option<&str>,
    progress: &dyn Fn(&Run, &anyhow::Result<Summary>),
) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let pending = sweep.pending()?;
    // Everything is queued first, so that the learner trains the runs back to back.
    let mut followed = Vec::new();
    for run in pending {
        let id = runtime.block_on(submit(run, url, token))?;
        followed.push((run, id));
    }
    let mut failures = Vec::new();
    for (run, id) in followed {
        let result = runtime
            .block_on(follow(run, url, token, &id))
            .and_then(|summary| sweep.record(run).map(|()| summary));
        progress(run, &result);
        if let Err(err) = result {
            failures.push(format!("{} ({id}): {err:#}", run.dir.display()));
        }
    }
    none_failed(failures)
}

/// The experiment that trains `run`: the one its directory names, if this learner still has it
/// queued, running or done; else a new one, submitted with the run's resolved config.
async fn submit(run: &Run, url: &str, token: Option<&str>) -> anyhow::Result<String> {
    let mut client = client::client(url, token)?;
    let submitted_path = run.dir.join(SUBMITTED);
    if let Ok(text) = std::fs::read(&submitted_path)
        && let Ok(submitted) = serde_json::from_slice::<Submitted>(&text)
        && submitted.learner == url
        && let Ok(experiment) = client::unary(client.get(proto::ExperimentRef {
            id: submitted.id.clone(),
        }))
        .await
        && matches!(
            experiment.state(),
            ExperimentState::Queued | ExperimentState::Running | ExperimentState::Done
        )
    {
        return Ok(submitted.id);
    }
    let text = std::fs::read_to_string(&run.config)
        .with_context(|| format!("reading {}", run.config.display()))?;
    let config = ExperimentConfig::load(&text, &run.overrides)
        .map_err(|err| anyhow::anyhow!("{}: {err}", run.config.display()))?;
    if run.dir.exists() {
        std::fs::remove_dir_all(&run.dir)
            .with_context(|| format!("removing the unfinished run {}", run.dir.display()))?;
    }
    std::fs::create_dir_all(&run.dir).with_context(|| format!("creating {}", run.dir.display()))?;
    std::fs::write(run.dir.join("config.toml"), config.to_toml())?;
    let response = client::unary(client.submit(proto::SubmitRequest {
        config_toml: config.to_toml(),
        seeds: vec![config.train.seed],
    }))
    .await
    .with_context(|| format!("submitting {}", run.dir.display()))?;
    let submitted = Submitted {
        learner: url.to_string(),
        id: response.id.clone(),
    };
    std::fs::write(&submitted_path, serde_json::to_vec_pretty(&submitted)?)?;
    Ok(response.id)
}

/// Follows experiment `id` to its end, through learner restarts; on success writes the run's
/// `metrics.csv` and then its `summary.json`.
async fn follow(run: &Run, url: &str, token: Option<&str>, id: &str) -> anyhow::Result<Summary> {
    let mut unreachable_since: Option<Instant> = None;
    loop {
        let retry = match watch_once(url, token, id).await {
            Ok(Watched::Ended(experiment, rows)) => return finish(&run.dir, &experiment, &rows),
            // It was reachable: the time it may stay away starts again.
            Ok(Watched::Cut) => {
                unreachable_since = None;
                tokio::time::sleep(Duration::from_secs(2)).await;
                continue;
            }
            Err(WatchError::Transport(err)) => err,
            Err(WatchError::Refused(err)) => return Err(err),
        };
        let since = *unreachable_since.get_or_insert_with(Instant::now);
        if since.elapsed() >= UNREACHABLE_FOR {
            return Err(retry.context(format!(
                "the learner was unreachable for {UNREACHABLE_FOR:?}"
            )));
        }
        tokio::time::sleep(Duration::from_secs(2)).await;
    }
}

enum Watched {
    /// The experiment as it ended, and its run's metrics rows.
    Ended(Box<proto::Experiment>, Vec<MetricsRow>),
    /// The stream ended before the experiment did (the learner went away).
    Cut,
}

enum WatchError {
    /// The learner could not be reached (worth trying again).
    Transport(anyhow::Error),
    /// The learner answered with a refusal (not).
    Refused(anyhow::Error),
}

/// One watch of experiment `id`: the learner replays the current run's rows first, so every
/// watch sees the whole run.
async fn watch_once(url: &str, token: Option<&str>, id: &str) -> Result<Watched, WatchError> {
    let split = |status: tonic::Status| {
        let unreachable = status.code() == tonic::Code::Unavailable;
        let err = client::explain(status);
        if unreachable {
            WatchError::Transport(err)
        } else {
            WatchError::Refused(err)
        }
    };
    let mut client = client::client(url, token).map_err(WatchError::Refused)?;
    let mut events = client
        .watch_metrics(proto::ExperimentRef { id: id.into() })
        .await
        .map_err(split)?
        .into_inner();
    let mut rows = Vec::new();
    let mut last = None;
    loop {
        match events.message().await {
            Ok(Some(event)) => match event.event {
                Some(Event::Experiment(e)) => last = Some(e),
                Some(Event::Metrics(row)) => rows.push(MetricsRow::from_wire(&row)),
                None => {}
            },
            Ok(None) => break,
            // A learner that goes away mid-stream: the stream breaks, it is not a refusal.
            Err(status) if status.code() == tonic::Code::Unknown => return Ok(Watched::Cut),
            Err(status) => return Err(split(status)),
        }
    }
    match last {
        Some(e) if ended(&e) => Ok(Watched::Ended(Box::new(e), rows)),
        _ => Ok(Watched::Cut),
    }
}

fn ended(e: &proto::Experiment) -> bool {
    matches!(
        e.state(),
        ExperimentState::Done | ExperimentState::Failed | ExperimentState::Cancelled
    )
}

/// Writes a finished experiment's run directory (the summary last: its presence says the run
/// is whole), or says why it did not finish.
fn finish(dir: &Path, e: &proto::Experiment, rows: &[MetricsRow]) -> anyhow::Result<Summary> {
    match e.state() {
        ExperimentState::Done => {}
        ExperimentState::Failed => anyhow::bail!("the experiment failed: {}", e.error),
        _ => anyhow::bail!("the experiment was {}", client::state_name(e)),
    }
    let text = e
        .summaries
        .first()
        .context("the learner sent no summary for the finished run")?;
    let summary: Summary = serde_json::from_str(text).context("parsing the learner's summary")?;
    std::fs::write(dir.join("metrics.csv"), metrics_csv(rows))?;
    std::fs::write(
        dir.join("summary.json"),
        serde_json::to_vec_pretty(&summary)?,
    )?;
    Ok(summary)
}
