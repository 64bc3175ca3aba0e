//! Golden values produced by Farama `mpe2` 1.1.1, reproduced bit for
//! bit through the replay path.

use etmapg_common::replay::{ReplayOutput, replay_json};
use serde_json::json;
use std::ops::Range;

fn replay(doc: serde_json::Value) -> ReplayOutput {
    replay_json(&doc.to_string()).expect("a valid replay document")
}

#[test]
fn simple_spread_golden_values() {
    let out = replay(json!({
        "env": "simple_spread",
        "params": {"n_agents": 3, "local_ratio": 0.5, "max_cycles": 25},
        "state": {"agent_pos": [[0, 0], [0.2, 0.1], [-0.5, 0.5]],
                  "agent_vel": [[0, 0], [0, 0], [0, 0]],
                  "landmark_pos": [[0.5, 0.5], [-0.5, -0.5], [0.9, -0.1]]},
        "actions": [[2, 4, 0], [1, 3, 3]]
    }));
    let step1 = &out.steps[0];
    assert_eq!(
        step1.agent_pos.as_deref(),
        Some(&[[0.0, 0.0], [0.2, 0.1], [-0.5, 0.5]][..]),
        "positions move with the old (zero) velocity"
    );
    let vel = step1.agent_vel.as_ref().expect("particle velocities");
    assert_eq!(vel[0], [-0.18328157299974723, -0.3416407864998736]);
    assert_eq!(vel[1], [0.6832815729997472, 0.8416407864998736]);
    assert_eq!(vel[2], [-1.1098298142995028e-179, 1.1098298142995028e-179]);
    assert_eq!(
        step1.rewards,
        [
            -1.4675588850572996,
            -1.4675588850572996,
            -0.9675588850572996
        ]
    );
    assert!(!step1.truncated);

    let step2 = &out.steps[1];
    assert_eq!(
        step2.agent_pos.as_ref().expect("positions")[0],
        [-0.018328157299974723, -0.03416407864998736]
    );
    assert_eq!(
        step2.agent_vel.as_ref().expect("velocities")[0],
        [-1.3207427527495577, -0.5978713763747788]
    );
    assert_eq!(step2.rewards, [-0.8772113767607012; 3]);
}

#[test]
fn simple_reference_golden_values() {
    let out = replay(json!({
        "env": "simple_reference",
        "params": {"local_ratio": 0.5, "max_cycles": 25},
        "state": {"agent_pos": [[0, 0], [0.3, -0.4]],
                  "agent_vel": [[0, 0], [0, 0]],
                  "landmark_pos": [[0.5, 0.5], [-0.5, -0.5], [0.9, -0.1]],
                  "goals": [2, 0]},
        "actions": [[7, 49], [2, 3]]
    }));
    let step1 = &out.steps[0];
    assert_eq!(
        step1.agent_vel.as_deref(),
        Some(&[[0.5, 0.0], [0.0, 0.5]][..])
    );
    assert_eq!(step1.rewards, [-0.6798919902340896, -0.6980351842023949]);
    // Agent 0 sees its velocity, the landmarks relative to it (it has not moved yet), the colour of
    // L2 and agent 1's symbol 9; agent 1 hears agent 0's symbol 1.
    let mut heard_9 = [0f32; 10];
    heard_9[9] = 1.0;
    let mut expected_obs0 = vec![
        0.5f32, 0.0, 0.5, 0.5, -0.5, -0.5, 0.9, -0.1, 0.25, 0.25, 0.75,
    ];
    expected_obs0.extend_from_slice(&heard_9);
    assert_eq!(step1.obs[0], expected_obs0);
    let mut heard_1 = [0f32; 10];
    heard_1[1] = 1.0;
    assert_eq!(step1.obs[1][11..], heard_1);
    assert_eq!(step1.obs[1][8..11], [0.75, 0.25, 0.25]);

    let step2 = &out.steps[1];
    let pos = step2.agent_pos.as_ref().expect("positions");
    let vel = step2.agent_vel.as_ref().expect("velocities");
    assert_eq!(pos[0], [0.05, 0.0]);
    assert_eq!(vel[0], [0.875, 0.0]);
    assert_eq!(pos[1], [0.3, -0.35000000000000003]);
    assert_eq!(vel[1], [0.0, -0.125]);
    assert_eq!(step2.rewards, [-0.6556703005884215, -0.6670109017652641]);
}

