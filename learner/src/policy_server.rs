//! The policy server: answers Act requests for triggered agents with the current weights. For
//! AET it also keeps every actor instance's message board (the observation behind each agent's
//! latest message) and computes messages and attention from it, exactly as the learner will
//! recompute them in the update.

use std::collections::HashMap;

use anyhow::Context;
use candle::{Device, Tensor};
use etmapg_common::FieldError;
use etmapg_common::config::{ExperimentConfig, TriggerMode};
use etmapg_common::env::EnvSpec;
use etmapg_common::model::sample::{categorical, gaussian};
use etmapg_common::model::{ModelSpec, PolicyModel, Weights};
use etmapg_common::policy::{ActRequest, ActResponse, PolicyClient};
use etmapg_common::rng::Rng;
use serde::{Deserialize, Serialize};

/// The largest instance index an actor may use (a bound on board memory per session).
const MAX_ENVS_PER_SESSION: u32 = etmapg_common::config::MAX_NUM_ENVS as u32;

/// Samples actions for the triggered agents of any number of actor sessions.
pub struct PolicyServer {
    model: PolicyModel,
    policy_version: u64,
    rng: Rng,
    env_spec: EnvSpec,
    /// AET message boards per actor session: `[env][agent][actor_in]` encoder inputs.
    boards: HashMap<u64, Vec<f32>>,
}

/// What the policy server holds for one session between its Act requests: the sampling stream
/// and, in AET, the session's message boards (checkpoints of the embedded mode).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionState {
    pub rng: [u64; 4],
    pub board: Vec<f32>,
}

impl PolicyServer {
    /// The shapes of the environment the policy acts in.
    pub fn env_spec(&self) -> &EnvSpec {
        &self.env_spec
    }

    pub fn new(config: &ExperimentConfig, env_spec: &EnvSpec, seed: u64) -> anyhow::Result<Self> {
        let spec = ModelSpec::new(config, env_spec);
        Ok(Self {
            model: PolicyModel::new(spec, config.train.seed)
                .context("building the policy model")?,
            policy_version: 0,
            rng: Rng::stream(seed, 3),
            env_spec: env_spec.clone(),
            boards: HashMap::new(),
        })
    }

    pub fn policy_version(&self) -> u64 {
        self.policy_version
    }

    /// Installs new weights of `version`.
    pub fn set_weights(&mut self, version: u64, weights: &Weights) -> anyhow::Result<()> {
        self.model
            .load_weights(weights)
            .context("installing weights in the policy server")?;
        self.policy_version = version;
        Ok(())
    }

    /// The sampling stream and `session`'s boards.
    pub fn session_state(&self, session: u64) -> SessionState {
        SessionState {
            rng: self.rng.state(),
            board: self.boards.get(&session).cloned().unwrap_or_default(),
        }
    }

    /// Continues `session` from `state` (the sampling stream is the server's, for all sessions).
    pub fn restore_session(&mut self, session: u64, state: &SessionState) -> anyhow::Result<()> {
        let width = self.model.spec().actor_in() * self.env_spec.n_agents;
        let most = MAX_ENVS_PER_SESSION as usize * width;
        anyhow::ensure!(
            state.board.len().is_multiple_of(width) && state.board.len() <= most,
            "a stored board of {} values is not whole boards of {width}",
            state.board.len()
        );
        self.rng = Rng::from_state(state.rng);
        if state.board.is_empty() {
            self.boards.remove(&session);
        } else {
            self.boards.insert(session, state.board.clone());
        }
        Ok(())
    }

    /// Forgets a session's message boards.
    pub fn end_session(&mut self, session: u64) {
        self.boards.remove(&session);
    }

    /// Actions for every entry of `request`, from actor `session`.
    /// What is wrong with `request`, if anything: what the caller sent, as opposed to what can
    /// fail inside [`Self::act`].
    pub fn check(&self, request: &ActRequest) -> Result<(), FieldError> {
        let EnvSpec {
            n_agents, obs_dim, ..
        } = self.env_spec;
        let rows = request.len();
        if rows == 0 {
            return Err(FieldError::whole("an Act request with no triggered agent"));
        }
        if request.agents.len() != rows {
            return Err(FieldError::new(
                "agents",
                format!("{} agent indices for {rows} entries", request.agents.len()),
            ));
        }
        if request.obs.len() != rows * obs_dim {
            return Err(FieldError::new(
                "obs",
                format!(
                    "{} observation values for {rows} entries of {obs_dim}",
                    request.obs.len()
                ),
            ));
        }
        if let Some(at) = request.obs.iter().position(|v| !v.is_finite()) {
            return Err(FieldError::new(
                format!("obs[{at}]"),
                "non-finite observation",
            ));
        }
        if let Some(&agent) = request.agents.iter().find(|&&a| a as usize >= n_agents) {
            return Err(FieldError::new(
                "agents",
                format!("agent index {agent} out of range 0..{n_agents}"),
            ));
        }
        if let Some(&env) = request.envs.iter().find(|&&e| e >= MAX_ENVS_PER_SESSION) {
            return Err(FieldError::new(
                "envs",
                format!("instance index {env} out of range 0..{MAX_ENVS_PER_SESSION}"),
            ));
        }
        // One decision per agent per step. The worker lists its entries by instance, then agent:
        // strictly increasing pairs cannot repeat, and need no set.
        let pair = |e: usize| (request.envs[e], request.agents[e]);
        if (1..rows).all(|e| pair(e - 1) < pair(e)) {
            return Ok(());
        }
        let mut seen = std::collections::HashSet::with_capacity(rows);
        if let Some(entry) = (0..rows).find(|&e| !seen.insert(pair(e))) {
            return Err(FieldError::new(
                format!("agents[{entry}]"),
                format!(
                    "agent {} of instance {} is listed twice",
                    request.agents[entry], request.envs[entry]
                ),
            ));
        }
        Ok(())
    }

