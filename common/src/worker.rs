//! The rollout worker: event-triggered execution (docs/ALGORITHM.md §1) over a vectorised
//! environment. Each agent keeps its held action, the observation of its last event and the steps
//! since; at every step the trigger decides (always, a learned head, or a threshold on the error),
//! the triggered agents of all instances go to the policy server in one request, the others
//! re-apply their held action, and everything the learner needs is recorded. A continuous action
//! is held as sampled and applied mapped into the environment's range
//! ([`crate::env::ActionSpace::to_env`]).

use crate::config::{ExperimentConfig, TriggerMode, every_step_instances};
use crate::env::vec::VecEnvState;
use crate::env::{ActionSpace, Actions, EnvSpec, VecEnvironment, make_vec_env};
use crate::model::sample::bernoulli_logit;
use crate::model::{ModelSpec, PolicyModel, Weights};
use crate::policy::{ActRequest, PolicyClient};
use crate::rng::Rng;
use crate::trajectory::{AgentsState, EpisodeStats, Held, Rollout, held_at};
use anyhow::Context;
use candle::{Device, Tensor};
use serde::{Deserialize, Serialize};

/// One actor's environments and the trigger state of their agents.
pub struct RolloutWorker {
    envs: Box<dyn VecEnvironment>,
    env_spec: EnvSpec,
    model: PolicyModel,
    policy_version: u64,
    mode: TriggerMode,
    threshold: f32,
    /// Every step an event, whatever the mode ([`Self::decide_every_step`]).
    every_step: bool,
    /// The first this many instances decide at every step, their events forced
    /// (`trigger.every_step_share` in training: [`Self::training`]).
    every_step_instances: usize,
    rng: Rng,
    /// Per agent (`[env][agent]`): the held action (an index, or with continuous actions
    /// `action_dim` values in `held_value`), the observation at its last event, and the steps
    /// since that event.
    held: Vec<Option<u32>>,
    held_value: Vec<f32>,
    event_obs: Vec<f32>,
    since_event: Vec<u32>,
    /// AET: the observation behind every board entry.
    board_obs: Vec<f32>,
    /// Per instance: the events of its current episode.
    episode_events: Vec<u32>,
    /// Per agent: the episode's sum of environment reward and its penalised events.
    env_return: Vec<f64>,
    penalised_events: Vec<f64>,
    request: ActRequest,
    /// The joint action applied at a step: indices, or values in the environment's range.
    actions: Vec<u32>,
    action_values: Vec<f32>,
}

/// A worker's state between rollouts: its environments and everything its agents carry from one
/// step to the next (checkpoints; see [`RolloutWorker::state`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorkerState {
    pub envs: VecEnvState,
    pub rng: [u64; 4],
    pub held: Vec<Option<u32>>,
    /// Held continuous actions (empty with discrete ones, and in states of earlier versions).
    #[serde(default)]
    pub held_value: Vec<f32>,
    pub event_obs: Vec<f32>,
    pub since_event: Vec<u32>,
    pub board_obs: Vec<f32>,
    pub episode_events: Vec<u32>,
    pub env_return: Vec<f64>,
    pub penalised_events: Vec<f64>,
}

/// Where an actor keeps its worker's state for a process that checkpoints the actor with the
/// learner (the embedded mode): the actor saves after each rollout it collects, before uploading
/// it, and a new session's worker starts from what `restore` returns, if anything.
pub trait WorkerStore: Send + Sync {
    fn save(&self, session: u64, worker: &RolloutWorker);
    fn restore(&self, session: u64) -> Option<WorkerState>;
}