#[test]
fn continuous_actions_by_hand() {
    // simple_reference with continuous actions, both agents at rest: agent 0 pushes right by
    // 1 - 0 and up by 0.5 - 0 (u = 5 * [1, 0.5]), agent 1 left by its clipped 1.5 -> 1 against 0.25
    // (u = 5 * [-0.75, 0]); velocity after a step is u * dt = u / 10. Each says 10 values, which
    // the other observes clipped into [0, 1].
    let said0 = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 1.5];
    let said1 = [-0.5, 1.0, 0.25, -0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.75];
    let mut a0 = vec![0.3, 0.0, 1.0, 0.0, 0.5];
    a0.extend_from_slice(&said0);
    let mut a1 = vec![0.0, 1.5, 0.25, 0.0, 0.0];
    a1.extend_from_slice(&said1);
    let out = replay(json!({
        "env": "simple_reference",
        "params": {"continuous_actions": true},
        "state": {"agent_pos": [[0, 0], [0.3, -0.4]],
                  "agent_vel": [[0, 0], [0, 0]],
                  "landmark_pos": [[0.5, 0.5], [-0.5, -0.5], [0.9, -0.1]],
                  "goals": [2, 0]},
        "actions": [[a0, a1]]
    }));
    let step = &out.steps[0];
    assert_eq!(
        step.agent_vel.as_deref(),
        Some(&[[0.5, 0.25], [-0.375, 0.0]][..])
    );
    let clipped = |v: &[f64]| -> Vec<f32> { v.iter().map(|&x| x.clamp(0.0, 1.0) as f32).collect() };
    assert_eq!(step.obs[1][11..], clipped(&said0)[..]);
    assert_eq!(step.obs[0][11..], clipped(&said1)[..]);
    // A said -0.0 is observed as 0.0, as the reference's `c + 0.0` makes it.
    assert_eq!(step.obs[0][11 + 3].to_bits(), 0.0f32.to_bits());
    assert_eq!(step.obs[0][..2], [0.5, 0.25]);
}

#[test]
fn a_continuous_integrator_moves_at_ten_times_its_action() {
    // x = [10, 4], no coupling and no noise, a = [-1, 0.25] -> u = [-10, 2.5], Ts = 0.1:
    // x' = [9, 4.25]; an action beyond 1 is clipped to 1.
    let out = replay(json!({
        "env": "single_integrator",
        "params": {"continuous_actions": true, "w": 0.0},
        "state": {"x": [10, 4]},
        "actions": [[[-1.0], [0.25]], [[-3.0], [0.0]]]
    }));
    let x = out.steps[0].x.as_ref().expect("integrator state");
    assert!(
        (x[0] - 9.0).abs() < 1e-12 && (x[1] - 4.25).abs() < 1e-12,
        "{x:?}"
    );
    let x = out.steps[1].x.as_ref().expect("integrator state");
    assert!(
        (x[0] - 8.0).abs() < 1e-12 && (x[1] - 4.25).abs() < 1e-12,
        "{x:?}"
    );
}

