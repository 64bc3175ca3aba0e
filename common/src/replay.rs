//! Episode replay: runs one episode of an environment from a given state and a given list of
//! joint actions, recording every observation, reward and physical state. It is what
//! `etmapg replay` prints and how the environments are checked against their references.
//!
//! The input document (JSON) is `{"env", "params", "state", "actions", "seed"}`: `params` takes the
//! environment's parameters by their config names (omitted ones default), `state` is
//! environment-specific (`agent_pos`, `agent_vel`, `landmark_pos` and for `simple_reference`
//! `goals` for the particle environments, `x` for `single_integrator`, `{}` for `matrix_game`),
//! `actions` holds one list of per-agent actions per step (an index, or with continuous actions
//! a list of the action's values, which the environment clips), and the optional `seed` (default 0)
//! seeds the only random part, the integrators' perturbation. Every invalid input is a
//! [`FieldError`] naming the offending field.

use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

use crate::env::simple_reference::{
    N_AGENTS as REFERENCE_AGENTS, N_LANDMARKS as REFERENCE_LANDMARKS,
};
use crate::env::{ActionSpace, Actions, Env, EnvConfig, Snapshot};
use crate::error::{FieldError, from_json_value};
use crate::rng::Rng;

/// The replay document.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReplayInput {
    /// The environment's name.
    pub env: String,
    /// The environment's parameters.
    #[serde(default)]
    pub params: Map<String, Value>,
    /// The initial state.
    pub state: Value,
    /// `actions[k][i]`: agent i's action at step k.
    pub actions: Vec<Vec<ReplayAction>>,
    /// Seed of the environment's own randomness.
    #[serde(default)]
    pub seed: u64,
}

/// One agent's action in a replay document.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(untagged)]
pub enum ReplayAction {
    /// A discrete action's index.
    Index(i64),
    /// A continuous action's values.
    Values(Vec<f32>),
}

/// What a replay prints.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReplayOutput {
    /// Every agent's observation of the initial state.
    pub initial_obs: Vec<Vec<f32>>,
    /// One record per step.
    pub steps: Vec<ReplayStep>,
}

