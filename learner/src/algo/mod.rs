//! The update algorithms (docs/ALGORITHM.md §5) and what they share: the batch built from a
//! rollout with every network input recomputed from raw observations, the joint log-probability
//! of what each agent did, and the entropies.
//!
//! - `update`: one update top to bottom ([`crate::Learner::update`]), PPO's epochs included.
//! - `ppo`: the loss of a PPO minibatch for IPPO and MAPPO (clipped surrogate, value loss,
//!   entropy bonuses).
//! - `a2c`: IA2C (one gradient step per batch, no ratio).
//!
//! The joint log-probability of an agent's step (docs/ALGORITHM.md §3):
//! - event sampled by the trigger head: `log p + log pi(u | o [, b])`,
//! - no event: `log (1 - p)`,
//! - forced first-step event, `always` and `threshold` events: `log pi(u | o [, b])`,
//! - `threshold` non-events: nothing was sampled, so the step is left out of the policy loss.
//!
//! Minibatches are made of whole environment steps (all agents of an instance at one time), so
//! that AET's message boards stay with the agents that read them.

pub mod a2c;
pub mod gae;
pub mod ppo;
mod update;

use candle::{D, Device, Tensor};
use etmapg_common::comm::{Gather, Heard};
use etmapg_common::config::{TriggerMode, every_step_instances};
use etmapg_common::env::{ActionSpace, Env};
use etmapg_common::model::sample::HALF_LN_TAU;
use etmapg_common::model::{ModelSpec, PolicyModel};
use etmapg_common::trajectory::{AgentsState, Rollout};

/// A rollout turned into network inputs and loss masks, `S = steps * num_envs * n_agents` rows.
pub struct Batch {
    /// Environment steps (`steps * num_envs`), the unit of minibatching.
    pub groups: usize,
    pub n_agents: usize,
    /// `(S, actor_in)`.
    pub actor_in: Tensor,
    /// `(S, trigger_in)`, with a learned trigger.
    pub trigger_in: Option<Tensor>,
    /// AET: `(groups, n_agents, actor_in)`, the encoder inputs behind every board entry.
    pub board_in: Option<Tensor>,
    /// AET on a graph other than the complete one: the agents each sample heard at its step
    /// (`etmapg_common::comm`), by sample.
    pub board_heard: Option<Heard>,
    /// `(S, critic_in)`.
    pub critic_in: Tensor,
    /// Critic inputs of the states after truncations and after the rollout, `(B, critic_in)`.
    pub bootstrap_in: Tensor,
    /// For each sample, where its next state's value comes from.
    pub next_value_source: Vec<NextValue>,
    /// `(S)` u32 indices, or with continuous actions `(S, action_dim)` f32 values as sampled.
    pub actions: Tensor,
    pub masks: Masks,
    /// Behaviour joint log-probability per sample.
    pub old_logp: Vec<f32>,
    /// Environment reward minus the trigger penalty.
    pub penalised_reward: Vec<f32>,
    /// Whether the sample's step ended its episode (GAE does not carry advantages across).
    pub truncated: Vec<bool>,
}

/// Where the value of a sample's next state comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NextValue {
    /// The value of sample `i` (the same agent one step later).
    Sample(usize),
    /// Row `i` of the bootstrap inputs.
    Bootstrap(usize),
    /// None: the step ended the episode at its time limit, and the time limit is terminal.
    End,
}

/// Per-sample 0/1 masks, as CPU vectors and tensors.
pub struct Masks {
    /// Trigger sampled and fired.
    pub trigger_event: Vec<f32>,
    /// Trigger sampled and did not fire.
    pub trigger_quiet: Vec<f32>,
    /// A new action was sampled.
    pub action: Vec<f32>,
    /// Something was sampled (the sample enters the policy loss).
    pub policy: Vec<f32>,
}

