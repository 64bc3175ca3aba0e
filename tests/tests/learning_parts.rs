//! The learning machinery checked piece by piece on real rollouts: the joint log-probability of
//! held, event and forced-event steps, gradients reaching every parameter, exact resumption
//! from a checkpoint, and reproducibility from the seed.

use etmapg::train::{Quiet, Summary, train};
use etmapg_common::config::{ExperimentConfig, every_step_instances};
use etmapg_common::model::TRIGGER_PATH;
use etmapg_common::trajectory::Rollout;
use etmapg_common::worker::{RolloutWorker, WorkerState};
use etmapg_learner::algo::ppo::{Targets, UpdateThreads, minibatch_gradient, minibatch_loss};
use etmapg_learner::algo::{Batch, LossStats, NextValue, a2c, policy_terms};
use etmapg_learner::optim::flat_gradients;
use etmapg_learner::policy_server::{LocalPolicy, SessionState};
use etmapg_learner::run::{Deciding, STILL_WITHIN, TRACED_EPISODES, final_evaluation};
use etmapg_learner::{Learner, PolicyServer};
use etmapg_tests::metrics_without_timing;

fn config(env: &str, mode: &str, algo: &str) -> ExperimentConfig {
    let overrides = [
        format!("trigger.mode={mode}"),
        format!("algo.name={algo}"),
        "train.num_envs=4".into(),
        "train.rollout_len=32".into(),
        "train.total_env_steps=512".into(),
        "train.eval_episodes=4".into(),
    ];
    let minibatches = if algo == "ia2c" { "1" } else { "4" };
    let mut overrides = overrides.to_vec();
    overrides.push(format!("train.minibatches={minibatches}"));
    ExperimentConfig::load(&format!("[env]\nname = \"{env}\"\n"), &overrides)
        .expect("a valid test config")
}

/// A learner and one rollout collected with its initial weights (policy version 0).
fn rollout_of(config: &ExperimentConfig) -> (Learner, Rollout) {
    let learner = Learner::new(config).expect("learner");
    let mut server = PolicyServer::new(config, learner.env_spec(), 5).expect("server");
    server
        .set_weights(0, &learner.weights(&[]).expect("weights"))
        .expect("install");
    let mut worker = RolloutWorker::training(config, config.train.num_envs, 6).expect("worker");
    worker
        .set_weights(0, &learner.weights(&TRIGGER_PATH).expect("weights"))
        .expect("install");
    let rollout = worker
        .collect(
            config.train.rollout_len,
            &mut LocalPolicy {
                server: &mut server,
                session: 0,
            },
        )
        .expect("collect");
    (learner, rollout)
}

/// A tensor's values, row-major.
fn flat_values(tensor: &candle::Tensor) -> Vec<f32> {
    tensor
        .flatten_all()
        .and_then(|t| t.to_vec1::<f32>())
        .expect("f32 values")
}

fn batch_of(config: &ExperimentConfig, learner: &Learner, rollout: &Rollout) -> Batch {
    let env = config.env.build();
    Batch::new(
        rollout,
        learner.model().spec(),
        env.as_ref(),
        config.trigger.penalty as f32,
    )
    .expect("batch")
}

#[test]
// One index walks a dozen parallel per-sample arrays; an iterator chain would hide that.
#[allow(clippy::needless_range_loop)]
fn joint_log_probability_of_held_event_and_forced_steps() {
    // AET also on a graph of distances, whose masks the policy server and the learner build
    // apart: they must agree for the ratio to be 1.
    let radius = ["trigger.comm_graph=\"radius\"", "trigger.comm_radius=0.4"];
    // A floor on the firing probability: the sampler's and the learner's log-probabilities
    // of the mixture agree too.
    let floor = ["trigger.fire_floor=0.3"];
    for (env, mode, extra) in [
        ("simple_spread", "learned", &[][..]),
        ("simple_spread", "learned", &floor),
        ("simple_spread", "attention", &floor),
        ("simple_spread", "attention", &[]),
        ("simple_spread", "attention", &radius),
        ("single_integrator", "learned", &[]),
        ("simple_spread", "always", &[]),
        ("single_integrator", "threshold", &[]),
    ] {
        let extra: Vec<String> = extra.iter().map(|s| s.to_string()).collect();
        let config = ExperimentConfig::load(&config(env, mode, "ippo").to_toml(), &extra)
            .expect("a valid config");
        let (learner, rollout) = rollout_of(&config);
        let batch = batch_of(&config, &learner, &rollout);
        let groups: Vec<u32> = (0..batch.groups as u32).collect();
        let rows = batch.rows_of(&groups);
        let terms = policy_terms(learner.model(), &batch, &groups, &rows).expect("terms");
        let logp = terms.logp.to_vec1::<f32>().expect("values");
        let entropy = terms.trigger_entropy.to_vec1::<f32>().expect("values");
        let (mut forced, mut sampled_events, mut quiet) = (0, 0, 0);
        for s in 0..rollout.agent_steps() {
            // The learner's recomputation (candle) equals the behaviour policy's (sampling code):
            // the ratio of the first epoch is 1.
            assert!(
                (logp[s] - batch.old_logp[s]).abs() < 1e-4,
                "{env}/{mode} sample {s}: {} vs {}",
                logp[s],
                batch.old_logp[s]
            );
            // The trigger's entropy is the Bernoulli's of the probability the sampler fired with
            // (the floored one under a floor): -(p ln p + (1 - p) ln(1 - p)).
            if !rollout.forced[s] && (mode == "learned" || mode == "attention") {
                let lp = f64::from(rollout.trigger_logp[s]);
                let p = if rollout.event[s] {
                    lp.exp()
                } else {
                    -lp.exp_m1()
                };
                let h = -(p * p.ln() + (1.0 - p) * (1.0 - p).ln());
                assert!(
                    (f64::from(entropy[s]) - h).abs() < 1e-4,
                    "{env}/{mode} sample {s}: entropy {} vs {h}",
                    entropy[s]
                );
            }
            let (event, is_forced) = (rollout.event[s], rollout.forced[s]);
            if is_forced {
                // Forced: log pi(u | o) only; no trigger term.
                assert!(event);
                assert_eq!(rollout.trigger_logp[s], 0.0);
                assert!(rollout.action_logp[s] < 0.0);
                forced += 1;
            } else if !event {
                // Held: the applied action is the held one, and only the trigger's log(1 - p) counts.
                assert_eq!(Some(rollout.action[s]), rollout.held[s]);
                assert_eq!(rollout.action_logp[s], 0.0);
                if mode == "learned" || mode == "attention" {
                    assert!(rollout.trigger_logp[s] < 0.0);
                } else {
                    assert_eq!(
                        batch.masks.policy[s], 0.0,
                        "threshold non-events are not in the policy loss"
                    );
                }
                quiet += 1;
            } else {
                // A sampled event: log p + log pi(u | o).
                assert!(rollout.action_logp[s] < 0.0);
                if mode == "learned" || mode == "attention" {
                    assert!(rollout.trigger_logp[s] < 0.0);
                }
                sampled_events += 1;
            }
        }
        assert!(
            forced > 0 && sampled_events > 0,
            "{env}/{mode}: every kind of step occurs"
        );
        if mode != "always" {
            assert!(quiet > 0, "{env}/{mode}: held steps occur");
        } else {
            assert_eq!(quiet, 0);
        }
    }
}

