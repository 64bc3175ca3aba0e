//! Many environment instances stepped together through flat, preallocated buffers: the form the
//! actors run. A step takes one action per agent of every instance and fills the observation, reward and
//! truncation buffers in place; no step allocates. The wrapper holds the time limit: it counts
//! each instance's steps and truncates the one that reaches the spec's `max_steps` (the
//! environments themselves never end an episode). A truncated instance is reset at once: its row
//! of `obs` holds the new episode's first observation and its row of `final_obs` the last
//! observation of the episode that ended (for value bootstrapping).

use super::{Actions, Env, EnvConfig, EnvSpec, EnvState};
use crate::error::FieldError;
use crate::rng::Rng;
use serde::{Deserialize, Serialize};

/// The object-safe face of [`VecEnv`], so that training code can pick the environment at run time
/// and pay one dynamic call per vectorised step.
pub trait VecEnvironment: Send {
    fn spec(&self) -> &EnvSpec;
    fn num_envs(&self) -> usize;
    /// Resets every instance; afterwards `obs` holds every first observation.
    fn reset(&mut self);
    /// Steps every instance with `actions` (one per agent of every instance, instance-major).
    fn step(&mut self, actions: Actions<'_>);
    /// Current observations, `num_envs * n_agents * obs_dim`.
    fn obs(&self) -> &[f32];
    /// Rewards of the last step, `num_envs * n_agents`.
    fn rewards(&self) -> &[f64];
    /// Whether each instance's episode ended at the last step (it has been reset since).
    fn truncated(&self) -> &[bool];
    /// The final observations of the instances truncated at the last step (other rows are stale).
    fn final_obs(&self) -> &[f32];
    /// Steps taken in each instance's current episode: 0 right after a reset, and the time
    /// limit truncates the step that brings it to the spec's `max_steps`.
    fn episode_steps(&self) -> &[usize];
    /// Global states of a joint-observation buffer shaped like `obs`, into `num_envs * state_dim`.
    fn write_states(&self, joint_obs: &[f32], states: &mut [f32]);
    /// Every instance's state, random stream, step count and observation: what the next step
    /// reads (checkpoints). The last step's rewards, truncations and final observations are not
    /// part of it.
    fn state(&self) -> VecEnvState;
    /// Continues from a state [`VecEnvironment::state`] returned for the same config and size.
    fn restore(&mut self, state: &VecEnvState) -> anyhow::Result<()>;
}

/// A [`VecEnvironment`]'s state between steps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VecEnvState {
    pub envs: Vec<EnvState>,
    pub rngs: Vec<[u64; 4]>,
    pub episode_steps: Vec<usize>,
    pub obs: Vec<f32>,
}

/// `num_envs` instances of one environment, each with its own random stream.
pub struct VecEnv<E: Env> {
    envs: Vec<E>,
    rngs: Vec<Rng>,
    spec: EnvSpec,
    obs: Vec<f32>,
    final_obs: Vec<f32>,
    rewards: Vec<f64>,
    truncated: Vec<bool>,
    /// Steps taken in each instance's current episode.
    episode_steps: Vec<usize>,
}

impl<E: Env> VecEnv<E> {
    /// Instances made by `make`, instance `i` drawing from `Rng::stream(seed, i)`; all are reset.
    pub fn new(num_envs: usize, seed: u64, mut make: impl FnMut() -> E) -> Self {
        assert!(
            num_envs > 0,
            "a vectorised environment needs at least one instance"
        );
        let envs: Vec<E> = (0..num_envs).map(|_| make()).collect();
        let spec = envs[0].spec().clone();
        let obs_len = num_envs * spec.n_agents * spec.obs_dim;
        let mut vec_env = Self {
            rngs: (0..num_envs as u64).map(|i| Rng::stream(seed, i)).collect(),
            obs: vec![0.0; obs_len],
            final_obs: vec![0.0; obs_len],
            rewards: vec![0.0; num_envs * spec.n_agents],
            truncated: vec![false; num_envs],
            episode_steps: vec![0; num_envs],
            envs,
            spec,
        };
        vec_env.reset();
        vec_env
    }
}

