//! What actors record and send to the learner: a rollout of `steps` consecutive steps of
//! `num_envs` instances of `n_agents` agents, time-major and flat (`[t][env][agent]`), with the
//! raw quantities the learner needs to rebuild every network input with the current parameters.

/// A rollout chunk.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Rollout {
    pub steps: usize,
    pub num_envs: usize,
    pub n_agents: usize,
    pub obs_dim: usize,
    /// Observation before the step's decision, `[t][env][agent][obs_dim]`.
    pub obs: Vec<f32>,
    /// Observation at the agent's last event before this step (equal to `obs` at forced events).
    pub event_obs: Vec<f32>,
    /// Held action before the decision (`None` at the first step of an episode).
    pub held: Vec<Option<u32>>,
    /// Steps since the last event, before the decision (0 at the first step of an episode).
    pub since_event: Vec<u32>,
    /// Whether the agent decided again at this step (forced events included).
    pub event: Vec<bool>,
    /// Whether the event was forced (first step of an episode).
    pub forced: Vec<bool>,
    /// The action applied: the new one at events, the held one otherwise.
    pub action: Vec<u32>,
    /// Behaviour log-probability of the trigger decision (0 where none was sampled).
    pub trigger_logp: Vec<f32>,
    /// Behaviour log-probability of the new action (0 where there was no event).
    pub action_logp: Vec<f32>,
    /// Environment reward (no penalty).
    pub reward: Vec<f32>,
    /// Per `[t][env]`: whether the episode was truncated by this step.
    pub truncated: Vec<bool>,
    /// The state after each truncating step, for bootstrapping.
    pub finals: Vec<AgentsState>,
    /// The state after the last step, for bootstrapping.
    pub next: AgentsState,
    /// AET: the observation each board entry came from, after the step's events,
    /// `[t][env][agent][obs_dim]`; empty in other modes.
    pub board_obs: Vec<f32>,
    /// Policy version of each step's decisions, `[t]`.
    pub policy_version: Vec<u64>,
    /// Episodes that ended within the rollout.
    pub episodes: Vec<EpisodeStats>,
    /// Gaps between consecutive events of an agent within an episode, in steps.
    pub inter_event_steps: Vec<u32>,
    /// Act requests sent (one per actor step with at least one event).
    pub act_requests: u64,
    /// Payload bytes of those requests and of their responses.
    pub act_bytes_up: u64,
    pub act_bytes_down: u64,
}

/// What the critic needs of every agent of one instance at a point in time.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct AgentsState {
    /// `[t]` of the step this state follows (for `finals`).
    pub step: usize,
    /// Instance index (for `finals`); for `next`, all instances are stored in order.
    pub env: usize,
    /// `[env][agent][obs_dim]` (one env for `finals`, all for `next`).
    pub obs: Vec<f32>,
    /// Held action after the step.
    pub held: Vec<Option<u32>>,
    /// Steps since the last event, as of the next decision.
    pub since_event: Vec<u32>,
}

/// One finished episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeStats {
    /// Mean over agents of each agent's sum of environment reward.
    pub env_return: f64,
    /// The same with the trigger penalty subtracted.
    pub penalised_return: f64,
    /// Events / agent-steps in the episode, forced events included.
    pub trigger_rate: f64,
    pub length: u32,
}

impl Rollout {
    /// Agent-steps in the rollout.
    pub fn agent_steps(&self) -> usize {
        self.steps * self.num_envs * self.n_agents
    }

    /// Environment steps in the rollout.
    pub fn env_steps(&self) -> usize {
        self.steps * self.num_envs
    }

    /// Events (policy decisions) in the rollout, forced ones included.
    pub fn events(&self) -> usize {
        self.event.iter().filter(|&&e| e).count()
    }
}