#[test]
fn the_time_limit_ends_the_return_and_the_critic_sees_the_time() {
    // simple_spread episodes last 25 steps; a 32-step rollout from fresh instances truncates at
    // t = 24 and runs 7 steps into the next episode.
    for time_limit in ["terminal", "bootstrap"] {
        let mut config = config("simple_spread", "learned", "ippo");
        config = ExperimentConfig::load(
            &config.to_toml(),
            &[format!("algo.time_limit={time_limit}")],
        )
        .expect("valid");
        let (learner, rollout) = rollout_of(&config);
        let batch = batch_of(&config, &learner, &rollout);
        let (n, num_envs) = (rollout.n_agents, rollout.num_envs);
        let spec = learner.model().spec();
        let width = spec.critic_in();
        let critic_in = flat_values(&batch.critic_in);
        let terminal = time_limit == "terminal";
        assert_eq!(spec.critic_time, terminal);
        for t in 0..32 {
            for env in 0..num_envs {
                let group = t * num_envs + env;
                let step = if t < 25 { t } else { t - 25 };
                assert_eq!(rollout.episode_step[group] as usize, step);
                for agent in 0..n {
                    let s = group * n + agent;
                    if terminal {
                        // The last input is the time into the episode.
                        let time = critic_in[s * width + width - 1];
                        assert_eq!(time, step as f32 / 25.0, "t {t}");
                    }
                    let source = batch.next_value_source[s];
                    match t {
                        24 if terminal => assert_eq!(source, NextValue::End),
                        24 => assert!(matches!(source, NextValue::Bootstrap(_))),
                        31 => assert!(matches!(source, NextValue::Bootstrap(_))),
                        _ => assert_eq!(source, NextValue::Sample(s + num_envs * n)),
                    }
                }
            }
        }
        // Bootstrap rows: the finals' only when the time limit is bootstrapped, then the states
        // after the rollout.
        let rows = batch.bootstrap_in.dims()[0];
        let finals = if terminal { 0 } else { num_envs * n };
        assert_eq!(rows, finals + num_envs * n);
    }
}

