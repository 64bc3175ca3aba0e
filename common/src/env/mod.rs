//! Cooperative multi-agent environments, stepped by the actors.
//!
//! An [`Env`] is one instance: N agents, a per-agent observation, a global state for centralised
//! critics, one action per agent (discrete, or a vector of reals where the environment has a
//! continuous mode: [`ActionSpace`]), a per-agent reward and truncation at a fixed episode
//! length (never termination). [`VecEnv`] steps many instances through flat, preallocated buffers,
//! resetting finished episodes automatically while keeping their final observation; the training
//! code sees it through the object-safe [`VecEnvironment`], built from an [`EnvConfig`] by
//! [`make_vec_env`].
//!
//! The environments (the README's table): [`single_integrator`], [`matrix_game`],
//! [`simple_spread`] and [`simple_reference`]; the last two share the particle physics of [`mpe`]
//! and reproduce Farama `mpe2` 1.1.1 bit for bit.

pub mod config;
pub mod matrix_game;
pub mod mpe;
pub mod simple_reference;
pub mod simple_spread;
pub mod single_integrator;
pub mod vec;

pub use config::EnvConfig;
pub use vec::{VecEnv, VecEnvironment, make_vec_env};

use crate::rng::Rng;
use serde::{Deserialize, Serialize};

/// What one agent's action is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ActionSpace {
    /// One of `n` actions, numbered from 0.
    Discrete { n: usize },
    /// `dim` real values, each clipped into `[low, high]` by the environment before it acts.
    Continuous { dim: usize, low: f32, high: f32 },
}

impl ActionSpace {
    /// Values per agent where the networks read or write an action: the logits (and the one-hot
    /// held action) of a discrete space, the means (and the held values) of a continuous one.
    pub fn width(self) -> usize {
        match self {
            ActionSpace::Discrete { n } => n,
            ActionSpace::Continuous { dim, .. } => dim,
        }
    }

    /// Values per agent of a continuous action, 0 for a discrete space: the width of the
    /// rollout's continuous action arrays.
    pub fn continuous_dim(self) -> usize {
        match self {
            ActionSpace::Discrete { .. } => 0,
            ActionSpace::Continuous { dim, .. } => dim,
        }
    }

    /// A policy's sampled continuous value clipped into the range the policy acts in, [-1, 1]
    /// (its Gaussian is centred there): what is applied, and what the networks read of a held one.
    pub fn clip_sample(raw: f32) -> f32 {
        raw.clamp(-1.0, 1.0)
    }

    /// The value an environment of this (continuous) space receives for a policy's sampled value
    /// `raw`: the sample clipped ([`Self::clip_sample`]) and mapped linearly onto `[low, high]`.
    pub fn to_env(self, raw: f32) -> f32 {
        match self {
            ActionSpace::Continuous { low, high, .. } => {
                low + (Self::clip_sample(raw) + 1.0) * 0.5 * (high - low)
            }
            ActionSpace::Discrete { .. } => raw,
        }
    }

    /// The number of discrete actions, 0 for a continuous space.
    pub fn discrete_n(self) -> usize {
        match self {
            ActionSpace::Discrete { n } => n,
            ActionSpace::Continuous { .. } => 0,
        }
    }
}

/// One joint action, what [`Env::step`] applies: its kind is the environment's [`ActionSpace`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Actions<'a> {
    /// One index per agent.
    Discrete(&'a [u32]),
    /// `dim` values per agent, agent-major.
    Continuous(&'a [f32]),
}

impl<'a> Actions<'a> {
    /// The indices of a discrete joint action. The worker and the replay build actions of the
    /// environment's own kind, so another kind here is a bug of the caller.
    pub fn discrete(self) -> &'a [u32] {
        match self {
            Actions::Discrete(actions) => actions,
            Actions::Continuous(_) => panic!("continuous actions for a discrete environment"),
        }
    }

    /// Values in the joint action: one per agent, or `dim` per agent.
    pub fn value_count(self) -> usize {
        match self {
            Actions::Discrete(a) => a.len(),
            Actions::Continuous(v) => v.len(),
        }
    }

    /// The part of agents `agents` (each `per_agent` values wide for continuous actions).
    pub fn agents(self, agents: std::ops::Range<usize>, per_agent: usize) -> Actions<'a> {
        match self {
            Actions::Discrete(a) => Actions::Discrete(&a[agents]),
            Actions::Continuous(v) => {
                Actions::Continuous(&v[agents.start * per_agent..agents.end * per_agent])
            }
        }
    }
}

