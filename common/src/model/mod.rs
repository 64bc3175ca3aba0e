//! The ET-MAPG / AET-MAPG network (docs/ALGORITHM.md §1-2): one model with two heads, shared
//! by all agents (a one-hot agent id tells them apart).
//!
//! - `encoder`: an MLP over the agent's observation (and id), feeding both heads.
//! - `action_head`: categorical logits; with AET it also takes the attention aggregate `b_i`.
//! - `trigger_head`: one logit for "decide again now", from the encoder features beside the
//!   trigger-only inputs: the error `e = o(k) - o(t_j)`, the held action (one-hot) and the age
//!   `min(k - t_j, A) / A`. Only in the `learned` and `attention` modes.
//! - `attention` (AET only): a message encoder over the observation an agent had at its last
//!   event, and 4-head scaled dot-product attention from the agent's features over the board of
//!   every agent's latest message.
//! - `critic`: a separate MLP on the local observation (IPPO, IA2C) or the global state (MAPPO),
//!   plus the id and, in event-triggered modes, the held action and age (which are part of the
//!   agent's state: between events the held action is what it applies), and with
//!   `algo.time_limit = "terminal"` the time into the episode (the return left depends on it).
//!
//! Variables are named after the parts (`encoder.0.weight`, `trigger_head.1.bias`, ...), so a
//! checkpoint shows the architecture; the actor needs only the trigger path (`encoder.*`,
//! `trigger_head.*`), the policy server the action path. Shapes are given as `(rows, width)`.

pub mod init;
mod kernel;
pub mod ops;
pub mod sample;

use std::collections::BTreeMap;

use candle::{D, DType, Device, Tensor, Var};
use candle_nn::VarMap;

use crate::config::{Activation, AlgoName, ExperimentConfig, TimeLimit, TriggerMode};
use crate::env::EnvSpec;
use crate::rng::Rng;

/// Everything that fixes the network's shapes.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelSpec {
    pub n_agents: usize,
    pub obs_dim: usize,
    pub state_dim: usize,
    pub n_actions: usize,
    pub mode: TriggerMode,
    /// The critic sees the global state (MAPPO) rather than the local observation.
    pub critic_global: bool,
    pub hidden: usize,
    pub heads: usize,
    pub agent_id: bool,
    pub activation: Activation,
    /// A of the age input.
    pub age_cap: u32,
    /// The critic sees the time into the episode, `episode_step / max_steps`
    /// (`algo.time_limit = "terminal"`).
    pub critic_time: bool,
    /// The episode length.
    pub max_steps: usize,
    /// The trigger head's firing probability at initialisation.
    pub trigger_init_rate: f64,
}

impl ModelSpec {
    pub fn new(config: &ExperimentConfig, env: &EnvSpec) -> Self {
        Self {
            n_agents: env.n_agents,
            obs_dim: env.obs_dim,
            state_dim: env.state_dim,
            n_actions: env.n_actions,
            mode: config.trigger.mode,
            critic_global: config.algo.name == AlgoName::Mappo,
            hidden: config.model.hidden,
            heads: config.model.heads,
            agent_id: config.model.agent_id,
            activation: config.model.activation,
            age_cap: config.trigger.age_cap,
            critic_time: config.algo.time_limit == TimeLimit::Terminal,
            max_steps: env.max_steps,
            trigger_init_rate: config.model.trigger_init_rate,
        }
    }

    fn id_width(&self) -> usize {
        if self.agent_id { self.n_agents } else { 0 }
    }

    /// Width of the encoder's (and message encoder's) input: observation and id.
    pub fn actor_in(&self) -> usize {
        self.obs_dim + self.id_width()
    }

    /// Width of the trigger-only inputs: error, held action one-hot, age.
    pub fn trigger_in(&self) -> usize {
        self.obs_dim + self.n_actions + 1
    }

    /// Whether the critic also sees the held action and age.
    pub fn critic_sees_trigger_state(&self) -> bool {
        self.mode != TriggerMode::Always
    }

    /// Width of the critic's input.
    pub fn critic_in(&self) -> usize {
        let base = if self.critic_global {
            self.state_dim
        } else {
            self.obs_dim
        };
        let trigger_state = if self.critic_sees_trigger_state() {
            self.n_actions + 1
        } else {
            0
        };
        base + self.id_width() + trigger_state + usize::from(self.critic_time)
    }

