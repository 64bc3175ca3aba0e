//! The experiment config: what `etmapg train CONFIG.toml` reads and what the experiment service
//! accepts as TOML text. Every field has a documented default (docs/ALGORITHM.md, the
//! JaxMARL IPPO MPE baseline) and some defaults depend on the environment or the algorithm.
//!
//! Two layers: the file as written ([`ConfigFile`], where those fields may be left out) and the
//! resolved [`ExperimentConfig`], whose every field is a plain value. [`ExperimentConfig::load`]
//! parses, applies `--set` overrides, fills the defaults ([`ConfigFile::resolve`], with
//! [`EnvDefaults`]) and validates, so that the written `config.toml` of a run is complete. An
//! unknown key or an invalid value is a [`FieldError`] naming it (`train.lr`, `trigger.mode`, ...).

use serde::{Deserialize, Serialize};

use crate::env::EnvConfig;
use crate::error::FieldError;

/// A whole experiment, resolved: every default filled in.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ExperimentConfig {
    /// The environment: `name` plus its parameters.
    pub env: EnvConfig,
    pub algo: AlgoConfig,
    pub trigger: TriggerConfig,
    pub model: ModelConfig,
    pub train: TrainConfig,
}

/// An experiment as a config file writes it: the sections and fields it leaves out take their
/// defaults, and the fields whose default depends on the environment or the algorithm are
/// `None` until [`ConfigFile::resolve`].
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConfigFile {
    pub env: EnvConfig,
    #[serde(default)]
    pub algo: AlgoConfig,
    #[serde(default)]
    pub trigger: TriggerFile,
    #[serde(default)]
    pub model: ModelConfig,
    #[serde(default)]
    pub train: TrainFile,
}

/// The policy-gradient algorithm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AlgoName {
    /// Independent PPO: a critic on each agent's local observation.
    Ippo,
    /// Multi-agent PPO: a centralised critic on the global state.
    Mappo,
    /// Independent advantage actor-critic: one gradient step per batch, no ratio clipping.
    Ia2c,
}

/// What the end of an episode at the time limit means to the critic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TimeLimit {
    /// The time limit is part of the task (the return that is evaluated is over the episode):
    /// the critic sees the time into the episode and the return ends at the limit.
    Terminal,
    /// The task is an unbounded one cut for variety: the critic sees no time, and the value of
    /// the state at the limit stands in for the rest (the discounted infinite-horizon return).
    Bootstrap,
}

/// Hyperparameters of the update.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AlgoConfig {
    /// ippo | mappo | ia2c.
    pub name: AlgoName,
    /// Discount factor.
    pub gamma: f64,
    /// GAE lambda.
    pub gae_lambda: f64,
    /// PPO ratio clip range (ignored by IA2C).
    pub clip_coef: f64,
    /// Coefficient of the action entropy bonus (on event steps).
    pub ent_coef: f64,
    /// Coefficient of the trigger entropy bonus (on sampled trigger decisions).
    pub trigger_ent_coef: f64,
    /// Coefficient of the value loss.
    pub vf_coef: f64,
    /// Gradient-norm clip, applied to the policy's gradient (encoder, heads, attention) and to
    /// the critic's separately (`clip_separately`) or to both together.
    pub max_grad_norm: f64,
    /// Clip the policy's and the critic's gradient norms each on its own. With one clip over both,
    /// the value loss's gradient sets the scale and the policy's share shrinks with it.
    pub clip_separately: bool,
    /// Normalise advantages per minibatch.
    pub norm_adv: bool,
    /// Clip the value loss around the old values (PPO only).
    pub clip_vloss: bool,
    /// Normalise value targets with decaying running statistics, rescaling the critic's output
    /// layer so that its predictions are kept when the statistics move.
    pub value_norm: bool,
    /// Weight of the past in the value normaliser's moving averages, per update.
    pub value_norm_beta: f64,
    /// terminal | bootstrap: how the critic treats the episode's time limit.
    pub time_limit: TimeLimit,
    /// Anneal the learning rate linearly to 0 over training.
    pub anneal_lr: bool,
}

impl Default for AlgoConfig {
    fn default() -> Self {
        Self {
            name: AlgoName::Ippo,
            gamma: 0.99,
            gae_lambda: 0.95,
            clip_coef: 0.2,
            ent_coef: 0.01,
            trigger_ent_coef: 0.01,
            vf_coef: 0.5,
            max_grad_norm: 0.5,
            clip_separately: true,
            norm_adv: true,
            clip_vloss: false,
            value_norm: true,
            value_norm_beta: 0.99,
            time_limit: TimeLimit::Terminal,
            anneal_lr: true,
        }
    }
}

/// When agents decide again.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TriggerMode {
    /// Every step is an event: the time-triggered IPPO / MAPPO / IA2C baseline.
    Always,
    /// ET-MAPG: a learned trigger head decides.
    Learned,
    /// AET-MAPG: a learned trigger head, and attention over messages sent at events.
    Attention,
    /// The hand-made rule: an event when `||o(k) - o(t_j)|| > threshold`.
    Threshold,
}

impl TriggerMode {
    /// Whether a trigger head is sampled (and trained).
    pub fn learns_trigger(self) -> bool {
        matches!(self, TriggerMode::Learned | TriggerMode::Attention)
    }

    /// Whether an agent's event pays the trigger penalty Psi: the one rule, used by the rollout
    /// worker's accounting and by the learner's rewards. Only events the learned trigger chose
    /// are penalised; the penalty is what teaches the trigger head to fire less. A forced event
    /// (the first step of an episode) was not chosen. The `always` and `threshold` modes have no
    /// trigger head to teach, and a penalty there would only bias the action policy towards
    /// states that happen to fire the rule less, so their events are not penalised.
    pub fn penalises(self, event: bool, forced: bool) -> bool {
        self.learns_trigger() && event && !forced
    }
}

