//! What actors record and send to the learner: a rollout of `steps` consecutive steps of
//! `num_envs` instances of `n_agents` agents, time-major and flat (`[t][env][agent]`), with the
//! raw quantities the learner needs to rebuild every network input with the current parameters.
//! A discrete action is an index (`action`, `held`); a continuous one `action_dim` values
//! (`action_value`, `held_value`), as sampled, before the clipping into the environment's range.

use crate::env::{ActionSpace, EnvSpec};
use crate::error::FieldError;

/// An agent's held action, as the trigger head and the critic read it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Held<'a> {
    /// A discrete action (none at the first step of an episode).
    Discrete(Option<u32>),
    /// A continuous action's values as sampled (zeros at the first step of an episode).
    Continuous(&'a [f32]),
}

/// How many values a per-step array of a rollout holds at each step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Width {
    /// An observation per agent: `num_envs * n_agents * obs_dim`.
    Obs,
    /// A value per agent: `num_envs * n_agents`.
    Agent,
    /// A value per instance: `num_envs`.
    Instance,
    /// AET's message board: like [`Width::Obs`] in the `attention` mode, and empty in the others.
    Board,
    /// A discrete action per agent: like [`Width::Agent`] with discrete actions, and empty with
    /// continuous ones.
    Discrete,
    /// A continuous action per agent, `num_envs * n_agents * action_dim` (empty with discrete
    /// actions, whose `action_dim` is 0).
    Continuous,
}

/// The sizes that fix every per-step array's width.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StepDims {
    pub num_envs: usize,
    pub n_agents: usize,
    pub obs_dim: usize,
    /// Values of a continuous action, 0 for discrete actions.
    pub action_dim: usize,
    /// Whether a [`Width::Board`] array is present.
    pub boards: bool,
}

impl Width {
    /// The values one step holds.
    pub fn per_step(self, dims: StepDims) -> usize {
        let agents = dims.num_envs * dims.n_agents;
        match self {
            Width::Obs => agents * dims.obs_dim,
            Width::Agent => agents,
            Width::Instance => dims.num_envs,
            Width::Board if dims.boards => agents * dims.obs_dim,
            Width::Board => 0,
            Width::Discrete if dims.action_dim == 0 => agents,
            Width::Discrete => 0,
            Width::Continuous => agents * dims.action_dim,
        }
    }
}

/// Calls `$callback!` with the rollout's per-step arrays, the one list of them: each with its
/// doc, name, element type and [`Width`], time-major and flat (`[t][env][agent]...`). The
/// [`Rollout`] struct, its joining and validation here, and the wire conversions in the proto
/// crate are all made from it, so an array added here reaches every one of them (and a
/// `RolloutPart` without it does not build).
#[macro_export]
macro_rules! with_step_arrays {
    ($callback:ident) => {
        $callback! {
            /// Observation before the step's decision, `[t][env][agent][obs_dim]`.
            obs: f32, Obs;
            /// Observation at the agent's last event before this step (equal to `obs` at forced
            /// events).
            event_obs: f32, Obs;
            /// Held discrete action before the decision (`None` at the first step of an
            /// episode).
            held: Option<u32>, Discrete;
            /// Held continuous action before the decision, `[t][env][agent][action_dim]` (zeros
            /// at the first step of an episode).
            held_value: f32, Continuous;
            /// Steps since the last event, before the decision (0 at the first step of an
            /// episode).
            since_event: u32, Agent;
            /// Whether the agent decided again at this step (forced events included).
            event: bool, Agent;
            /// Whether the event was forced (first step of an episode).
            forced: bool, Agent;
            /// The discrete action applied: the new one at events, the held one otherwise.
            action: u32, Discrete;
            /// The continuous action applied, as sampled, `[t][env][agent][action_dim]`.
            action_value: f32, Continuous;
            /// Behaviour log-probability of the trigger decision (0 where none was sampled).
            trigger_logp: f32, Agent;
            /// Behaviour log-probability of the new action (0 where there was no event).
            action_logp: f32, Agent;
            /// Environment reward (no penalty).
            reward: f32, Agent;
            /// Per `[t][env]`: whether the episode was truncated by this step.
            truncated: bool, Instance;
            /// Per `[t][env]`: the step's index in its episode (0 at the first step).
            episode_step: u32, Instance;
            /// AET: the observation each board entry came from, after the step's events,
            /// `[t][env][agent][obs_dim]`; empty in other modes.
            board_obs: f32, Board;
        }
    };
}

