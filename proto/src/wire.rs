//! Between the in-memory types and the wire: rollouts cut into `RolloutPart`s and put back
//! together, weights as named little-endian tensors, Act requests and responses.

use crate as proto;
use etmapg_common::FieldError;
use etmapg_common::model::Weights;
use etmapg_common::policy::{ActRequest, ActResponse};
use etmapg_common::trajectory::{
    AgentsState, EpisodeStats, Rollout, StepDims, Width, rollout_values,
};

/// A value of a rollout's per-step array and its form in a `RolloutPart`.
trait StepValue: Copy {
    type Wire: Copy;
    fn to_wire(self) -> Self::Wire;
    fn from_wire(wire: Self::Wire) -> Self;
}

macro_rules! same_on_the_wire {
    ($($ty:ty),*) => {$(
        impl StepValue for $ty {
            type Wire = $ty;
            fn to_wire(self) -> $ty {
                self
            }
            fn from_wire(wire: $ty) -> $ty {
                wire
            }
        }
    )*};
}

same_on_the_wire!(f32, u32, bool);

/// A held action travels as `sint32`, -1 for none.
impl StepValue for Option<u32> {
    type Wire = i32;
    fn to_wire(self) -> i32 {
        self.map_or(-1, |a| a as i32)
    }
    fn from_wire(wire: i32) -> Self {
        u32::try_from(wire).ok()
    }
}

fn to_wire<T: StepValue>(values: &[T]) -> Vec<T::Wire> {
    values.iter().map(|&v| v.to_wire()).collect()
}

fn extend_from_wire<T: StepValue>(values: &mut Vec<T>, wire: &[T::Wire]) {
    values.extend(wire.iter().map(|&w| T::from_wire(w)));
}