/// The event trigger.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TriggerConfig {
    /// always | learned | attention | threshold.
    pub mode: TriggerMode,
    /// Penalty Psi subtracted from the learning reward at every sampled event (default: per
    /// environment and algorithm, see [`EnvDefaults`]).
    pub penalty: f64,
    /// `threshold` mode's sigma on `||o(k) - o(t_j)||` (default: per environment).
    pub threshold: f64,
    /// Cap A of the age input `min(k - t_j, A) / A`.
    pub age_cap: u32,
    /// Fraction of `train.total_env_steps` over which the learner ramps the penalty linearly from
    /// 0 to Psi (0: the full penalty from the start; default [`DEFAULT_PENALTY_WARMUP`] with a
    /// learned trigger, 0 without, where there is no penalty).
    pub penalty_warmup: f64,
    /// Whose messages an agent's attention sees in AET (`crate::comm`): `full` (everyone's),
    /// `radius`, `nearest`, `chain` or `none`.
    #[serde(skip_serializing_if = "CommGraph::is_full")]
    pub comm_graph: CommGraph,
    /// `radius`: the distance within which an agent hears another (default 0.5).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub comm_radius: Option<f64>,
    /// `nearest`: how many of the nearest other agents an agent hears (default 2).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub comm_k: Option<usize>,
    /// The share of each actor's instances whose agents decide at every step in training
    /// ([`every_step_instances`]): their events are forced (no trigger sample, no penalty), so
    /// that the action head learns from more decisions than the trigger makes; the critic is
    /// told which kind of instance a state is in. 0: the paper's method.
    #[serde(skip_serializing_if = "is_zero")]
    pub every_step_share: f64,
    /// The least probability with which a learned trigger fires at a step: the trigger's
    /// Bernoulli fires with `fire_floor + (1 - fire_floor) sigmoid(z)` of the head's logit `z`,
    /// in training and evaluation alike, so that no state's firing probability saturates at 0
    /// and an agent whose trigger would hold for good still decides again now and then. 0: the
    /// paper's trigger, `sigmoid(z)`.
    #[serde(skip_serializing_if = "is_zero")]
    pub fire_floor: f64,
}

fn is_true(value: &bool) -> bool {
    *value
}

fn is_zero(value: &f64) -> bool {
    *value == 0.0
}

/// How many of `num_envs` instances decide at every step in training with
/// `trigger.every_step_share = share`: the first `round(share x num_envs)`, leaving at least one
/// to the trigger. The one rule, for the actors that collect and the learner that values.
pub fn every_step_instances(share: f64, num_envs: usize) -> usize {
    ((share * num_envs as f64).round() as usize).min(num_envs.saturating_sub(1))
}

/// AET's communication graph: who hears whom at a step.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CommGraph {
    /// Every agent hears every other (the paper's complete graph).
    #[default]
    Full,
    /// An agent hears the agents within `trigger.comm_radius` of it at the step.
    Radius,
    /// An agent hears its `trigger.comm_k` nearest other agents at the step.
    Nearest,
    /// Agent i hears agents i - 1 and i + 1.
    Chain,
    /// No agent hears another: each attends over its own latest message alone. AET without its
    /// communication, to measure how much a trained policy depends on the messages (`etmapg
    /// eval --set trigger.comm_graph=none`).
    #[serde(rename = "none")]
    Nobody,
}

impl CommGraph {
    pub fn is_full(&self) -> bool {
        *self == CommGraph::Full
    }
}

/// `trigger.comm_radius` when the config names none.
pub const DEFAULT_COMM_RADIUS: f64 = 0.5;

/// A learned trigger's default `trigger.penalty_warmup`: the penalty ramped up over the first
/// 30% of the run, so that the trigger keeps deciding while the action head learns
/// (docs/ALGORITHM.md section 3 says why, docs/RESULTS.md what it was measured to change).
pub const DEFAULT_PENALTY_WARMUP: f64 = 0.3;
/// `trigger.comm_k` when the config names none.
pub const DEFAULT_COMM_K: usize = 2;

/// `[trigger]` as a file writes it ([`TriggerConfig`] documents the fields).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TriggerFile {
    pub mode: TriggerMode,
    pub penalty: Option<f64>,
    pub threshold: Option<f64>,
    pub age_cap: u32,
    pub penalty_warmup: Option<f64>,
    pub comm_graph: CommGraph,
    pub comm_radius: Option<f64>,
    pub comm_k: Option<usize>,
    pub every_step_share: f64,
    pub fire_floor: f64,
}

impl Default for TriggerFile {
    fn default() -> Self {
        Self {
            mode: TriggerMode::Learned,
            penalty: None,
            threshold: None,
            age_cap: 10,
            penalty_warmup: None,
            comm_graph: CommGraph::Full,
            comm_radius: None,
            comm_k: None,
            every_step_share: 0.0,
            fire_floor: 0.0,
        }
    }
}

/// Hidden-layer activation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    Tanh,
    Relu,
}

/// The network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ModelConfig {
    /// Width of every hidden layer (and of the messages).
    pub hidden: usize,
    /// Attention heads of AET (must divide `hidden`).
    pub heads: usize,
    /// Append a one-hot agent id to the inputs (parameters are shared across agents).
    pub agent_id: bool,
    /// AET: whether a message encodes its sender's id with its observation (with `agent_id`);
    /// false leaves the id out of the message encoder's input, so that a message says what its
    /// sender saw and not who sent it.
    #[serde(skip_serializing_if = "is_true")]
    pub message_id: bool,
    /// tanh | relu.
    pub activation: Activation,
    /// The learned trigger head's firing probability at initialisation, in (0, 1) (with
    /// `trigger.fire_floor` F the trigger starts firing with `F + (1 - F) trigger_init_rate`).
    pub trigger_init_rate: f64,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            hidden: 64,
            heads: 4,
            agent_id: true,
            message_id: true,
            activation: Activation::Tanh,
            trigger_init_rate: 0.9,
        }
    }
}

/// The training run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrainConfig {
    /// Environment steps to train for, summed over instances (default: per environment).
    pub total_env_steps: u64,
    /// Environment instances stepped together.
    pub num_envs: usize,
    /// Steps per instance per update.
    pub rollout_len: usize,
    /// Passes over each batch (default 4; IA2C 1).
    pub epochs: usize,
    /// Minibatches per pass (default 4; IA2C 1).
    pub minibatches: usize,
    /// Adam learning rate (default: per environment and algorithm, [`EnvDefaults`]).
    pub lr: f64,
    /// Seed of every random number generator of the run.
    pub seed: u64,
    /// Episodes of the final evaluation (default: per environment, enough for a standard error
    /// of the mean return of about 0.1 per agent or less).
    pub eval_episodes: usize,
    /// Write a checkpoint every this many updates (0: only at the end).
    pub checkpoint_every: usize,
    /// Distributed runs: the largest policy lag (learner version minus the version a decision
    /// was made with) a rollout may have to enter an update; staler rollouts are dropped and
    /// counted. Within it, PPO's ratio against the recorded behaviour log-probabilities
    /// corrects for the lag. A single synchronous actor always has lag 0.
    pub max_policy_lag: u64,
    /// Policy versions an actor's next rollout may start behind the update its last rollout
    /// completes (at most `max_policy_lag`). 0, synchronous: each rollout waits for that update,
    /// so one actor alternates exactly like a single-process trainer. 1: the actor collects its
    /// next rollout with the weights it has while the learner trains on the last, so collection
    /// and update overlap, and with one actor every rollout after the first is one version old.
    pub collect_ahead: u64,
    /// Threads that compute each PPO minibatch's gradient (IPPO, MAPPO; IA2C's one step uses one
    /// thread): from 2 on, the critic's part on one of them and the actor's on the others, each
    /// of those on an equal share of the minibatch's environment steps, summed in a fixed order;
    /// with a learned trigger the critic's thread also takes a share of the actor's steps. 1 and
    /// 2 give the same bits where nothing is moved (deciding at every step); otherwise the result
    /// depends on this number (float summation order), never on the machine.
    pub update_threads: usize,
}