    /// Appends agent `agent`'s encoder input: `[obs, one-hot id]`.
    pub fn push_actor_input(&self, out: &mut Vec<f32>, obs: &[f32], agent: usize) {
        out.extend_from_slice(obs);
        self.push_id(out, agent);
    }

    /// Appends the trigger-only inputs: `[o(k) - o(t_j), one-hot(held), age]`.
    pub fn push_trigger_input(
        &self,
        out: &mut Vec<f32>,
        obs: &[f32],
        event_obs: &[f32],
        held: Option<u32>,
        steps_since_event: u32,
    ) {
        out.extend(obs.iter().zip(event_obs).map(|(o, e)| o - e));
        self.push_trigger_state(out, held, steps_since_event);
    }

    /// Appends the critic's input: `[obs or state, one-hot id, (one-hot(held), age), (time)]`,
    /// the time being `episode_step / max_steps`.
    pub fn push_critic_input(
        &self,
        out: &mut Vec<f32>,
        obs_or_state: &[f32],
        agent: usize,
        held: Option<u32>,
        steps_since_event: u32,
        episode_step: u32,
    ) {
        out.extend_from_slice(obs_or_state);
        self.push_id(out, agent);
        if self.critic_sees_trigger_state() {
            self.push_trigger_state(out, held, steps_since_event);
        }
        if self.critic_time {
            out.push(episode_step as f32 / self.max_steps.max(1) as f32);
        }
    }

    /// The age input `min(k - t_j, A) / A`.
    pub fn age(&self, steps_since_event: u32) -> f32 {
        steps_since_event.min(self.age_cap) as f32 / self.age_cap as f32
    }

    fn push_id(&self, out: &mut Vec<f32>, agent: usize) {
        if self.agent_id {
            out.extend((0..self.n_agents).map(|j| if j == agent { 1.0 } else { 0.0 }));
        }
    }

    fn push_trigger_state(&self, out: &mut Vec<f32>, held: Option<u32>, steps_since_event: u32) {
        out.extend((0..self.n_actions as u32).map(|a| if held == Some(a) { 1.0 } else { 0.0 }));
        out.push(self.age(steps_since_event));
    }
}

/// `x W^T + b` over the last dimension of `x` (leading dimensions are flattened into rows).
struct Affine {
    weight: Tensor,
    bias: Option<Tensor>,
}

impl Affine {
    fn forward(&self, x: &Tensor) -> candle::Result<Tensor> {
        self.forward_then(x, None)
    }

    /// The layer and then `activation` if there is one. With a bias, a tanh or no activation is
    /// one fused operation (`ops::dense`).
    fn forward_then(&self, x: &Tensor, activation: Option<Activation>) -> candle::Result<Tensor> {
        let mut dims = x.dims().to_vec();
        let inputs = dims.pop().ok_or_else(|| {
            candle::Error::Msg("an affine layer needs an input with a width".into())
        })?;
        let rows = x.elem_count() / inputs.max(1);
        let x = x.reshape((rows, inputs))?;
        let y = match (&self.bias, activation) {
            (Some(bias), None | Some(Activation::Tanh)) => {
                ops::dense(&x, &self.weight, bias, activation == Some(Activation::Tanh))?
            }
            (bias, activation) => {
                let y = x.matmul(&self.weight.t()?)?;
                let y = match bias {
                    Some(bias) => ops::add_bias(&y, bias)?,
                    None => y,
                };
                match activation {
                    Some(Activation::Tanh) => ops::tanh_tensor(&y)?,
                    Some(Activation::Relu) => y.relu()?,
                    None => y,
                }
            }
        };
        dims.push(self.weight.dim(0)?);
        y.reshape(dims)
    }
}

/// Affine layers with the activation between them (and after the last one if `activate_last`).
struct Mlp {
    layers: Vec<Affine>,
    activation: Activation,
    activate_last: bool,
}

impl Mlp {
    fn forward(&self, x: &Tensor) -> candle::Result<Tensor> {
        let mut x = x.clone();
        for (i, layer) in self.layers.iter().enumerate() {
            let activated = self.activate_last || i + 1 < self.layers.len();
            x = layer.forward_then(&x, activated.then_some(self.activation))?;
        }
        Ok(x)
    }
}

/// AET's message encoder and multi-head attention over the message board.
struct MessageAttention {
    message: Affine,
    query: Affine,
    key: Affine,
    value: Affine,
    output: Affine,
    heads: usize,
    activation: Activation,
}

