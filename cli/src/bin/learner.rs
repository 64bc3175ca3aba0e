//! `learner`: hosts the experiment queue, the policy server, trajectory ingest and the updates
//! for remote actors and clients. See `learner --help`.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::Parser;
use etmapg_common::process::LogFormat;
use etmapg_learner::hub::HubOptions;
use etmapg_learner::server::{self, LearnerServer, ServeOptions};
use etmapg_learner::telemetry;
use etmapg_proto::transport::{ClientAuth, connect};

/// The etmapg learner: experiments, policy server and PPO / A2C updates over gRPC.
#[derive(Parser)]
#[command(name = "learner", version)]
struct Args {
    /// Address to serve gRPC on.
    #[arg(long, default_value = "127.0.0.1:50051")]
    listen: SocketAddr,
    /// Data directory: the experiment queue and every run's output.
    #[arg(long, default_value = "learner-data")]
    data: PathBuf,
    /// Token every RPC must carry (`authorization: Bearer <token>`).
    #[arg(long, env = "ETMAPG_TOKEN", hide_env_values = true)]
    token: Option<String>,
    /// Allow listening beyond loopback without a token.
    #[arg(long)]
    insecure: bool,
    /// Answer grpc.health.v1 without the token, for an orchestrator's probes (every other
    /// service, reflection included, still needs it).
    #[arg(long)]
    open_health: bool,
    /// Connections open at once (one over is closed at once; keep it below the process's
    /// descriptor limit, `ulimit -n`, with room for run files). A connection that has not sent
    /// its first bytes within 10 s is closed.
    #[arg(long, default_value_t = 512)]
    max_connections: usize,
    /// Act requests waiting for the policy server at most (its thread answers every request
    /// waiting in one forward pass); one more is refused with RESOURCE_EXHAUSTED.
    #[arg(long, default_value_t = etmapg_learner::inference::DEFAULT_QUEUE)]
    act_queue: usize,
    /// Seconds without an RPC after which an actor session is closed.
    #[arg(long, default_value_t = 30.0)]
    session_timeout: f64,
    /// Runs in progress at once: seeds of one experiment and runs of several, each with its own
    /// actors, policy server and update threads (its config's train.update_threads). A finished
    /// run's place goes to the next: the unfinished runs of running experiments first, then the
    /// oldest queued experiment's.
    #[arg(long, default_value_t = HubOptions::default().max_concurrent_runs)]
    max_concurrent_runs: usize,
    /// Actor sessions one run takes at most (0: no limit). An actor registers with the open run
    /// that has the fewest sessions and idles while every run is full; with 1, each run is served
    /// by one actor and its numbers are those of the same seed trained alone with one actor.
    #[arg(long, default_value_t = HubOptions::default().max_sessions_per_run)]
    max_sessions_per_run: usize,
    /// Also serve Prometheus metrics (`GET /metrics`, plain HTTP, no token) on this address:
    /// per experiment and seed its progress, accounting and state, and the Act latency.
    #[arg(long, value_name = "ADDR")]
    metrics_listen: Option<SocketAddr>,
    /// How log lines are written to standard error: `text`, or `json` (one object per line).
    #[arg(long, default_value = "text", value_parser = |s: &str| s.parse::<LogFormat>())]
    log_format: LogFormat,
    /// Instead of serving: check the health of the learner at this URL and exit 0 if it is
    /// serving, 1 if not.
    #[arg(long, value_name = "URL")]
    health: Option<String>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    etmapg_common::process::single_threaded_tensor_ops();
    etmapg_common::process::keep_freed_memory();
    etmapg_common::process::init_logging_as(args.log_format);
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
    {
        Ok(runtime) => runtime,
        Err(err) => {
            eprintln!("learner: error: cannot start the runtime: {err}");
            return ExitCode::from(2);
        }
    };
    if let Some(url) = &args.health {
        return runtime.block_on(health(url, args.token.as_deref()));
    }
    match runtime.block_on(serve(args)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!(
                "learner: error: {}",
                etmapg_common::process::printable(&format!("{err:#}"))
            );
            ExitCode::from(2)
        }
    }
}