/// `[train]` as a file writes it ([`TrainConfig`] documents the fields).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainFile {
    pub total_env_steps: Option<u64>,
    pub num_envs: usize,
    pub rollout_len: usize,
    pub epochs: Option<usize>,
    pub minibatches: Option<usize>,
    pub lr: Option<f64>,
    pub seed: u64,
    pub eval_episodes: Option<usize>,
    pub checkpoint_every: usize,
    pub max_policy_lag: u64,
    pub collect_ahead: u64,
    pub update_threads: usize,
}

impl Default for TrainFile {
    fn default() -> Self {
        Self {
            total_env_steps: None,
            num_envs: 16,
            rollout_len: 128,
            epochs: None,
            minibatches: None,
            lr: None,
            seed: 0,
            eval_episodes: None,
            checkpoint_every: 50,
            max_policy_lag: 1,
            collect_ahead: 0,
            update_threads: 1,
        }
    }
}

/// The defaults that depend on the environment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnvDefaults {
    pub total_env_steps: u64,
    pub eval_episodes: usize,
    /// PPO's learning rate and penalty.
    pub lr: f64,
    pub penalty: f64,
    /// IA2C's: one gradient step per batch takes a larger penalty for its trigger to hold.
    /// Tuned on the integrator only; elsewhere lr 5e-4 and PPO's penalty.
    pub ia2c_lr: f64,
    pub ia2c_penalty: f64,
    pub threshold: f64,
}

impl EnvDefaults {
    /// Budgets that learn within minutes here; the learning rates and penalties the sweeps found
    /// (docs/RESULTS.md: on `simple_spread` at 10M steps, 0.08 is the penalty that keeps the
    /// trigger rate at or under 0.3, 0.04 does not; on `simple_reference` 0.06 gives about 0.15;
    /// on the integrator IA2C's trigger holds from 0.02, at PPO's 0.005 it stays near rate 1);
    /// thresholds of about one step's typical observation change; evaluations long enough for a
    /// standard error of the mean return of about 0.1 per agent.
    pub fn of(env: &EnvConfig) -> Self {
        match env {
            EnvConfig::SingleIntegrator(_) => Self {
                total_env_steps: 1_000_000,
                eval_episodes: 200,
                lr: 1e-3,
                penalty: 0.005,
                ia2c_lr: 1e-3,
                ia2c_penalty: 0.02,
                threshold: 0.02,
            },
            EnvConfig::MatrixGame(_) => Self {
                total_env_steps: 200_000,
                eval_episodes: 200,
                lr: 2.5e-4,
                penalty: 0.2,
                ia2c_lr: 5e-4,
                ia2c_penalty: 0.2,
                threshold: 0.5,
            },
            EnvConfig::SimpleSpread(_) => Self {
                total_env_steps: 3_000_000,
                eval_episodes: 2000,
                lr: 2e-3,
                penalty: 0.08,
                ia2c_lr: 5e-4,
                ia2c_penalty: 0.08,
                threshold: 0.2,
            },
            EnvConfig::SimpleReference(_) => Self {
                total_env_steps: 3_000_000,
                eval_episodes: 2000,
                lr: 2e-3,
                penalty: 0.06,
                ia2c_lr: 5e-4,
                ia2c_penalty: 0.06,
                threshold: 0.2,
            },
        }
    }
}

/// The most environment instances one run (and one actor) steps.
pub const MAX_NUM_ENVS: usize = 4096;
/// The longest rollout, in steps per instance.
pub const MAX_ROLLOUT_LEN: usize = 1 << 16;
/// The most float32 bytes one batch may hold (see [`ExperimentConfig::sizes`]): 4 GiB, so that
/// the update's copies of it fit a 24 GiB machine.
pub const MAX_BATCH_BYTES: u64 = 4 << 30;
/// The longest run, in env steps.
pub const MAX_TOTAL_ENV_STEPS: u64 = 1 << 40;
/// The most episodes of a final evaluation.
pub const MAX_EVAL_EPISODES: usize = 1_000_000;

/// What one batch of a run holds ([`ExperimentConfig::sizes`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunSizes {
    /// `num_envs x rollout_len`.
    pub batch_env_steps: usize,
    /// `batch_env_steps x n_agents`.
    pub agent_rows: usize,
    /// `agent_rows x (obs_dim x (2 + n_agents for AET) + state_dim + 16) x 4`.
    pub batch_bytes: u64,
}

