//! PPO for IPPO and MAPPO (de Witt et al. 2020; Yu et al. 2022): the clipped surrogate on the
//! joint log-probability of triggers and actions, a value loss (optionally clipped), entropy
//! bonuses for actions and triggers, per-minibatch advantage normalisation, global
//! gradient-norm clipping, `epochs` passes over shuffled minibatches of environment steps.
//! IPPO and MAPPO differ only in the critic's input, which the batch already holds.

use candle::{Device, Tensor, Var};
use etmapg_common::config::AlgoConfig;
use etmapg_common::model::PolicyModel;
use etmapg_common::rng::Rng;

use super::{Batch, LossStats, PolicyTerms, RowMasks, masked_mean, normalize_masked, policy_terms};
use crate::optim::Adam;

/// Per-sample targets of an update.
pub struct Targets<'a> {
    pub advantages: &'a [f32],
    /// Value targets, in the critic's (possibly normalised) units.
    pub returns: &'a [f32],
    /// The critic's outputs when the rollout was evaluated, same units.
    pub old_values: &'a [f32],
}

/// Everything one PPO update needs besides the model and its optimiser.
pub struct PpoStep<'a> {
    pub config: &'a AlgoConfig,
    pub epochs: usize,
    pub minibatches: usize,
    pub lr: f64,
}

/// The loss of one minibatch and its parts.
pub struct Loss {
    /// What is differentiated: policy + vf_coef * value - entropy bonuses.
    pub total: Tensor,
    pub policy: Tensor,
    pub value: Tensor,
    pub action_entropy: Tensor,
    pub trigger_entropy: Tensor,
    /// `log(pi_new / pi_old)` per sample (for approx KL and clip fraction).
    pub log_ratio: Tensor,
    /// Which samples enter the policy loss.
    pub policy_mask: Vec<f32>,
}

/// `mean over mask of -min(r A, clip(r, 1 - c, 1 + c) A)` with `r = exp(logp - old_logp)`.
pub fn clipped_surrogate(
    logp: &Tensor,
    old_logp: &Tensor,
    advantages: &Tensor,
    mask: &[f32],
    clip: f64,
) -> candle::Result<Tensor> {
    let ratio = (logp - old_logp)?.exp()?;
    let unclipped = (&ratio * advantages)?.neg()?;
    let clipped = (ratio.clamp(1.0 - clip, 1.0 + clip)? * advantages)?.neg()?;
    masked_mean(&unclipped.maximum(&clipped)?, mask)
}

/// `0.5 mean((v - R)^2)`, or with clipping `0.5 mean(max((v - R)^2, (v_old + clip(v - v_old, c) - R)^2))`.
pub fn value_loss(
    values: &Tensor,
    returns: &Tensor,
    old_values: Option<(&Tensor, f64)>,
) -> candle::Result<Tensor> {
    let error = (values - returns)?.sqr()?;
    let error = match old_values {
        Some((old, clip)) => {
            let clipped = (old + (values - old)?.clamp(-clip, clip)?)?;
            error.maximum(&(clipped - returns)?.sqr()?)?
        }
        None => error,
    };
    error.mean_all()? * 0.5
}

/// Runs the PPO epochs; returns the statistics averaged over gradient steps.
pub fn update(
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
            let loss = minibatch_loss(model, batch, targets, step.config, groups)?;
            let grads = loss.total.backward()?;
            let grad_norm = adam.step(vars, &grads, step.lr, step.config.max_grad_norm)?;
            total.accumulate(&loss.stats(step.config.clip_coef, grad_norm)?);
            count += 1;
        }
    }
    Ok(total.scaled(1.0 / f64::from(count.max(1))))
}

/// The PPO loss on the samples of environment steps `groups`.
pub fn minibatch_loss(
    model: &PolicyModel,
    batch: &Batch,
    targets: &Targets<'_>,
    cfg: &AlgoConfig,
    groups: &[u32],
) -> candle::Result<Loss> {
    let device = &Device::Cpu;
    let rows = batch.rows_of(groups);
    let take = |values: &[f32]| -> Vec<f32> { rows.iter().map(|&r| values[r as usize]).collect() };
    let masks = batch.masks.rows(&rows);
    let mut advantages = take(targets.advantages);
    if cfg.norm_adv {
        normalize_masked(&mut advantages, &masks.policy);
    }
    let n = rows.len();
    let advantages = Tensor::from_vec(advantages, n, device)?;
    let old_logp = Tensor::from_vec(take(&batch.old_logp), n, device)?;
    let returns = Tensor::from_vec(take(targets.returns), n, device)?;
    let old_values = Tensor::from_vec(take(targets.old_values), n, device)?;

    let terms = policy_terms(model, batch, groups, &rows)?;
    let policy = clipped_surrogate(
        &terms.logp,
        &old_logp,
        &advantages,
        &masks.policy,
        cfg.clip_coef,
    )?;
    let value = value_loss(
        &terms.values,
        &returns,
        cfg.clip_vloss.then_some((&old_values, cfg.clip_coef)),
    )?;
    let log_ratio = (&terms.logp - &old_logp)?;
    Loss::assemble(cfg, &terms, masks, policy, value, log_ratio)
}

