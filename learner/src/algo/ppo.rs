//! PPO for IPPO and MAPPO (de Witt et al. 2020; Yu et al. 2022): the clipped surrogate on the
//! joint log-probability of triggers and actions, a value loss (optionally clipped), entropy
//! bonuses for actions and triggers, per-minibatch advantage normalisation, global
//! gradient-norm clipping, `epochs` passes over shuffled minibatches of environment steps.
//! IPPO and MAPPO differ only in the critic's input, which the batch already holds.

use std::ops::Range;

use candle::{Device, Tensor, Var};
use etmapg_common::config::AlgoConfig;
use etmapg_common::model::{PartMacs, PolicyModel};

use super::{
    Batch, LossStats, PolicyTerms, RowMasks, actor_terms, critic_values, masked_mean,
    normalize_masked, policy_terms,
};
use crate::optim::flat_gradients;

/// Per-sample targets of an update.
pub struct Targets<'a> {
    pub advantages: &'a [f32],
    /// Value targets, in the critic's (possibly normalised) units.
    pub returns: &'a [f32],
    /// The critic's outputs when the rollout was evaluated, same units.
    pub old_values: &'a [f32],
}

/// The loss of one minibatch (or of a shard of it) and its parts.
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

/// What a shard's loss terms are multiplied by so that the shards' terms add up to the
/// minibatch's: each term is a mean over the shard's counted samples, times the shard's share of
/// the minibatch's count. With one shard every share is 1 (0 for a term that counts nothing).
///
/// The entropy bonuses enter the loss per policy sample, like the policy loss they regularise: an
/// entropy averaged over the event rows alone would weigh each event's entropy by
/// `1 / trigger_rate` against its policy gradient, more the rarer events get. So the bonus is the
/// mean entropy (what is reported) times the fraction of policy samples that sampled an action
/// (`action_per_policy`) or a trigger (`trigger_per_policy`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossWeights {
    pub policy: f64,
    pub value: f64,
    pub action_entropy: f64,
    pub trigger_entropy: f64,
    pub action_per_policy: f64,
    pub trigger_per_policy: f64,
}

impl LossWeights {
    /// The weights of a shard with masks `shard` in a minibatch with masks `whole` (the same
    /// masks for an unsharded loss).
    pub fn of(shard: &RowMasks, whole: &RowMasks) -> Self {
        let count = |mask: &[f32]| f64::from(mask.iter().sum::<f32>());
        let share = |part: &[f32], all: &[f32]| count(part) / count(all).max(1.0);
        Self {
            policy: share(&shard.policy, &whole.policy),
            value: shard.policy.len() as f64 / whole.policy.len().max(1) as f64,
            action_entropy: share(&shard.action, &whole.action),
            trigger_entropy: share(&shard.trigger, &whole.trigger),
            action_per_policy: share(&whole.action, &whole.policy),
            trigger_per_policy: share(&whole.trigger, &whole.policy),
        }
    }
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

/// The PPO loss on the samples of environment steps `groups`.
pub fn minibatch_loss(
    model: &PolicyModel,
    batch: &Batch,
    targets: &Targets<'_>,
    cfg: &AlgoConfig,
    groups: &[u32],
) -> candle::Result<Loss> {
    Minibatch::new(batch, targets, cfg, groups).shard_loss(model, cfg, 0..groups.len())
}

/// The gradient of [`minibatch_loss`], flat per variable of `vars`, computed on `threads`
/// threads, with the minibatch's loss statistics (the gradient norm left 0).
#[allow(clippy::too_many_arguments)]
pub fn minibatch_gradient(
    model: &PolicyModel,
    vars: &[Var],
    batch: &Batch,
    targets: &Targets<'_>,
    cfg: &AlgoConfig,
    groups: &[u32],
    threads: UpdateThreads,
) -> candle::Result<(Vec<Option<Vec<f32>>>, LossStats)> {
    Minibatch::new(batch, targets, cfg, groups).gradient(model, vars, cfg, threads)
}

/// How a minibatch's gradient is spread over threads (`train.update_threads`). From two threads
/// on, the critic's part of the loss runs on a thread of its own and the actor's part on the
/// others, each on an equal share of the minibatch's env steps; the critic's thread also takes
/// the actor's part of the last `beside_critic` eighths of them, so that a large actor (the
/// attention, a trigger head) does not leave it waiting.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UpdateThreads {
    pub threads: usize,
    /// Eighths of the minibatch's env steps whose actor part the critic's thread takes.
    pub beside_critic: usize,
}

