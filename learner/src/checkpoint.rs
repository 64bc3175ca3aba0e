//! Checkpoints: the model's variables as safetensors (`model-<updates>.safetensors`, loadable by
//! PyTorch's `safetensors`), the optimiser's moments as safetensors
//! (`optimizer-<updates>.safetensors`), and a JSON sidecar (`state.json`) naming them, with the
//! config, policy version, step counters, the optimiser's step, the value normaliser and the
//! minibatch generator's state, so that a learner resumes exactly where it stopped. In the
//! embedded mode the sidecar also names `actor-<updates>.json`, the actor's state after the
//! rollout of the checkpoint's last update (its environments, trigger state and sampling
//! streams, and the policy server's for its session), so that `etmapg train --resume` continues
//! with the same bits as a run that was never stopped.
//!
//! A checkpoint appears whole or not at all: the data files of a new checkpoint are written
//! under names of their own, then the sidecar is replaced in one rename, and only then are the
//! previous checkpoint's files removed. A crash at any moment leaves a sidecar that names files
//! written in full, from the same update.

use std::collections::HashMap;
use std::path::Path;

use anyhow::Context;
use candle::{Device, Tensor};
use etmapg_common::config::ExperimentConfig;
use etmapg_common::rng::Rng;
use serde::{Deserialize, Serialize};

use crate::Learner;
use crate::policy_server::SessionState;
use crate::value_norm::ValueNorm;
use etmapg_common::worker::WorkerState;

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
    /// The checkpoint's data files, in the same directory (format 2 had fixed names).
    #[serde(default = "format_2_model")]
    pub model_file: String,
    #[serde(default = "format_2_optimizer")]
    pub optimizer_file: String,
    /// The actor's state, where the checkpoint has it (the embedded mode).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub actor_file: Option<String>,
}

/// The one actor's state at a checkpoint, with the policy server's for its session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActorState {
    /// The policy version the worker collected its last rollout with.
    pub policy_version: u64,
    pub worker: WorkerState,
    pub policy: SessionState,
}

fn format_2_model() -> String {
    "model.safetensors".into()
}

fn format_2_optimizer() -> String {
    "optimizer.safetensors".into()
}

/// 3: data files named per update in the sidecar (2 had fixed names, replaced one by one; 1 held
/// the value normaliser as a mean, variance and count).
const FORMAT: u32 = 3;

impl Learner {
    /// Writes a checkpoint into `dir` (created if needed), with the actor's state if given, whole
    /// or not at all (see the module's documentation).
    pub fn save_checkpoint(&self, dir: &Path, actor: Option<&ActorState>) -> anyhow::Result<()> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let model_file = format!("model-{}.safetensors", self.updates);
        let optimizer_file = format!("optimizer-{}.safetensors", self.updates);
        let actor_file = actor.map(|_| format!("actor-{}.json", self.updates));
        let tmp = |name: &str| dir.join(format!(".{name}.tmp"));
        self.model
            .save(&tmp(&model_file))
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
        candle::safetensors::save(&moments, tmp(&optimizer_file))
            .context("writing the optimizer")?;
        if let (Some(actor), Some(name)) = (actor, &actor_file) {
            std::fs::write(tmp(name), serde_json::to_vec(actor)?).context("writing the actor")?;
        }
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
            model_file: model_file.clone(),
            optimizer_file: optimizer_file.clone(),
            actor_file: actor_file.clone(),
        };
        std::fs::write(tmp("state.json"), serde_json::to_vec_pretty(&state)?)?;
        // Data first, durable, then the sidecar that makes them the checkpoint.
        for name in [&model_file, &optimizer_file]
            .into_iter()
            .chain(&actor_file)
        {
            sync(&tmp(name))?;
            std::fs::rename(tmp(name), dir.join(name))
                .with_context(|| format!("installing {name}"))?;
        }
        sync(&tmp("state.json"))?;
        std::fs::rename(tmp("state.json"), dir.join("state.json"))
            .context("installing state.json")?;
        // What no sidecar names any more: the previous checkpoint, and leftovers of a crash.
        for entry in std::fs::read_dir(dir)? {
            let name = entry?.file_name();
            let name = name.to_string_lossy();
            let data = name.ends_with(".safetensors")
                || name.ends_with(".tmp")
                || (name.starts_with("actor-") && name.ends_with(".json"));
            let named = name == model_file
                || name == optimizer_file
                || actor_file.as_deref() == Some(name.as_ref());
            if data && !named {
                let _ = std::fs::remove_file(dir.join(name.as_ref()));
            }
        }
        Ok(())
    }

    /// A learner restored from a checkpoint written by [`Learner::save_checkpoint`].
    pub fn load_checkpoint(dir: &Path) -> anyhow::Result<Self> {
        let state = read_sidecar(dir)?;
        // Format 2 differs only in its fixed file names, which the defaults above supply.
        anyhow::ensure!(
            state.format == FORMAT || state.format == 2,
            "checkpoint format {} is neither {FORMAT} nor 2",
            state.format
        );
        let config = ExperimentConfig::load(&state.config_toml, &[])
            .map_err(|e| anyhow::anyhow!("checkpoint config: {e}"))?;
        let mut learner = Learner::new(&config)?;
        learner
            .model
            .load(&dir.join(&state.model_file))
            .with_context(|| format!("reading the model, {}", state.model_file))?;
        let moments = candle::safetensors::load(dir.join(&state.optimizer_file), &Device::Cpu)
            .with_context(|| format!("reading the optimizer, {}", state.optimizer_file))?;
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

/// The sidecar of the checkpoint in `dir`.
pub fn read_sidecar(dir: &Path) -> anyhow::Result<CheckpointState> {
    serde_json::from_slice(
        &std::fs::read(dir.join("state.json"))
            .with_context(|| format!("reading {}/state.json", dir.display()))?,
    )
    .context("parsing state.json")
}

/// The actor's state of the checkpoint in `dir`, if it has one.
pub fn load_actor_state(dir: &Path) -> anyhow::Result<Option<ActorState>> {
    let Some(name) = read_sidecar(dir)?.actor_file else {
        return Ok(None);
    };
    let bytes = std::fs::read(dir.join(&name)).with_context(|| format!("reading {name}"))?;
    serde_json::from_slice(&bytes)
        .with_context(|| format!("parsing {name}"))
        .map(Some)
}

/// Flushes `path` to the disk, so that a rename after it never installs a file that a power
/// cut could still lose.
fn sync(path: &Path) -> anyhow::Result<()> {
    std::fs::File::open(path)
        .and_then(|f| f.sync_all())
        .with_context(|| format!("flushing {}", path.display()))
}