/// The masks of a set of sample rows, in row order.
pub struct RowMasks {
    /// The sample enters the policy loss.
    pub policy: Vec<f32>,
    /// A new action was sampled (its entropy counts).
    pub action: Vec<f32>,
    /// The trigger was sampled (its entropy counts).
    pub trigger: Vec<f32>,
}

impl Masks {
    /// The masks of `rows`.
    pub fn rows(&self, rows: &[u32]) -> RowMasks {
        let take = |mask: &[f32]| rows.iter().map(|&r| mask[r as usize]).collect();
        RowMasks {
            policy: take(&self.policy),
            action: take(&self.action),
            trigger: rows
                .iter()
                .map(|&r| self.trigger_event[r as usize] + self.trigger_quiet[r as usize])
                .collect(),
        }
    }
}

impl Batch {
    /// Builds the batch. `state_env` is an instance of the rollout's environment, used to turn
    /// joint observations into global states for a centralised critic.
    pub fn new(
        rollout: &Rollout,
        spec: &ModelSpec,
        state_env: &dyn Env,
        penalty: f32,
    ) -> candle::Result<Self> {
        let (steps, num_envs, n, obs_dim) = (
            rollout.steps,
            rollout.num_envs,
            rollout.n_agents,
            rollout.obs_dim,
        );
        let samples = rollout.agent_steps();
        // The instances that decided at every step (`trigger.every_step_share`).
        let every_step = every_step_instances(spec.every_step_share, num_envs);
        let device = &Device::Cpu;
        let mut actor_in = Vec::with_capacity(samples * spec.actor_in());
        let mut trigger_in = Vec::with_capacity(if spec.mode.learns_trigger() {
            samples * spec.trigger_in()
        } else {
            0
        });
        let mut critic_in = Vec::with_capacity(samples * spec.critic_in());
        let mut state = vec![0f32; spec.state_dim];
        for group in 0..steps * num_envs {
            let joint = &rollout.obs[group * n * obs_dim..(group + 1) * n * obs_dim];
            if spec.critic_global {
                state_env.write_state(joint, &mut state);
            }
            for agent in 0..n {
                let s = group * n + agent;
                let obs = &joint[agent * obs_dim..(agent + 1) * obs_dim];
                spec.push_actor_input(&mut actor_in, obs, agent);
                if spec.mode.learns_trigger() {
                    let event_obs = &rollout.event_obs[s * obs_dim..(s + 1) * obs_dim];
                    spec.push_trigger_input(
                        &mut trigger_in,
                        obs,
                        event_obs,
                        rollout.held_of(s),
                        rollout.since_event[s],
                    );
                }
                let base = if spec.critic_global { &state[..] } else { obs };
                spec.push_critic_input(
                    &mut critic_in,
                    base,
                    agent,
                    rollout.held_of(s),
                    rollout.since_event[s],
                    rollout.episode_step[group],
                    group % num_envs < every_step,
                );
            }
        }

        // Bootstrap states: every truncation's final state (when the time limit is bootstrapped),
        // then the state after the rollout, whose time is one step after the rollout's last.
        let bootstrap_limit = !spec.critic_time;
        let mut bootstrap_in = Vec::new();
        let mut push_state =
            |agents: &AgentsState, env_offset: usize, episode_step: u32, buffer: &mut Vec<f32>| {
                let joint = &agents.obs[env_offset * n * obs_dim..(env_offset + 1) * n * obs_dim];
                if spec.critic_global {
                    state_env.write_state(joint, &mut state);
                }
                for agent in 0..n {
                    let a = env_offset * n + agent;
                    let base = if spec.critic_global {
                        &state[..]
                    } else {
                        &joint[agent * obs_dim..(agent + 1) * obs_dim]
                    };
                    spec.push_critic_input(
                        buffer,
                        base,
                        agent,
                        agents.held_of(a),
                        agents.since_event[a],
                        episode_step,
                        agents.env + env_offset < every_step,
                    );
                }
            };
        let mut final_row = std::collections::HashMap::new();
        if bootstrap_limit {
            for (f, agents) in rollout.finals.iter().enumerate() {
                push_state(agents, 0, 0, &mut bootstrap_in);
                final_row.insert((agents.step, agents.env), f * n);
            }
        }
        let next_base = bootstrap_in.len() / spec.critic_in();
        for env in 0..num_envs {
            let last = (steps - 1) * num_envs + env;
            let episode_step = if rollout.truncated[last] {
                0
            } else {
                rollout.episode_step[last] + 1
            };
            push_state(&rollout.next, env, episode_step, &mut bootstrap_in);
        }
        let mut next_value_source = Vec::with_capacity(samples);
        let mut truncated = Vec::with_capacity(samples);
        for t in 0..steps {
            for env in 0..num_envs {
                let ended = rollout.truncated[t * num_envs + env];
                for agent in 0..n {
                    truncated.push(ended);
                    next_value_source.push(if ended && !bootstrap_limit {
                        NextValue::End
                    } else if ended {
                        NextValue::Bootstrap(final_row[&(t, env)] + agent)
                    } else if t + 1 < steps {
                        NextValue::Sample(rollout.sample(t + 1, env, agent))
                    } else {
                        NextValue::Bootstrap(next_base + env * n + agent)
                    });
                }
            }
        }

        let learns = spec.mode.learns_trigger();
        let mut masks = Masks {
            trigger_event: vec![0.0; samples],
            trigger_quiet: vec![0.0; samples],
            action: vec![0.0; samples],
            policy: vec![0.0; samples],
        };
        let mut old_logp = Vec::with_capacity(samples);
        let mut penalised_reward = Vec::with_capacity(samples);
        for s in 0..samples {
            let (event, forced) = (rollout.event[s], rollout.forced[s]);
            let sampled_trigger = learns && !forced;
            masks.trigger_event[s] = f32::from(u8::from(sampled_trigger && event));
            masks.trigger_quiet[s] = f32::from(u8::from(sampled_trigger && !event));
            masks.action[s] = f32::from(u8::from(event));
            masks.policy[s] = f32::from(u8::from(sampled_trigger || event));
            old_logp.push(rollout.trigger_logp[s] + rollout.action_logp[s]);
            let penalised = spec.mode.penalises(event, forced);
            penalised_reward.push(rollout.reward[s] - if penalised { penalty } else { 0.0 });
        }

        let bootstrap_rows = bootstrap_in.len() / spec.critic_in();
        Ok(Self {
            groups: steps * num_envs,
            n_agents: n,
            actor_in: Tensor::from_vec(actor_in, (samples, spec.actor_in()), device)?,
            trigger_in: if learns {
                Some(Tensor::from_vec(
                    trigger_in,
                    (samples, spec.trigger_in()),
                    device,
                )?)
            } else {
                None
            },
            board_in: if spec.mode == TriggerMode::Attention {
                let mut board_in = Vec::with_capacity(samples * spec.actor_in());
                for s in 0..samples {
                    spec.push_actor_input(
                        &mut board_in,
                        &rollout.board_obs[s * obs_dim..(s + 1) * obs_dim],
                        s % n,
                    );
                }
                Some(Tensor::from_vec(
                    board_in,
                    (steps * num_envs, n, spec.actor_in()),
                    device,
                )?)
            } else {
                None
            },
            board_heard: match &spec.comm {
                Some(graph) if spec.mode == TriggerMode::Attention => {
                    let mut heard = Heard::with_capacity(samples);
                    for s in 0..samples {
                        heard.push(graph, s % n, &rollout.obs[s * obs_dim..(s + 1) * obs_dim]);
                    }
                    Some(heard)
                }
                _ => None,
            },
            critic_in: Tensor::from_vec(critic_in, (samples, spec.critic_in()), device)?,
            bootstrap_in: Tensor::from_vec(
                bootstrap_in,
                (bootstrap_rows, spec.critic_in()),
                device,
            )?,
            next_value_source,
            actions: if rollout.action_dim == 0 {
                Tensor::from_slice(&rollout.action, samples, device)?
            } else {
                Tensor::from_slice(&rollout.action_value, (samples, rollout.action_dim), device)?
            },
            masks,
            old_logp,
            penalised_reward,
            truncated,
        })
    }