impl Loss {
    /// The loss from its policy and value parts, with the entropy bonuses averaged over the rows
    /// where actions and triggers were sampled:
    /// `policy + vf_coef value - ent_coef H(action) - trigger_ent_coef H(trigger)`.
    pub fn assemble(
        cfg: &AlgoConfig,
        terms: &PolicyTerms,
        masks: RowMasks,
        policy: Tensor,
        value: Tensor,
        log_ratio: Tensor,
    ) -> candle::Result<Self> {
        let action_entropy = masked_mean(&terms.action_entropy, &masks.action)?;
        let trigger_entropy = masked_mean(&terms.trigger_entropy, &masks.trigger)?;
        let total = (((&policy + (&value * cfg.vf_coef)?)? - (&action_entropy * cfg.ent_coef)?)?
            - (&trigger_entropy * cfg.trigger_ent_coef)?)?;
        Ok(Self {
            total,
            policy,
            value,
            action_entropy,
            trigger_entropy,
            log_ratio,
            policy_mask: masks.policy,
        })
    }

    /// The loss's statistics: its parts, approx KL `mean((r - 1) - log r)` and the fraction of
    /// ratios outside the clip range, over the policy samples.
    pub fn stats(&self, clip: f64, grad_norm: f64) -> candle::Result<LossStats> {
        let log_ratio = self.log_ratio.to_vec1::<f32>()?;
        let count = f64::from(self.policy_mask.iter().sum::<f32>().max(1.0));
        let (mut kl, mut clipped) = (0f64, 0f64);
        for (lr, m) in log_ratio.iter().zip(&self.policy_mask) {
            let r = f64::from(*lr).exp();
            kl += f64::from(*m) * ((r - 1.0) - f64::from(*lr));
            clipped += f64::from(*m) * f64::from(u8::from((r - 1.0).abs() > clip));
        }
        Ok(LossStats {
            policy_loss: f64::from(self.policy.to_scalar::<f32>()?),
            value_loss: f64::from(self.value.to_scalar::<f32>()?),
            action_entropy: f64::from(self.action_entropy.to_scalar::<f32>()?),
            trigger_entropy: f64::from(self.trigger_entropy.to_scalar::<f32>()?),
            approx_kl: kl / count,
            clipfrac: clipped / count,
            grad_norm,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(values: &[f32]) -> Tensor {
        Tensor::from_slice(values, values.len(), &Device::Cpu).expect("tensor")
    }

    #[test]
    fn clipped_surrogate_by_hand() {
        // ratios 1.25, 0.6, 1.5 (and a masked-out sample); clip 0.2; advantages 1, -2, 0.5:
        //   sample 0: min(1.25 * 1, 1.2 * 1) = 1.2            -> -1.2
        //   sample 1: min(0.6 * -2, 0.8 * -2) = -1.6          -> 1.6
        //   sample 2: min(1.5 * 0.5, 1.2 * 0.5) = 0.6         -> -0.6
        //   mean over the three: (-1.2 + 1.6 - 0.6) / 3 = -0.2 / 3
        let logp = t(&[0.5f32.ln(), 0.3f32.ln(), 0.9f32.ln(), 0.0]);
        let old = t(&[0.4f32.ln(), 0.5f32.ln(), 0.6f32.ln(), 0.0]);
        let adv = t(&[1.0, -2.0, 0.5, 7.0]);
        let loss = clipped_surrogate(&logp, &old, &adv, &[1.0, 1.0, 1.0, 0.0], 0.2).expect("loss");
        let loss = loss.to_scalar::<f32>().expect("scalar");
        assert!((f64::from(loss) + 0.2 / 3.0).abs() < 1e-6, "{loss}");
    }

    #[test]
    fn value_loss_by_hand() {
        // v = (1, 3), R = (2, 2): 0.5 * mean(1, 1) = 0.5.
        let (v, r) = (t(&[1.0, 3.0]), t(&[2.0, 2.0]));
        assert_eq!(
            value_loss(&v, &r, None)
                .expect("loss")
                .to_scalar::<f32>()
                .expect("scalar"),
            0.5
        );
        // Clipped around v_old = (0.5, 2) by 0.2: clipped v = (0.7, 2.2), errors (1.69, 0.04);
        // max with (1, 1) is (1.69, 1): 0.5 * 1.345 = 0.6725.
        let old = t(&[0.5, 2.0]);
        let clipped = value_loss(&v, &r, Some((&old, 0.2)))
            .expect("loss")
            .to_scalar::<f32>()
            .expect("scalar");
        assert!((clipped - 0.6725).abs() < 1e-6, "{clipped}");
    }
}
