//! `etmapg bench act` and `etmapg bench ingest`: the learner's policy server and trajectory
//! ingest over real gRPC on loopback. A learner is started in-process on port 0 with a
//! `simple_spread` experiment (3 agents); each simulated actor is a thread with its own
//! connection and session.
//!
//! - act: every actor sends Act requests back to back on its stream, each carrying `--agents`
//!   triggered agents (48 = 16 instances x 3 agents, everyone triggering), and times each round
//!   trip.
//! - ingest: one actor uploads real rollouts (16 instances x 128 steps) as fast as the learner
//!   takes them; the experiment's batch is large enough that no update runs meanwhile.

use std::time::{Duration, Instant};

use anyhow::Context;
use etmapg_common::config::ExperimentConfig;
use etmapg_common::policy::ConstantPolicy;
use etmapg_common::rng::Rng;
use etmapg_common::worker::RolloutWorker;
use etmapg_learner::hub::HubOptions;
use etmapg_learner::server::LearnerServer;
use etmapg_proto::transport::{ClientAuth, connect};
use etmapg_proto::wire::rollout_parts;
use etmapg_proto::{
    self as proto, actor_service_client::ActorServiceClient,
    policy_service_client::PolicyServiceClient,
};
use serde::Serialize;

#[derive(Debug, Clone, Serialize)]
pub struct ActBenchReport {
    pub actors: usize,
    pub agents_per_request: usize,
    pub seconds: f64,
    pub requests: u64,
    pub round_trip_p50_us: f64,
    pub round_trip_p99_us: f64,
    pub requests_per_s: f64,
    pub actions_per_s: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct IngestBenchReport {
    pub rollouts: u64,
    pub env_steps_per_rollout: u64,
    pub bytes_per_rollout: u64,
    pub seconds: f64,
    pub rollouts_per_s: f64,
    pub env_steps_per_s: f64,
    pub megabytes_per_s: f64,
}

/// A spread experiment that never fills a batch within the benchmark.
fn experiment() -> String {
    ExperimentConfig::load(
        "[env]\nname = \"simple_spread\"\n",
        &[
            "train.num_envs=4096".into(),
            "train.rollout_len=128".into(),
            "train.total_env_steps=1000000000".into(),
        ],
    )
    .expect("a valid config")
    .to_toml()
}

async fn learner() -> anyhow::Result<(LearnerServer, String)> {
    let server = LearnerServer::start(HubOptions::default(), "127.0.0.1:0".parse()?, None).await?;
    let url = server.url();
    server
        .hub()
        .submit(&experiment(), &[], None)
        .map_err(anyhow::Error::new)?;
    // Wait for the run to start.
    let started = Instant::now();
    while server.hub().active_runs().is_empty() {
        anyhow::ensure!(
            started.elapsed() < Duration::from_secs(30),
            "the run did not start"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    Ok((server, url))
}

async fn register(url: &str, num_envs: u32) -> anyhow::Result<proto::Assignment> {
    let mut client = ActorServiceClient::with_interceptor(connect(url)?, ClientAuth::default());
    let a = client
        .register(proto::RegisterRequest {
            name: "bench".into(),
            num_envs,
        })
        .await?
        .into_inner();
    anyhow::ensure!(!a.idle, "no experiment to serve");
    Ok(a)
}

/// Round trips of `actors` concurrent Act streams for `duration`.
pub fn bench_act(
    actors: usize,
    agents: usize,
    duration: Duration,
) -> anyhow::Result<ActBenchReport> {
    anyhow::ensure!(actors >= 1, "--actors: at least 1");
    anyhow::ensure!((1..=16 * 3).contains(&agents), "--agents: 1..=48");
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    let (server, url) = runtime.block_on(learner())?;
    let sessions: Vec<proto::Assignment> = (0..actors)
        .map(|_| runtime.block_on(register(&url, 16)))
        .collect::<anyhow::Result<_>>()?;
    let results: Vec<anyhow::Result<Vec<f64>>> = std::thread::scope(|scope| {
        let handles: Vec<_> = sessions
            .iter()
            .enumerate()
            .map(|(i, session)| {
                let url = url.clone();
                scope.spawn(move || act_loop(&url, session.session_id, agents, duration, i as u64))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(anyhow::anyhow!("an actor panicked")))
            })
            .collect()
    });
    runtime.block_on(server.stop(Duration::from_secs(2)))?;
    let mut latencies = Vec::new();
    for r in results {
        latencies.extend(r?);
    }
    latencies.sort_by(f64::total_cmp);
    let pick = |q: f64| latencies[((latencies.len() - 1) as f64 * q).round() as usize];
    let requests = latencies.len() as u64;
    let seconds = duration.as_secs_f64();
    Ok(ActBenchReport {
        actors,
        agents_per_request: agents,
        seconds,
        requests,
        round_trip_p50_us: pick(0.5) * 1e6,
        round_trip_p99_us: pick(0.99) * 1e6,
        requests_per_s: requests as f64 / seconds,
        actions_per_s: (requests * agents as u64) as f64 / seconds,
    })
}

fn act_loop(
    url: &str,
    session: u64,
    agents: usize,
    duration: Duration,
    seed: u64,
) -> anyhow::Result<Vec<f64>> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    runtime.block_on(async {
        let mut client =
            PolicyServiceClient::with_interceptor(connect(url)?, ClientAuth::default());
        let (tx, rx) = tokio::sync::mpsc::channel(1);
        let mut answers = client
            .act(tokio_stream::wrappers::ReceiverStream::new(rx))
            .await?
            .into_inner();
        let mut rng = Rng::stream(seed, 99);
        let request = proto::ActRequest {
            session_id: session,
            envs: (0..agents as u32).map(|a| a / 3).collect(),
            agents: (0..agents as u32).map(|a| a % 3).collect(),
            obs: (0..agents * 18)
                .map(|_| rng.uniform(-1.0, 1.0) as f32)
                .collect(),
        };
        let mut latencies = Vec::new();
        let started = Instant::now();
        while started.elapsed() < duration {
            let t = Instant::now();
            tx.send(request.clone())
                .await
                .context("the stream closed")?;
            let answer = answers.message().await?.context("the stream ended")?;
            anyhow::ensure!(answer.actions.len() == agents, "a short answer");
            latencies.push(t.elapsed().as_secs_f64());
        }
        Ok(latencies)
    })
}

/// Uploads of `rollouts` real rollouts back to back.
pub fn bench_ingest(rollouts: u64) -> anyhow::Result<IngestBenchReport> {
    anyhow::ensure!((1..=250).contains(&rollouts), "--rollouts: 1..=250");
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    let (server, url) = runtime.block_on(learner())?;
    let a = runtime.block_on(register(&url, 16))?;
    let config = ExperimentConfig::load(&a.config_toml, &[]).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut worker = RolloutWorker::new(&config, 16, 1)?;
    // The ingest benchmark needs rollouts of the right shape, not good ones.
    let mut zero = ConstantPolicy {
        action: 0,
        logp: -1.6,
        policy_version: 0,
    };
    let rollout = worker.collect(a.rollout_len as usize, &mut zero)?;
    // Each upload is the session's next rollout (`rollout_seq` 0, 1, ...), encoded before the
    // clock starts.
    let uploads: Vec<_> = (0..rollouts)
        .map(|seq| rollout_parts(&rollout, a.session_id, seq, 128))
        .collect();
    let bytes: u64 = uploads[0]
        .iter()
        .map(|p| prost::Message::encoded_len(p) as u64)
        .sum();
    let seconds = runtime.block_on(async {
        let mut client =
            ActorServiceClient::with_interceptor(connect(&url)?, ClientAuth::default())
                .max_encoding_message_size(64 << 20);
        let started = Instant::now();
        for parts in uploads {
            let ack = client
                .upload_trajectories(tokio_stream::iter(parts))
                .await?
                .into_inner();
            anyhow::ensure!(
                ack.accepted_env_steps > 0,
                "the learner did not take the rollout"
            );
        }
        anyhow::Ok(started.elapsed().as_secs_f64())
    })?;
    runtime.block_on(server.stop(Duration::from_secs(2)))?;
    let steps = rollout.env_steps() as u64;
    Ok(IngestBenchReport {
        rollouts,
        env_steps_per_rollout: steps,
        bytes_per_rollout: bytes,
        seconds,
        rollouts_per_s: rollouts as f64 / seconds,
        env_steps_per_s: (rollouts * steps) as f64 / seconds,
        megabytes_per_s: (rollouts * bytes) as f64 / seconds / 1e6,
    })
}