    pub fn samples(&self) -> usize {
        self.groups * self.n_agents
    }

    /// The sample rows of the given environment steps.
    pub fn rows_of(&self, groups: &[u32]) -> Vec<u32> {
        let n = self.n_agents as u32;
        groups
            .iter()
            .flat_map(|&g| (0..n).map(move |i| g * n + i))
            .collect()
    }
}

/// What the current parameters say about a set of samples.
pub struct PolicyTerms {
    /// Joint log-probability of what each agent did, `(rows)`.
    pub logp: Tensor,
    /// Entropy of the action distribution, `(rows)`.
    pub action_entropy: Tensor,
    /// Entropy of the trigger's Bernoulli, `(rows)` (zeros without a learned trigger).
    pub trigger_entropy: Tensor,
    /// Critic outputs, `(rows)`.
    pub values: Tensor,
}

/// `log(sigmoid(z))`, differentiable and stable: `-(relu(-z) + log(1 + exp(-|z|)))`.
fn log_sigmoid(z: &Tensor) -> candle::Result<Tensor> {
    let softplus_neg = (z.neg()?.relu()? + (z.abs()?.neg()?.exp()? + 1.0)?.log()?)?;
    softplus_neg.neg()
}

/// The log-probabilities of firing and of holding under the trigger's logits `z` and
/// `trigger.fire_floor`: `ln(floor + (1 - floor) sigmoid(z))` and
/// `ln(1 - floor) + log_sigmoid(-z)`, the sampler's (`common::model::sample::bernoulli_logit`);
/// at floor 0 `log_sigmoid(z)` and `log_sigmoid(-z)`.
fn trigger_log_probs(z: &Tensor, floor: f64) -> candle::Result<(Tensor, Tensor)> {
    let log_quiet = log_sigmoid(&z.neg()?)?;
    if floor == 0.0 {
        return Ok((log_sigmoid(z)?, log_quiet));
    }
    let log_fire = ((log_sigmoid(z)?.exp()? * (1.0 - floor))? + floor)?.log()?;
    Ok((log_fire, (log_quiet + (-floor).ln_1p())?))
}