/// The whole model; its variables live in one `VarMap`.
pub struct PolicyModel {
    spec: ModelSpec,
    varmap: VarMap,
    encoder: Mlp,
    action_head: Affine,
    trigger_head: Option<Mlp>,
    attention: Option<MessageAttention>,
    critic: Mlp,
}

/// Named parameter values, the unit in which weights travel from the learner to actors and the
/// policy server.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Weights {
    pub tensors: BTreeMap<String, (Vec<usize>, Vec<f32>)>,
}

const SQRT_2: f64 = std::f64::consts::SQRT_2;

/// Creates and registers the variables of one layer, initialised orthogonally.
struct Builder<'a> {
    varmap: &'a VarMap,
    rng: Rng,
}

impl Builder<'_> {
    fn linear(
        &mut self,
        name: &str,
        inputs: usize,
        outputs: usize,
        gain: f64,
    ) -> candle::Result<Affine> {
        self.affine(name, inputs, outputs, gain, true)
    }

    fn affine(
        &mut self,
        name: &str,
        inputs: usize,
        outputs: usize,
        gain: f64,
        with_bias: bool,
    ) -> candle::Result<Affine> {
        let weight = init::orthogonal(outputs, inputs, gain, &mut self.rng);
        let weight = Var::from_tensor(&Tensor::from_vec(weight, (outputs, inputs), &Device::Cpu)?)?;
        let mut vars = self
            .varmap
            .data()
            .lock()
            .expect("the var map lock is never poisoned");
        vars.insert(format!("{name}.weight"), weight.clone());
        let bias = if with_bias {
            let bias = Var::zeros(outputs, DType::F32, &Device::Cpu)?;
            vars.insert(format!("{name}.bias"), bias.clone());
            Some(bias.as_tensor().clone())
        } else {
            None
        };
        Ok(Affine {
            weight: weight.as_tensor().clone(),
            bias,
        })
    }

    fn mlp(
        &mut self,
        name: &str,
        widths: &[usize],
        gains: &[f64],
        activation: Activation,
        activate_last: bool,
    ) -> candle::Result<Mlp> {
        let layers = widths
            .windows(2)
            .zip(gains)
            .enumerate()
            .map(|(i, (w, &gain))| self.linear(&format!("{name}.{i}"), w[0], w[1], gain))
            .collect::<candle::Result<_>>()?;
        Ok(Mlp {
            layers,
            activation,
            activate_last,
        })
    }
}

impl PolicyModel {
    /// A freshly initialised model; the same spec and seed give the same weights.
    pub fn new(spec: ModelSpec, seed: u64) -> candle::Result<Self> {
        let varmap = VarMap::new();
        let mut b = Builder {
            varmap: &varmap,
            rng: Rng::stream(seed, 0x1417),
        };
        let h = spec.hidden;
        let act = spec.activation;
        let encoder = b.mlp(
            "encoder",
            &[spec.actor_in(), h, h],
            &[SQRT_2, SQRT_2],
            act,
            true,
        )?;
        let attention = if spec.mode == TriggerMode::Attention {
            Some(MessageAttention {
                message: b.linear("attention.message", spec.actor_in(), h, SQRT_2)?,
                query: b.linear("attention.query", h, h, 1.0)?,
                // A key bias adds the same q.b to every score of a query, which the softmax
                // cancels: it could never learn, so there is none.
                key: b.affine("attention.key", h, h, 1.0, false)?,
                value: b.linear("attention.value", h, h, 1.0)?,
                output: b.linear("attention.output", h, h, 1.0)?,
                heads: spec.heads,
                activation: act,
            })
        } else {
            None
        };
        let action_in = if attention.is_some() { 2 * h } else { h };
        let action_head = b.linear("action_head", action_in, spec.n_actions, 0.01)?;
        let trigger_head = if spec.mode.learns_trigger() {
            let head = b.mlp(
                "trigger_head",
                &[h + spec.trigger_in(), h, 1],
                &[SQRT_2, 0.01],
                act,
                false,
            )?;
            // The output weights are near zero, so the bias alone sets the initial firing
            // probability: logit(trigger_init_rate).
            let rate = spec.trigger_init_rate;
            if let Some(bias) = head.layers.last().and_then(|l| l.bias.as_ref()) {
                let logit = (rate / (1.0 - rate)).ln() as f32;
                bias.slice_set(&Tensor::new(&[logit], &Device::Cpu)?, 0, 0)?;
            }
            Some(head)
        } else {
            None
        };
        let critic = b.mlp(
            "critic",
            &[spec.critic_in(), h, h, 1],
            &[SQRT_2, SQRT_2, 1.0],
            act,
            false,
        )?;
        Ok(Self {
            spec,
            varmap,
            encoder,
            action_head,
            trigger_head,
            attention,
            critic,
        })
    }

