//! `simple_reference`: two agents, three coloured landmarks (Farama `mpe2`
//! `simple_reference_v3`). Each agent sees the colour of the landmark the *other* agent must
//! reach, and can only tell it by speaking: an action `a = 5 * k + m` moves by `m` and says symbol
//! `k` of 10, which the other agent observes after the step. With `continuous_actions` an action
//! is 15 values in [0, 1]: 5 of movement (as in `simple_spread`) and 10 said as they are, which
//! the other agent observes in place of the one-hot symbol (the reference's continuous mode).

use serde::{Deserialize, Serialize};

use super::config::{check_cycles, check_range};
use super::mpe::{MOVEMENT_DIM, Particles, clip_value, continuous_space, distance};
use super::vec::{Instances, Lanes};
use super::{ActionSpace, Actions, EnvSpec, EnvState};
use crate::error::FieldError;
use crate::rng::Rng;

/// Number of agents; the environment is defined for two.
pub const N_AGENTS: usize = 2;
/// Number of landmarks.
pub const N_LANDMARKS: usize = 3;
/// Size of the spoken vocabulary (`dim_c`).
pub const VOCABULARY: usize = 10;
/// Discrete actions: 5 movements x 10 symbols.
pub const N_ACTIONS: usize = 5 * VOCABULARY;
/// Continuous actions: 5 values of movement, then 10 said.
pub const CONTINUOUS_DIM: usize = MOVEMENT_DIM + VOCABULARY;
/// Observation: own velocity (2), landmarks relative (6), goal colour (3), the other's symbol (10).
pub const OBS_DIM: usize = 2 + 2 * N_LANDMARKS + 3 + VOCABULARY;
/// The landmarks' colours, which agents see for their goal landmark.
pub const LANDMARK_COLORS: [[f64; 3]; N_LANDMARKS] =
    [[0.75, 0.25, 0.25], [0.25, 0.75, 0.25], [0.25, 0.25, 0.75]];
/// Agent size (the reference's default; agents do not collide here).
const AGENT_SIZE: f64 = 0.05;

/// Parameters of `simple_reference`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimpleReferenceConfig {
    /// Weight of the agent's own term against the team's mean, in [0, 1].
    pub local_ratio: f64,
    /// Episode length in steps.
    pub max_cycles: usize,
    /// Actions are 15 values in [0, 1] instead of one of 50 (the reference's
    /// `continuous_actions`). Written into resolved configs only when set.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub continuous_actions: bool,
}

impl Default for SimpleReferenceConfig {
    fn default() -> Self {
        Self {
            local_ratio: 0.5,
            max_cycles: 25,
            continuous_actions: false,
        }
    }
}

impl SimpleReferenceConfig {
    pub fn validate(&self) -> Result<(), FieldError> {
        check_range("local_ratio", self.local_ratio, 0.0, 1.0)?;
        check_cycles(self.max_cycles)
    }

    /// One instance.
    pub fn build(&self) -> SimpleReference {
        self.build_lanes(1)
    }

    /// `lanes` instances stepped together (what [`super::make_vec_env`] builds).
    pub fn build_lanes(&self, lanes: usize) -> SimpleReference {
        SimpleReference {
            spec: EnvSpec {
                name: "simple_reference",
                n_agents: N_AGENTS,
                obs_dim: OBS_DIM,
                state_dim: N_AGENTS * OBS_DIM,
                actions: if self.continuous_actions {
                    continuous_space(CONTINUOUS_DIM)
                } else {
                    ActionSpace::Discrete { n: N_ACTIONS }
                },
                max_steps: self.max_cycles,
            },
            local_ratio: self.local_ratio,
            world: Particles::new(lanes, N_AGENTS, N_LANDMARKS, AGENT_SIZE, false),
            goals: vec![[0; N_AGENTS]; lanes],
            said: vec![[Said::Nothing; N_AGENTS]; lanes],
        }
    }
}

