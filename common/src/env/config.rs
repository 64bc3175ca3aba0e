//! Environment configuration: which environment and its parameters, by the names of
//! the README's environment table. In a TOML experiment config it is the `[env]` table (`name = "simple_spread"`
//! plus parameters); in a replay document the `env` and `params` fields. Omitted parameters take
//! their defaults; an unknown environment or parameter, or an invalid value, is an error naming it.

use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

use super::matrix_game::MatrixGameConfig;
use super::mpe::ParticleLayout;
use super::simple_reference::SimpleReferenceConfig;
use super::simple_spread::SimpleSpreadConfig;
use super::single_integrator::SingleIntegratorConfig;
use super::{Env, EnvSpec};
use crate::error::{FieldError, from_json_value};

/// The names of the environments, as configs spell them.
pub const ENV_NAMES: [&str; 4] = [
    "single_integrator",
    "matrix_game",
    "simple_spread",
    "simple_reference",
];

/// An environment and its parameters.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "name", rename_all = "snake_case")]
pub enum EnvConfig {
    SingleIntegrator(SingleIntegratorConfig),
    MatrixGame(MatrixGameConfig),
    SimpleSpread(SimpleSpreadConfig),
    SimpleReference(SimpleReferenceConfig),
}

impl Default for EnvConfig {
    fn default() -> Self {
        EnvConfig::SimpleSpread(SimpleSpreadConfig::default())
    }
}

impl EnvConfig {
    /// Builds and validates the configuration of environment `name` from its parameters. Errors
    /// name the field: `name` for the environment, the parameter's own name otherwise.
    pub fn from_parts(name: &str, params: Map<String, Value>) -> Result<Self, FieldError> {
        if params.contains_key("name") {
            return Err(FieldError::new(
                "name",
                "the environment's name is not a parameter",
            ));
        }
        if name == "matrix_game" && params.contains_key("continuous_actions") {
            return Err(FieldError::new(
                "continuous_actions",
                "matrix_game's actions are discrete only (simple_spread, simple_reference and \
                 single_integrator have a continuous mode)",
            ));
        }
        let params = Value::Object(params);
        let config = match name {
            "single_integrator" => EnvConfig::SingleIntegrator(from_json_value(params)?),
            "matrix_game" => EnvConfig::MatrixGame(from_json_value(params)?),
            "simple_spread" => EnvConfig::SimpleSpread(from_json_value(params)?),
            "simple_reference" => EnvConfig::SimpleReference(from_json_value(params)?),
            other => {
                return Err(FieldError::new(
                    "name",
                    format!(
                        "unknown environment `{other}` (expected one of {})",
                        ENV_NAMES.join(", ")
                    ),
                ));
            }
        };
        config.validate()?;
        Ok(config)
    }

    /// The environment's name as configs spell it.
    pub fn name(&self) -> &'static str {
        match self {
            EnvConfig::SingleIntegrator(_) => "single_integrator",
            EnvConfig::MatrixGame(_) => "matrix_game",
            EnvConfig::SimpleSpread(_) => "simple_spread",
            EnvConfig::SimpleReference(_) => "simple_reference",
        }
    }

    /// Checks every parameter's range; the error names the parameter.
    pub fn validate(&self) -> Result<(), FieldError> {
        match self {
            EnvConfig::SingleIntegrator(c) => c.validate(),
            EnvConfig::MatrixGame(c) => c.validate(),
            EnvConfig::SimpleSpread(c) => c.validate(),
            EnvConfig::SimpleReference(c) => c.validate(),
        }
    }

    /// The shapes of the configured environment.
    pub fn spec(&self) -> EnvSpec {
        self.build().spec().clone()
    }

    /// For the particle tasks, the agents' and landmarks' positions in a joint observation,
    /// relative to the first landmark ([`ParticleLayout`]); `None` for the others.
    pub fn particle_layout(&self, joint_obs: &[f32]) -> Option<ParticleLayout> {
        match self {
            EnvConfig::SimpleSpread(c) => Some(ParticleLayout::from_offsets(
                joint_obs, c.n_agents, c.n_agents, 4,
            )),
            EnvConfig::SimpleReference(_) => {
                use super::simple_reference::{N_AGENTS, N_LANDMARKS};
                Some(ParticleLayout::from_offsets(
                    joint_obs,
                    N_AGENTS,
                    N_LANDMARKS,
                    2,
                ))
            }
            EnvConfig::SingleIntegrator(_) | EnvConfig::MatrixGame(_) => None,
        }
    }

    /// For the particle tasks with discrete actions, the movement index (0 no-op, 1 left, 2 right,
    /// 3 down, 4 up) of a discrete action ([`super::mpe::movement_of`]); `None` for the others.
    pub fn movement_of(&self, action: u32) -> Option<u32> {
        let discrete = match self {
            EnvConfig::SimpleSpread(c) => !c.continuous_actions,
            EnvConfig::SimpleReference(c) => !c.continuous_actions,
            EnvConfig::SingleIntegrator(_) | EnvConfig::MatrixGame(_) => false,
        };
        discrete.then(|| super::mpe::movement_of(action))
    }

    /// Where an agent's observation holds the other agents' positions relative to its own
    /// (`[x, y]` of every other agent in index order), if it does: what a graph of distances
    /// between agents reads.
    pub fn other_agents_offset(&self) -> Option<usize> {
        match self {
            // [vel, pos, landmarks - pos, other agents - pos, comm]
            EnvConfig::SimpleSpread(c) if c.observe_others => Some(4 + 2 * c.n_agents),
            EnvConfig::SimpleSpread(_)
            | EnvConfig::SimpleReference(_)
            | EnvConfig::SingleIntegrator(_)
            | EnvConfig::MatrixGame(_) => None,
        }
    }

    /// A new instance of the configured environment (its initial state is set by `reset`).
    pub fn build(&self) -> Box<dyn Env> {
        match self {
            EnvConfig::SingleIntegrator(c) => Box::new(c.build()),
            EnvConfig::MatrixGame(c) => Box::new(c.build()),
            EnvConfig::SimpleSpread(c) => Box::new(c.build()),
            EnvConfig::SimpleReference(c) => Box::new(c.build()),
        }
    }
}

