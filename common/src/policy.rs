//! The actor's side of the policy server: an actor asks for actions only for the agents whose
//! trigger fired, all its instances in one request, and gets their actions with what the
//! trajectory needs. In one process the server is called directly; over the network the same
//! request travels as `PolicyService.Act`.

/// Actions wanted for the triggered agents of one actor step.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ActRequest {
    /// Instance of each triggered agent.
    pub envs: Vec<u32>,
    /// Agent index of each triggered agent.
    pub agents: Vec<u32>,
    /// Their observations, `[entry][obs_dim]`.
    pub obs: Vec<f32>,
}

/// The policy server's answer, entry by entry: a discrete action each, or with continuous
/// actions `action_dim` values each.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ActResponse {
    /// Discrete actions (empty with continuous ones).
    pub actions: Vec<u32>,
    /// Continuous actions, `[entry][action_dim]`, as sampled (empty with discrete ones).
    pub values: Vec<f32>,
    /// Log-probability of each sampled action under the behaviour policy.
    pub logps: Vec<f32>,
    /// Version of the weights that sampled them.
    pub policy_version: u64,
}

impl ActRequest {
    /// Bytes of the request's payload: per entry two 4-byte indices and the float32 observation.
    pub fn payload_bytes(&self) -> u64 {
        Self::payload_bytes_of(self.envs.len(), self.obs.len())
    }

    /// The payload bytes of a request of `entries` triggered agents and `obs_values` observation
    /// values in all.
    pub fn payload_bytes_of(entries: usize, obs_values: usize) -> u64 {
        (entries * 8 + obs_values * 4) as u64
    }

    pub fn len(&self) -> usize {
        self.envs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    pub fn clear(&mut self) {
        self.envs.clear();
        self.agents.clear();
        self.obs.clear();
    }
}

impl ActResponse {
    /// Bytes of the response's payload: per entry a 4-byte log-probability and a 4-byte action
    /// (or 4 bytes per value of a continuous one), and the 8-byte version.
    pub fn payload_bytes(&self) -> u64 {
        let entries = self.logps.len();
        let values_per_entry = if self.values.is_empty() {
            1
        } else {
            self.values.len() / entries.max(1)
        };
        Self::payload_bytes_of(entries, values_per_entry, 1)
    }

    /// The payload bytes of `responses` responses with `entries` actions in all, each of
    /// `values_per_entry` 4-byte values (1 for a discrete action).
    pub fn payload_bytes_of(entries: usize, values_per_entry: usize, responses: usize) -> u64 {
        (entries * (4 + 4 * values_per_entry) + responses * 8) as u64
    }
}

/// Something that answers Act requests.
pub trait PolicyClient {
    fn act(&mut self, request: &ActRequest) -> anyhow::Result<ActResponse>;
}

/// Answers every agent with the same action and log-probability: rollouts of the right shape
/// for tests and benchmarks, without a model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConstantPolicy {
    pub action: u32,
    pub logp: f32,
    pub policy_version: u64,
}

impl PolicyClient for ConstantPolicy {
    fn act(&mut self, request: &ActRequest) -> anyhow::Result<ActResponse> {
        Ok(ActResponse {
            actions: vec![self.action; request.len()],
            values: Vec::new(),
            logps: vec![self.logp; request.len()],
            policy_version: self.policy_version,
        })
    }
}