impl ConfigFile {
    /// The config with every environment- and algorithm-dependent default filled in: the
    /// environment's [`EnvDefaults`], and for IA2C one epoch of one minibatch.
    pub fn resolve(self) -> ExperimentConfig {
        let defaults = EnvDefaults::of(&self.env);
        let ia2c = self.algo.name == AlgoName::Ia2c;
        let TriggerFile {
            mode,
            penalty,
            threshold,
            age_cap,
            penalty_warmup,
            comm_graph,
            comm_radius,
            comm_k,
            every_step_share,
            fire_floor,
        } = self.trigger;
        let TrainFile {
            total_env_steps,
            num_envs,
            rollout_len,
            epochs,
            minibatches,
            lr,
            seed,
            eval_episodes,
            checkpoint_every,
            max_policy_lag,
            collect_ahead,
            update_threads,
        } = self.train;
        let (ppo_passes, default_lr, default_penalty) = if ia2c {
            (1, defaults.ia2c_lr, defaults.ia2c_penalty)
        } else {
            (4, defaults.lr, defaults.penalty)
        };
        ExperimentConfig {
            env: self.env,
            algo: self.algo,
            trigger: TriggerConfig {
                mode,
                penalty: penalty.unwrap_or(default_penalty),
                threshold: threshold.unwrap_or(defaults.threshold),
                age_cap,
                penalty_warmup: penalty_warmup.unwrap_or(if mode.learns_trigger() {
                    DEFAULT_PENALTY_WARMUP
                } else {
                    0.0
                }),
                comm_graph,
                // The graph's own parameter gets its default; a parameter of another graph stays
                // as given, for validation to refuse.
                comm_radius: comm_radius
                    .or((comm_graph == CommGraph::Radius).then_some(DEFAULT_COMM_RADIUS)),
                comm_k: comm_k.or((comm_graph == CommGraph::Nearest).then_some(DEFAULT_COMM_K)),
                every_step_share,
                fire_floor,
            },
            model: self.model,
            train: TrainConfig {
                total_env_steps: total_env_steps.unwrap_or(defaults.total_env_steps),
                num_envs,
                rollout_len,
                epochs: epochs.unwrap_or(ppo_passes),
                minibatches: minibatches.unwrap_or(ppo_passes),
                lr: lr.unwrap_or(default_lr),
                seed,
                eval_episodes: eval_episodes.unwrap_or(defaults.eval_episodes),
                checkpoint_every,
                max_policy_lag,
                collect_ahead,
                update_threads,
            },
        }
    }
}

impl Default for ExperimentConfig {
    /// The defaults of every field, on the default environment.
    fn default() -> Self {
        ConfigFile::default().resolve()
    }
}

impl ExperimentConfig {
    /// The communication graph's fields: a graph other than `full` only in AET, its parameter
    /// only with it, and a graph of distances only where agents observe each other's positions.
    fn validate_comm(&self) -> Result<(), FieldError> {
        let t = &self.trigger;
        if !t.comm_graph.is_full() && t.mode != TriggerMode::Attention {
            return Err(FieldError::new(
                "trigger.comm_graph",
                "only AET sends messages: a graph other than \"full\" needs trigger.mode = \"attention\"",
            ));
        }
        if t.comm_radius.is_some() && t.comm_graph != CommGraph::Radius {
            return Err(FieldError::new(
                "trigger.comm_radius",
                "only with trigger.comm_graph = \"radius\"",
            ));
        }
        if t.comm_k.is_some() && t.comm_graph != CommGraph::Nearest {
            return Err(FieldError::new(
                "trigger.comm_k",
                "only with trigger.comm_graph = \"nearest\"",
            ));
        }
        if matches!(t.comm_graph, CommGraph::Radius | CommGraph::Nearest)
            && self.env.other_agents_offset().is_none()
        {
            let without = match &self.env {
                EnvConfig::SimpleSpread(_) => "env.observe_others = false hides them".to_string(),
                other => format!("{} has none", other.name()),
            };
            return Err(FieldError::new(
                "trigger.comm_graph",
                format!(
                    "a graph of distances needs agents that observe each other's positions \
                     (simple_spread's default), and {without}: use \"full\", \"chain\" or \"none\""
                ),
            ));
        }
        if let Some(radius) = t.comm_radius {
            in_range("trigger.comm_radius", radius, 0.0, 1e6, false)?;
        }
        if let Some(k) = t.comm_k {
            let n = self.env.spec().n_agents;
            if k == 0 || k >= n {
                return Err(FieldError::new(
                    "trigger.comm_k",
                    format!("must be in 1..{n} (the other agents), got {k}"),
                ));
            }
        }
        Ok(())
    }

    /// Parses TOML text, applies `overrides` (`KEY=VALUE` with a dotted key, the value in TOML
    /// syntax or a bare string), fills the environment-dependent defaults and validates.
    pub fn load(text: &str, overrides: &[String]) -> Result<Self, FieldError> {
        Self::load_unlocated(text, overrides).map_err(|mut err| {
            // Where in the text: the key's line when the config sets the field itself (an
            // override or a default has no line).
            if let Some(line) = line_of_field(text, &err.field) {
                err.message = format!("{} (line {line})", err.message);
            }
            err
        })
    }

    fn load_unlocated(text: &str, overrides: &[String]) -> Result<Self, FieldError> {
        let mut table: toml::Table = text.parse().map_err(|err: toml::de::Error| {
            let at = err
                .span()
                .map(|span| {
                    let (line, column) = line_and_column(text, span.start);
                    format!(" at line {line}, column {column}")
                })
                .unwrap_or_default();
            FieldError::new("", format!("malformed TOML{at}: {}", err.message()))
        })?;
        for pair in overrides {
            apply_override(&mut table, pair)?;
        }
        let file: ConfigFile = serde_path_to_error::deserialize(toml::Value::Table(table))
            .map_err(|err| {
                let path = err.path().to_string();
                let field = if path == "." { String::new() } else { path };
                // toml appends "in `table`" lines; the path already says where.
                let message = err.into_inner().to_string();
                let message = message.lines().next().unwrap_or_default().to_string();
                // An environment error is reported as `env: name: ...`; give it its full path.
                match message.split_once(": ") {
                    Some((inner, rest)) if field == "env" && !inner.contains(' ') => {
                        FieldError::new(format!("env.{inner}"), rest.trim())
                    }
                    _ => FieldError::new(field, message.trim()),
                }
            })?;
        let config = file.resolve();
        config.validate()?;
        Ok(config)
    }