    pub fn spec(&self) -> &ModelSpec {
        &self.spec
    }

    /// Every trainable variable with its name, in name order.
    pub fn named_vars(&self) -> Vec<(String, Var)> {
        let vars = self
            .varmap
            .data()
            .lock()
            .expect("the var map lock is never poisoned");
        let mut named: Vec<(String, Var)> =
            vars.iter().map(|(n, v)| (n.clone(), v.clone())).collect();
        named.sort_by(|a, b| a.0.cmp(&b.0));
        named
    }

    /// The encoder features. `obs_in: (rows, actor_in) -> (rows, hidden)`.
    pub fn encode(&self, obs_in: &Tensor) -> candle::Result<Tensor> {
        self.encoder.forward(obs_in)
    }

    /// Trigger logits. `features: (rows, hidden)`, `trigger_in: (rows, trigger_in) -> (rows)`.
    pub fn trigger_logits(&self, features: &Tensor, trigger_in: &Tensor) -> candle::Result<Tensor> {
        let head = self.trigger_head.as_ref().ok_or_else(|| {
            candle::Error::Msg(format!(
                "trigger mode {:?} has no trigger head",
                self.spec.mode
            ))
        })?;
        head.forward(&Tensor::cat(&[features, trigger_in], 1)?)?
            .squeeze(1)
    }

    /// Messages of a board. `board_in: (boards, n_agents, actor_in) -> (boards, n_agents, hidden)`.
    pub fn messages(&self, board_in: &Tensor) -> candle::Result<Tensor> {
        let attention = self.attention()?;
        attention
            .message
            .forward_then(board_in, Some(attention.activation))
    }

    /// The attention aggregates `b_i`: in each group, every query attends over that group's
    /// board. `features: (groups, queries, hidden)`, `messages: (groups, n_agents, hidden)
    /// -> (groups, queries, hidden)`. Training passes the agents of an environment step as the
    /// queries of its board; the policy server one triggered agent per group.
    pub fn attend(&self, features: &Tensor, messages: &Tensor) -> candle::Result<Tensor> {
        let attention = self.attention()?;
        let (groups, queries, hidden) = features.dims3()?;
        let n = messages.dim(1)?;
        let heads = attention.heads;
        let d = hidden / heads;
        let split = |t: Tensor, len: usize| {
            t.reshape((groups, len, heads, d))?
                .transpose(1, 2)?
                .contiguous()
        };
        let q = split(attention.query.forward(features)?, queries)?;
        let k = split(attention.key.forward(messages)?, n)?;
        let v = split(attention.value.forward(messages)?, n)?;
        let scores = (q.matmul(&k.transpose(2, 3)?.contiguous()?)? / (d as f64).sqrt())?;
        let weights = candle_nn::ops::softmax(&scores, D::Minus1)?;
        let mixed = weights
            .matmul(&v)?
            .transpose(1, 2)?
            .contiguous()?
            .reshape((groups, queries, hidden))?;
        attention.output.forward(&mixed)
    }

    /// Action logits. `features: (rows, hidden)`, `aggregate: (rows, hidden)` with AET
    /// `-> (rows, n_actions)`.
    pub fn action_logits(
        &self,
        features: &Tensor,
        aggregate: Option<&Tensor>,
    ) -> candle::Result<Tensor> {
        match (aggregate, self.attention.is_some()) {
            (Some(b), true) => self.action_head.forward(&Tensor::cat(&[features, b], 1)?),
            (None, false) => self.action_head.forward(features),
            _ => Err(candle::Error::Msg(
                "AET takes an aggregate, the other modes none".into(),
            )),
        }
    }

    /// State values. `critic_in: (rows, critic_in) -> (rows)`.
    pub fn value(&self, critic_in: &Tensor) -> candle::Result<Tensor> {
        self.critic.forward(critic_in)?.squeeze(1)
    }