async fn serve(args: Args) -> anyhow::Result<()> {
    if let Some(token) = &args.token {
        etmapg_proto::transport::check_token(token)
            .map_err(|why| anyhow::anyhow!("--token (or ETMAPG_TOKEN): {why}"))?;
    }
    anyhow::ensure!(
        args.listen.ip().is_loopback() || args.token.is_some() || args.insecure,
        "refusing to listen on {} without a token: give --token (or ETMAPG_TOKEN), \
         listen on loopback, or pass --insecure",
        args.listen
    );
    anyhow::ensure!(
        args.session_timeout.is_finite() && args.session_timeout > 0.0,
        "--session-timeout: must be a positive number of seconds"
    );
    anyhow::ensure!(args.act_queue >= 1, "--act-queue: at least 1");
    anyhow::ensure!(
        args.max_concurrent_runs >= 1,
        "--max-concurrent-runs: at least 1"
    );
    let options = HubOptions {
        data: Some(args.data.clone()),
        session_timeout: Duration::from_secs_f64(args.session_timeout),
        max_concurrent_runs: args.max_concurrent_runs,
        max_sessions_per_run: args.max_sessions_per_run,
        ..HubOptions::default()
    };
    let serve = ServeOptions {
        open_health: args.open_health,
        max_connections: args.max_connections,
        act_queue: args.act_queue,
        ..ServeOptions::default()
    };
    let listener = server::bind(args.listen).await?;
    let metrics = match args.metrics_listen {
        Some(listen) => Some((server::bind(listen).await?, telemetry::install()?)),
        None => None,
    };
    let addr = listener.local_addr()?;
    let token = args.token.as_deref();
    let server = LearnerServer::serve_on(listener, options, token, serve).await?;
    tracing::info!(data = %args.data.display(), "listening on {addr}");
    eprintln!("learner: listening on {addr}");
    let metrics = match metrics {
        Some((listener, handle)) => {
            let at = listener.local_addr()?;
            tracing::info!("metrics on http://{at}/metrics");
            eprintln!("learner: metrics on {at}");
            Some(tokio::spawn(telemetry::serve(
                listener,
                server.hub().clone(),
                handle,
            )))
        }
        None => None,
    };
    shutdown_signal().await;
    tracing::info!("shutting down: checkpointing the run in progress");
    if let Some(task) = metrics {
        task.abort();
    }
    server.stop(Duration::from_secs(5)).await?;
    tracing::info!("stopped");
    Ok(())
}

async fn shutdown_signal() {
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .expect("installing the SIGTERM handler");
    tokio::select! {
        _ = term.recv() => {}
        _ = tokio::signal::ctrl_c() => {}
    }
}

async fn health(url: &str, token: Option<&str>) -> ExitCode {
    let check = async {
        let channel = connect(url)?;
        let mut client = tonic_health::pb::health_client::HealthClient::with_interceptor(
            channel,
            ClientAuth::new(token)?,
        );
        let response = client
            .check(tonic_health::pb::HealthCheckRequest {
                service: String::new(),
            })
            .await?;
        anyhow::Ok(response.into_inner().status())
    };
    match tokio::time::timeout(Duration::from_secs(5), check).await {
        Ok(Ok(tonic_health::pb::health_check_response::ServingStatus::Serving)) => {
            println!("serving");
            ExitCode::SUCCESS
        }
        Ok(Ok(status)) => {
            println!("not serving: {status:?}");
            ExitCode::from(1)
        }
        Ok(Err(err)) => {
            println!("unhealthy: {err:#}");
            ExitCode::from(1)
        }
        Err(_) => {
            println!("unhealthy: no answer within 5 s");
            ExitCode::from(1)
        }
    }
}
