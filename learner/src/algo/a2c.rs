//! IA2C (Papoudakis et al. 2021): advantage actor-critic with one gradient step per batch. The
//! policy loss is `-mean(logp * A)` on the joint log-probability (no ratio, no clipping); the
//! value loss, entropy bonuses and gradient clipping are those of PPO.

use candle::{Device, Tensor, Var};
use etmapg_common::config::AlgoConfig;
use etmapg_common::model::PolicyModel;

use super::ppo::{Loss, LossWeights, Targets, ratio_stats, value_loss};
use super::{Batch, LossStats, masked_mean, normalize_masked, policy_terms};
use crate::optim::{Adam, Clip};

/// `mean over mask of -(logp * A)`.
pub fn policy_gradient_loss(
    logp: &Tensor,
    advantages: &Tensor,
    mask: &[f32],
) -> candle::Result<Tensor> {
    masked_mean(&(logp * advantages)?.neg()?, mask)
}

/// The A2C loss on the whole batch.
pub fn loss(
    model: &PolicyModel,
    batch: &Batch,
    targets: &Targets<'_>,
    config: &AlgoConfig,
) -> candle::Result<Loss> {
    let device = &Device::Cpu;
    let groups: Vec<u32> = (0..batch.groups as u32).collect();
    let rows = batch.rows_of(&groups);
    let n = rows.len();
    let masks = batch.masks.rows(&rows);
    let weights = LossWeights::of(&masks, &masks);
    let mut advantages = targets.advantages.to_vec();
    if config.norm_adv {
        normalize_masked(&mut advantages, &masks.policy);
    }
    let advantages = Tensor::from_vec(advantages, n, device)?;
    let returns = Tensor::from_slice(targets.returns, n, device)?;
    let old_logp = Tensor::from_slice(&batch.old_logp, n, device)?;

    let terms = policy_terms(model, batch, &groups, &rows)?;
    let policy = policy_gradient_loss(&terms.logp, &advantages, &masks.policy)?;
    let value = value_loss(&terms.values, &returns, None)?;
    let log_ratio = (&terms.logp - &old_logp)?.detach();
    Loss::assemble(config, &terms, masks, policy, value, log_ratio, weights)
}

/// Everything one A2C step needs besides the model, its optimiser and the batch.
pub struct A2cStep<'a> {
    pub config: &'a AlgoConfig,
    pub lr: f64,
    pub clip: Clip<'a>,
}

/// One A2C step on the whole batch.
pub fn update(
    model: &PolicyModel,
    vars: &[Var],
    adam: &mut Adam,
    batch: &Batch,
    targets: &Targets<'_>,
    step: &A2cStep<'_>,
) -> candle::Result<LossStats> {
    let config = step.config;
    let loss = loss(model, batch, targets, config)?;
    let grads = loss.total.backward()?;
    let norms = adam.step(vars, &grads, step.lr, &step.clip)?;
    let mut stats = loss.parts()?;
    stats.grad_norm = norms[0];
    stats.value_grad_norm = norms.get(1).copied().unwrap_or(0.0);
    // How far the step moved the policy: before it, the policy is the one that sampled the batch
    // (a ratio of 1, a KL of 0 by construction), so the KL is measured after it, on the same
    // samples. Nothing is clipped in A2C: its clip fraction is 0.
    let groups: Vec<u32> = (0..batch.groups as u32).collect();
    let rows = batch.rows_of(&groups);
    let after = policy_terms(model, batch, &groups, &rows)?;
    let log_ratio: Vec<f32> = after
        .logp
        .to_vec1::<f32>()?
        .iter()
        .zip(&batch.old_logp)
        .map(|(new, old)| new - old)
        .collect();
    (stats.approx_kl, _) = ratio_stats(
        &log_ratio,
        &batch.masks.rows(&rows).policy,
        config.clip_coef,
    );
    stats.clipfrac = 0.0;
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn policy_gradient_loss_by_hand() {
        // -(ln 0.5 * 1 + ln 0.3 * -2 + ln 0.9 * 0.5) / 3, the fourth sample masked out:
        // = -(-0.693147 + 2.407946 - 0.052680) / 3 = -0.554040.
        let t = |v: &[f32]| Tensor::from_slice(v, v.len(), &Device::Cpu).expect("tensor");
        let logp = t(&[0.5f32.ln(), 0.3f32.ln(), 0.9f32.ln(), -3.0]);
        let adv = t(&[1.0, -2.0, 0.5, 9.0]);
        let loss = policy_gradient_loss(&logp, &adv, &[1.0, 1.0, 1.0, 0.0]).expect("loss");
        assert!((loss.to_scalar::<f32>().expect("scalar") + 0.554040).abs() < 1e-5);
    }
}