impl RolloutWorker {
    /// A worker over `num_envs` fresh instances, seeded from `seed`; the model starts with the
    /// weights of `PolicyModel::new(spec, model_seed)` until weights are pulled.
    pub fn new(config: &ExperimentConfig, num_envs: usize, seed: u64) -> anyhow::Result<Self> {
        let envs = make_vec_env(&config.env, num_envs, Rng::stream(seed, 1).next_u64())
            .map_err(|err| anyhow::anyhow!("{}", err.under("env")))?;
        let env_spec = envs.spec().clone();
        let spec = ModelSpec::new(config, &env_spec);
        let model =
            PolicyModel::new(spec, config.train.seed).context("building the trigger-path model")?;
        let agents = num_envs * env_spec.n_agents;
        let obs_len = agents * env_spec.obs_dim;
        let action_dim = env_spec.actions.continuous_dim();
        let discrete = action_dim == 0;
        Ok(Self {
            mode: config.trigger.mode,
            threshold: config.trigger.threshold as f32,
            every_step: false,
            every_step_instances: 0,
            rng: Rng::stream(seed, 2),
            held: if discrete {
                vec![None; agents]
            } else {
                Vec::new()
            },
            held_value: vec![0.0; agents * action_dim],
            event_obs: vec![0.0; obs_len],
            since_event: vec![0; agents],
            board_obs: if config.trigger.mode == TriggerMode::Attention {
                vec![0.0; obs_len]
            } else {
                Vec::new()
            },
            episode_events: vec![0; num_envs],
            env_return: vec![0.0; agents],
            penalised_events: vec![0.0; agents],
            request: ActRequest::default(),
            actions: if discrete {
                vec![0; agents]
            } else {
                Vec::new()
            },
            action_values: vec![0.0; agents * action_dim],
            envs,
            env_spec,
            model,
            policy_version: 0,
        })
    }

    /// A worker that collects training rollouts: [`Self::new`] with the config's
    /// `trigger.every_step_share` of its instances deciding at every step, their events forced
    /// (no trigger sample, no penalty), the rest as the mode says. Evaluations use [`Self::new`].
    pub fn training(config: &ExperimentConfig, num_envs: usize, seed: u64) -> anyhow::Result<Self> {
        let mut worker = Self::new(config, num_envs, seed)?;
        worker.every_step_instances =
            every_step_instances(config.trigger.every_step_share, num_envs);
        Ok(worker)
    }

    pub fn env_spec(&self) -> &EnvSpec {
        &self.env_spec
    }

    pub fn num_envs(&self) -> usize {
        self.envs.num_envs()
    }

    /// From now on every agent decides at every step: the trigger is not consulted (no head is
    /// run, no random number drawn) and the action policy acts at every step, as in `always`.
    /// What an evaluation of a trained trigger compares against (`etmapg eval --every-step`).
    /// Events count as the mode counts them, so a learned trigger's are penalised.
    pub fn decide_every_step(&mut self) {
        self.every_step = true;
    }

    /// The version of the trigger-path weights in use.
    pub fn policy_version(&self) -> u64 {
        self.policy_version
    }

    /// Installs pulled weights (the trigger path suffices) of `version`.
    pub fn set_weights(&mut self, version: u64, weights: &Weights) -> anyhow::Result<()> {
        self.model
            .load_weights(weights)
            .context("installing pulled weights")?;
        self.policy_version = version;
        Ok(())
    }

    /// The state the next [`RolloutWorker::collect`] starts from (the weights aside, which are
    /// pulled by version): a worker restored from it collects the same rollouts as this one.
    pub fn state(&self) -> WorkerState {
        WorkerState {
            envs: self.envs.state(),
            rng: self.rng.state(),
            held: self.held.clone(),
            held_value: self.held_value.clone(),
            event_obs: self.event_obs.clone(),
            since_event: self.since_event.clone(),
            board_obs: self.board_obs.clone(),
            episode_events: self.episode_events.clone(),
            env_return: self.env_return.clone(),
            penalised_events: self.penalised_events.clone(),
        }
    }