/// `simple_reference` instances: one (an [`Env`]) or several stepped together (as
/// [`Instances`], each instance a lane of the vectorised worlds).
#[derive(Debug, Clone)]
pub struct SimpleReference {
    spec: EnvSpec,
    local_ratio: f64,
    world: Particles,
    /// Per lane, `goals[lane][i]`: the landmark agent i sees, which the other agent must reach.
    goals: Vec<[usize; N_AGENTS]>,
    /// Per lane, what each agent said at the last step (nothing at reset).
    said: Vec<[Said; N_AGENTS]>,
}

/// What an agent said at a step: what the other agent observes after it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Said {
    Nothing,
    /// One of the vocabulary's symbols (discrete actions).
    Symbol(usize),
    /// Ten values, clipped into [0, 1] (continuous actions).
    Values([f32; VOCABULARY]),
}

impl SimpleReference {
    /// Places instance `lane` in a given state at step 0, with silent agents.
    pub fn set_state(
        &mut self,
        lane: usize,
        agent_pos: &[[f64; 2]],
        agent_vel: &[[f64; 2]],
        landmark_pos: &[[f64; 2]],
        goals: [usize; N_AGENTS],
    ) {
        self.world.set(lane, agent_pos, agent_vel, landmark_pos);
        self.goals[lane] = goals;
        self.said[lane] = [Said::Nothing; N_AGENTS];
    }

    /// Steps every lane; `obs` and `rewards` hold every lane's rows.
    fn step_lanes(&mut self, actions: Actions<'_>, obs: &mut [f32], rewards: &mut [f64]) {
        // Inlined into the vector unit's function whole, so that its loops are compiled for it.
        crate::simd::widest(
            #[inline(always)]
            || self.world.step(actions, CONTINUOUS_DIM),
        );
        let per_agent = self.spec.actions.continuous_dim().max(1);
        let rows = obs
            .chunks_exact_mut(N_AGENTS * OBS_DIM)
            .zip(rewards.chunks_exact_mut(N_AGENTS))
            .enumerate();
        for (lane, (obs, rewards)) in rows {
            self.hear(
                lane,
                actions.agents(lane * N_AGENTS..(lane + 1) * N_AGENTS, per_agent),
            );
            self.write_lane_obs(lane, obs);
            self.write_rewards(lane, rewards);
        }
    }

    /// What the agents of instance `lane` said with their actions.
    fn hear(&mut self, lane: usize, actions: Actions<'_>) {
        let said = &mut self.said[lane];
        match actions {
            Actions::Discrete(actions) => {
                for (said, &action) in said.iter_mut().zip(actions) {
                    *said = Said::Symbol(action as usize / 5);
                }
            }
            Actions::Continuous(values) => {
                for (said, action) in said.iter_mut().zip(values.chunks_exact(CONTINUOUS_DIM)) {
                    // The reference adds 0.0 (its communication noise), which turns a -0.0 into 0.0.
                    *said = Said::Values(std::array::from_fn(|k| {
                        clip_value(action[MOVEMENT_DIM + k]) + 0.0
                    }));
                }
            }
        }
    }

    fn write_rewards(&self, lane: usize, rewards: &mut [f64]) {
        let world = &self.world;
        let goals = self.goals[lane];
        // local_i: the other agent's distance to the landmark agent i sees, negated.
        let local: [f64; N_AGENTS] = std::array::from_fn(|i| {
            -distance(
                world.agent_pos(lane, 1 - i),
                world.landmark_pos(lane, goals[i]),
            )
        });
        // The reference sums from an integer 0, which turns a -0.0 into 0.0.
        let team = (0.0 + local[0] + local[1]) / N_AGENTS as f64;
        for (reward, local) in rewards.iter_mut().zip(local) {
            *reward = team * (1.0 - self.local_ratio) + local * self.local_ratio;
        }
    }
}

