//! `etmapg train`: the embedded mode. The learner, the policy server and a rollout actor run in
//! one process and talk through the same interfaces the distributed mode puts on the network:
//! the actor pulls trigger-path weights by version, sends Act requests for triggered agents to
//! the policy server, and hands its rollout to the learner, which updates and publishes the next
//! version. Synchronous and on-policy, so the same seed gives the same run.

use std::path::Path;
use std::time::Instant;

use anyhow::Context;
use etmapg_actor::RolloutWorker;
use etmapg_common::config::{ExperimentConfig, TriggerMode};
use etmapg_common::env::EnvConfig;
use etmapg_common::model::TRIGGER_PATH;
use etmapg_common::rng::Rng;
use etmapg_common::trajectory::Rollout;
use etmapg_learner::policy_server::LocalPolicy;
use etmapg_learner::run_output::{MetricsRow, RunOutput};
use etmapg_learner::{Learner, PolicyServer};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

/// The final evaluation and totals, written as `summary.json`.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub env: String,
    pub algo: String,
    pub trigger_mode: String,
    pub seed: u64,
    pub eval_episodes: usize,
    pub eval_return_mean: f64,
    pub eval_return_std: f64,
    pub eval_penalised_return_mean: f64,
    pub eval_trigger_rate: f64,
    pub inter_event_mean: f64,
    pub inter_event_min: f64,
    pub inter_event_max: f64,
    /// `inter_event_histogram[k]`: gaps of `k + 1` steps in the evaluation.
    pub inter_event_histogram: Vec<u64>,
    /// `single_integrator` only: mean final `|x_i|` over agents and evaluation episodes.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eval_final_abs_x_mean: Option<f64>,
    pub env_steps: u64,
    pub updates: u64,
    pub policy_calls: u64,
    pub act_requests: u64,
    pub messages: u64,
    /// Payload bytes of the Act requests and responses during training.
    pub bytes_up: u64,
    pub bytes_down: u64,
    pub wall_s: f64,
    pub env_steps_per_s: f64,
}

/// What a caller wants to see while training runs.
pub trait Progress {
    fn update(&mut self, row: &MetricsRow, total_env_steps: u64);
    fn finish(&mut self);
}

/// A terminal progress bar (drawn only when standard error is a terminal).
pub struct ProgressBarReport(ProgressBar);

impl ProgressBarReport {
    pub fn new(total_env_steps: u64) -> Self {
        let bar = ProgressBar::new(total_env_steps);
        bar.set_style(
            ProgressStyle::with_template(
                "{elapsed_precise} [{bar:30}] {human_pos}/{human_len} env steps  {msg}",
            )
            .expect("the template is valid")
            .progress_chars("=> "),
        );
        Self(bar)
    }
}

impl Progress for ProgressBarReport {
    fn update(&mut self, row: &MetricsRow, _total: u64) {
        self.0.set_position(row.env_steps);
        self.0.set_message(format!(
            "return {:.3}  trigger rate {:.3}  {:.0} steps/s",
            row.episode_return, row.trigger_rate, row.env_steps_per_s
        ));
    }

    fn finish(&mut self) {
        self.0.finish();
    }
}

/// No progress display (tests, services).
pub struct Quiet;

impl Progress for Quiet {
    fn update(&mut self, _row: &MetricsRow, _total: u64) {}
    fn finish(&mut self) {}
}