/// The largest log standard deviation the entropy bonus of a continuous action pays for: a
/// standard deviation of 1, half the [-1, 1] range the policy acts in. A sample beyond the range
/// is clipped, so a wider Gaussian hardly spreads the actions applied any more, only piles them
/// onto the ends; its entropy keeps growing, though, and a bonus on it drives the standard
/// deviation up without bound (Adam steps a parameter that only the bonus pulls at the full
/// learning rate), which leaves the means' effect on the applied action ever smaller.
pub const MAX_BONUS_LOG_STD: f64 = 0.0;

/// The log-density of `actions` under the diagonal Gaussian of `mean` and `log_std`, and its
/// entropy with each standard deviation capped at [`MAX_BONUS_LOG_STD`], per row:
/// `sum_k -((a_k - m_k) / s_k)^2 / 2 - log s_k - ln(2 pi) / 2` and
/// `sum_k min(log s_k, cap) + 1/2 + ln(2 pi) / 2`. `mean`, `actions: (rows, dim)`, `log_std: (dim)`.
fn gaussian_terms(
    mean: &Tensor,
    log_std: &Tensor,
    actions: &Tensor,
) -> candle::Result<(Tensor, Tensor)> {
    let (rows, _) = mean.dims2()?;
    let log_std_rows = log_std.unsqueeze(0)?.broadcast_as(mean.shape())?;
    let scaled = ((actions - mean)? / log_std_rows.exp()?)?;
    let log_density = ((scaled.sqr()? * -0.5)? - &log_std_rows)?;
    let logp = (log_density.sum(1)? - HALF_LN_TAU * log_std.dims1()? as f64)?;
    let entropy = ((log_std.minimum(MAX_BONUS_LOG_STD)? + (0.5 + HALF_LN_TAU))?.sum_all()?)
        .unsqueeze(0)?
        .broadcast_as(rows)?
        .contiguous()?;
    Ok((logp, entropy))
}

