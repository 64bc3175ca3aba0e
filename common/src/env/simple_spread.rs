//! `simple_spread`: N agents cover N landmarks while avoiding each other (Farama
//! `mpe2` `simple_spread_v3`). The team is rewarded by the negative sum over landmarks of the
//! nearest agent's distance; each agent is penalised by 1 for every other agent it overlaps.
//! Actions are the 5 movements, or with `continuous_actions` 5 values in [0, 1] (no-op, left,
//! right, down, up) whose differences push the agent, as in the reference's continuous mode.
//! With `observe_others = false` (not in the reference) an agent's observation holds zeros where
//! the other agents' positions would be: what it knows of them comes only from their messages.

use std::ops::Range;

use serde::{Deserialize, Serialize};

use super::config::{check_agents, check_cycles, check_range};
use super::mpe::{MOVEMENT_DIM, Particles, continuous_space, squared_distance};
use super::vec::{Instances, Lanes};
use super::{ActionSpace, Actions, EnvSpec, EnvState};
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
    /// Each agent observes the other agents' positions relative to its own, as in the reference;
    /// when false those entries are zeros (the observation keeps its size and layout). Written
    /// into resolved configs only when false.
    #[serde(skip_serializing_if = "is_true")]
    pub observe_others: bool,
}

fn is_true(value: &bool) -> bool {
    *value
}

impl Default for SimpleSpreadConfig {
    fn default() -> Self {
        Self {
            n_agents: 3,
            local_ratio: 0.5,
            max_cycles: 25,
            continuous_actions: false,
            observe_others: true,
        }
    }
}

impl SimpleSpreadConfig {
    pub fn validate(&self) -> Result<(), FieldError> {
        check_agents(self.n_agents)?;
        check_range("local_ratio", self.local_ratio, 0.0, 1.0)?;
        check_cycles(self.max_cycles)
    }

    /// One instance.
    pub fn build(&self) -> SimpleSpread {
        self.build_lanes(1)
    }

    /// `lanes` instances stepped together (what [`super::make_vec_env`] builds).
    pub fn build_lanes(&self, lanes: usize) -> SimpleSpread {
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
            observe_others: self.observe_others,
            world: Particles::new(lanes, n, n, AGENT_SIZE, true),
            overlaps: vec![0; n * lanes],
            nearest_sq: vec![0.0; lanes],
            team: vec![0.0; lanes],
        }
    }
}

/// `simple_spread` instances: one (an [`Env`]) or several stepped together (as [`Instances`],
/// each instance a lane of the vectorised worlds).
#[derive(Debug, Clone)]
pub struct SimpleSpread {
    spec: EnvSpec,
    local_ratio: f64,
    /// Whether the observation holds the other agents' positions (zeros when not).
    observe_others: bool,
    world: Particles,
    /// Scratch: how many other agents each agent overlaps, `[agent * lanes + lane]`.
    overlaps: Vec<u32>,
    /// Scratch per lane: the smallest squared agent distance to the current landmark.
    nearest_sq: Vec<f64>,
    /// Scratch per lane: the team's coverage term.
    team: Vec<f64>,
}

impl SimpleSpread {
    /// Places instance `lane` in a given state at step 0 (slices of `n_agents` entries).
    pub fn set_state(
        &mut self,
        lane: usize,
        agent_pos: &[[f64; 2]],
        agent_vel: &[[f64; 2]],
        landmark_pos: &[[f64; 2]],
    ) {
        self.world.set(lane, agent_pos, agent_vel, landmark_pos);
    }

    /// Steps every lane; `obs` and `rewards` hold every lane's rows.
    fn step_lanes(&mut self, actions: Actions<'_>, obs: &mut [f32], rewards: &mut [f64]) {
        // Inlined into the vector unit's function whole, so that its loops are compiled for it.
        crate::simd::widest(
            #[inline(always)]
            || {
                self.world.step(actions, MOVEMENT_DIM);
                self.write_rewards(rewards);
                self.write_obs_lanes(0..self.world.lanes(), obs);
            },
        );
    }

