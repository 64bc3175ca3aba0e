//! `simple_spread`: N agents cover N landmarks while avoiding each other (Farama
//! `mpe2` `simple_spread_v3`). The team is rewarded by the negative sum over landmarks of the
//! nearest agent's distance; each agent is penalised by 1 for every other agent it overlaps.
//! Actions are the 5 movements, or with `continuous_actions` 5 values in [0, 1] (no-op, left,
//! right, down, up) whose differences push the agent, as in the reference's continuous mode.

use serde::{Deserialize, Serialize};

use super::config::{check_agents, check_cycles, check_range};
use super::mpe::{MOVEMENT_DIM, Particles, continuous_space, squared_distance};
use super::{ActionSpace, Actions, Env, EnvSpec, EnvState};
use crate::error::FieldError;
use crate::rng::Rng;

/// Agent radius: two agents collide closer than 0.3.
pub const AGENT_SIZE: f64 = 0.15;
/// Discrete actions: no-op, left, right, down, up.
pub const N_ACTIONS: usize = 5;

/// Parameters of `simple_spread`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimpleSpreadConfig {
    /// Number of agents, and of landmarks (the reference's `N`).
    pub n_agents: usize,
    /// Weight of the agent's own collision term against the team's coverage term, in [0, 1].
    pub local_ratio: f64,
    /// Episode length in steps.
    pub max_cycles: usize,
    /// Actions are 5 values in [0, 1] instead of one of 5 movements (the reference's
    /// `continuous_actions`). Written into resolved configs only when set.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub continuous_actions: bool,
}

impl Default for SimpleSpreadConfig {
    fn default() -> Self {
        Self {
            n_agents: 3,
            local_ratio: 0.5,
            max_cycles: 25,
            continuous_actions: false,
        }
    }
}

impl SimpleSpreadConfig {
    pub fn validate(&self) -> Result<(), FieldError> {
        check_agents(self.n_agents)?;
        check_range("local_ratio", self.local_ratio, 0.0, 1.0)?;
        check_cycles(self.max_cycles)
    }

    pub fn build(&self) -> SimpleSpread {
        let n = self.n_agents;
        SimpleSpread {
            spec: EnvSpec {
                name: "simple_spread",
                n_agents: n,
                obs_dim: 6 * n,
                state_dim: 6 * n * n,
                actions: if self.continuous_actions {
                    continuous_space(MOVEMENT_DIM)
                } else {
                    ActionSpace::Discrete { n: N_ACTIONS }
                },
                max_steps: self.max_cycles,
            },
            local_ratio: self.local_ratio,
            world: Particles::new(n, n, AGENT_SIZE, true),
            overlaps: vec![0; n],
        }
    }
}

/// One `simple_spread` instance.
#[derive(Debug, Clone)]
pub struct SimpleSpread {
    spec: EnvSpec,
    local_ratio: f64,
    world: Particles,
    /// Scratch: how many other agents each agent overlaps.
    overlaps: Vec<u32>,
}

impl SimpleSpread {
    /// Places the instance in a given state at step 0 (slices of `n_agents` entries).
    pub fn set_state(
        &mut self,
        agent_pos: &[[f64; 2]],
        agent_vel: &[[f64; 2]],
        landmark_pos: &[[f64; 2]],
    ) {
        self.world.set(agent_pos, agent_vel, landmark_pos);
    }

    fn write_rewards(&mut self, rewards: &mut [f64]) {
        let world = &self.world;
        let mut team = 0.0;
        for &landmark in &world.landmark_pos {
            // sqrt is correctly rounded and monotonic, so the square root of the smallest squared
            // distance is bit for bit the reference's smallest distance, at one root per landmark.
            let nearest_sq = world
                .agent_pos
                .iter()
                .map(|&agent| squared_distance(agent, landmark))
                .fold(f64::INFINITY, f64::min);
            team -= nearest_sq.sqrt();
        }
        self.overlaps.fill(0);
        world.count_overlaps(&mut self.overlaps);
        for (reward, &overlaps) in rewards.iter_mut().zip(&self.overlaps) {
            // `0.0 - n` as the reference's `0 - 1.0 * ...`: never -0.0.
            let local = 0.0 - f64::from(overlaps);
            *reward = team * (1.0 - self.local_ratio) + local * self.local_ratio;
        }
    }
}

impl Env for SimpleSpread {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, rng: &mut Rng, obs: &mut [f32]) {
        self.world.randomize(rng);
        self.write_obs(obs);
    }

    fn step(&mut self, actions: Actions<'_>, _rng: &mut Rng, obs: &mut [f32], rewards: &mut [f64]) {
        self.world.step(actions, MOVEMENT_DIM);
        self.write_obs(obs);
        self.write_rewards(rewards);
    }

    /// Agent i sees `[vel_i, pos_i, landmarks - pos_i, other agents - pos_i, other agents' comm]`;
    /// agents are silent, so the comm part is zeros.
    fn write_obs(&self, obs: &mut [f32]) {
        let world = &self.world;
        let n = world.n_agents();
        for (i, out) in obs.chunks_exact_mut(self.spec.obs_dim).enumerate() {
            let [px, py] = world.agent_pos[i];
            let [vx, vy] = world.agent_vel[i];
            out[0] = vx as f32;
            out[1] = vy as f32;
            out[2] = px as f32;
            out[3] = py as f32;
            let mut k = 4;
            for &[lx, ly] in &world.landmark_pos {
                out[k] = (lx - px) as f32;
                out[k + 1] = (ly - py) as f32;
                k += 2;
            }
            for (j, &[ox, oy]) in world.agent_pos.iter().enumerate() {
                if j != i {
                    out[k] = (ox - px) as f32;
                    out[k + 1] = (oy - py) as f32;
                    k += 2;
                }
            }
            out[k..k + 2 * (n - 1)].fill(0.0);
        }
    }

    fn write_state(&self, joint_obs: &[f32], state: &mut [f32]) {
        state.copy_from_slice(joint_obs);
    }

    fn state(&self) -> EnvState {
        EnvState::Particles(self.world.state())
    }

    fn restore(&mut self, state: &EnvState) -> anyhow::Result<()> {
        match state {
            EnvState::Particles(world) => self.world.restore(world),
            other => Err(other.mismatch(self.spec.name)),
        }
    }
}
