//! The particle physics shared by `simple_spread` and `simple_reference`, exact to Farama `mpe2`
//! 1.1.1: float64 state, forces from pre-step positions, softplus contact
//! forces evaluated as numpy's `logaddexp` does, and explicit Euler integration in the reference's
//! operation order, so that the same state and actions give the same bits.
//!
//! Landmarks never move and never collide in either environment, so only agent-agent pairs are
//! considered; the distances of those pairs are computed once per step and serve both the next
//! step's contact forces and the collision term of the reward.

use super::{ActionSpace, Actions};
use crate::rng::Rng;
use serde::{Deserialize, Serialize};

/// Integration time step.
pub const DT: f64 = 0.1;
/// Velocity kept per step: `1 - damping` with `damping = 0.25`.
pub const VELOCITY_RETAINED: f64 = 1.0 - 0.25;
/// Stiffness of the contact force.
pub const CONTACT_FORCE: f64 = 100.0;
/// Softness of the contact force.
pub const CONTACT_MARGIN: f64 = 1e-3;
/// Action force magnitude (`accel` is None, so the default sensitivity).
pub const SENSITIVITY: f64 = 5.0;

/// Below this, `exp(y)` is exactly 0 in float64, so the contact force is ±0 and adding it leaves
/// the force sums unchanged bit for bit (they never hold -0.0): the pair can be skipped.
const EXP_UNDERFLOW: f64 = -750.0;

/// numpy's `logaddexp(0.0, y)` in npymath's operation order, with the C library's `exp` and
/// `log1p` (what Rust's `f64::exp` and `f64::ln_1p` call).
#[inline]
pub fn logaddexp0(y: f64) -> f64 {
    if y == 0.0 {
        return std::f64::consts::LN_2;
    }
    let tmp = 0.0 - y;
    if tmp > 0.0 {
        0.0 + y.exp().ln_1p()
    } else if tmp <= 0.0 {
        y + tmp.exp().ln_1p()
    } else {
        tmp
    }
}

/// Euclidean distance as the reference computes it: `sqrt(sum(square(a - b)))`.
#[inline]
pub fn distance(a: [f64; 2], b: [f64; 2]) -> f64 {
    squared_distance(a, b).sqrt()
}

/// `sum(square(a - b))` in the reference's order.
#[inline]
pub fn squared_distance(a: [f64; 2], b: [f64; 2]) -> f64 {
    let dx = a[0] - b[0];
    let dy = a[1] - b[1];
    dx * dx + dy * dy
}

/// The force of a discrete movement index: 0 no-op, 1 left, 2 right, 3 down, 4 up, times the
/// sensitivity.
#[inline]
pub fn movement_force(movement: u32) -> [f64; 2] {
    match movement {
        1 => [-SENSITIVITY, 0.0],
        2 => [SENSITIVITY, 0.0],
        3 => [0.0, -SENSITIVITY],
        4 => [0.0, SENSITIVITY],
        _ => [0.0, 0.0],
    }
}

/// The range of every value of a continuous particle action: the reference's `Box(0, 1)`, whose
/// out-of-range values its wrapper clips.
pub const CONTINUOUS_RANGE: (f32, f32) = (0.0, 1.0);

/// Values of a continuous movement: no-op, left, right, down, up, as the discrete movements.
pub const MOVEMENT_DIM: usize = 5;

/// The continuous action space of `dim` values per agent, the movement first.
pub fn continuous_space(dim: usize) -> ActionSpace {
    let (low, high) = CONTINUOUS_RANGE;
    ActionSpace::Continuous { dim, low, high }
}

/// Clips a continuous action value into [`CONTINUOUS_RANGE`] (a NaN stays NaN, as in numpy).
#[inline]
pub fn clip_value(value: f32) -> f32 {
    value.clamp(CONTINUOUS_RANGE.0, CONTINUOUS_RANGE.1)
}

/// The force of a continuous movement `m` (5 values, clipped into range): `(m2 - m1, m4 - m3)`
/// taken in float32 as the reference does, then widened and times the sensitivity (the
/// reference adds it to a float64 zero first, which turns -0.0 into 0.0).
#[inline]
pub fn continuous_force(movement: &[f32]) -> [f64; 2] {
    let m: [f32; MOVEMENT_DIM] = std::array::from_fn(|k| clip_value(movement[k]));
    [
        (0.0 + f64::from(m[2] - m[1])) * SENSITIVITY,
        (0.0 + f64::from(m[4] - m[3])) * SENSITIVITY,
    ]
}

/// A particle world's state between steps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParticleState {
    pub agent_pos: Vec<[f64; 2]>,
    pub agent_vel: Vec<[f64; 2]>,
    pub landmark_pos: Vec<[f64; 2]>,
}