#[test]
fn instances_that_decide_at_every_step_are_forced_unpenalised_and_known_to_the_critic() {
    // Half of 4 instances: the first 2 decide at every step in training.
    let share = ["trigger.every_step_share=0.5"];
    let base = config("simple_spread", "learned", "ippo");
    let config =
        ExperimentConfig::load(&base.to_toml(), &share.map(String::from)).expect("a valid config");
    assert_eq!(every_step_instances(0.5, 4), 2);
    let (learner, rollout) = rollout_of(&config);
    let spec = learner.model().spec();
    // One more critic input than without the share: the last, 1 in those instances.
    assert_eq!(
        spec.critic_in(),
        Learner::new(&base)
            .expect("learner")
            .model()
            .spec()
            .critic_in()
            + 1
    );
    let psi = 0.25f32;
    let env = config.env.build();
    let batch = Batch::new(&rollout, spec, env.as_ref(), psi).expect("batch");
    let width = spec.critic_in();
    let critic_in = flat_values(&batch.critic_in);
    let (n, num_envs) = (rollout.n_agents, rollout.num_envs);
    let (mut held, mut penalised) = (0, 0);
    for s in 0..rollout.agent_steps() {
        let every_step = (s / n) % num_envs < 2;
        assert_eq!(
            critic_in[s * width + width - 1],
            f32::from(u8::from(every_step))
        );
        if every_step {
            // An event at every step, forced: no trigger sample, an action sample, no penalty.
            assert!(rollout.event[s] && rollout.forced[s], "sample {s}");
            assert_eq!(rollout.trigger_logp[s], 0.0);
            assert!(rollout.action_logp[s] < 0.0);
            assert_eq!(
                batch.masks.trigger_event[s] + batch.masks.trigger_quiet[s],
                0.0
            );
            assert_eq!((batch.masks.action[s], batch.masks.policy[s]), (1.0, 1.0));
            assert_eq!(batch.penalised_reward[s], rollout.reward[s]);
        } else {
            held += usize::from(!rollout.event[s]);
            penalised += usize::from(batch.penalised_reward[s] != rollout.reward[s]);
        }
    }
    assert!(
        held > 0 && penalised > 0,
        "the other instances hold and pay as before"
    );
    // The states after the rollout (the last rows of the bootstrap inputs) are told too.
    let rows = batch.bootstrap_in.dims()[0];
    let bootstrap = flat_values(&batch.bootstrap_in);
    for env in 0..num_envs {
        for agent in 0..n {
            let row = rows - num_envs * n + env * n + agent;
            assert_eq!(
                bootstrap[row * width + width - 1],
                f32::from(u8::from(env < 2))
            );
        }
    }
}

#[test]
fn only_events_the_learned_trigger_chose_pay_the_penalty() {
    for mode in ["learned", "attention", "threshold", "always"] {
        let config = config("simple_spread", mode, "ippo");
        let (learner, rollout) = rollout_of(&config);
        let psi = 0.25f32;
        let env = config.env.build();
        let batch = Batch::new(&rollout, learner.model().spec(), env.as_ref(), psi).expect("batch");
        let learned = mode == "learned" || mode == "attention";
        let mut penalised = 0;
        for s in 0..rollout.agent_steps() {
            let pays = learned && rollout.event[s] && !rollout.forced[s];
            let expected = rollout.reward[s] - if pays { psi } else { 0.0 };
            assert_eq!(batch.penalised_reward[s], expected, "{mode} sample {s}");
            penalised += usize::from(pays);
        }
        assert_eq!(penalised > 0, learned, "{mode}");
    }
}

#[test]
fn every_trainable_parameter_receives_a_finite_nonzero_gradient() {
    let cases = [
        ("simple_spread", "learned", "ippo"),
        ("simple_spread", "attention", "ippo"),
        ("simple_spread", "attention", "mappo"),
        ("simple_reference", "attention", "ia2c"),
        ("single_integrator", "always", "ippo"),
        ("single_integrator", "threshold", "mappo"),
    ];
    for (env, mode, algo) in cases {
        let config = config(env, mode, algo);
        let (learner, rollout) = rollout_of(&config);
        let batch = batch_of(&config, &learner, &rollout);
        let n = batch.samples();
        let advantages: Vec<f32> = (0..n)
            .map(|i| if i % 3 == 0 { 1.0 } else { -0.5 })
            .collect();
        let returns: Vec<f32> = (0..n).map(|i| (i % 7) as f32 - 3.0).collect();
        let old_values = vec![0.0; n];
        let targets = Targets {
            advantages: &advantages,
            returns: &returns,
            old_values: &old_values,
        };
        let groups: Vec<u32> = (0..batch.groups as u32).collect();
        let loss = if algo == "ia2c" {
            a2c::loss(learner.model(), &batch, &targets, &config.algo)
        } else {
            minibatch_loss(learner.model(), &batch, &targets, &config.algo, &groups)
        }
        .expect("loss");
        let grads = loss.total.backward().expect("backward");
        let vars = learner.model().named_vars();
        assert!(!vars.is_empty());
        if mode == "attention" {
            assert!(
                vars.iter()
                    .any(|(name, _)| name.starts_with("attention.key"))
            );
        }
        for (name, var) in vars {
            let grad = grads
                .get(var.as_tensor())
                .unwrap_or_else(|| panic!("{env}/{mode}/{algo}: no gradient for {name}"));
            let values = flat_values(grad);
            assert!(
                values.iter().all(|g| g.is_finite()),
                "{env}/{mode}/{algo}: non-finite gradient for {name}"
            );
            assert!(
                values.iter().any(|&g| g != 0.0),
                "{env}/{mode}/{algo}: zero gradient for {name}"
            );
        }
    }
}

/// Each loss statistic of `got` within float rounding of `want`'s.
fn close_stats(got: &LossStats, want: &LossStats) {
    for (got, want) in [
        (got.policy_loss, want.policy_loss),
        (got.value_loss, want.value_loss),
        (got.action_entropy, want.action_entropy),
        (got.trigger_entropy, want.trigger_entropy),
        (got.approx_kl, want.approx_kl),
        (got.clipfrac, want.clipfrac),
    ] {
        assert!(
            (got - want).abs() <= 1e-5 * want.abs().max(1.0),
            "{got} vs {want}"
        );
    }
}

