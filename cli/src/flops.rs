//! `etmapg bench flops CONFIG`: the arithmetic a config's training does per env step, counted
//! from the model's weight matrices, and the rate a short training of it reaches, as a share of
//! one core's peak: how far the trainer is from what the machine could do.
//!
//! A dense layer of `in x out` weights costs `2 in out` FLOPs per row forward and twice that
//! backward (the gradients of its input and of its weights). Per env step of `n` agents:
//!
//! - the rollout: the trigger path (encoder and trigger head) for every agent with a learned
//!   trigger, and the policy server's forward pass (encoder, action head, and in AET its query,
//!   output and the scores of the entries it reads, and their keys and values unless gathered)
//!   for every event, at the training's trigger rate, and the messages (gathered: also the keys
//!   and values) of every board an event reads, once per instance with an event at the step
//!   (`1 - (1 - rate)^n` of them, as if agents triggered independently);
//! - the update: the critic over every sample once before the epochs, then per epoch the forward
//!   and backward pass of every part over every sample (AET: every board's messages, keys and
//!   values once per env step, and per agent the scores of the entries it reads).
//!
//! An AET agent reads all `n` entries of its board on the complete graph; on another graph it
//! hears itself and, on average, as many others as a message reaches in the training (its
//! messages per event), and reads only those when the attention gathers them
//! (`etmapg_common::comm::GATHER_BELOW`).
//!
//! Element-wise work (activations, softmax, the optimiser) is left out: it is a few percent of
//! the products at these widths.

use std::path::Path;

use etmapg_common::config::{CommGraph, ExperimentConfig, TriggerMode};
use etmapg_common::model::{Macs, ModelSpec, PolicyModel};
use serde::Serialize;

use crate::train::{Quiet, train};

#[derive(Debug, Clone, Serialize)]
pub struct FlopReport {
    pub env: String,
    pub trigger_mode: String,
    pub n_agents: usize,
    pub epochs: usize,
    pub env_steps: u64,
    pub env_steps_per_s: f64,
    /// Events per agent-step in training.
    pub trigger_rate: f64,
    pub rollout_flops_per_env_step: f64,
    pub update_flops_per_env_step: f64,
    pub flops_per_env_step: f64,
    pub achieved_gflops_per_s: f64,
    pub cpu_mhz: f64,
    /// f32 lanes of the widest vector unit the CPU reports (16 with AVX-512, 8 with AVX2).
    pub simd_lanes: usize,
    /// `cpu_mhz x lanes x 2 (a fused multiply-add) x 2 (FMA units)`.
    pub core_peak_gflops_per_s: f64,
    pub share_of_core_peak: f64,
}

/// The FLOPs per env step of the rollout and of the update, at trigger rate `rate`, each AET
/// query reading `heard` board entries (`gathered`: only those, with keys and values computed
/// once per board entry; otherwise its whole board).
fn flops_per_env_step(
    spec: &ModelSpec,
    macs: &Macs,
    epochs: usize,
    rate: f64,
    heard: f64,
    gathered: bool,
) -> (f64, f64) {
    let n = spec.n_agents as f64;
    let aet = spec.mode == TriggerMode::Attention;
    // Per query: its query and output, and the scores and mix of the entries it reads.
    let read = if gathered { heard } else { n };
    let attention_per_query = macs.attention_per_query(spec, read);
    let learned = spec.mode.learns_trigger();
    let trigger_path = if learned {
        macs.encoder + macs.trigger_head
    } else {
        0.0
    };
    // The policy server: each board an event reads has its messages computed once; the keys and
    // values once per board entry when gathered, else once per entry each deciding agent reads.
    let (board_read, per_event_entries) = match (aet, gathered) {
        (false, _) => (0.0, 0.0),
        (true, true) => (n * (macs.message + macs.key_value), 0.0),
        (true, false) => (n * macs.message, n * macs.key_value),
    };
    let server = macs.encoder + macs.action_head + attention_per_query + per_event_entries;
    let boards_read = 1.0 - (1.0 - rate).powf(n);
    let rollout = 2.0 * (n * trigger_path + rate * n * server + boards_read * board_read);
    // The update: per sample its part of the forward pass (with its board entry's messages,
    // keys and values: once per env step for each agent), forward and backward every epoch.
    let parts = macs.update_forward_per_sample(spec, read);
    let forward = n * (parts.actor + parts.critic);
    let update = 2.0 * n * macs.critic + epochs as f64 * 3.0 * 2.0 * forward;
    (rollout, update)
}

/// The first `cpu MHz` and the widest vector flags of `/proc/cpuinfo`.
fn cpu() -> (f64, usize) {
    let text = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let mhz = text
        .lines()
        .find_map(|l| {
            l.strip_prefix("cpu MHz")?
                .split(':')
                .nth(1)?
                .trim()
                .parse()
                .ok()
        })
        .unwrap_or(f64::NAN);
    let flags = text
        .lines()
        .find_map(|l| l.strip_prefix("flags"))
        .unwrap_or_default();
    let has = |flag: &str| flags.split_whitespace().any(|f| f == flag);
    let lanes = if has("avx512f") {
        16
    } else if has("avx2") {
        8
    } else {
        4
    };
    (mhz, lanes)
}

