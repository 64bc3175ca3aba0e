//! Cooperative multi-agent environments with discrete actions, stepped by the actors.
//!
//! An [`Env`] is one instance: N agents, a per-agent observation, a global state for centralised
//! critics, one discrete action per agent, a per-agent reward and truncation at a fixed episode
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

/// The shapes of an environment, fixed for its lifetime.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EnvSpec {
    /// The environment's name as configs spell it (`simple_spread`, ...).
    pub name: &'static str,
    pub n_agents: usize,
    /// Length of one agent's observation.
    pub obs_dim: usize,
    /// Length of the global state.
    pub state_dim: usize,
    /// Number of discrete actions of every agent.
    pub n_actions: usize,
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
    /// `simple_reference`: the world, each agent's goal landmark and the symbol it said last.
    Reference {
        world: mpe::ParticleState,
        goals: Vec<usize>,
        symbols: Vec<Option<usize>>,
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
/// `n_agents * obs_dim` values (agent-major), `rewards` `n_agents`, `actions` `n_agents`.
pub trait Env: Send {
    fn spec(&self) -> &EnvSpec;

    /// Starts a new episode from a random initial state and writes every agent's observation.
    fn reset(&mut self, rng: &mut Rng, obs: &mut [f32]);

    /// Applies one joint action (every action in `0..n_actions`) and writes the observations and
    /// rewards of the resulting state. An environment does not count its steps: the episode
    /// length (`spec().max_steps`) is applied by [`VecEnv`], the one place that truncates.
    fn step(&mut self, actions: &[u32], rng: &mut Rng, obs: &mut [f32], rewards: &mut [f64]);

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