impl<'de> Deserialize<'de> for EnvConfig {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let mut table = Map::<String, Value>::deserialize(deserializer)?;
        let name = match table.remove("name") {
            Some(Value::String(name)) => name,
            Some(_) => return Err(serde::de::Error::custom("name: must be a string")),
            None => {
                return Err(serde::de::Error::custom(
                    "name: missing the environment's name",
                ));
            }
        };
        EnvConfig::from_parts(&name, table).map_err(serde::de::Error::custom)
    }
}

/// Checks that `value` is finite and within `[low, high]`.
pub(crate) fn check_range(field: &str, value: f64, low: f64, high: f64) -> Result<(), FieldError> {
    if !value.is_finite() || value < low || value > high {
        return Err(FieldError::new(
            field,
            format!("must be in [{low}, {high}], got {value}"),
        ));
    }
    Ok(())
}

/// Checks that `value` is a finite number above 0 and at most `high`.
pub(crate) fn check_positive(field: &str, value: f64, high: f64) -> Result<(), FieldError> {
    if !value.is_finite() || value <= 0.0 || value > high {
        return Err(FieldError::new(
            field,
            format!("must be in (0, {high}], got {value}"),
        ));
    }
    Ok(())
}

/// The most agents an environment instance may have.
pub const MAX_AGENTS: usize = 64;
/// The longest episode, in steps.
pub const MAX_CYCLES: usize = 100_000;

/// Checks that `value` is within `low..=high`.
pub(crate) fn check_count(
    field: &str,
    value: usize,
    low: usize,
    high: usize,
) -> Result<(), FieldError> {
    if value < low || value > high {
        return Err(FieldError::new(
            field,
            format!("must be in {low}..={high}, got {value}"),
        ));
    }
    Ok(())
}

/// Checks an agent count against [`MAX_AGENTS`].
pub(crate) fn check_agents(value: usize) -> Result<(), FieldError> {
    check_count("n_agents", value, 1, MAX_AGENTS)
}

