//! What the integration tests in `tests/` share: a learner on real gRPC over loopback (port 0,
//! in-process), clients of its services, actors, hand-made rollouts, and readers of what runs
//! write. This crate has no code of its own beyond these helpers.

use std::path::Path;
use std::time::{Duration, Instant};

use etmapg_actor::{Actor, ActorControl, ActorOptions, ActorStats};
use etmapg_common::config::ExperimentConfig;
use etmapg_common::policy::ConstantPolicy;
use etmapg_common::worker::RolloutWorker;
use etmapg_learner::hub::HubOptions;
use etmapg_learner::server::{LearnerServer, ServeOptions};
use etmapg_proto::transport::{ClientAuth, connect};
use etmapg_proto::{
    self as proto, actor_service_client::ActorServiceClient,
    experiment_service_client::ExperimentServiceClient, policy_service_client::PolicyServiceClient,
};

pub const TOKEN: &str = "s3cret-token-for-tests";

/// The penalty game with event-triggered IPPO: 8 instances x 32 steps a batch, 12 updates.
pub fn config_text(updates: u64) -> String {
    config_text_of(
        "[env]\nname = \"matrix_game\"\n[trigger]\nmode = \"learned\"\n",
        updates,
    )
}

/// [`config_text`]'s training settings for the config `head` (its environment and trigger).
pub fn config_text_of(head: &str, updates: u64) -> String {
    let config = ExperimentConfig::load(
        head,
        &[
            "train.num_envs=8".into(),
            "train.rollout_len=32".into(),
            format!("train.total_env_steps={}", 256 * updates),
            "train.eval_episodes=8".into(),
            "train.checkpoint_every=2".into(),
            "train.seed=7".into(),
        ],
    )
    .expect("a valid config");
    config.to_toml()
}

/// A fresh directory for a test, removed when it is dropped (also when the test fails).
pub fn temp_dir(name: &str) -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix(&format!("etmapg-{name}-"))
        .tempdir()
        .expect("a temporary directory")
}

pub async fn start(data: &Path, addr: &str, token: Option<&str>) -> LearnerServer {
    start_serving(data, addr, token, ServeOptions::default()).await
}

/// [`start`], served as `serve` says.
pub async fn start_serving(
    data: &Path,
    addr: &str,
    token: Option<&str>,
    serve: ServeOptions,
) -> LearnerServer {
    start_with(data, addr, token, hub_options(data), serve).await
}

/// The hub options of the tests' learners: data in `data`, sessions closed after 2 s of silence.
pub fn hub_options(data: &Path) -> HubOptions {
    HubOptions {
        data: Some(data.to_path_buf()),
        session_timeout: Duration::from_secs(2),
        ..HubOptions::default()
    }
}

/// A learner with hub options `hub`, served as `serve` says.
pub async fn start_with(
    data: &Path,
    addr: &str,
    token: Option<&str>,
    hub: HubOptions,
    serve: ServeOptions,
) -> LearnerServer {
    assert_eq!(
        hub.data.as_deref(),
        Some(data),
        "the learner's data directory"
    );
    LearnerServer::serve(hub, addr.parse().expect("an address"), token, serve)
        .await
        .expect("the learner starts")
}

pub fn policy_client(url: &str, token: Option<&str>) -> PolicyServiceClient<Authed> {
    PolicyServiceClient::with_interceptor(
        connect(url).expect("url"),
        ClientAuth::new(token).expect("token"),
    )
}

pub fn spawn_actor(
    url: &str,
    token: Option<&str>,
    name: &str,
    num_envs: u32,
) -> (ActorControl, std::sync::Arc<ActorStats>, ActorTask) {
    let url = url.to_string();
    let actor = Actor::new(
        move || connect(&url),
        ClientAuth::new(token).expect("token"),
        ActorOptions {
            name: name.into(),
            num_envs,
            backoff_max: Duration::from_millis(500),
            ..ActorOptions::default()
        },
    );
    let (control, stats) = (actor.control(), actor.stats());
    let thread = actor.spawn();
    let joined = tokio::task::spawn_blocking(move || {
        thread
            .join()
            .map_err(|_| anyhow::anyhow!("the actor panicked"))
            .and_then(|ended| ended.map_err(anyhow::Error::from))
    });
    let task = ActorTask {
        control: control.clone(),
        joined,
    };
    (control, stats, task)
}

