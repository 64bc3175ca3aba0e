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

/// The instances of a [`VecEnv`] and how they step. [`Each`] steps the instances of any [`Env`]
/// one after another; an environment may instead step all of its instances in one pass
/// (`simple_spread`, whose worlds are vectorised across instances).
pub trait Instances: Send {
    fn spec(&self) -> &EnvSpec;
    fn count(&self) -> usize;
    /// Starts instance `i`'s next episode and writes its observation row.
    fn reset(&mut self, i: usize, rng: &mut Rng, obs: &mut [f32]);
    /// Steps every instance as [`Env::step`] steps one: the actions hold one per agent of every
    /// instance, instance-major; `rngs` holds the instances' streams and `obs` and `rewards`
    /// their rows.
    fn step(
        &mut self,
        actions: Actions<'_>,
        rngs: &mut [Rng],
        obs: &mut [f32],
        rewards: &mut [f64],
    );
    /// Instance `i`'s [`Env::write_state`].
    fn write_state(&self, i: usize, joint_obs: &[f32], state: &mut [f32]);
    /// Instance `i`'s [`Env::state`].
    fn state(&self, i: usize) -> EnvState;
    /// Instance `i`'s [`Env::restore`].
    fn restore(&mut self, i: usize, state: &EnvState) -> anyhow::Result<()>;
}

/// Instances that are the lanes of one batch (the particle tasks): a batch of one lane is an
/// [`Env`], instance 0 of its [`Instances`].
pub trait Lanes: Instances {
    /// Writes instance `lane`'s observations of its current state.
    fn write_lane_obs(&self, lane: usize, obs: &mut [f32]);
}

impl<L: Lanes> Env for L {
    fn spec(&self) -> &EnvSpec {
        Instances::spec(self)
    }

    fn reset(&mut self, rng: &mut Rng, obs: &mut [f32]) {
        Instances::reset(self, 0, rng, obs);
    }

    fn step(&mut self, actions: Actions<'_>, rng: &mut Rng, obs: &mut [f32], rewards: &mut [f64]) {
        debug_assert_eq!(self.count(), 1, "an Env is one instance");
        Instances::step(self, actions, std::slice::from_mut(rng), obs, rewards);
    }

    fn write_obs(&self, obs: &mut [f32]) {
        self.write_lane_obs(0, obs);
    }

    fn write_state(&self, joint_obs: &[f32], state: &mut [f32]) {
        Instances::write_state(self, 0, joint_obs, state);
    }

    fn state(&self) -> EnvState {
        Instances::state(self, 0)
    }

    fn restore(&mut self, state: &EnvState) -> anyhow::Result<()> {
        Instances::restore(self, 0, state)
    }
}

/// Instances of an [`Env`], stepped one after another.
pub struct Each<E: Env>(Vec<E>);

impl<E: Env> Instances for Each<E> {
    fn spec(&self) -> &EnvSpec {
        self.0[0].spec()
    }

    fn count(&self) -> usize {
        self.0.len()
    }

    fn reset(&mut self, i: usize, rng: &mut Rng, obs: &mut [f32]) {
        self.0[i].reset(rng, obs);
    }

    fn step(
        &mut self,
        actions: Actions<'_>,
        rngs: &mut [Rng],
        obs: &mut [f32],
        rewards: &mut [f64],
    ) {
        let spec = self.0[0].spec();
        let (n, obs_len) = (spec.n_agents, spec.n_agents * spec.obs_dim);
        let per_agent = spec.actions.continuous_dim().max(1);
        let rows = self
            .0
            .iter_mut()
            .zip(rngs)
            .zip(obs.chunks_exact_mut(obs_len))
            .zip(rewards.chunks_exact_mut(n))
            .enumerate();
        for (i, (((env, rng), obs), rewards)) in rows {
            env.step(
                actions.agents(i * n..(i + 1) * n, per_agent),
                rng,
                obs,
                rewards,
            );
        }
    }

    fn write_state(&self, i: usize, joint_obs: &[f32], state: &mut [f32]) {
        self.0[i].write_state(joint_obs, state);
    }

    fn state(&self, i: usize) -> EnvState {
        self.0[i].state()
    }

    fn restore(&mut self, i: usize, state: &EnvState) -> anyhow::Result<()> {
        self.0[i].restore(state)
    }
}

