//! The ET-MAPG / AET-MAPG network (docs/ALGORITHM.md §1-2): one model with two heads, shared
//! by all agents (a one-hot agent id tells them apart).
//!
//! - `encoder`: an MLP over the agent's observation (and id), feeding both heads.
//! - `action_head`: categorical logits, or with continuous actions the means of a diagonal
//!   Gaussian beside a learned log standard deviation per value (not a function of the state);
//!   with AET it also takes the attention aggregate `b_i`.
//! - `trigger_head`: one logit for "decide again now", from the encoder features beside the
//!   trigger-only inputs: the error `e = o(k) - o(t_j)`, the held action (one-hot, or a continuous
//!   action's values clipped into [-1, 1]) and the age `min(k - t_j, A) / A`. Only in the
//!   `learned` and `attention` modes.
//! - `attention` (AET only): a message encoder over the observation an agent had at its last
//!   event, and 4-head scaled dot-product attention from the agent's features over the board of
//!   every agent's latest message.
//! - `critic`: a separate MLP on the local observation (IPPO, IA2C) or the global state (MAPPO),
//!   plus the id and, in event-triggered modes, the held action and age (which are part of the
//!   agent's state: between events the held action is what it applies), and with
//!   `algo.time_limit = "terminal"` the time into the episode (the return left depends on it).
//!
//! Each part is a file of its own, built the candle way from a `VarBuilder` narrowed to its name
//! (`vars`: variables created on demand from the run's seeded stream) and used as a candle
//! `Module`; the layers they are made of are in `layers`. Variables are named after the parts
//! ([`Part`]: `encoder.0.weight`, `trigger_head.1.bias`, ...), so a checkpoint shows the
//! architecture; the actor needs only the trigger path ([`TRIGGER_PATH`]), the policy server
//! the action path. Shapes are given as `(rows, width)`.

mod action_head;
mod attention;
mod critic;
mod encoder;
pub mod init;
mod layers;
mod macs;
pub mod ops;
pub mod sample;
mod trigger_head;
pub mod vars;

use std::collections::BTreeMap;

use candle::{Device, Module, Tensor, Var};
use candle_nn::VarMap;

use action_head::ActionHead;
use attention::MessageAttention;
use critic::Critic;
use encoder::Encoder;
use trigger_head::TriggerHead;

pub use macs::{Macs, PartMacs};

use crate::comm::Neighbours;
use crate::config::{Activation, AlgoName, ExperimentConfig, TimeLimit, TriggerMode};
use crate::env::{ActionSpace, EnvSpec};
use crate::trajectory::Held;

/// Everything that fixes the network's shapes.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelSpec {
    pub n_agents: usize,
    pub obs_dim: usize,
    pub state_dim: usize,
    pub actions: ActionSpace,
    pub mode: TriggerMode,
    /// The critic sees the global state (MAPPO) rather than the local observation.
    pub critic_global: bool,
    pub hidden: usize,
    pub heads: usize,
    pub agent_id: bool,
    /// AET: the message encoder reads the sender's id too (`model.message_id`).
    pub message_id: bool,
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
    /// `trigger.fire_floor`: the least firing probability of a learned trigger.
    pub fire_floor: f64,
    /// AET's communication graph where it is not the complete one.
    pub comm: Option<Neighbours>,
    /// `trigger.every_step_share`: where it is above 0, some instances decide at every step in
    /// training and the critic sees which kind of instance it values.
    pub every_step_share: f64,
}

impl ModelSpec {
    pub fn new(config: &ExperimentConfig, env: &EnvSpec) -> Self {
        Self {
            n_agents: env.n_agents,
            obs_dim: env.obs_dim,
            state_dim: env.state_dim,
            actions: env.actions,
            mode: config.trigger.mode,
            critic_global: config.algo.name == AlgoName::Mappo,
            hidden: config.model.hidden,
            heads: config.model.heads,
            agent_id: config.model.agent_id,
            message_id: config.model.message_id,
            activation: config.model.activation,
            age_cap: config.trigger.age_cap,
            critic_time: config.algo.time_limit == TimeLimit::Terminal,
            max_steps: env.max_steps,
            trigger_init_rate: config.model.trigger_init_rate,
            fire_floor: config.trigger.fire_floor,
            comm: Neighbours::of(config),
            every_step_share: config.trigger.every_step_share,
        }
    }

    /// Whether the critic sees if its state is in an instance that decides at every step.
    pub fn critic_sees_every_step(&self) -> bool {
        self.every_step_share > 0.0
    }