    /// Maps the critic's output `v` to `v * scale + shift` for every input, by rescaling its output
    /// layer (`W <- W scale`, `b <- b scale + shift`): what the value normaliser does when its
    /// statistics move, so that the critic's predictions in return units are kept.
    pub fn rescale_value_output(&self, scale: f64, shift: f64) -> candle::Result<()> {
        let last = self
            .critic
            .layers
            .last()
            .ok_or_else(|| candle::Error::Msg("the critic has no layers".into()))?;
        let weight = (&last.weight * scale)?;
        let bias = last
            .bias
            .as_ref()
            .ok_or_else(|| candle::Error::Msg("the critic's output layer has a bias".into()))?;
        let bias = bias.affine(scale, shift)?;
        let vars = self
            .varmap
            .data()
            .lock()
            .expect("the var map lock is never poisoned");
        let layer = self.critic.layers.len() - 1;
        for (name, value) in [("weight", weight), ("bias", bias)] {
            let key = format!("critic.{layer}.{name}");
            vars.get(&key)
                .ok_or_else(|| candle::Error::Msg(format!("no variable named {key}")))?
                .set(&value)?;
        }
        Ok(())
    }

    /// Whether a variable belongs to the critic (the rest is the policy: encoder, heads,
    /// attention), for clipping their gradients apart.
    pub fn is_critic_var(name: &str) -> bool {
        name.starts_with("critic.")
    }

    fn attention(&self) -> candle::Result<&MessageAttention> {
        self.attention
            .as_ref()
            .ok_or_else(|| candle::Error::Msg("only AET has message attention".into()))
    }

    /// The current values of the variables whose names start with one of `prefixes` (all of
    /// them if `prefixes` is empty).
    pub fn weights(&self, prefixes: &[&str]) -> candle::Result<Weights> {
        let mut tensors = BTreeMap::new();
        for (name, var) in self.named_vars() {
            if prefixes.is_empty() || prefixes.iter().any(|p| name.starts_with(p)) {
                let values = var.as_tensor().flatten_all()?.to_vec1::<f32>()?;
                tensors.insert(name, (var.dims().to_vec(), values));
            }
        }
        Ok(Weights { tensors })
    }

    /// Sets the named variables to the given values; every name and shape must match.
    pub fn load_weights(&self, weights: &Weights) -> candle::Result<()> {
        let vars = self
            .varmap
            .data()
            .lock()
            .expect("the var map lock is never poisoned");
        for (name, (shape, values)) in &weights.tensors {
            let var = vars
                .get(name)
                .ok_or_else(|| candle::Error::Msg(format!("no variable named {name}")))?;
            if var.dims() != shape.as_slice() {
                return Err(candle::Error::Msg(format!(
                    "{name}: shape {shape:?} does not match the model's {:?}",
                    var.dims()
                )));
            }
            var.set(&Tensor::from_slice(values, shape.as_slice(), &Device::Cpu)?)?;
        }
        Ok(())
    }

    /// Writes every variable to a safetensors file.
    pub fn save(&self, path: &std::path::Path) -> candle::Result<()> {
        self.varmap.save(path)
    }

    /// Reads every variable from a safetensors file written by [`PolicyModel::save`].
    pub fn load(&mut self, path: &std::path::Path) -> candle::Result<()> {
        self.varmap.load(path)
    }
}

/// The names of the variables on the actor's trigger path.
pub const TRIGGER_PATH: [&str; 2] = ["encoder.", "trigger_head."];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rescaling_the_value_output_maps_every_value_affinely() {
        let config = ExperimentConfig::load("[env]\nname = \"simple_spread\"\n", &[])
            .expect("a valid config");
        let env = config.env.build();
        let model = PolicyModel::new(ModelSpec::new(&config, env.spec()), 3).expect("model");
        let width = model.spec().critic_in();
        let inputs: Vec<f32> = (0..5 * width)
            .map(|i| ((i * 37) % 11) as f32 * 0.1 - 0.5)
            .collect();
        let inputs = Tensor::from_vec(inputs, (5, width), &Device::Cpu).expect("inputs");
        let values = |m: &PolicyModel| {
            m.value(&inputs)
                .and_then(|v| v.to_vec1::<f32>())
                .expect("values")
        };
        let before = values(&model);
        model.rescale_value_output(0.25, -3.0).expect("rescale");
        let after = values(&model);
        for (b, a) in before.iter().zip(&after) {
            assert!((a - (b * 0.25 - 3.0)).abs() < 1e-5, "{b} -> {a}");
        }
        // The critic's output layer moved; nothing else did.
        let weights = model.weights(&["encoder."]).expect("weights");
        let fresh = PolicyModel::new(ModelSpec::new(&config, env.spec()), 3).expect("model");
        assert_eq!(weights, fresh.weights(&["encoder."]).expect("weights"));
    }
}
