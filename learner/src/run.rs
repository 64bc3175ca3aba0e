//! What a run measures besides the losses: the calls, messages and bytes of its rollouts, the
//! inter-event times, the final evaluation of the trained policy, and `summary.json`.

use etmapg_common::comm::Neighbours;
use etmapg_common::config::{ExperimentConfig, TriggerMode};
use etmapg_common::env::EnvConfig;
use etmapg_common::model::{POLICY_PATH, TRIGGER_PATH};
use etmapg_common::policy::{ActRequest, ActResponse};
use etmapg_common::rng::Rng;
use etmapg_common::trajectory::Rollout;
use etmapg_common::worker::RolloutWorker;
use serde::{Deserialize, Serialize};

use crate::Learner;
use crate::policy_server::{LocalPolicy, PolicyServer};

/// The session id the final evaluation uses on the policy server (no actor gets it).
pub const EVALUATION_SESSION: u64 = u64::MAX;

/// The final evaluation and totals, written as `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub env: String,
    pub algo: String,
    pub trigger_mode: String,
    pub seed: u64,
    pub eval_episodes: usize,
    #[serde(deserialize_with = "null_as_nan")]
    pub eval_return_mean: f64,
    #[serde(deserialize_with = "null_as_nan")]
    pub eval_return_std: f64,
    /// Standard error of the mean return: `eval_return_std / sqrt(eval_episodes)`.
    #[serde(deserialize_with = "null_as_nan")]
    pub eval_return_se: f64,
    #[serde(deserialize_with = "null_as_nan")]
    pub eval_penalised_return_mean: f64,
    #[serde(deserialize_with = "null_as_nan")]
    pub eval_trigger_rate: f64,
    #[serde(deserialize_with = "null_as_nan")]
    pub inter_event_mean: f64,
    #[serde(deserialize_with = "null_as_nan")]
    pub inter_event_min: f64,
    #[serde(deserialize_with = "null_as_nan")]
    pub inter_event_max: f64,
    /// `inter_event_histogram[k]`: gaps of `k + 1` steps in the evaluation.
    pub inter_event_histogram: Vec<u64>,
    /// `single_integrator` only: mean final `|x_i|` over agents and evaluation episodes.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eval_final_abs_x_mean: Option<f64>,
    /// The particle tasks only (absent from records written before it was measured).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eval_motion: Option<Motion>,
    pub env_steps: u64,
    pub updates: u64,
    pub policy_calls: u64,
    pub act_requests: u64,
    pub messages: u64,
    /// Payload bytes of the Act requests and responses during training.
    pub bytes_up: u64,
    pub bytes_down: u64,
    #[serde(deserialize_with = "null_as_nan")]
    pub wall_s: f64,
    #[serde(deserialize_with = "null_as_nan")]
    pub env_steps_per_s: f64,
}

/// JSON has no NaN: serde_json writes it as `null` (an inter-event statistic of a run without a
/// gap, a return that diverged), and this reads it back.
pub(crate) fn null_as_nan<'de, D: serde::Deserializer<'de>>(
    deserializer: D,
) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(deserializer)?.unwrap_or(f64::NAN))
}

/// Calls, messages and bytes of one rollout, or of a whole run.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Counts {
    pub policy_calls: u64,
    pub act_requests: u64,
    pub messages: u64,
    pub bytes_up: u64,
    pub bytes_down: u64,
}