    /// Continues from `state`, which a worker of the same config and size returned.
    pub fn restore(&mut self, state: &WorkerState) -> anyhow::Result<()> {
        let sizes = [
            ("held", state.held.len(), self.held.len()),
            ("held_value", state.held_value.len(), self.held_value.len()),
            ("event_obs", state.event_obs.len(), self.event_obs.len()),
            (
                "since_event",
                state.since_event.len(),
                self.since_event.len(),
            ),
            ("board_obs", state.board_obs.len(), self.board_obs.len()),
            (
                "episode_events",
                state.episode_events.len(),
                self.episode_events.len(),
            ),
            ("env_return", state.env_return.len(), self.env_return.len()),
            (
                "penalised_events",
                state.penalised_events.len(),
                self.penalised_events.len(),
            ),
        ];
        if let Some((name, stored, own)) = sizes.iter().find(|(_, stored, own)| stored != own) {
            anyhow::bail!(
                "the stored worker state's {name} has {stored} values, this worker's {own} \
                 (another size, trigger mode or kind of actions)"
            );
        }
        let n_actions = self.env_spec.actions.discrete_n() as u32;
        anyhow::ensure!(
            state.held.iter().flatten().all(|&a| a < n_actions)
                && state.held_value.iter().all(|v| v.is_finite()),
            "a stored held action is out of range 0..{n_actions} (or not finite)"
        );
        self.envs.restore(&state.envs).context("the environments")?;
        self.rng = Rng::from_state(state.rng);
        self.held.clone_from(&state.held);
        self.held_value.clone_from(&state.held_value);
        self.event_obs.clone_from(&state.event_obs);
        self.since_event.clone_from(&state.since_event);
        self.board_obs.clone_from(&state.board_obs);
        self.episode_events.clone_from(&state.episode_events);
        self.env_return.clone_from(&state.env_return);
        self.penalised_events.clone_from(&state.penalised_events);
        Ok(())
    }

    /// Steps every instance `steps` times, asking `policy` for the actions of triggered agents.
    pub fn collect(
        &mut self,
        steps: usize,
        policy: &mut dyn PolicyClient,
    ) -> anyhow::Result<Rollout> {
        let EnvSpec {
            n_agents, obs_dim, ..
        } = self.env_spec;
        let num_envs = self.envs.num_envs();
        let agents = num_envs * n_agents;
        let space = self.env_spec.actions;
        let action_dim = space.continuous_dim();
        let mut rollout = Rollout {
            steps,
            num_envs,
            n_agents,
            obs_dim,
            action_dim,
            ..Rollout::default()
        };
        let samples = steps * agents;
        rollout.obs.reserve(samples * obs_dim);
        rollout.event_obs.reserve(samples * obs_dim);
        // Per-step scratch, allocated once per rollout.
        let mut event = vec![false; agents];
        let mut forced = vec![false; agents];
        let mut trigger_logp = vec![0f32; agents];
        let mut action_logp = vec![0f32; agents];
        let mut obs = vec![0f32; agents * obs_dim];
        let mut episode_step = vec![0usize; num_envs];
        for t in 0..steps {
            obs.copy_from_slice(self.envs.obs());
            episode_step.copy_from_slice(self.envs.episode_steps());
            for (a, f) in forced.iter_mut().enumerate() {
                let env = a / n_agents;
                *f = episode_step[env] == 0 || env < self.every_step_instances;
            }
            for a in 0..agents {
                if forced[a] {
                    self.event_obs[a * obs_dim..(a + 1) * obs_dim]
                        .copy_from_slice(&obs[a * obs_dim..(a + 1) * obs_dim]);
                }
            }
            self.decide_triggers(&obs, &forced, &mut event, &mut trigger_logp)?;

            rollout.obs.extend_from_slice(&obs);
            rollout.event_obs.extend_from_slice(&self.event_obs);
            rollout.held.extend_from_slice(&self.held);
            rollout.held_value.extend_from_slice(&self.held_value);
            rollout.since_event.extend_from_slice(&self.since_event);
            rollout.event.extend_from_slice(&event);
            rollout.forced.extend_from_slice(&forced);
            rollout.trigger_logp.extend_from_slice(&trigger_logp);

            self.request.clear();
            for a in (0..agents).filter(|&a| event[a]) {
                self.request.envs.push((a / n_agents) as u32);
                self.request.agents.push((a % n_agents) as u32);
                self.request
                    .obs
                    .extend_from_slice(&obs[a * obs_dim..(a + 1) * obs_dim]);
            }
            action_logp.fill(0.0);
            let mut version = self.policy_version;
            if !self.request.is_empty() {
                let response = policy
                    .act(&self.request)
                    .context("asking the policy server for actions")?;
                let answered = if action_dim == 0 {
                    response.actions.len() == self.request.len() && response.values.is_empty()
                } else {
                    response.values.len() == self.request.len() * action_dim
                        && response.actions.is_empty()
                };
                anyhow::ensure!(
                    answered && response.logps.len() == self.request.len(),
                    "the policy server answered {} actions ({} values) for {} agents",
                    response.actions.len(),
                    response.values.len(),
                    self.request.len()
                );
                rollout.act_requests += 1;
                rollout.act_bytes_up += self.request.payload_bytes();
                rollout.act_bytes_down += response.payload_bytes();
                version = response.policy_version;
                for (entry, &logp) in response.logps.iter().enumerate() {
                    let a = self.request.envs[entry] as usize * n_agents
                        + self.request.agents[entry] as usize;
                    if action_dim == 0 {
                        let action = response.actions[entry];
                        anyhow::ensure!(
                            (action as usize) < space.discrete_n(),
                            "action {action} out of range"
                        );
                        self.held[a] = Some(action);
                    } else {
                        let values = &response.values[entry * action_dim..(entry + 1) * action_dim];
                        anyhow::ensure!(
                            values.iter().all(|v| v.is_finite()),
                            "a non-finite action value"
                        );
                        self.held_value[a * action_dim..(a + 1) * action_dim]
                            .copy_from_slice(values);
                    }
                    action_logp[a] = logp;
                    if !self.board_obs.is_empty() {
                        self.board_obs[a * obs_dim..(a + 1) * obs_dim]
                            .copy_from_slice(&obs[a * obs_dim..(a + 1) * obs_dim]);
                    }
                }
            }
            for (applied, held) in self.actions.iter_mut().zip(&self.held) {
                *applied =
                    held.expect("every agent has acted by the end of its episode's first step");
            }
            for (applied, &held) in self.action_values.iter_mut().zip(&self.held_value) {
                *applied = space.to_env(held);
            }
            rollout.action.extend_from_slice(&self.actions);
            rollout.action_value.extend_from_slice(&self.held_value);
            rollout.action_logp.extend_from_slice(&action_logp);
            rollout.board_obs.extend_from_slice(&self.board_obs);
            rollout.policy_version.push(version);

            self.envs.step(match space {
                ActionSpace::Discrete { .. } => Actions::Discrete(&self.actions),
                ActionSpace::Continuous { .. } => Actions::Continuous(&self.action_values),
            });
            self.record_step(t, &episode_step, &obs, &event, &forced, &mut rollout);
        }
        rollout.next = AgentsState {
            step: steps,
            env: 0,
            obs: self.envs.obs().to_vec(),
            held: self.held.clone(),
            held_value: self.held_value.clone(),
            since_event: self.since_event.clone(),
        };
        Ok(rollout)
    }

