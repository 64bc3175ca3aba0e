//! Every decoder of client input, fed what a careless or hostile client could send: configs,
//! rollout uploads, Act requests and replay documents. None may panic; each answers with a value
//! or an error, and what it accepts is usable (a config can be sized and stepped, a checked Act
//! request is answered).

use etmapg_common::config::ExperimentConfig;
use etmapg_common::policy::{ActRequest, ConstantPolicy};
use etmapg_common::replay::replay_json;
use etmapg_common::trajectory::RolloutShape;
use etmapg_common::worker::RolloutWorker;
use etmapg_learner::policy_server::PolicyServer;
use etmapg_proto as proto;
use etmapg_proto::wire::{RolloutAssembler, rollout_parts};
use proptest::prelude::*;

/// `n` cases a property, the failures reported (and shrunk) but not stored in the tree. The
/// cases are drawn from a fixed seed, so that every run checks the same ones; set
/// `PROPTEST_RNG_SEED` to another number to explore others.
fn cases(n: u32) -> ProptestConfig {
    let default = ProptestConfig::default();
    let rng_seed = if std::env::var_os("PROPTEST_RNG_SEED").is_some() {
        default.rng_seed
    } else {
        proptest::test_runner::RngSeed::Fixed(0x5eed)
    };
    ProptestConfig {
        cases: n,
        failure_persistence: None,
        rng_seed,
        ..default
    }
}

/// TOML values of every kind, with the edge cases a config may meet.
fn toml_value() -> impl Strategy<Value = String> {
    prop_oneof![
        any::<i64>().prop_map(|v| v.to_string()),
        (0i64..5000).prop_map(|v| v.to_string()),
        any::<f64>().prop_map(|v| format!("{v:?}")),
        (-2.0f64..2.0).prop_map(|v| format!("{v:?}")),
        prop::sample::select(vec![
            "nan", "inf", "-inf", "0", "-1", "1e300", "true", "[]", "{}"
        ])
        .prop_map(String::from),
        "[a-z_]{0,10}".prop_map(|s| format!("\"{s}\"")),
        prop::sample::select(vec![
            "\"learned\"",
            "\"attention\"",
            "\"always\"",
            "\"threshold\"",
            "\"ippo\"",
            "\"mappo\"",
            "\"ia2c\"",
            "\"terminal\"",
            "\"bootstrap\"",
            "\"relu\"",
        ])
        .prop_map(String::from),
    ]
}

const KEYS: &[(&str, &[&str])] = &[
    (
        "env",
        &[
            "n_agents",
            "max_cycles",
            "local_ratio",
            "ts",
            "c",
            "w",
            "x0",
            "game",
        ],
    ),
    (
        "algo",
        &[
            "name",
            "gamma",
            "gae_lambda",
            "clip_coef",
            "ent_coef",
            "value_norm_beta",
            "time_limit",
        ],
    ),
    (
        "trigger",
        &[
            "mode",
            "penalty",
            "threshold",
            "age_cap",
            "penalty_warmup",
            "fire_floor",
        ],
    ),
    (
        "model",
        &[
            "hidden",
            "heads",
            "activation",
            "trigger_init_rate",
            "message_id",
        ],
    ),
    (
        "train",
        &[
            "num_envs",
            "rollout_len",
            "total_env_steps",
            "epochs",
            "minibatches",
            "lr",
            "update_threads",
            "collect_ahead",
            "eval_episodes",
        ],
    ),
];

/// A config text: an environment, then assignments to known keys with arbitrary values.
fn config_text() -> impl Strategy<Value = String> {
    let env = prop::sample::select(vec![
        "simple_spread",
        "simple_reference",
        "single_integrator",
        "matrix_game",
    ]);
    let assignment = (0..KEYS.len())
        .prop_flat_map(|t| (Just(t), 0..KEYS[t].1.len(), toml_value()))
        .prop_map(|(t, k, v)| (t, KEYS[t].1[k], v));
    (env, prop::collection::vec(assignment, 0..8)).prop_map(|(env, assignments)| {
        let mut sections = vec![String::new(); KEYS.len()];
        for (table, key, value) in assignments {
            sections[table].push_str(&format!("{key} = {value}\n"));
        }
        let mut text = format!("[env]\nname = \"{env}\"\n{}", sections[0]);
        for (t, body) in sections.iter().enumerate().skip(1) {
            text.push_str(&format!("[{}]\n{body}", KEYS[t].0));
        }
        text
    })
}

