//! `actor`: steps environments for the learner's running experiment, calling the policy server
//! only for triggered agents. See `actor --help`.

use std::process::ExitCode;
use std::sync::atomic::Ordering;

use clap::Parser;
use etmapg_actor::{Actor, ActorOptions};
use etmapg_common::transport::{ClientAuth, connect};

/// The etmapg rollout actor.
#[derive(Parser)]
#[command(name = "actor", version)]
struct Args {
    /// The learner, e.g. http://127.0.0.1:50051.
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    learner: String,
    /// Token for the learner's RPCs.
    #[arg(long, env = "ETMAPG_TOKEN", hide_env_values = true)]
    token: Option<String>,
    /// Environment instances to step (default: the experiment's train.num_envs).
    #[arg(long, default_value_t = 0)]
    envs: u32,
    /// A name for the learner's logs (default: the host name).
    #[arg(long)]
    name: Option<String>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // One thread per tensor operation (docs/BENCHMARKS.md); no other thread exists yet.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    }
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    match run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("actor: error: {err:#}");
            ExitCode::from(2)
        }
    }
}

fn run(args: Args) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    runtime.block_on(async {
        let name = args.name.unwrap_or_else(|| {
            std::fs::read_to_string("/etc/hostname")
                .map(|h| h.trim().to_string())
                .unwrap_or_else(|_| format!("actor-{}", std::process::id()))
        });
        let actor = Actor::new(
            connect(&args.learner)?,
            ClientAuth::new(args.token.as_deref())?,
            ActorOptions {
                name,
                num_envs: args.envs,
                ..ActorOptions::default()
            },
        );
        let control = actor.control();
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
        let mut work = tokio::spawn(actor.run());
        tokio::select! {
            result = &mut work => return result?,
            _ = term.recv() => {}
            _ = tokio::signal::ctrl_c() => {}
        }
        tracing::info!("stopping after the rollout in progress");
        control.stop.store(true, Ordering::SeqCst);
        work.await?
    })
}