impl Counts {
    /// The counts of one actor's rollout, from its events alone (what the actor reports of its
    /// own Act traffic is not needed): every event was one entry of an Act request, and the actor
    /// sent one request per step with at least one event among its instances. In AET every event
    /// sends a message to each agent that hears the sender at that step: all the others on the
    /// complete graph, those `comm` says otherwise.
    pub fn of(rollout: &Rollout, mode: TriggerMode, comm: Option<&Neighbours>) -> Self {
        let events = rollout.events();
        let lanes = rollout.num_envs * rollout.n_agents;
        let act_requests = if lanes == 0 {
            0
        } else {
            rollout
                .event
                .chunks(lanes)
                .filter(|step| step.contains(&true))
                .count()
        };
        let messages = match (mode, comm) {
            (TriggerMode::Attention, None) => {
                events as u64 * rollout.n_agents.saturating_sub(1) as u64
            }
            (TriggerMode::Attention, Some(graph)) => {
                let (n, obs_dim) = (rollout.n_agents, rollout.obs_dim);
                let instance = n * obs_dim;
                (0..rollout.event.len())
                    .filter(|&s| rollout.event[s])
                    .map(|s| {
                        let first = s - s % n;
                        let joint = &rollout.obs[first * obs_dim..first * obs_dim + instance];
                        graph.receivers(s % n, joint)
                    })
                    .sum()
            }
            _ => 0,
        };
        Self {
            policy_calls: events as u64,
            act_requests: act_requests as u64,
            bytes_up: ActRequest::payload_bytes_of(events, events * rollout.obs_dim),
            bytes_down: ActResponse::payload_bytes_of(
                events,
                rollout.action_dim.max(1),
                act_requests,
            ),
            messages,
        }
    }

    pub fn add(&mut self, other: &Counts) {
        self.policy_calls += other.policy_calls;
        self.act_requests += other.act_requests;
        self.messages += other.messages;
        self.bytes_up += other.bytes_up;
        self.bytes_down += other.bytes_down;
    }
}

/// Inter-event times: mean, min, max (NaN when there are none) and a histogram.
pub struct GapStats {
    pub mean: f64,
    pub min: f64,
    pub max: f64,
    pub histogram: Vec<u64>,
}

impl GapStats {
    pub fn of(gaps: &[u32]) -> Self {
        if gaps.is_empty() {
            return Self {
                mean: f64::NAN,
                min: f64::NAN,
                max: f64::NAN,
                histogram: Vec::new(),
            };
        }
        let max = *gaps.iter().max().expect("not empty");
        let mut histogram = vec![0u64; max as usize];
        for &g in gaps {
            histogram[g as usize - 1] += 1;
        }
        Self {
            mean: gaps.iter().map(|&g| f64::from(g)).sum::<f64>() / gaps.len() as f64,
            min: f64::from(*gaps.iter().min().expect("not empty")),
            max: f64::from(max),
            histogram,
        }
    }
}

/// How far an agent of a particle task may move from where it started and still count as
/// staying there ([`Motion::still_share`]). A position integrates the velocity the step began
/// with, so one movement applied from rest moves an agent 0 in its own step,
/// `SENSITIVITY * DT * DT` = 0.05 in the next and about 0.2 as it coasts to a stop: an agent that
/// stays within 0.05 at every step has not gone one move's first step (a collision may push it
/// less; a move in the last two steps of an episode does not show yet).
pub const STILL_WITHIN: f64 = 0.05;

/// How the agents of a particle task moved in an evaluation, over all its agent-episodes
/// (`summary.json`'s `eval_motion`): whether they left their start, and with discrete actions,
/// how often they applied no movement and when they moved last.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Motion {
    /// The share of agent-episodes in which the agent stays within `still_within` of its start
    /// at every step (its position before each step of the episode).
    pub still_share: f64,
    /// [`STILL_WITHIN`], written with the share it defines.
    pub still_within: f64,
    /// Discrete actions only: the share of agent-steps whose applied action (held between
    /// events) moves by the no-op.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub no_move_share: Option<f64>,
    /// Discrete actions only: the median over agent-episodes of the step (counted from 1) of the
    /// agent's last movement other than the no-op, 0 where it made none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub last_move_median: Option<f64>,
}

/// What [`Motion`] is computed from, one round of whole episodes at a time.
#[derive(Debug, Default)]
struct MotionTally {
    agent_episodes: usize,
    still: usize,
    agent_steps: usize,
    no_moves: usize,
    last_moves: Vec<u32>,
}