impl<E: Env> VecEnvironment for VecEnv<E> {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn num_envs(&self) -> usize {
        self.envs.len()
    }

    fn reset(&mut self) {
        let obs_len = self.spec.n_agents * self.spec.obs_dim;
        for ((env, rng), obs) in self
            .envs
            .iter_mut()
            .zip(&mut self.rngs)
            .zip(self.obs.chunks_exact_mut(obs_len))
        {
            env.reset(rng, obs);
        }
        self.rewards.fill(0.0);
        self.truncated.fill(false);
        self.episode_steps.fill(0);
    }

    fn step(&mut self, actions: Actions<'_>) {
        let n = self.spec.n_agents;
        let obs_len = n * self.spec.obs_dim;
        let max_steps = self.spec.max_steps;
        let per_agent = self.spec.actions.continuous_dim().max(1);
        assert_eq!(
            actions.value_count(),
            self.envs.len() * n * per_agent,
            "one action per agent of every instance"
        );
        debug_assert!(match actions {
            Actions::Discrete(a) => a
                .iter()
                .all(|&a| (a as usize) < self.spec.actions.discrete_n()),
            Actions::Continuous(_) => self.spec.actions.continuous_dim() > 0,
        });
        let rows = self
            .envs
            .iter_mut()
            .zip(&mut self.rngs)
            .zip(self.obs.chunks_exact_mut(obs_len))
            .zip(self.final_obs.chunks_exact_mut(obs_len))
            .zip(self.rewards.chunks_exact_mut(n))
            .zip(&mut self.truncated)
            .zip(&mut self.episode_steps)
            .enumerate();
        for (i, ((((((env, rng), obs), final_obs), rewards), truncated), steps)) in rows {
            env.step(
                actions.agents(i * n..(i + 1) * n, per_agent),
                rng,
                obs,
                rewards,
            );
            *steps += 1;
            *truncated = *steps >= max_steps;
            if *truncated {
                *steps = 0;
                final_obs.copy_from_slice(obs);
                env.reset(rng, obs);
            }
        }
    }

    fn obs(&self) -> &[f32] {
        &self.obs
    }

    fn rewards(&self) -> &[f64] {
        &self.rewards
    }

    fn truncated(&self) -> &[bool] {
        &self.truncated
    }

    fn final_obs(&self) -> &[f32] {
        &self.final_obs
    }

    fn episode_steps(&self) -> &[usize] {
        &self.episode_steps
    }

    fn write_states(&self, joint_obs: &[f32], states: &mut [f32]) {
        let obs_len = self.spec.n_agents * self.spec.obs_dim;
        for ((env, obs), state) in self
            .envs
            .iter()
            .zip(joint_obs.chunks_exact(obs_len))
            .zip(states.chunks_exact_mut(self.spec.state_dim))
        {
            env.write_state(obs, state);
        }
    }

    fn state(&self) -> VecEnvState {
        VecEnvState {
            envs: self.envs.iter().map(Env::state).collect(),
            rngs: self.rngs.iter().map(Rng::state).collect(),
            episode_steps: self.episode_steps.clone(),
            obs: self.obs.clone(),
        }
    }