    /// Sets `event` (and the trigger log-probabilities) for every agent.
    fn decide_triggers(
        &mut self,
        obs: &[f32],
        forced: &[bool],
        event: &mut [bool],
        trigger_logp: &mut [f32],
    ) -> anyhow::Result<()> {
        let obs_dim = self.env_spec.obs_dim;
        trigger_logp.fill(0.0);
        if self.every_step {
            event.fill(true);
            return Ok(());
        }
        match self.mode {
            TriggerMode::Always => event.fill(true),
            TriggerMode::Threshold => {
                for (a, e) in event.iter_mut().enumerate() {
                    let range = a * obs_dim..(a + 1) * obs_dim;
                    let error: f32 = obs[range.clone()]
                        .iter()
                        .zip(&self.event_obs[range])
                        .map(|(o, p)| (o - p) * (o - p))
                        .sum::<f32>()
                        .sqrt();
                    *e = forced[a] || error > self.threshold;
                }
            }
            TriggerMode::Learned | TriggerMode::Attention => {
                let logits = self.trigger_logits(obs)?;
                let floor = self.model.spec().fire_floor;
                for (a, e) in event.iter_mut().enumerate() {
                    if forced[a] {
                        *e = true;
                    } else {
                        let (fired, logp) = bernoulli_logit(logits[a], floor, &mut self.rng);
                        *e = fired;
                        trigger_logp[a] = logp;
                    }
                }
            }
        }
        Ok(())
    }

