//! `etmapg eval RUN_DIR`: evaluates a run's final checkpoint again. With the run's own seed and
//! episode count (the defaults) it repeats the final evaluation of `summary.json` exactly; with
//! `--seed` and `--episodes` it draws other episodes, and `--set env.KEY=VALUE` evaluates the
//! same policy on a changed environment (more agents, say) where the model's inputs allow it;
//! `--set trigger.comm_graph=...` (and its `comm_radius`, `comm_k`) an AET policy on another
//! communication graph, which its weights do not depend on (`none`: how much the policy depends
//! on the others' messages); `--set trigger.fire_floor=...` a learned trigger at another floor on
//! its firing probability.
//! `--every-step` lets every agent decide at every step, the trigger not consulted: the return
//! the trained action policy reaches without holding, beside the one its trigger reaches.

use std::path::Path;

use anyhow::Context;
use etmapg_common::config::ExperimentConfig;
use etmapg_learner::Learner;
use etmapg_learner::run::{Deciding, Motion, final_evaluation};
use serde::Serialize;

/// What `etmapg eval` prints: the evaluation's statistics, named as in `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalReport {
    pub run: String,
    pub policy_version: u64,
    pub seed: u64,
    pub eval_episodes: usize,
    pub eval_return_mean: f64,
    pub eval_return_std: f64,
    pub eval_return_se: f64,
    pub eval_penalised_return_mean: f64,
    pub eval_trigger_rate: f64,
    pub inter_event_mean: f64,
    pub inter_event_min: f64,
    pub inter_event_max: f64,
    pub inter_event_histogram: Vec<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eval_final_abs_x_mean: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eval_motion: Option<Motion>,
    /// The `--set` changes the evaluation ran under (none: the run's environment and graph).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub overrides: Vec<String>,
    /// Whether every agent decided at every step (`--every-step`; absent: as trained).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub every_step: bool,
}

/// The keys of AET's communication graph, which `etmapg eval --set` may change: a graph is built
/// at every step from the observations, and no weight depends on it.
pub const GRAPH_KEYS: [&str; 3] = [
    "trigger.comm_graph",
    "trigger.comm_radius",
    "trigger.comm_k",
];

/// The key and value of `--set KEY=VALUE`, trimmed.
fn key_value(pair: &str) -> Option<(&str, &str)> {
    pair.split_once('=')
        .map(|(key, value)| (key.trim(), value.trim()))
}

/// Whether `--set KEY=VALUE` sets one of [`GRAPH_KEYS`].
fn sets_graph(pair: &str) -> bool {
    key_value(pair).is_some_and(|(key, _)| GRAPH_KEYS.contains(&key))
}

/// The floor on a learned trigger's firing probability, which `etmapg eval --set` may change:
/// it is part of the trigger's distribution, not of its weights, so evaluating a policy at
/// another floor measures what its trigger's holds cost where they are near certain.
pub const FLOOR_KEY: &str = "trigger.fire_floor";

/// Whether `--set KEY=VALUE` is one an evaluation may change ([`GRAPH_KEYS`], [`FLOOR_KEY`] or
/// an `env.` key).
fn may_set(pair: &str) -> bool {
    pair.starts_with("env.")
        || sets_graph(pair)
        || key_value(pair).is_some_and(|(key, _)| key == FLOOR_KEY)
}

/// [`eval_run`]'s report and the trace of its first episodes.
pub type Evaluated = (EvalReport, etmapg_learner::run::EvalTrace);

/// Evaluates the checkpoint of `run` (`run/checkpoints`) on `episodes` episodes (default: the
/// run's `train.eval_episodes`) seeded from `seed` (default: the run's `train.seed`), in the
/// run's environment, communication graph and trigger floor changed by `overrides`
/// (`env.KEY=VALUE`, one of [`GRAPH_KEYS`] or [`FLOOR_KEY`]; nothing else may change), its agents
/// deciding as `deciding` says.
pub fn eval_run(
    run: &Path,
    episodes: Option<usize>,
    seed: Option<u64>,
    overrides: &[String],
    deciding: Deciding,
) -> anyhow::Result<Evaluated> {
    let checkpoints = run.join("checkpoints");
    anyhow::ensure!(
        checkpoints.join("state.json").exists(),
        "{} has no checkpoint (checkpoints/state.json)",
        run.display()
    );
    let learner = Learner::load_checkpoint(&checkpoints)
        .with_context(|| format!("loading the checkpoint of {}", run.display()))?;
    let mut config: ExperimentConfig = learner.config().clone();
    if !overrides.is_empty() {
        if let Some(other) = overrides.iter().find(|o| !may_set(o)) {
            anyhow::bail!(
                "--set {other}: an evaluation changes only the environment (env.KEY=VALUE), AET's \
                 graph ({}) and the trigger's {FLOOR_KEY}; the policy is the checkpoint's",
                GRAPH_KEYS.join(", ")
            );
        }
        let run_graph = toml::Value::try_from(config.trigger.comm_graph)?;
        let other_graph = overrides.iter().any(|o| {
            key_value(o).is_some_and(|(key, value)| {
                key == GRAPH_KEYS[0] && Some(value.trim_matches('"')) != run_graph.as_str()
            })
        });
        if other_graph {
            // The run's graph parameter goes with its graph (the new one's gets its default
            // unless set).
            config.trigger.comm_radius = None;
            config.trigger.comm_k = None;
        }
        config = ExperimentConfig::load(&config.to_toml(), overrides)
            .map_err(|err| anyhow::anyhow!("--set: {err}"))?;
    }
    if let Some(episodes) = episodes {
        anyhow::ensure!(episodes > 0, "--episodes: at least 1");
        config.train.eval_episodes = episodes;
    }
    if let Some(seed) = seed {
        config.train.seed = seed;
    }
    let seed = config.train.seed;
    let evaluation = final_evaluation(&config, &learner, deciding).map_err(|err| {
        if !overrides.iter().any(|o| o.starts_with("env.")) {
            err
        } else {
            err.context(format!(
                "the trained policy does not fit the environment as --set {} changes it: one of \
                 its inputs changes shape with it (the observation, or the agent id one-hot \
                 unless the run had model.agent_id = false)",
                overrides.join(" --set ")
            ))
        }
    })?;
    let report = EvalReport {
        run: run.display().to_string(),
        policy_version: learner.policy_version(),
        seed,
        eval_episodes: config.train.eval_episodes,
        eval_return_mean: evaluation.return_mean,
        eval_return_std: evaluation.return_std,
        eval_return_se: evaluation.return_se,
        eval_penalised_return_mean: evaluation.penalised_return_mean,
        eval_trigger_rate: evaluation.trigger_rate,
        inter_event_mean: evaluation.gaps.mean,
        inter_event_min: evaluation.gaps.min,
        inter_event_max: evaluation.gaps.max,
        inter_event_histogram: evaluation.gaps.histogram,
        eval_final_abs_x_mean: evaluation.final_abs_x_mean,
        eval_motion: evaluation.motion,
        overrides: overrides.to_vec(),
        every_step: deciding == Deciding::EveryStep,
    };
    Ok((report, evaluation.trace))
}