impl MotionTally {
    /// Adds every agent-episode of a round of whole episodes (one per instance, each from its
    /// reset, as [`evaluate`] collects them); nothing for environments without particles.
    fn add(&mut self, config: &ExperimentConfig, rollout: &Rollout) {
        let (n, d) = (rollout.n_agents, rollout.obs_dim);
        for env in 0..rollout.num_envs {
            let layouts: Vec<_> = (0..rollout.steps)
                .filter_map(|t| {
                    let first = rollout.sample(t, env, 0) * d;
                    config
                        .env
                        .particle_layout(&rollout.obs[first..first + n * d])
                })
                .collect();
            let Some(start) = layouts.first() else {
                return;
            };
            for i in 0..n {
                let [x0, y0] = start.agents[i].map(f64::from);
                let still = layouts.iter().all(|l| {
                    let [x, y] = l.agents[i].map(f64::from);
                    (x - x0).hypot(y - y0) < STILL_WITHIN
                });
                self.agent_episodes += 1;
                self.still += usize::from(still);
                if rollout.action_dim != 0 {
                    continue;
                }
                let mut last_move = 0;
                for t in 0..rollout.steps {
                    let action = rollout.action[rollout.sample(t, env, i)];
                    if config.env.movement_of(action) == Some(0) {
                        self.no_moves += 1;
                    } else {
                        last_move = t as u32 + 1;
                    }
                }
                self.agent_steps += rollout.steps;
                self.last_moves.push(last_move);
            }
        }
    }

    fn motion(mut self) -> Option<Motion> {
        if self.agent_episodes == 0 {
            return None;
        }
        let discrete = self.agent_steps > 0;
        Some(Motion {
            still_share: self.still as f64 / self.agent_episodes as f64,
            still_within: STILL_WITHIN,
            no_move_share: discrete.then(|| self.no_moves as f64 / self.agent_steps as f64),
            last_move_median: discrete.then(|| median(&mut self.last_moves)),
        })
    }
}

/// The median of `values` (the mean of the middle two of an even count); NaN when empty.
fn median(values: &mut [u32]) -> f64 {
    values.sort_unstable();
    match values.len() {
        0 => f64::NAN,
        len if len % 2 == 1 => f64::from(values[len / 2]),
        len => (f64::from(values[len / 2 - 1]) + f64::from(values[len / 2])) / 2.0,
    }
}

/// Episodes of the final evaluation traced step by step (`eval_trace.json`).
pub const TRACED_EPISODES: usize = 4;

/// What the agents did, step by step, in the first evaluation episodes: `[episode][step][agent]`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EvalTrace {
    pub env: String,
    pub trigger_mode: String,
    pub n_agents: usize,
    pub episodes: Vec<TracedEpisode>,
}

/// One traced episode.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TracedEpisode {
    /// 1 where the agent decided again (forced first-step events included).
    pub event: Vec<Vec<u8>>,
    /// The discrete action applied (held between events); empty with continuous actions.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub action: Vec<Vec<u32>>,
    /// The continuous action applied, in the environment's range, `[step][agent][value]`; empty
    /// with discrete actions.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub action_value: Vec<Vec<Vec<f32>>>,
    /// The environment reward.
    pub reward: Vec<Vec<f32>>,
    /// `single_integrator` only: each agent's state x before the step.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub x: Vec<Vec<f64>>,
    /// The particle tasks only: each agent's position before the step, relative to the first
    /// landmark (`ParticleLayout`: what the observations fix).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub agent_pos: Vec<Vec<[f32; 2]>>,
    /// The particle tasks only: the landmarks' positions, relative to the first.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub landmark_pos: Vec<[f32; 2]>,
    /// A learned trigger deciding as trained only: the probability with which the trigger head
    /// fires at the step, from the log-probability of the decision it sampled; null where none
    /// was sampled (a forced event).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub trigger_prob: Vec<Vec<Option<f32>>>,
}