    /// Checks every range and every relation between fields of a resolved config.
    pub fn validate(&self) -> Result<(), FieldError> {
        self.env.validate().map_err(|err| err.under("env"))?;
        let a = &self.algo;
        in_range("algo.gamma", a.gamma, 0.0, 1.0, false)?;
        in_range("algo.gae_lambda", a.gae_lambda, 0.0, 1.0, true)?;
        in_range("algo.clip_coef", a.clip_coef, 0.0, 10.0, false)?;
        in_range("algo.ent_coef", a.ent_coef, 0.0, 10.0, true)?;
        in_range("algo.trigger_ent_coef", a.trigger_ent_coef, 0.0, 10.0, true)?;
        in_range("algo.vf_coef", a.vf_coef, 0.0, 100.0, true)?;
        in_range("algo.max_grad_norm", a.max_grad_norm, 0.0, 1e6, false)?;
        if !(a.value_norm_beta > 0.0 && a.value_norm_beta < 1.0) {
            return Err(FieldError::new(
                "algo.value_norm_beta",
                format!("must be in (0, 1), got {}", a.value_norm_beta),
            ));
        }
        let t = &self.trigger;
        in_range("trigger.penalty", t.penalty, 0.0, 1e6, true)?;
        in_range("trigger.threshold", t.threshold, 0.0, 1e6, true)?;
        in_range("trigger.penalty_warmup", t.penalty_warmup, 0.0, 1.0, true)?;
        if t.age_cap == 0 {
            return Err(FieldError::new("trigger.age_cap", "must be at least 1"));
        }
        learned_trigger_share(
            "trigger.every_step_share",
            t.every_step_share,
            t.mode,
            "holds actions to learn around",
        )?;
        learned_trigger_share(
            "trigger.fire_floor",
            t.fire_floor,
            t.mode,
            "has a firing probability",
        )?;
        self.validate_comm()?;
        let m = &self.model;
        if m.hidden == 0 || m.hidden > 4096 {
            return Err(FieldError::new(
                "model.hidden",
                format!("must be in 1..=4096, got {}", m.hidden),
            ));
        }
        if m.heads == 0 || !m.hidden.is_multiple_of(m.heads) {
            return Err(FieldError::new(
                "model.heads",
                format!(
                    "must be at least 1 and divide model.hidden ({}), got {}",
                    m.hidden, m.heads
                ),
            ));
        }
        let has_an_id_to_leave_out = m.agent_id && self.trigger.mode == TriggerMode::Attention;
        if !(m.message_id || has_an_id_to_leave_out) {
            return Err(FieldError::new(
                "model.message_id",
                "only an AET message can leave out an id: needs trigger.mode = \"attention\" and \
                 model.agent_id = true",
            ));
        }
        if !(m.trigger_init_rate > 0.0 && m.trigger_init_rate < 1.0) {
            return Err(FieldError::new(
                "model.trigger_init_rate",
                format!("must be in (0, 1), got {}", m.trigger_init_rate),
            ));
        }
        let r = &self.train;
        if r.num_envs == 0 || r.num_envs > MAX_NUM_ENVS {
            return Err(FieldError::new(
                "train.num_envs",
                format!("must be in 1..={MAX_NUM_ENVS}, got {}", r.num_envs),
            ));
        }
        if r.rollout_len == 0 || r.rollout_len > MAX_ROLLOUT_LEN {
            return Err(FieldError::new(
                "train.rollout_len",
                format!("must be in 1..={MAX_ROLLOUT_LEN}, got {}", r.rollout_len),
            ));
        }
        self.sizes()?;
        let (epochs, minibatches) = (r.epochs, r.minibatches);
        if epochs == 0 {
            return Err(FieldError::new("train.epochs", "must be at least 1"));
        }
        if a.name == AlgoName::Ia2c && (epochs != 1 || minibatches != 1) {
            let field = if epochs != 1 {
                "train.epochs"
            } else {
                "train.minibatches"
            };
            return Err(FieldError::new(
                field,
                "IA2C takes exactly one gradient step per batch: use 1",
            ));
        }
        let batch = self.batch_env_steps();
        if minibatches == 0 || !batch.is_multiple_of(minibatches) {
            return Err(FieldError::new(
                "train.minibatches",
                format!(
                    "must be at least 1 and divide num_envs * rollout_len ({batch}), got {minibatches}"
                ),
            ));
        }
        in_range("train.lr", r.lr, 0.0, 1.0, false)?;
        let minibatch_steps = batch / minibatches;
        // From 2 threads on one is the critic's; the others split the minibatch's env steps.
        if r.update_threads == 0 || r.update_threads > 64 || r.update_threads - 1 > minibatch_steps
        {
            return Err(FieldError::new(
                "train.update_threads",
                format!(
                    "must be 1 to 64 and at most one more than a minibatch's env steps \
                     ({minibatch_steps}), got {}",
                    r.update_threads
                ),
            ));
        }
        if r.collect_ahead > r.max_policy_lag {
            return Err(FieldError::new(
                "train.collect_ahead",
                format!(
                    "must be at most train.max_policy_lag ({}), got {}: a rollout collected \
                     further ahead would be dropped as stale",
                    r.max_policy_lag, r.collect_ahead
                ),
            ));
        }
        let total = r.total_env_steps;
        if total < batch as u64 {
            return Err(FieldError::new(
                "train.total_env_steps",
                format!(
                    "must be at least one batch, num_envs * rollout_len = {batch}, got {total}"
                ),
            ));
        }
        if total > MAX_TOTAL_ENV_STEPS {
            return Err(FieldError::new(
                "train.total_env_steps",
                format!("must be at most {MAX_TOTAL_ENV_STEPS}, got {total}"),
            ));
        }
        if !(1..=MAX_EVAL_EPISODES).contains(&r.eval_episodes) {
            return Err(FieldError::new(
                "train.eval_episodes",
                format!(
                    "must be in 1..={MAX_EVAL_EPISODES}, got {}",
                    r.eval_episodes
                ),
            ));
        }
        Ok(())
    }

    /// What one batch of the run holds, computed with checked arithmetic: the one place that
    /// sizes a run, and the bound that keeps it within a machine's memory. `Err` when a product
    /// overflows or the batch would pass [`MAX_BATCH_BYTES`]. Needs a validated environment.
    pub fn sizes(&self) -> Result<RunSizes, FieldError> {
        let spec = self.env.spec();
        let too_big = |what: &str| {
            FieldError::new(
                "train.num_envs",
                format!(
                    "a batch of {} instances x {} steps x {} agents: {what}",
                    self.train.num_envs, self.train.rollout_len, spec.n_agents
                ),
            )
        };
        let batch_env_steps = self
            .train
            .num_envs
            .checked_mul(self.train.rollout_len)
            .ok_or_else(|| too_big("the step count overflows"))?;
        let agent_rows = batch_env_steps
            .checked_mul(spec.n_agents)
            .ok_or_else(|| too_big("the agent-step count overflows"))?;
        // Per agent-step: the observation and the one at the last event, the AET board (every
        // agent's message input), the centralised critic's state, and about 16 scalars.
        let boards = if self.trigger.mode == TriggerMode::Attention {
            spec.n_agents
        } else {
            0
        };
        let per_row = spec
            .obs_dim
            .checked_mul(2 + boards)
            .and_then(|v| v.checked_add(spec.state_dim))
            .and_then(|v| v.checked_add(16))
            .ok_or_else(|| too_big("the row width overflows"))?;
        let batch_bytes = (agent_rows as u64)
            .checked_mul(per_row as u64)
            .and_then(|v| v.checked_mul(4))
            .ok_or_else(|| too_big("the batch size overflows"))?;
        if batch_bytes > MAX_BATCH_BYTES {
            return Err(too_big(&format!(
                "{batch_bytes} bytes of float32 (about {per_row} values per agent-step) is over the {MAX_BATCH_BYTES} allowed"
            )));
        }
        Ok(RunSizes {
            batch_env_steps,
            agent_rows,
            batch_bytes,
        })
    }