macro_rules! rollout_struct {
    ($( $(#[doc = $doc:literal])* $name:ident: $ty:ty, $width:ident; )*) => {
        /// A rollout chunk.
        #[derive(Debug, Clone, Default, PartialEq)]
        pub struct Rollout {
            pub steps: usize,
            pub num_envs: usize,
            pub n_agents: usize,
            pub obs_dim: usize,
            /// Values of a continuous action, 0 for discrete actions.
            pub action_dim: usize,
            $( $(#[doc = $doc])* pub $name: Vec<$ty>, )*
            /// Policy version of each step's decisions, `[t]`.
            pub policy_version: Vec<u64>,
            /// The state after each truncating step, for bootstrapping.
            pub finals: Vec<AgentsState>,
            /// The state after the last step, for bootstrapping.
            pub next: AgentsState,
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

        impl Rollout {
            /// Every per-step array's name, length and width.
            pub fn step_arrays(&self) -> Vec<(&'static str, usize, Width)> {
                vec![$((stringify!($name), self.$name.len(), Width::$width)),*]
            }

            /// Joins the per-step arrays of `parts` along the instance axis, step by step.
            fn join_step_arrays(&mut self, parts: &[Rollout]) {
                fn join<T: Clone>(
                    parts: &[Rollout],
                    steps: usize,
                    field: fn(&Rollout) -> &[T],
                ) -> Vec<T> {
                    let mut out = Vec::with_capacity(parts.iter().map(|p| field(p).len()).sum());
                    for t in 0..steps {
                        for part in parts {
                            let values = field(part);
                            let per_step = values.len() / steps;
                            out.extend_from_slice(&values[t * per_step..(t + 1) * per_step]);
                        }
                    }
                    out
                }
                $( self.$name = join(parts, self.steps, |p| &p.$name); )*
            }
        }
    };
}

with_step_arrays!(rollout_struct);

/// What the critic needs of every agent of one instance at a point in time.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct AgentsState {
    /// `[t]` of the step this state follows (for `finals`).
    pub step: usize,
    /// Instance index (for `finals`); for `next`, all instances are stored in order.
    pub env: usize,
    /// `[env][agent][obs_dim]` (one env for `finals`, all for `next`).
    pub obs: Vec<f32>,
    /// Held discrete action after the step (empty with continuous actions).
    pub held: Vec<Option<u32>>,
    /// Held continuous action after the step, `[agent][action_dim]` (empty with discrete ones).
    pub held_value: Vec<f32>,
    /// Steps since the last event, as of the next decision.
    pub since_event: Vec<u32>,
}

impl AgentsState {
    /// Agent `agent`'s held action.
    pub fn held_of(&self, agent: usize) -> Held<'_> {
        held_at(&self.held, &self.held_value, self.since_event.len(), agent)
    }
}

/// Entry `i` of parallel held arrays (an agent's held index, or its `values.len() / len` held
/// values): what a rollout, a bootstrap state and the worker each keep.
pub(crate) fn held_at<'a>(
    held: &[Option<u32>],
    values: &'a [f32],
    len: usize,
    i: usize,
) -> Held<'a> {
    if values.is_empty() {
        Held::Discrete(held[i])
    } else {
        let dim = values.len() / len;
        Held::Continuous(&values[i * dim..(i + 1) * dim])
    }
}

/// One finished episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeStats {
    /// Mean over agents of each agent's sum of environment reward.
    pub env_return: f64,
    /// Mean over agents of each agent's penalised events (`TriggerMode::penalises`).
    pub penalised_events: f64,
    /// Events / agent-steps in the episode, forced events included.
    pub trigger_rate: f64,
    pub length: u32,
}

impl EpisodeStats {
    /// The mean per-agent return with a penalty `psi` per penalised event: what the learner
    /// optimises when it applies `psi`.
    pub fn penalised_return(&self, psi: f64) -> f64 {
        self.env_return - psi * self.penalised_events
    }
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