macro_rules! wire_step_arrays {
    ($( $(#[doc = $doc:literal])* $name:ident: $ty:ty, $width:ident; )*) => {
        /// Copies steps `t0..t1` of every per-step array of `rollout` into `part`.
        fn slice_step_arrays(rollout: &Rollout, t0: usize, t1: usize, part: &mut proto::RolloutPart) {
            let dims = rollout.step_dims();
            $(
                let per = Width::$width.per_step(dims);
                part.$name = to_wire(&rollout.$name[t0 * per..t1 * per]);
            )*
        }

        /// Every per-step array of `part`: its name, length and width.
        fn part_step_arrays(part: &proto::RolloutPart) -> Vec<(&'static str, usize, Width)> {
            vec![$((stringify!($name), part.$name.len(), Width::$width)),*]
        }

        /// Appends the per-step arrays of `part` to those of `rollout`.
        fn extend_step_arrays(rollout: &mut Rollout, part: &proto::RolloutPart) {
            $( extend_from_wire(&mut rollout.$name, &part.$name); )*
        }
    };
}

etmapg_common::with_step_arrays!(wire_step_arrays);

/// Cuts `rollout` into parts of at most `max_steps` consecutive steps. Episodes, gaps and Act
/// counts travel in the last part, with the bootstrap state (a reader adds them up over all
/// parts, so another writer may spread them).
pub fn rollout_parts(
    rollout: &Rollout,
    session_id: u64,
    rollout_seq: u64,
    max_steps: usize,
) -> Vec<proto::RolloutPart> {
    let steps = rollout.steps;
    let max_steps = max_steps.max(1);
    let mut parts = Vec::new();
    let mut t0 = 0;
    while t0 < steps || (steps == 0 && parts.is_empty()) {
        let t1 = (t0 + max_steps).min(steps);
        let last = t1 == steps;
        let mut part = proto::RolloutPart {
            session_id,
            rollout_seq,
            t0: t0 as u32,
            steps: (t1 - t0) as u32,
            total_steps: steps as u32,
            num_envs: rollout.num_envs as u32,
            n_agents: rollout.n_agents as u32,
            obs_dim: rollout.obs_dim as u32,
            action_dim: rollout.action_dim as u32,
            policy_version: rollout.policy_version[t0..t1].to_vec(),
            finals: rollout
                .finals
                .iter()
                .filter(|f| (t0..t1).contains(&f.step))
                .map(state_to_wire)
                .collect(),
            last,
            ..Default::default()
        };
        slice_step_arrays(rollout, t0, t1, &mut part);
        if last {
            part.episodes = rollout.episodes.iter().map(episode_to_wire).collect();
            part.inter_event_steps = rollout.inter_event_steps.clone();
            part.act_requests = rollout.act_requests;
            part.act_bytes_up = rollout.act_bytes_up;
            part.act_bytes_down = rollout.act_bytes_down;
            part.next = Some(state_to_wire(&rollout.next));
        }
        parts.push(part);
        t0 = t1;
    }
    parts
}

/// The values of the whole rollout a part declares ([`rollout_values`] of its `total_steps`,
/// `num_envs`, `n_agents`, `obs_dim` and `action_dim`).
pub fn values_in(part: &proto::RolloutPart) -> Option<usize> {
    rollout_values(
        part.total_steps as usize,
        part.num_envs as usize,
        part.n_agents as usize,
        part.obs_dim as usize,
        part.action_dim as usize,
    )
}

/// Puts a rollout back together from its parts, in order. Shapes and values are checked later
/// by [`Rollout::validate`]; this checks only that the parts fit together.
#[derive(Debug, Default)]
pub struct RolloutAssembler {
    rollout: Option<Rollout>,
    session_id: u64,
    rollout_seq: u64,
    done: bool,
}

impl RolloutAssembler {
    /// Adds the next part; an error says why it does not continue the rollout.
    pub fn push(&mut self, part: proto::RolloutPart) -> Result<(), FieldError> {
        if self.done {
            return Err(FieldError::whole("a part after the last one"));
        }
        let rollout = match &mut self.rollout {
            None => {
                if part.t0 != 0 {
                    return Err(FieldError::whole(format!(
                        "the first part starts at step {}",
                        part.t0
                    )));
                }
                // Every count below is at most this product: once it fits, none overflows.
                if values_in(&part).is_none() {
                    return Err(FieldError::new(
                        "shape",
                        format!(
                            "{} steps x {} instances x {} agents x {} obs is too large to count",
                            part.total_steps, part.num_envs, part.n_agents, part.obs_dim
                        ),
                    ));
                }
                self.session_id = part.session_id;
                self.rollout_seq = part.rollout_seq;
                self.rollout.insert(Rollout {
                    steps: part.total_steps as usize,
                    num_envs: part.num_envs as usize,
                    n_agents: part.n_agents as usize,
                    obs_dim: part.obs_dim as usize,
                    action_dim: part.action_dim as usize,
                    ..Rollout::default()
                })
            }
            Some(rollout) => rollout,
        };
        let received = rollout.policy_version.len();
        let fits = part.session_id == self.session_id
            && part.rollout_seq == self.rollout_seq
            && part.t0 as usize == received
            && part.total_steps as usize == rollout.steps
            && part.num_envs as usize == rollout.num_envs
            && part.n_agents as usize == rollout.n_agents
            && part.obs_dim as usize == rollout.obs_dim
            && part.action_dim as usize == rollout.action_dim
            && part.policy_version.len() == part.steps as usize
            && received + part.steps as usize <= rollout.steps;
        if !fits {
            return Err(FieldError::whole(format!(
                "part at step {} does not continue the rollout (received {received} steps)",
                part.t0
            )));
        }
        // Each part holds exactly its own steps, so that an upload can never buffer more than
        // its declared shape; the whole rollout's values are checked by `Rollout::validate`.
        let steps = part.steps as usize;
        if steps == 0 && !part.last {
            return Err(FieldError::whole(format!(
                "part at step {}: no steps",
                part.t0
            )));
        }
        let dims = StepDims {
            boards: true,
            ..rollout.step_dims()
        };
        for (name, got, width) in part_step_arrays(&part) {
            let want = steps * width.per_step(dims);
            if width == Width::Board && got != want && got != 0 {
                return Err(FieldError::new(
                    name,
                    format!(
                        "the part at step {} needs {want} values or none, got {got}",
                        part.t0
                    ),
                ));
            }
            if width != Width::Board && got != want {
                return Err(FieldError::new(
                    name,
                    format!(
                        "the part at step {} of {steps} steps needs {want} values, got {got}",
                        part.t0
                    ),
                ));
            }
        }
        // A rollout has at most one episode end and one truncation state per instance-step, and
        // one inter-event gap per agent-step, whichever parts carry them.
        let instance_steps = rollout.steps * rollout.num_envs;
        let bounded = [
            (
                "finals",
                rollout.finals.len() + part.finals.len(),
                instance_steps,
            ),
            (
                "episodes",
                rollout.episodes.len() + part.episodes.len(),
                instance_steps,
            ),
            (
                "inter_event_steps",
                rollout.inter_event_steps.len() + part.inter_event_steps.len(),
                instance_steps * rollout.n_agents,
            ),
        ];
        for (name, got, most) in bounded {
            if got > most {
                return Err(FieldError::new(
                    name,
                    format!(
                        "a rollout of {} steps x {} instances holds at most {most}, got {got}",
                        rollout.steps, rollout.num_envs
                    ),
                ));
            }
        }
        extend_step_arrays(rollout, &part);
        rollout
            .policy_version
            .extend_from_slice(&part.policy_version);
        rollout
            .finals
            .extend(part.finals.iter().map(state_from_wire));
        // What a part says about its own steps adds up over the parts.
        rollout
            .episodes
            .extend(part.episodes.iter().map(episode_from_wire));
        rollout
            .inter_event_steps
            .extend_from_slice(&part.inter_event_steps);
        rollout.act_requests += part.act_requests;
        rollout.act_bytes_up += part.act_bytes_up;
        rollout.act_bytes_down += part.act_bytes_down;
        if part.last {
            if rollout.policy_version.len() != rollout.steps {
                return Err(FieldError::whole(format!(
                    "the last part ends at step {} of {}",
                    rollout.policy_version.len(),
                    rollout.steps
                )));
            }
            rollout.next = part
                .next
                .as_ref()
                .map(state_from_wire)
                .ok_or_else(|| FieldError::whole("the last part has no bootstrap state"))?;
            self.done = true;
        }
        Ok(())
    }

    pub fn session_id(&self) -> u64 {
        self.session_id
    }

    pub fn rollout_seq(&self) -> u64 {
        self.rollout_seq
    }

    /// Whether any part arrived.
    pub fn started(&self) -> bool {
        self.rollout.is_some()
    }

    /// The rollout, if its last part arrived.
    pub fn finish(self) -> Option<Rollout> {
        if self.done { self.rollout } else { None }
    }
}

fn state_to_wire(state: &AgentsState) -> proto::AgentsState {
    proto::AgentsState {
        step: state.step as u32,
        env: state.env as u32,
        obs: state.obs.clone(),
        held: state
            .held
            .iter()
            .map(|h| h.map_or(-1, |a| a as i32))
            .collect(),
        held_value: state.held_value.clone(),
        since_event: state.since_event.clone(),
    }
}

fn state_from_wire(state: &proto::AgentsState) -> AgentsState {
    AgentsState {
        step: state.step as usize,
        env: state.env as usize,
        obs: state.obs.clone(),
        held: state.held.iter().map(|&h| u32::try_from(h).ok()).collect(),
        held_value: state.held_value.clone(),
        since_event: state.since_event.clone(),
    }
}

fn episode_to_wire(e: &EpisodeStats) -> proto::EpisodeStats {
    proto::EpisodeStats {
        env_return: e.env_return,
        penalised_events: e.penalised_events,
        trigger_rate: e.trigger_rate,
        length: e.length,
    }
}

fn episode_from_wire(e: &proto::EpisodeStats) -> EpisodeStats {
    EpisodeStats {
        env_return: e.env_return,
        penalised_events: e.penalised_events,
        trigger_rate: e.trigger_rate,
        length: e.length,
    }
}

/// Weights as named little-endian float32 tensors.
pub fn weights_to_wire(version: u64, weights: &Weights) -> proto::Weights {
    proto::Weights {
        policy_version: version,
        tensors: weights
            .tensors
            .iter()
            .map(|(name, (shape, values))| proto::Tensor {
                name: name.clone(),
                shape: shape.iter().map(|&d| d as u32).collect(),
                data: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
            })
            .collect(),
    }
}

/// The inverse of [`weights_to_wire`]; an error names a tensor whose data does not fit its
/// shape or holds non-finite values.
pub fn weights_from_wire(weights: &proto::Weights) -> Result<(u64, Weights), String> {
    let mut out = Weights::default();
    for tensor in &weights.tensors {
        let shape: Vec<usize> = tensor.shape.iter().map(|&d| d as usize).collect();
        let count: usize = shape.iter().product();
        if tensor.data.len() != count * 4 {
            return Err(format!(
                "tensor {}: {} bytes for shape {shape:?}",
                tensor.name,
                tensor.data.len()
            ));
        }
        let values: Vec<f32> = tensor
            .data
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        if values.iter().any(|v| !v.is_finite()) {
            return Err(format!("tensor {}: non-finite values", tensor.name));
        }
        out.tensors.insert(tensor.name.clone(), (shape, values));
    }
    Ok((weights.policy_version, out))
}

pub fn act_request_to_wire(session_id: u64, request: &ActRequest) -> proto::ActRequest {
    proto::ActRequest {
        session_id,
        envs: request.envs.clone(),
        agents: request.agents.clone(),
        obs: request.obs.clone(),
    }
}

/// The request without its session (which the policy server takes apart).
impl From<proto::ActRequest> for ActRequest {
    fn from(request: proto::ActRequest) -> Self {
        ActRequest {
            envs: request.envs,
            agents: request.agents,
            obs: request.obs,
        }
    }
}

impl From<ActResponse> for proto::ActResponse {
    fn from(response: ActResponse) -> Self {
        proto::ActResponse {
            actions: response.actions,
            values: response.values,
            logps: response.logps,
            policy_version: response.policy_version,
        }
    }
}

impl From<proto::ActResponse> for ActResponse {
    fn from(response: proto::ActResponse) -> Self {
        ActResponse {
            actions: response.actions,
            values: response.values,
            logps: response.logps,
            policy_version: response.policy_version,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use etmapg_common::config::ExperimentConfig;
    use etmapg_common::policy::ConstantPolicy;
    use etmapg_common::worker::RolloutWorker;

    fn rollout(config: &str, steps: usize) -> Rollout {
        let config = ExperimentConfig::load(config, &[]).expect("config");
        let mut worker = RolloutWorker::new(&config, 3, 5).expect("worker");
        worker
            .collect(
                steps,
                &mut ConstantPolicy {
                    action: 1,
                    logp: -0.5,
                    policy_version: 7,
                },
            )
            .expect("rollout")
    }

    #[test]
    fn parts_reassemble_to_the_same_rollout() {
        // 60 steps of 25-step episodes: truncations fall into the second and third parts.
        let original = rollout(
            "[env]\nname = \"simple_spread\"\nmax_cycles = 25\n[trigger]\nmode = \"attention\"\n",
            60,
        );
        assert_eq!(original.finals.len(), 6);
        for max_steps in [1, 7, 25, 60, 100] {
            let parts = rollout_parts(&original, 3, 9, max_steps);
            assert_eq!(parts.len(), 60_usize.div_ceil(max_steps.min(60)));
            assert!(parts.iter().rev().skip(1).all(|p| !p.last));
            let mut assembler = RolloutAssembler::default();
            for part in parts {
                assembler.push(part).expect("fits");
            }
            assert_eq!(assembler.finish().expect("complete"), original);
        }
    }

    #[test]
    fn an_incomplete_or_disordered_upload_is_not_a_rollout() {
        let original = rollout("[env]\nname = \"matrix_game\"\n", 10);
        let parts = rollout_parts(&original, 1, 0, 4);
        let mut cut = RolloutAssembler::default();
        cut.push(parts[0].clone()).expect("fits");
        cut.push(parts[1].clone()).expect("fits");
        assert!(cut.finish().is_none());

        let mut skipped = RolloutAssembler::default();
        skipped.push(parts[0].clone()).expect("fits");
        let err = skipped.push(parts[2].clone()).expect_err("a gap");
        assert!(err.to_string().contains("does not continue"), "{err}");

        let mut late = RolloutAssembler::default();
        assert!(late.push(parts[1].clone()).is_err());
    }

    #[test]
    fn episodes_gaps_and_act_counts_add_up_over_the_parts_that_carry_them() {
        // 60 steps of 25-step episodes over 3 instances: 6 episodes end.
        let original = rollout("[env]\nname = \"simple_spread\"\nmax_cycles = 25\n", 60);
        assert_eq!(original.episodes.len(), 6);
        assert!(original.act_requests > 0 && !original.inter_event_steps.is_empty());
        let mut parts = rollout_parts(&original, 3, 9, 30);
        assert_eq!(parts.len(), 2);
        // Another writer reports the first half of each list, and 5 of the counts, early.
        let (first, last) = parts.split_at_mut(1);
        let (first, last) = (&mut first[0], &mut last[0]);
        first.episodes = last.episodes.drain(..3).collect();
        let gaps = last.inter_event_steps.len() / 2;
        first.inter_event_steps = last.inter_event_steps.drain(..gaps).collect();
        (first.act_requests, last.act_requests) = (5, last.act_requests - 5);
        (first.act_bytes_up, last.act_bytes_up) = (5, last.act_bytes_up - 5);
        (first.act_bytes_down, last.act_bytes_down) = (5, last.act_bytes_down - 5);
        let mut assembler = RolloutAssembler::default();
        for part in parts {
            assembler.push(part).expect("fits");
        }
        assert_eq!(assembler.finish().expect("complete"), original);
    }

    #[test]
    fn a_part_holds_exactly_its_own_steps() {
        let original = rollout("[env]\nname = \"matrix_game\"\n", 10);
        let parts = rollout_parts(&original, 1, 0, 4);
        // Values beyond the part's steps: refused at once, not buffered.
        let mut long = parts[0].clone();
        long.obs.extend_from_slice(&[0.0; 1000]);
        let err = RolloutAssembler::default()
            .push(long)
            .expect_err("too long");
        assert!(err.to_string().starts_with("obs:"), "{err}");
        // A part of no steps cannot stand in for the rest.
        let mut empty = parts[1].clone();
        empty.steps = 0;
        empty.policy_version.clear();
        let mut assembler = RolloutAssembler::default();
        assembler.push(parts[0].clone()).expect("fits");
        let err = assembler.push(empty).expect_err("empty");
        assert!(err.to_string().contains("no steps"), "{err}");
        // More episode ends than the rollout's instance-steps.
        let mut crowded = parts[0].clone();
        crowded.episodes = vec![proto::EpisodeStats::default(); 10 * 3 + 1];
        let err = RolloutAssembler::default()
            .push(crowded)
            .expect_err("crowded");
        assert!(err.to_string().starts_with("episodes:"), "{err}");
    }

    #[test]
    fn weights_round_trip_and_refuse_torn_tensors() {
        let mut weights = Weights::default();
        weights.tensors.insert(
            "a.weight".into(),
            (vec![2, 3], vec![0.5, -1.0, 2.0, 3.5, 1e-8, -0.0]),
        );
        let wire = weights_to_wire(4, &weights);
        assert_eq!(weights_from_wire(&wire).expect("fits"), (4, weights));
        let mut torn = wire.clone();
        torn.tensors[0].data.pop();
        assert!(
            weights_from_wire(&torn)
                .expect_err("torn")
                .contains("a.weight")
        );
        let mut nan = wire;
        nan.tensors[0].data[..4].copy_from_slice(&f32::NAN.to_le_bytes());
        assert!(weights_from_wire(&nan).is_err());
    }

    #[test]
    fn act_requests_and_responses_cross_the_wire_unchanged() {
        let request = ActRequest {
            envs: vec![0, 3],
            agents: vec![2, 1],
            obs: vec![0.5, -1.25, 3.0, 0.0],
        };
        let wire = act_request_to_wire(9, &request);
        assert_eq!(
            (wire.session_id, &wire.envs, &wire.agents),
            (9, &vec![0, 3], &vec![2, 1])
        );
        assert_eq!(ActRequest::from(wire), request);
        let response = ActResponse {
            actions: vec![4, 0],
            values: Vec::new(),
            logps: vec![-0.25, -1.5],
            policy_version: 17,
        };
        let wire = proto::ActResponse::from(response.clone());
        assert_eq!((&wire.actions, wire.policy_version), (&vec![4, 0], 17));
        assert_eq!(ActResponse::from(wire), response);
        // A continuous answer: two values per entry, no indices.
        let response = ActResponse {
            actions: Vec::new(),
            values: vec![0.5, -2.0, 1.25, 0.0],
            logps: vec![1.5, -0.75],
            policy_version: 3,
        };
        let wire = proto::ActResponse::from(response.clone());
        assert_eq!(wire.values, vec![0.5, -2.0, 1.25, 0.0]);
        assert_eq!(ActResponse::from(wire), response);
    }

    #[test]
    fn a_part_declaring_a_shape_too_large_to_count_is_an_error_not_a_panic() {
        let part = proto::RolloutPart {
            total_steps: u32::MAX,
            num_envs: u32::MAX,
            n_agents: u32::MAX,
            obs_dim: u32::MAX,
            steps: 1,
            policy_version: vec![0],
            ..Default::default()
        };
        assert_eq!(values_in(&part), None);
        let err = RolloutAssembler::default()
            .push(part)
            .expect_err("too large to count");
        assert!(err.to_string().starts_with("shape: "), "{err}");
        let small = proto::RolloutPart {
            total_steps: 3,
            num_envs: 2,
            n_agents: 4,
            obs_dim: 0,
            ..Default::default()
        };
        assert_eq!(values_in(&small), Some(24));
    }
}