/// Evaluates the model on the samples of environment steps `groups` (`rows` = their sample
/// rows, from [`Batch::rows_of`]).
pub fn policy_terms(
    model: &PolicyModel,
    batch: &Batch,
    groups: &[u32],
    rows: &[u32],
) -> candle::Result<PolicyTerms> {
    let ActorTerms {
        logp,
        action_entropy,
        trigger_entropy,
    } = actor_terms(model, batch, groups, rows)?;
    Ok(PolicyTerms {
        logp,
        action_entropy,
        trigger_entropy,
        values: critic_values(model, batch, rows)?,
    })
}

/// The critic's outputs on `rows`, `(rows)`.
pub fn critic_values(model: &PolicyModel, batch: &Batch, rows: &[u32]) -> candle::Result<Tensor> {
    let row_index = Tensor::from_slice(rows, rows.len(), &Device::Cpu)?;
    model.value(&batch.critic_in.index_select(&row_index, 0)?)
}

/// [`PolicyTerms`] but the critic's: what the actor's parameters (encoder, heads, attention)
/// are differentiated through.
pub struct ActorTerms {
    pub logp: Tensor,
    pub action_entropy: Tensor,
    pub trigger_entropy: Tensor,
}

/// The actor's terms of [`policy_terms`].
pub fn actor_terms(
    model: &PolicyModel,
    batch: &Batch,
    groups: &[u32],
    rows: &[u32],
) -> candle::Result<ActorTerms> {
    let device = &Device::Cpu;
    let row_index = Tensor::from_slice(rows, rows.len(), device)?;
    let pick = |mask: &[f32]| -> candle::Result<Tensor> {
        let values: Vec<f32> = rows.iter().map(|&r| mask[r as usize]).collect();
        Tensor::from_vec(values, rows.len(), device)
    };
    let actor_in = batch.actor_in.index_select(&row_index, 0)?;
    // Where nothing but the action head reads the encoder's features, the encoder and the head
    // run as one operation and the features are never a tensor of their own.
    let features = (batch.board_in.is_some() || batch.trigger_in.is_some())
        .then(|| model.encode(&actor_in))
        .transpose()?;
    let aggregate = match (&batch.board_in, &features) {
        (Some(board_in), Some(features)) => {
            let group_index = Tensor::from_slice(groups, groups.len(), device)?;
            let messages = model.messages(&board_in.index_select(&group_index, 0)?)?;
            let (m, n, h) = messages.dims3()?;
            match &batch.board_heard {
                // The agents of an environment step are the queries of that step's board.
                None => {
                    let queries = features.reshape((m, n, h))?;
                    Some(
                        model
                            .attend(&queries, &messages, None)?
                            .reshape((m * n, h))?,
                    )
                }
                // Each agent is the one query of the entries of its step's board it heard
                // (`rows` come group by group, `n` per group); when some agent heard everyone,
                // the step's agents are the queries of its whole board, masked.
                Some(heard) => {
                    let queries: Vec<(&[u32], u32)> = rows
                        .iter()
                        .enumerate()
                        .map(|(q, &sample)| (heard.of(sample as usize), (q / n * n) as u32))
                        .collect();
                    let gather = Gather::of(&queries, n);
                    let width = gather.width;
                    if width == n {
                        let mask = Tensor::from_vec(gather.mask, (m, n, n), device)?;
                        let queries = features.reshape((m, n, h))?;
                        Some(
                            model
                                .attend(&queries, &messages, Some(&mask))?
                                .reshape((m * n, h))?,
                        )
                    } else {
                        let index = Tensor::from_vec(gather.index, m * n * width, device)?;
                        let (keys, values) = model.keys_values(&messages.reshape((m * n, h))?)?;
                        let read =
                            |t: &Tensor| t.index_select(&index, 0)?.reshape((m * n, width, h));
                        let mask = Tensor::from_vec(gather.mask, (m * n, width), device)?;
                        Some(model.attend_read(features, &read(&keys)?, &read(&values)?, &mask)?)
                    }
                }
            }
        }
        _ => None,
    };
    let head = match &features {
        Some(features) => model.action_logits(features, aggregate.as_ref())?,
        None => model.encoded_action_logits(&actor_in)?,
    };
    let actions = batch.actions.index_select(&row_index, 0)?;
    let (action_logp, action_entropy) = match model.spec().actions {
        ActionSpace::Discrete { .. } => {
            let log_probs = candle_nn::ops::log_softmax(&head, D::Minus1)?;
            let action_logp = log_probs.gather(&actions.unsqueeze(1)?, 1)?.squeeze(1)?;
            let entropy = (log_probs.exp()? * &log_probs)?.sum(1)?.neg()?;
            (action_logp, entropy)
        }
        ActionSpace::Continuous { .. } => gaussian_terms(&head, model.action_log_std()?, &actions)?,
    };
    let mut logp = (action_logp * pick(&batch.masks.action)?)?;
    let trigger_entropy = match (&batch.trigger_in, &features) {
        (Some(trigger_in), Some(features)) => {
            let z = model.trigger_logits(features, &trigger_in.index_select(&row_index, 0)?)?;
            let (log_fire, log_quiet) = trigger_log_probs(&z, model.spec().fire_floor)?;
            logp = ((logp + (&log_fire * pick(&batch.masks.trigger_event)?)?)?
                + (&log_quiet * pick(&batch.masks.trigger_quiet)?)?)?;
            ((log_fire.exp()? * &log_fire)? + (log_quiet.exp()? * &log_quiet)?)?.neg()?
        }
        _ => Tensor::zeros(rows.len(), candle::DType::F32, device)?,
    };
    Ok(ActorTerms {
        logp,
        action_entropy,
        trigger_entropy,
    })
}