impl UpdateThreads {
    /// `threads` threads balanced by the multiply-adds of the model's two parts per sample
    /// (`parts`, a and c): each actor thread takes a share `s` of the actor's samples and the
    /// critic's thread the critic and the rest `r = 1 - (T - 1) s`, such that `s a = c + r a`,
    /// which gives `r = (a - (T - 1) c) / (T a)`, taken in eighths, to the nearest (a share
    /// under a sixteenth is not worth a shard of its own), and none when the critic is the
    /// larger part already. A function of the config alone, so the same config and thread count
    /// give the same bits on any machine.
    pub fn balanced(threads: usize, parts: PartMacs) -> Self {
        let (t, a, c) = (threads as f64, parts.actor, parts.critic);
        let rest = if threads >= 2 && a > 0.0 {
            ((a - (t - 1.0) * c) / (t * a)).max(0.0)
        } else {
            0.0
        };
        Self {
            threads,
            beside_critic: (rest * 8.0).round() as usize,
        }
    }
}

/// A minibatch's samples and its normalised advantages, which its shards share.
struct Minibatch<'a> {
    batch: &'a Batch,
    targets: &'a Targets<'a>,
    groups: &'a [u32],
    rows: Vec<u32>,
    masks: RowMasks,
    /// In row order, normalised over the whole minibatch.
    advantages: Vec<f32>,
}

impl<'a> Minibatch<'a> {
    fn new(
        batch: &'a Batch,
        targets: &'a Targets<'a>,
        cfg: &AlgoConfig,
        groups: &'a [u32],
    ) -> Self {
        let rows = batch.rows_of(groups);
        let masks = batch.masks.rows(&rows);
        let mut advantages: Vec<f32> = rows
            .iter()
            .map(|&r| targets.advantages[r as usize])
            .collect();
        if cfg.norm_adv {
            normalize_masked(&mut advantages, &masks.policy);
        }
        Self {
            batch,
            targets,
            groups,
            rows,
            masks,
            advantages,
        }
    }

