//! The `etmapg` binary: parses the command line and hands over to the library.

use std::io::Read;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::{Parser, Subcommand};
use etmapg::bench::{bench_env, bench_products};
use etmapg::client;
use etmapg::params::parse_params;
use etmapg::sweep::Sweep;
use etmapg::train::{self, ProgressBarReport};
use etmapg_common::config::ExperimentConfig;
use etmapg_common::env::EnvConfig;
use etmapg_common::replay::replay_json;
use etmapg_learner::run::Deciding;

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
    /// Train a config in-process (learner, policy server and actor in one process).
    /// Ctrl-C writes a checkpoint and exits with status 130; `--resume` continues from it.
    Train {
        /// The experiment config (TOML).
        #[arg(required_unless_present = "resume")]
        config: Option<PathBuf>,
        /// Override a config key, KEY=VALUE with a dotted key (repeatable), e.g. `--set train.seed=3`.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        overrides: Vec<String>,
        /// The run directory (default: runs/ENV__MODE__ALGO__sSEED__UNIXTIME).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Continue the interrupted run in this directory from its last checkpoint, with the
        /// config it was started with: it ends with the same metrics as a run never stopped.
        #[arg(long, value_name = "RUN_DIR", conflicts_with_all = ["config", "overrides", "out"])]
        resume: Option<PathBuf>,
    },
    /// Run a hyperparameter sweep (grid and/or seeded random search over config keys, times
    /// seeds), resumable; writes sweep.csv, sweep.md and pareto.svg into its directory.
    Sweep {
        /// The sweep file (TOML; see the README).
        file: PathBuf,
        /// Runs trained at the same time, each in its own process.
        #[arg(long, default_value_t = 1, conflicts_with = "learner")]
        jobs: usize,
        /// Train on this running learner instead: every unfinished run is submitted as an
        /// experiment, and followed to its end (the learner's actors train them in turn).
        #[arg(long)]
        learner: Option<String>,
        /// The learner's token (with --learner).
        #[arg(long, env = "ETMAPG_TOKEN", hide_env_values = true)]
        token: Option<String>,
        /// The sweep's directory (default: runs/sweeps/NAME).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Train nothing: write the tables and chart from the finished runs.
        #[arg(long)]
        report_only: bool,
        /// Leave a small record of every finished run here (resolved config, summary, thinned
        /// metrics), and the tables and chart, built from the records (e.g. results/sweeps/NAME).
        #[arg(long)]
        record: Option<PathBuf>,
    },
    /// Evaluate a run's final checkpoint again; prints the evaluation as JSON. The defaults (the
    /// run's seed and episode count) repeat its final evaluation exactly.
    Eval {
        /// The run directory (with checkpoints/).
        run: PathBuf,
        /// Episodes (default: the run's train.eval_episodes).
        #[arg(long)]
        episodes: Option<usize>,
        /// Seed of the evaluation's environments and sampling (default: the run's train.seed).
        #[arg(long)]
        seed: Option<u64>,
        /// Also write the JSON to this file.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Write the first episodes step by step (eval_trace.json's format) to this file.
        #[arg(long)]
        trace: Option<PathBuf>,
        /// Evaluate in a changed environment, `env.KEY=VALUE` (repeatable), e.g. `--set
        /// env.n_agents=5`: where the trained model's inputs do not grow with the change; or an
        /// AET policy on another communication graph, e.g. `--set trigger.comm_graph=none`; or a
        /// learned trigger at another floor on its firing probability, `--set
        /// trigger.fire_floor=0.05`.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// Every agent decides at every step, the trigger not consulted: the trained action
        /// policy without holding, to set beside the return its trigger reaches.
        #[arg(long)]
        every_step: bool,
    },
    /// Draw one evaluation episode of a run as an animated SVG (plays in a browser): the agents,
    /// landmarks and trails, flashing at their events, with AET's messages; for the integrators
    /// the states x_i(t) with their events.
    Render {
        /// The run directory: with checkpoints/ the episode is evaluated again (`--seed`);
        /// without, its eval_trace.json is drawn.
        run: PathBuf,
        /// The SVG file to write.
        #[arg(long)]
        out: PathBuf,
        /// Which of the first evaluation episodes (0 to 3).
        #[arg(long, default_value_t = 0)]
        episode: usize,
        /// Seed of the evaluation (default: the run's train.seed, as in its final evaluation).
        #[arg(long)]
        seed: Option<u64>,
    },
    /// Draw one metric of several runs over environment steps as an SVG chart.
    Plot {
        /// Run directories (each with a metrics.csv).
        #[arg(required = true)]
        runs: Vec<PathBuf>,
        /// The metrics.csv column to draw.
        #[arg(long, default_value = "episode_return")]
        metric: String,
        /// The chart's title (default: the metric).
        #[arg(long)]
        title: Option<String>,
        /// Where to write the SVG.
        #[arg(long)]
        out: PathBuf,
        /// One line per group of runs with the same parent directory (the seeds of a sweep
        /// point), their mean.
        #[arg(long)]
        seed_mean: bool,
    },
    /// The paper's kinds of figure and a table from finished runs (run directories or sweep
    /// records): return with a band over seeds, events of an evaluation episode, inter-event
    /// times, the integrators' states and V, return against trigger rate, and the table's
    /// figures against any numeric key a variant's groups sweep; index.md and index.html.
    Report {
        /// Run directories (each with config.toml, summary.json, metrics.csv and, for the event
        /// figures, eval_trace.json); the seeds of one configuration share a parent directory.
        #[arg(required = true)]
        runs: Vec<PathBuf>,
        /// Where to write the figures and the index.
        #[arg(long)]
        out: PathBuf,
    },
    /// Measure speed.
    Bench {
        #[command(subcommand)]
        target: BenchTarget,
    },
    /// Queue an experiment on a learner; prints its id as the last line.
    Submit {
        /// The experiment config (TOML).
        config: PathBuf,
        /// Override a config field, e.g. `--set train.seed=3` (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        overrides: Vec<String>,
        /// Seeds to run one after another, e.g. `0,1,2` (default: the config's train.seed).
        #[arg(long, value_delimiter = ',')]
        seeds: Vec<u64>,
        #[command(flatten)]
        learner: LearnerArgs,
    },
    /// List the learner's experiments.
    List {
        #[command(flatten)]
        learner: LearnerArgs,
    },
    /// Show one experiment: state, progress, latest return and trigger rate, accounting.
    Status {
        id: String,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        learner: LearnerArgs,
    },
    /// Follow an experiment with a progress bar until it ends.
    Watch {
        id: String,
        #[command(flatten)]
        learner: LearnerArgs,
    },
    /// Cancel a queued or running experiment.
    Cancel {
        id: String,
        #[command(flatten)]
        learner: LearnerArgs,
    },
}

