//! The `etmapg` binary: parses the command line and hands over to the library.

use std::io::Read;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::{Parser, Subcommand};
use etmapg::bench::bench_env;
use etmapg::params::parse_params;
use etmapg_common::env::EnvConfig;
use etmapg_common::replay::replay_json;

/// Event-triggered multi-agent policy gradient: train agents that act only when it matters.
#[derive(Parser)]
#[command(name = "etmapg", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run one episode from a given state and action list; print it as one JSON document.
    Replay {
        /// The replay document (JSON), or `-` for standard input.
        file: String,
    },
    /// Measure speed.
    Bench {
        #[command(subcommand)]
        target: BenchTarget,
    },
}

#[derive(Subcommand)]
enum BenchTarget {
    /// Step vectorised environments with uniformly random actions; the last line of output is
    /// a JSON object with `env_steps_per_s` and `agent_steps_per_s`.
    Env {
        /// The environment: single_integrator, matrix_game, simple_spread or simple_reference.
        #[arg(long)]
        env: String,
        /// Number of environment instances, split over the threads.
        #[arg(long, default_value_t = 64)]
        envs: usize,
        /// How long to step, in seconds.
        #[arg(long, default_value_t = 5.0)]
        seconds: f64,
        /// Number of threads.
        #[arg(long, default_value_t = 1)]
        threads: usize,
        /// An environment parameter, KEY=VALUE (repeatable), e.g. `--param n_agents=5`.
        #[arg(long = "param", value_name = "KEY=VALUE")]
        params: Vec<String>,
        /// Seed of the initial states and actions.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("etmapg: error: {err:#}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Replay { file } => {
            let text = if file == "-" {
                let mut text = String::new();
                std::io::stdin()
                    .read_to_string(&mut text)
                    .context("cannot read standard input")?;
                text
            } else {
                std::fs::read_to_string(&file).with_context(|| format!("cannot read {file}"))?
            };
            let output = replay_json(&text)?;
            println!("{}", serde_json::to_string(&output)?);
        }
        Command::Bench {
            target:
                BenchTarget::Env {
                    env,
                    envs,
                    seconds,
                    threads,
                    params,
                    seed,
                },
        } => {
            anyhow::ensure!(
                seconds.is_finite() && seconds > 0.0,
                "--seconds: must be a positive number"
            );
            let config = EnvConfig::from_parts(&env, parse_params(&params)?).map_err(|err| {
                let field = if err.field == "name" {
                    "--env".to_string()
                } else {
                    format!("--param {}", err.field)
                };
                etmapg_common::FieldError::new(field, err.message)
            })?;
            eprintln!("stepping {envs} x {env} on {threads} thread(s) for {seconds} s");
            let report = bench_env(
                &config,
                envs,
                threads,
                Duration::from_secs_f64(seconds),
                seed,
            )?;
            println!("{}", serde_json::to_string(&report)?);
        }
    }
    Ok(())
}
