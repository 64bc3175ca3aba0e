//! The scheduler's loop, and the driver of one run of an experiment: publishes weights, waits for a full batch of rollouts from
//! the actor sessions, updates, logs, checkpoints, and at the end evaluates the final policy and
//! writes `summary.json`. The same code runs the embedded `etmapg train` and the learner service.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Instant;

use anyhow::Context;
use etmapg_common::config::ExperimentConfig;
use etmapg_common::model::TRIGGER_PATH;
use etmapg_common::trajectory::Rollout;
use etmapg_proto as proto;
use etmapg_proto::wire::weights_to_wire;

use crate::Learner;
use crate::active_run::ActiveRun;
use crate::checkpoint::{ActorState, load_actor_state};
use crate::hub::{Hub, Outcome, Progress};
use crate::metrics::MetricsRow;
use crate::policy_server::PolicyServer;
use crate::run::{Counts, Deciding, GapStats, Summary, final_evaluation};
use crate::run_output::RunOutput;

/// Runs experiments until shutdown: the scheduler's loop, on a thread of its own. The hub says
/// which run is next (while fewer than `HubOptions::max_concurrent_runs` are in progress) and
/// records how each ended; each run is driven on a thread of its own. On shutdown the loop
/// returns once every run in progress has checkpointed.
pub fn run_scheduler(hub: &Arc<Hub>) {
    std::thread::scope(|scope| {
        while let Some((id, run)) = hub.next_runnable() {
            let spawned = std::thread::Builder::new()
                .name(format!("run-{id}-{run}"))
                .spawn_scoped(scope, {
                    let id = id.clone();
                    move || {
                        let outcome = drive(hub, &id, run);
                        hub.end_run(&id, run, outcome);
                    }
                });
            if let Err(err) = spawned {
                let err = anyhow::Error::from(err).context("starting the run's thread");
                hub.end_run(&id, run, Outcome::Failed(err));
            }
        }
    });
}

/// Runs run `run` of experiment `id` to its end.
pub fn drive(hub: &Arc<Hub>, id: &str, run: u32) -> Outcome {
    let mut active = None;
    // A panic inside the run fails this experiment, with its message, and no other: the run is
    // closed to actors below and the scheduler goes on with the next experiment.
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        drive_run(hub, id, run, &mut active)
    }))
    .unwrap_or_else(|panic| {
        let message = panic
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| panic.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "no message".into());
        Err(anyhow::anyhow!("the run panicked: {message}"))
    })
    .unwrap_or_else(Outcome::Failed);
    if let Some(active) = active {
        end(hub, &active);
    }
    outcome
}

/// Closes the run to actors: the weights streams end and sessions are told to register again.
fn end(hub: &Hub, active: &ActiveRun) {
    active.ended.store(true, Ordering::SeqCst);
    active.weights.send_replace(None);
    active.sessions_lock().clear();
    hub.close_run(active);
}