    pub fn act(&mut self, session: u64, request: &ActRequest) -> anyhow::Result<ActResponse> {
        self.check(request)?;
        self.act_checked(session, request)
    }

    /// [`Self::act`] for a request that [`Self::check`] passed.
    pub fn act_checked(
        &mut self,
        session: u64,
        request: &ActRequest,
    ) -> anyhow::Result<ActResponse> {
        Ok(self
            .act_many(&[(session, request)])?
            .pop()
            .expect("one answer per request"))
    }

    /// Answers for several requests that [`Self::check`] passed, each of its own session, in one
    /// forward pass over all their rows: the same answers, and the same draws of the sampling
    /// stream, as answering them one after another in this order.
    pub fn act_many(
        &mut self,
        requests: &[(u64, &ActRequest)],
    ) -> anyhow::Result<Vec<ActResponse>> {
        let EnvSpec {
            n_agents, obs_dim, ..
        } = self.env_spec;
        let rows: usize = requests.iter().map(|(_, r)| r.len()).sum();
        let spec = self.model.spec().clone();
        let width = spec.actor_in();
        let mut actor_in = Vec::with_capacity(rows * width);
        for (_, request) in requests {
            for (entry, &agent) in request.agents.iter().enumerate() {
                spec.push_actor_input(
                    &mut actor_in,
                    &request.obs[entry * obs_dim..(entry + 1) * obs_dim],
                    agent as usize,
                );
            }
        }
        let features =
            self.model
                .encode(&Tensor::from_slice(&actor_in, (rows, width), &Device::Cpu)?)?;
        let aggregate = if spec.mode == TriggerMode::Attention {
            // Each request's rows see their sessions' boards after the request's own entries are
            // posted, and before a later request's are. A board read by several rows (the
            // triggered agents of one instance) has its messages computed once.
            let mut boards_in = Vec::new();
            let mut board_of_row = Vec::with_capacity(rows);
            for &(session, request) in requests {
                let board = self.boards.entry(session).or_default();
                let needed =
                    (*request.envs.iter().max().unwrap_or(&0) as usize + 1) * n_agents * width;
                if board.len() < needed {
                    board.resize(needed, 0.0);
                }
                let first = board_of_row.len();
                for (entry, (&env, &agent)) in request.envs.iter().zip(&request.agents).enumerate()
                {
                    let at = (env as usize * n_agents + agent as usize) * width;
                    let row = first + entry;
                    board[at..at + width]
                        .copy_from_slice(&actor_in[row * width..(row + 1) * width]);
                }
                // Per instance of the session, the board its rows read, once taken.
                let mut taken = vec![u32::MAX; board.len() / (n_agents * width)];
                for &env in &request.envs {
                    let b = &mut taken[env as usize];
                    if *b == u32::MAX {
                        *b = (boards_in.len() / (n_agents * width)) as u32;
                        let at = env as usize * n_agents * width;
                        boards_in.extend_from_slice(&board[at..at + n_agents * width]);
                    }
                    board_of_row.push(*b);
                }
            }
            let boards = boards_in.len() / (n_agents * width);
            let boards_in = Tensor::from_vec(boards_in, (boards, n_agents, width), &Device::Cpu)?;
            let hidden = spec.hidden;
            let messages = self
                .model
                .messages(&boards_in)?
                .reshape((boards * n_agents, hidden))?;
            // Each triggered agent is the one query of its board's entries that it hears.
            let whole = |index: Vec<u32>, width: usize, mask: Option<Tensor>| {
                let index = Tensor::from_vec(index, rows * width, &Device::Cpu)?;
                let read = messages
                    .index_select(&index, 0)?
                    .reshape((rows, width, hidden))?;
                self.model
                    .attend(&features.unsqueeze(1)?, &read, mask.as_ref())?
                    .squeeze(1)
            };
            Some(match &spec.comm {
                None => {
                    let index: Vec<u32> = board_of_row
                        .iter()
                        .flat_map(|&b| (0..n_agents as u32).map(move |j| b * n_agents as u32 + j))
                        .collect();
                    whole(index, n_agents, None)?
                }
                Some(graph) => {
                    let mut heard = etmapg_common::comm::Heard::with_capacity(rows);
                    for (_, request) in requests {
                        for (entry, &agent) in request.agents.iter().enumerate() {
                            let obs = &request.obs[entry * obs_dim..(entry + 1) * obs_dim];
                            heard.push(graph, agent as usize, obs);
                        }
                    }
                    let queries: Vec<(&[u32], u32)> = board_of_row
                        .iter()
                        .enumerate()
                        .map(|(row, &b)| (heard.of(row), b * n_agents as u32))
                        .collect();
                    let gather = etmapg_common::comm::Gather::of(&queries, n_agents);
                    let width = gather.width;
                    if width == n_agents {
                        let mask = Tensor::from_vec(gather.mask, (rows, 1, width), &Device::Cpu)?;
                        whole(gather.index, width, Some(mask))?
                    } else {
                        let index = Tensor::from_vec(gather.index, rows * width, &Device::Cpu)?;
                        let (keys, values) = self.model.keys_values(&messages)?;
                        let read =
                            |t: &Tensor| t.index_select(&index, 0)?.reshape((rows, width, hidden));
                        let mask = Tensor::from_vec(gather.mask, (rows, width), &Device::Cpu)?;
                        self.model
                            .attend_read(&features, &read(&keys)?, &read(&values)?, &mask)?
                    }
                }
            })
        } else {
            None
        };
        // Logits, or a continuous action's means beside its log-std.
        let head = self
            .model
            .action_logits(&features, aggregate.as_ref())?
            .to_vec2::<f32>()?;
        let log_std = match spec.actions.continuous_dim() {
            0 => None,
            _ => Some(self.model.action_log_std()?.to_vec1::<f32>()?),
        };
        let mut head = head.iter();
        let mut responses = Vec::with_capacity(requests.len());
        for (_, request) in requests {
            let mut response = ActResponse {
                policy_version: self.policy_version,
                ..ActResponse::default()
            };
            for row in head.by_ref().take(request.len()) {
                let logp = match &log_std {
                    None => {
                        let (action, logp) = categorical(row, &mut self.rng);
                        response.actions.push(action);
                        logp
                    }
                    Some(log_std) => gaussian(row, log_std, &mut self.rng, &mut response.values),
                };
                response.logps.push(logp);
            }
            responses.push(response);
        }
        Ok(responses)
    }
}

