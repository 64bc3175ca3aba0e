//! The learner: turns a rollout into one update of the model and a new policy version
//! ([`Learner::update`], written top to bottom in `algo/update.rs`). It owns the model, the
//! optimiser, the value normaliser and the minibatch generator; actors and the policy server
//! receive its weights by version.

use anyhow::Context;
use candle::Var;
use etmapg_common::config::ExperimentConfig;
use etmapg_common::env::{Env, EnvSpec};
use etmapg_common::model::{ModelSpec, Part, PolicyModel, Weights};
use etmapg_common::rng::Rng;

use crate::algo::LossStats;
use crate::optim::Adam;
use crate::value_norm::ValueNorm;

/// What one update did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateStats {
    pub losses: LossStats,
    pub explained_variance: f64,
    /// Learning rate used.
    pub lr: f64,
    /// The trigger penalty Psi applied to the rollout's penalised events.
    pub penalty: f64,
    /// Largest difference between the learner's version and a decision's version in the batch.
    pub policy_lag: u64,
}

/// The learner of one run.
pub struct Learner {
    pub(crate) config: ExperimentConfig,
    pub(crate) model: PolicyModel,
    pub(crate) vars: Vec<Var>,
    pub(crate) var_names: Vec<String>,
    /// Per variable: 0 for the policy's, 1 for the critic's (the gradient clip's groups).
    pub(crate) clip_groups: Vec<usize>,
    pub(crate) adam: Adam,
    pub(crate) value_norm: Option<ValueNorm>,
    pub(crate) rng: Rng,
    pub(crate) policy_version: u64,
    pub(crate) updates: u64,
    pub(crate) env_steps: u64,
    pub(crate) state_env: Box<dyn Env>,
}

impl Learner {
    /// A learner with freshly initialised weights (from `train.seed`) at policy version 0.
    pub fn new(config: &ExperimentConfig) -> anyhow::Result<Self> {
        let state_env = config.env.build();
        let spec = ModelSpec::new(config, state_env.spec());
        let model = PolicyModel::new(spec, config.train.seed).context("building the model")?;
        let named = model.named_vars();
        let sizes: Vec<usize> = named.iter().map(|(_, v)| v.elem_count()).collect();
        Ok(Self {
            config: config.clone(),
            var_names: named.iter().map(|(n, _)| n.clone()).collect(),
            clip_groups: named
                .iter()
                .map(|(n, _)| usize::from(Part::of(n) == Some(Part::Critic)))
                .collect(),
            vars: named.into_iter().map(|(_, v)| v).collect(),
            adam: Adam::new(&sizes),
            value_norm: config
                .algo
                .value_norm
                .then(|| ValueNorm::new(config.algo.value_norm_beta)),
            rng: Rng::stream(config.train.seed, 4),
            policy_version: 0,
            updates: 0,
            env_steps: 0,
            model,
            state_env,
        })
    }

    pub fn config(&self) -> &ExperimentConfig {
        &self.config
    }

    pub fn env_spec(&self) -> &EnvSpec {
        self.state_env.spec()
    }

    pub fn model(&self) -> &PolicyModel {
        &self.model
    }

    pub fn policy_version(&self) -> u64 {
        self.policy_version
    }

    pub fn updates(&self) -> u64 {
        self.updates
    }

    pub fn env_steps(&self) -> u64 {
        self.env_steps
    }

    /// The current weights of the variables of `parts` (all if empty).
    pub fn weights(&self, parts: &[Part]) -> anyhow::Result<Weights> {
        Ok(self.model.weights(parts)?)
    }
}
