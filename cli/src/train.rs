//! `etmapg train`: the embedded mode. The learner's services (experiment hub, policy server,
//! trajectory ingest, weights) and one rollout actor run in one process: the same services,
//! clients and driver as the distributed mode, talking gRPC over an in-process pipe instead of a
//! socket, except that the actor's per-step Act requests call the Act handler directly
//! (`learner::service::act`, the function `PolicyService.Act` runs for each message), which
//! skips HTTP/2 and protobuf where they would cost most. One synchronous actor stepping
//! `train.num_envs` instances, so the same seed gives the same run.
//!
//! Every checkpoint also holds the actor's state after the rollout of its last update, so a run
//! stopped by Ctrl-C (which checkpoints before exiting) or killed, and continued by [`run`]
//! with [`RunOptions::resume`] (its config from [`resume_config`]), logs the same metrics rows
//! as one that was never stopped, timings aside.

use std::path::Path;

use anyhow::Context;
use etmapg_actor::{Actor, ActorOptions, LocalAct, LocalStore};
use etmapg_common::config::ExperimentConfig;
use etmapg_learner::active_run::ActiveRunStore;
use etmapg_learner::checkpoint::read_sidecar;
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
    match run(config, out, progress, &RunOptions::default())? {
        Ended::Finished(summary) => Ok(*summary),
        Ended::Interrupted { .. } => unreachable!("only Ctrl-C interrupts, and it is not caught"),
    }
}

/// How [`run`] starts and stops.
#[derive(Debug, Clone, Copy, Default)]
pub struct RunOptions {
    /// Continue the run in `out` from its checkpoint (else `out` must not hold a run).
    pub resume: bool,
    /// On Ctrl-C, checkpoint and return [`Ended::Interrupted`] (a second Ctrl-C exits at once).
    pub ctrl_c: bool,
}

/// How a run ended.
#[derive(Debug)]
pub enum Ended {
    Finished(Box<Summary>),
    /// Stopped by Ctrl-C after its checkpoint at `updates` updates.
    Interrupted {
        updates: u64,
    },
}

/// The config of the unfinished run in `dir`, to pass to [`run`] with `resume` set.
pub fn resume_config(dir: &Path) -> anyhow::Result<ExperimentConfig> {
    let path = dir.join("config.toml");
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("{} holds no run to resume", dir.display()))?;
    anyhow::ensure!(
        !dir.join("summary.json").exists(),
        "{} is finished (summary.json exists): there is nothing to resume",
        dir.display()
    );
    anyhow::ensure!(
        dir.join("checkpoints/state.json").exists(),
        "{} has no checkpoint: it stopped before its first one (train.checkpoint_every \
         updates); train it again",
        dir.display()
    );
    ExperimentConfig::load(&text, &[]).map_err(|err| anyhow::anyhow!("{}: {err}", path.display()))
}

/// Whether the checkpoint of the run in `dir` holds its actor's state, so that resuming it
/// gives the bits of a run never stopped (a checkpoint written by the learner service, or by
/// etmapg before actor states were kept, does not).
pub fn resumes_exactly(dir: &Path) -> anyhow::Result<bool> {
    Ok(read_sidecar(&dir.join("checkpoints"))?.actor_file.is_some())
}

/// Trains `config` in-process into `out`, or continues the run there.
pub fn run(
    config: &ExperimentConfig,
    out: &Path,
    progress: &mut dyn Progress,
    options: &RunOptions,
) -> anyhow::Result<Ended> {
    if !options.resume {
        anyhow::ensure!(
            !out.join("metrics.csv").exists(),
            "{} already holds a run (metrics.csv exists)",
            out.display()
        );
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the runtime")?;
    runtime.block_on(embedded(config, out, progress, options.ctrl_c))
}

async fn embedded(
    config: &ExperimentConfig,
    out: &Path,
    progress: &mut dyn Progress,
    ctrl_c: bool,
) -> anyhow::Result<Ended> {
    let hub = Hub::open(HubOptions::default())?;
    let transport = in_process();
    let server = tokio::spawn(
        // The embedded actor's Acts call the handler directly: the queue stays empty.
        service::router(hub.clone(), Auth::default(), false, 1)?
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
            worker_store: Some(LocalStore(std::sync::Arc::new(ActiveRunStore(hub.clone())))),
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
    let interrupt = async {
        if ctrl_c {
            let _ = tokio::signal::ctrl_c().await;
        } else {
            std::future::pending::<()>().await;
        }
    };
    tokio::pin!(interrupt);
    let mut actor = tokio::task::spawn_blocking(move || actor.join());
    // The actor serves until it is stopped: one that ends first failed (an error or a panic), and
    // the run would wait for its rollouts forever.
    let mut actor_ended = None;
    let interrupted = loop {
        tokio::select! {
            event = events.message() => match event? {
                Some(event) => match event.event {
                    Some(Event::Metrics(row)) => progress.update(&row),
                    Some(Event::Experiment(experiment)) => last = Some(experiment),
                    None => {}
                },
                None => break false,
            },
            () = &mut interrupt => break true,
            joined = &mut actor => {
                actor_ended = Some(joined?);
                break false;
            }
        }
    };
    progress.finish();
    if let Some(joined) = actor_ended {
        hub.shutdown();
        let _ = scheduler.join();
        server.abort();
        return match joined {
            Err(_) => Err(anyhow::anyhow!("the actor thread panicked")),
            Ok(Err(err)) => Err(anyhow::Error::new(err).context("the actor failed")),
            Ok(Ok(())) => Err(anyhow::anyhow!("the actor stopped before the run finished")),
        };
    }
    if interrupted {
        eprintln!("interrupted: writing a checkpoint (Ctrl-C again quits without one)");
        tokio::spawn(async {
            let _ = tokio::signal::ctrl_c().await;
            std::process::exit(130);
        });
        // The driver checkpoints the update it has done and the scheduler returns.
        hub.shutdown();
    }
    control.stop();
    let actor_result = actor
        .await?
        .map_err(|_| anyhow::anyhow!("the actor thread panicked"))?;
    hub.shutdown();
    scheduler
        .join()
        .map_err(|_| anyhow::anyhow!("the scheduler panicked"))?;
    server.abort();
    if interrupted {
        // A Ctrl-C that came as the run ended, or during its final evaluation (which the
        // driver finishes), interrupted nothing: the summary is there.
        if !out.join("summary.json").exists() {
            actor_result.context("the actor failed")?;
            let state = read_sidecar(&out.join("checkpoints"))
                .context("the interrupted run's checkpoint")?;
            return Ok(Ended::Interrupted {
                updates: state.updates,
            });
        }
    } else {
        let experiment = last.context("the learner sent no final state")?;
        match experiment.state() {
            proto::ExperimentState::Done => {}
            proto::ExperimentState::Failed => {
                anyhow::bail!("training failed: {}", experiment.error)
            }
            state => anyhow::bail!("training ended as {state:?}"),
        }
    }
    actor_result.context("the actor failed")?;
    let summary = std::fs::read(out.join("summary.json")).context("reading summary.json")?;
    Ok(Ended::Finished(Box::new(
        serde_json::from_slice(&summary).context("parsing summary.json")?,
    )))
}
