//! What actors record and send to the learner: a rollout of `steps` consecutive steps of
//! `num_envs` instances of `n_agents` agents, time-major and flat (`[t][env][agent]`), with the
//! raw quantities the learner needs to rebuild every network input with the current parameters.

use crate::error::FieldError;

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
}

impl Width {
    /// The values one step holds; `boards` says whether a [`Width::Board`] array is present.
    pub fn per_step(self, num_envs: usize, n_agents: usize, obs_dim: usize, boards: bool) -> usize {
        match self {
            Width::Obs => num_envs * n_agents * obs_dim,
            Width::Agent => num_envs * n_agents,
            Width::Instance => num_envs,
            Width::Board if boards => num_envs * n_agents * obs_dim,
            Width::Board => 0,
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
            /// Held action before the decision (`None` at the first step of an episode).
            held: Option<u32>, Agent;
            /// Steps since the last event, before the decision (0 at the first step of an
            /// episode).
            since_event: u32, Agent;
            /// Whether the agent decided again at this step (forced events included).
            event: bool, Agent;
            /// Whether the event was forced (first step of an episode).
            forced: bool, Agent;
            /// The action applied: the new one at events, the held one otherwise.
            action: u32, Agent;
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
    pub n_actions: usize,
    /// The episode length: every `episode_step` is below it.
    pub max_steps: usize,
    /// AET: whether `board_obs` must be present.
    pub boards: bool,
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
        let num_envs = parts.iter().map(|p| p.num_envs).sum();
        let mut out = Rollout {
            steps,
            num_envs,
            n_agents,
            obs_dim,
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
    /// `(-inf, 0]`, actions in range, finals at valid steps and instances. The error names the
    /// first offending field.
    pub fn validate(&self, shape: &RolloutShape) -> Result<(), FieldError> {
        let RolloutShape {
            steps,
            num_envs,
            n_agents,
            obs_dim,
            n_actions,
            max_steps,
            boards,
        } = *shape;
        let dims = [
            ("steps", self.steps, steps),
            ("num_envs", self.num_envs, num_envs),
            ("n_agents", self.n_agents, n_agents),
            ("obs_dim", self.obs_dim, obs_dim),
        ];
        for (name, got, want) in dims {
            if got != want {
                return Err(FieldError::new(name, format!("expected {want}, got {got}")));
            }
        }
        let step_arrays = self.step_arrays().into_iter().map(|(name, got, width)| {
            (
                name,
                got,
                steps * width.per_step(num_envs, n_agents, obs_dim, boards),
            )
        });
        let lengths = step_arrays.chain([
            ("policy_version", self.policy_version.len(), steps),
            (
                "next.obs",
                self.next.obs.len(),
                num_envs * n_agents * obs_dim,
            ),
            ("next.held", self.next.held.len(), num_envs * n_agents),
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
        ];
        for (name, values) in finite {
            if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                return Err(FieldError::new(format!("{name}[{i}]"), "not finite"));
            }
        }
        for (name, values) in [
            ("trigger_logp", &self.trigger_logp),
            ("action_logp", &self.action_logp),
        ] {
            if let Some(i) = values.iter().position(|v| !v.is_finite() || *v > 0.0) {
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
                || f.held.len() != n_agents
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