#[test]
fn a_minibatch_gradient_split_over_threads_adds_up_to_the_whole() {
    for (mode, algo) in [("attention", "mappo"), ("learned", "ippo")] {
        let config = config("simple_spread", mode, algo);
        let (learner, rollout) = rollout_of(&config);
        let batch = batch_of(&config, &learner, &rollout);
        let n = batch.samples();
        let advantages: Vec<f32> = (0..n).map(|i| ((i * 7) % 11) as f32 - 5.0).collect();
        let returns: Vec<f32> = (0..n).map(|i| (i % 5) as f32 * 0.3).collect();
        let old_values: Vec<f32> = (0..n).map(|i| (i % 3) as f32 * 0.1).collect();
        let targets = Targets {
            advantages: &advantages,
            returns: &returns,
            old_values: &old_values,
        };
        let vars: Vec<_> = learner
            .model()
            .named_vars()
            .into_iter()
            .map(|(_, v)| v)
            .collect();
        // A shuffled minibatch of a third of the environment steps.
        let groups: Vec<u32> = (0..batch.groups as u32).rev().step_by(3).collect();
        let whole =
            minibatch_loss(learner.model(), &batch, &targets, &config.algo, &groups).expect("loss");
        let expected =
            flat_gradients(&vars, &whole.total.backward().expect("backward")).expect("gradients");
        let expected_stats = whole.stats(config.algo.clip_coef, 0.0).expect("stats");
        let gradient = |threads, beside_critic| {
            minibatch_gradient(
                learner.model(),
                &vars,
                &batch,
                &targets,
                &config.algo,
                &groups,
                UpdateThreads {
                    threads,
                    beside_critic,
                },
            )
            .expect("gradient")
        };
        // One thread is the plain loss's gradient, bit for bit.
        let (one, one_stats) = gradient(1, 0);
        assert_eq!(one, expected, "{mode}/{algo}");
        assert_eq!(one_stats, expected_stats, "{mode}/{algo}");
        // Two threads, the critic's part beside the actor's, are the same bits: each parameter's
        // gradient comes from one part, by the same operations.
        let (two, two_stats) = gradient(2, 0);
        assert_eq!(two, expected, "{mode}/{algo}: two threads");
        assert_eq!(two_stats, expected_stats, "{mode}/{algo}: two threads");
        // Two threads with the critic's also taking the actor's part of the last 3 eighths of the
        // steps, and three threads (the actor's steps in two shards, one eighth beside the
        // critic), add up to it to float rounding, and the same plan again gives the same bits.
        for (threads, beside) in [(2, 3), (3, 1)] {
            let (split, split_stats) = gradient(threads, beside);
            assert_ne!(
                split, expected,
                "{mode}/{algo}: {threads} threads, {beside} split"
            );
            assert_eq!(
                gradient(threads, beside).0,
                split,
                "{mode}/{algo}: shards are deterministic"
            );
            let mut worst = 0f32;
            for (a, b) in split.iter().zip(&expected) {
                let (a, b) = (a.as_ref().expect("gradient"), b.as_ref().expect("gradient"));
                let scale = b.iter().fold(1e-3f32, |m, x| m.max(x.abs()));
                for (x, y) in a.iter().zip(b) {
                    worst = worst.max((x - y).abs() / scale);
                }
            }
            assert!(
                worst < 1e-4,
                "{mode}/{algo}: shards differ by {worst} of the scale"
            );
            close_stats(&split_stats, &expected_stats);
        }
    }
}

#[test]
fn a_checkpointed_learner_resumes_exactly() {
    let dir_tmp = tempfile::tempdir().expect("a temporary directory");
    let dir = dir_tmp.path().to_path_buf();
    let config = config("simple_spread", "attention", "mappo");
    let (mut original, first) = rollout_of(&config);
    original.update(&first).expect("update");
    original.save_checkpoint(&dir, None).expect("save");
    let mut restored = Learner::load_checkpoint(&dir).expect("load");
    assert_eq!(restored.policy_version(), 1);
    assert_eq!(restored.env_steps(), original.env_steps());
    assert_eq!(
        restored.weights(&[]).expect("weights"),
        original.weights(&[]).expect("weights")
    );
    // The next update from either gives the same bits: optimiser moments, value normaliser and
    // minibatch order all came back.
    let (_, second) = rollout_of(&config);
    let a = original.update(&second).expect("update");
    let b = restored.update(&second).expect("update");
    assert_eq!(a, b);
    assert_eq!(
        restored.weights(&[]).expect("weights"),
        original.weights(&[]).expect("weights")
    );
}