/// A policy server called directly, in one process, by actor `session`.
pub struct LocalPolicy<'a> {
    pub server: &'a mut PolicyServer,
    pub session: u64,
}

impl PolicyClient for LocalPolicy<'_> {
    fn act(&mut self, request: &ActRequest) -> anyhow::Result<ActResponse> {
        self.server.act(self.session, request)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A request of `entries` triggered agents of `n_agents`-agent instances, in order.
    fn request(rng: &mut Rng, entries: usize, n_agents: usize, obs_dim: usize) -> ActRequest {
        let pairs: Vec<u32> = (0..entries as u32).map(|e| e * 2).collect();
        ActRequest {
            envs: pairs.iter().map(|p| p / n_agents as u32).collect(),
            agents: pairs.iter().map(|p| p % n_agents as u32).collect(),
            obs: (0..entries * obs_dim)
                .map(|_| rng.uniform(-1.0, 1.0) as f32)
                .collect(),
        }
    }

    #[test]
    fn a_batch_of_requests_gets_the_answers_of_the_same_requests_one_by_one() {
        for mode in ["attention", "learned"] {
            let config = ExperimentConfig::load(
                "[env]\nname = \"simple_spread\"\n",
                &[format!("trigger.mode={mode}")],
            )
            .expect("a valid config");
            let spec = config.env.spec();
            let mut one_by_one = PolicyServer::new(&config, &spec, 9).expect("server");
            let mut batched = PolicyServer::new(&config, &spec, 9).expect("server");
            let mut rng = Rng::new(4);
            // Three rounds, so that the AET boards carry over; session 2 twice in one batch.
            for _ in 0..3 {
                let requests: Vec<(u64, ActRequest)> = [(1, 5), (2, 1), (3, 24), (2, 7)]
                    .into_iter()
                    .map(|(session, entries)| {
                        (
                            session,
                            request(&mut rng, entries, spec.n_agents, spec.obs_dim),
                        )
                    })
                    .collect();
                let expected: Vec<ActResponse> = requests
                    .iter()
                    .map(|(session, r)| one_by_one.act(*session, r).expect("act"))
                    .collect();
                let refs: Vec<(u64, &ActRequest)> = requests.iter().map(|(s, r)| (*s, r)).collect();
                let got = batched.act_many(&refs).expect("act_many");
                assert_eq!(got, expected, "{mode}");
            }
            for session in [1, 2, 3] {
                assert_eq!(
                    batched.session_state(session),
                    one_by_one.session_state(session)
                );
            }
        }
    }
}