#[test]
fn hidden_others_are_zeros_and_nothing_else_changes() {
    // The golden case above, once as the reference has it and once with `observe_others` off.
    let doc = |observe_others: bool| {
        json!({
            "env": "simple_spread",
            "params": {"n_agents": 3, "observe_others": observe_others},
            "state": {"agent_pos": [[0, 0], [0.2, 0.1], [-0.5, 0.5]],
                      "agent_vel": [[0, 0], [0, 0], [0, 0]],
                      "landmark_pos": [[0.5, 0.5], [-0.5, -0.5], [0.9, -0.1]]},
            "actions": [[2, 4, 0], [1, 3, 3]]
        })
    };
    let (seen, hidden) = (replay(doc(true)), replay(doc(false)));
    // Agent 1 at (0.2, 0.1) sees agent 0 at (-0.2, -0.1) and agent 2 at (-0.7, 0.4) from it.
    let others = |obs: &[f32]| obs[10..14].to_vec();
    let by_hand = [0.0 - 0.2, 0.0 - 0.1, -0.5 - 0.2, 0.5 - 0.1].map(|d: f64| d as f32);
    assert_eq!(others(&seen.initial_obs[1]), by_hand);
    assert_eq!(others(&hidden.initial_obs[1]), [0.0; 4]);
    hidden_is_seen_without(&seen, &hidden, 10..14);
}

/// `hidden` is the episode `seen` with the observations' `others` columns zero, its rewards and
/// positions the same.
fn hidden_is_seen_without(seen: &ReplayOutput, hidden: &ReplayOutput, others: Range<usize>) {
    let observations = std::iter::once((&seen.initial_obs, &hidden.initial_obs)).chain(
        seen.steps
            .iter()
            .zip(&hidden.steps)
            .map(|(s, h)| (&s.obs, &h.obs)),
    );
    for (seen, hidden) in observations {
        for (s, h) in seen.iter().zip(hidden) {
            let mut expected = s.clone();
            expected[others.clone()].fill(0.0);
            assert_eq!(*h, expected, "the others at {others:?}");
        }
    }
    assert_eq!(seen.steps.len(), hidden.steps.len());
    for (s, h) in seen.steps.iter().zip(&hidden.steps) {
        assert_eq!((&s.rewards, &s.agent_pos), (&h.rewards, &h.agent_pos));
    }
}

#[test]
fn hidden_others_are_the_others_columns_at_every_team_size() {
    // mpe2's layout for N agents: own velocity (2), own position (2), N landmark offsets, N - 1
    // other-agent offsets, N - 1 communication pairs: the others start at column 4 + 2N.
    for n in [2usize, 4, 6] {
        let agent_pos: Vec<[f64; 2]> = (0..n)
            .map(|i| [0.1 * i as f64 - 0.3, 0.5 - 0.15 * i as f64])
            .collect();
        let landmark_pos: Vec<[f64; 2]> = (0..n).map(|i| [-0.2 * i as f64, 0.25]).collect();
        let doc = |observe_others: bool| {
            json!({
                "env": "simple_spread",
                "params": {"n_agents": n, "observe_others": observe_others},
                "state": {"agent_pos": agent_pos, "agent_vel": vec![[0.0, 0.0]; n],
                          "landmark_pos": landmark_pos},
                "actions": [(0..n).map(|i| (i % 5) as u32).collect::<Vec<_>>(),
                            (0..n).map(|i| ((i + 2) % 5) as u32).collect::<Vec<_>>()]
            })
        };
        let (seen, hidden) = (replay(doc(true)), replay(doc(false)));
        let others = 4 + 2 * n..4 + 2 * n + 2 * (n - 1);
        for i in 0..n {
            let by_hand: Vec<f32> = (0..n)
                .filter(|&j| j != i)
                .flat_map(|j| {
                    let (a, b) = (agent_pos[j], agent_pos[i]);
                    (0..2).map(move |d| (a[d] - b[d]) as f32)
                })
                .collect();
            assert_eq!(
                seen.initial_obs[i][others.clone()],
                by_hand[..],
                "N = {n}, agent {i}"
            );
        }
        assert!(seen.initial_obs.iter().all(|o| o.len() == 6 * n), "N = {n}");
        hidden_is_seen_without(&seen, &hidden, others);
    }
}