    /// The trigger head's logits for every agent, in one batched forward pass.
    fn trigger_logits(&self, obs: &[f32]) -> anyhow::Result<Vec<f32>> {
        let spec = self.model.spec();
        let (n_agents, obs_dim) = (self.env_spec.n_agents, self.env_spec.obs_dim);
        let agents = self.since_event.len();
        let mut actor_in = Vec::with_capacity(agents * spec.actor_in());
        let mut trigger_in = Vec::with_capacity(agents * spec.trigger_in());
        for a in 0..agents {
            let range = a * obs_dim..(a + 1) * obs_dim;
            spec.push_actor_input(&mut actor_in, &obs[range.clone()], a % n_agents);
            spec.push_trigger_input(
                &mut trigger_in,
                &obs[range.clone()],
                &self.event_obs[range],
                self.held_of(a),
                self.since_event[a],
            );
        }
        let actor_in = Tensor::from_vec(actor_in, (agents, spec.actor_in()), &Device::Cpu)?;
        let trigger_in = Tensor::from_vec(trigger_in, (agents, spec.trigger_in()), &Device::Cpu)?;
        let features = self.model.encode(&actor_in)?;
        Ok(self
            .model
            .trigger_logits(&features, &trigger_in)?
            .to_vec1::<f32>()?)
    }

    /// Agent `a`'s held action.
    fn held_of(&self, a: usize) -> Held<'_> {
        held_at(&self.held, &self.held_value, self.since_event.len(), a)
    }

    /// Books the step's rewards and advances every agent's trigger state and episode;
    /// `episode_step` is each instance's step into its episode before this step.
    fn record_step(
        &mut self,
        t: usize,
        episode_step: &[usize],
        obs: &[f32],
        event: &[bool],
        forced: &[bool],
        rollout: &mut Rollout,
    ) {
        let EnvSpec {
            n_agents, obs_dim, ..
        } = self.env_spec;
        let action_dim = self.env_spec.actions.continuous_dim();
        for (a, &reward) in self.envs.rewards().iter().enumerate() {
            let reward = reward as f32;
            rollout.reward.push(reward);
            self.env_return[a] += f64::from(reward);
            if self.mode.penalises(event[a], forced[a]) {
                self.penalised_events[a] += 1.0;
            }
            if event[a] {
                if !forced[a] {
                    rollout.inter_event_steps.push(self.since_event[a]);
                }
                self.event_obs[a * obs_dim..(a + 1) * obs_dim]
                    .copy_from_slice(&obs[a * obs_dim..(a + 1) * obs_dim]);
                self.since_event[a] = 1;
            } else {
                self.since_event[a] += 1;
            }
        }
        for (env, &episode_step) in episode_step.iter().enumerate() {
            let range = env * n_agents..(env + 1) * n_agents;
            self.episode_events[env] += event[range.clone()].iter().filter(|&&e| e).count() as u32;
            let truncated = self.envs.truncated()[env];
            rollout.truncated.push(truncated);
            rollout.episode_step.push(episode_step as u32);
            if !truncated {
                continue;
            }
            let length = episode_step as u32 + 1;
            let mean = |values: &[f64]| values.iter().sum::<f64>() / n_agents as f64;
            rollout.episodes.push(EpisodeStats {
                env_return: mean(&self.env_return[range.clone()]),
                penalised_events: mean(&self.penalised_events[range.clone()]),
                trigger_rate: f64::from(self.episode_events[env])
                    / f64::from(length * n_agents as u32),
                length,
            });
            rollout.finals.push(AgentsState {
                step: t,
                env,
                obs: self.envs.final_obs()
                    [env * n_agents * obs_dim..(env + 1) * n_agents * obs_dim]
                    .to_vec(),
                held: self.held.get(range.clone()).unwrap_or_default().to_vec(),
                held_value: self.held_value[range.start * action_dim..range.end * action_dim]
                    .to_vec(),
                since_event: self.since_event[range.clone()].to_vec(),
            });
            self.episode_events[env] = 0;
            self.env_return[range.clone()].fill(0.0);
            self.penalised_events[range.clone()].fill(0.0);
            if let Some(held) = self.held.get_mut(range.clone()) {
                held.fill(None);
            }
            self.held_value[range.start * action_dim..range.end * action_dim].fill(0.0);
            self.since_event[range].fill(0);
        }
    }
}
