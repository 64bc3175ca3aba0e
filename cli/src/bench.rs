//! `etmapg bench env`: how fast the vectorised environments step, with uniformly random actions
//! (continuous ones uniform in their range).
//! Each thread steps its own share of the instances; an env step is one transition of one
//! instance, an agent step one agent's part of it.
//!
//! `etmapg bench products`: how long a dense layer's three matrix products take in `gemm` and in
//! the model's sixteen-lane kernel, which must give the same bits.

use std::sync::Barrier;
use std::time::{Duration, Instant};

use etmapg_common::env::{ActionSpace, Actions, EnvConfig, make_vec_env};
use etmapg_common::model::ops::{LayerProduct, layer_product};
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
                    let mut rng = Rng::stream(seed, 1_000_000 + t as u64);
                    let agents = share * spec.n_agents;
                    let mut actions = vec![0u32; agents];
                    let mut values = vec![0f32; agents * spec.actions.continuous_dim()];
                    barrier.wait();
                    let start = Instant::now();
                    let mut steps = 0u64;
                    while start.elapsed() < duration {
                        match spec.actions {
                            ActionSpace::Discrete { n } => {
                                for action in &mut actions {
                                    *action = rng.below(n as u32);
                                }
                                vec_env.step(Actions::Discrete(&actions));
                            }
                            ActionSpace::Continuous { low, high, .. } => {
                                for value in &mut values {
                                    *value = rng.uniform(f64::from(low), f64::from(high)) as f32;
                                }
                                vec_env.step(Actions::Continuous(&values));
                            }
                        }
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

/// One layer product's timings.
#[derive(Debug, Clone, Serialize)]
pub struct ProductBenchRow {
    pub rows: usize,
    pub inputs: usize,
    pub outputs: usize,
    pub product: LayerProduct,
    /// The fastest of the rounds, per product, in microseconds.
    pub gemm_us: f64,
    /// `None` where the kernel leaves the shape to `gemm` or the processor lacks AVX-512.
    pub kernel_us: Option<f64>,
    /// `gemm_us / kernel_us`.
    pub speedup: Option<f64>,
    /// Whether training runs this product in the kernel (it leaves outputs narrower than 16 to
    /// `gemm`).
    pub training_uses_kernel: bool,
}

/// Times each product of each `(inputs, outputs)` layer at `rows` rows: `rounds` rounds of `reps`
/// products per implementation, alternating, the fastest round kept. Fails if the two give
/// different bits.
pub fn bench_products(
    rows: usize,
    layers: &[(usize, usize)],
    rounds: usize,
    reps: usize,
) -> anyhow::Result<Vec<ProductBenchRow>> {
    anyhow::ensure!(rows > 0, "--rows: must be at least 1");
    anyhow::ensure!(
        rounds > 0 && reps > 0,
        "--rounds and --reps: must be at least 1"
    );
    let values = |n: usize, phase: f32| -> Vec<f32> {
        (0..n).map(|i| ((i as f32 + phase) * 0.731).sin()).collect()
    };
    let mut report = Vec::new();
    for &(inputs, outputs) in layers {
        anyhow::ensure!(
            inputs > 0 && outputs > 0,
            "--layers: {inputs}x{outputs} has no weights"
        );
        let dims = (rows, inputs, outputs);
        let (x, w, grad) = (
            values(rows * inputs, 0.3),
            values(outputs * inputs, 1.1),
            values(rows * outputs, 4.2),
        );
        for product in [
            LayerProduct::Forward,
            LayerProduct::InputGradient,
            LayerProduct::WeightGradient,
        ] {
            let run = |wide: bool| layer_product(product, wide, dims, &x, &w, &grad).0;
            let training_uses_kernel = layer_product(product, false, dims, &x, &w, &grad).1;
            let reference = run(false).expect("gemm takes every shape");
            let takes = match run(true) {
                Some(got) => {
                    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>();
                    anyhow::ensure!(
                        bits(&got) == bits(&reference),
                        "the kernel and gemm differ on {product:?} of {inputs}x{outputs}"
                    );
                    true
                }
                None => false,
            };
            let time = |wide: bool| {
                let start = Instant::now();
                for _ in 0..reps {
                    std::hint::black_box(run(wide));
                }
                start.elapsed().as_secs_f64() * 1e6 / reps as f64
            };
            let (mut gemm_us, mut kernel_us) = (f64::MAX, f64::MAX);
            for _ in 0..rounds {
                gemm_us = gemm_us.min(time(false));
                if takes {
                    kernel_us = kernel_us.min(time(true));
                }
            }
            let kernel_us = takes.then_some(kernel_us);
            report.push(ProductBenchRow {
                rows,
                inputs,
                outputs,
                product,
                gemm_us,
                kernel_us,
                speedup: kernel_us.map(|k| gemm_us / k),
                training_uses_kernel,
            });
        }
    }
    Ok(report)
}