    /// The samples of the environment steps `groups[shard]` and their weights in the minibatch.
    fn shard_inputs(&self, shard: Range<usize>) -> ShardInputs<'_> {
        let n_agents = self.batch.n_agents;
        let span = shard.start * n_agents..shard.end * n_agents;
        let rows = &self.rows[span.clone()];
        let masks = RowMasks {
            policy: self.masks.policy[span.clone()].to_vec(),
            action: self.masks.action[span.clone()].to_vec(),
            trigger: self.masks.trigger[span.clone()].to_vec(),
        };
        let weights = LossWeights::of(&masks, &self.masks);
        ShardInputs {
            groups: &self.groups[shard],
            rows,
            span,
            masks,
            weights,
        }
    }

    /// The policy loss's targets of `inputs`' samples: normalised advantages and the behaviour
    /// log-probabilities.
    fn policy_targets(&self, inputs: &ShardInputs<'_>) -> candle::Result<(Tensor, Tensor)> {
        let n = inputs.rows.len();
        Ok((
            Tensor::from_slice(&self.advantages[inputs.span.clone()], n, &Device::Cpu)?,
            inputs.take(&self.batch.old_logp)?,
        ))
    }

    /// The value loss's targets of `inputs`' samples: the returns and the values at collection.
    fn value_targets(&self, inputs: &ShardInputs<'_>) -> candle::Result<(Tensor, Tensor)> {
        Ok((
            inputs.take(self.targets.returns)?,
            inputs.take(self.targets.old_values)?,
        ))
    }

    /// The loss of the environment steps `groups[shard]`, weighted as a part of the minibatch's.
    fn shard_loss(
        &self,
        model: &PolicyModel,
        cfg: &AlgoConfig,
        shard: Range<usize>,
    ) -> candle::Result<Loss> {
        let inputs = self.shard_inputs(shard);
        let (advantages, old_logp) = self.policy_targets(&inputs)?;
        let (returns, old_values) = self.value_targets(&inputs)?;
        let ShardInputs {
            groups,
            rows,
            masks,
            weights,
            ..
        } = inputs;
        let terms = policy_terms(model, self.batch, groups, rows)?;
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
        Loss::assemble(cfg, &terms, masks, policy, value, log_ratio, weights)
    }

    /// The gradient of one part of the loss of `groups[shard]` (its parameters' and no others'):
    /// of the actor's terms, `policy - bonuses`, or of the critic's, `vf_coef value`. Each
    /// parameter belongs to one of the two, so each gets from its part the gradient it gets from
    /// the whole loss ([`Loss::assemble`]), the same operations in the same order.
    fn part_gradient(
        &self,
        model: &PolicyModel,
        vars: &[Var],
        cfg: &AlgoConfig,
        part: Part,
        shard: Range<usize>,
    ) -> candle::Result<ShardResult> {
        let inputs = self.shard_inputs(shard);
        let weights = inputs.weights;
        match part {
            Part::Actor => {
                let (advantages, old_logp) = self.policy_targets(&inputs)?;
                let terms = actor_terms(model, self.batch, inputs.groups, inputs.rows)?;
                let policy = clipped_surrogate(
                    &terms.logp,
                    &old_logp,
                    &advantages,
                    &inputs.masks.policy,
                    cfg.clip_coef,
                )?;
                let policy = (policy * weights.policy)?;
                let bonuses = Bonuses::of(
                    cfg,
                    &terms.action_entropy,
                    &terms.trigger_entropy,
                    &inputs.masks,
                    &weights,
                )?;
                let total = ((&policy - bonuses.action)? - bonuses.trigger)?;
                Ok(ShardResult {
                    grads: flat_gradients(vars, &total.backward()?)?,
                    parts: LossStats {
                        policy_loss: scalar(&policy)?,
                        action_entropy: scalar(&bonuses.action_entropy)?,
                        trigger_entropy: scalar(&bonuses.trigger_entropy)?,
                        ..LossStats::default()
                    },
                    log_ratio: (&terms.logp - &old_logp)?.to_vec1::<f32>()?,
                })
            }
            Part::Critic => {
                let (returns, old_values) = self.value_targets(&inputs)?;
                let values = critic_values(model, self.batch, inputs.rows)?;
                let value = value_loss(
                    &values,
                    &returns,
                    cfg.clip_vloss.then_some((&old_values, cfg.clip_coef)),
                )?;
                let value = (value * weights.value)?;
                let total = (&value * cfg.vf_coef)?;
                Ok(ShardResult {
                    grads: flat_gradients(vars, &total.backward()?)?,
                    parts: LossStats {
                        value_loss: scalar(&value)?,
                        ..LossStats::default()
                    },
                    log_ratio: Vec::new(),
                })
            }
        }
    }

    /// The minibatch's gradient, flat per variable of `vars`, and its loss statistics (all but
    /// the gradient norm). On one thread, of the whole loss. From two threads on
    /// ([`UpdateThreads`]) the critic's part runs on a thread of its own, beside the actor's
    /// part of the last `beside_critic` eighths of the environment steps; the actor's part of
    /// the others is split into `threads - 1` contiguous shards, each differentiated on its own
    /// thread. Gradients and loss parts are added in a fixed order: the actor's shards, the
    /// critic's, the critic thread's actor shard. With two threads and nothing beside the critic
    /// every gradient is the one-thread gradient bit for bit.
    fn gradient(
        &self,
        model: &PolicyModel,
        vars: &[Var],
        cfg: &AlgoConfig,
        plan: UpdateThreads,
    ) -> candle::Result<(Vec<Option<Vec<f32>>>, LossStats)> {
        let len = self.groups.len();
        let results: Vec<ShardResult> = if plan.threads <= 1 {
            let loss = self.shard_loss(model, cfg, 0..len)?;
            vec![ShardResult {
                grads: flat_gradients(vars, &loss.total.backward()?)?,
                parts: loss.parts()?,
                log_ratio: loss.log_ratio.to_vec1::<f32>()?,
            }]
        } else {
            let beside = ((len * plan.beside_critic + 4) / 8).min(len.saturating_sub(1));
            let head = len - beside;
            let shards = (plan.threads - 1).clamp(1, head.max(1));
            // One list of jobs per thread, in the order their results are added.
            let mut jobs: Vec<Vec<(Part, Range<usize>)>> = (0..shards)
                .map(|k| vec![(Part::Actor, k * head / shards..(k + 1) * head / shards)])
                .collect();
            let mut critic = vec![(Part::Critic, 0..len)];
            if beside > 0 {
                critic.push((Part::Actor, head..len));
            }
            jobs.push(critic);
            let run = |list: Vec<(Part, Range<usize>)>| -> candle::Result<Vec<ShardResult>> {
                list.into_iter()
                    .map(|(part, shard)| self.part_gradient(model, vars, cfg, part, shard))
                    .collect()
            };
            let per_thread = std::thread::scope(|scope| {
                let mut jobs = jobs.into_iter();
                let first = jobs.next().expect("an actor shard");
                let others: Vec<_> = jobs.map(|job| scope.spawn(move || run(job))).collect();
                let mut results = vec![run(first)];
                results.extend(others.into_iter().map(|h| {
                    h.join().unwrap_or_else(|_| {
                        Err(candle::Error::Msg("a gradient thread panicked".into()))
                    })
                }));
                results.into_iter().collect::<candle::Result<Vec<_>>>()
            })?;
            per_thread.into_iter().flatten().collect()
        };
        let mut results = results.into_iter();
        let first = results.next().expect("at least one shard");
        let (mut grads, mut stats, mut log_ratio) = (first.grads, first.parts, first.log_ratio);
        for shard in results {
            for (sum, grad) in grads.iter_mut().zip(shard.grads) {
                match (sum.as_mut(), grad) {
                    (Some(sum), Some(grad)) => sum.iter_mut().zip(&grad).for_each(|(s, g)| *s += g),
                    (None, Some(grad)) => *sum = Some(grad),
                    (_, None) => {}
                }
            }
            stats.accumulate(&shard.parts);
            log_ratio.extend(shard.log_ratio);
        }
        (stats.approx_kl, stats.clipfrac) =
            ratio_stats(&log_ratio, &self.masks.policy, cfg.clip_coef);
        Ok((grads, stats))
    }
}

