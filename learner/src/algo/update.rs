//! One update, top to bottom: from a rollout to new weights and the next policy version. Each
//! step below is numbered in [`Learner::update`], and each option that changes it is named where
//! it acts (`algo.value_norm`, `algo.anneal_lr`, `algo.clip_separately`, ...). The loss of a PPO
//! minibatch is in `ppo.rs`, A2C's step in `a2c.rs`, the batch and the joint log-probabilities in
//! `mod.rs`.

use candle::Var;
use etmapg_common::config::{AlgoConfig, AlgoName};
use etmapg_common::model::{Macs, PolicyModel};
use etmapg_common::rng::Rng;
use etmapg_common::trajectory::Rollout;

use super::gae::{Samples, gae};
use super::ppo::{Targets, UpdateThreads, minibatch_gradient};
use super::{Batch, LossStats, NextValue, a2c, explained_variance};
use crate::learner::{Learner, UpdateStats};
use crate::optim::{Adam, Clip};

impl Learner {
    /// One update on `rollout`; the policy version goes up by one.
    pub fn update(&mut self, rollout: &Rollout) -> anyhow::Result<UpdateStats> {
        // 1. Every network input rebuilt from the raw rollout with the current parameters, and the
        //    reward less the trigger penalty Psi (ramped over `trigger.penalty_warmup`) at every
        //    penalised event.
        let penalty = self.config.penalty_at(self.env_steps);
        let batch = Batch::new(
            rollout,
            self.model.spec(),
            self.state_env.as_ref(),
            penalty as f32,
        )?;
        // 2. The critic's values of every sample and of the states after truncations and after
        //    the rollout, in return units (`algo.value_norm`: the critic predicts normalised
        //    values).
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
        // 3. Advantages and returns by GAE (`algo.gamma`, `algo.gae_lambda`), never across an
        //    episode's end.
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
        // 4. The value targets in the critic's units: with value normalisation, the statistics
        //    take in the new returns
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
        // 5. The learning rate, annealed linearly to 0 over the run (`algo.anneal_lr`), and the
        //    gradient clip, of the policy and the critic apart (`algo.clip_separately`).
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
        // 6. The gradient steps: PPO's epochs over minibatches (IPPO, MAPPO) or A2C's one step.
        let losses = match algo.name {
            AlgoName::Ippo | AlgoName::Mappo => {
                let step = PpoStep {
                    config: algo,
                    epochs: self.config.train.epochs,
                    minibatches: self.config.train.minibatches,
                    lr,
                    threads: UpdateThreads::balanced(
                        self.config.train.update_threads,
                        Macs::of(&self.model).update_forward_per_sample(
                            self.model.spec(),
                            self.model.spec().n_agents as f64,
                        ),
                    ),
                    clip,
                };
                ppo_epochs(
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
        // 7. The new policy version.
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

/// Everything one PPO update needs besides the model and its optimiser.
struct PpoStep<'a> {
    config: &'a AlgoConfig,
    epochs: usize,
    minibatches: usize,
    lr: f64,
    /// How each minibatch's gradient is spread over `train.update_threads`.
    threads: UpdateThreads,
    /// The gradient clip (policy and critic groups).
    clip: Clip<'a>,
}

/// PPO's epochs: each a shuffled pass over minibatches of whole environment steps
/// (`train.epochs`, `train.minibatches`), one Adam step per minibatch on the gradient of its loss
/// (`ppo::minibatch_gradient`: the clipped surrogate, the value loss and the entropy bonuses,
/// advantages normalised per minibatch with `algo.norm_adv`). Returns the statistics averaged
/// over the steps.
fn ppo_epochs(
    model: &PolicyModel,
    vars: &[Var],
    adam: &mut Adam,
    batch: &Batch,
    targets: &Targets<'_>,
    step: &PpoStep<'_>,
    rng: &mut Rng,
) -> candle::Result<LossStats> {
    let mut order: Vec<u32> = (0..batch.groups as u32).collect();
    let per_minibatch = (batch.groups / step.minibatches).max(1);
    let mut total = LossStats::default();
    let mut count = 0;
    for _ in 0..step.epochs {
        rng.shuffle(&mut order);
        for groups in order.chunks(per_minibatch) {
            let (grads, mut stats) = minibatch_gradient(
                model,
                vars,
                batch,
                targets,
                step.config,
                groups,
                step.threads,
            )?;
            let norms = adam.step_flat(vars, grads, step.lr, &step.clip)?;
            stats.grad_norm = norms[0];
            stats.value_grad_norm = norms.get(1).copied().unwrap_or(0.0);
            total.accumulate(&stats);
            count += 1;
        }
    }
    Ok(total.scaled(1.0 / f64::from(count.max(1))))
}