impl EvalTrace {
    /// The first `episodes` instances of a round of whole episodes from fresh instances, its
    /// agents deciding as `deciding` says.
    fn of(
        config: &ExperimentConfig,
        rollout: &Rollout,
        episodes: usize,
        deciding: Deciding,
    ) -> Self {
        let sampled = config.trigger.mode.learns_trigger() && deciding == Deciding::AsTrained;
        let (n, d) = (rollout.n_agents, rollout.obs_dim);
        let space = config.env.spec().actions;
        let x0 = match &config.env {
            EnvConfig::SingleIntegrator(c) => Some(c.x0),
            _ => None,
        };
        let traced = (0..episodes.min(rollout.num_envs))
            .map(|env| {
                let lane = |t: usize, i: usize| rollout.sample(t, env, i);
                /// `[step][agent]` values of one instance.
                fn grid<T>(steps: usize, n: usize, f: impl Fn(usize, usize) -> T) -> Vec<Vec<T>> {
                    (0..steps)
                        .map(|t| (0..n).map(|i| f(t, i)).collect())
                        .collect()
                }
                let steps = rollout.steps;
                let layouts: Vec<_> = (0..steps)
                    .filter_map(|t| {
                        let first = lane(t, 0) * d;
                        config
                            .env
                            .particle_layout(&rollout.obs[first..first + n * d])
                    })
                    .collect();
                TracedEpisode {
                    event: grid(steps, n, |t, i| u8::from(rollout.event[lane(t, i)])),
                    action: if rollout.action_dim == 0 {
                        grid(steps, n, |t, i| rollout.action[lane(t, i)])
                    } else {
                        Vec::new()
                    },
                    action_value: if rollout.action_dim == 0 {
                        Vec::new()
                    } else {
                        grid(steps, n, |t, i| {
                            let raw = rollout.action_value_of(lane(t, i));
                            raw.iter().map(|&v| space.to_env(v)).collect()
                        })
                    },
                    reward: grid(steps, n, |t, i| rollout.reward[lane(t, i)]),
                    x: match x0 {
                        Some(x0) => {
                            grid(steps, n, |t, i| f64::from(rollout.obs[lane(t, i) * d]) * x0)
                        }
                        None => Vec::new(),
                    },
                    landmark_pos: layouts
                        .first()
                        .map(|l| l.landmarks.clone())
                        .unwrap_or_default(),
                    agent_pos: layouts.into_iter().map(|l| l.agents).collect(),
                    trigger_prob: if sampled {
                        grid(steps, n, |t, i| {
                            let s = lane(t, i);
                            // The sampled decision's log-probability: ln p where it fired,
                            // ln(1 - p) where it did not.
                            let logp = rollout.trigger_logp[s];
                            (!rollout.forced[s]).then(|| {
                                if rollout.event[s] {
                                    logp.exp()
                                } else {
                                    -logp.exp_m1()
                                }
                            })
                        })
                    } else {
                        Vec::new()
                    },
                }
            })
            .collect();
        Self {
            env: config.env.name().to_string(),
            trigger_mode: format!("{:?}", config.trigger.mode).to_lowercase(),
            n_agents: n,
            episodes: traced,
        }
    }
}

pub struct Evaluation {
    pub trace: EvalTrace,
    pub return_mean: f64,
    pub return_std: f64,
    pub return_se: f64,
    pub penalised_return_mean: f64,
    pub trigger_rate: f64,
    pub gaps: GapStats,
    pub final_abs_x_mean: Option<f64>,
    /// The particle tasks only.
    pub motion: Option<Motion>,
}

/// When the agents of an evaluation decide.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Deciding {
    /// As the run trained: its `trigger.mode`.
    AsTrained,
    /// At every step, the trigger not consulted: the trained action policy without holding
    /// (`etmapg eval --every-step`), so that what the trigger's holds cost is measured.
    EveryStep,
}

/// The final evaluation of a run: [`evaluate`] on a policy server of its own, seeded from
/// `train.seed`, so that nothing an actor did can change its random numbers. `etmapg eval`
/// repeats it from the checkpoint, in `config`'s environment (the run's, or one changed).
pub fn final_evaluation(
    config: &ExperimentConfig,
    learner: &Learner,
    deciding: Deciding,
) -> anyhow::Result<Evaluation> {
    let seed = Rng::stream(config.train.seed, 12).next_u64();
    let mut server = PolicyServer::new(config, &config.env.spec(), seed)?;
    // The parts that act: the critic plays no part in an evaluation.
    server.set_weights(learner.policy_version(), &learner.weights(&POLICY_PATH)?)?;
    evaluate(config, &mut server, learner, deciding)
}