impl Instances for SimpleReference {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn count(&self) -> usize {
        self.world.lanes()
    }

    /// The reference's draw order: both goals first, then positions.
    fn reset(&mut self, lane: usize, rng: &mut Rng, obs: &mut [f32]) {
        for goal in &mut self.goals[lane] {
            *goal = rng.below(N_LANDMARKS as u32) as usize;
        }
        self.world.randomize(lane, rng);
        self.said[lane] = [Said::Nothing; N_AGENTS];
        self.write_lane_obs(lane, obs);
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
        let continuous = self.spec.actions.continuous_dim() > 0;
        EnvState::Reference {
            world: self.world.state(lane),
            goals: self.goals[lane].to_vec(),
            symbols: self.said[lane]
                .iter()
                .map(|said| match said {
                    Said::Symbol(symbol) => Some(*symbol),
                    Said::Nothing | Said::Values(_) => None,
                })
                .collect(),
            said_values: if continuous {
                self.said[lane]
                    .iter()
                    .map(|said| match said {
                        Said::Values(values) => values.to_vec(),
                        Said::Nothing | Said::Symbol(_) => Vec::new(),
                    })
                    .collect()
            } else {
                Vec::new()
            },
        }
    }

    fn restore(&mut self, lane: usize, state: &EnvState) -> anyhow::Result<()> {
        let EnvState::Reference {
            world,
            goals,
            symbols,
            said_values,
        } = state
        else {
            return Err(state.mismatch(self.spec.name));
        };
        let continuous = self.spec.actions.continuous_dim() > 0;
        let values_fit = if continuous {
            said_values.len() == N_AGENTS
                && said_values
                    .iter()
                    .all(|v| v.is_empty() || v.len() == VOCABULARY)
                && symbols.iter().all(Option::is_none)
        } else {
            said_values.is_empty()
        };
        anyhow::ensure!(
            goals.len() == N_AGENTS
                && symbols.len() == N_AGENTS
                && goals.iter().all(|&g| g < N_LANDMARKS)
                && symbols.iter().flatten().all(|&s| s < VOCABULARY)
                && values_fit,
            "the stored goals and symbols do not fit {N_AGENTS} agents, {N_LANDMARKS} landmarks and \
             {VOCABULARY} symbols (or the other kind of actions)"
        );
        self.world.restore(lane, world)?;
        self.goals[lane].copy_from_slice(goals);
        for (i, said) in self.said[lane].iter_mut().enumerate() {
            *said = match (symbols[i], said_values.get(i)) {
                (Some(symbol), _) => Said::Symbol(symbol),
                (None, Some(values)) if !values.is_empty() => {
                    Said::Values(std::array::from_fn(|k| values[k]))
                }
                _ => Said::Nothing,
            };
        }
        Ok(())
    }
}

impl Lanes for SimpleReference {
    fn write_lane_obs(&self, lane: usize, obs: &mut [f32]) {
        let world = &self.world;
        for (i, out) in obs.chunks_exact_mut(OBS_DIM).enumerate() {
            let [px, py] = world.agent_pos(lane, i);
            let [vx, vy] = world.agent_vel(lane, i);
            out[0] = vx as f32;
            out[1] = vy as f32;
            for l in 0..N_LANDMARKS {
                let [lx, ly] = world.landmark_pos(lane, l);
                out[2 + 2 * l] = (lx - px) as f32;
                out[3 + 2 * l] = (ly - py) as f32;
            }
            for (k, &c) in LANDMARK_COLORS[self.goals[lane][i]].iter().enumerate() {
                out[8 + k] = c as f32;
            }
            let heard = &mut out[11..];
            match self.said[lane][1 - i] {
                Said::Nothing => heard.fill(0.0),
                Said::Symbol(symbol) => {
                    heard.fill(0.0);
                    heard[symbol] = 1.0;
                }
                Said::Values(values) => heard.copy_from_slice(&values),
            }
        }
    }
}
