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
use std::ops::Range;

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

/// The force of each discrete movement index: 0 no-op, 1 left, 2 right, 3 down, 4 up, times the
/// sensitivity.
const MOVEMENT_FORCES: [[f64; 2]; 5] = [
    [0.0, 0.0],
    [-SENSITIVITY, 0.0],
    [SENSITIVITY, 0.0],
    [0.0, -SENSITIVITY],
    [0.0, SENSITIVITY],
];

/// The movement index of a discrete particle action: `simple_spread`'s actions are the 5
/// movements, `simple_reference`'s `5 * k + m` say symbol `k` and move by `m`.
#[inline]
pub fn movement_of(action: u32) -> u32 {
    action % MOVEMENT_DIM as u32
}

/// The force of a discrete movement index in 0..5 (a table, so that random movements cost no
/// mispredicted branches).
#[inline]
pub fn movement_force(movement: u32) -> [f64; 2] {
    MOVEMENT_FORCES[movement as usize]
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

/// Agents and landmarks of `lanes` particle worlds of the same sizes, stepped together.
///
/// Every quantity is stored by agent (or landmark, or pair) and then by world, so that a loop
/// over the worlds reads and writes consecutive values: the compiler vectorises the integration,
/// the pair distances and their square roots across worlds (every lane performs the same IEEE
/// operations in the same order as one world alone, so the bits do not depend on the number of
/// worlds or on the vector width). A single instance is a batch of one world.
#[derive(Debug, Clone)]
pub struct Particles {
    lanes: usize,
    n_agents: usize,
    n_landmarks: usize,
    /// Agent coordinates and velocities, `[agent * lanes + lane]`.
    x: Vec<f64>,
    y: Vec<f64>,
    vx: Vec<f64>,
    vy: Vec<f64>,
    /// Landmark coordinates, `[landmark * lanes + lane]`.
    lx: Vec<f64>,
    ly: Vec<f64>,
    /// Collision radius of every agent.
    agent_size: f64,
    /// Whether agents exert contact forces on each other.
    collide: bool,
    /// Scratch: the force on every agent during a step, `[agent * lanes + lane]`.
    fx: Vec<f64>,
    fy: Vec<f64>,
    /// Distance of every agent pair `a < b` at the current positions, `[pair * lanes + lane]`
    /// with the pairs in order `(0, 1), (0, 2), ..., (1, 2), ...`.
    pair_dist: Vec<f64>,
    /// Scratch: each lane's scaled penetration `y` of one pair (the contact force's argument),
    /// and the lanes where it is large enough for a force.
    contact_y: Vec<f64>,
    close: Vec<u32>,
}

impl Particles {
    pub fn new(
        lanes: usize,
        n_agents: usize,
        n_landmarks: usize,
        agent_size: f64,
        collide: bool,
    ) -> Self {
        let agents = vec![0.0; n_agents * lanes];
        let landmarks = vec![0.0; n_landmarks * lanes];
        Self {
            lanes,
            n_agents,
            n_landmarks,
            x: agents.clone(),
            y: agents.clone(),
            vx: agents.clone(),
            vy: agents.clone(),
            lx: landmarks.clone(),
            ly: landmarks,
            agent_size,
            collide,
            fx: agents.clone(),
            fy: agents,
            pair_dist: vec![0.0; n_agents * n_agents.saturating_sub(1) / 2 * lanes],
            contact_y: vec![0.0; lanes],
            close: vec![0; lanes],
        }
    }

    pub fn lanes(&self) -> usize {
        self.lanes
    }

    pub fn n_agents(&self) -> usize {
        self.n_agents
    }

    pub fn n_landmarks(&self) -> usize {
        self.n_landmarks
    }

    /// Agent `i`'s position in world `lane`.
    #[inline]
    pub fn agent_pos(&self, lane: usize, i: usize) -> [f64; 2] {
        let k = i * self.lanes + lane;
        [self.x[k], self.y[k]]
    }

    /// Agent `i`'s velocity in world `lane`.
    #[inline]
    pub fn agent_vel(&self, lane: usize, i: usize) -> [f64; 2] {
        let k = i * self.lanes + lane;
        [self.vx[k], self.vy[k]]
    }

    /// Agent `i`'s coordinates in every world: `(x, y)`, one value per lane.
    #[inline]
    pub fn agent_lanes(&self, i: usize) -> (&[f64], &[f64]) {
        let at = i * self.lanes..(i + 1) * self.lanes;
        (&self.x[at.clone()], &self.y[at])
    }

    /// Agent `i`'s velocity in every world: `(vx, vy)`, one value per lane.
    #[inline]
    pub fn velocity_lanes(&self, i: usize) -> (&[f64], &[f64]) {
        let at = i * self.lanes..(i + 1) * self.lanes;
        (&self.vx[at.clone()], &self.vy[at])
    }

    /// Landmark `l`'s coordinates in every world: `(x, y)`, one value per lane.
    #[inline]
    pub fn landmark_lanes(&self, l: usize) -> (&[f64], &[f64]) {
        let at = l * self.lanes..(l + 1) * self.lanes;
        (&self.lx[at.clone()], &self.ly[at])
    }

    /// Landmark `l`'s position in world `lane`.
    #[inline]
    pub fn landmark_pos(&self, lane: usize, l: usize) -> [f64; 2] {
        let k = l * self.lanes + lane;
        [self.lx[k], self.ly[k]]
    }

    /// The reference's initial state of world `lane`: every agent, then every landmark, at
    /// `uniform(-1, 1)` (x drawn before y), all at rest.
    pub fn randomize(&mut self, lane: usize, rng: &mut Rng) {
        let lanes = self.lanes;
        for i in 0..self.n_agents {
            let k = i * lanes + lane;
            self.x[k] = rng.uniform(-1.0, 1.0);
            self.y[k] = rng.uniform(-1.0, 1.0);
            self.vx[k] = 0.0;
            self.vy[k] = 0.0;
        }
        for l in 0..self.n_landmarks {
            let k = l * lanes + lane;
            self.lx[k] = rng.uniform(-1.0, 1.0);
            self.ly[k] = rng.uniform(-1.0, 1.0);
        }
        self.refresh_pair_distances(lane..lane + 1);
    }

    /// Places world `lane` in a given state (slices of the world's sizes).
    pub fn set(
        &mut self,
        lane: usize,
        agent_pos: &[[f64; 2]],
        agent_vel: &[[f64; 2]],
        landmark_pos: &[[f64; 2]],
    ) {
        assert!(
            agent_pos.len() == self.n_agents
                && agent_vel.len() == self.n_agents
                && landmark_pos.len() == self.n_landmarks,
            "a world state of the world's sizes"
        );
        let lanes = self.lanes;
        for (i, (&[x, y], &[vx, vy])) in agent_pos.iter().zip(agent_vel).enumerate() {
            let k = i * lanes + lane;
            (self.x[k], self.y[k], self.vx[k], self.vy[k]) = (x, y, vx, vy);
        }
        for (l, &[x, y]) in landmark_pos.iter().enumerate() {
            let k = l * lanes + lane;
            (self.lx[k], self.ly[k]) = (x, y);
        }
        self.refresh_pair_distances(lane..lane + 1);
    }

    pub fn state(&self, lane: usize) -> ParticleState {
        ParticleState {
            agent_pos: (0..self.n_agents)
                .map(|i| self.agent_pos(lane, i))
                .collect(),
            agent_vel: (0..self.n_agents)
                .map(|i| self.agent_vel(lane, i))
                .collect(),
            landmark_pos: (0..self.n_landmarks)
                .map(|l| self.landmark_pos(lane, l))
                .collect(),
        }
    }

    /// Places world `lane` in `state`, which must have the world's sizes.
    pub fn restore(&mut self, lane: usize, state: &ParticleState) -> anyhow::Result<()> {
        anyhow::ensure!(
            state.agent_pos.len() == self.n_agents
                && state.agent_vel.len() == self.n_agents
                && state.landmark_pos.len() == self.n_landmarks,
            "the stored world has {} agents and {} landmarks, this one {} and {}",
            state.agent_pos.len(),
            state.landmark_pos.len(),
            self.n_agents,
            self.n_landmarks
        );
        self.set(
            lane,
            &state.agent_pos,
            &state.agent_vel,
            &state.landmark_pos,
        );
        Ok(())
    }

    /// Computes the distance of every agent pair in the worlds `lanes`.
    #[inline(always)]
    fn refresh_pair_distances(&mut self, lanes: Range<usize>) {
        let (n, stride) = (self.n_agents, self.lanes);
        let mut pair = 0;
        for a in 0..n {
            for b in a + 1..n {
                let at = |agent: usize| agent * stride + lanes.start..agent * stride + lanes.end;
                let (xa, ya) = (&self.x[at(a)], &self.y[at(a)]);
                let (xb, yb) = (&self.x[at(b)], &self.y[at(b)]);
                let dist =
                    &mut self.pair_dist[pair * stride + lanes.start..pair * stride + lanes.end];
                let ends = xa.iter().zip(ya).zip(xb.iter().zip(yb));
                for (dist, ((&xa, &ya), (&xb, &yb))) in dist.iter_mut().zip(ends) {
                    *dist = distance([xa, ya], [xb, yb]);
                }
                pair += 1;
            }
        }
    }

    /// Distance between agents `a != b` of world `lane` at the current positions.
    #[inline]
    pub fn pair_distance(&self, lane: usize, a: usize, b: usize) -> f64 {
        let (a, b) = if a < b { (a, b) } else { (b, a) };
        let n = self.n_agents;
        self.pair_dist[(a * (2 * n - a - 1) / 2 + (b - a - 1)) * self.lanes + lane]
    }

    /// Adds to `overlaps[i * lanes + lane]` the number of other agents agent i of world `lane`
    /// overlaps (strictly closer than the sum of their sizes), visiting every pair once.
    #[inline(always)]
    pub fn count_overlaps(&self, overlaps: &mut [u32]) {
        let dist_min = self.agent_size + self.agent_size;
        let lanes = self.lanes;
        let mut pair = 0;
        for a in 0..self.n_agents {
            for b in a + 1..self.n_agents {
                let dist = &self.pair_dist[pair * lanes..(pair + 1) * lanes];
                for (lane, &d) in dist.iter().enumerate() {
                    let hit = u32::from(d < dist_min);
                    overlaps[a * lanes + lane] += hit;
                    overlaps[b * lanes + lane] += hit;
                }
                pair += 1;
            }
        }
    }

    /// One step of every world: action forces from each action's movement (the movement index
    /// `action % 5` of a discrete action, the first 5 of the `per_agent` values of a continuous
    /// one; the actions world-major, one per agent of every world), contact forces between
    /// agents from the pre-step positions, then Euler integration.
    #[inline(always)]
    pub fn step(&mut self, actions: Actions<'_>, per_agent: usize) {
        let (n, lanes) = (self.n_agents, self.lanes);
        for i in 0..n {
            let at = i * lanes..(i + 1) * lanes;
            let forces = self.fx[at.clone()].iter_mut().zip(&mut self.fy[at]);
            match actions {
                Actions::Discrete(actions) => {
                    for ((fx, fy), actions) in forces.zip(actions.chunks_exact(n)) {
                        [*fx, *fy] = movement_force(movement_of(actions[i]));
                    }
                }
                Actions::Continuous(values) => {
                    for ((fx, fy), values) in forces.zip(values.chunks_exact(n * per_agent)) {
                        let action = &values[i * per_agent..][..MOVEMENT_DIM];
                        [*fx, *fy] = continuous_force(action);
                    }
                }
            }
        }
        if self.collide {
            self.add_contact_forces();
        }
        for k in 0..n * lanes {
            self.x[k] += self.vx[k] * DT;
            self.vx[k] = self.vx[k] * VELOCITY_RETAINED + self.fx[k] * DT;
        }
        for k in 0..n * lanes {
            self.y[k] += self.vy[k] * DT;
            self.vy[k] = self.vy[k] * VELOCITY_RETAINED + self.fy[k] * DT;
        }
        self.refresh_pair_distances(0..lanes);
    }

    /// Adds the contact force of every agent pair, in pair order, to both agents' forces. The
    /// pairs close enough for a force are picked out of each pair's lanes first (without a branch
    /// per lane), so that only they pay for the exponential.
    #[inline(always)]
    fn add_contact_forces(&mut self) {
        let (n, lanes) = (self.n_agents, self.lanes);
        let dist_min = self.agent_size + self.agent_size;
        let mut pair = 0;
        for a in 0..n {
            for b in a + 1..n {
                let dist = &self.pair_dist[pair * lanes..][..lanes];
                for (y, &d) in self.contact_y.iter_mut().zip(dist) {
                    *y = (-(d - dist_min)) / CONTACT_MARGIN;
                }
                let mut close = 0;
                for (lane, &y) in self.contact_y.iter().enumerate() {
                    self.close[close] = lane as u32;
                    close += usize::from(y >= EXP_UNDERFLOW);
                }
                for &lane in &self.close[..close] {
                    let lane = lane as usize;
                    let (dist, y) = (dist[lane], self.contact_y[lane]);
                    let penetration = logaddexp0(y) * CONTACT_MARGIN;
                    let (ka, kb) = (a * lanes + lane, b * lanes + lane);
                    let delta = [self.x[ka] - self.x[kb], self.y[ka] - self.y[kb]];
                    let contact = [
                        ((CONTACT_FORCE * delta[0]) / dist) * penetration,
                        ((CONTACT_FORCE * delta[1]) / dist) * penetration,
                    ];
                    // The reference adds `contact + force` and `-contact + force`: IEEE addition
                    // commutes and `f + (-c)` is `f - c`, so these are its bits.
                    self.fx[ka] += contact[0];
                    self.fy[ka] += contact[1];
                    self.fx[kb] -= contact[0];
                    self.fy[kb] -= contact[1];
                }
                pair += 1;
            }
        }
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
        let mut world = Particles::new(2, 5, 0, 0.15, true);
        let positions: Vec<[f64; 2]> = (0..5).map(|i| [i as f64 * i as f64, 0.0]).collect();
        let shifted: Vec<[f64; 2]> = positions.iter().map(|&[x, _]| [0.0, 2.0 * x]).collect();
        world.set(0, &positions, &[[0.0; 2]; 5], &[]);
        world.set(1, &shifted, &[[0.0; 2]; 5], &[]);
        for a in 0..5 {
            for b in 0..5 {
                if a != b {
                    let expected = ((a * a) as f64 - (b * b) as f64).abs();
                    assert_eq!(world.pair_distance(0, a, b), expected);
                    assert_eq!(world.pair_distance(1, a, b), 2.0 * expected);
                }
            }
        }
    }

    #[test]
    fn a_lone_agent_integrates_with_the_old_velocity() {
        // Hand calculation: pos' = pos + v*0.1; v' = v*0.75 + f*0.1 with f = 5 to the right.
        let mut world = Particles::new(1, 1, 0, 0.15, true);
        world.set(0, &[[0.5, -0.5]], &[[1.0, 2.0]], &[]);
        world.step(Actions::Discrete(&[2]), 1);
        assert_eq!(world.agent_pos(0, 0), [0.5 + 1.0 * 0.1, -0.5 + 2.0 * 0.1]);
        assert_eq!(world.agent_vel(0, 0), [0.75 + 0.5, 1.5]);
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