#[test]
fn a_worker_and_policy_server_restored_from_their_saved_state_collect_the_same_rollouts() {
    // Mid-episode (two fifths of it), then an episode's length more, across an episode's
    // end: the environments, their streams, the held actions, the event
    // observations, the AET boards and the sampling streams must all come back.
    for (env, mode) in [
        ("simple_spread", "attention"),
        ("simple_reference", "attention"),
        ("single_integrator", "learned"),
        ("matrix_game", "threshold"),
    ] {
        let config = config(env, mode, "ippo");
        let mut worker = RolloutWorker::new(&config, 3, 6).expect("worker");
        let mut server = PolicyServer::new(&config, worker.env_spec(), 5).expect("server");
        fn policy(server: &mut PolicyServer) -> LocalPolicy<'_> {
            LocalPolicy { server, session: 1 }
        }
        let length = worker.env_spec().max_steps;
        worker
            .collect(length * 2 / 5, &mut policy(&mut server))
            .expect("collect");
        let saved = serde_json::to_string(&(worker.state(), server.session_state(1)))
            .expect("the state serialises");
        let expected = worker
            .collect(length, &mut policy(&mut server))
            .expect("collect");

        // Another seed everywhere, and another session number: only the state makes them agree.
        let (worker_state, session_state): (WorkerState, SessionState) =
            serde_json::from_str(&saved).expect("the state parses");
        let mut restored = RolloutWorker::new(&config, 3, 1234).expect("worker");
        let mut restored_server =
            PolicyServer::new(&config, restored.env_spec(), 99).expect("server");
        restored.restore(&worker_state).expect("restore");
        restored_server
            .restore_session(7, &session_state)
            .expect("restore");
        let got = restored
            .collect(
                length,
                &mut LocalPolicy {
                    server: &mut restored_server,
                    session: 7,
                },
            )
            .expect("collect");
        assert_eq!(got, expected, "{env} {mode}");
        assert!(
            !got.episodes.is_empty(),
            "{env}: the rollout ends an episode"
        );

        // A state of another size is refused, naming what does not fit.
        let mut other = RolloutWorker::new(&config, 2, 6).expect("worker");
        let err = other
            .restore(&worker_state)
            .expect_err("three instances into two");
        let n = worker.env_spec().n_agents;
        assert!(
            err.to_string().contains(&format!(
                "the stored worker state's held has {} values, this worker's {}",
                3 * n,
                2 * n
            )),
            "{err}"
        );
    }
}

#[test]
fn a_crash_while_checkpointing_leaves_the_previous_checkpoint_whole() {
    let dir_tmp = tempfile::tempdir().expect("a temporary directory");
    let dir = dir_tmp.path().to_path_buf();
    let config = config("simple_spread", "learned", "ippo");
    let (mut learner, first) = rollout_of(&config);
    learner.update(&first).expect("update");
    learner.save_checkpoint(&dir, None).expect("save");
    let saved = learner.weights(&[]).expect("weights");
    // Update 2 is being checkpointed when the process dies: its model is in place, its
    // optimiser only half written, its sidecar not yet.
    let (_, second) = rollout_of(&config);
    learner.update(&second).expect("update");
    let scratch = dir.join("scratch");
    learner.save_checkpoint(&scratch, None).expect("save");
    std::fs::copy(
        scratch.join("model-2.safetensors"),
        dir.join("model-2.safetensors"),
    )
    .expect("copy");
    let optimizer = std::fs::read(scratch.join("optimizer-2.safetensors")).expect("read");
    std::fs::write(
        dir.join(".optimizer-2.safetensors.tmp"),
        &optimizer[..optimizer.len() / 2],
    )
    .expect("write");
    std::fs::remove_dir_all(&scratch).expect("clean");

    // The learner comes back from update 1, whole.
    let restored = Learner::load_checkpoint(&dir).expect("load");
    assert_eq!(restored.updates(), 1);
    assert_eq!(restored.weights(&[]).expect("weights"), saved);
    // Its next checkpoint sweeps away what the crash left.
    restored.save_checkpoint(&dir, None).expect("save");
    let mut left: Vec<String> = std::fs::read_dir(&dir)
        .expect("dir")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    left.sort();
    assert_eq!(
        left,
        [
            "model-1.safetensors",
            "optimizer-1.safetensors",
            "state.json"
        ]
    );
}

#[test]
fn keys_a_trigger_mode_does_not_read_leave_its_run_unchanged() {
    let base_tmp = tempfile::tempdir().expect("a temporary directory");
    let base = base_tmp.path();
    let run = |config: &ExperimentConfig, name: &str| {
        let dir = base.join(name);
        let summary = train(config, &dir, &mut Quiet).expect("train");
        (metrics_without_timing(&dir), summary.eval_return_mean)
    };
    for mode in ["always", "threshold", "learned"] {
        let mut a = config("simple_spread", mode, "ippo");
        a.train.total_env_steps = 128 * 3;
        a.trigger.penalty = 0.01;
        a.trigger.penalty_warmup = 0.0;
        a.model.trigger_init_rate = 0.9;
        let mut b = a.clone();
        b.trigger.penalty = 0.3;
        b.trigger.penalty_warmup = 0.5;
        b.model.trigger_init_rate = 0.2;
        b.algo.trigger_ent_coef = a.algo.trigger_ent_coef + 0.05;
        if mode == "always" {
            b.trigger.threshold = a.trigger.threshold * 2.0 + 0.5;
        }
        let read_alike = a.as_read().to_toml() == b.as_read().to_toml();
        let (ra, rb) = (run(&a, &format!("{mode}-a")), run(&b, &format!("{mode}-b")));
        assert_eq!(ra.0.len(), 3, "one row per update");
        // Without a learned trigger the two read alike and train alike; with one, the penalty
        // and the head's initial rate are read, and change the run.
        assert_eq!(read_alike, mode != "learned", "{mode}");
        assert_eq!(
            ra == rb,
            read_alike,
            "{mode}: the runs agree exactly when the reads do"
        );
    }
}