/// Trains `config` in-process, writing the run into `out`.
pub fn train(
    config: &ExperimentConfig,
    out: &Path,
    progress: &mut dyn Progress,
) -> anyhow::Result<Summary> {
    let started = Instant::now();
    let mut run = RunOutput::create(out, config)?;
    let seed = config.train.seed;
    let mut learner = Learner::new(config)?;
    let env_spec = learner.env_spec().clone();
    let mut server = PolicyServer::new(config, &env_spec, seed)?;
    let mut worker = RolloutWorker::new(
        config,
        config.train.num_envs,
        Rng::stream(seed, 10).next_u64(),
    )?;
    publish(&learner, &mut server, &mut worker)?;

    let num_updates = config.num_updates();
    let total_env_steps = num_updates * config.batch_env_steps() as u64;
    let mut totals = Counts::default();
    let mut last_return = (f64::NAN, f64::NAN);
    for update in 1..=num_updates {
        let update_started = Instant::now();
        let rollout = worker.collect(
            config.train.rollout_len,
            &mut LocalPolicy {
                server: &mut server,
                session: 0,
            },
        )?;
        let stats = learner.update(&rollout)?;
        publish(&learner, &mut server, &mut worker)?;

        let counts = Counts::of(&rollout, config.trigger.mode);
        totals.add(&counts);
        if !rollout.episodes.is_empty() {
            let n = rollout.episodes.len() as f64;
            last_return = (
                rollout.episodes.iter().map(|e| e.env_return).sum::<f64>() / n,
                rollout
                    .episodes
                    .iter()
                    .map(|e| e.penalised_return)
                    .sum::<f64>()
                    / n,
            );
        }
        let gaps = GapStats::of(&rollout.inter_event_steps);
        let row = MetricsRow {
            update,
            env_steps: learner.env_steps(),
            episode_return: last_return.0,
            penalised_return: last_return.1,
            episodes: rollout.episodes.len() as u64,
            trigger_rate: rollout.events() as f64 / rollout.agent_steps() as f64,
            policy_calls: counts.policy_calls,
            act_requests: counts.act_requests,
            messages: counts.messages,
            bytes_up: counts.bytes_up,
            bytes_down: counts.bytes_down,
            inter_event_mean: gaps.mean,
            inter_event_min: gaps.min,
            inter_event_max: gaps.max,
            policy_loss: stats.losses.policy_loss,
            value_loss: stats.losses.value_loss,
            action_entropy: stats.losses.action_entropy,
            trigger_entropy: stats.losses.trigger_entropy,
            approx_kl: stats.losses.approx_kl,
            clipfrac: stats.losses.clipfrac,
            explained_variance: stats.explained_variance,
            grad_norm: stats.losses.grad_norm,
            lr: stats.lr,
            policy_lag: stats.policy_lag,
            policy_version: learner.policy_version(),
            env_steps_per_s: rollout.env_steps() as f64 / update_started.elapsed().as_secs_f64(),
            wall_s: started.elapsed().as_secs_f64(),
        };
        progress.update(&row, total_env_steps);
        run.log(row)?;
        let every = config.train.checkpoint_every as u64;
        if every > 0 && update % every == 0 {
            learner
                .save_checkpoint(&run.checkpoint_dir())
                .context("writing a checkpoint")?;
        }
    }
    learner
        .save_checkpoint(&run.checkpoint_dir())
        .context("writing the final checkpoint")?;
    progress.finish();
    let train_wall = started.elapsed().as_secs_f64();

    let evaluation = evaluate(config, &mut server, &learner)?;
    let summary = Summary {
        env: config.env.name().to_string(),
        algo: format!("{:?}", config.algo.name).to_lowercase(),
        trigger_mode: format!("{:?}", config.trigger.mode).to_lowercase(),
        seed,
        eval_episodes: config.train.eval_episodes,
        eval_return_mean: evaluation.return_mean,
        eval_return_std: evaluation.return_std,
        eval_penalised_return_mean: evaluation.penalised_return_mean,
        eval_trigger_rate: evaluation.trigger_rate,
        inter_event_mean: evaluation.gaps.mean,
        inter_event_min: evaluation.gaps.min,
        inter_event_max: evaluation.gaps.max,
        inter_event_histogram: evaluation.gaps.histogram,
        eval_final_abs_x_mean: evaluation.final_abs_x_mean,
        env_steps: learner.env_steps(),
        updates: learner.updates(),
        policy_calls: totals.policy_calls,
        act_requests: totals.act_requests,
        messages: totals.messages,
        bytes_up: totals.bytes_up,
        bytes_down: totals.bytes_down,
        wall_s: train_wall,
        env_steps_per_s: learner.env_steps() as f64 / train_wall,
    };
    run.finish(&summary)?;
    Ok(summary)
}

/// Sends the learner's current weights to the policy server (all) and the actor (trigger path).
fn publish(
    learner: &Learner,
    server: &mut PolicyServer,
    worker: &mut RolloutWorker,
) -> anyhow::Result<()> {
    let version = learner.policy_version();
    server.set_weights(version, &learner.weights(&[])?)?;
    worker.set_weights(version, &learner.weights(&TRIGGER_PATH)?)
}

