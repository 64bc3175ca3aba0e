//! `etmapg bench env`: how fast the vectorised environments step, with uniformly random actions.
//! Each thread steps its own share of the instances; an env step is one transition of one
//! instance, an agent step one agent's part of it.

use std::sync::Barrier;
use std::time::{Duration, Instant};

use etmapg_common::env::{EnvConfig, make_vec_env};
use etmapg_common::rng::Rng;
use serde::Serialize;

/// What a benchmark run measured.
#[derive(Debug, Clone, Serialize)]
pub struct EnvBenchReport {
    pub env: String,
    pub n_agents: usize,
    pub envs: usize,
    pub threads: usize,
    pub seconds: f64,
    pub env_steps: u64,
    pub env_steps_per_s: f64,
    pub agent_steps_per_s: f64,
}

/// Steps `envs` instances of `config`, split over `threads` threads, for `duration`.
pub fn bench_env(
    config: &EnvConfig,
    envs: usize,
    threads: usize,
    duration: Duration,
    seed: u64,
) -> anyhow::Result<EnvBenchReport> {
    anyhow::ensure!(threads >= 1, "--threads: must be at least 1");
    anyhow::ensure!(
        envs >= threads,
        "--envs: must be at least the number of threads ({threads})"
    );
    let spec = config.spec();
    let barrier = Barrier::new(threads);
    let results: Vec<anyhow::Result<(u64, Duration)>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let share = envs / threads + usize::from(t < envs % threads);
                let barrier = &barrier;
                scope.spawn(move || -> anyhow::Result<(u64, Duration)> {
                    let mut vec_env = make_vec_env(config, share, seed.wrapping_add(t as u64))?;
                    let n_actions = spec.n_actions as u32;
                    let mut rng = Rng::stream(seed, 1_000_000 + t as u64);
                    let mut actions = vec![0u32; share * spec.n_agents];
                    barrier.wait();
                    let start = Instant::now();
                    let mut steps = 0u64;
                    while start.elapsed() < duration {
                        for action in &mut actions {
                            *action = rng.below(n_actions);
                        }
                        vec_env.step(&actions);
                        steps += share as u64;
                    }
                    Ok((steps, start.elapsed()))
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("benchmark threads do not panic"))
            .collect()
    });
    let mut env_steps = 0;
    let mut elapsed = Duration::ZERO;
    for result in results {
        let (steps, took) = result?;
        env_steps += steps;
        elapsed = elapsed.max(took);
    }
    let seconds = elapsed.as_secs_f64();
    let env_steps_per_s = env_steps as f64 / seconds;
    Ok(EnvBenchReport {
        env: spec.name.to_string(),
        n_agents: spec.n_agents,
        envs,
        threads,
        seconds,
        env_steps,
        env_steps_per_s,
        agent_steps_per_s: env_steps_per_s * spec.n_agents as f64,
    })
}