    fn id_width(&self) -> usize {
        if self.agent_id { self.n_agents } else { 0 }
    }

    /// Width of the encoder's input (and of a board entry): observation and id.
    pub fn actor_in(&self) -> usize {
        self.obs_dim + self.id_width()
    }

    /// Width of the message encoder's input: the leading part of the encoder's, the observation
    /// and, with `message_id`, the id.
    pub fn message_in(&self) -> usize {
        if self.message_id {
            self.actor_in()
        } else {
            self.obs_dim
        }
    }

    /// Width of the trigger-only inputs: error, held action, age.
    pub fn trigger_in(&self) -> usize {
        self.obs_dim + self.actions.width() + 1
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
            self.actions.width() + 1
        } else {
            0
        };
        base + self.id_width()
            + trigger_state
            + usize::from(self.critic_time)
            + usize::from(self.critic_sees_every_step())
    }

    /// Appends agent `agent`'s encoder input: `[obs, one-hot id]`.
    pub fn push_actor_input(&self, out: &mut Vec<f32>, obs: &[f32], agent: usize) {
        out.extend_from_slice(obs);
        self.push_id(out, agent);
    }

    /// Appends the trigger-only inputs: `[o(k) - o(t_j), held, age]`.
    pub fn push_trigger_input(
        &self,
        out: &mut Vec<f32>,
        obs: &[f32],
        event_obs: &[f32],
        held: Held<'_>,
        steps_since_event: u32,
    ) {
        out.extend(obs.iter().zip(event_obs).map(|(o, e)| o - e));
        self.push_trigger_state(out, held, steps_since_event);
    }

    /// Appends the critic's input: `[obs or state, one-hot id, (held, age), (time), (every
    /// step)]`, the time being `episode_step / max_steps` and the last 1 in an instance that
    /// decides at every step.
    #[allow(clippy::too_many_arguments)]
    pub fn push_critic_input(
        &self,
        out: &mut Vec<f32>,
        obs_or_state: &[f32],
        agent: usize,
        held: Held<'_>,
        steps_since_event: u32,
        episode_step: u32,
        every_step: bool,
    ) {
        out.extend_from_slice(obs_or_state);
        self.push_id(out, agent);
        if self.critic_sees_trigger_state() {
            self.push_trigger_state(out, held, steps_since_event);
        }
        if self.critic_time {
            out.push(episode_step as f32 / self.max_steps.max(1) as f32);
        }
        if self.critic_sees_every_step() {
            out.push(f32::from(u8::from(every_step)));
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

    /// Appends the held action (one-hot, or the values clipped into [-1, 1], the range the
    /// environment applies) and the age.
    fn push_trigger_state(&self, out: &mut Vec<f32>, held: Held<'_>, steps_since_event: u32) {
        match held {
            Held::Discrete(held) => out.extend(
                (0..self.actions.width() as u32).map(|a| if held == Some(a) { 1.0 } else { 0.0 }),
            ),
            Held::Continuous(values) => {
                out.extend(values.iter().map(|&v| ActionSpace::clip_sample(v)))
            }
        }
        out.push(self.age(steps_since_event));
    }
}

/// The parts of the network. Each part's variables live under its name (`encoder.0.weight`,
/// `trigger_head.1.bias`, ...), so that a checkpoint shows the architecture and a share of the
/// weights is asked for by part.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Part {
    Encoder,
    Attention,
    ActionHead,
    TriggerHead,
    Critic,
}

impl Part {
    pub const ALL: [Part; 5] = [
        Part::Encoder,
        Part::Attention,
        Part::ActionHead,
        Part::TriggerHead,
        Part::Critic,
    ];

    /// The name its variables are under.
    pub fn name(self) -> &'static str {
        match self {
            Part::Encoder => "encoder",
            Part::Attention => "attention",
            Part::ActionHead => "action_head",
            Part::TriggerHead => "trigger_head",
            Part::Critic => "critic",
        }
    }

    /// The part variable `name` belongs to.
    pub fn of(name: &str) -> Option<Part> {
        let (part, _) = name.split_once('.')?;
        Part::ALL.into_iter().find(|p| p.name() == part)
    }
}

/// The parts on the actor's trigger path: what it needs to decide when to ask for an action.
pub const TRIGGER_PATH: [Part; 2] = [Part::Encoder, Part::TriggerHead];

/// The parts that act (all but the critic): what a policy server needs.
pub const POLICY_PATH: [Part; 4] = [
    Part::Encoder,
    Part::Attention,
    Part::ActionHead,
    Part::TriggerHead,
];