/// Instances of one environment, each with its own random stream.
pub struct VecEnv<I: Instances> {
    instances: I,
    rngs: Vec<Rng>,
    spec: EnvSpec,
    obs: Vec<f32>,
    final_obs: Vec<f32>,
    rewards: Vec<f64>,
    truncated: Vec<bool>,
    /// Steps taken in each instance's current episode.
    episode_steps: Vec<usize>,
}

impl<E: Env> VecEnv<Each<E>> {
    /// `num_envs` instances made by `make`, stepped one after another (see [`VecEnv::of`]).
    pub fn new(num_envs: usize, seed: u64, mut make: impl FnMut() -> E) -> Self {
        assert!(
            num_envs > 0,
            "a vectorised environment needs at least one instance"
        );
        Self::of(Each((0..num_envs).map(|_| make()).collect()), seed)
    }
}

impl<I: Instances> VecEnv<I> {
    /// Instance `i` of `instances` draws from `Rng::stream(seed, i)`; all are reset.
    pub fn of(instances: I, seed: u64) -> Self {
        let num_envs = instances.count();
        assert!(
            num_envs > 0,
            "a vectorised environment needs at least one instance"
        );
        let spec = instances.spec().clone();
        let obs_len = num_envs * spec.n_agents * spec.obs_dim;
        let mut vec_env = Self {
            rngs: (0..num_envs as u64).map(|i| Rng::stream(seed, i)).collect(),
            obs: vec![0.0; obs_len],
            final_obs: vec![0.0; obs_len],
            rewards: vec![0.0; num_envs * spec.n_agents],
            truncated: vec![false; num_envs],
            episode_steps: vec![0; num_envs],
            instances,
            spec,
        };
        vec_env.reset();
        vec_env
    }
}

impl<I: Instances> VecEnvironment for VecEnv<I> {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn num_envs(&self) -> usize {
        self.rngs.len()
    }