    #[inline(always)]
    fn write_rewards(&mut self, rewards: &mut [f64]) {
        let world = &self.world;
        let (n, lanes) = (world.n_agents(), world.lanes());
        self.team.fill(0.0);
        for l in 0..world.n_landmarks() {
            // sqrt is correctly rounded and monotonic, so the square root of the smallest squared
            // distance is bit for bit the reference's smallest distance, at one root per landmark.
            let (lx, ly) = world.landmark_lanes(l);
            self.nearest_sq.fill(f64::INFINITY);
            for i in 0..n {
                let (x, y) = world.agent_lanes(i);
                let lanes = self.nearest_sq.iter_mut().zip(x.iter().zip(y));
                for ((nearest, (&x, &y)), (&lx, &ly)) in lanes.zip(lx.iter().zip(ly)) {
                    *nearest = nearest.min(squared_distance([x, y], [lx, ly]));
                }
            }
            for (team, nearest) in self.team.iter_mut().zip(&self.nearest_sq) {
                *team -= nearest.sqrt();
            }
        }
        self.overlaps.fill(0);
        world.count_overlaps(&mut self.overlaps);
        for (lane, rewards) in rewards.chunks_exact_mut(n).enumerate() {
            for (i, reward) in rewards.iter_mut().enumerate() {
                // `0.0 - n` as the reference's `0 - 1.0 * ...`: never -0.0.
                let local = 0.0 - f64::from(self.overlaps[i * lanes + lane]);
                *reward = self.team[lane] * (1.0 - self.local_ratio) + local * self.local_ratio;
            }
        }
    }

    /// Writes the observations of the instances `lanes`, one row of `obs` per lane in the range,
    /// a column at a time across the lanes. Agent i sees `[vel_i, pos_i, landmarks - pos_i, other
    /// agents - pos_i, other agents' comm]`; agents are silent, so the comm part is zeros, and so
    /// is the other agents' part without `observe_others`.
    #[inline(always)]
    fn write_obs_lanes<'a>(&'a self, lanes: Range<usize>, obs: &mut [f32]) {
        let world = &self.world;
        let (n, dim) = (world.n_agents(), self.spec.obs_dim);
        let stride = n * dim;
        let pick = |(x, y): (&'a [f64], &'a [f64])| (&x[lanes.clone()], &y[lanes.clone()]);
        for i in 0..n {
            let at = i * dim;
            let (px, py) = pick(world.agent_lanes(i));
            let (vx, vy) = pick(world.velocity_lanes(i));
            column(obs, stride, at, vx, None);
            column(obs, stride, at + 1, vy, None);
            column(obs, stride, at + 2, px, None);
            column(obs, stride, at + 3, py, None);
            let mut k = at + 4;
            for l in 0..world.n_landmarks() {
                let (lx, ly) = pick(world.landmark_lanes(l));
                column(obs, stride, k, lx, Some(px));
                column(obs, stride, k + 1, ly, Some(py));
                k += 2;
            }
            if self.observe_others {
                for j in (0..n).filter(|&j| j != i) {
                    let (ox, oy) = pick(world.agent_lanes(j));
                    column(obs, stride, k, ox, Some(px));
                    column(obs, stride, k + 1, oy, Some(py));
                    k += 2;
                }
            }
            for k in k..at + dim {
                obs.chunks_exact_mut(stride).for_each(|row| row[k] = 0.0);
            }
        }
    }
}

impl Instances for SimpleSpread {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn count(&self) -> usize {
        self.world.lanes()
    }

    fn reset(&mut self, lane: usize, rng: &mut Rng, obs: &mut [f32]) {
        self.world.randomize(lane, rng);
        self.write_obs_lanes(lane..lane + 1, obs);
    }

    fn step(
        &mut self,
        actions: Actions<'_>,
        _rngs: &mut [Rng],
        obs: &mut [f32],
        rewards: &mut [f64],
    ) {
        self.step_lanes(actions, obs, rewards);
    }

    fn write_state(&self, _lane: usize, joint_obs: &[f32], state: &mut [f32]) {
        state.copy_from_slice(joint_obs);
    }

    fn state(&self, lane: usize) -> EnvState {
        EnvState::Particles(self.world.state(lane))
    }

    fn restore(&mut self, lane: usize, state: &EnvState) -> anyhow::Result<()> {
        match state {
            EnvState::Particles(world) => self.world.restore(lane, world),
            other => Err(other.mismatch(self.spec.name)),
        }
    }
}

/// Writes column `at` of each row of `obs` (rows `stride` long, one per lane): `values`, or their
/// offsets from `origin`, in float32.
#[inline(always)]
fn column(obs: &mut [f32], stride: usize, at: usize, values: &[f64], origin: Option<&[f64]>) {
    let rows = obs.chunks_exact_mut(stride).zip(values);
    match origin {
        None => rows.for_each(|(row, &v)| row[at] = v as f32),
        Some(origin) => rows
            .zip(origin)
            .for_each(|((row, &v), &o)| row[at] = (v - o) as f32),
    }
}

impl Lanes for SimpleSpread {
    fn write_lane_obs(&self, lane: usize, obs: &mut [f32]) {
        self.write_obs_lanes(lane..lane + 1, obs);
    }
}
