//! `single_integrator`: the perturbed chain of single integrators of the paper.
//! Each agent drives its scalar state to 0 with one of 11 discrete velocities; agent i is pulled
//! toward its predecessor by the chain coupling `c` and perturbed by uniform noise.
//!
//! With `continuous_actions` an action is one value `a` in [-1, 1] (clipped into it) and the
//! velocity is `u = 10 a`: every velocity of the discrete set's range [-10, 10] instead of its 11
//! points. The rest of the dynamics and the reward are the same functions of `u`.

use serde::{Deserialize, Serialize};

use super::config::{check_agents, check_cycles, check_positive, check_range};
use super::{ActionSpace, Actions, Env, EnvSpec, EnvState};
use crate::error::FieldError;
use crate::rng::Rng;

/// The discrete velocities an agent can apply.
pub const VELOCITIES: [f64; 11] = [-10.0, -5.0, -2.0, -1.0, -0.5, 0.0, 0.5, 1.0, 2.0, 5.0, 10.0];
/// The velocity of the continuous action 1 (the largest discrete velocity).
pub const MAX_VELOCITY: f64 = 10.0;
/// The range a continuous action is clipped into.
pub const CONTINUOUS_RANGE: (f32, f32) = (-1.0, 1.0);
/// Observation: own state, predecessor's, successor's (each divided by `x0`).
pub const OBS_DIM: usize = 3;

/// Parameters of `single_integrator`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SingleIntegratorConfig {
    /// Number of agents in the chain.
    pub n_agents: usize,
    /// Sampling time `Ts`.
    pub ts: f64,
    /// Chain coupling: agent i is pulled toward agent i-1 with gain `c`.
    pub c: f64,
    /// Perturbation bound: `w_i(k) ~ Uniform(-w, w)`.
    pub w: f64,
    /// Nominal initial state, also the observation scale.
    pub x0: f64,
    /// Spread of the initial state: `x_i(0) = x0 + Uniform(-d, d)`.
    pub d: f64,
    /// Weight of the control effort in the reward.
    pub beta: f64,
    /// Weight of the agent's own reward against the team's mean, in [0, 1].
    pub local_ratio: f64,
    /// Episode length in steps.
    pub max_cycles: usize,
    /// Actions are one value in [-1, 1], the velocity `10 a`, instead of one of 11 velocities.
    /// Written into resolved configs only when set.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub continuous_actions: bool,
}

impl Default for SingleIntegratorConfig {
    fn default() -> Self {
        Self {
            n_agents: 2,
            ts: 0.1,
            c: 0.0,
            w: 0.02,
            x0: 10.0,
            d: 1.0,
            beta: 0.01,
            local_ratio: 0.5,
            max_cycles: 100,
            continuous_actions: false,
        }
    }
}

impl SingleIntegratorConfig {
    pub fn validate(&self) -> Result<(), FieldError> {
        check_agents(self.n_agents)?;
        check_positive("ts", self.ts, 1e3)?;
        check_range("c", self.c, -1e3, 1e3)?;
        check_range("w", self.w, 0.0, 1e6)?;
        check_positive("x0", self.x0, 1e6)?;
        check_range("d", self.d, 0.0, 1e6)?;
        check_range("beta", self.beta, 0.0, 1e6)?;
        check_range("local_ratio", self.local_ratio, 0.0, 1.0)?;
        check_cycles(self.max_cycles)
    }

    pub fn build(&self) -> SingleIntegrator {
        SingleIntegrator {
            spec: EnvSpec {
                name: "single_integrator",
                n_agents: self.n_agents,
                obs_dim: OBS_DIM,
                state_dim: self.n_agents,
                actions: if self.continuous_actions {
                    let (low, high) = CONTINUOUS_RANGE;
                    ActionSpace::Continuous { dim: 1, low, high }
                } else {
                    ActionSpace::Discrete {
                        n: VELOCITIES.len(),
                    }
                },
                max_steps: self.max_cycles,
            },
            config: self.clone(),
            x: vec![0.0; self.n_agents],
            next_x: vec![0.0; self.n_agents],
        }
    }
}