/// Checks an episode length against [`MAX_CYCLES`].
pub(crate) fn check_cycles(value: usize) -> Result<(), FieldError> {
    check_count("max_cycles", value, 1, MAX_CYCLES)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::ActionSpace;

    #[test]
    fn a_particle_layout_places_agents_and_landmarks_relative_to_the_first_landmark() {
        use crate::env::simple_reference::SimpleReferenceConfig;
        let agents = [[0.5, -0.25], [-1.0, 0.75], [0.125, 0.0]];
        let landmarks = [[0.25, 0.5], [-0.5, -0.5], [1.0, 0.0]];
        let relative = |p: [f64; 2]| [(p[0] - 0.25) as f32, (p[1] - 0.5) as f32];
        let close = |a: &[[f32; 2]], b: &[[f32; 2]]| {
            a.len() == b.len()
                && a.iter()
                    .zip(b)
                    .all(|(p, q)| (p[0] - q[0]).abs() < 1e-6 && (p[1] - q[1]).abs() < 1e-6)
        };
        // simple_spread, 3 agents.
        let config = SimpleSpreadConfig::default();
        let mut spread = config.build();
        spread.set_state(0, &agents, &[[0.0; 2]; 3], &landmarks);
        let mut obs = vec![0f32; 3 * spread.spec().obs_dim];
        spread.write_obs(&mut obs);
        let layout = EnvConfig::SimpleSpread(config)
            .particle_layout(&obs)
            .expect("particles");
        assert!(close(&layout.agents, &agents.map(relative)), "{layout:?}");
        assert!(
            close(&layout.landmarks, &landmarks.map(relative)),
            "{layout:?}"
        );
        // simple_reference, 2 agents: its observations hold only landmark offsets.
        let config = SimpleReferenceConfig::default();
        let mut reference = config.build();
        reference.set_state(0, &agents[..2], &[[0.0; 2]; 2], &landmarks, [1, 2]);
        let mut obs = vec![0f32; 2 * reference.spec().obs_dim];
        reference.write_obs(&mut obs);
        let layout = EnvConfig::SimpleReference(config)
            .particle_layout(&obs)
            .expect("particles");
        assert!(close(
            &layout.agents,
            &agents[..2]
                .iter()
                .copied()
                .map(relative)
                .collect::<Vec<_>>()
        ));
        assert!(
            close(&layout.landmarks, &landmarks.map(relative)),
            "{layout:?}"
        );
        assert!(
            EnvConfig::MatrixGame(Default::default())
                .particle_layout(&[1.0, 1.0])
                .is_none()
        );
    }
    use serde_json::json;

    fn params(value: Value) -> Map<String, Value> {
        value.as_object().cloned().unwrap_or_default()
    }

    #[test]
    fn omitted_parameters_take_the_spec_defaults() {
        let config =
            EnvConfig::from_parts("simple_spread", Map::new()).expect("defaults are valid");
        assert_eq!(
            config,
            EnvConfig::SimpleSpread(SimpleSpreadConfig {
                n_agents: 3,
                local_ratio: 0.5,
                max_cycles: 25,
                continuous_actions: false,
                observe_others: true,
            })
        );
        let spec = config.spec();
        assert_eq!((spec.obs_dim, spec.state_dim), (18, 54));
        assert_eq!(spec.actions, ActionSpace::Discrete { n: 5 });
    }

    #[test]
    fn continuous_actions_are_only_where_the_environment_has_them() {
        let params = |v: bool| {
            let mut map = Map::new();
            map.insert("continuous_actions".into(), Value::Bool(v));
            map
        };
        let err = EnvConfig::from_parts("matrix_game", params(true)).expect_err("discrete only");
        assert_eq!(err.field, "continuous_actions");
        assert!(err.message.contains("discrete only"), "{}", err.message);
        for (name, dim, low) in [
            ("simple_spread", 5, 0.0),
            ("simple_reference", 15, 0.0),
            ("single_integrator", 1, -1.0),
        ] {
            let spec = EnvConfig::from_parts(name, params(true))
                .expect("valid")
                .spec();
            assert_eq!(
                spec.actions,
                ActionSpace::Continuous {
                    dim,
                    low,
                    high: 1.0
                },
                "{name}"
            );
            let spec = EnvConfig::from_parts(name, params(false))
                .expect("valid")
                .spec();
            assert_eq!(spec.actions.continuous_dim(), 0, "{name}");
        }
    }

    #[test]
    fn errors_name_the_field() {
        let err = EnvConfig::from_parts("nope", Map::new()).unwrap_err();
        assert_eq!(err.field, "name");
        let err =
            EnvConfig::from_parts("simple_spread", params(json!({"n_agent": 3}))).unwrap_err();
        assert!(err.message.contains("unknown field `n_agent`"), "{err}");
        let err = EnvConfig::from_parts("simple_spread", params(json!({"local_ratio": 1.5})))
            .unwrap_err();
        assert_eq!(err.field, "local_ratio");
        let err =
            EnvConfig::from_parts("matrix_game", params(json!({"penalty": 3.0}))).unwrap_err();
        assert_eq!(err.field, "penalty");
        let err = EnvConfig::from_parts("single_integrator", params(json!({"n_agents": "two"})))
            .unwrap_err();
        assert_eq!(err.field, "n_agents");
    }

    #[test]
    fn round_trips_through_serde_with_the_name_as_tag() {
        let config = EnvConfig::from_parts(
            "single_integrator",
            params(json!({"n_agents": 4, "c": 0.5, "w": 0.0})),
        )
        .expect("valid");
        let text = serde_json::to_string(&config).expect("serialises");
        assert!(text.starts_with(r#"{"name":"single_integrator""#), "{text}");
        let back: EnvConfig = serde_json::from_str(&text).expect("parses back");
        assert_eq!(back, config);
    }
}