/// The outcome of one step.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReplayStep {
    pub obs: Vec<Vec<f32>>,
    pub rewards: Vec<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub agent_pos: Option<Vec<[f64; 2]>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub agent_vel: Option<Vec<[f64; 2]>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub x: Option<Vec<f64>>,
    pub truncated: bool,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SpreadState {
    agent_pos: Vec<[f64; 2]>,
    agent_vel: Option<Vec<[f64; 2]>>,
    landmark_pos: Vec<[f64; 2]>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ReferenceState {
    agent_pos: Vec<[f64; 2]>,
    agent_vel: Option<Vec<[f64; 2]>>,
    landmark_pos: Vec<[f64; 2]>,
    goals: Vec<i64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct IntegratorState {
    x: Vec<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct NoState {}

/// Checks every action against the environment's action space (an index in range, or a list of
/// the space's length of finite values) and flattens them, step after step: the indices of
/// discrete actions, the values of continuous ones (the other list stays empty).
fn joint_actions(
    actions: &[Vec<ReplayAction>],
    n_agents: usize,
    space: ActionSpace,
) -> Result<(Vec<u32>, Vec<f32>), FieldError> {
    let mut indices = Vec::new();
    let mut values = Vec::new();
    for (k, step_actions) in actions.iter().enumerate() {
        if step_actions.len() != n_agents {
            return Err(FieldError::new(
                format!("actions[{k}]"),
                format!(
                    "expected {n_agents} actions (one per agent), got {}",
                    step_actions.len()
                ),
            ));
        }
        for (i, action) in step_actions.iter().enumerate() {
            let field = format!("actions[{k}][{i}]");
            match (space, action) {
                (ActionSpace::Discrete { n }, ReplayAction::Index(a)) => {
                    if *a < 0 || *a >= n as i64 {
                        return Err(FieldError::new(
                            field,
                            format!("action {a} is out of range 0..{n}"),
                        ));
                    }
                    indices.push(*a as u32);
                }
                (ActionSpace::Continuous { dim, .. }, ReplayAction::Values(v)) => {
                    if v.len() != dim || v.iter().any(|x| !x.is_finite()) {
                        return Err(FieldError::new(
                            field,
                            format!("expected {dim} finite values, got {v:?}"),
                        ));
                    }
                    values.extend_from_slice(v);
                }
                (ActionSpace::Discrete { n }, ReplayAction::Values(_)) => {
                    return Err(FieldError::new(
                        field,
                        format!("the environment's actions are discrete: an index in 0..{n}"),
                    ));
                }
                (ActionSpace::Continuous { dim, .. }, ReplayAction::Index(_)) => {
                    return Err(FieldError::new(
                        field,
                        format!("the environment's actions are continuous: a list of {dim} values"),
                    ));
                }
            }
        }
    }
    Ok((indices, values))
}

/// Parses a replay document and runs it.
pub fn replay_json(text: &str) -> Result<ReplayOutput, FieldError> {
    if !text.trim_start().starts_with('{') {
        return Err(FieldError::new(
            "",
            "the replay document must be a JSON object",
        ));
    }
    let mut deserializer = serde_json::Deserializer::from_str(text);
    let input: ReplayInput =
        serde_path_to_error::deserialize(&mut deserializer).map_err(|err| {
            let path = err.path().to_string();
            let field = if path == "." { String::new() } else { path };
            let inner = err.into_inner();
            if inner.is_syntax() || inner.is_eof() {
                FieldError::new(field, format!("malformed JSON: {inner}"))
            } else {
                FieldError::new(field, inner.to_string())
            }
        })?;
    deserializer
        .end()
        .map_err(|err| FieldError::new("", format!("malformed JSON: {err}")))?;
    replay(input)
}

/// Runs a parsed replay document.
pub fn replay(input: ReplayInput) -> Result<ReplayOutput, FieldError> {
    let config = EnvConfig::from_parts(&input.env, input.params).map_err(|err| {
        if err.field == "name" {
            FieldError::new("env", err.message)
        } else {
            err.under("params")
        }
    })?;
    let mut env = initial_env(&config, input.state).map_err(|err| err.under("state"))?;
    let spec = env.spec().clone();

    if input.actions.len() > spec.max_steps {
        return Err(FieldError::new(
            "actions",
            format!(
                "{} steps exceed the episode length ({} steps, params.max_cycles)",
                input.actions.len(),
                spec.max_steps
            ),
        ));
    }
    let (indices, values) = joint_actions(&input.actions, spec.n_agents, spec.actions)?;
    let per_agent = |flat: &[f32]| {
        flat.chunks_exact(spec.obs_dim)
            .map(<[f32]>::to_vec)
            .collect()
    };
    let mut obs = vec![0f32; spec.n_agents * spec.obs_dim];
    let mut rewards = vec![0f64; spec.n_agents];
    env.write_obs(&mut obs);
    let initial_obs = per_agent(&obs);
    let mut rng = Rng::new(input.seed);
    let n_steps = input.actions.len();
    let mut steps = Vec::with_capacity(n_steps);
    for k in 0..n_steps {
        let actions = match spec.actions {
            ActionSpace::Discrete { .. } => {
                Actions::Discrete(&indices[k * spec.n_agents..(k + 1) * spec.n_agents])
            }
            ActionSpace::Continuous { dim, .. } => {
                let per_step = spec.n_agents * dim;
                Actions::Continuous(&values[k * per_step..(k + 1) * per_step])
            }
        };
        env.step(actions, &mut rng, &mut obs, &mut rewards);
        // The replayed episode starts at step 0, so the time limit falls as in a vectorised run.
        let truncated = k + 1 == spec.max_steps;
        let (agent_pos, agent_vel, x) = match env.snapshot() {
            Snapshot::Particles {
                agent_pos,
                agent_vel,
            } => (Some(agent_pos), Some(agent_vel), None),
            Snapshot::Integrator { x } => (None, None, Some(x)),
            Snapshot::Stateless => (None, None, None),
        };
        let finite = obs.iter().all(|v| v.is_finite())
            && rewards.iter().all(|v| v.is_finite())
            && agent_pos
                .iter()
                .chain(&agent_vel)
                .flatten()
                .flatten()
                .all(|v| v.is_finite())
            && x.iter().flatten().all(|v| v.is_finite());
        if !finite {
            return Err(FieldError::new(
                "state",
                format!(
                    "the episode becomes non-finite at step {} (agents at the same position?)",
                    k + 1
                ),
            ));
        }
        steps.push(ReplayStep {
            obs: per_agent(&obs),
            rewards: rewards.clone(),
            agent_pos,
            agent_vel,
            x,
            truncated,
        });
    }
    Ok(ReplayOutput { initial_obs, steps })
}

/// An instance of the configured environment placed in the given initial state.
fn initial_env(config: &EnvConfig, state: Value) -> Result<Box<dyn Env>, FieldError> {
    match config {
        EnvConfig::SimpleSpread(c) => {
            let n_agents = c.n_agents;
            let s: SpreadState = from_json_value(state)?;
            let agent_vel = s.agent_vel.unwrap_or_else(|| vec![[0.0; 2]; n_agents]);
            check_points("agent_pos", &s.agent_pos, n_agents, "agents")?;
            check_points("agent_vel", &agent_vel, n_agents, "agents")?;
            check_points("landmark_pos", &s.landmark_pos, n_agents, "landmarks")?;
            let mut spread = c.build();
            spread.set_state(0, &s.agent_pos, &agent_vel, &s.landmark_pos);
            Ok(Box::new(spread))
        }
        EnvConfig::SimpleReference(c) => {
            let s: ReferenceState = from_json_value(state)?;
            let agent_vel = s
                .agent_vel
                .unwrap_or_else(|| vec![[0.0; 2]; REFERENCE_AGENTS]);
            check_points("agent_pos", &s.agent_pos, REFERENCE_AGENTS, "agents")?;
            check_points("agent_vel", &agent_vel, REFERENCE_AGENTS, "agents")?;
            check_points(
                "landmark_pos",
                &s.landmark_pos,
                REFERENCE_LANDMARKS,
                "landmarks",
            )?;
            if s.goals.len() != REFERENCE_AGENTS {
                return Err(FieldError::new(
                    "goals",
                    format!(
                        "expected {REFERENCE_AGENTS} goals (one per agent), got {}",
                        s.goals.len()
                    ),
                ));
            }
            let mut goals = [0usize; REFERENCE_AGENTS];
            for (i, &goal) in s.goals.iter().enumerate() {
                if goal < 0 || goal >= REFERENCE_LANDMARKS as i64 {
                    return Err(FieldError::new(
                        format!("goals[{i}]"),
                        format!("landmark {goal} is out of range 0..{REFERENCE_LANDMARKS}"),
                    ));
                }
                goals[i] = goal as usize;
            }
            let mut reference = c.build();
            reference.set_state(0, &s.agent_pos, &agent_vel, &s.landmark_pos, goals);
            Ok(Box::new(reference))
        }
        EnvConfig::SingleIntegrator(c) => {
            let n_agents = c.n_agents;
            let s: IntegratorState = from_json_value(state)?;
            if s.x.len() != n_agents {
                return Err(FieldError::new(
                    "x",
                    format!(
                        "expected {n_agents} values (one per agent), got {}",
                        s.x.len()
                    ),
                ));
            }
            if let Some(i) = s.x.iter().position(|v| !v.is_finite()) {
                return Err(FieldError::new(
                    format!("x[{i}]"),
                    "must be a finite number",
                ));
            }
            let mut chain = c.build();
            chain.set_state(&s.x);
            Ok(Box::new(chain))
        }
        EnvConfig::MatrixGame(c) => {
            let NoState {} = from_json_value(state)?;
            Ok(Box::new(c.build()))
        }
    }
}

fn check_points(
    field: &str,
    points: &[[f64; 2]],
    expected: usize,
    what: &str,
) -> Result<(), FieldError> {
    if points.len() != expected {
        return Err(FieldError::new(
            field,
            format!(
                "expected {expected} points (one per {}), got {}",
                what.trim_end_matches('s'),
                points.len()
            ),
        ));
    }
    for (i, point) in points.iter().enumerate() {
        if let Some(d) = point.iter().position(|v| !v.is_finite()) {
            return Err(FieldError::new(
                format!("{field}[{i}][{d}]"),
                "must be a finite number",
            ));
        }
    }
    Ok(())
}