/// The whole model; its variables live in one `VarMap`.
pub struct PolicyModel {
    spec: ModelSpec,
    varmap: VarMap,
    encoder: Encoder,
    action_head: ActionHead,
    trigger_head: Option<TriggerHead>,
    attention: Option<MessageAttention>,
    critic: Critic,
}

/// Named parameter values, the unit in which weights travel from the learner to actors and the
/// policy server.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Weights {
    pub tensors: BTreeMap<String, (Vec<usize>, Vec<f32>)>,
}

const SQRT_2: f64 = std::f64::consts::SQRT_2;

impl PolicyModel {
    /// A freshly initialised model; the same spec and seed give the same weights.
    pub fn new(spec: ModelSpec, seed: u64) -> candle::Result<Self> {
        let varmap = VarMap::new();
        let vb = vars::model_vars(&varmap, seed);
        // The parts draw their initial weights in this order.
        let encoder = Encoder::new(&vb.pp(Part::Encoder.name()), &spec)?;
        let attention = (spec.mode == TriggerMode::Attention)
            .then(|| MessageAttention::new(&vb.pp(Part::Attention.name()), &spec))
            .transpose()?;
        let action_in = if attention.is_some() {
            2 * spec.hidden
        } else {
            spec.hidden
        };
        let action_head = ActionHead::new(&vb.pp(Part::ActionHead.name()), &spec, action_in)?;
        let trigger_head = spec
            .mode
            .learns_trigger()
            .then(|| TriggerHead::new(&vb.pp(Part::TriggerHead.name()), &spec))
            .transpose()?;
        let critic = Critic::new(&vb.pp(Part::Critic.name()), &spec)?;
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
        self.attention()?.messages(board_in)
    }

    /// The attention aggregates `b_i`: in each group, every query attends over that group's
    /// board. `features: (groups, queries, hidden)`, `messages: (groups, n_agents, hidden)
    /// -> (groups, queries, hidden)`, `mask: (groups, queries, n_agents)` added to the scores
    /// (0 or [`crate::comm::MASKED`]; none: every query hears every entry). Training passes the
    /// agents of an environment step as the queries of its board; the policy server one
    /// triggered agent per group.
    pub fn attend(
        &self,
        features: &Tensor,
        messages: &Tensor,
        mask: Option<&Tensor>,
    ) -> candle::Result<Tensor> {
        self.attention()?.attend(features, messages, mask)
    }

    /// Keys and values of messages `(rows, hidden)`, for [`Self::attend_read`] to gather.
    pub fn keys_values(&self, messages: &Tensor) -> candle::Result<(Tensor, Tensor)> {
        self.attention()?.keys_values(messages)
    }

    /// The attention aggregates of queries that each read their own gathered entries (a graph
    /// other than the complete one, `crate::comm::Gather`): `features: (queries, hidden)`,
    /// `keys`, `values: (queries, width, hidden)`, `mask: (queries, width)` `-> (queries,
    /// hidden)`; the same function as [`Self::attend`] over those entries.
    pub fn attend_read(
        &self,
        features: &Tensor,
        keys: &Tensor,
        values: &Tensor,
        mask: &Tensor,
    ) -> candle::Result<Tensor> {
        self.attention()?.attend_read(features, keys, values, mask)
    }

    /// Action logits, or with continuous actions the Gaussian's means. `features: (rows,
    /// hidden)`, `aggregate: (rows, hidden)` with AET `-> (rows, actions.width())`.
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

    /// The action head's output straight from the actor inputs, for the modes without an
    /// aggregate: the encoder and the head as one operation, which spares the backward pass a
    /// gradient of the features. `obs_in: (rows, actor_in) -> (rows, n_actions)`; the same values
    /// as [`Self::encode`] then [`Self::action_logits`].
    pub fn encoded_action_logits(&self, obs_in: &Tensor) -> candle::Result<Tensor> {
        if self.attention.is_some() {
            return Err(candle::Error::Msg(
                "AET's action head takes an aggregate".into(),
            ));
        }
        self.encoder
            .forward_with_head(obs_in, self.action_head.layer())
    }

    /// The continuous action Gaussian's log standard deviations, `(action_dim)`.
    pub fn action_log_std(&self) -> candle::Result<&Tensor> {
        self.action_head
            .log_std()
            .ok_or_else(|| candle::Error::Msg("discrete actions have no log-std".into()))
    }