    /// The sizes of the per-step arrays.
    pub fn step_dims(&self) -> StepDims {
        StepDims {
            num_envs: self.num_envs,
            n_agents: self.n_agents,
            obs_dim: self.obs_dim,
            action_dim: self.action_dim,
            boards: !self.board_obs.is_empty(),
        }
    }

    /// The index of the sample of agent `agent` of instance `env` at step `t`: samples are laid
    /// out `[t][env][agent]`.
    pub fn sample(&self, t: usize, env: usize, agent: usize) -> usize {
        (t * self.num_envs + env) * self.n_agents + agent
    }

    /// Sample `s`'s (`[t][env][agent]`) held action before its decision.
    pub fn held_of(&self, s: usize) -> Held<'_> {
        held_at(&self.held, &self.held_value, self.event.len(), s)
    }

    /// Sample `s`'s continuous action (empty with discrete actions).
    pub fn action_value_of(&self, s: usize) -> &[f32] {
        &self.action_value[s * self.action_dim..(s + 1) * self.action_dim]
    }

    /// Events (policy decisions) in the rollout, forced ones included.
    pub fn events(&self) -> usize {
        self.event.iter().filter(|&&e| e).count()
    }
}

/// The shape a rollout must have to be accepted from an actor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RolloutShape {
    pub steps: usize,
    pub num_envs: usize,
    pub n_agents: usize,
    pub obs_dim: usize,
    pub actions: ActionSpace,
    /// The episode length: every `episode_step` is below it.
    pub max_steps: usize,
    /// AET: whether `board_obs` must be present.
    pub boards: bool,
}

impl RolloutShape {
    /// Rollouts of `steps` steps of `num_envs` instances of the environment of `spec`, with the
    /// AET board or without.
    pub fn new(spec: &EnvSpec, steps: usize, num_envs: usize, boards: bool) -> Self {
        Self {
            steps,
            num_envs,
            n_agents: spec.n_agents,
            obs_dim: spec.obs_dim,
            actions: spec.actions,
            max_steps: spec.max_steps,
            boards,
        }
    }

    /// [`rollout_values`] of a rollout of this shape.
    pub fn values(&self) -> Option<usize> {
        rollout_values(
            self.steps,
            self.num_envs,
            self.n_agents,
            self.obs_dim,
            self.actions.continuous_dim(),
        )
    }
}

/// The values a whole rollout is counted as, what an upload is bounded by: steps x instances x
/// agents x the wider of an observation and a continuous action (at least one per agent-step);
/// `None` if the count overflows.
pub fn rollout_values(
    steps: usize,
    num_envs: usize,
    n_agents: usize,
    obs_dim: usize,
    action_dim: usize,
) -> Option<usize> {
    [steps, num_envs, n_agents, obs_dim.max(action_dim).max(1)]
        .iter()
        .try_fold(1usize, |n, &d| n.checked_mul(d))
}

impl Rollout {
    /// Joins rollouts of the same length along the instance axis: the instances of `parts[0]`
    /// first, then those of `parts[1]`, and so on. Each step's policy version is the oldest of
    /// the parts', so the batch's lag is the largest of theirs.
    pub fn concat_envs(mut parts: Vec<Rollout>) -> Rollout {
        if parts.len() == 1 {
            return parts.pop().expect("one part");
        }
        let first = &parts[0];
        let (steps, n_agents, obs_dim) = (first.steps, first.n_agents, first.obs_dim);
        let action_dim = first.action_dim;
        let num_envs = parts.iter().map(|p| p.num_envs).sum();
        let mut out = Rollout {
            steps,
            num_envs,
            n_agents,
            obs_dim,
            action_dim,
            ..Rollout::default()
        };
        out.join_step_arrays(&parts);
        out.policy_version = (0..steps)
            .map(|t| parts.iter().map(|p| p.policy_version[t]).min().unwrap_or(0))
            .collect();
        let mut offset = 0;
        for part in &parts {
            out.finals.extend(part.finals.iter().map(|f| AgentsState {
                env: f.env + offset,
                ..f.clone()
            }));
            out.next.obs.extend_from_slice(&part.next.obs);
            out.next.held.extend_from_slice(&part.next.held);
            out.next.held_value.extend_from_slice(&part.next.held_value);
            out.next
                .since_event
                .extend_from_slice(&part.next.since_event);
            out.episodes.extend_from_slice(&part.episodes);
            out.inter_event_steps
                .extend_from_slice(&part.inter_event_steps);
            out.act_requests += part.act_requests;
            out.act_bytes_up += part.act_bytes_up;
            out.act_bytes_down += part.act_bytes_down;
            offset += part.num_envs;
        }
        out.next.step = steps;
        out.finals.sort_by_key(|f| (f.step, f.env));
        out
    }

