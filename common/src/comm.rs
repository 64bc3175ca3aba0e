//! Who hears whom in AET: the communication graph of `trigger.comm_graph`, built at every step
//! from what each agent observes. An agent's attention sees the board entries (the latest
//! messages) of the agents it hears, and always its own ([`Heard`]); the others' entries are
//! masked out of its attention scores or, when it hears few, not gathered at all ([`Gather`]), so
//! they contribute nothing. The graph is read from the hearer's own
//! observation at the step, which the policy server has when it answers and the learner has in
//! the rollout, so both build the same mask. A message is counted once per agent that hears its
//! sender at the step it is sent.

use crate::config::{CommGraph, ExperimentConfig};

/// What a masked attention score is set to: its softmax weight is exactly 0.
pub const MASKED: f32 = -1e9;

/// Gathered entries cost more per entry than a whole board (each query gets its own copies of
/// the keys and values it reads, where a board shares them; its scores are element-wise products,
/// not one matrix product), so an attention gathers only when every query hears at most
/// `1 / GATHER_BELOW` of the team (docs/BENCHMARKS.md measures both).
pub const GATHER_BELOW: usize = 4;

/// A graph other than the complete one.
#[derive(Debug, Clone, PartialEq)]
pub struct Neighbours {
    graph: CommGraph,
    radius: f64,
    k: usize,
    n_agents: usize,
    /// Where the other agents' relative positions start in an observation.
    others_at: usize,
}

impl Neighbours {
    /// The config's graph, `None` for the complete graph (no mask at all).
    pub fn of(config: &ExperimentConfig) -> Option<Self> {
        let graph = config.trigger.comm_graph;
        if graph.is_full() {
            return None;
        }
        Some(Self {
            graph,
            radius: config.trigger.comm_radius.unwrap_or(0.0),
            k: config.trigger.comm_k.unwrap_or(0),
            n_agents: config.env.spec().n_agents,
            others_at: config.env.other_agents_offset().unwrap_or(0),
        })
    }

    /// Whether agent `i`, observing `obs` at this step, hears agent `j` (an agent always sees
    /// its own latest message). No allocation: this runs for every sample of every update.
    pub fn hears(&self, i: usize, obs: &[f32], j: usize) -> bool {
        if j == i {
            return true;
        }
        // In the observation the other agents come in index order, skipping i.
        let squared = |slot: usize| {
            let at = self.others_at + 2 * slot;
            let (dx, dy) = (f64::from(obs[at]), f64::from(obs[at + 1]));
            dx * dx + dy * dy
        };
        let slot = if j < i { j } else { j - 1 };
        match self.graph {
            CommGraph::Full => true,
            CommGraph::Chain => j.abs_diff(i) <= 1,
            CommGraph::Nobody => false,
            CommGraph::Radius => squared(slot) <= self.radius * self.radius,
            CommGraph::Nearest => {
                // One of the k nearest: fewer than k others come before it (ties go to the lower
                // index).
                let d = squared(slot);
                let before = (0..self.n_agents - 1)
                    .filter(|&t| squared(t).total_cmp(&d).then(t.cmp(&slot)).is_lt())
                    .count();
                before < self.k
            }
        }
    }

    /// Appends the agents that agent `i`, observing `obs`, hears at this step (itself included),
    /// in index order.
    pub fn push_heard(&self, i: usize, obs: &[f32], heard: &mut Vec<u32>) {
        heard.extend((0..self.n_agents as u32).filter(|&j| self.hears(i, obs, j as usize)));
    }

    /// How many other agents hear agent `sender` at a step, from every agent's observation at
    /// it (`joint_obs`, one instance's `n_agents` observations).
    pub fn receivers(&self, sender: usize, joint_obs: &[f32]) -> u64 {
        let obs_dim = joint_obs.len() / self.n_agents;
        (0..self.n_agents)
            .filter(|&j| {
                j != sender && self.hears(j, &joint_obs[j * obs_dim..(j + 1) * obs_dim], sender)
            })
            .count() as u64
    }
}

/// The agents each of a sequence of hearers hears at its step, flat: hearer `k`'s at
/// `agents[starts[k]..starts[k + 1]]`, one allocation for all of them.
#[derive(Debug, Clone, PartialEq)]
pub struct Heard {
    agents: Vec<u32>,
    starts: Vec<usize>,
}

