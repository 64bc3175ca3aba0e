//! Every case of `tests/fixtures/mpe_reference.json`, generated from Farama `mpe2` 1.1.1 by
//! `scripts/gen_mpe_fixtures.py`, replayed and compared bit for bit: observations (float32),
//! rewards, positions and velocities (float64) and truncation at every step, with discrete and
//! with continuous actions.

use etmapg_common::replay::{ReplayAction, ReplayInput, replay};
use serde::Deserialize;

#[derive(Deserialize)]
struct Fixtures {
    mpe2_version: String,
    cases: Vec<Case>,
}

#[derive(Deserialize)]
struct Case {
    #[serde(flatten)]
    input: serde_json::Value,
    expected: Expected,
}

#[derive(Deserialize)]
struct Expected {
    initial_obs: Vec<Vec<f64>>,
    steps: Vec<ExpectedStep>,
}

#[derive(Deserialize)]
struct ExpectedStep {
    obs: Vec<Vec<f64>>,
    rewards: Vec<f64>,
    agent_pos: Vec<[f64; 2]>,
    agent_vel: Vec<[f64; 2]>,
    truncated: bool,
}

fn as_f32(rows: &[Vec<f64>]) -> Vec<Vec<f32>> {
    rows.iter()
        .map(|row| {
            row.iter()
                .map(|&v| {
                    let narrow = v as f32;
                    assert_eq!(
                        f64::from(narrow),
                        v,
                        "fixture observations are float32 values"
                    );
                    narrow
                })
                .collect()
        })
        .collect()
}

#[test]
fn every_reference_case_matches_bit_for_bit() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/fixtures/mpe_reference.json");
    let text = std::fs::read_to_string(path).expect("the fixture file is committed");
    let fixtures: Fixtures = serde_json::from_str(&text).expect("the fixture file parses");
    assert_eq!(fixtures.mpe2_version, "1.1.1");
    let mut counts = std::collections::BTreeMap::<String, usize>::new();
    let mut collisions_seen = 0;
    let mut teams = std::collections::BTreeSet::new();
    let mut continuous = std::collections::BTreeSet::new();
    let mut clipped = 0;
    for (index, case) in fixtures.cases.into_iter().enumerate() {
        let mut input: ReplayInput =
            serde_json::from_value(case.input).expect("a fixture case is a replay document");
        let env = input.env.clone();
        if let Some(n) = input.params.get("n_agents").and_then(|n| n.as_u64()) {
            teams.insert(n);
        }
        if input.params.get("continuous_actions") == Some(&serde_json::Value::Bool(true)) {
            continuous.insert(env.clone());
            // Values outside [0, 1], which the reference clips, are among the actions.
            clipped += input
                .actions
                .iter()
                .flatten()
                .filter(|a| match a {
                    ReplayAction::Values(v) => v.iter().any(|x| !(0.0..=1.0).contains(x)),
                    ReplayAction::Index(_) => false,
                })
                .count();
        }
        input.seed = 0;
        let out = replay(input).unwrap_or_else(|err| panic!("case {index} ({env}): {err}"));
        assert_eq!(
            out.initial_obs,
            as_f32(&case.expected.initial_obs),
            "case {index} ({env}): initial obs"
        );
        assert_eq!(out.steps.len(), case.expected.steps.len());
        for (k, (got, want)) in out.steps.iter().zip(&case.expected.steps).enumerate() {
            let at = format!("case {index} ({env}), step {}", k + 1);
            assert_eq!(
                got.agent_pos.as_ref(),
                Some(&want.agent_pos),
                "{at}: positions"
            );
            assert_eq!(
                got.agent_vel.as_ref(),
                Some(&want.agent_vel),
                "{at}: velocities"
            );
            assert_eq!(got.obs, as_f32(&want.obs), "{at}: observations");
            assert_eq!(got.rewards, want.rewards, "{at}: rewards");
            assert_eq!(got.truncated, want.truncated, "{at}: truncation");
            if env == "simple_spread"
                && want
                    .rewards
                    .iter()
                    .zip(&want.rewards[1..])
                    .any(|(a, b)| a != b)
            {
                // Unequal rewards in spread mean some agent is penalised for a collision.
                collisions_seen += 1;
            }
        }
        *counts.entry(env).or_default() += 1;
    }
    assert!(
        counts["simple_spread"] >= 20 && counts["simple_reference"] >= 20,
        "{counts:?}"
    );
    // simple_spread's team sizes, up to the larger teams of 6 and 10 agents.
    assert_eq!(teams.into_iter().collect::<Vec<_>>(), [1, 2, 3, 5, 6, 10]);
    // Both particle tasks in their continuous mode, with clipped values.
    assert_eq!(
        continuous.into_iter().collect::<Vec<_>>(),
        ["simple_reference", "simple_spread"]
    );
    assert!(clipped > 100, "{clipped} clipped actions");
    assert!(
        collisions_seen > 20,
        "the fixtures exercise contact forces ({collisions_seen} steps)"
    );
}