/// Agents and landmarks of one particle world.
#[derive(Debug, Clone)]
pub struct Particles {
    pub agent_pos: Vec<[f64; 2]>,
    pub agent_vel: Vec<[f64; 2]>,
    pub landmark_pos: Vec<[f64; 2]>,
    /// Collision radius of every agent.
    agent_size: f64,
    /// Whether agents exert contact forces on each other.
    collide: bool,
    /// Scratch: the force on every agent during a step.
    force: Vec<[f64; 2]>,
    /// Distance of every agent pair `a < b` at the current positions, in pair order.
    pair_dist: Vec<f64>,
}

impl Particles {
    pub fn new(n_agents: usize, n_landmarks: usize, agent_size: f64, collide: bool) -> Self {
        Self {
            agent_pos: vec![[0.0; 2]; n_agents],
            agent_vel: vec![[0.0; 2]; n_agents],
            landmark_pos: vec![[0.0; 2]; n_landmarks],
            agent_size,
            collide,
            force: vec![[0.0; 2]; n_agents],
            pair_dist: vec![0.0; n_agents * n_agents.saturating_sub(1) / 2],
        }
    }

    pub fn n_agents(&self) -> usize {
        self.agent_pos.len()
    }

    /// The reference's initial state: every agent, then every landmark, at `uniform(-1, 1)`
    /// (x drawn before y), all at rest.
    pub fn randomize(&mut self, rng: &mut Rng) {
        for pos in self
            .agent_pos
            .iter_mut()
            .chain(self.landmark_pos.iter_mut())
        {
            *pos = [rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0)];
        }
        self.agent_vel.fill([0.0; 2]);
        self.refresh_pair_distances();
    }

    /// Places the world in a given state (slices of the world's sizes).
    pub fn set(
        &mut self,
        agent_pos: &[[f64; 2]],
        agent_vel: &[[f64; 2]],
        landmark_pos: &[[f64; 2]],
    ) {
        self.agent_pos.copy_from_slice(agent_pos);
        self.agent_vel.copy_from_slice(agent_vel);
        self.landmark_pos.copy_from_slice(landmark_pos);
        self.refresh_pair_distances();
    }

    pub fn state(&self) -> ParticleState {
        ParticleState {
            agent_pos: self.agent_pos.clone(),
            agent_vel: self.agent_vel.clone(),
            landmark_pos: self.landmark_pos.clone(),
        }
    }

    /// Places the world in `state`, which must have the world's sizes.
    pub fn restore(&mut self, state: &ParticleState) -> anyhow::Result<()> {
        anyhow::ensure!(
            state.agent_pos.len() == self.agent_pos.len()
                && state.agent_vel.len() == self.agent_vel.len()
                && state.landmark_pos.len() == self.landmark_pos.len(),
            "the stored world has {} agents and {} landmarks, this one {} and {}",
            state.agent_pos.len(),
            state.landmark_pos.len(),
            self.agent_pos.len(),
            self.landmark_pos.len()
        );
        self.set(&state.agent_pos, &state.agent_vel, &state.landmark_pos);
        Ok(())
    }

    fn refresh_pair_distances(&mut self) {
        let n = self.n_agents();
        let mut pair = 0;
        for a in 0..n {
            for b in a + 1..n {
                self.pair_dist[pair] = distance(self.agent_pos[a], self.agent_pos[b]);
                pair += 1;
            }
        }
    }

    /// Distance between agents `a != b` at the current positions.
    #[inline]
    pub fn pair_distance(&self, a: usize, b: usize) -> f64 {
        let (a, b) = if a < b { (a, b) } else { (b, a) };
        let n = self.n_agents();
        self.pair_dist[a * (2 * n - a - 1) / 2 + (b - a - 1)]
    }

    /// Adds to `overlaps[i]` the number of other agents agent i overlaps (strictly closer than
    /// the sum of their sizes), visiting every pair once.
    pub fn count_overlaps(&self, overlaps: &mut [u32]) {
        let dist_min = self.agent_size + self.agent_size;
        let n = self.n_agents();
        let mut pair = 0;
        for a in 0..n {
            for b in a + 1..n {
                if self.pair_dist[pair] < dist_min {
                    overlaps[a] += 1;
                    overlaps[b] += 1;
                }
                pair += 1;
            }
        }
    }

    /// One world step: action forces from each action's movement (the movement index
    /// `action % 5` of a discrete action, the first 5 of the `per_agent` values of a continuous
    /// one), contact forces between agents from the pre-step positions, then Euler integration.
    pub fn step(&mut self, actions: Actions<'_>, per_agent: usize) {
        let n = self.n_agents();
        match actions {
            Actions::Discrete(actions) => {
                for (force, &action) in self.force.iter_mut().zip(actions) {
                    *force = movement_force(action % 5);
                }
            }
            Actions::Continuous(values) => {
                for (force, action) in self.force.iter_mut().zip(values.chunks_exact(per_agent)) {
                    *force = continuous_force(&action[..MOVEMENT_DIM]);
                }
            }
        }
        if self.collide {
            let dist_min = self.agent_size + self.agent_size;
            let mut pair = 0;
            for a in 0..n {
                for b in a + 1..n {
                    let dist = self.pair_dist[pair];
                    pair += 1;
                    let y = (-(dist - dist_min)) / CONTACT_MARGIN;
                    if y < EXP_UNDERFLOW {
                        continue;
                    }
                    let penetration = logaddexp0(y) * CONTACT_MARGIN;
                    let (pa, pb) = (self.agent_pos[a], self.agent_pos[b]);
                    let delta = [pa[0] - pb[0], pa[1] - pb[1]];
                    let contact = [
                        ((CONTACT_FORCE * delta[0]) / dist) * penetration,
                        ((CONTACT_FORCE * delta[1]) / dist) * penetration,
                    ];
                    let fa = &mut self.force[a];
                    *fa = [contact[0] + fa[0], contact[1] + fa[1]];
                    let fb = &mut self.force[b];
                    *fb = [(-contact[0]) + fb[0], (-contact[1]) + fb[1]];
                }
            }
        }
        for ((pos, vel), force) in self
            .agent_pos
            .iter_mut()
            .zip(&mut self.agent_vel)
            .zip(&self.force)
        {
            for d in 0..2 {
                pos[d] += vel[d] * DT;
                vel[d] = vel[d] * VELOCITY_RETAINED + force[d] * DT;
            }
        }
        self.refresh_pair_distances();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn logaddexp0_follows_its_branches() {
        assert_eq!(logaddexp0(0.0), std::f64::consts::LN_2);
        // Separated agents: log1p(exp(y)); overlapping: y + log1p(exp(-y)).
        assert_eq!(logaddexp0(-2.0), (-2.0f64).exp().ln_1p());
        assert_eq!(logaddexp0(3.0), 3.0 + (-3.0f64).exp().ln_1p());
        assert!(logaddexp0(f64::NAN).is_nan());
        // softplus(y) = ln(1 + e^y) within rounding for moderate y.
        for y in [-5.0, -0.5, 0.25, 4.0] {
            assert!((logaddexp0(y) - (1.0 + f64::exp(y)).ln()).abs() < 1e-15);
        }
        // Far apart: exp underflows below the skip threshold, so skipping is exact.
        assert_eq!(EXP_UNDERFLOW.exp(), 0.0);
    }

    #[test]
    fn pair_index_covers_every_pair_once() {
        let mut world = Particles::new(5, 0, 0.15, true);
        let positions: Vec<[f64; 2]> = (0..5).map(|i| [i as f64 * i as f64, 0.0]).collect();
        world.set(&positions, &[[0.0; 2]; 5], &[]);
        for a in 0..5 {
            for b in 0..5 {
                if a != b {
                    let expected = ((a * a) as f64 - (b * b) as f64).abs();
                    assert_eq!(world.pair_distance(a, b), expected);
                }
            }
        }
    }

    #[test]
    fn a_lone_agent_integrates_with_the_old_velocity() {
        // Hand calculation: pos' = pos + v*0.1; v' = v*0.75 + f*0.1 with f = 5 to the right.
        let mut world = Particles::new(1, 0, 0.15, true);
        world.set(&[[0.5, -0.5]], &[[1.0, 2.0]], &[]);
        world.step(Actions::Discrete(&[2]), 1);
        assert_eq!(world.agent_pos[0], [0.5 + 1.0 * 0.1, -0.5 + 2.0 * 0.1]);
        assert_eq!(world.agent_vel[0], [0.75 + 0.5, 1.5]);
    }
}

