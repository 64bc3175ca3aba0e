//! `matrix_game`: a repeated two-player cooperative matrix game. Agent 0 picks
//! the row, agent 1 the column, and both receive the payoff. The penalty game (Claus and
//! Boutilier 1998) has two optimal joint actions next to penalties `l`; the climbing game has a
//! safe but poor equilibrium that independent learners tend to climb to.

use serde::{Deserialize, Serialize};

use super::config::{check_cycles, check_range};
use super::{ActionSpace, Actions, Env, EnvSpec, EnvState};
use crate::error::FieldError;
use crate::rng::Rng;

/// Which payoff matrix.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Game {
    /// `[[l, 0, 10], [0, 2, 0], [10, 0, l]]`.
    Penalty,
    /// `[[11, -30, 0], [-30, 7, 0], [0, 6, 5]]`.
    Climbing,
}

/// Parameters of `matrix_game`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MatrixGameConfig {
    /// The payoff matrix.
    pub game: Game,
    /// The penalty `l` of the penalty game, <= 0.
    pub penalty: f64,
    /// Episode length in steps.
    pub max_cycles: usize,
}

impl Default for MatrixGameConfig {
    fn default() -> Self {
        Self {
            game: Game::Penalty,
            penalty: -100.0,
            max_cycles: 25,
        }
    }
}

impl MatrixGameConfig {
    pub fn validate(&self) -> Result<(), FieldError> {
        check_range("penalty", self.penalty, -1e9, 0.0)?;
        check_cycles(self.max_cycles)
    }

    /// The payoff matrix, `payoff[row][column]`.
    pub fn payoff(&self) -> [[f64; 3]; 3] {
        let l = self.penalty;
        match self.game {
            Game::Penalty => [[l, 0.0, 10.0], [0.0, 2.0, 0.0], [10.0, 0.0, l]],
            Game::Climbing => [[11.0, -30.0, 0.0], [-30.0, 7.0, 0.0], [0.0, 6.0, 5.0]],
        }
    }

    pub fn build(&self) -> MatrixGame {
        MatrixGame {
            spec: EnvSpec {
                name: "matrix_game",
                n_agents: 2,
                obs_dim: 1,
                state_dim: 1,
                actions: ActionSpace::Discrete { n: 3 },
                max_steps: self.max_cycles,
            },
            payoff: self.payoff(),
        }
    }
}

/// One repeated matrix game.
#[derive(Debug, Clone)]
pub struct MatrixGame {
    spec: EnvSpec,
    payoff: [[f64; 3]; 3],
}

impl Env for MatrixGame {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, _rng: &mut Rng, obs: &mut [f32]) {
        self.write_obs(obs);
    }

    fn step(&mut self, actions: Actions<'_>, _rng: &mut Rng, obs: &mut [f32], rewards: &mut [f64]) {
        let actions = actions.discrete();
        let payoff = self.payoff[actions[0] as usize][actions[1] as usize];
        rewards.fill(payoff);
        self.write_obs(obs);
    }

    /// The observation is the constant 1: agents do not see the step count.
    fn write_obs(&self, obs: &mut [f32]) {
        obs.fill(1.0);
    }

    fn write_state(&self, _joint_obs: &[f32], state: &mut [f32]) {
        state.fill(1.0);
    }

    fn state(&self) -> EnvState {
        EnvState::Stateless
    }

    fn restore(&mut self, state: &EnvState) -> anyhow::Result<()> {
        match state {
            EnvState::Stateless => Ok(()),
            other => Err(other.mismatch(self.spec.name)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn play(config: &MatrixGameConfig, joint: [u32; 2], steps: usize) -> f64 {
        let mut game = config.build();
        let mut rng = Rng::new(0);
        let mut obs = [0f32; 2];
        let mut rewards = [0f64; 2];
        game.reset(&mut rng, &mut obs);
        assert_eq!(obs, [1.0, 1.0]);
        let mut total = 0.0;
        for _ in 0..steps {
            game.step(Actions::Discrete(&joint), &mut rng, &mut obs, &mut rewards);
            assert_eq!(rewards[0], rewards[1]);
            total += rewards[0];
        }
        total
    }

    #[test]
    fn penalty_game_returns_match_the_spec() {
        let config = MatrixGameConfig::default();
        // Optimal: 10 x 25 = 250 per agent; safe equilibrium: 2 x 25 = 50; miscoordination: l.
        assert_eq!(play(&config, [0, 2], 25), 250.0);
        assert_eq!(play(&config, [2, 0], 25), 250.0);
        assert_eq!(play(&config, [1, 1], 25), 50.0);
        assert_eq!(play(&config, [0, 0], 1), -100.0);
        assert_eq!(play(&config, [2, 2], 1), -100.0);
        assert_eq!(play(&config, [0, 1], 24), 0.0);
        let mild = MatrixGameConfig {
            penalty: -5.0,
            ..Default::default()
        };
        assert_eq!(play(&mild, [2, 2], 1), -5.0);
    }

    #[test]
    fn climbing_game_is_row_by_column() {
        let config = MatrixGameConfig {
            game: Game::Climbing,
            ..Default::default()
        };
        let expected = [[11.0, -30.0, 0.0], [-30.0, 7.0, 0.0], [0.0, 6.0, 5.0]];
        for row in 0..3 {
            for column in 0..3 {
                assert_eq!(
                    play(&config, [row, column], 1),
                    expected[row as usize][column as usize]
                );
            }
        }
    }
}