proptest! {
    #![proptest_config(cases(300))]

    #[test]
    fn any_text_is_a_config_or_an_error(text in "\\PC{0,200}") {
        let _ = ExperimentConfig::load(&text, &[]);
    }

    #[test]
    fn an_accepted_config_can_be_sized_and_stepped(text in config_text()) {
        if let Ok(config) = ExperimentConfig::load(&text, &[]) {
            let sizes = config.sizes().expect("an accepted config has sizes");
            prop_assert_eq!(sizes.batch_env_steps, config.batch_env_steps());
            prop_assert!(config.num_updates() >= 1);
            let mut worker = RolloutWorker::new(&config, 1, 0).expect("a worker");
            let steps = config.train.rollout_len.min(4);
            worker
                .collect(steps, &mut ConstantPolicy { action: 0, logp: -1.0, policy_version: 0 })
                .expect("steps");
        }
    }
}

/// A real rollout's parts, and the shape the learner expects of them.
fn upload() -> (Vec<proto::RolloutPart>, RolloutShape) {
    let config = ExperimentConfig::load(
        "[env]\nname = \"simple_spread\"\nmax_cycles = 5\n[trigger]\nmode = \"attention\"\n",
        &[],
    )
    .expect("config");
    let mut worker = RolloutWorker::new(&config, 2, 3).expect("worker");
    let rollout = worker
        .collect(
            12,
            &mut ConstantPolicy {
                action: 1,
                logp: -0.5,
                policy_version: 0,
            },
        )
        .expect("rollout");
    let shape = RolloutShape::new(&config.env.spec(), 12, 2, true);
    (rollout_parts(&rollout, 1, 0, 5), shape)
}

/// One change to one part: a field's length or a value, a count, a position.
#[derive(Debug, Clone)]
enum Change {
    Truncate(usize, u8, usize),
    Extend(usize, u8, usize),
    Value(usize, u8, usize, f32),
    Scalar(usize, u8, u32),
    Drop(usize),
    Duplicate(usize),
}

fn change() -> impl Strategy<Value = Change> {
    prop_oneof![
        (0usize..3, 0u8..16, 0usize..400).prop_map(|(p, f, n)| Change::Truncate(p, f, n)),
        (0usize..3, 0u8..16, 0usize..400).prop_map(|(p, f, n)| Change::Extend(p, f, n)),
        (0usize..3, 0u8..16, any::<usize>(), any::<f32>())
            .prop_map(|(p, f, i, v)| Change::Value(p, f, i, v)),
        (0usize..3, 0u8..8, any::<u32>()).prop_map(|(p, f, v)| Change::Scalar(p, f, v)),
        (0usize..3).prop_map(Change::Drop),
        (0usize..3).prop_map(Change::Duplicate),
    ]
}

