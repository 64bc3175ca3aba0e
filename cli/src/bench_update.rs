//! `etmapg bench update CONFIG`: the learner's costs per env step measured apart, what the
//! capacity of one learner is modelled from (docs/BENCHMARKS.md). The loop of `etmapg train`
//! without its gRPC plumbing, on one thread: the worker collects a batch, answered by the policy
//! server in-process, and the learner updates on it and publishes; the collection (environments,
//! triggers and the policy server's forward passes) and the update (with the publication of the
//! new weights) are timed separately. The updates are those of `etmapg train` with the same
//! config (the report's last losses say so).

use std::time::Instant;

use etmapg_common::config::ExperimentConfig;
use etmapg_common::model::TRIGGER_PATH;
use etmapg_common::rng::Rng;
use etmapg_common::worker::RolloutWorker;
use etmapg_learner::Learner;
use etmapg_learner::policy_server::{LocalPolicy, PolicyServer};
use serde::Serialize;

/// What `etmapg bench update` prints, one JSON object.
#[derive(Debug, Clone, Serialize)]
pub struct UpdateBenchReport {
    pub env: String,
    pub trigger_mode: String,
    pub update_threads: usize,
    pub updates: u64,
    pub batch_env_steps: u64,
    /// Seconds of collection and of updates (with publication), each summed over the updates.
    pub collect_s: f64,
    pub update_s: f64,
    /// Microseconds per env step of each.
    pub collect_us_per_env_step: f64,
    pub update_us_per_env_step: f64,
    /// Env steps per second the update absorbs when it does nothing else.
    pub update_env_steps_per_s: f64,
    /// Policy-server decisions per env step (the trigger rate times the agents).
    pub decisions_per_env_step: f64,
    /// The last update's policy and value losses: `etmapg train`'s at update `updates` with the
    /// same config.
    pub last_policy_loss: f64,
    pub last_value_loss: f64,
}

/// Collects and updates `updates` batches of `config`, timing both.
pub fn bench_update(config: &ExperimentConfig, updates: u64) -> anyhow::Result<UpdateBenchReport> {
    anyhow::ensure!((1..=10_000).contains(&updates), "--updates: 1..=10000");
    let seed = config.train.seed;
    let mut learner = Learner::new(config)?;
    // Seeded as the driver seeds a run's policy server and the hub a run's first session, so
    // that these are the updates `etmapg train` makes.
    let mut server = PolicyServer::new(config, learner.env_spec(), seed)?;
    let mut worker = RolloutWorker::training(
        config,
        config.train.num_envs,
        Rng::stream(seed, 10).next_u64(),
    )?;
    let publish = |learner: &Learner,
                   server: &mut PolicyServer,
                   worker: &mut RolloutWorker|
     -> anyhow::Result<()> {
        let version = learner.policy_version();
        server.set_weights(version, &learner.weights(&[])?)?;
        worker.set_weights(version, &learner.weights(&TRIGGER_PATH)?)
    };
    publish(&learner, &mut server, &mut worker)?;
    let (mut collect_s, mut update_s) = (0.0, 0.0);
    let mut env_steps = 0u64;
    let mut decisions = 0u64;
    let mut last = None;
    for _ in 0..updates {
        let started = Instant::now();
        let rollout = worker.collect(
            config.train.rollout_len,
            &mut LocalPolicy {
                server: &mut server,
                session: 0,
            },
        )?;
        collect_s += started.elapsed().as_secs_f64();

        env_steps += rollout.env_steps() as u64;
        decisions += rollout.event.iter().filter(|&&e| e).count() as u64;
        let started = Instant::now();
        last = Some(learner.update(&rollout)?.losses);
        publish(&learner, &mut server, &mut worker)?;
        update_s += started.elapsed().as_secs_f64();
    }
    let per_step = |s: f64| s * 1e6 / env_steps as f64;
    let last = last.expect("at least one update");
    Ok(UpdateBenchReport {
        env: config.env.name().to_string(),
        trigger_mode: format!("{:?}", config.trigger.mode).to_lowercase(),
        update_threads: config.train.update_threads,
        updates,
        batch_env_steps: config.batch_env_steps() as u64,
        collect_s,
        update_s,
        collect_us_per_env_step: per_step(collect_s),
        update_us_per_env_step: per_step(update_s),
        update_env_steps_per_s: env_steps as f64 / update_s,
        decisions_per_env_step: decisions as f64 / env_steps as f64,
        last_policy_loss: last.policy_loss,
        last_value_loss: last.value_loss,
    })
}