/// The part of the loss a gradient thread differentiates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Part {
    /// The policy loss and the entropy bonuses: the encoder's, the heads' and the attention's
    /// gradients.
    Actor,
    /// The value loss: the critic's.
    Critic,
}

/// The inputs of one shard's loss ([`Minibatch::shard_inputs`]).
struct ShardInputs<'a> {
    groups: &'a [u32],
    rows: &'a [u32],
    /// Where `rows` lie among the minibatch's.
    span: Range<usize>,
    masks: RowMasks,
    weights: LossWeights,
}

impl ShardInputs<'_> {
    /// `values` (one per sample of the batch) at the shard's samples.
    fn take(&self, values: &[f32]) -> candle::Result<Tensor> {
        let picked: Vec<f32> = self.rows.iter().map(|&r| values[r as usize]).collect();
        Tensor::from_vec(picked, self.rows.len(), &Device::Cpu)
    }
}

/// A one-element tensor's value.
fn scalar(t: &Tensor) -> candle::Result<f64> {
    Ok(f64::from(t.to_scalar::<f32>()?))
}

/// The entropy terms of a loss, weighted ([`LossWeights`]), and the bonuses they pay.
struct Bonuses {
    action_entropy: Tensor,
    trigger_entropy: Tensor,
    action: Tensor,
    trigger: Tensor,
}