/// `sum(x * mask) / max(sum(mask), 1)` with the mask given on the CPU.
pub fn masked_mean(x: &Tensor, mask: &[f32]) -> candle::Result<Tensor> {
    let count = mask.iter().sum::<f32>().max(1.0);
    let mask_t = Tensor::from_slice(mask, mask.len(), &Device::Cpu)?;
    (x * mask_t)?.sum_all()? / f64::from(count)
}

/// Normalises `values` to zero mean and unit variance over the entries where `mask` is 1.
pub fn normalize_masked(values: &mut [f32], mask: &[f32]) {
    let count = mask.iter().sum::<f32>();
    if count < 2.0 {
        return;
    }
    let mean = values
        .iter()
        .zip(mask)
        .map(|(v, m)| f64::from(v * m))
        .sum::<f64>()
        / f64::from(count);
    let var = values
        .iter()
        .zip(mask)
        .map(|(v, m)| f64::from(*m) * (f64::from(*v) - mean).powi(2))
        .sum::<f64>()
        / f64::from(count - 1.0);
    let std = var.sqrt() + 1e-8;
    for v in values.iter_mut() {
        *v = ((f64::from(*v) - mean) / std) as f32;
    }
}

/// `1 - Var(returns - values) / Var(returns)` (NaN when the returns are constant).
pub fn explained_variance(values: &[f32], returns: &[f32]) -> f64 {
    let n = returns.len() as f64;
    let mean = |xs: &mut dyn Iterator<Item = f64>| xs.sum::<f64>() / n;
    let mr = mean(&mut returns.iter().map(|&r| f64::from(r)));
    let var_r = mean(&mut returns.iter().map(|&r| (f64::from(r) - mr).powi(2)));
    let diffs: Vec<f64> = returns
        .iter()
        .zip(values)
        .map(|(r, v)| f64::from(r - v))
        .collect();
    let md = mean(&mut diffs.iter().copied());
    let var_d = mean(&mut diffs.iter().map(|d| (d - md).powi(2)));
    if var_r == 0.0 {
        f64::NAN
    } else {
        1.0 - var_d / var_r
    }
}

