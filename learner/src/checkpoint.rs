//! Checkpoints: the model's variables as safetensors (`model.safetensors`, loadable by PyTorch's
//! `safetensors`), the optimiser's moments as safetensors (`optimizer.safetensors`), and a JSON
//! sidecar (`state.json`) with the config, policy version, step counters, the optimiser's step,
//! the value normaliser and the minibatch generator's state, so that a learner resumes exactly
//! where it stopped.

use std::collections::HashMap;
use std::path::Path;

use anyhow::Context;
use candle::{Device, Tensor};
use etmapg_common::config::ExperimentConfig;
use etmapg_common::rng::Rng;
use serde::{Deserialize, Serialize};

use crate::learner::Learner;
use crate::value_norm::ValueNorm;

/// The sidecar.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointState {
    pub format: u32,
    pub config_toml: String,
    pub policy_version: u64,
    pub updates: u64,
    pub env_steps: u64,
    pub adam_step: u64,
    /// The value normaliser's moving averages: of the means, of the mean squares, of 1.
    pub value_norm: Option<(f64, f64, f64)>,
    pub rng_state: [u64; 4],
}

/// 2: the value normaliser's statistics are moving averages (1 held a mean, variance, count).
const FORMAT: u32 = 2;

impl Learner {
    /// Writes a checkpoint into `dir` (created if needed). Files are written under temporary
    /// names and renamed, sidecar last, so that a crash never leaves a torn checkpoint.
    pub fn save_checkpoint(&self, dir: &Path) -> anyhow::Result<()> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let tmp = |name: &str| dir.join(format!(".{name}.tmp"));
        self.model
            .save(&tmp("model.safetensors"))
            .context("writing the model")?;
        let mut moments = HashMap::new();
        for (i, name) in self.var_names.iter().enumerate() {
            let shape = self.vars[i].shape().clone();
            moments.insert(
                format!("m.{name}"),
                Tensor::from_slice(&self.adam.first_moment[i], &shape, &Device::Cpu)?,
            );
            moments.insert(
                format!("v.{name}"),
                Tensor::from_slice(&self.adam.second_moment[i], &shape, &Device::Cpu)?,
            );
        }
        candle::safetensors::save(&moments, tmp("optimizer.safetensors"))
            .context("writing the optimizer")?;
        let state = CheckpointState {
            format: FORMAT,
            config_toml: self.config.to_toml(),
            policy_version: self.policy_version,
            updates: self.updates,
            env_steps: self.env_steps,
            adam_step: self.adam.step,
            value_norm: self
                .value_norm
                .as_ref()
                .map(|n| (n.mean_ema, n.mean_sq_ema, n.debias)),
            rng_state: self.rng.state(),
        };
        std::fs::write(tmp("state.json"), serde_json::to_vec_pretty(&state)?)?;
        for name in ["model.safetensors", "optimizer.safetensors", "state.json"] {
            std::fs::rename(tmp(name), dir.join(name))
                .with_context(|| format!("installing {name}"))?;
        }
        Ok(())
    }

    /// A learner restored from a checkpoint written by [`Learner::save_checkpoint`].
    pub fn load_checkpoint(dir: &Path) -> anyhow::Result<Self> {
        let state: CheckpointState = serde_json::from_slice(
            &std::fs::read(dir.join("state.json"))
                .with_context(|| format!("reading {}/state.json", dir.display()))?,
        )
        .context("parsing state.json")?;
        anyhow::ensure!(
            state.format == FORMAT,
            "checkpoint format {} is not {FORMAT}",
            state.format
        );
        let config = ExperimentConfig::load(&state.config_toml, &[])
            .map_err(|e| anyhow::anyhow!("checkpoint config: {e}"))?;
        let mut learner = Learner::new(&config)?;
        learner
            .model
            .load(&dir.join("model.safetensors"))
            .context("reading the model")?;
        let moments = candle::safetensors::load(dir.join("optimizer.safetensors"), &Device::Cpu)
            .context("reading the optimizer")?;
        for (i, name) in learner.var_names.iter().enumerate() {
            let get = |key: String| -> anyhow::Result<Vec<f32>> {
                let t = moments
                    .get(&key)
                    .with_context(|| format!("optimizer state lacks {key}"))?;
                Ok(t.flatten_all()?.to_vec1::<f32>()?)
            };
            learner.adam.first_moment[i] = get(format!("m.{name}"))?;
            learner.adam.second_moment[i] = get(format!("v.{name}"))?;
        }
        learner.adam.step = state.adam_step;
        learner.value_norm = state
            .value_norm
            .map(|(mean_ema, mean_sq_ema, debias)| ValueNorm {
                beta: config.algo.value_norm_beta,
                mean_ema,
                mean_sq_ema,
                debias,
            });
        learner.rng = Rng::from_state(state.rng_state);
        learner.policy_version = state.policy_version;
        learner.updates = state.updates;
        learner.env_steps = state.env_steps;
        Ok(learner)
    }
}