    /// Environment steps per update: `num_envs * rollout_len`.
    pub fn batch_env_steps(&self) -> usize {
        self.train.num_envs * self.train.rollout_len
    }

    /// Number of updates: whole batches within `total_env_steps`.
    pub fn num_updates(&self) -> u64 {
        self.train.total_env_steps / self.batch_env_steps() as u64
    }

    /// The trigger penalty the learner applies after `env_steps` env steps: Psi, ramped linearly
    /// from 0 over the first `trigger.penalty_warmup` of `train.total_env_steps`.
    pub fn penalty_at(&self, env_steps: u64) -> f64 {
        let psi = self.trigger.penalty;
        let warmup = self.trigger.penalty_warmup * self.train.total_env_steps as f64;
        if warmup > 0.0 {
            psi * (env_steps as f64 / warmup).min(1.0)
        } else {
            psi
        }
    }

    /// The config with the keys its trigger mode never reads set to fixed values: the penalty,
    /// its warm-up, the trigger head's initial rate and its entropy bonus without a learned
    /// trigger, the threshold without the hand-made rule. Two configs that agree here train the
    /// same run.
    pub fn as_read(&self) -> ExperimentConfig {
        let mut config = self.clone();
        let mode = config.trigger.mode;
        if !mode.learns_trigger() {
            config.trigger.penalty = 0.0;
            config.trigger.penalty_warmup = 0.0;
            config.model.trigger_init_rate = 0.5;
            config.algo.trigger_ent_coef = 0.0;
        }
        if mode != TriggerMode::Threshold {
            config.trigger.threshold = 0.0;
        }
        config
    }

    /// The config as TOML text (what a run writes as `config.toml`).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("every config field has a TOML representation")
    }
}

/// A learned trigger's option `field`, in [0, 1) and above 0 only with a learned trigger, which
/// alone `what` (the error's reason).
fn learned_trigger_share(
    field: &str,
    value: f64,
    mode: TriggerMode,
    what: &str,
) -> Result<(), FieldError> {
    if !(0.0..1.0).contains(&value) {
        return Err(FieldError::new(
            field,
            format!("must be in [0, 1), got {value}"),
        ));
    }
    if value > 0.0 && !mode.learns_trigger() {
        return Err(FieldError::new(
            field,
            format!(
                "only a learned trigger {what}: needs trigger.mode = \"learned\" or \"attention\""
            ),
        ));
    }
    Ok(())
}

fn in_range(
    field: &str,
    value: f64,
    low: f64,
    high: f64,
    low_inclusive: bool,
) -> Result<(), FieldError> {
    let above = if low_inclusive {
        value >= low
    } else {
        value > low
    };
    if !value.is_finite() || !above || value > high {
        let open = if low_inclusive { '[' } else { '(' };
        return Err(FieldError::new(
            field,
            format!("must be in {open}{low}, {high}], got {value}"),
        ));
    }
    Ok(())
}

/// Applies one `KEY=VALUE` override with a dotted key to a TOML table.
fn apply_override(table: &mut toml::Table, pair: &str) -> Result<(), FieldError> {
    let (key, raw) = pair
        .split_once('=')
        .ok_or_else(|| FieldError::new(pair, "an override is KEY=VALUE, e.g. train.lr=1e-3"))?;
    let key = key.trim();
    let raw = raw.trim();
    let value = format!("v = {raw}")
        .parse::<toml::Table>()
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(raw.to_string()));
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(FieldError::new(
            key,
            "an override key is dotted, e.g. train.lr",
        ));
    }
    let (last, parents) = parts.split_last().expect("split yields at least one part");
    let mut node = table;
    for (depth, part) in parents.iter().enumerate() {
        let entry = node
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        node = entry.as_table_mut().ok_or_else(|| {
            FieldError::new(
                parts[..=depth].join("."),
                "is not a table, so it has no keys to set",
            )
        })?;
    }
    node.insert(last.to_string(), value);
    Ok(())
}

/// The 1-based line and column (in characters) of byte `offset` of `text`.
fn line_and_column(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    (line, before[line_start..].chars().count() + 1)
}