fn apply(parts: &mut Vec<proto::RolloutPart>, change: &Change) {
    let n = parts.len();
    if n == 0 {
        return;
    }
    match *change {
        Change::Truncate(p, f, len) | Change::Extend(p, f, len) => {
            let grow = matches!(change, Change::Extend(..));
            let part = &mut parts[p % n];
            macro_rules! resize {
                ($v:expr, $fill:expr) => {{
                    let target = if grow {
                        $v.len() + len
                    } else {
                        $v.len().min(len)
                    };
                    $v.resize(target, $fill)
                }};
            }
            match f {
                0 => resize!(part.obs, 0.5),
                1 => resize!(part.event_obs, 0.5),
                2 => resize!(part.held, 7),
                3 => resize!(part.since_event, 3),
                4 => resize!(part.event, true),
                5 => resize!(part.forced, true),
                6 => resize!(part.action, 9),
                7 => resize!(part.trigger_logp, -0.1),
                8 => resize!(part.action_logp, -0.1),
                9 => resize!(part.reward, 1.0),
                10 => resize!(part.truncated, true),
                11 => resize!(part.episode_step, 99),
                12 => resize!(part.board_obs, 0.0),
                13 => resize!(part.policy_version, 0),
                14 => resize!(part.inter_event_steps, 0),
                _ => resize!(part.episodes, proto::EpisodeStats::default()),
            }
        }
        Change::Value(p, f, i, v) => {
            let part = &mut parts[p % n];
            let set = |slice: &mut [f32]| {
                if !slice.is_empty() {
                    let len = slice.len();
                    slice[i % len] = v;
                }
            };
            match f % 5 {
                0 => set(&mut part.obs),
                1 => set(&mut part.reward),
                2 => set(&mut part.action_logp),
                3 => set(&mut part.board_obs),
                _ => {
                    if !part.action.is_empty() {
                        let len = part.action.len();
                        part.action[i % len] = v.to_bits();
                    }
                    if !part.held.is_empty() {
                        let len = part.held.len();
                        part.held[i % len] = v.to_bits() as i32;
                    }
                    if let Some(next) = part.next.as_mut()
                        && !next.obs.is_empty()
                    {
                        let len = next.obs.len();
                        next.obs[i % len] = v;
                    }
                }
            }
        }
        Change::Scalar(p, f, v) => {
            let part = &mut parts[p % n];
            match f {
                0 => part.t0 = v,
                1 => part.steps = v,
                2 => part.total_steps = v,
                3 => part.num_envs = v,
                4 => part.n_agents = v,
                5 => part.obs_dim = v,
                6 => part.last = v % 2 == 0,
                _ => {
                    if let Some(next) = part.next.as_mut() {
                        next.since_event.truncate(v as usize % 4);
                    }
                }
            }
        }
        Change::Drop(p) => {
            parts.remove(p % n);
        }
        Change::Duplicate(p) => {
            let part = parts[p % n].clone();
            parts.insert(p % n, part);
        }
    }
}

proptest! {
    #![proptest_config(cases(500))]

    #[test]
    fn a_damaged_upload_is_a_rollout_or_an_error(changes in prop::collection::vec(change(), 0..4)) {
        let (mut parts, shape) = upload();
        for c in &changes {
            apply(&mut parts, c);
        }
        let mut assembler = RolloutAssembler::default();
        let mut whole = true;
        for part in parts {
            if assembler.push(part).is_err() {
                whole = false;
                break;
            }
        }
        if whole
            && let Some(rollout) = assembler.finish()
            && rollout.validate(&shape).is_ok()
        {
            // What passes is a rollout the update can read: every array of its shape.
            prop_assert_eq!(rollout.reward.len(), 12 * 2 * shape.n_agents);
            prop_assert_eq!(rollout.episode_step.len(), 12 * 2);
            prop_assert!(rollout.episode_step.iter().all(|&s| (s as usize) < shape.max_steps));
        }
    }
}

fn policy_server() -> (PolicyServer, usize) {
    let config = ExperimentConfig::load(
        "[env]\nname = \"simple_spread\"\n[trigger]\nmode = \"attention\"\n",
        &[],
    )
    .expect("config");
    let spec = config.env.spec();
    (
        PolicyServer::new(&config, &spec, 5).expect("a policy server"),
        spec.obs_dim,
    )
}

proptest! {
    #![proptest_config(cases(300))]

    #[test]
    fn a_checked_act_request_is_answered(
        rows in 0usize..6,
        envs in prop::collection::vec(prop_oneof![0u32..4, any::<u32>()], 0..8),
        agents in prop::collection::vec(prop_oneof![0u32..3, any::<u32>()], 0..8),
        extra in 0usize..3,
        value in prop_oneof![-5.0f32..5.0, any::<f32>()],
    ) {
        let (mut server, obs_dim) = policy_server();
        let request = ActRequest {
            envs: envs.into_iter().take(rows).collect(),
            agents: agents.into_iter().take(rows).collect(),
            obs: vec![value; rows * obs_dim + extra % 2],
        };
        match server.check(&request) {
            Ok(()) => {
                let response = server.act(1, &request).expect("a checked request is answered");
                prop_assert_eq!(response.actions.len(), request.len());
                prop_assert!(response.logps.iter().all(|l| l.is_finite() && *l <= 0.0));
            }
            Err(_) => prop_assert!(server.act(1, &request).is_err()),
        }
    }
}