/// Calls, messages and bytes of one rollout, or of a whole run.
#[derive(Default)]
struct Counts {
    policy_calls: u64,
    act_requests: u64,
    messages: u64,
    bytes_up: u64,
    bytes_down: u64,
}

impl Counts {
    fn of(rollout: &Rollout, mode: TriggerMode) -> Self {
        let events = rollout.events() as u64;
        let recipients = rollout.n_agents.saturating_sub(1) as u64;
        Self {
            policy_calls: events,
            act_requests: rollout.act_requests,
            bytes_up: rollout.act_bytes_up,
            bytes_down: rollout.act_bytes_down,
            messages: if mode == TriggerMode::Attention {
                events * recipients
            } else {
                0
            },
        }
    }

    fn add(&mut self, other: &Counts) {
        self.policy_calls += other.policy_calls;
        self.act_requests += other.act_requests;
        self.messages += other.messages;
        self.bytes_up += other.bytes_up;
        self.bytes_down += other.bytes_down;
    }
}

/// Inter-event times: mean, min, max (NaN when there are none) and a histogram.
struct GapStats {
    mean: f64,
    min: f64,
    max: f64,
    histogram: Vec<u64>,
}

impl GapStats {
    fn of(gaps: &[u32]) -> Self {
        if gaps.is_empty() {
            return Self {
                mean: f64::NAN,
                min: f64::NAN,
                max: f64::NAN,
                histogram: Vec::new(),
            };
        }
        let max = *gaps.iter().max().expect("not empty");
        let mut histogram = vec![0u64; max as usize];
        for &g in gaps {
            histogram[g as usize - 1] += 1;
        }
        Self {
            mean: gaps.iter().map(|&g| f64::from(g)).sum::<f64>() / gaps.len() as f64,
            min: f64::from(*gaps.iter().min().expect("not empty")),
            max: f64::from(max),
            histogram,
        }
    }
}

struct Evaluation {
    return_mean: f64,
    return_std: f64,
    penalised_return_mean: f64,
    trigger_rate: f64,
    gaps: GapStats,
    final_abs_x_mean: Option<f64>,
}

/// Runs the final policy (stochastic, as trained) on fresh instances until `eval_episodes`
/// episodes have ended; the first `eval_episodes` of them are reported.
fn evaluate(
    config: &ExperimentConfig,
    server: &mut PolicyServer,
    learner: &Learner,
) -> anyhow::Result<Evaluation> {
    let wanted = config.train.eval_episodes;
    let num_envs = config.train.num_envs.min(wanted).max(1);
    let mut worker = RolloutWorker::new(
        config,
        num_envs,
        Rng::stream(config.train.seed, 11).next_u64(),
    )?;
    worker.set_weights(learner.policy_version(), &learner.weights(&TRIGGER_PATH)?)?;
    let episode_len = worker.env_spec().max_steps;
    let (obs_dim, n_agents) = (worker.env_spec().obs_dim, worker.env_spec().n_agents);
    let mut episodes = Vec::new();
    let mut gaps = Vec::new();
    let mut final_abs_x = Vec::new();
    while episodes.len() < wanted {
        let rollout = worker.collect(episode_len, &mut LocalPolicy { server, session: 1 })?;
        episodes.extend(rollout.episodes.iter().copied());
        gaps.extend_from_slice(&rollout.inter_event_steps);
        if let EnvConfig::SingleIntegrator(c) = &config.env {
            for state in &rollout.finals {
                final_abs_x
                    .extend((0..n_agents).map(|i| f64::from(state.obs[i * obs_dim].abs()) * c.x0));
            }
        }
    }
    server.end_session(1);
    episodes.truncate(wanted);
    let n = episodes.len() as f64;
    let mean = episodes.iter().map(|e| e.env_return).sum::<f64>() / n;
    let var = episodes
        .iter()
        .map(|e| (e.env_return - mean).powi(2))
        .sum::<f64>()
        / n;
    Ok(Evaluation {
        return_mean: mean,
        return_std: var.sqrt(),
        penalised_return_mean: episodes.iter().map(|e| e.penalised_return).sum::<f64>() / n,
        trigger_rate: episodes.iter().map(|e| e.trigger_rate).sum::<f64>() / n,
        gaps: GapStats::of(&gaps),
        final_abs_x_mean: (!final_abs_x.is_empty())
            .then(|| final_abs_x.iter().sum::<f64>() / final_abs_x.len() as f64),
    })
}