impl Bonuses {
    fn of(
        cfg: &AlgoConfig,
        action_entropy: &Tensor,
        trigger_entropy: &Tensor,
        masks: &RowMasks,
        weights: &LossWeights,
    ) -> candle::Result<Self> {
        let action_entropy =
            (masked_mean(action_entropy, &masks.action)? * weights.action_entropy)?;
        let trigger_entropy =
            (masked_mean(trigger_entropy, &masks.trigger)? * weights.trigger_entropy)?;
        let action = (&action_entropy * (cfg.ent_coef * weights.action_per_policy))?;
        let trigger = (&trigger_entropy * (cfg.trigger_ent_coef * weights.trigger_per_policy))?;
        Ok(Self {
            action_entropy,
            trigger_entropy,
            action,
            trigger,
        })
    }
}

/// What one shard's thread hands back.
struct ShardResult {
    grads: Vec<Option<Vec<f32>>>,
    /// The loss's terms ([`Loss::parts`]).
    parts: LossStats,
    log_ratio: Vec<f32>,
}

/// Approx KL `mean((r - 1) - log r)` and the fraction of ratios outside the clip range, over
/// the samples where `mask` is 1.
pub fn ratio_stats(log_ratio: &[f32], mask: &[f32], clip: f64) -> (f64, f64) {
    let count = f64::from(mask.iter().sum::<f32>().max(1.0));
    let (mut kl, mut clipped) = (0f64, 0f64);
    for (lr, m) in log_ratio.iter().zip(mask) {
        let r = f64::from(*lr).exp();
        kl += f64::from(*m) * ((r - 1.0) - f64::from(*lr));
        clipped += f64::from(*m) * f64::from(u8::from((r - 1.0).abs() > clip));
    }
    (kl / count, clipped / count)
}