impl Heard {
    /// Room for `hearers` hearers, each hearing a few.
    pub fn with_capacity(hearers: usize) -> Self {
        let mut starts = Vec::with_capacity(hearers + 1);
        starts.push(0);
        Self {
            agents: Vec::with_capacity(hearers * 3),
            starts,
        }
    }

    /// Appends hearer `i` of `graph`, observing `obs`.
    pub fn push(&mut self, graph: &Neighbours, i: usize, obs: &[f32]) {
        graph.push_heard(i, obs, &mut self.agents);
        self.starts.push(self.agents.len());
    }

    /// The agents hearer `k` hears, in index order.
    pub fn of(&self, k: usize) -> &[u32] {
        &self.agents[self.starts[k]..self.starts[k + 1]]
    }
}

/// What each query of an attention reads on a graph other than the complete one. When every
/// query hears at most `n / GATHER_BELOW` agents, only the board entries it hears, gathered into
/// a row of `width` (the longest list), a short list padded with its first entry under a
/// [`MASKED`] score: the attention then costs what the graph's degree says, not the team's size.
/// Otherwise every query reads its whole board in entry order, the entries it does not hear
/// masked: the complete graph's computation with a mask (with no entry masked, exactly the
/// complete graph's).
#[derive(Debug, Clone, PartialEq)]
pub struct Gather {
    /// `queries x width` indices into the table of messages.
    pub index: Vec<u32>,
    /// `queries x width` scores added: 0 for an entry heard, [`MASKED`] for one not heard.
    pub mask: Vec<f32>,
    pub width: usize,
}

