//! The learner: turns a rollout into one update of the model and a new policy version. It owns
//! the model, the optimiser, the value normaliser and the minibatch generator; actors and the
//! policy server receive its weights by version.

use anyhow::Context;
use candle::Var;
use etmapg_common::config::{AlgoName, ExperimentConfig};
use etmapg_common::env::{Env, EnvSpec};
use etmapg_common::model::{ModelSpec, Part, PolicyModel, Weights};
use etmapg_common::rng::Rng;
use etmapg_common::trajectory::Rollout;

use crate::algo::gae::{Samples, gae};
use crate::algo::ppo::{PpoStep, Targets};
use crate::algo::{Batch, LossStats, NextValue, a2c, explained_variance, ppo};
use crate::optim::{Adam, Clip};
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
    clip_groups: Vec<usize>,
    pub(crate) adam: Adam,
    pub(crate) value_norm: Option<ValueNorm>,
    pub(crate) rng: Rng,
    pub(crate) policy_version: u64,
    pub(crate) updates: u64,
    pub(crate) env_steps: u64,
    state_env: Box<dyn Env>,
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

    /// One update on `rollout`; the policy version goes up by one.
    pub fn update(&mut self, rollout: &Rollout) -> anyhow::Result<UpdateStats> {
        let penalty = self.config.penalty_at(self.env_steps);
        let batch = Batch::new(
            rollout,
            self.model.spec(),
            self.state_env.as_ref(),
            penalty as f32,
        )?;
        let critic_out = self
            .model
            .value(&batch.critic_in)?
            .detach()
            .to_vec1::<f32>()?;
        let bootstrap_out = self
            .model
            .value(&batch.bootstrap_in)?
            .detach()
            .to_vec1::<f32>()?;
        let denormalize = |v: f32| {
            self.value_norm
                .as_ref()
                .map_or(v, |norm| norm.denormalize(v))
        };
        let values: Vec<f32> = critic_out.iter().map(|&v| denormalize(v)).collect();
        let next_values: Vec<f32> = batch
            .next_value_source
            .iter()
            .map(|source| match *source {
                NextValue::Sample(i) => values[i],
                NextValue::Bootstrap(i) => denormalize(bootstrap_out[i]),
                NextValue::End => 0.0,
            })
            .collect();
        let lanes = rollout.num_envs * rollout.n_agents;
        let algo = &self.config.algo;
        let samples = Samples {
            rewards: &batch.penalised_reward,
            values: &values,
            next_values: &next_values,
            truncated: &batch.truncated,
        };
        let (advantages, returns) =
            gae(rollout.steps, lanes, &samples, algo.gamma, algo.gae_lambda);
        // In the critic's units: with value normalisation, the statistics take in the new returns
        // and the critic's output layer is rescaled so that its predictions stay what they were
        // (the old outputs are converted the same way).
        let (targets, old_values): (Vec<f32>, Vec<f32>) = match &mut self.value_norm {
            Some(norm) => {
                if let Some(rescale) = norm.update(&returns) {
                    self.model
                        .rescale_value_output(rescale.scale, rescale.shift)?;
                }
                (
                    returns.iter().map(|&r| norm.normalize(r)).collect(),
                    values.iter().map(|&v| norm.normalize(v)).collect(),
                )
            }
            None => (returns.clone(), critic_out),
        };
        let num_updates = self.config.num_updates().max(1) as f64;
        let base_lr = self.config.train.lr;
        let lr = if algo.anneal_lr {
            base_lr * (1.0 - self.updates as f64 / num_updates).max(0.0)
        } else {
            base_lr
        };
        let update_targets = Targets {
            advantages: &advantages,
            returns: &targets,
            old_values: &old_values,
        };
        let clip = Clip {
            max_norm: algo.max_grad_norm,
            groups: &self.clip_groups,
            separately: algo.clip_separately,
        };
        let losses = match algo.name {
            AlgoName::Ippo | AlgoName::Mappo => {
                let step = PpoStep {
                    config: algo,
                    epochs: self.config.train.epochs,
                    minibatches: self.config.train.minibatches,
                    lr,
                    threads: self.config.train.update_threads,
                    clip,
                };
                ppo::update(
                    &self.model,
                    &self.vars,
                    &mut self.adam,
                    &batch,
                    &update_targets,
                    &step,
                    &mut self.rng,
                )?
            }
            AlgoName::Ia2c => a2c::update(
                &self.model,
                &self.vars,
                &mut self.adam,
                &batch,
                &update_targets,
                &a2c::A2cStep {
                    config: algo,
                    lr,
                    clip,
                },
            )?,
        };
        let policy_lag = rollout
            .policy_version
            .iter()
            .map(|&v| self.policy_version.saturating_sub(v))
            .max()
            .unwrap_or(0);
        self.policy_version += 1;
        self.updates += 1;
        self.env_steps += rollout.env_steps() as u64;
        Ok(UpdateStats {
            losses,
            explained_variance: explained_variance(&values, &returns),
            lr,
            penalty,
            policy_lag,
        })
    }
}