/// Where the learner is.
#[derive(clap::Args)]
struct LearnerArgs {
    /// The learner's URL.
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    learner: String,
    /// The learner's token.
    #[arg(long, env = "ETMAPG_TOKEN", hide_env_values = true)]
    token: Option<String>,
}

#[derive(Subcommand)]
enum BenchTarget {
    /// Train a config briefly and count the FLOPs of its training per env step (from the
    /// model's weight matrices), the rate reached and its share of one core's peak; one JSON
    /// object.
    Flops {
        /// The experiment config (TOML).
        config: PathBuf,
        /// Override a config key, KEY=VALUE (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        overrides: Vec<String>,
        /// Env steps to train (replaces train.total_env_steps).
        #[arg(long, default_value_t = 500_000)]
        env_steps: u64,
    },
    /// Time the learner's costs per env step apart: collecting a batch (environments, triggers,
    /// the policy server in-process) and updating on it (with publishing the new weights), the
    /// loop of `etmapg train` on one thread without its gRPC; one JSON object.
    Update {
        /// The experiment config (TOML).
        config: PathBuf,
        /// Override a config key, KEY=VALUE (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        overrides: Vec<String>,
        /// Batches to collect and update on.
        #[arg(long, default_value_t = 40)]
        updates: u64,
    },
    /// Time a dense layer's three matrix products (forward, input gradient, weight gradient) in
    /// gemm and in the model's sixteen-lane kernel, checking that both give the same bits; one
    /// JSON object per line.
    Products {
        /// Rows of the batch (a simple_spread minibatch: 16 x 128 / 4 env steps x 3 agents).
        #[arg(long, default_value_t = 1536)]
        rows: usize,
        /// Layers as INPUTSxOUTPUTS (default: simple_spread IPPO's encoder, action head and
        /// value head).
        #[arg(long, value_delimiter = ',', default_value = "21x64,64x64,64x5,64x1")]
        layers: Vec<String>,
        /// Rounds per implementation, alternating; the fastest is kept.
        #[arg(long, default_value_t = 20)]
        rounds: usize,
        /// Products per round.
        #[arg(long, default_value_t = 50)]
        reps: usize,
    },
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
    /// Act round trips on loopback gRPC: p50, p99 and actions/s with concurrent actors.
    Act {
        /// Concurrent actors, each with its own connection and Act stream.
        #[arg(long, default_value_t = 1)]
        actors: usize,
        /// Triggered agents per request (48: 16 spread instances, every agent triggering).
        #[arg(long, default_value_t = 48)]
        agents: usize,
        #[arg(long, default_value_t = 5.0)]
        seconds: f64,
    },
    /// The learner's trajectory ingest: real spread rollouts (16 x 128 steps) uploaded back to
    /// back over loopback gRPC.
    Ingest {
        #[arg(long, default_value_t = 200)]
        rollouts: u64,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    etmapg_common::process::single_threaded_tensor_ops();
    etmapg_common::process::keep_freed_memory();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!(
                "etmapg: error: {}",
                etmapg_common::process::printable(&format!("{err:#}"))
            );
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
        Command::Train {
            config,
            overrides,
            out,
            resume,
        } => {
            let resuming = resume.is_some();
            let (config, out) = match (resume, config) {
                (Some(dir), _) => {
                    let config = train::resume_config(&dir)?;
                    if !train::resumes_exactly(&dir)? {
                        eprintln!(
                            "warning: the checkpoint holds no actor state (it was written by the \
                             learner service or an older etmapg): the run continues from the \
                             learner's state with fresh environments, so its metrics will differ \
                             from a run never stopped"
                        );
                    }
                    (config, dir)
                }
                (None, Some(path)) => {
                    let text = std::fs::read_to_string(&path)
                        .with_context(|| format!("cannot read {}", path.display()))?;
                    let config = ExperimentConfig::load(&text, &overrides)
                        .map_err(|err| anyhow::anyhow!("{}: {err}", path.display()))?;
                    let out = out.unwrap_or_else(|| default_run_dir(&config));
                    (config, out)
                }
                (None, None) => unreachable!("clap requires a config without --resume"),
            };
            let options = train::RunOptions {
                resume: resuming,
                ctrl_c: true,
            };
            let verb = if options.resume {
                "resuming"
            } else {
                "training into"
            };
            eprintln!("{verb} {}", out.display());
            let mut progress =
                ProgressBarReport::new(config.num_updates() * config.batch_env_steps() as u64);
            let summary = match train::run(&config, &out, &mut progress, &options)? {
                train::Ended::Finished(summary) => *summary,
                train::Ended::Interrupted { updates } => {
                    eprintln!(
                        "stopped after update {updates} of {}; continue with: etmapg train --resume {}",
                        config.num_updates(),
                        out.display()
                    );
                    std::process::exit(130);
                }
            };
            eprintln!(
                "done: eval return {:.3} +- {:.3} (standard error, {} episodes), trigger rate {:.3}, {:.0} env steps/s; results in {}",
                summary.eval_return_mean,
                summary.eval_return_se,
                summary.eval_episodes,
                summary.eval_trigger_rate,
                summary.env_steps_per_s,
                out.display()
            );
            println!("{}", serde_json::to_string(&summary)?);
        }
        Command::Sweep {
            file,
            jobs,
            learner,
            token,
            out,
            report_only,
            record,
        } => {
            let mut sweep = Sweep::load(&file, out)?;
            if let Some(record) = record {
                sweep = sweep.with_records(record);
            }
            let done = sweep.runs.iter().filter(|r| sweep.finished(r)).count();
            let variants: std::collections::BTreeSet<&str> = sweep
                .file
                .variants
                .iter()
                .map(|v| v.name.as_str())
                .collect();
            eprintln!(
                "sweep {}: {} runs ({} variants, {} points in all, with their seeds), {done} finished, in {}",
                sweep.file.name,
                sweep.runs.len(),
                variants.len(),
                sweep.points.iter().map(|(_, p)| p.len()).sum::<usize>(),
                sweep.out.display()
            );
            if !report_only {
                // A finished run trained with another config would be neither trained again nor
                // reported for what it is: refused before anything trains.
                sweep.check_configs()?;
                let bar = indicatif::ProgressBar::new(sweep.runs.len() as u64);
                bar.set_style(
                    indicatif::ProgressStyle::with_template(
                        "{elapsed_precise} [{bar:30}] {pos}/{len} runs  {msg}",
                    )
                    .expect("the template is valid")
                    .progress_chars("=> "),
                );
                bar.set_position(done as u64);
                let progress =
                    |run: &etmapg::sweep::Run,
                     result: &anyhow::Result<etmapg_learner::run::Summary>| {
                        bar.inc(1);
                        let what = format!("{}/{}/seed{}", run.variant, run.point.label, run.seed);
                        let line = match result {
                            Ok(s) => format!(
                                "{what}: return {:.3} +- {:.3}, trigger rate {:.3}",
                                s.eval_return_mean, s.eval_return_se, s.eval_trigger_rate
                            ),
                            Err(err) => format!("{what}: failed: {err:#}"),
                        };
                        // Without a terminal the bar is hidden, and so would its lines be.
                        if bar.is_hidden() {
                            eprintln!("{line}");
                        } else {
                            bar.println(line);
                        }
                    };
                let trained = match &learner {
                    Some(url) => {
                        etmapg::remote_sweep::train(&sweep, url, token.as_deref(), &progress)
                    }
                    None => {
                        let exe = std::env::current_exe().context("locating the etmapg binary")?;
                        sweep.train(&exe, jobs, &progress)
                    }
                };
                bar.finish();
                // The finished runs are reported even when others failed.
                println!("{}", sweep.report()?);
                trained?;
            } else {
                println!("{}", sweep.report()?);
            }
        }
        Command::Eval {
            run,
            episodes,
            seed,
            out,
            trace,
            set,
            every_step,
        } => {
            let deciding = if every_step {
                Deciding::EveryStep
            } else {
                Deciding::AsTrained
            };
            let (report, traced) = etmapg::eval::eval_run(&run, episodes, seed, &set, deciding)?;
            if let Some(path) = trace {
                std::fs::write(&path, serde_json::to_vec(&traced)?)
                    .with_context(|| format!("writing {}", path.display()))?;
            }
            let json = serde_json::to_string(&report)?;
            if let Some(out) = out {
                std::fs::write(&out, format!("{json}\n"))
                    .with_context(|| format!("writing {}", out.display()))?;
            }
            println!("{json}");
        }
        Command::Render {
            run,
            out,
            episode,
            seed,
        } => {
            let (trace, seed) = etmapg::render::trace_of(&run, episode, seed)?;
            let caption = etmapg::render::Caption {
                run: run.display().to_string(),
                seed,
                episode,
            };
            let svg = etmapg::render::render(&trace, &caption)?;
            etmapg::render::write(&out, &svg)?;
            println!("{}", out.display());
        }
        Command::Plot {
            runs,
            metric,
            title,
            out,
            seed_mean,
        } => {
            let runs: Vec<&std::path::Path> = runs.iter().map(PathBuf::as_path).collect();
            let title = title.as_deref().unwrap_or(&metric);
            let chart = if seed_mean {
                etmapg::plot::seed_mean_chart(&runs, &metric, title)?
            } else {
                etmapg::plot::chart(&runs, &metric, title)?
            };
            std::fs::write(&out, chart.to_svg())
                .with_context(|| format!("cannot write {}", out.display()))?;
        }
        Command::Report { runs, out } => {
            let written = etmapg::report::report(&runs, &out)?;
            eprintln!("wrote {} files into {}", written.len(), out.display());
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
        Command::Bench {
            target:
                BenchTarget::Products {
                    rows,
                    layers,
                    rounds,
                    reps,
                },
        } => {
            let layers = layers
                .iter()
                .map(|layer| {
                    let parsed = layer
                        .split_once('x')
                        .and_then(|(i, o)| Some((i.parse().ok()?, o.parse().ok()?)));
                    parsed.ok_or_else(|| {
                        anyhow::anyhow!(
                            "--layers: expected INPUTSxOUTPUTS such as 64x64, got {layer:?}"
                        )
                    })
                })
                .collect::<anyhow::Result<Vec<(usize, usize)>>>()?;
            for row in bench_products(rows, &layers, rounds, reps)? {
                println!("{}", serde_json::to_string(&row)?);
            }
        }
        Command::Bench {
            target:
                BenchTarget::Act {
                    actors,
                    agents,
                    seconds,
                },
        } => {
            anyhow::ensure!(
                seconds.is_finite() && seconds > 0.0,
                "--seconds: must be a positive number"
            );
            let report =
                etmapg::bench_grpc::bench_act(actors, agents, Duration::from_secs_f64(seconds))?;
            println!("{}", serde_json::to_string(&report)?);
        }
        Command::Bench {
            target:
                BenchTarget::Flops {
                    config,
                    overrides,
                    env_steps,
                },
        } => {
            let text = std::fs::read_to_string(&config)
                .with_context(|| format!("cannot read {}", config.display()))?;
            let mut overrides = overrides;
            overrides.push(format!("train.total_env_steps={env_steps}"));
            let config = ExperimentConfig::load(&text, &overrides)
                .map_err(|err| anyhow::anyhow!("{}: {err}", config.display()))?;
            let dir = tempfile::tempdir().context("a scratch directory")?;
            let report = etmapg::flops::bench_flops(&config, &dir.path().join("run"))?;
            println!("{}", serde_json::to_string(&report)?);
        }
        Command::Bench {
            target:
                BenchTarget::Update {
                    config,
                    overrides,
                    updates,
                },
        } => {
            let text = std::fs::read_to_string(&config)
                .with_context(|| format!("cannot read {}", config.display()))?;
            let config = ExperimentConfig::load(&text, &overrides)
                .map_err(|err| anyhow::anyhow!("{}: {err}", config.display()))?;
            let report = etmapg::bench_update::bench_update(&config, updates)?;
            println!("{}", serde_json::to_string(&report)?);
        }
        Command::Bench {
            target: BenchTarget::Ingest { rollouts },
        } => {
            let report = etmapg::bench_grpc::bench_ingest(rollouts)?;
            println!("{}", serde_json::to_string(&report)?);
        }
        Command::Submit {
            config,
            overrides,
            seeds,
            learner,
        } => {
            let text = std::fs::read_to_string(&config)
                .with_context(|| format!("cannot read {}", config.display()))?;
            let id = client::submit(
                &learner.learner,
                learner.token.as_deref(),
                &text,
                &overrides,
                &seeds,
            )
            .map_err(|err| anyhow::anyhow!("{}: {err:#}", config.display()))?;
            eprintln!("submitted {} to {}", config.display(), learner.learner);
            println!("{id}");
        }
        Command::List { learner } => {
            let experiments = client::list(&learner.learner, learner.token.as_deref())?;
            println!(
                "{:<10} {:<10} {:>5} {:>22} {:>10} {:>8}",
                "id", "state", "run", "env steps", "return", "trigger"
            );
            for e in &experiments {
                println!(
                    "{:<10} {:<10} {:>5} {:>22} {:>10.3} {:>8.3}",
                    e.id,
                    client::state_name(e),
                    format!("{}/{}", e.run + 1, e.seeds.len()),
                    format!("{}/{}", e.env_steps, e.total_env_steps),
                    e.latest_return,
                    e.latest_trigger_rate
                );
            }
        }
        Command::Status { id, json, learner } => {
            let e = client::get(&learner.learner, learner.token.as_deref(), &id)?;
            if json {
                println!("{}", client::status_json(&e));
            } else {
                println!("{}", client::status_text(&e));
            }
        }
        Command::Watch { id, learner } => {
            let e = client::watch(&learner.learner, learner.token.as_deref(), &id)?;
            println!("{}", client::status_text(&e));
            anyhow::ensure!(
                e.state() == etmapg_proto::ExperimentState::Done,
                "experiment {id} ended {}",
                client::state_name(&e)
            );
        }
        Command::Cancel { id, learner } => {
            let e = client::cancel(&learner.learner, learner.token.as_deref(), &id)?;
            println!("{}", client::status_text(&e));
        }
    }
    Ok(())
}

/// `runs/{env}__{mode}__{algo}__s{seed}__{unix time}`.
fn default_run_dir(config: &ExperimentConfig) -> PathBuf {
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let mode = format!("{:?}", config.trigger.mode).to_lowercase();
    let algo = format!("{:?}", config.algo.name).to_lowercase();
    PathBuf::from("runs").join(format!(
        "{}__{mode}__{algo}__s{}__{now}",
        config.env.name(),
        config.train.seed
    ))
}
