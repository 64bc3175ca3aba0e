//! `etmapg train`: the embedded mode. The learner's services (experiment hub, policy server,
//! trajectory ingest, weights) and one rollout actor run in one process: the same services,
//! clients and driver as the distributed mode, talking gRPC over an in-process pipe instead of a
//! socket, except that the actor's per-step Act requests call the Act handler directly
//! (`learner::service::act`, the function `PolicyService.Act` runs for each message), which
//! skips HTTP/2 and protobuf where they would cost most. One synchronous actor stepping
//! `train.num_envs` instances, so the same seed gives the same run.

use std::path::Path;

use anyhow::Context;
use etmapg_actor::{Actor, ActorOptions, LocalAct};
use etmapg_common::config::ExperimentConfig;
use etmapg_learner::hub::{Hub, HubOptions};
pub use etmapg_learner::run::Summary;
use etmapg_learner::{driver, service};
use etmapg_proto::transport::{Auth, ClientAuth, in_process};
use etmapg_proto::{
    self as proto, experiment_service_client::ExperimentServiceClient, watch_event::Event,
};
use indicatif::{ProgressBar, ProgressStyle};

/// What a caller wants to see while training runs.
pub trait Progress {
    fn update(&mut self, row: &proto::MetricsRow);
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
    fn update(&mut self, row: &proto::MetricsRow) {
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
    fn update(&mut self, _row: &proto::MetricsRow) {}
    fn finish(&mut self) {}
}

/// Trains `config` in-process, writing the run into `out`.
pub fn train(
    config: &ExperimentConfig,
    out: &Path,
    progress: &mut dyn Progress,
) -> anyhow::Result<Summary> {
    anyhow::ensure!(
        !out.join("metrics.csv").exists(),
        "{} already holds a run (metrics.csv exists)",
        out.display()
    );
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the runtime")?;
    runtime.block_on(embedded(config, out, progress))
}

async fn embedded(
    config: &ExperimentConfig,
    out: &Path,
    progress: &mut dyn Progress,
) -> anyhow::Result<Summary> {
    let hub = Hub::open(HubOptions::default())?;
    let transport = in_process();
    let server = tokio::spawn(
        service::router(hub.clone(), Auth::default(), false)?
            .0
            .serve_with_incoming(transport.incoming),
    );
    let scheduler = {
        let hub = hub.clone();
        std::thread::spawn(move || driver::run_scheduler(&hub))
    };
    let id = hub
        .submit(
            &config.to_toml(),
            &[config.train.seed],
            Some(vec![out.to_path_buf()]),
        )
        .map_err(anyhow::Error::new)?;
    let connector = transport.connector.clone();
    let actor = Actor::new(
        move || Ok(connector.channel()),
        ClientAuth::default(),
        ActorOptions {
            name: "embedded".into(),
            num_envs: config.train.num_envs as u32,
            local_act: Some(LocalAct({
                let hub = hub.clone();
                std::sync::Arc::new(move |session, request| service::act(&hub, session, request))
            })),
            ..ActorOptions::default()
        },
    );
    let control = actor.control();
    let actor = actor.spawn();

    let mut client = ExperimentServiceClient::new(transport.connector.channel());
    let mut events = client
        .watch_metrics(proto::ExperimentRef { id: id.clone() })
        .await?
        .into_inner();
    let mut last = None;
    while let Some(event) = events.message().await? {
        match event.event {
            Some(Event::Metrics(row)) => progress.update(&row),
            Some(Event::Experiment(experiment)) => last = Some(experiment),
            None => {}
        }
    }
    progress.finish();
    control.stop();
    let actor_result = tokio::task::spawn_blocking(move || actor.join())
        .await?
        .map_err(|_| anyhow::anyhow!("the actor thread panicked"))?;
    hub.shutdown();
    scheduler
        .join()
        .map_err(|_| anyhow::anyhow!("the scheduler panicked"))?;
    server.abort();
    let experiment = last.context("the learner sent no final state")?;
    match experiment.state() {
        proto::ExperimentState::Done => {}
        proto::ExperimentState::Failed => anyhow::bail!("training failed: {}", experiment.error),
        state => anyhow::bail!("training ended as {state:?}"),
    }
    actor_result.context("the actor failed")?;
    let summary = std::fs::read(out.join("summary.json")).context("reading summary.json")?;
    serde_json::from_slice(&summary).context("parsing summary.json")
}