/// Trains `config` into `dir` (embedded, as `etmapg train`) and counts.
pub fn bench_flops(config: &ExperimentConfig, dir: &Path) -> anyhow::Result<FlopReport> {
    let summary = train(config, dir, &mut Quiet)?;
    let spec = ModelSpec::new(config, &config.env.spec());
    let model = PolicyModel::new(spec.clone(), config.train.seed)?;
    let macs = Macs::of(&model);
    let agent_steps = (summary.env_steps as f64 * spec.n_agents as f64).max(1.0);
    let rate = summary.policy_calls as f64 / agent_steps;
    // On a limited graph an agent hears itself and, on average, as many as a message reaches.
    // The attention gathers when the longest list of a batch is at most a quarter of the team:
    // known in advance for the graphs of fixed degree; a radius graph's longest list is taken to
    // exceed it (at these sizes some agent in a batch nearly always hears more).
    let n = spec.n_agents;
    let (heard, gathered) = match config.trigger.comm_graph {
        CommGraph::Full => (n as f64, false),
        graph => {
            let heard = 1.0 + summary.messages as f64 / (summary.policy_calls as f64).max(1.0);
            let longest = match graph {
                CommGraph::Nearest => config.trigger.comm_k.unwrap_or(0) + 1,
                CommGraph::Chain => 3,
                CommGraph::Nobody => 1,
                _ => n,
            };
            (heard, longest * etmapg_common::comm::GATHER_BELOW <= n)
        }
    };
    let (rollout, update) =
        flops_per_env_step(&spec, &macs, config.train.epochs, rate, heard, gathered);
    let total = rollout + update;
    let (mhz, lanes) = cpu();
    let peak = mhz * 1e6 * lanes as f64 * 2.0 * 2.0 / 1e9;
    let achieved = total * summary.env_steps_per_s / 1e9;
    Ok(FlopReport {
        env: summary.env.clone(),
        trigger_mode: summary.trigger_mode.clone(),
        n_agents: spec.n_agents,
        epochs: config.train.epochs,
        env_steps: summary.env_steps,
        env_steps_per_s: summary.env_steps_per_s,
        trigger_rate: rate,
        rollout_flops_per_env_step: rollout,
        update_flops_per_env_step: update,
        flops_per_env_step: total,
        achieved_gflops_per_s: achieved,
        cpu_mhz: mhz,
        simd_lanes: lanes,
        core_peak_gflops_per_s: peak,
        share_of_core_peak: achieved / peak,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ippo_on_simple_spread_counts_its_layers_by_hand() {
        let config = ExperimentConfig::load(
            "[env]\nname = \"simple_spread\"\n[trigger]\nmode = \"always\"\n",
            &[],
        )
        .expect("config");
        let spec = ModelSpec::new(&config, &config.env.spec());
        let model = PolicyModel::new(spec.clone(), 0).expect("model");
        let macs = Macs::of(&model);
        // 18 observations + a 3-agent id = 21 inputs; 64 hidden; 5 actions; the critic sees
        // the observation, the id and the time (`always`: no held action or age): 22 inputs.
        assert_eq!(macs.encoder, (21 * 64 + 64 * 64) as f64);
        assert_eq!(macs.action_head, (64 * 5) as f64);
        assert_eq!(macs.critic, (22 * 64 + 64 * 64 + 64) as f64);
        assert_eq!(
            (macs.message, macs.key_value, macs.per_query),
            (0.0, 0.0, 0.0)
        );
        // Always: no trigger path, every agent decides. Per env step, 3 agents:
        //   rollout = 2 x 3 x (5440 + 320) = 34,560
        //   update  = 2 x 3 x 5568 + 4 epochs x 6 x 3 x (5440 + 320 + 5568) = 849,024
        let (rollout, update) = flops_per_env_step(&spec, &macs, 4, 1.0, 3.0, false);
        assert_eq!(rollout, 34_560.0);
        assert_eq!(update, 2.0 * 3.0 * 5568.0 + 4.0 * 6.0 * 3.0 * 11_328.0);
    }

    #[test]
    fn an_aet_query_pays_for_the_entries_it_hears() {
        let config = ExperimentConfig::load(
            "[env]\nname = \"simple_spread\"\n[trigger]\nmode = \"attention\"\n",
            &[],
        )
        .expect("config");
        let spec = ModelSpec::new(&config, &config.env.spec());
        let model = PolicyModel::new(spec.clone(), 0).expect("model");
        let macs = Macs::of(&model);
        // The message reads the encoder's 21 inputs; key and value are 64 x 64 each.
        assert_eq!(macs.message, (21 * 64) as f64);
        assert_eq!(macs.key_value, (2 * 64 * 64) as f64);
        // Gathered, one entry less per query: per event in the rollout, and per agent in every
        // epoch's forward and backward pass, its two 64-wide score products.
        let entry = 2.0 * 64.0;
        let (rollout3, update3) = flops_per_env_step(&spec, &macs, 4, 0.5, 3.0, true);
        let (rollout2, update2) = flops_per_env_step(&spec, &macs, 4, 0.5, 2.0, true);
        assert_eq!(rollout3 - rollout2, 2.0 * 0.5 * 3.0 * entry);
        assert_eq!(update3 - update2, 4.0 * 6.0 * 3.0 * entry);
    }
}