#[test]
fn the_same_seed_gives_the_same_metrics() {
    let base_tmp = tempfile::tempdir().expect("a temporary directory");
    let base = base_tmp.path().to_path_buf();
    let read = metrics_without_timing;
    for (env, mode) in [("simple_spread", "attention"), ("matrix_game", "learned")] {
        let mut runs = Vec::new();
        for (i, seed) in [3, 3, 4].iter().enumerate() {
            let mut config = config(env, mode, "ippo");
            config.train.seed = *seed;
            config.train.total_env_steps = 128 * 3;
            let dir = base.join(format!("{env}-{i}"));
            let summary = train(&config, &dir, &mut Quiet).expect("train");
            runs.push((read(&dir), summary.eval_return_mean));
        }
        assert_eq!(runs[0].0.len(), 3, "one row per update");
        assert_eq!(
            runs[0], runs[1],
            "{env}/{mode}: the same seed reproduces the run"
        );
        assert_ne!(
            runs[0].0, runs[2].0,
            "{env}/{mode}: another seed gives another run"
        );
    }
}

#[test]
fn an_a2c_update_logs_the_kl_its_step_moved_the_policy() {
    let config = config("simple_spread", "learned", "ia2c");
    let (mut learner, rollout) = rollout_of(&config);
    let batch = batch_of(&config, &learner, &rollout);
    let stats = learner.update(&rollout).expect("update");
    // The KL recomputed here from the policy after the step, over the samples whose action or
    // trigger was sampled: mean of (r - 1) - ln r with r = pi_new / pi_old.
    let groups: Vec<u32> = (0..batch.groups as u32).collect();
    let rows = batch.rows_of(&groups);
    let after = policy_terms(learner.model(), &batch, &groups, &rows).expect("terms");
    let logp = after.logp.to_vec1::<f32>().expect("logp");
    let mask = batch.masks.rows(&rows).policy;
    let (mut kl, mut count) = (0.0f64, 0.0f64);
    for ((new, old), m) in logp.iter().zip(&batch.old_logp).zip(&mask) {
        let log_ratio = f64::from(new - old);
        kl += f64::from(*m) * (log_ratio.exp() - 1.0 - log_ratio);
        count += f64::from(*m);
    }
    let kl = kl / count;
    assert!(kl > 1e-7, "the step moved the policy: {kl}");
    assert!(
        (stats.losses.approx_kl - kl).abs() <= 1e-6 * kl.max(1e-3),
        "logged {} against {kl}",
        stats.losses.approx_kl
    );
    assert_eq!(stats.losses.clipfrac, 0.0);
}

#[test]
fn a_masked_attention_equals_attention_over_the_heard_entries_alone() {
    use candle::{Device, Tensor};
    let config = config("simple_spread", "attention", "ippo");
    let learner = Learner::new(&config).expect("learner");
    let model = learner.model();
    let (n, h) = (3, config.model.hidden);
    let mut rng = etmapg_common::rng::Rng::new(11);
    let mut random =
        |len: usize| -> Vec<f32> { (0..len).map(|_| rng.uniform(-1.0, 1.0) as f32).collect() };
    let features = Tensor::from_vec(random(h), (1, 1, h), &Device::Cpu).expect("features");
    let messages = Tensor::from_vec(random(n * h), (1, n, h), &Device::Cpu).expect("messages");
    // The query hears entries 0 and 2, not 1.
    let mask = Tensor::from_vec(
        vec![0.0, etmapg_common::comm::MASKED, 0.0],
        (1, 1, n),
        &Device::Cpu,
    )
    .expect("mask");
    let masked = model
        .attend(&features, &messages, Some(&mask))
        .expect("attend");
    let heard = messages
        .index_select(&Tensor::new(&[0u32, 2], &Device::Cpu).expect("index"), 1)
        .expect("select");
    let alone = model.attend(&features, &heard, None).expect("attend");
    let (masked, alone) = (flat_values(&masked), flat_values(&alone));
    for (a, b) in masked.iter().zip(&alone) {
        assert!((a - b).abs() <= 1e-6, "{a} against {b}");
    }
    // And the entry left out mattered: without the mask the aggregate differs.
    let open = model.attend(&features, &messages, None).expect("attend");
    let open = flat_values(&open);
    assert!(open.iter().zip(&alone).any(|(a, b)| (a - b).abs() > 1e-4));
}