impl Gather {
    /// The gather for `queries`, each the agents it hears (non-empty, in index order, below
    /// `n`) and where its board's `n` entries start in the table of messages.
    pub fn of(queries: &[(&[u32], u32)], n: usize) -> Self {
        let longest = queries
            .iter()
            .map(|(heard, _)| heard.len())
            .max()
            .unwrap_or(0);
        let width = if longest * GATHER_BELOW <= n {
            longest
        } else {
            n
        };
        let mut index = Vec::with_capacity(queries.len() * width);
        let mut mask = Vec::with_capacity(queries.len() * width);
        for &(heard, base) in queries {
            if width < n {
                index.extend(heard.iter().map(|j| base + j));
                mask.extend(std::iter::repeat_n(0.0, heard.len()));
                let pad = width - heard.len();
                index.extend(std::iter::repeat_n(base + heard[0], pad));
                mask.extend(std::iter::repeat_n(MASKED, pad));
            } else {
                index.extend((0..n as u32).map(|j| base + j));
                let mut next = heard.iter().peekable();
                mask.extend((0..n as u32).map(|j| {
                    if next.next_if_eq(&&j).is_some() {
                        0.0
                    } else {
                        MASKED
                    }
                }));
            }
        }
        Self { index, mask, width }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 4-agent simple_spread observation of agent `i` at `pos[i]`: only the other agents'
    /// offsets matter here.
    fn spread_obs(i: usize, pos: &[[f32; 2]]) -> Vec<f32> {
        let n = pos.len();
        let mut obs = vec![0.0; 4 + 2 * n + 4 * (n - 1)];
        let mut at = 4 + 2 * n;
        for (j, p) in pos.iter().enumerate() {
            if j != i {
                obs[at] = p[0] - pos[i][0];
                obs[at + 1] = p[1] - pos[i][1];
                at += 2;
            }
        }
        obs
    }

    fn neighbours(graph: &str, extra: &str) -> Neighbours {
        let text = format!(
            "[env]\nname = \"simple_spread\"\nn_agents = 4\n[trigger]\nmode = \"attention\"\n\
             comm_graph = \"{graph}\"\n{extra}"
        );
        Neighbours::of(&ExperimentConfig::load(&text, &[]).expect("a valid config"))
            .expect("a graph")
    }

    // Agents on a line at x = 0, 0.3, 1.0, 1.2: distances 0.3, 0.7, 0.2, 1.0, 1.2, 0.9.
    const POS: [[f32; 2]; 4] = [[0.0, 0.0], [0.3, 0.0], [1.0, 0.0], [1.2, 0.0]];

    fn heard(n: &Neighbours, i: usize) -> Vec<bool> {
        (0..4)
            .map(|j| n.hears(i, &spread_obs(i, &POS), j))
            .collect()
    }

    #[test]
    fn a_radius_hears_the_agents_within_it_and_itself() {
        let n = neighbours("radius", "comm_radius = 0.5\n");
        assert_eq!(heard(&n, 0), [true, true, false, false]);
        assert_eq!(heard(&n, 1), [true, true, false, false]);
        assert_eq!(heard(&n, 2), [false, false, true, true]);
        assert_eq!(heard(&n, 3), [false, false, true, true]);
        // Agent 1 is heard by agent 0 only; agent 2 by agent 3 only.
        let joint: Vec<f32> = (0..4).flat_map(|i| spread_obs(i, &POS)).collect();
        assert_eq!(n.receivers(1, &joint), 1);
        assert_eq!(n.receivers(2, &joint), 1);
        let mut heard = Vec::new();
        n.push_heard(0, &spread_obs(0, &POS), &mut heard);
        n.push_heard(2, &spread_obs(2, &POS), &mut heard);
        assert_eq!(heard, [0, 1, 2, 3]);
    }

    #[test]
    fn a_gather_pads_every_list_to_the_longest_with_masked_copies_of_its_first_entry() {
        // Boards of 12 entries at 0, 12 and 24 of the table; nobody hears more than 3 = 12 / 4.
        let queries: [(&[u32], u32); 3] = [(&[0, 1], 0), (&[2], 12), (&[0, 2, 3], 24)];
        let gather = Gather::of(&queries, 12);
        assert_eq!(gather.width, 3);
        assert_eq!(gather.index, [0, 1, 0, 14, 14, 14, 24, 26, 27]);
        assert_eq!(
            gather.mask,
            [0.0, 0.0, MASKED, 0.0, MASKED, MASKED, 0.0, 0.0, 0.0]
        );
        // A query hears more than a quarter of the team: every query reads its whole board,
        // masked.
        let queries: [(&[u32], u32); 2] = [(&[0, 2], 0), (&[1], 3)];
        let gather = Gather::of(&queries, 3);
        assert_eq!(gather.width, 3);
        assert_eq!(gather.index, [0, 1, 2, 3, 4, 5]);
        assert_eq!(gather.mask, [0.0, MASKED, 0.0, MASKED, 0.0, MASKED]);
    }

    #[test]
    fn nearest_hears_the_k_closest_and_is_not_symmetric() {
        let n = neighbours("nearest", "comm_k = 1\n");
        assert_eq!(heard(&n, 0), [true, true, false, false]);
        assert_eq!(heard(&n, 1), [true, true, false, false]);
        assert_eq!(heard(&n, 2), [false, false, true, true]);
        assert_eq!(heard(&n, 3), [false, false, true, true]);
        let n = neighbours("nearest", "comm_k = 2\n");
        // Agent 1's two nearest: 0 (0.3) and 2 (0.7); agent 3's: 2 (0.2) and 1 (0.9).
        assert_eq!(heard(&n, 1), [true, true, true, false]);
        assert_eq!(heard(&n, 3), [false, true, true, true]);
        let joint: Vec<f32> = (0..4).flat_map(|i| spread_obs(i, &POS)).collect();
        // Agent 1 is among the two nearest of 0 (1, 2), of 2 (3, 1) and of 3 (2, 1).
        assert_eq!(n.receivers(1, &joint), 3);
    }

    #[test]
    fn none_hears_only_itself_and_reaches_no_one() {
        let n = neighbours("none", "");
        for i in 0..4 {
            let only_i: Vec<bool> = (0..4).map(|j| j == i).collect();
            assert_eq!(heard(&n, i), only_i);
        }
        let joint: Vec<f32> = (0..4).flat_map(|i| spread_obs(i, &POS)).collect();
        assert!((0..4).all(|sender| n.receivers(sender, &joint) == 0));
    }

    #[test]
    fn a_chain_hears_its_index_neighbours() {
        let n = neighbours("chain", "");
        assert_eq!(heard(&n, 0), [true, true, false, false]);
        assert_eq!(heard(&n, 2), [false, true, true, true]);
        let joint: Vec<f32> = (0..4).flat_map(|i| spread_obs(i, &POS)).collect();
        assert_eq!(n.receivers(0, &joint), 1);
        assert_eq!(n.receivers(1, &joint), 2);
    }
}