    /// Checks that the rollout has `shape` and holds only values an actor can produce: every
    /// array of the right length, finite observations and rewards, log-probabilities in
    /// `(-inf, 0]` (a continuous action's log-density only finite), actions in range (continuous
    /// ones finite), finals at valid steps and instances. The error names the first offending
    /// field.
    pub fn validate(&self, shape: &RolloutShape) -> Result<(), FieldError> {
        let RolloutShape {
            steps,
            num_envs,
            n_agents,
            obs_dim,
            actions,
            max_steps,
            boards,
        } = *shape;
        let action_dim = actions.continuous_dim();
        let n_actions = actions.discrete_n();
        let dims = [
            ("steps", self.steps, steps),
            ("num_envs", self.num_envs, num_envs),
            ("n_agents", self.n_agents, n_agents),
            ("obs_dim", self.obs_dim, obs_dim),
            ("action_dim", self.action_dim, action_dim),
        ];
        for (name, got, want) in dims {
            if got != want {
                return Err(FieldError::new(name, format!("expected {want}, got {got}")));
            }
        }
        let step_dims = StepDims {
            num_envs,
            n_agents,
            obs_dim,
            action_dim,
            boards,
        };
        let step_arrays = self
            .step_arrays()
            .into_iter()
            .map(|(name, got, width)| (name, got, steps * width.per_step(step_dims)));
        // Held values per agent: one index, or `action_dim` values.
        let (held_per_agent, values_per_agent) = if action_dim == 0 {
            (1, 0)
        } else {
            (0, action_dim)
        };
        let agents = num_envs * n_agents;
        let lengths = step_arrays.chain([
            ("policy_version", self.policy_version.len(), steps),
            (
                "next.obs",
                self.next.obs.len(),
                num_envs * n_agents * obs_dim,
            ),
            ("next.held", self.next.held.len(), agents * held_per_agent),
            (
                "next.held_value",
                self.next.held_value.len(),
                agents * values_per_agent,
            ),
            (
                "next.since_event",
                self.next.since_event.len(),
                num_envs * n_agents,
            ),
        ]);
        for (name, got, want) in lengths {
            if got != want {
                return Err(FieldError::new(
                    name,
                    format!("expected {want} values, got {got}"),
                ));
            }
        }
        let finite = [
            ("obs", &self.obs),
            ("event_obs", &self.event_obs),
            ("board_obs", &self.board_obs),
            ("reward", &self.reward),
            ("next.obs", &self.next.obs),
            ("held_value", &self.held_value),
            ("action_value", &self.action_value),
            ("next.held_value", &self.next.held_value),
        ];
        for (name, values) in finite {
            if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                return Err(FieldError::new(format!("{name}[{i}]"), "not finite"));
            }
        }
        // A density can exceed 1: a continuous action's log-density need only be finite.
        let action_logp_bound = if action_dim == 0 { 0.0 } else { f32::MAX };
        for (name, values, bound) in [
            ("trigger_logp", &self.trigger_logp, 0.0),
            ("action_logp", &self.action_logp, action_logp_bound),
        ] {
            if let Some(i) = values.iter().position(|v| !v.is_finite() || *v > bound) {
                return Err(FieldError::new(
                    format!("{name}[{i}]"),
                    "not a log-probability",
                ));
            }
        }
        if let Some(i) = self
            .episode_step
            .iter()
            .position(|&s| s as usize >= max_steps)
        {
            return Err(FieldError::new(
                format!("episode_step[{i}]"),
                format!("beyond the episode length {max_steps}"),
            ));
        }
        let action_ok = |a: &u32| (*a as usize) < n_actions;
        if let Some(i) = self.action.iter().position(|a| !action_ok(a)) {
            return Err(FieldError::new(
                format!("action[{i}]"),
                format!("out of range 0..{n_actions}"),
            ));
        }
        for (name, held) in [("held", &self.held), ("next.held", &self.next.held)] {
            if let Some(i) = held.iter().position(|h| h.is_some_and(|a| !action_ok(&a))) {
                return Err(FieldError::new(
                    format!("{name}[{i}]"),
                    format!("out of range 0..{n_actions}"),
                ));
            }
        }
        if let Some(i) = self
            .forced
            .iter()
            .zip(&self.event)
            .position(|(f, e)| *f && !e)
        {
            return Err(FieldError::new(
                format!("forced[{i}]"),
                "a forced step must be an event",
            ));
        }
        for (i, f) in self.finals.iter().enumerate() {
            if f.step >= steps || f.env >= num_envs {
                return Err(FieldError::new(
                    format!("finals[{i}]"),
                    "step or instance out of range",
                ));
            }
            if f.obs.len() != n_agents * obs_dim
                || f.held.len() != n_agents * held_per_agent
                || f.held_value.len() != n_agents * values_per_agent
                || f.held_value.iter().any(|v| !v.is_finite())
                || f.since_event.len() != n_agents
                || f.obs.iter().any(|v| !v.is_finite())
            {
                return Err(FieldError::new(format!("finals[{i}]"), "malformed state"));
            }
            if !self.truncated[f.step * num_envs + f.env] {
                return Err(FieldError::new(
                    format!("finals[{i}]"),
                    "its step did not truncate",
                ));
            }
        }
        let truncations = self.truncated.iter().filter(|&&t| t).count();
        if self.finals.len() != truncations {
            return Err(FieldError::new(
                "finals",
                format!("{} states for {truncations} truncations", self.finals.len()),
            ));
        }
        for (i, e) in self.episodes.iter().enumerate() {
            if !(e.env_return.is_finite()
                && e.penalised_events.is_finite()
                && e.trigger_rate.is_finite())
            {
                return Err(FieldError::new(format!("episodes[{i}]"), "not finite"));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A rollout whose every value names its place: obs = 1000 t + 100 env + 10 agent + k.
    fn tagged(steps: usize, num_envs: usize, tag: u64) -> Rollout {
        let (n, d) = (2, 2);
        let mut r = Rollout {
            steps,
            num_envs,
            n_agents: n,
            obs_dim: d,
            ..Rollout::default()
        };
        for t in 0..steps {
            for env in 0..num_envs {
                for agent in 0..n {
                    for k in 0..d {
                        r.obs.push((1000 * t + 100 * env + 10 * agent + k) as f32);
                    }
                    r.action.push((tag * 100 + (env * n + agent) as u64) as u32);
                }
                r.truncated.push(t == 1 && env == 0);
                r.episode_step
                    .push((100 * tag) as u32 + (10 * t + env) as u32);
            }
            r.policy_version.push(tag + t as u64);
        }
        r.finals.push(AgentsState {
            step: 1,
            env: 0,
            ..AgentsState::default()
        });
        r.act_requests = tag;
        r
    }

    #[test]
    fn concat_envs_interleaves_instances_step_by_step() {
        let joined = Rollout::concat_envs(vec![tagged(3, 1, 1), tagged(3, 2, 5)]);
        assert_eq!(joined.num_envs, 3);
        // Step 1: instance 0 of the first, then instances 0 and 1 of the second.
        let step1: Vec<u32> = joined.action[6..12].to_vec();
        assert_eq!(step1, vec![100, 101, 500, 501, 502, 503]);
        assert_eq!(joined.obs[12..14], [1000.0, 1001.0]);
        assert_eq!(joined.obs[16..18], [1000.0, 1001.0]);
        assert_eq!(joined.obs[20..22], [1100.0, 1101.0]);
        assert_eq!(
            joined.truncated,
            vec![false, false, false, true, true, false, false, false, false]
        );
        assert_eq!(
            joined.episode_step,
            vec![100, 500, 501, 110, 510, 511, 120, 520, 521]
        );
        // The second part's final moves to instance 1; the oldest version wins.
        let finals: Vec<(usize, usize)> = joined.finals.iter().map(|f| (f.step, f.env)).collect();
        assert_eq!(finals, vec![(1, 0), (1, 1)]);
        assert_eq!(joined.policy_version, vec![1, 2, 3]);
        assert_eq!(joined.act_requests, 6);
    }
}