/// The 1-based line of `text` that sets `field` (`train.num_envs`: the key `num_envs` under the
/// `[train]` header), if a line does.
fn line_of_field(text: &str, field: &str) -> Option<usize> {
    let (table, key) = field.rsplit_once('.')?;
    let mut current = String::new();
    for (index, line) in text.lines().enumerate() {
        let line = line.trim();
        if let Some(header) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            current = header.trim().to_string();
        } else if current == table
            && line
                .strip_prefix(key)
                .is_some_and(|rest| rest.trim_start().starts_with('='))
        {
            return Some(index + 1);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_step_instances_round_the_share_and_leave_the_trigger_one() {
        assert_eq!(every_step_instances(0.0, 16), 0);
        assert_eq!(every_step_instances(0.25, 16), 4);
        // 0.3 x 16 = 4.8 rounds to 5; 0.9 x 4 = 3.6 to 4, capped at 3.
        assert_eq!(every_step_instances(0.3, 16), 5);
        assert_eq!(every_step_instances(0.9, 4), 3);
        assert_eq!(every_step_instances(0.5, 1), 0);
    }

    #[test]
    fn a_config_naming_only_the_environment_gets_its_defaults() {
        let config =
            ExperimentConfig::load("[env]\nname = \"simple_spread\"\n", &[]).expect("valid");
        assert_eq!(config.trigger.mode, TriggerMode::Learned);
        assert_eq!(config.trigger.penalty, 0.08);
        assert_eq!(config.train.lr, 2e-3);
        assert_eq!(config.train.eval_episodes, 2000);
        assert_eq!((config.train.epochs, config.train.minibatches), (4, 4));
        assert!(config.algo.value_norm && config.algo.clip_separately);
        let a2c = ExperimentConfig::load(
            "[env]\nname = \"single_integrator\"\n[algo]\nname = \"ia2c\"\n",
            &[],
        )
        .expect("valid");
        assert_eq!(
            (a2c.trigger.penalty, a2c.train.lr, a2c.train.epochs),
            (0.02, 1e-3, 1)
        );
        assert_eq!(config.batch_env_steps(), 2048);
        assert_eq!(config.num_updates(), 3_000_000 / 2048);
        // The written config is complete and loads back to itself.
        let again = ExperimentConfig::load(&config.to_toml(), &[]).expect("round trip");
        assert_eq!(again, config);
    }

    #[test]
    fn overrides_reach_nested_keys_and_keep_their_types() {
        let config = ExperimentConfig::load(
            "[env]\nname = \"matrix_game\"\n",
            &[
                "train.lr=1e-3".into(),
                "env.game=climbing".into(),
                "algo.name=mappo".into(),
            ],
        )
        .expect("valid");
        assert_eq!(config.train.lr, 1e-3);
        assert_eq!(config.algo.name, AlgoName::Mappo);
        assert!(
            matches!(&config.env, EnvConfig::MatrixGame(g) if g.game == crate::env::matrix_game::Game::Climbing)
        );
    }

    #[test]
    fn the_penalty_warms_up_linearly_then_holds() {
        let base = "[env]\nname = \"simple_spread\"\n[trigger]\npenalty = 0.04\n";
        let sets = ["train.total_env_steps=4000".into()];
        let flat =
            ExperimentConfig::load(&format!("{base}penalty_warmup = 0\n"), &sets).expect("valid");
        assert_eq!(flat.penalty_at(0), 0.04);
        // A learned trigger's default: over 0.3 x 4000 = 1200 env steps; no trigger, no ramp.
        let default = ExperimentConfig::load(base, &sets).expect("valid");
        assert_eq!(default.trigger.penalty_warmup, DEFAULT_PENALTY_WARMUP);
        assert!((default.penalty_at(600) - 0.02).abs() < 1e-15);
        assert_eq!(default.penalty_at(1200), 0.04);
        let always = ExperimentConfig::load(
            &base.replace("penalty", "mode = \"always\"\npenalty"),
            &sets,
        )
        .expect("valid");
        assert_eq!(always.trigger.penalty_warmup, 0.0);
        // Warm-up over 0.125 x 4000 = 500 env steps: 0.04 x 100 / 500 at 100 steps, full from 500.
        let text = format!("{base}penalty_warmup = 0.125\n");
        let warm = ExperimentConfig::load(&text, &sets).expect("valid");
        let at = |steps| warm.penalty_at(steps);
        assert_eq!((at(0), at(500), at(900)), (0.0, 0.04, 0.04));
        assert!((at(100) - 0.008).abs() < 1e-15, "{}", at(100));
        assert!((at(250) - 0.02).abs() < 1e-15, "{}", at(250));
    }

    #[test]
    fn hidden_others_is_written_and_read_back() {
        let base = "[env]\nname = \"simple_spread\"\n";
        let hidden =
            ExperimentConfig::load(&format!("{base}observe_others = false\n"), &[]).expect("valid");
        assert!(matches!(&hidden.env, EnvConfig::SimpleSpread(c) if !c.observe_others));
        let text = hidden.to_toml();
        assert!(text.contains("observe_others = false"), "{text}");
        assert_eq!(
            ExperimentConfig::load(&text, &[]).expect("round trip"),
            hidden
        );
        // Observed, the default, writes nothing: the configs written before the option read the same.
        let seen = ExperimentConfig::load(base, &[]).expect("valid");
        assert!(!seen.to_toml().contains("observe_others"));
    }

    #[test]
    fn a_communication_graph_is_only_for_aet_and_its_parameter_only_with_it() {
        let aet = "[env]\nname = \"simple_spread\"\n[trigger]\nmode = \"attention\"\n";
        let radius =
            ExperimentConfig::load(&format!("{aet}comm_graph = \"radius\"\n"), &[]).expect("valid");
        assert_eq!(radius.trigger.comm_radius, Some(DEFAULT_COMM_RADIUS));
        assert_eq!(radius.trigger.comm_k, None);
        // The resolved config names the graph and its parameter, and reads back the same.
        let again = ExperimentConfig::load(&radius.to_toml(), &[]).expect("valid");
        assert_eq!(again, radius);
        // The complete graph writes nothing, so the configs written before it read the same.
        assert!(!ExperimentConfig::default().to_toml().contains("comm"));
        for (text, field, why) in [
            (
                "[env]\nname = \"simple_spread\"\n[trigger]\ncomm_graph = \"chain\"\n".to_string(),
                "trigger.comm_graph",
                "only AET sends messages",
            ),
            (
                format!("{aet}comm_radius = 0.3\n"),
                "trigger.comm_radius",
                "only with trigger.comm_graph = \"radius\"",
            ),
            (
                format!("{aet}comm_graph = \"radius\"\ncomm_k = 1\n"),
                "trigger.comm_k",
                "only with trigger.comm_graph = \"nearest\"",
            ),
            (
                format!("{aet}comm_graph = \"radius\"\ncomm_radius = 0.0\n"),
                "trigger.comm_radius",
                "must be",
            ),
            (
                format!("{aet}comm_graph = \"nearest\"\ncomm_k = 3\n"),
                "trigger.comm_k",
                "must be in 1..3",
            ),
            (
                "[env]\nname = \"simple_reference\"\n[trigger]\nmode = \"attention\"\n\
                 comm_graph = \"radius\"\n"
                    .to_string(),
                "trigger.comm_graph",
                "simple_reference has none",
            ),
            (
                format!("{aet}comm_graph = \"radius\"\ncomm_radius = 0.5\n")
                    .replace("[trigger]", "observe_others = false\n[trigger]"),
                "trigger.comm_graph",
                "env.observe_others = false hides them",
            ),
            (
                format!("{aet}comm_graph = \"nearest\"\ncomm_k = 1\n")
                    .replace("[trigger]", "observe_others = false\n[trigger]"),
                "trigger.comm_graph",
                "env.observe_others = false hides them",
            ),
        ] {
            let err = ExperimentConfig::load(&text, &[]).expect_err(&text);
            assert_eq!(err.field, field, "{err}");
            assert!(err.message.contains(why), "{err}");
        }
        for graph in ["full", "chain", "none"] {
            let text = format!("{aet}comm_graph = \"{graph}\"\n")
                .replace("[trigger]", "observe_others = false\n[trigger]");
            ExperimentConfig::load(&text, &[]).expect("needs no positions");
        }
        // A chain needs no positions: any environment.
        ExperimentConfig::load(
            "[env]\nname = \"single_integrator\"\n[trigger]\nmode = \"attention\"\n\
             comm_graph = \"chain\"\n",
            &[],
        )
        .expect("valid");
    }

    #[test]
    fn errors_name_the_field() {
        let base = "[env]\nname = \"simple_spread\"\n";
        let cases = [
            (format!("{base}[train]\nlrr = 1.0\n"), "train.lrr"),
            (format!("{base}[train]\nlr = -1.0\n"), "train.lr"),
            (
                format!("{base}[trigger]\nmode = \"sometimes\"\n"),
                "trigger.mode",
            ),
            (
                format!("{base}[model]\nhidden = 64\nheads = 5\n"),
                "model.heads",
            ),
            // Leaving the id out of a message needs messages, and an id.
            (
                format!("{base}[model]\nmessage_id = false\n"),
                "model.message_id",
            ),
            (
                format!(
                    "{base}[model]\nmessage_id = false\nagent_id = false\n[trigger]\nmode = \"attention\"\n"
                ),
                "model.message_id",
            ),
            (
                format!("{base}[train]\nminibatches = 3\n"),
                "train.minibatches",
            ),
            (
                format!("{base}[algo]\nname = \"ia2c\"\n[train]\nepochs = 4\n"),
                "train.epochs",
            ),
            (
                format!("{base}[train]\nupdate_threads = 0\n"),
                "train.update_threads",
            ),
            // Two versions ahead with rollouts of at most one version's lag.
            (
                format!("{base}[train]\ncollect_ahead = 2\n"),
                "train.collect_ahead",
            ),
            (
                format!("{base}[train]\nmax_policy_lag = 0\ncollect_ahead = 1\n"),
                "train.collect_ahead",
            ),
            // A minibatch of 4 x 2 / 4 = 2 env steps cannot be split over 3 actor threads.
            (
                format!(
                    "{base}[train]\nnum_envs = 4\nrollout_len = 2\ntotal_env_steps = 8\nupdate_threads = 4\n"
                ),
                "train.update_threads",
            ),
            (
                format!("{base}[trigger]\npenalty_warmup = 1.5\n"),
                "trigger.penalty_warmup",
            ),
            // A floor on the firing probability: below 1, and only with a learned trigger.
            (
                format!("{base}[trigger]\nfire_floor = 1.0\n"),
                "trigger.fire_floor",
            ),
            (
                format!("{base}[trigger]\nmode = \"always\"\nfire_floor = 0.05\n"),
                "trigger.fire_floor",
            ),
            // A share of instances deciding at every step: below 1, and only with a learned trigger.
            (
                format!("{base}[trigger]\nevery_step_share = 1.0\n"),
                "trigger.every_step_share",
            ),
            (
                format!("{base}[trigger]\nmode = \"always\"\nevery_step_share = 0.25\n"),
                "trigger.every_step_share",
            ),
            ("[env]\nname = \"nope\"\n".to_string(), "env.name"),
            (format!("{base}local_ratio = 2.0\n"), "env.local_ratio"),
            (format!("{base}bogus = 1\n"), "env.bogus"),
            ("[env\n".to_string(), ""),
            // Sizes: each bound, and the products that would overflow or not fit in memory.
            (
                format!("{base}max_cycles = 1000000000000000000\n"),
                "env.max_cycles",
            ),
            (
                "[env]\nname = \"single_integrator\"\nn_agents = 1000000000\n".to_string(),
                "env.n_agents",
            ),
            (format!("{base}n_agents = 1000\n"), "env.n_agents"),
            (
                format!("{base}[train]\nrollout_len = 4611686018427387905\n"),
                "train.rollout_len",
            ),
            (
                format!("{base}[train]\nnum_envs = 4611686018427387905\n"),
                "train.num_envs",
            ),
            // 4096 x 65536 steps x 3 agents x (18 x 2 + 54 + 16) x 4 bytes is 341 GB.
            (
                format!("{base}[train]\nnum_envs = 4096\nrollout_len = 65536\n"),
                "train.num_envs",
            ),
            (
                format!("{base}[train]\ntotal_env_steps = 2000000000000\n"),
                "train.total_env_steps",
            ),
            (
                format!("{base}[train]\neval_episodes = 2000000\n"),
                "train.eval_episodes",
            ),
        ];
        for (text, field) in cases {
            let err = ExperimentConfig::load(&text, &[]).expect_err(&text);
            assert_eq!(err.field, field, "{text}: {err}");
        }
        let err = ExperimentConfig::load(base, &["train.lrr=1".into()]).expect_err("unknown");
        assert!(err.to_string().contains("lrr"), "{err}");
        let err = ExperimentConfig::load("", &[]).expect_err("no env");
        assert!(err.to_string().contains("env"), "{err}");
    }

    #[test]
    fn a_run_is_sized_in_one_place() {
        // simple_spread, 3 agents: obs 18, state 54; 16 x 128 steps.
        let text = "[env]\nname = \"simple_spread\"\n[train]\nnum_envs = 16\nrollout_len = 128\n";
        let sizes = ExperimentConfig::load(text, &[])
            .expect("valid")
            .sizes()
            .expect("sized");
        assert_eq!(sizes.batch_env_steps, 2048);
        assert_eq!(sizes.agent_rows, 6144);
        assert_eq!(sizes.batch_bytes, 6144 * (18 * 2 + 54 + 16) * 4);
        // AET keeps every agent's message input beside each row.
        let aet = ExperimentConfig::load(text, &["trigger.mode=attention".into()])
            .expect("valid")
            .sizes()
            .expect("sized");
        assert_eq!(aet.batch_bytes, 6144 * (18 * 5 + 54 + 16) * 4);
    }

    #[test]
    fn errors_say_where_in_the_text() {
        // A syntax error: line 3, column 6 is where the value should start.
        let err = ExperimentConfig::load("[env]\nname = \"matrix_game\"\nlr = \n", &[])
            .expect_err("malformed");
        assert!(
            err.message
                .starts_with("malformed TOML at line 3, column 6:"),
            "{err}"
        );
        // A field the text sets: its line; the same field from an override has none.
        let text = "[env]\nname = \"matrix_game\"\n\n[train]\nseed = 1\n  num_envs = 0\n";
        let err = ExperimentConfig::load(text, &[]).expect_err("invalid");
        assert_eq!(err.field, "train.num_envs");
        assert!(err.message.ends_with("(line 6)"), "{err}");
        let err = ExperimentConfig::load(
            "[env]\nname = \"matrix_game\"\n",
            &["train.num_envs=0".into()],
        )
        .expect_err("invalid");
        assert!(!err.message.contains("line"), "{err}");
    }
}