/// An actor's thread, to be awaited. Dropped without being awaited (a test that failed on the
/// way), it kills the actor: the test's runtime, which waits for it, can then shut down, and the
/// failure is reported instead of hanging.
pub struct ActorTask {
    control: ActorControl,
    joined: tokio::task::JoinHandle<anyhow::Result<()>>,
}

impl Future for ActorTask {
    type Output = Result<anyhow::Result<()>, tokio::task::JoinError>;

    fn poll(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Self::Output> {
        std::pin::Pin::new(&mut self.joined).poll(cx)
    }
}

impl Drop for ActorTask {
    fn drop(&mut self) {
        self.control.kill();
    }
}

pub fn experiments(
    url: &str,
    token: Option<&str>,
) -> ExperimentServiceClient<
    tonic::service::interceptor::InterceptedService<tonic::transport::Channel, ClientAuth>,
> {
    ExperimentServiceClient::with_interceptor(
        connect(url).expect("url"),
        ClientAuth::new(token).expect("token"),
    )
}

pub async fn get(url: &str, id: &str) -> proto::Experiment {
    experiments(url, Some(TOKEN))
        .get(proto::ExperimentRef { id: id.into() })
        .await
        .expect("get")
        .into_inner()
}

/// Polls experiment `id` until `done` holds, failing after `limit`.
pub async fn wait_until(
    url: &str,
    id: &str,
    limit: Duration,
    what: &str,
    done: impl Fn(&proto::Experiment) -> bool,
) -> proto::Experiment {
    let started = Instant::now();
    loop {
        let e = get(url, id).await;
        if done(&e) {
            return e;
        }
        assert!(
            started.elapsed() < limit,
            "{what}: not within {limit:?}; experiment is {e:?}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

pub fn is_done(e: &proto::Experiment) -> bool {
    e.state() == proto::ExperimentState::Done
}

/// metrics.csv without its timing columns.
pub fn metrics_without_timing(dir: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(dir.join("metrics.csv")).expect("metrics.csv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let timing = ["env_steps_per_s", "wall_s"];
    lines
        .map(|line| {
            line.split(',')
                .zip(&header)
                .filter(|(_, h)| !timing.contains(h))
                .map(|(v, _)| v.to_string())
                .collect()
        })
        .collect()
}

pub fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(dir.join("summary.json")).expect("summary.json"))
        .expect("valid JSON")
}

pub async fn submit(url: &str, text: &str, seeds: &[u64]) -> String {
    experiments(url, Some(TOKEN))
        .submit(proto::SubmitRequest {
            config_toml: text.into(),
            seeds: seeds.to_vec(),
        })
        .await
        .expect("submit")
        .into_inner()
        .id
}

/// Submits `text` and waits until its run is open to actors (none is serving it yet).
pub async fn submit_open(url: &str, text: &str) -> String {
    let id = submit(url, text, &[]).await;
    wait_until(url, &id, Duration::from_secs(60), "running", |e| {
        e.state() == proto::ExperimentState::Running
    })
    .await;
    id
}

/// Column `name` of a run's `metrics.csv`, a value per update.
pub fn metrics_column(dir: &Path, name: &str) -> Vec<f64> {
    etmapg_learner::metrics::read_metrics(&dir.join("metrics.csv"))
        .expect("metrics.csv")
        .iter()
        .map(|row| row.value(name).expect("a column of metrics.csv"))
        .collect()
}

pub type Authed =
    tonic::service::interceptor::InterceptedService<tonic::transport::Channel, ClientAuth>;

pub fn actor_client(url: &str, token: Option<&str>) -> ActorServiceClient<Authed> {
    ActorServiceClient::with_interceptor(
        connect(url).expect("url"),
        ClientAuth::new(token).expect("token"),
    )
}

pub async fn register(url: &str, num_envs: u32) -> proto::Assignment {
    actor_client(url, Some(TOKEN))
        .register(proto::RegisterRequest {
            name: "by-hand".into(),
            num_envs,
        })
        .await
        .expect("register")
        .into_inner()
}

/// A rollout of `assignment`'s shape, made by hand.
pub fn rollout_for(assignment: &proto::Assignment) -> etmapg_common::trajectory::Rollout {
    let config = ExperimentConfig::load(&assignment.config_toml, &[]).expect("config");
    let mut worker = RolloutWorker::new(&config, assignment.num_envs as usize, 1).expect("worker");
    worker
        .collect(
            assignment.rollout_len as usize,
            &mut ConstantPolicy {
                action: 0,
                logp: -1.0,
                policy_version: 0,
            },
        )
        .expect("rollout")
}