/// One chain of integrators.
#[derive(Debug, Clone)]
pub struct SingleIntegrator {
    spec: EnvSpec,
    config: SingleIntegratorConfig,
    x: Vec<f64>,
    /// Scratch for the simultaneous update.
    next_x: Vec<f64>,
}

impl SingleIntegrator {
    /// Places the chain in a given state at step 0 (`n_agents` values).
    pub fn set_state(&mut self, x: &[f64]) {
        self.x.copy_from_slice(x);
    }
}

impl Env for SingleIntegrator {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, rng: &mut Rng, obs: &mut [f32]) {
        let SingleIntegratorConfig { x0, d, .. } = self.config;
        for x in &mut self.x {
            *x = x0 + rng.uniform(-d, d);
        }
        self.write_obs(obs);
    }

    /// `x_i(k+1) = x_i + Ts (u_i + c (x_{i-1} - x_i)) + w_i` (no coupling for agent 0), rewarded by
    /// `local_i = |x_i(k)| - |x_i(k+1)| - beta |u_i| Ts` mixed with the team's mean.
    fn step(&mut self, actions: Actions<'_>, rng: &mut Rng, obs: &mut [f32], rewards: &mut [f64]) {
        let SingleIntegratorConfig {
            ts,
            c,
            w,
            beta,
            local_ratio,
            ..
        } = self.config;
        for i in 0..self.x.len() {
            let u = match actions {
                Actions::Discrete(actions) => VELOCITIES[actions[i] as usize],
                Actions::Continuous(values) => {
                    let (low, high) = CONTINUOUS_RANGE;
                    MAX_VELOCITY * f64::from(values[i].clamp(low, high))
                }
            };
            let coupling = if i == 0 {
                0.0
            } else {
                c * (self.x[i - 1] - self.x[i])
            };
            let noise = rng.uniform(-w, w);
            self.next_x[i] = self.x[i] + ts * (u + coupling) + noise;
            rewards[i] = self.x[i].abs() - self.next_x[i].abs() - beta * u.abs() * ts;
        }
        std::mem::swap(&mut self.x, &mut self.next_x);
        let team = rewards.iter().sum::<f64>() / rewards.len() as f64;
        for reward in rewards.iter_mut() {
            *reward = local_ratio * *reward + (1.0 - local_ratio) * team;
        }
        self.write_obs(obs);
    }

    fn write_obs(&self, obs: &mut [f32]) {
        let x0 = self.config.x0;
        let n = self.x.len();
        for (i, out) in obs.chunks_exact_mut(OBS_DIM).enumerate() {
            out[0] = (self.x[i] / x0) as f32;
            out[1] = if i > 0 {
                (self.x[i - 1] / x0) as f32
            } else {
                0.0
            };
            out[2] = if i + 1 < n {
                (self.x[i + 1] / x0) as f32
            } else {
                0.0
            };
        }
    }

    fn write_state(&self, joint_obs: &[f32], state: &mut [f32]) {
        for (s, agent_obs) in state.iter_mut().zip(joint_obs.chunks_exact(OBS_DIM)) {
            *s = agent_obs[0];
        }
    }

    fn state(&self) -> EnvState {
        EnvState::Integrator { x: self.x.clone() }
    }

    fn restore(&mut self, state: &EnvState) -> anyhow::Result<()> {
        match state {
            EnvState::Integrator { x } if x.len() == self.x.len() => {
                self.x.copy_from_slice(x);
                Ok(())
            }
            other => Err(other.mismatch(self.spec.name)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Snapshot;

    fn noiseless(n_agents: usize, c: f64) -> SingleIntegrator {
        SingleIntegratorConfig {
            n_agents,
            c,
            w: 0.0,
            ..Default::default()
        }
        .build()
    }

    #[test]
    fn one_step_by_hand() {
        // x = [10, 4], c = 0.5, u = [-10, +1] (action 0 and 7), Ts = 0.1, beta = 0.01:
        //   x0' = 10 + 0.1 * (-10)              = 9
        //   x1' = 4 + 0.1 * (1 + 0.5 * (10 - 4)) = 4.4
        //   local0 = 10 - 9 - 0.01 * 10 * 0.1 = 0.99; local1 = 4 - 4.4 - 0.001 = -0.401
        //   team = 0.2945; reward = 0.5 * local + 0.5 * team -> [0.64225, -0.05325]
        let mut env = noiseless(2, 0.5);
        env.set_state(&[10.0, 4.0]);
        let mut obs = [0f32; 6];
        let mut rewards = [0f64; 2];
        env.step(
            Actions::Discrete(&[0, 7]),
            &mut Rng::new(0),
            &mut obs,
            &mut rewards,
        );
        let Snapshot::Integrator { x } = env.snapshot() else {
            panic!("integrator snapshot")
        };
        assert!(
            (x[0] - 9.0).abs() < 1e-12 && (x[1] - 4.4).abs() < 1e-12,
            "{x:?}"
        );
        assert!((rewards[0] - 0.64225).abs() < 1e-12, "{rewards:?}");
        assert!((rewards[1] + 0.05325).abs() < 1e-12, "{rewards:?}");
        // Observations: [x_i, x_{i-1}, x_{i+1}] / 10, zero where there is no neighbour.
        assert_eq!(obs, [0.9, 0.0, 0.44, 0.44, 0.9, 0.0]);
        let mut state = [0f32; 2];
        env.write_state(&obs, &mut state);
        assert_eq!(state, [0.9, 0.44]);
    }

    #[test]
    fn zero_action_without_noise_holds_still() {
        let mut env = noiseless(3, 0.0);
        env.set_state(&[1.0, -2.0, 3.0]);
        let mut obs = [0f32; 9];
        let mut rewards = [0f64; 3];
        let mut rng = Rng::new(0);
        for _ in 0..100 {
            env.step(
                Actions::Discrete(&[5, 5, 5]),
                &mut rng,
                &mut obs,
                &mut rewards,
            );
            assert_eq!(rewards, [0.0; 3]);
        }
        assert_eq!(
            env.snapshot(),
            Snapshot::Integrator {
                x: vec![1.0, -2.0, 3.0]
            }
        );
    }

    #[test]
    fn perturbation_and_initial_state_stay_within_their_bounds() {
        let config = SingleIntegratorConfig {
            n_agents: 4,
            ..Default::default()
        };
        let mut env = config.build();
        let mut rng = Rng::new(5);
        let mut obs = [0f32; 12];
        let mut rewards = [0f64; 4];
        let (mut low, mut high) = (f64::INFINITY, f64::NEG_INFINITY);
        for _ in 0..200 {
            env.reset(&mut rng, &mut obs);
            let Snapshot::Integrator { x } = env.snapshot() else {
                panic!("integrator snapshot")
            };
            assert!(x.iter().all(|&x| (9.0..=11.0).contains(&x)), "{x:?}");
            env.step(Actions::Discrete(&[5; 4]), &mut rng, &mut obs, &mut rewards);
            let Snapshot::Integrator { x: after } = env.snapshot() else {
                panic!("integrator snapshot")
            };
            for (a, b) in after.iter().zip(&x) {
                low = low.min(a - b);
                high = high.max(a - b);
            }
        }
        // With u = 0 and c = 0 the change is the noise alone: inside (-0.02, 0.02) and spread
        // over most of it across 800 draws.
        assert!(
            low >= -0.02 && high <= 0.02 && low < -0.019 && high > 0.019,
            "{low} {high}"
        );
    }
}