impl Loss {
    /// The loss from its policy and value parts, with the entropies averaged over the rows where
    /// actions and triggers were sampled, each term multiplied by its weight:
    /// `policy + vf_coef value - ent_coef f_a H(action) - trigger_ent_coef f_t H(trigger)`, where
    /// `f_a`, `f_t` turn the entropies into bonuses per policy sample ([`LossWeights`]).
    pub fn assemble(
        cfg: &AlgoConfig,
        terms: &PolicyTerms,
        masks: RowMasks,
        policy: Tensor,
        value: Tensor,
        log_ratio: Tensor,
        weights: LossWeights,
    ) -> candle::Result<Self> {
        let policy = (policy * weights.policy)?;
        let value = (value * weights.value)?;
        let Bonuses {
            action_entropy,
            trigger_entropy,
            action: action_bonus,
            trigger: trigger_bonus,
        } = Bonuses::of(
            cfg,
            &terms.action_entropy,
            &terms.trigger_entropy,
            &masks,
            &weights,
        )?;
        let total = (((&policy + (&value * cfg.vf_coef)?)? - action_bonus)? - trigger_bonus)?;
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

    /// The loss's terms as numbers, the ratio statistics and gradient norm left 0.
    pub fn parts(&self) -> candle::Result<LossStats> {
        Ok(LossStats {
            policy_loss: scalar(&self.policy)?,
            value_loss: scalar(&self.value)?,
            action_entropy: scalar(&self.action_entropy)?,
            trigger_entropy: scalar(&self.trigger_entropy)?,
            ..LossStats::default()
        })
    }

    /// The loss's statistics: its parts, approx KL and clip fraction over the policy samples.
    pub fn stats(&self, clip: f64, grad_norm: f64) -> candle::Result<LossStats> {
        let mut stats = self.parts()?;
        (stats.approx_kl, stats.clipfrac) =
            ratio_stats(&self.log_ratio.to_vec1::<f32>()?, &self.policy_mask, clip);
        stats.grad_norm = grad_norm;
        Ok(stats)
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
        // ratios 1.25, 0.6, 1.5, 1.25 (and a masked-out sample); clip 0.2; advantages 1, -2, 0.5,
        // -1:
        //   sample 0: min(1.25 * 1, 1.2 * 1) = 1.2            -> -1.2 (the clipped term)
        //   sample 1: min(0.6 * -2, 0.8 * -2) = -1.6          -> 1.6  (the clipped term)
        //   sample 2: min(1.5 * 0.5, 1.2 * 0.5) = 0.6         -> -0.6 (the clipped term)
        //   sample 3: min(1.25 * -1, 1.2 * -1) = -1.25        -> 1.25 (the unclipped term)
        //   mean over the four: (-1.2 + 1.6 - 0.6 + 1.25) / 4 = 0.2625; the clipped terms alone
        //   would give 0.25, the unclipped alone 0.1125.
        let logp = t(&[0.5f32.ln(), 0.3f32.ln(), 0.9f32.ln(), 0.5f32.ln(), 0.0]);
        let old = t(&[0.4f32.ln(), 0.5f32.ln(), 0.6f32.ln(), 0.4f32.ln(), 0.0]);
        let adv = t(&[1.0, -2.0, 0.5, -1.0, 7.0]);
        let mask = [1.0, 1.0, 1.0, 1.0, 0.0];
        let loss = clipped_surrogate(&logp, &old, &adv, &mask, 0.2).expect("loss");
        let loss = loss.to_scalar::<f32>().expect("scalar");
        assert!((f64::from(loss) - 0.2625).abs() < 1e-6, "{loss}");
    }

    #[test]
    fn ratio_statistics_by_hand() {
        // ratios 1.1, 0.6, 1.5, 1.0 and a masked-out 3.0; clip 0.2. Approx KL (r - 1) - ln r:
        // 0.1 - 0.0953102 = 0.0046898, -0.4 + 0.5108256 = 0.1108256, 0.5 - 0.4054651 =
        // 0.0945349, 0; their mean 0.0525126. Outside [0.8, 1.2]: 0.6 and 1.5, half of them.
        let log_ratio = [1.1f32.ln(), 0.6f32.ln(), 1.5f32.ln(), 0.0, 3.0f32.ln()];
        let (kl, clipfrac) = ratio_stats(&log_ratio, &[1.0, 1.0, 1.0, 1.0, 0.0], 0.2);
        assert!((kl - 0.0525126).abs() < 1e-6, "{kl}");
        assert_eq!(clipfrac, 0.5);
    }

    #[test]
    fn update_threads_balance_the_parts_by_hand() {
        let parts = |actor, critic| PartMacs { actor, critic };
        let eighths = |threads, p| UpdateThreads::balanced(threads, p).beside_critic;
        // Equal parts on two threads: nothing to move. A critic-free model on T threads: the
        // critic's thread takes what every other does, 1 / T (4 and 2 eighths).
        assert_eq!(eighths(2, parts(100.0, 100.0)), 0);
        assert_eq!(eighths(2, parts(100.0, 0.0)), 4);
        assert_eq!(eighths(4, parts(100.0, 0.0)), 2);
        // An actor 3x the critic: (300 - 100) / 600 = 1/3 -> 2.67 eighths -> 3; on three
        // threads (300 - 200) / 900 = 1/9 -> 0.89 -> 1.
        assert_eq!(eighths(2, parts(300.0, 100.0)), 3);
        assert_eq!(eighths(3, parts(300.0, 100.0)), 1);
        // A critic larger than the actor, and one thread: none.
        assert_eq!(eighths(2, parts(100.0, 150.0)), 0);
        assert_eq!(eighths(1, parts(300.0, 100.0)), 0);
    }

    #[test]
    fn the_models_of_simple_spread_split_by_their_layers() {
        use etmapg_common::config::ExperimentConfig;
        use etmapg_common::model::{Macs, ModelSpec};
        let share = |mode: &str| {
            let config = ExperimentConfig::load(
                &format!("[env]\nname = \"simple_spread\"\n[trigger]\nmode = \"{mode}\"\n"),
                &[],
            )
            .expect("config");
            let spec = ModelSpec::new(&config, &config.env.spec());
            let model = PolicyModel::new(spec.clone(), 0).expect("model");
            let parts = Macs::of(&model).update_forward_per_sample(&spec, 3.0);
            (parts, UpdateThreads::balanced(2, parts).beside_critic)
        };
        // IPPO: encoder 21 x 64 + 64 x 64 and action head 64 x 5 against the critic's
        // 22 x 64 + 64 x 64 + 64: (5760 - 5568) / 11520 = 0.017 of the steps, under a sixteenth,
        // so two threads keep the one-thread bits.
        assert_eq!(
            share("always"),
            (
                PartMacs {
                    actor: 5760.0,
                    critic: 5568.0
                },
                0
            )
        );
        // A learned trigger's head (88 x 64 + 64) makes the actor 11,456 against a critic of
        // 28 x 64 + 64 x 64 + 64 = 5,952 (the held action and the age are 6 more inputs):
        // (11456 - 5952) / 22912 = 0.24 -> 1.92 eighths -> 2. AET adds 18,432 per sample: the
        // message 21 x 64, key, value, query and output 4 x 64 x 64, 3 entries' scores and mix
        // 3 x 2 x 64, and the aggregate's 64 x 5 in the action head: 0.40 -> 3.2 -> 3.
        let (et, aet) = (share("learned"), share("attention"));
        assert_eq!(
            et,
            (
                PartMacs {
                    actor: 5760.0 + 88.0 * 64.0 + 64.0,
                    critic: 5952.0
                },
                2
            )
        );
        assert_eq!(
            aet,
            (
                PartMacs {
                    actor: 11456.0 + 18432.0,
                    critic: 5952.0
                },
                3
            )
        );
    }

    #[test]
    fn entropy_bonuses_count_per_policy_sample_and_shards_add_up() {
        // Four policy samples, two with a new action, three with a sampled trigger.
        let whole = RowMasks {
            policy: vec![1.0, 1.0, 1.0, 1.0],
            action: vec![1.0, 0.0, 0.0, 1.0],
            trigger: vec![0.0, 1.0, 1.0, 1.0],
        };
        let w = LossWeights::of(&whole, &whole);
        assert_eq!(
            (w.policy, w.value, w.action_entropy, w.trigger_entropy),
            (1.0, 1.0, 1.0, 1.0)
        );
        assert_eq!((w.action_per_policy, w.trigger_per_policy), (0.5, 0.75));
        // The second half as a shard: half the policy and value weight, one of two actions, two
        // of three triggers; the per-policy fractions are the minibatch's.
        let shard = RowMasks {
            policy: vec![1.0, 1.0],
            action: vec![0.0, 1.0],
            trigger: vec![1.0, 1.0],
        };
        let w = LossWeights::of(&shard, &whole);
        assert_eq!((w.policy, w.value, w.action_entropy), (0.5, 0.5, 0.5));
        assert!((w.trigger_entropy - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!((w.action_per_policy, w.trigger_per_policy), (0.5, 0.75));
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