    fn restore(&mut self, state: &VecEnvState) -> anyhow::Result<()> {
        let n = self.envs.len();
        anyhow::ensure!(
            state.envs.len() == n
                && state.rngs.len() == n
                && state.episode_steps.len() == n
                && state.obs.len() == self.obs.len(),
            "the stored state is of {} instances of {} observation values, this is {n} of {}",
            state.envs.len(),
            state.obs.len(),
            self.obs.len()
        );
        anyhow::ensure!(
            state.episode_steps.iter().all(|&s| s < self.spec.max_steps),
            "a stored step count is past the episode length {}",
            self.spec.max_steps
        );
        for (env, stored) in self.envs.iter_mut().zip(&state.envs) {
            env.restore(stored)?;
        }
        for (rng, &stored) in self.rngs.iter_mut().zip(&state.rngs) {
            *rng = Rng::from_state(stored);
        }
        self.episode_steps.copy_from_slice(&state.episode_steps);
        self.obs.copy_from_slice(&state.obs);
        self.rewards.fill(0.0);
        self.truncated.fill(false);
        Ok(())
    }
}

/// `num_envs` instances of the configured environment, seeded from `seed`.
pub fn make_vec_env(
    config: &EnvConfig,
    num_envs: usize,
    seed: u64,
) -> Result<Box<dyn VecEnvironment>, FieldError> {
    config.validate()?;
    if num_envs == 0 {
        return Err(FieldError::new("num_envs", "must be at least 1"));
    }
    Ok(match config {
        EnvConfig::SingleIntegrator(c) => Box::new(VecEnv::new(num_envs, seed, || c.build())),
        EnvConfig::MatrixGame(c) => Box::new(VecEnv::new(num_envs, seed, || c.build())),
        EnvConfig::SimpleSpread(c) => Box::new(VecEnv::new(num_envs, seed, || c.build())),
        EnvConfig::SimpleReference(c) => Box::new(VecEnv::new(num_envs, seed, || c.build())),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::simple_spread::SimpleSpreadConfig;

    #[test]
    fn truncated_instances_reset_and_keep_their_final_observation() {
        let config = SimpleSpreadConfig {
            max_cycles: 3,
            ..Default::default()
        };
        let mut vec_env = VecEnv::new(4, 9, || config.build());
        // A single instance driven by hand with the same stream must agree with the vectorised one.
        let mut single = config.build();
        let mut rng = Rng::stream(9, 2);
        let mut obs = vec![0f32; 54];
        let mut rewards = vec![0f64; 3];
        single.reset(&mut rng, &mut obs);
        assert_eq!(&vec_env.obs()[2 * 54..3 * 54], &obs[..]);
        let actions: Vec<u32> = (0..12).map(|i| i % 5).collect();
        // Two episodes: the time limit falls at every third step, and again after the reset.
        for step in 1..=6 {
            vec_env.step(Actions::Discrete(&actions));
            single.step(
                Actions::Discrete(&actions[6..9]),
                &mut rng,
                &mut obs,
                &mut rewards,
            );
            let truncated = step % 3 == 0;
            assert_eq!(vec_env.truncated(), &[truncated; 4]);
            assert_eq!(vec_env.episode_steps(), &[step % 3; 4]);
            assert_eq!(&vec_env.rewards()[6..9], &rewards[..]);
            if truncated {
                assert_eq!(&vec_env.final_obs()[2 * 54..3 * 54], &obs[..]);
                single.reset(&mut rng, &mut obs);
            }
            assert_eq!(&vec_env.obs()[2 * 54..3 * 54], &obs[..]);
        }
        let mut states = vec![0f32; 4 * 54];
        vec_env.write_states(vec_env.obs(), &mut states);
        assert_eq!(states, vec_env.obs());
    }

    #[test]
    fn the_same_seed_gives_the_same_episodes_and_another_seed_does_not() {
        let config = EnvConfig::default();
        let run = |seed| {
            let mut env = make_vec_env(&config, 3, seed).expect("valid config");
            let mut trace = env.obs().to_vec();
            for t in 0..30u32 {
                let actions: Vec<u32> = (0..9).map(|i| (i * 7 + t) % 5).collect();
                env.step(Actions::Discrete(&actions));
                trace.extend_from_slice(env.obs());
            }
            trace
        };
        assert_eq!(run(1), run(1));
        assert_ne!(run(1), run(2));
    }
}