    fn reset(&mut self) {
        let obs_len = self.spec.n_agents * self.spec.obs_dim;
        for (i, (rng, obs)) in self
            .rngs
            .iter_mut()
            .zip(self.obs.chunks_exact_mut(obs_len))
            .enumerate()
        {
            self.instances.reset(i, rng, obs);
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
            self.rngs.len() * n * per_agent,
            "one action per agent of every instance"
        );
        debug_assert!(match actions {
            Actions::Discrete(a) => a
                .iter()
                .all(|&a| (a as usize) < self.spec.actions.discrete_n()),
            Actions::Continuous(_) => self.spec.actions.continuous_dim() > 0,
        });
        self.instances
            .step(actions, &mut self.rngs, &mut self.obs, &mut self.rewards);
        let rows = self
            .rngs
            .iter_mut()
            .zip(self.obs.chunks_exact_mut(obs_len))
            .zip(self.final_obs.chunks_exact_mut(obs_len))
            .zip(&mut self.truncated)
            .zip(&mut self.episode_steps)
            .enumerate();
        for (i, ((((rng, obs), final_obs), truncated), steps)) in rows {
            *steps += 1;
            *truncated = *steps >= max_steps;
            if *truncated {
                *steps = 0;
                final_obs.copy_from_slice(obs);
                self.instances.reset(i, rng, obs);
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
        for (i, (obs, state)) in joint_obs
            .chunks_exact(obs_len)
            .zip(states.chunks_exact_mut(self.spec.state_dim))
            .enumerate()
        {
            self.instances.write_state(i, obs, state);
        }
    }

    fn state(&self) -> VecEnvState {
        VecEnvState {
            envs: (0..self.rngs.len())
                .map(|i| self.instances.state(i))
                .collect(),
            rngs: self.rngs.iter().map(Rng::state).collect(),
            episode_steps: self.episode_steps.clone(),
            obs: self.obs.clone(),
        }
    }

    fn restore(&mut self, state: &VecEnvState) -> anyhow::Result<()> {
        let n = self.rngs.len();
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
        for (i, stored) in state.envs.iter().enumerate() {
            self.instances.restore(i, stored)?;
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
        EnvConfig::SimpleSpread(c) => Box::new(VecEnv::of(c.build_lanes(num_envs), seed)),
        EnvConfig::SimpleReference(c) => Box::new(VecEnv::of(c.build_lanes(num_envs), seed)),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::simple_reference::SimpleReferenceConfig;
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
        Env::reset(&mut single, &mut rng, &mut obs);
        assert_eq!(&vec_env.obs()[2 * 54..3 * 54], &obs[..]);
        let actions: Vec<u32> = (0..12).map(|i| i % 5).collect();
        // Two episodes: the time limit falls at every third step, and again after the reset.
        for step in 1..=6 {
            vec_env.step(Actions::Discrete(&actions));
            Env::step(
                &mut single,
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
                Env::reset(&mut single, &mut rng, &mut obs);
            }
            assert_eq!(&vec_env.obs()[2 * 54..3 * 54], &obs[..]);
        }
        let mut states = vec![0f32; 4 * 54];
        vec_env.write_states(vec_env.obs(), &mut states);
        assert_eq!(states, vec_env.obs());
    }

    /// Everything a vectorised environment shows after each step, and its state at the end.
    fn trace(
        env: &mut dyn VecEnvironment,
        actions: &[Actions<'_>],
    ) -> (Vec<f32>, Vec<f64>, VecEnvState) {
        let mut seen = env.obs().to_vec();
        let mut rewards = Vec::new();
        for &joint in actions {
            env.step(joint);
            seen.extend_from_slice(env.obs());
            for (i, &truncated) in env.truncated().iter().enumerate() {
                if truncated {
                    let len = env.obs().len() / env.num_envs();
                    seen.extend_from_slice(&env.final_obs()[i * len..(i + 1) * len]);
                }
            }
            rewards.extend_from_slice(env.rewards());
        }
        (seen, rewards, env.state())
    }

    /// Steps `config`'s instances in lanes (as [`make_vec_env`] builds them) and one by one
    /// (`VecEnv::new` of `build`), on every vector path, from the start and after each restores
    /// the other's state: everything must agree bit for bit.
    fn check_lanes<E: Env>(config: EnvConfig, build: impl Fn() -> E) {
        // 13 instances: a full vector of lanes and a remainder on every path.
        let num_envs = 13;
        let spec = config.build().spec().clone();
        let mut draw = Rng::new(5);
        let values = num_envs * spec.n_agents * spec.actions.continuous_dim().max(1);
        let discrete: Vec<Vec<u32>> = (0..20)
            .map(|_| {
                (0..values)
                    .map(|_| draw.below(spec.actions.discrete_n().max(1) as u32))
                    .collect()
            })
            .collect();
        let continuous: Vec<Vec<f32>> = (0..20)
            .map(|_| {
                (0..values)
                    .map(|_| draw.uniform(-0.2, 1.2) as f32)
                    .collect()
            })
            .collect();
        let actions: Vec<Actions<'_>> = if spec.actions.continuous_dim() > 0 {
            continuous.iter().map(|v| Actions::Continuous(v)).collect()
        } else {
            discrete.iter().map(|a| Actions::Discrete(a)).collect()
        };
        let mut one_by_one = VecEnv::new(num_envs, 3, &build);
        let expected = trace(&mut one_by_one, &actions);
        for (path, got) in crate::simd::on_each_path(|| {
            let mut lanes = make_vec_env(&config, num_envs, 3).expect("valid config");
            let got = trace(lanes.as_mut(), &actions);
            // A state taken from one form continues in the other.
            lanes.restore(&one_by_one.state()).expect("same sizes");
            (got, trace(lanes.as_mut(), &actions[..5]))
        }) {
            assert_eq!(got.0, expected, "{path:?}, {config:?}");
            let mut again = VecEnv::new(num_envs, 3, &build);
            again.restore(&one_by_one.state()).expect("same sizes");
            assert_eq!(
                got.1,
                trace(&mut again, &actions[..5]),
                "{path:?} after a restore"
            );
        }
    }

    #[test]
    fn particle_tasks_stepped_in_lanes_equal_their_instances_stepped_one_by_one() {
        let cases = [
            (3, false, true),
            (6, false, true),
            (3, true, true),
            (4, false, false),
        ];
        for (n_agents, continuous_actions, observe_others) in cases {
            let config = SimpleSpreadConfig {
                n_agents,
                max_cycles: 7,
                continuous_actions,
                observe_others,
                ..Default::default()
            };
            check_lanes(EnvConfig::SimpleSpread(config.clone()), || config.build());
        }
        for continuous_actions in [false, true] {
            let config = SimpleReferenceConfig {
                max_cycles: 7,
                continuous_actions,
                ..Default::default()
            };
            check_lanes(EnvConfig::SimpleReference(config.clone()), || {
                config.build()
            });
        }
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