/// JSON values of every kind, a few levels deep.
fn json_value() -> impl Strategy<Value = serde_json::Value> {
    let leaf = prop_oneof![
        Just(serde_json::Value::Null),
        any::<bool>().prop_map(serde_json::Value::Bool),
        any::<i64>().prop_map(|v| serde_json::json!(v)),
        (-3.0f64..3.0).prop_map(|v| serde_json::json!(v)),
        any::<f64>().prop_map(|v| serde_json::json!(v)),
        "[a-z_]{0,8}".prop_map(serde_json::Value::String),
    ];
    leaf.prop_recursive(3, 32, 6, |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..6).prop_map(serde_json::Value::Array),
            prop::collection::btree_map(
                prop::sample::select(vec![
                    "agent_pos",
                    "agent_vel",
                    "landmark_pos",
                    "goal",
                    "x",
                    "comm",
                ])
                .prop_map(String::from),
                inner,
                0..4
            )
            .prop_map(|m| serde_json::Value::Object(m.into_iter().collect())),
        ]
    })
}

proptest! {
    #![proptest_config(cases(300))]

    #[test]
    fn any_replay_document_is_replayed_or_refused(
        env in prop::sample::select(vec![
            "simple_spread", "simple_reference", "single_integrator", "matrix_game", "other",
        ]),
        n_agents in prop_oneof![1i64..5, any::<i64>()],
        state in json_value(),
        actions in prop::collection::vec(
            prop::collection::vec(prop_oneof![0i64..5, any::<i64>()], 0..4),
            0..6,
        ),
    ) {
        let document = serde_json::json!({
            "env": env,
            "params": { "n_agents": n_agents },
            "state": state,
            "actions": actions,
        });
        let _ = replay_json(&document.to_string());
    }

    #[test]
    fn any_text_is_a_replay_or_an_error(text in "\\{\\PC{0,200}") {
        // Text that opens a JSON object gets past the first check into the decoder; whatever
        // it is, the answer is a replay or an error that says what is wrong.
        if let Err(err) = replay_json(&text) {
            prop_assert!(!err.to_string().is_empty());
        }
    }
}

#[test]
fn a_continuous_upload_reassembles_and_what_breaks_it_is_named() {
    let config = ExperimentConfig::load(
        "[env]\nname = \"simple_reference\"\ncontinuous_actions = true\nmax_cycles = 5\n\
         [trigger]\nmode = \"learned\"\n",
        &[],
    )
    .expect("config");
    let spec = config.env.spec();
    let mut server = PolicyServer::new(&config, &spec, 4).expect("server");
    let mut worker = RolloutWorker::new(&config, 2, 3).expect("worker");
    let rollout = worker
        .collect(
            12,
            &mut etmapg_learner::policy_server::LocalPolicy {
                server: &mut server,
                session: 1,
            },
        )
        .expect("rollout");
    assert_eq!(rollout.action_dim, 15);
    assert_eq!(rollout.action_value.len(), 12 * 2 * 2 * 15);
    let shape = RolloutShape::new(&spec, 12, 2, false);
    let assemble = |parts: Vec<proto::RolloutPart>| {
        let mut assembler = RolloutAssembler::default();
        for part in parts {
            assembler.push(part)?;
        }
        let rollout = assembler.finish().expect("every part");
        rollout.validate(&shape).map(|()| rollout)
    };
    let parts = rollout_parts(&rollout, 1, 0, 5);
    assert_eq!(assemble(parts.clone()).expect("valid"), rollout);

    let field_of =
        |parts: Vec<proto::RolloutPart>| -> String { assemble(parts).expect_err("refused").field };
    let mut nan = parts.clone();
    nan[1].action_value[7] = f32::NAN;
    // The second part starts at step 5, of 2 x 2 x 15 values a step.
    assert_eq!(field_of(nan), "action_value[307]");
    let mut indices = parts.clone();
    for part in &mut indices {
        part.action = vec![0; part.steps as usize * 4];
    }
    assert_eq!(field_of(indices), "action");
    let mut narrower = parts.clone();
    for part in &mut narrower {
        part.action_dim = 5;
    }
    assert_eq!(field_of(narrower), "held_value");
    // A log-density above 0 is a continuous action's right; a discrete shape refuses the rollout
    // for its kind of action first.
    let mut dense = rollout.clone();
    let event = dense.event.iter().position(|&e| e).expect("an event");
    dense.action_logp[event] = 2.0;
    dense.validate(&shape).expect("a density above 1");
    let discrete = RolloutShape {
        actions: etmapg_common::env::ActionSpace::Discrete { n: 50 },
        ..shape
    };
    assert_eq!(
        rollout.validate(&discrete).expect_err("another kind").field,
        "action_dim"
    );
}