/// Runs the final policy (stochastic, as trained) on fresh instances for exactly `eval_episodes`
/// episodes, every statistic (returns, trigger rate, inter-event times, final states) from the
/// same episodes: rounds of one episode on `train.num_envs` instances, the last round on as many
/// instances as episodes remain, its agents deciding as `deciding` says. Evaluation events are
/// penalised with the full Psi.
pub fn evaluate(
    config: &ExperimentConfig,
    server: &mut PolicyServer,
    learner: &Learner,
    deciding: Deciding,
) -> anyhow::Result<Evaluation> {
    let wanted = config.train.eval_episodes;
    let width = config.train.num_envs.clamp(1, wanted.max(1));
    let weights = learner.weights(&TRIGGER_PATH)?;
    let worker_for = |num_envs: usize, stream: u64| -> anyhow::Result<RolloutWorker> {
        let mut worker = RolloutWorker::new(
            config,
            num_envs,
            Rng::stream(config.train.seed, stream).next_u64(),
        )?;
        worker.set_weights(learner.policy_version(), &weights)?;
        if deciding == Deciding::EveryStep {
            worker.decide_every_step();
        }
        Ok(worker)
    };
    let mut worker = worker_for(width, 11)?;
    let episode_len = worker.env_spec().max_steps;
    let (obs_dim, n_agents) = (worker.env_spec().obs_dim, worker.env_spec().n_agents);
    let mut episodes = Vec::new();
    let mut gaps = Vec::new();
    let mut final_abs_x = Vec::new();
    let mut trace = None;
    let mut motion = MotionTally::default();
    while episodes.len() < wanted {
        let remaining = wanted - episodes.len();
        if remaining < worker.num_envs() {
            worker = worker_for(remaining, 13)?;
        }
        let rollout = worker.collect(
            episode_len,
            &mut LocalPolicy {
                server,
                session: EVALUATION_SESSION,
            },
        )?;
        anyhow::ensure!(
            rollout.episodes.len() == worker.num_envs(),
            "an evaluation round of {episode_len} steps ended {} episodes on {} instances",
            rollout.episodes.len(),
            worker.num_envs()
        );
        if trace.is_none() {
            trace = Some(EvalTrace::of(config, &rollout, TRACED_EPISODES, deciding));
        }
        let psi = config.penalty_at(u64::MAX);
        episodes.extend(
            rollout
                .episodes
                .iter()
                .map(|e| (*e, e.penalised_return(psi))),
        );
        gaps.extend_from_slice(&rollout.inter_event_steps);
        motion.add(config, &rollout);
        if let EnvConfig::SingleIntegrator(c) = &config.env {
            for state in &rollout.finals {
                final_abs_x
                    .extend((0..n_agents).map(|i| f64::from(state.obs[i * obs_dim].abs()) * c.x0));
            }
        }
    }
    server.end_session(EVALUATION_SESSION);
    let n = episodes.len() as f64;
    let mean = episodes.iter().map(|e| e.0.env_return).sum::<f64>() / n;
    let var = episodes
        .iter()
        .map(|e| (e.0.env_return - mean).powi(2))
        .sum::<f64>()
        / n;
    Ok(Evaluation {
        trace: trace.unwrap_or_default(),
        return_mean: mean,
        return_std: var.sqrt(),
        return_se: (var / n).sqrt(),
        penalised_return_mean: episodes.iter().map(|e| e.1).sum::<f64>() / n,
        trigger_rate: episodes.iter().map(|e| e.0.trigger_rate).sum::<f64>() / n,
        gaps: GapStats::of(&gaps),
        final_abs_x_mean: (!final_abs_x.is_empty())
            .then(|| final_abs_x.iter().sum::<f64>() / final_abs_x.len() as f64),
        motion: motion.motion(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn act_traffic_is_counted_from_the_events_as_the_actor_sent_it() {
        let config = ExperimentConfig::load(
            "[env]\nname = \"simple_spread\"\n[trigger]\nmode = \"learned\"\n",
            &[],
        )
        .expect("config");
        let mut worker = RolloutWorker::new(&config, 3, 11).expect("worker");
        let mut rollout = worker
            .collect(
                40,
                &mut etmapg_common::policy::ConstantPolicy {
                    action: 2,
                    logp: -1.0,
                    policy_version: 0,
                },
            )
            .expect("rollout");
        // The worker counted the requests it sent and their bytes; the learner gets the same
        // from the events, and ignores what the actor says.
        let (requests, up, down) = (
            rollout.act_requests,
            rollout.act_bytes_up,
            rollout.act_bytes_down,
        );
        assert!(requests > 0 && (rollout.events() as u64) < 40 * 3 * 3);
        (
            rollout.act_requests,
            rollout.act_bytes_up,
            rollout.act_bytes_down,
        ) = (0, 0, 7);
        let counts = Counts::of(&rollout, TriggerMode::Learned, None);
        assert_eq!(
            (counts.act_requests, counts.bytes_up, counts.bytes_down),
            (requests, up, down)
        );
        assert_eq!(counts.policy_calls, rollout.events() as u64);
    }

    #[test]
    fn a_summary_with_nan_statistics_reads_back() {
        // A threshold run that never fired twice in an episode has no gap statistics.
        let text = r#"{"env":"matrix_game","algo":"ippo","trigger_mode":"threshold","seed":0,
            "eval_episodes":8,"eval_return_mean":-1.5,"eval_return_std":0.5,"eval_return_se":0.177,
            "eval_penalised_return_mean":-1.5,"eval_trigger_rate":0.04,"inter_event_mean":null,
            "inter_event_min":null,"inter_event_max":null,"inter_event_histogram":[],
            "env_steps":256,"updates":1,"policy_calls":10,"act_requests":10,"messages":0,
            "bytes_up":80,"bytes_down":80,"wall_s":0.5,"env_steps_per_s":512.0}"#;
        let summary: Summary = serde_json::from_str(text).expect("reads");
        assert!(summary.inter_event_mean.is_nan() && summary.inter_event_max.is_nan());
        assert_eq!(summary.eval_return_mean, -1.5);
        assert_eq!(summary.eval_final_abs_x_mean, None);
        // And what it writes, it reads.
        let again: Summary =
            serde_json::from_str(&serde_json::to_string(&summary).expect("writes")).expect("reads");
        assert!(again.inter_event_min.is_nan());
        assert_eq!(again.policy_calls, 10);
    }

    /// The motion of one round of whole episodes on fresh instances of `env`, every agent
    /// applying `action` at every step.
    fn motion_of(env: &str, action: u32) -> Motion {
        let config =
            ExperimentConfig::load(&format!("[env]\nname = \"{env}\"\n"), &[]).expect("config");
        let mut worker = RolloutWorker::new(&config, 5, 3).expect("worker");
        let rollout = worker
            .collect(
                config.env.spec().max_steps,
                &mut etmapg_common::policy::ConstantPolicy {
                    action,
                    logp: -1.0,
                    policy_version: 0,
                },
            )
            .expect("rollout");
        assert_eq!(rollout.episodes.len(), 5, "one whole episode per instance");
        let mut tally = MotionTally::default();
        tally.add(&config, &rollout);
        assert_eq!(tally.agent_episodes, 5 * config.env.spec().n_agents);
        tally.motion().expect("a particle task has a motion")
    }

    /// Every agent of every instance of `simple_reference` (2 agents, no collisions, every agent
    /// deciding at every step) says 3 without moving, but agent 1 of instance `env` moves right
    /// at step `MOVE_AT[env]` (counted from 1).
    struct LateMover {
        step: usize,
    }

    const MOVE_AT: [usize; 5] = [20, 21, 22, 24, 25];

    impl etmapg_common::policy::PolicyClient for LateMover {
        fn act(&mut self, request: &ActRequest) -> anyhow::Result<ActResponse> {
            self.step += 1;
            let action = |(&env, &agent): (&u32, &u32)| {
                let moves = agent == 1 && MOVE_AT[env as usize] == self.step;
                5 * 3 + if moves { 2 } else { 0 }
            };
            Ok(ActResponse {
                actions: request
                    .envs
                    .iter()
                    .zip(&request.agents)
                    .map(action)
                    .collect(),
                values: Vec::new(),
                logps: vec![-1.0; request.len()],
                policy_version: 0,
            })
        }
    }

    #[test]
    fn motion_tells_the_agents_and_instances_apart_and_sees_a_move_two_steps_on() {
        let config = ExperimentConfig::load(
            "[env]\nname = \"simple_reference\"\n[trigger]\nmode = \"always\"\n",
            &[],
        )
        .expect("config");
        let mut worker = RolloutWorker::new(&config, MOVE_AT.len(), 3).expect("worker");
        let rollout = worker
            .collect(25, &mut LateMover { step: 0 })
            .expect("rollout");
        let mut tally = MotionTally::default();
        tally.add(&config, &rollout);
        let motion = tally.motion().expect("motion");
        // By hand: agent 0 never moves (5 still); agent 1's move at step t shows at the position
        // before step t + 2 (0.05, not within), and is past 0.05 before step t + 3, so its moves
        // at steps 20, 21 and 22 leave the start and those at 24 and 25 do not show: 2 still.
        assert_eq!(motion.still_share, 7.0 / 10.0);
        // 5 x 25 steps without a move for agent 0, 5 x 24 for agent 1, of 250.
        assert_eq!(motion.no_move_share, Some(245.0 / 250.0));
        // Last moves 0, 0, 0, 0, 0, 20, 21, 22, 24, 25: the middle two are 0 and 20.
        assert_eq!(motion.last_move_median, Some(10.0));
    }

    #[test]
    fn motion_counts_the_moves_and_the_agents_that_stay_where_they_started() {
        // Right at every step: a move at each of the 25 steps, and after three steps of it an
        // agent is 0.05 + 0.0875 from its start (velocity 0.5 then 0.875, times DT).
        let right = motion_of("simple_spread", 2);
        assert_eq!(right.still_share, 0.0);
        assert_eq!(right.no_move_share, Some(0.0));
        assert_eq!(right.last_move_median, Some(25.0));
        assert_eq!(right.still_within, STILL_WITHIN);
        // simple_reference's action 5 k + m says symbol k and moves by m: saying 3 without moving
        // is no move at all, and its agents do not collide, so none leaves its start.
        let silent = motion_of("simple_reference", 5 * 3);
        assert_eq!(silent.still_share, 1.0);
        assert_eq!(silent.no_move_share, Some(1.0));
        assert_eq!(silent.last_move_median, Some(0.0));
        // Saying 3 and moving up is a move.
        let up = motion_of("simple_reference", 5 * 3 + 4);
        assert_eq!(
            (up.still_share, up.no_move_share, up.last_move_median),
            (0.0, Some(0.0), Some(25.0))
        );
    }

    #[test]
    fn motion_is_measured_on_the_particle_tasks_only() {
        let config =
            ExperimentConfig::load("[env]\nname = \"single_integrator\"\n", &[]).expect("config");
        let mut worker = RolloutWorker::new(&config, 2, 3).expect("worker");
        let rollout = worker
            .collect(
                config.env.spec().max_steps,
                &mut etmapg_common::policy::ConstantPolicy {
                    action: 0,
                    logp: -1.0,
                    policy_version: 0,
                },
            )
            .expect("rollout");
        let mut tally = MotionTally::default();
        tally.add(&config, &rollout);
        assert_eq!(tally.motion(), None);
    }

    #[test]
    fn the_median_of_an_even_count_is_the_mean_of_the_middle_two() {
        assert_eq!(median(&mut [3, 1, 10, 2]), 2.5);
        assert_eq!(median(&mut [7, 0, 4]), 4.0);
        assert!(median(&mut []).is_nan());
    }
}