#[test]
fn a_communication_graph_limits_the_messages_and_one_that_reaches_everyone_changes_nothing() {
    let base_tmp = tempfile::tempdir().expect("a temporary directory");
    let base = base_tmp.path().to_path_buf();
    let run = |name: &str, sets: &[&str]| -> (Vec<Vec<String>>, Summary) {
        let mut overrides: Vec<String> = [
            "env.n_agents=4",
            "trigger.mode=attention",
            "train.num_envs=4",
            "train.rollout_len=32",
            "train.total_env_steps=384",
            "train.eval_episodes=4",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        overrides.extend(sets.iter().map(|s| s.to_string()));
        let config = ExperimentConfig::load("[env]\nname = \"simple_spread\"\n", &overrides)
            .expect("config");
        let dir = base.join(name);
        let summary = train(&config, &dir, &mut Quiet).expect("train");
        let text = std::fs::read_to_string(dir.join("metrics.csv")).expect("metrics.csv");
        let rows = text
            .lines()
            .map(|l| l.split(',').map(str::to_string).collect::<Vec<_>>())
            .map(|mut cells| {
                // Without the timing columns, the last two.
                cells.truncate(cells.len() - 2);
                cells
            })
            .collect();
        (rows, summary)
    };
    let (full_rows, full) = run("full", &[]);
    // Every agent is within 100 of every other: the mask adds zeros, and nothing changes.
    let (wide_rows, wide) = run(
        "wide",
        &["trigger.comm_graph=\"radius\"", "trigger.comm_radius=100.0"],
    );
    assert_eq!(wide_rows, full_rows);
    assert_eq!(wide.messages, full.messages);
    assert_eq!(
        full.messages,
        full.policy_calls * 3,
        "every event reaches the 3 others"
    );
    // Within 0.3 far fewer hear each message. On the chain the two end agents have one
    // listener and the middle two have two.
    let (_, near) = run(
        "near",
        &["trigger.comm_graph=\"radius\"", "trigger.comm_radius=0.3"],
    );
    assert!(near.messages < near.policy_calls * 3 / 2, "{near:?}");
    // No one heard: no message counted, and the same run as a radius too small to reach anyone
    // (the agents never share a position).
    let (none_rows, none) = run("none", &["trigger.comm_graph=\"none\""]);
    assert_eq!(none.messages, 0);
    assert!(none.policy_calls > 0);
    let (tiny_rows, _) = run(
        "tiny",
        &["trigger.comm_graph=\"radius\"", "trigger.comm_radius=1e-9"],
    );
    assert_eq!(none_rows, tiny_rows);
    let (_, chain) = run("chain", &["trigger.comm_graph=\"chain\""]);
    assert!(
        chain.messages < chain.policy_calls * 2 && chain.messages > chain.policy_calls,
        "{chain:?}"
    );
}

#[test]
// One index walks several parallel per-sample arrays, as in the discrete test above.
#[allow(clippy::needless_range_loop)]
fn continuous_actions_are_held_between_events_and_their_density_is_recomputed() {
    for (env, mode, algo) in [
        ("simple_spread", "learned", "ippo"),
        ("simple_reference", "attention", "mappo"),
        ("single_integrator", "learned", "ia2c"),
        ("single_integrator", "always", "ippo"),
    ] {
        let config = ExperimentConfig::load(
            &config(env, mode, algo).to_toml(),
            &["env.continuous_actions=true".into()],
        )
        .expect("a valid config");
        let (learner, rollout) = rollout_of(&config);
        let dim = config.env.spec().actions.continuous_dim();
        assert!(dim > 0 && rollout.action.is_empty() && rollout.held.is_empty());
        let batch = batch_of(&config, &learner, &rollout);
        let groups: Vec<u32> = (0..batch.groups as u32).collect();
        let rows = batch.rows_of(&groups);
        let terms = policy_terms(learner.model(), &batch, &groups, &rows).expect("terms");
        let logp = terms.logp.to_vec1::<f32>().expect("values");
        // The policy starts with a standard deviation of 1 per value: the entropy of `dim`
        // standard normals, dim * (1 + ln 2 pi) / 2, on every row.
        let entropy = terms.action_entropy.to_vec1::<f32>().expect("entropy");
        let want = dim as f64 * (1.0 + std::f64::consts::TAU.ln()) / 2.0;
        assert!(entropy.iter().all(|&h| (f64::from(h) - want).abs() < 1e-5));
        let mut held_steps = 0;
        for s in 0..rollout.agent_steps() {
            // The update's density (candle, float32) is the one the policy server sampled with
            // (per value, float64): the ratio of the first epoch is 1.
            assert!(
                (logp[s] - batch.old_logp[s]).abs() < 1e-4,
                "{env}/{mode} sample {s}: {} vs {}",
                logp[s],
                batch.old_logp[s]
            );
            let held = &rollout.held_value[s * dim..(s + 1) * dim];
            if rollout.forced[s] {
                assert!(
                    held.iter().all(|&v| v == 0.0),
                    "nothing held at a forced event"
                );
            } else if !rollout.event[s] {
                assert_eq!(rollout.action_value_of(s), held, "{env}/{mode}: held");
                assert_eq!(rollout.action_logp[s], 0.0);
                held_steps += 1;
            }
        }
        if mode != "always" {
            assert!(held_steps > 0, "{env}/{mode}: held steps occur");
        }
        // Every parameter, the log standard deviation among them, is trained.
        let advantages: Vec<f32> = (0..batch.samples())
            .map(|i| if i % 3 == 0 { 1.0 } else { -0.5 })
            .collect();
        let returns = vec![1.0; batch.samples()];
        let old_values = vec![0.0; batch.samples()];
        let targets = Targets {
            advantages: &advantages,
            returns: &returns,
            old_values: &old_values,
        };
        let loss = if algo == "ia2c" {
            a2c::loss(learner.model(), &batch, &targets, &config.algo)
        } else {
            minibatch_loss(learner.model(), &batch, &targets, &config.algo, &groups)
        }
        .expect("loss");
        let grads = loss.total.backward().expect("backward");
        let named = learner.model().named_vars();
        let (_, log_std) = named
            .iter()
            .find(|(name, _)| name == "action_head.log_std")
            .expect("a continuous head has a log-std");
        let grad = grads.get(log_std.as_tensor()).expect("a log-std gradient");
        let values = grad.to_vec1::<f32>().expect("values");
        assert!(values.iter().all(|g| g.is_finite()) && values.iter().any(|&g| g != 0.0));
    }
}

#[test]
fn the_evaluation_motion_agrees_with_its_trace() {
    // An untrained learned-trigger policy on simple_spread (random moves, some held) over the
    // traced episodes: the motion computed over the whole evaluation, recomputed here from the
    // trace's positions and actions.
    let config = config("simple_spread", "learned", "ippo");
    assert_eq!(config.train.eval_episodes, TRACED_EPISODES);
    let learner = Learner::new(&config).expect("learner");
    let evaluation = final_evaluation(&config, &learner, Deciding::AsTrained).expect("evaluation");
    let motion = evaluation.motion.expect("simple_spread has a motion");
    let (mut still, mut no_moves, mut steps, mut last_moves) = (0, 0, 0, Vec::new());
    for episode in &evaluation.trace.episodes {
        for i in 0..evaluation.trace.n_agents {
            let [x0, y0] = episode.agent_pos[0][i];
            still +=
                usize::from(episode.agent_pos.iter().all(|p| {
                    f64::from(p[i][0] - x0).hypot(f64::from(p[i][1] - y0)) < STILL_WITHIN
                }));
            let moves: Vec<bool> = episode.action.iter().map(|a| a[i] != 0).collect();
            steps += moves.len();
            no_moves += moves.iter().filter(|m| !**m).count();
            last_moves.push(moves.iter().rposition(|m| *m).map_or(0, |t| t + 1));
        }
    }
    let agent_episodes = TRACED_EPISODES * evaluation.trace.n_agents;
    assert_eq!(last_moves.len(), agent_episodes);
    last_moves.sort_unstable();
    let middle = agent_episodes / 2;
    let median = (last_moves[middle - 1] + last_moves[middle]) as f64 / 2.0;
    assert_eq!(motion.still_share, still as f64 / agent_episodes as f64);
    assert_eq!(motion.no_move_share, Some(no_moves as f64 / steps as f64));
    assert_eq!(motion.last_move_median, Some(median));
    // The untrained policy moves at most steps but not at all of them.
    assert!(
        (0.05..0.6).contains(&(no_moves as f64 / steps as f64)),
        "{no_moves} of {steps}"
    );
}

#[test]
fn the_trace_gives_the_trigger_probability_where_one_was_sampled() {
    // An untrained trigger head fires with probability trigger_init_rate (its output weights
    // start near zero, its bias at the rate's logit), so every sampled step of the trace holds
    // about 0.9; the forced first step holds none.
    let config = config("simple_spread", "learned", "ippo");
    assert_eq!(config.model.trigger_init_rate, 0.9);
    let learner = Learner::new(&config).expect("learner");
    let evaluation = final_evaluation(&config, &learner, Deciding::AsTrained).expect("evaluation");
    for episode in &evaluation.trace.episodes {
        assert_eq!(episode.trigger_prob.len(), episode.event.len());
        for (t, step) in episode.trigger_prob.iter().enumerate() {
            for p in step {
                match (t, p) {
                    (0, None) => {}
                    (0, Some(p)) => panic!("a forced first step has probability {p}"),
                    (_, Some(p)) => assert!((p - 0.9).abs() < 0.05, "step {t}: {p}"),
                    (_, None) => panic!("step {t} was sampled but has no probability"),
                }
            }
        }
    }
    // Deciding at every step, or without a learned trigger, nothing is sampled.
    let unsampled = |config: &ExperimentConfig, learner: &Learner, deciding| {
        let evaluation = final_evaluation(config, learner, deciding).expect("evaluation");
        let episodes = &evaluation.trace.episodes;
        !episodes.is_empty() && episodes.iter().all(|e| e.trigger_prob.is_empty())
    };
    assert!(unsampled(&config, &learner, Deciding::EveryStep));
    // A head that starts at 0.2 under a floor of 0.5 fires with 0.5 + 0.5 x 0.2 = 0.6; the same
    // weights evaluated at a floor of 0.3 with 0.3 + 0.7 x 0.2 = 0.44.
    let floored = ExperimentConfig::load(
        &config.to_toml(),
        &[
            "trigger.fire_floor=0.5".into(),
            "model.trigger_init_rate=0.2".into(),
        ],
    )
    .expect("a valid config");
    let learner = Learner::new(&floored).expect("learner");
    for (floor, expected) in [(0.5, 0.6), (0.3, 0.44)] {
        let at =
            ExperimentConfig::load(&floored.to_toml(), &[format!("trigger.fire_floor={floor}")])
                .expect("a valid config");
        let evaluation = final_evaluation(&at, &learner, Deciding::AsTrained).expect("evaluation");
        let probs: Vec<f32> = evaluation
            .trace
            .episodes
            .iter()
            .flat_map(|e| {
                e.trigger_prob
                    .iter()
                    .skip(1)
                    .flatten()
                    .map(|p| p.expect("sampled"))
            })
            .collect();
        assert!(!probs.is_empty());
        for p in probs {
            assert!((f64::from(p) - expected).abs() < 0.02, "floor {floor}: {p}");
        }
    }
    let always = self::config("simple_spread", "always", "ippo");
    assert!(unsampled(
        &always,
        &Learner::new(&always).expect("learner"),
        Deciding::AsTrained
    ));
}