/// The shapes of an environment, fixed for its lifetime.
#[derive(Debug, Clone, PartialEq)]
pub struct EnvSpec {
    /// The environment's name as configs spell it (`simple_spread`, ...).
    pub name: &'static str,
    pub n_agents: usize,
    /// Length of one agent's observation.
    pub obs_dim: usize,
    /// Length of the global state.
    pub state_dim: usize,
    /// Every agent's action space.
    pub actions: ActionSpace,
    /// Episode length: [`VecEnv`] truncates the step that reaches it.
    pub max_steps: usize,
}

/// What the physical state of an instance looks like, for replays and inspection.
#[derive(Debug, Clone, PartialEq)]
pub enum Snapshot {
    /// Particle environments: every agent's position and velocity.
    Particles {
        agent_pos: Vec<[f64; 2]>,
        agent_vel: Vec<[f64; 2]>,
    },
    /// Integrator chains: every agent's scalar state.
    Integrator { x: Vec<f64> },
    /// Stateless games.
    Stateless,
}

/// What carries over from one step of an instance to the next, in full: a checkpoint stores it
/// so that a resumed run continues the episodes in progress exactly. Scratch buffers and caches
/// derived from it are not part of it (they are rebuilt on restore).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum EnvState {
    Particles(mpe::ParticleState),
    /// `simple_reference`: the world, each agent's goal landmark and the symbol it said last, or
    /// with continuous actions the values it said last (`said_values`, one list per agent, empty
    /// where it said nothing; omitted with discrete actions).
    Reference {
        world: mpe::ParticleState,
        goals: Vec<usize>,
        symbols: Vec<Option<usize>>,
        #[serde(default, skip_serializing_if = "Vec::is_empty")]
        said_values: Vec<Vec<f32>>,
    },
    Integrator {
        x: Vec<f64>,
    },
    Stateless,
}

impl EnvState {
    /// The error for a state of another environment or size.
    pub(crate) fn mismatch(&self, env: &str) -> anyhow::Error {
        anyhow::anyhow!("the stored environment state does not fit a {env} instance")
    }
}

/// One environment instance.
///
/// Buffers are passed in by the caller and have exactly the spec's sizes: `obs` holds
/// `n_agents * obs_dim` values (agent-major), `rewards` `n_agents`, `actions` one per agent of the
/// spec's [`ActionSpace`].
pub trait Env: Send {
    fn spec(&self) -> &EnvSpec;

    /// Starts a new episode from a random initial state and writes every agent's observation.
    fn reset(&mut self, rng: &mut Rng, obs: &mut [f32]);

    /// Applies one joint action of the spec's kind (discrete actions in range; continuous values
    /// are clipped into the range here) and writes the observations and rewards of the resulting
    /// state. An environment does not count its steps: the episode length (`spec().max_steps`) is
    /// applied by [`VecEnv`], the one place that truncates.
    fn step(&mut self, actions: Actions<'_>, rng: &mut Rng, obs: &mut [f32], rewards: &mut [f64]);

    /// Writes every agent's observation of the current state.
    fn write_obs(&self, obs: &mut [f32]);

    /// The global state belonging to a joint observation. In every environment here the global
    /// state is a function of the joint observation, so a final observation kept after an
    /// automatic reset still yields its state.
    fn write_state(&self, joint_obs: &[f32], state: &mut [f32]);

    /// The physical state, for replays: what of [`Env::state`] a picture of the instance shows.
    fn snapshot(&self) -> Snapshot {
        match self.state() {
            EnvState::Particles(world) | EnvState::Reference { world, .. } => Snapshot::Particles {
                agent_pos: world.agent_pos,
                agent_vel: world.agent_vel,
            },
            EnvState::Integrator { x } => Snapshot::Integrator { x },
            EnvState::Stateless => Snapshot::Stateless,
        }
    }

    /// The state between steps, for checkpoints.
    fn state(&self) -> EnvState;

    /// Continues from a state that [`Env::state`] of an instance of the same config returned.
    fn restore(&mut self, state: &EnvState) -> anyhow::Result<()>;
}