fn drive_run(
    hub: &Arc<Hub>,
    id: &str,
    run: u32,
    active_slot: &mut Option<Arc<ActiveRun>>,
) -> anyhow::Result<Outcome> {
    let started = Instant::now();
    let record = hub.record(id).context("unknown experiment")?;
    let mut config = ExperimentConfig::load(&record.config_toml, &[])
        .map_err(|e| anyhow::anyhow!("the stored config: {e}"))?;
    let seed = record.seeds[run as usize];
    config.train.seed = seed;
    let dir = record.run_dirs[run as usize].clone();
    let checkpoints = dir.join("checkpoints");
    // The actor's state at the checkpoint goes with every checkpoint written until the next
    // batch brings a newer one.
    let mut actor_state: Option<ActorState> = None;
    let (mut learner, mut out) = if checkpoints.join("state.json").exists() {
        let learner = Learner::load_checkpoint(&checkpoints).context("resuming the checkpoint")?;
        let out = RunOutput::resume(&dir, learner.updates())?;
        actor_state = load_actor_state(&checkpoints).context("reading the actor's state")?;
        tracing::info!(
            experiment = id,
            run,
            updates = learner.updates(),
            actor_state = actor_state.is_some(),
            "resuming"
        );
        (learner, out)
    } else {
        // A run that stopped before its first checkpoint starts again.
        let _ = std::fs::remove_file(dir.join("metrics.csv"));
        (Learner::new(&config)?, RunOutput::create(&dir, &config)?)
    };
    let policy = PolicyServer::new(&config, learner.env_spec(), seed)?;
    let active = Arc::new(ActiveRun::new(id, run, seed, &config, policy));
    *active
        .actor_resume
        .lock()
        .unwrap_or_else(|p| p.into_inner()) = actor_state.clone();
    *active_slot = Some(active.clone());
    publish(&learner, &active, false)?;

    let mut totals = Counts::default();
    let mut last_return = (f64::NAN, f64::NAN, f64::NAN);
    for row in out.rows() {
        totals.add(&Counts {
            policy_calls: row.policy_calls,
            act_requests: row.act_requests,
            messages: row.messages,
            bytes_up: row.bytes_up,
            bytes_down: row.bytes_down,
        });
        if row.episode_return.is_finite() {
            last_return = (row.episode_return, row.penalised_return, row.trigger_rate);
        }
    }
    {
        let mut counters = active.counters_lock();
        counters.agent_steps = learner.env_steps() * active.env_spec.n_agents as u64;
        counters.max_policy_lag = out.rows().iter().map(|r| r.policy_lag).max().unwrap_or(0);
    }
    let progress = |learner: &Learner, last: (f64, f64, f64), totals: &Counts| {
        let mut accounting = *active.counters_lock();
        accounting.policy_calls = totals.policy_calls;
        accounting.act_requests = totals.act_requests;
        accounting.messages = totals.messages;
        accounting.bytes_up = totals.bytes_up;
        accounting.bytes_down = totals.bytes_down;
        Progress {
            env_steps: learner.env_steps(),
            updates: learner.updates(),
            policy_version: learner.policy_version(),
            latest_return: last.0,
            latest_trigger_rate: last.2,
            accounting,
        }
    };
    hub.report(id, run, progress(&learner, last_return, &totals), None);
    if !hub.open_run(active.clone()) {
        return Ok(Outcome::Cancelled);
    }

    let num_updates = config.num_updates();
    let every = config.train.checkpoint_every as u64;
    let comm = etmapg_common::comm::Neighbours::of(&config);
    let mut last_update_end = Instant::now();
    let wall_before = out.rows().last().map_or(0.0, |r| r.wall_s);
    // Collecting ahead (`train.collect_ahead`), a new version is published when the next batch
    // has filled, just before the update that trains it, not when the update that made it ends:
    // an actor's rollout collected meanwhile is then answered by the version it started from,
    // from its first step to its last, so one actor gives the same bits run to run.
    let publish_later = config.train.collect_ahead > 0;
    let mut unpublished = false;
    while learner.updates() < num_updates {
        let Some(rollouts) = wait_for_batch(hub, &active) else {
            learner
                .save_checkpoint(&checkpoints, actor_state.as_ref())
                .context("writing the checkpoint")?;
            return Ok(if active.cancel.load(Ordering::SeqCst) {
                Outcome::Cancelled
            } else {
                Outcome::Shutdown
            });
        };
        // Saved by the embedded actor after collecting the batch's one rollout and before
        // uploading it, so nothing has changed it since. An actor collecting ahead is already
        // stepping the next rollout: a checkpoint keeps no actor state, and a resumed run's
        // actor starts from fresh environments.
        let saved = active
            .actor_saved
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .take();
        actor_state = saved.filter(|saved| {
            config.train.collect_ahead == 0
                && rollouts.len() == 1
                && saved.policy_version == learner.policy_version()
        });
        if unpublished {
            publish(&learner, &active, true)?;
            unpublished = false;
        }
        let accepted = rollouts.len() as u64;
        // Counted per actor's rollout: each sent its own Act requests.
        let mut counts = Counts::default();
        for rollout in &rollouts {
            counts.add(&Counts::of(rollout, config.trigger.mode, comm.as_ref()));
        }
        let rollout = Rollout::concat_envs(rollouts);
        let stats = learner.update(&rollout)?;
        if learner.updates() < num_updates {
            if publish_later {
                unpublished = true;
            } else {
                publish(&learner, &active, false)?;
            }
        } else {
            // The last update: actors stop here, so nothing is sampled that no update will use.
            end(hub, &active);
        }

        totals.add(&counts);
        if !rollout.episodes.is_empty() {
            let n = rollout.episodes.len() as f64;
            let mean = |f: fn(&etmapg_common::trajectory::EpisodeStats) -> f64| {
                rollout.episodes.iter().map(f).sum::<f64>() / n
            };
            last_return = (
                mean(|e| e.env_return),
                rollout
                    .episodes
                    .iter()
                    .map(|e| e.penalised_return(stats.penalty))
                    .sum::<f64>()
                    / n,
                rollout.events() as f64 / rollout.agent_steps() as f64,
            );
        }
        {
            let mut counters = active.counters_lock();
            counters.rollouts_accepted += accepted;
            counters.agent_steps += rollout.agent_steps() as u64;
            counters.max_policy_lag = counters.max_policy_lag.max(stats.policy_lag);
        }
        let gaps = GapStats::of(&rollout.inter_event_steps);
        let row = MetricsRow {
            update: learner.updates(),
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
            value_grad_norm: stats.losses.value_grad_norm,
            lr: stats.lr,
            policy_lag: stats.policy_lag,
            policy_version: learner.policy_version(),
            env_steps_per_s: rollout.env_steps() as f64 / last_update_end.elapsed().as_secs_f64(),
            wall_s: wall_before + started.elapsed().as_secs_f64(),
        };
        last_update_end = Instant::now();
        out.log(row.clone())?;
        hub.report(
            id,
            run,
            progress(&learner, last_return, &totals),
            Some(&row),
        );
        if every > 0 && learner.updates() % every == 0 {
            learner
                .save_checkpoint(&checkpoints, actor_state.as_ref())
                .context("writing a checkpoint")?;
        }
    }
    learner
        .save_checkpoint(&checkpoints, actor_state.as_ref())
        .context("writing the final checkpoint")?;
    let train_wall = wall_before + started.elapsed().as_secs_f64();
    end(hub, &active);

    let evaluation = final_evaluation(&config, &learner, Deciding::AsTrained)?;
    let summary = Summary {
        env: config.env.name().to_string(),
        algo: format!("{:?}", config.algo.name).to_lowercase(),
        trigger_mode: format!("{:?}", config.trigger.mode).to_lowercase(),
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
    // The trace first: summary.json last says the run is whole.
    std::fs::write(
        out.dir().join("eval_trace.json"),
        serde_json::to_vec(&evaluation.trace)?,
    )
    .context("writing eval_trace.json")?;
    out.finish(&summary)?;
    hub.report(id, run, progress(&learner, last_return, &totals), None);
    Ok(Outcome::Finished(Box::new(summary)))
}

/// Waits until the first waiting batch is full and takes it; `None` on cancellation or
/// shutdown (both wake the wait). Silent sessions are closed while waiting: the wait ends, at
/// the latest, when the next session would expire.
fn wait_for_batch(hub: &Hub, active: &ActiveRun) -> Option<Vec<Rollout>> {
    let needed = active.config.batch_env_steps();
    let timeout = hub.options().session_timeout;
    loop {
        let wait = active.until_next_expiry(timeout);
        let mut batch = active.batch_lock();
        if active.cancel.load(Ordering::SeqCst) || hub.is_shutting_down() {
            return None;
        }
        if let Some(rollouts) = batch.take_full(needed) {
            batch.updating = true;
            return Some(rollouts);
        }
        let (batch, _) = active
            .batch_ready
            .wait_timeout(batch, wait)
            .unwrap_or_else(|p| p.into_inner());
        drop(batch);
        active.reap(timeout);
    }
}

/// Installs the learner's weights in the policy server (all of them) and offers the trigger path
/// to actors; the first waiting batch now trains this version. The batch learns the version
/// first: a rollout whose last steps the new weights answered can then never reach the learner
/// before it knows the version (an upload is refused if it claims a version the learner has not
/// published). `updating`: whether the update of the next batch has already begun (a version
/// published when that batch filled).
fn publish(learner: &Learner, active: &ActiveRun, updating: bool) -> anyhow::Result<()> {
    let version = learner.policy_version();
    {
        let mut batch = active.batch_lock();
        batch.version = version;
        batch.updating = updating;
    }
    active
        .policy
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .set_weights(version, &learner.weights(&[])?)?;
    let trigger: proto::Weights = weights_to_wire(version, &learner.weights(&TRIGGER_PATH)?);
    active.weights.send_replace(Some(Arc::new(trigger)));
    Ok(())
}