/// Where the agents and landmarks of one joint observation are, relative to the first landmark:
/// what a picture of the particle tasks needs. `simple_reference`'s agents never observe their
/// own position, only the landmarks' offsets from it, which fix every position up to the one
/// translation this removes.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ParticleLayout {
    pub agents: Vec<[f32; 2]>,
    pub landmarks: Vec<[f32; 2]>,
}

impl ParticleLayout {
    /// The layout of `joint_obs` (`n_agents` observations of equal length) whose landmark
    /// offsets `landmark - agent` start at value `offset` of each observation.
    pub fn from_offsets(
        joint_obs: &[f32],
        n_agents: usize,
        n_landmarks: usize,
        offset: usize,
    ) -> Self {
        let obs_dim = joint_obs.len() / n_agents.max(1);
        let to = |agent: usize, landmark: usize| {
            let at = agent * obs_dim + offset + 2 * landmark;
            [joint_obs[at], joint_obs[at + 1]]
        };
        let agents = (0..n_agents)
            .map(|i| {
                let [dx, dy] = to(i, 0);
                [-dx, -dy]
            })
            .collect();
        let [x0, y0] = to(0, 0);
        let landmarks = (0..n_landmarks)
            .map(|l| {
                let [x, y] = to(0, l);
                [x - x0, y - y0]
            })
            .collect();
        Self { agents, landmarks }
    }
}
