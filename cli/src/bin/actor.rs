//! `actor`: steps environments for the learner's running experiment, calling the policy server
//! only for triggered agents. See `actor --help`.

use std::process::ExitCode;

use clap::Parser;
use etmapg_actor::{Actor, ActorOptions};
use etmapg_proto::transport::{ClientAuth, connect};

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
    etmapg_common::process::single_threaded_tensor_ops();
    etmapg_common::process::keep_freed_memory();
    etmapg_common::process::init_logging();
    match run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!(
                "actor: error: {}",
                etmapg_common::process::printable(&format!("{err:#}"))
            );
            ExitCode::from(2)
        }
    }
}

fn run(args: Args) -> anyhow::Result<()> {
    let name = args.name.unwrap_or_else(|| {
        std::fs::read_to_string("/etc/hostname")
            .map(|h| h.trim().to_string())
            .unwrap_or_else(|_| format!("actor-{}", std::process::id()))
    });
    let url = args.learner.clone();
    let actor = Actor::new(
        move || connect(&url),
        ClientAuth::new(args.token.as_deref())?,
        ActorOptions {
            name,
            num_envs: args.envs,
            ..ActorOptions::default()
        },
    );
    let control = actor.control();
    // The main thread waits for a signal, or for the actor to stop by itself.
    let (done_tx, done) = tokio::sync::oneshot::channel::<()>();
    let work = std::thread::Builder::new()
        .name("actor".into())
        .spawn(move || {
            let ended = actor.run();
            let _ = done_tx.send(());
            ended
        })?;
    let signals = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let signalled = signals.block_on(async {
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
        tokio::select! {
            _ = term.recv() => anyhow::Ok(true),
            _ = tokio::signal::ctrl_c() => anyhow::Ok(true),
            _ = done => anyhow::Ok(false),
        }
    })?;
    if signalled {
        tracing::info!("stopping after the rollout in progress");
        control.stop();
    }
    Ok(work
        .join()
        .map_err(|_| anyhow::anyhow!("the actor thread panicked"))??)
}