    /// State values. `critic_in: (rows, critic_in) -> (rows)`.
    pub fn value(&self, critic_in: &Tensor) -> candle::Result<Tensor> {
        self.critic.forward(critic_in)?.squeeze(1)
    }

    /// Maps the critic's output `v` to `v * scale + shift` for every input, by rescaling its output
    /// layer (`W <- W scale`, `b <- b scale + shift`): what the value normaliser does when its
    /// statistics move, so that the critic's predictions in return units are kept.
    pub fn rescale_value_output(&self, scale: f64, shift: f64) -> candle::Result<()> {
        self.critic.rescale_output(&self.varmap, scale, shift)
    }

    fn attention(&self) -> candle::Result<&MessageAttention> {
        self.attention
            .as_ref()
            .ok_or_else(|| candle::Error::Msg("only AET has message attention".into()))
    }

    /// The current values of the variables of `parts` (all of them if `parts` is empty).
    pub fn weights(&self, parts: &[Part]) -> candle::Result<Weights> {
        let mut tensors = BTreeMap::new();
        for (name, var) in self.named_vars() {
            if parts.is_empty() || Part::of(&name).is_some_and(|p| parts.contains(&p)) {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_encoder_and_action_head_in_one_give_what_they_give_one_after_the_other() {
        let config = ExperimentConfig::load("[env]\nname = \"simple_spread\"\n", &[])
            .expect("a valid config");
        let env = config.env.build();
        let model = PolicyModel::new(ModelSpec::new(&config, env.spec()), 5).expect("model");
        let width = model.spec().actor_in();
        let inputs: Vec<f32> = (0..300 * width)
            .map(|i| ((i * 37) % 23) as f32 * 0.1 - 1.1)
            .collect();
        let inputs = Tensor::from_vec(inputs, (300, width), &Device::Cpu).expect("inputs");
        let weights: Vec<f32> = (0..300 * 5).map(|i| ((i * 13) % 7) as f32 - 3.0).collect();
        let weights = Tensor::from_vec(weights, (300, 5), &Device::Cpu).expect("weights");
        let run = |logits: Tensor| {
            let grads = (&logits * &weights)
                .and_then(|t| t.sum_all())
                .and_then(|t| t.backward())
                .expect("backward");
            let grads: Vec<Vec<f32>> = model
                .varmap
                .all_vars()
                .iter()
                .filter_map(|v| grads.get(v.as_tensor()))
                .map(|g| {
                    g.flatten_all()
                        .and_then(|g| g.to_vec1::<f32>())
                        .expect("grad")
                })
                .collect();
            (
                logits
                    .flatten_all()
                    .and_then(|l| l.to_vec1::<f32>())
                    .expect("logits"),
                grads,
            )
        };
        let apart = run(model
            .encode(&inputs)
            .and_then(|f| model.action_logits(&f, None))
            .expect("apart"));
        let together = run(model.encoded_action_logits(&inputs).expect("together"));
        assert_eq!(
            apart.1.len(),
            6,
            "the encoder's and the head's weights and biases"
        );
        assert_eq!(together, apart);
    }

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
        let weights = model.weights(&[Part::Encoder]).expect("weights");
        let fresh = PolicyModel::new(ModelSpec::new(&config, env.spec()), 3).expect("model");
        assert_eq!(weights, fresh.weights(&[Part::Encoder]).expect("weights"));
    }

    #[test]
    fn the_fused_attention_gives_the_graphs_values_and_gradients_bit_for_bit() {
        // Three agents (the eight-lane sums of the weights' and queries' gradients), five with a
        // mask, and seventeen (the outputs of those two products pass 256 elements: one
        // accumulator per element).
        for (n, groups, masked) in [(3, 40, false), (5, 7, true), (17, 3, false)] {
            let config = ExperimentConfig::load(
                &format!(
                    "[env]\nname = \"simple_spread\"\nn_agents = {n}\n[trigger]\nmode = \
                     \"attention\"\n"
                ),
                &[],
            )
            .expect("a valid config");
            let env = config.env.build();
            let model = PolicyModel::new(ModelSpec::new(&config, env.spec()), 5).expect("model");
            let h = model.spec().hidden;
            assert_eq!(
                ops::attend::fits(n, n, h / model.spec().heads),
                std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma"),
                "else this would compare the graph with itself"
            );
            let fill = |len: usize, k: usize| -> Vec<f32> {
                (0..len)
                    .map(|i| ((i * k + 5) % 29) as f32 * 0.13 - 1.8)
                    .collect()
            };
            let var = |k: usize| {
                Var::from_vec(fill(groups * n * h, k), (groups, n, h), &Device::Cpu).expect("var")
            };
            let (features, messages) = (var(7), var(11));
            let mask = masked.then(|| {
                let mask: Vec<f32> = (0..groups * n * n)
                    .map(|i| {
                        if (i * 7) % 5 == 1 {
                            crate::comm::MASKED
                        } else {
                            0.0
                        }
                    })
                    .collect();
                Tensor::from_vec(mask, (groups, n, n), &Device::Cpu).expect("mask")
            });
            let weights = Tensor::from_vec(fill(groups * n * h, 3), (groups, n, h), &Device::Cpu)
                .expect("weights");
            let bits = |t: &Tensor| -> Vec<u32> {
                let values = t.flatten_all().and_then(|t| t.to_vec1::<f32>());
                values
                    .expect("values")
                    .iter()
                    .map(|v| v.to_bits())
                    .collect()
            };
            let run = |graph_only: bool| -> Vec<Vec<u32>> {
                attention::GRAPH_ONLY.set(graph_only);
                let out = model
                    .attend(features.as_tensor(), messages.as_tensor(), mask.as_ref())
                    .expect("attend");
                attention::GRAPH_ONLY.set(false);
                let grads = (&out * &weights)
                    .and_then(|t| t.sum_all())
                    .and_then(|t| t.backward())
                    .expect("backward");
                let mut all = vec![bits(&out)];
                let mut tracked = vec![features.as_tensor().clone(), messages.as_tensor().clone()];
                tracked.extend(
                    model
                        .varmap
                        .all_vars()
                        .iter()
                        .map(|v| v.as_tensor().clone()),
                );
                for t in &tracked {
                    all.push(grads.get(t).map(bits).unwrap_or_default());
                }
                all
            };
            let (graph, fused) = (run(true), run(false));
            // The values, the features' and messages' gradients and the attention's weights'.
            assert!(
                graph.iter().filter(|g| !g.is_empty()).count() >= 10,
                "n = {n}"
            );
            for (k, (a, b)) in graph.iter().zip(&fused).enumerate() {
                assert!(a == b, "n = {n}: tensor {k} differs");
            }
            // One query per group, as the policy server asks: the forward values (its products
            // are matrix-vector products), and no backward pass.
            let one = features.as_tensor().narrow(1, 0, 1).expect("one query");
            let mask = mask.map(|m| m.narrow(1, 0, 1).expect("its mask row"));
            let values = |graph_only: bool| {
                attention::GRAPH_ONLY.set(graph_only);
                let out = model.attend(&one, messages.as_tensor(), mask.as_ref());
                attention::GRAPH_ONLY.set(false);
                out.expect("attend")
            };
            let fused = values(false);
            assert!(bits(&values(true)) == bits(&fused), "n = {n}: one query");
            let message = fused
                .sum_all()
                .and_then(|t| t.backward())
                .err()
                .map(|e| e.to_string());
            assert!(
                message.is_some_and(|m| m.contains("no backward pass")),
                "n = {n}"
            );
        }
    }

    #[test]
    fn attending_over_gathered_entries_is_attending_over_the_board_with_the_rest_masked() {
        let config = ExperimentConfig::load(
            "[env]\nname = \"simple_spread\"\nn_agents = 12\n[trigger]\nmode = \"attention\"\n",
            &[],
        )
        .expect("a valid config");
        let env = config.env.build();
        let model = PolicyModel::new(ModelSpec::new(&config, env.spec()), 5).expect("model");
        let (n, h) = (12, model.spec().hidden);
        let fill = |len: usize, k: usize| -> Vec<f32> {
            (0..len)
                .map(|i| ((i * k) % 23) as f32 * 0.05 - 0.5)
                .collect()
        };
        // Two queries over one board of 12 messages: the first hears 0, 2 and 3, the second 4.
        let messages = Tensor::from_vec(fill(n * h, 7), (n, h), &Device::Cpu).expect("messages");
        let features = Tensor::from_vec(fill(2 * h, 11), (2, h), &Device::Cpu).expect("features");
        let heard: [&[usize]; 2] = [&[0, 2, 3], &[4]];
        let masked = |list: &[usize]| -> Vec<f32> {
            (0..n)
                .map(|j| {
                    if list.contains(&j) {
                        0.0
                    } else {
                        crate::comm::MASKED
                    }
                })
                .collect()
        };
        let mask: Vec<f32> = heard.iter().flat_map(|l| masked(l)).collect();
        let board = Tensor::stack(&[&messages, &messages], 0).expect("boards");
        let whole = model
            .attend(
                &features.unsqueeze(1).expect("queries"),
                &board,
                Some(&Tensor::from_vec(mask, (2, 1, n), &Device::Cpu).expect("mask")),
            )
            .and_then(|t| t.squeeze(1)?.to_vec2::<f32>())
            .expect("attend");
        // Gathered: the second query's one entry padded to three under the masked score.
        let gather = crate::comm::Gather::of(&[(&[0, 2, 3], 0), (&[4], 0)], n);
        assert_eq!(gather.width, 3);
        let index = Tensor::from_vec(gather.index, 6, &Device::Cpu).expect("index");
        let (keys, values) = model.keys_values(&messages).expect("keys and values");
        let read = |t: &Tensor| t.index_select(&index, 0)?.reshape((2, 3, h));
        let mask = Tensor::from_vec(gather.mask, (2, 3), &Device::Cpu).expect("mask");
        let gathered = model
            .attend_read(
                &features,
                &read(&keys).expect("keys"),
                &read(&values).expect("values"),
                &mask,
            )
            .and_then(|t| t.to_vec2::<f32>())
            .expect("attend_read");
        for (a, b) in whole.iter().flatten().zip(gathered.iter().flatten()) {
            assert!((a - b).abs() < 1e-5, "{a} against {b}");
        }
        // Not trivially equal: the two queries, with their own features and entries, differ.
        assert!(
            whole[0]
                .iter()
                .zip(&whole[1])
                .any(|(a, b)| (a - b).abs() > 1e-3)
        );
    }

    #[test]
    fn a_message_without_the_id_is_the_encoding_of_the_observation_alone() {
        let text = "[env]\nname = \"simple_spread\"\n[trigger]\nmode = \"attention\"\n";
        let board_of = |model: &PolicyModel| {
            // Two entries with one observation and the ids of agents 0 and 1.
            let spec = model.spec();
            let obs: Vec<f32> = (0..spec.obs_dim)
                .map(|i| (i % 7) as f32 * 0.1 - 0.3)
                .collect();
            let mut entries = Vec::new();
            spec.push_actor_input(&mut entries, &obs, 0);
            spec.push_actor_input(&mut entries, &obs, 1);
            let board = Tensor::from_vec(entries, (1, 2, spec.actor_in()), &Device::Cpu);
            let messages = model.messages(&board.expect("board")).expect("messages");
            (
                obs,
                messages
                    .squeeze(0)
                    .and_then(|m| m.to_vec2::<f32>())
                    .expect("rows"),
            )
        };
        let config = ExperimentConfig::load(text, &["model.message_id=false".into()])
            .expect("a valid config");
        let env = config.env.build();
        let model = PolicyModel::new(ModelSpec::new(&config, env.spec()), 5).expect("model");
        let (obs, rows) = board_of(&model);
        assert_eq!(rows[0], rows[1], "who sent it no longer shows");
        // By hand: tanh(W obs + b) with the encoder's own weights, (hidden, obs_dim).
        let var = |name: &str| {
            let (_, v) = model
                .named_vars()
                .into_iter()
                .find(|(n, _)| n == name)
                .expect(name);
            v.as_tensor().clone()
        };
        let weight = var("attention.message.weight")
            .to_vec2::<f32>()
            .expect("weight");
        let bias = var("attention.message.bias")
            .to_vec1::<f32>()
            .expect("bias");
        assert_eq!(
            weight[0].len(),
            obs.len(),
            "the encoder reads the observation only"
        );
        for (k, (w, b)) in weight.iter().zip(&bias).enumerate() {
            let z: f32 = w.iter().zip(&obs).map(|(w, o)| w * o).sum::<f32>() + b;
            assert!(
                (rows[0][k] - z.tanh()).abs() < 1e-5,
                "{k}: {} against {}",
                rows[0][k],
                z.tanh()
            );
        }
        // With the id (the default), the two senders' messages differ.
        let config = ExperimentConfig::load(text, &[]).expect("a valid config");
        let model = PolicyModel::new(ModelSpec::new(&config, env.spec()), 5).expect("model");
        let (_, rows) = board_of(&model);
        assert!(
            rows[0]
                .iter()
                .zip(&rows[1])
                .any(|(a, b)| (a - b).abs() > 1e-4)
        );
    }
}