/// Statistics of one update, averaged over its gradient steps.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LossStats {
    pub policy_loss: f64,
    pub value_loss: f64,
    pub action_entropy: f64,
    pub trigger_entropy: f64,
    pub approx_kl: f64,
    pub clipfrac: f64,
    /// Norm of the policy's gradient (encoder, heads, attention) before clipping.
    pub grad_norm: f64,
    /// Norm of the critic's gradient before clipping.
    pub value_grad_norm: f64,
}

impl LossStats {
    fn accumulate(&mut self, other: &LossStats) {
        self.policy_loss += other.policy_loss;
        self.value_loss += other.value_loss;
        self.action_entropy += other.action_entropy;
        self.trigger_entropy += other.trigger_entropy;
        self.approx_kl += other.approx_kl;
        self.clipfrac += other.clipfrac;
        self.grad_norm += other.grad_norm;
        self.value_grad_norm += other.value_grad_norm;
    }

    fn scaled(mut self, factor: f64) -> Self {
        self.policy_loss *= factor;
        self.value_loss *= factor;
        self.action_entropy *= factor;
        self.trigger_entropy *= factor;
        self.approx_kl *= factor;
        self.clipfrac *= factor;
        self.grad_norm *= factor;
        self.value_grad_norm *= factor;
        self
    }
}

#[cfg(test)]
mod tests {
    use candle::{Device, Tensor, Var};

    use super::*;

    #[test]
    fn the_gaussian_entropy_pays_for_a_spread_up_to_its_cap_and_the_density_uses_the_whole() {
        // Two values, log stds -0.5 (below the cap of 0) and 1.5 (above); one row, mean 0,
        // action (0.5, 2).
        let log_std = Var::new(&[-0.5f32, 1.5], &Device::Cpu).expect("var");
        let mean = Tensor::new(&[[0.0f32, 0.0]], &Device::Cpu).expect("mean");
        let actions = Tensor::new(&[[0.5f32, 2.0]], &Device::Cpu).expect("actions");
        let (logp, entropy) = gaussian_terms(&mean, log_std.as_tensor(), &actions).expect("terms");
        // By hand: the entropy of N(0, e^-0.5) and of N(0, e^0) (capped), each log s + 1/2 +
        // ln(2 pi) / 2.
        let half = 0.5 + 0.5 * std::f64::consts::TAU.ln();
        let want = (-0.5 + half) + (0.0 + half);
        let got = f64::from(entropy.to_vec1::<f32>().expect("entropy")[0]);
        assert!((got - want).abs() < 1e-6, "{got} vs {want}");
        // d entropy / d log s: 1 below the cap, 0 above it.
        let grads = entropy
            .sum_all()
            .expect("sum")
            .backward()
            .expect("backward");
        let g = grads
            .get(log_std.as_tensor())
            .expect("gradient")
            .to_vec1::<f32>()
            .expect("values");
        assert_eq!(g, vec![1.0, 0.0]);
        // The density uses the uncapped spread: d logp / d log s = (a / s)^2 - 1 for each value.
        let grads = logp.sum_all().expect("sum").backward().expect("backward");
        let g = grads
            .get(log_std.as_tensor())
            .expect("gradient")
            .to_vec1::<f32>()
            .expect("values");
        let want = [
            (0.5 / (-0.5f64).exp()).powi(2) - 1.0,
            (2.0 / 1.5f64.exp()).powi(2) - 1.0,
        ];
        for (got, want) in g.iter().zip(want) {
            assert!((f64::from(*got) - want).abs() < 1e-5, "{got} vs {want}");
        }
    }
}
