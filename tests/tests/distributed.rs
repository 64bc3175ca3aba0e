//! The distributed mode on real gRPC over loopback (port 0, in-process): a learner and actors
//! complete experiments; one actor reproduces the embedded mode exactly, and so does each of
//! several seeds trained side by side with an actor each; killed actors, cut
//! uploads and a restarted learner lose nothing that was accepted or checkpointed; bad tokens and
//! malformed requests are refused while the learner keeps serving.

use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::time::Duration;

use etmapg::train::{Quiet, train};
use etmapg_common::config::ExperimentConfig;
use etmapg_learner::metrics::{MetricsRow, read_metrics};
use etmapg_proto as proto;
use etmapg_proto::transport::{ClientAuth, connect};
use etmapg_proto::wire::rollout_parts;
use etmapg_tests::*;
use tonic::Code;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_actor_over_tcp_reproduces_the_embedded_run() {
    reproduces_the_embedded_run(&config_text(6)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_actor_over_tcp_reproduces_the_embedded_run_with_continuous_actions() {
    // The continuous integrator: held values, Gaussian answers and their densities cross the wire.
    let text = config_text_of(
        "[env]\nname = \"single_integrator\"\ncontinuous_actions = true\n\
         [trigger]\nmode = \"learned\"\n",
        6,
    );
    reproduces_the_embedded_run(&text).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_actor_collecting_ahead_reproduces_the_embedded_run_one_version_behind() {
    // `train.collect_ahead = 1`: the actor steps its next rollout with the weights it has while
    // the learner trains on the last, so every update after the first trains on a rollout of the
    // version before it. Embedded and over TCP alike, and the same bits in both.
    let text = config_text(6).replace("collect_ahead = 0", "collect_ahead = 1");
    assert!(text.contains("collect_ahead = 1"), "{text}");
    let lags: Vec<u64> = reproduces_the_embedded_run(&text)
        .await
        .iter()
        .map(|row| row.policy_lag)
        .collect();
    assert_eq!(lags, [0, 1, 1, 1, 1, 1]);
}

/// `text` trained in the embedded mode and by one actor over TCP: the same metrics, summary and
/// accounting. Returns the distributed run's metrics.
async fn reproduces_the_embedded_run(text: &str) -> Vec<MetricsRow> {
    let scratch = temp_dir("embedded-equal");
    let data = scratch.path().to_path_buf();
    let text = text.to_string();
    let config = ExperimentConfig::load(&text, &[]).expect("config");
    let embedded_dir = data.join("embedded");
    let cfg = config.clone();
    let dir = embedded_dir.clone();
    tokio::task::spawn_blocking(move || train(&cfg, &dir, &mut Quiet))
        .await
        .expect("join")
        .expect("embedded training");

    let learner = start(&data.join("learner"), "127.0.0.1:0", Some(TOKEN)).await;
    let url = learner.url();
    let id = submit(&url, &text, &[]).await;
    let (control, _, actor) = spawn_actor(&url, Some(TOKEN), "only", 0);
    let e = wait_until(&url, &id, Duration::from_secs(120), "done", is_done).await;
    control.stop();
    actor.await.expect("join").expect("the actor ends cleanly");

    let run_dir = PathBuf::from(&e.run_dirs[0]);
    let distributed = metrics_without_timing(&run_dir);
    assert_eq!(distributed.len(), 6, "one row per update");
    assert_eq!(distributed, metrics_without_timing(&embedded_dir));
    let (a, b) = (summary(&run_dir), summary(&embedded_dir));
    let accounting = e.accounting.expect("accounting");
    assert_eq!(
        accounting.decisions_served, accounting.policy_calls,
        "one actor: every decision served was trained on"
    );
    assert_eq!(
        accounting.policy_calls as f64,
        b["policy_calls"].as_f64().expect("calls")
    );
    for key in [
        "eval_return_mean",
        "eval_trigger_rate",
        "policy_calls",
        "bytes_up",
        "bytes_down",
    ] {
        assert_eq!(a[key], b[key], "summary.json {key}");
    }
    learner.stop(Duration::from_secs(5)).await.expect("stop");
    read_metrics(&run_dir.join("metrics.csv")).expect("metrics")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_actors_complete_an_experiment_and_every_decision_is_a_policy_call() {
    let scratch = temp_dir("two-actors");
    let data = scratch.path().to_path_buf();
    let learner = start(&data, "127.0.0.1:0", Some(TOKEN)).await;
    let url = learner.url();
    let id = submit(&url, &config_text(10), &[7, 8]).await;
    let (c1, s1, a1) = spawn_actor(&url, Some(TOKEN), "one", 4);
    let (c2, s2, a2) = spawn_actor(&url, Some(TOKEN), "two", 4);
    let e = wait_until(&url, &id, Duration::from_secs(180), "done", is_done).await;
    for c in [&c1, &c2] {
        c.stop();
    }
    a1.await.expect("join").expect("actor one");
    a2.await.expect("join").expect("actor two");
    // Both served (the runs are short enough to end between two polls of the state, so this is
    // read from the actors rather than from a moment with two sessions open).
    for stats in [&s1, &s2] {
        assert!(stats.sessions.load(Ordering::SeqCst) >= 1);
        assert!(stats.rollouts_uploaded.load(Ordering::SeqCst) >= 1);
    }

    // Both seeds ran, each into its own directory with the layout of `etmapg train`.
    assert_eq!(e.run_dirs.len(), 2);
    for dir in &e.run_dirs {
        let dir = PathBuf::from(dir);
        for file in [
            "config.toml",
            "metrics.csv",
            "summary.json",
            "return.svg",
            "trigger_rate.svg",
        ] {
            assert!(dir.join(file).exists(), "{} lacks {file}", dir.display());
        }
        assert!(dir.join("checkpoints/state.json").exists());
        let rows = metrics_without_timing(&dir);
        assert_eq!(rows.len(), 10);
        // Every update took exactly one batch: two 4-instance rollouts of 32 steps.
        for (i, row) in rows.iter().enumerate() {
            assert_eq!(
                row[1],
                ((i + 1) * 256).to_string(),
                "env_steps of update {}",
                i + 1
            );
        }
    }
    // The accounting of the last run: every agent decision recorded in the accepted rollouts was
    // made by the policy server, and nothing was refused.
    let a = e.accounting.expect("accounting");
    assert_eq!(a.agent_steps, 10 * 256 * 2);
    assert_eq!(a.rollouts_accepted, 20);
    assert_eq!(a.rollouts_rejected + a.uploads_incomplete, 0, "{a:?}");
    // A rollout comes stale when one actor is much slower than the other (on a busy machine the
    // other can fill two batches while it collects one): dropped and counted, not refused.
    // Decisions of stale rollouts, and of rollouts in flight when a run's last batch filled, are
    // served but never trained on: a few rollouts per actor (each is 4 x 32 x 2 agent-steps).
    assert!(a.policy_calls <= a.decisions_served);
    assert!(
        a.decisions_served <= a.policy_calls + (2 * 2 + a.rollouts_stale) * (4 * 32 * 2),
        "{a:?}"
    );
    let rows_calls: u64 = metrics_column(&PathBuf::from(&e.run_dirs[1]), "policy_calls")
        .iter()
        .sum::<f64>() as u64;
    assert_eq!(a.policy_calls, rows_calls);
    // The trigger rate times agent-steps is the number of events.
    let rates = metrics_column(&PathBuf::from(&e.run_dirs[1]), "trigger_rate");
    let events: f64 = rates.iter().map(|r| r * 512.0).sum();
    assert!((events - a.policy_calls as f64).abs() < 1e-6 * events);
    assert!(
        a.policy_calls < a.agent_steps,
        "some steps re-used held actions"
    );
    assert!(a.max_policy_lag <= 1);
    // The actors sent one Act request per step with an event, and the learner saw all of them
    // (both runs; the first run's are in its metrics).
    let sent = s1.act_requests.load(Ordering::SeqCst) + s2.act_requests.load(Ordering::SeqCst);
    let first_run: f64 = metrics_column(&PathBuf::from(&e.run_dirs[0]), "act_requests")
        .iter()
        .sum();
    assert_eq!(sent, first_run as u64 + a.act_requests);
    learner.stop(Duration::from_secs(5)).await.expect("stop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn seeds_train_side_by_side_and_each_is_the_run_of_its_seed_alone() {
    let scratch = temp_dir("concurrent-runs");
    let data = scratch.path().to_path_buf();
    let text = config_text(6);
    let seeds = [3, 4, 5, 6];
    // Each seed alone, in the embedded mode (one actor, which one actor over TCP reproduces).
    let mut alone = Vec::new();
    for seed in seeds {
        let mut config = ExperimentConfig::load(&text, &[]).expect("config");
        config.train.seed = seed;
        let dir = data.join(format!("alone-{seed}"));
        let out = dir.clone();
        tokio::task::spawn_blocking(move || train(&config, &out, &mut Quiet))
            .await
            .expect("join")
            .expect("embedded training");
        alone.push(dir);
    }

    // All four at once on one learner, one actor per run.
    let learner_data = data.join("learner");
    let hub = etmapg_learner::hub::HubOptions {
        max_concurrent_runs: 4,
        max_sessions_per_run: 1,
        ..hub_options(&learner_data)
    };
    let learner = start_with(
        &learner_data,
        "127.0.0.1:0",
        Some(TOKEN),
        hub,
        Default::default(),
    )
    .await;
    let url = learner.url();
    let id = submit(&url, &text, &seeds).await;
    let actors: Vec<_> = (0..4)
        .map(|i| spawn_actor(&url, Some(TOKEN), &format!("actor-{i}"), 0))
        .collect();
    let most_runs = std::cell::Cell::new(0);
    let most_sessions = std::cell::Cell::new(0);
    let e = wait_until(&url, &id, Duration::from_secs(240), "done", |e| {
        most_runs.set(most_runs.get().max(e.runs.len()));
        let sessions = e.runs.iter().map(|r| r.sessions).max().unwrap_or(0);
        most_sessions.set(most_sessions.get().max(sessions));
        is_done(e)
    })
    .await;
    for (control, _, actor) in actors {
        control.stop();
        actor.await.expect("join").expect("the actor ends cleanly");
    }
    assert!(
        most_runs.get() >= 2,
        "runs were in progress side by side (at most {} seen)",
        most_runs.get()
    );
    assert_eq!(most_sessions.get(), 1, "one actor per run");
    assert!(e.runs.is_empty(), "nothing in progress once done");
    for (i, alone) in alone.iter().enumerate() {
        let dir = PathBuf::from(&e.run_dirs[i]);
        let rows = metrics_without_timing(&dir);
        assert_eq!(rows.len(), 6, "seed {}: one row per update", seeds[i]);
        assert_eq!(rows, metrics_without_timing(alone), "seed {}", seeds[i]);
        let (a, b) = (summary(&dir), summary(alone));
        assert_eq!(a["eval_return_mean"], b["eval_return_mean"]);
        assert_eq!(a["policy_calls"], b["policy_calls"]);
        let sent: serde_json::Value = serde_json::from_str(&e.summaries[i]).expect("JSON");
        assert_eq!(sent, a, "the summary of run {i} is its summary.json");
    }
    learner.stop(Duration::from_secs(5)).await.expect("stop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_actor_and_a_cut_upload_never_reach_an_update() {
    let scratch = temp_dir("kill");
    let data = scratch.path().to_path_buf();
    let learner = start(&data, "127.0.0.1:0", Some(TOKEN)).await;
    let url = learner.url();
    let id = submit(&url, &config_text(14), &[]).await;
    let (victim, _, dead) = spawn_actor(&url, Some(TOKEN), "victim", 4);
    let (survivor, _, alive) = spawn_actor(&url, Some(TOKEN), "survivor", 4);
    wait_until(&url, &id, Duration::from_secs(60), "three updates", |e| {
        e.updates >= 3
    })
    .await;

    // Kill one actor mid-rollout: its rollout in progress is abandoned.
    victim.kill();
    dead.await
        .expect("join")
        .expect("a killed actor just stops");

    // A by-hand session uploads the first two parts of a rollout and stops.
    let assignment = register(&url, 4).await;
    assert!(!assignment.idle);
    let parts = rollout_parts(&rollout_for(&assignment), assignment.session_id, 0, 8);
    assert_eq!(parts.len(), 4);
    let cut = actor_client(&url, Some(TOKEN))
        .upload_trajectories(tokio_stream::iter(parts[..2].to_vec()))
        .await
        .expect_err("an incomplete upload is refused");
    assert_eq!(cut.code(), Code::InvalidArgument, "{cut:?}");

    let e = wait_until(&url, &id, Duration::from_secs(180), "done", is_done).await;
    survivor.stop();
    alive.await.expect("join").expect("survivor");
    let a = e.accounting.expect("accounting");
    assert_eq!(a.uploads_incomplete, 1);
    assert_eq!(a.rollouts_rejected, 0);
    // Every update still took exactly full batches of complete rollouts.
    let steps = metrics_column(&PathBuf::from(&e.run_dirs[0]), "env_steps");
    assert_eq!(steps.len(), 14);
    for (i, s) in steps.iter().enumerate() {
        assert_eq!(*s as usize, (i + 1) * 256);
    }
    assert_eq!(a.agent_steps, 14 * 256 * 2);
    assert!(a.decisions_served >= a.policy_calls);
    learner.stop(Duration::from_secs(5)).await.expect("stop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restarted_learner_resumes_from_its_checkpoint_and_actors_reconnect() {
    let scratch = temp_dir("restart");
    let data = scratch.path().to_path_buf();
    let learner = start(&data, "127.0.0.1:0", Some(TOKEN)).await;
    let addr = learner.addr().to_string();
    let url = learner.url();
    let id = submit(&url, &config_text(16), &[]).await;
    let (control, stats, actor) = spawn_actor(&url, Some(TOKEN), "steady", 0);
    wait_until(&url, &id, Duration::from_secs(60), "five updates", |e| {
        e.updates >= 5
    })
    .await;
    learner.stop(Duration::from_secs(5)).await.expect("stop");

    // What the stop left: a checkpoint of the last update, and the metrics up to it.
    let run_dir = data.join("experiments").join(&id).join("seed7");
    let state: serde_json::Value = serde_json::from_slice(
        &std::fs::read(run_dir.join("checkpoints/state.json")).expect("state.json"),
    )
    .expect("JSON");
    let checkpointed = state["updates"].as_u64().expect("updates");
    assert!(checkpointed >= 5);
    let before = metrics_without_timing(&run_dir);
    assert_eq!(before.len() as u64, checkpointed);
    let record: serde_json::Value = serde_json::from_slice(
        &std::fs::read(data.join("experiments").join(&id).join("experiment.json")).expect("record"),
    )
    .expect("JSON");
    assert_eq!(
        record["state"], "running",
        "a stopped learner's run stays running"
    );

    tokio::time::sleep(Duration::from_millis(300)).await;
    let learner = start(&data, &addr, Some(TOKEN)).await;
    let reopened = get(&url, &id).await;
    assert!(
        reopened.updates >= checkpointed && reopened.env_steps >= checkpointed * 256,
        "a resumed run shows its checkpoint's progress at once: {reopened:?}"
    );
    let e = wait_until(
        &url,
        &id,
        Duration::from_secs(180),
        "done after restart",
        is_done,
    )
    .await;
    control.stop();
    actor.await.expect("join").expect("actor");
    assert!(
        stats.sessions.load(Ordering::SeqCst) >= 2,
        "the actor registered again"
    );
    let after = metrics_without_timing(&run_dir);
    assert_eq!(after.len(), 16);
    assert_eq!(
        &after[..before.len()],
        &before[..],
        "nothing checkpointed is lost"
    );
    for (i, row) in after.iter().enumerate() {
        assert_eq!(row[0], (i + 1).to_string(), "updates are consecutive");
    }
    assert!(e.updates == 16 && e.env_steps == 16 * 256);
    assert!(run_dir.join("summary.json").exists());
    learner.stop(Duration::from_secs(5)).await.expect("stop");

    // Restarted once more, the learner shows the ended experiment as it was when it ended, its
    // counters included (not a run that never started).
    let learner = start(&data, &addr, Some(TOKEN)).await;
    let shown = get(&url, &id).await;
    assert!(
        shown
            .accounting
            .as_ref()
            .is_some_and(|a| a.policy_calls > 0)
    );
    assert_eq!(shown, e, "an ended experiment after a restart");
    learner.stop(Duration::from_secs(5)).await.expect("stop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_tokens_and_malformed_requests_are_refused_and_the_learner_keeps_serving() {
    let scratch = temp_dir("refusals");
    let data = scratch.path().to_path_buf();
    let learner = start(&data, "127.0.0.1:0", Some(TOKEN)).await;
    let url = learner.url();

    // No token, a wrong token: every service refuses, health and reflection included.
    for token in [None, Some("wrong")] {
        let err = experiments(&url, token)
            .list(proto::ListRequest::default())
            .await
            .expect_err("refused");
        assert_eq!(err.code(), Code::Unauthenticated);
        let err = actor_client(&url, token)
            .register(proto::RegisterRequest::default())
            .await
            .expect_err("refused");
        assert_eq!(err.code(), Code::Unauthenticated);
        let mut health = tonic_health::pb::health_client::HealthClient::with_interceptor(
            connect(&url).expect("url"),
            ClientAuth::new(token).expect("token"),
        );
        let err = health
            .check(tonic_health::pb::HealthCheckRequest::default())
            .await
            .expect_err("refused");
        assert_eq!(err.code(), Code::Unauthenticated);
    }
    let mut health = tonic_health::pb::health_client::HealthClient::with_interceptor(
        connect(&url).expect("url"),
        ClientAuth::new(Some(TOKEN)).expect("token"),
    );
    let status = health
        .check(tonic_health::pb::HealthCheckRequest::default())
        .await
        .expect("health with the token")
        .into_inner();
    assert_eq!(
        status.status(),
        tonic_health::pb::health_check_response::ServingStatus::Serving
    );

    // An invalid config names its field; duplicated seeds are refused.
    let mut client = experiments(&url, Some(TOKEN));
    let err = client
        .submit(proto::SubmitRequest {
            config_toml: "[env]\nname = \"matrix_game\"\n[train]\nnum_envs = 0\n".into(),
            seeds: vec![],
        })
        .await
        .expect_err("invalid");
    assert_eq!(err.code(), Code::InvalidArgument);
    assert!(
        err.message().contains("train.num_envs"),
        "{}",
        err.message()
    );
    let err = client
        .submit(proto::SubmitRequest {
            config_toml: "[env]\nname = \"matrix_game\"\n[model]\nhiden = 3\n".into(),
            seeds: vec![],
        })
        .await
        .expect_err("unknown key");
    assert!(err.message().contains("hiden"), "{}", err.message());
    let err = client
        .submit(proto::SubmitRequest {
            config_toml: config_text(4),
            seeds: vec![1, 1],
        })
        .await
        .expect_err("duplicate seeds");
    assert_eq!(err.code(), Code::InvalidArgument);
    let err = client
        .get(proto::ExperimentRef {
            id: "exp-9999".into(),
        })
        .await
        .expect_err("unknown");
    assert_eq!(err.code(), Code::NotFound);

    // An actor that asks for absurdly many instances is refused; with no experiment, actors idle.
    let err = actor_client(&url, Some(TOKEN))
        .register(proto::RegisterRequest {
            name: "greedy".into(),
            num_envs: 1 << 30,
        })
        .await
        .expect_err("too many");
    assert_eq!(err.code(), Code::InvalidArgument);
    assert!(register(&url, 4).await.idle);

    // A running experiment, served by a real actor throughout.
    let id = submit(&url, &config_text(10), &[]).await;
    let (control, _, actor) = spawn_actor(&url, Some(TOKEN), "honest", 4);
    wait_until(&url, &id, Duration::from_secs(60), "running", |e| {
        e.updates >= 1
    })
    .await;
    let assignment = register(&url, 4).await;
    let good = rollout_for(&assignment);
    let session = assignment.session_id;
    let uploader = actor_client(&url, Some(TOKEN));
    let upload = |rollout: etmapg_common::trajectory::Rollout, session: u64| {
        let parts = rollout_parts(&rollout, session, 0, 64);
        let mut client = uploader.clone();
        async move { client.upload_trajectories(tokio_stream::iter(parts)).await }
    };
    let mut nan = good.clone();
    nan.obs[5] = f32::NAN;
    let err = upload(nan, session).await.expect_err("non-finite");
    assert_eq!(err.code(), Code::InvalidArgument);
    assert!(err.message().contains("obs[5]"), "{}", err.message());
    let mut wrong_action = good.clone();
    wrong_action.action[0] = 99;
    let err = upload(wrong_action, session).await.expect_err("action");
    assert!(err.message().contains("action[0]"), "{}", err.message());
    let mut short = etmapg_proto::wire::rollout_parts(&good, session, 0, 64);
    short[0].reward.pop();
    let err = uploader
        .clone()
        .upload_trajectories(tokio_stream::iter(short))
        .await
        .expect_err("short");
    assert!(err.message().contains("reward"), "{}", err.message());
    let err = upload(good.clone(), 12345)
        .await
        .expect_err("unknown session");
    assert_eq!(err.code(), Code::FailedPrecondition);
    let mut huge = etmapg_proto::wire::rollout_parts(&good, session, 0, 64);
    huge[0].total_steps = u32::MAX;
    huge[0].num_envs = 1 << 20;
    let err = uploader
        .clone()
        .upload_trajectories(tokio_stream::iter(huge))
        .await
        .expect_err("absurd");
    assert_eq!(err.code(), Code::ResourceExhausted);

    // Act: an unknown session, an agent out of range, an instance beyond the session's.
    let mut policy = policy_client(&url, Some(TOKEN));
    let bad = [
        (12345, vec![0], vec![0], Code::FailedPrecondition),
        (session, vec![0], vec![7], Code::InvalidArgument),
        (session, vec![9], vec![0], Code::InvalidArgument),
    ];
    let obs_dim = good.obs_dim;
    for (session_id, envs, agents, code) in bad {
        let request = proto::ActRequest {
            session_id,
            envs,
            agents,
            obs: vec![0.0; obs_dim],
        };
        let mut answers = policy
            .act(tokio_stream::iter(vec![request]))
            .await
            .expect("the stream opens")
            .into_inner();
        let err = answers.message().await.expect_err("refused");
        assert_eq!(err.code(), code, "{err:?}");
    }

    // Through all of it the experiment went on, and no bad rollout reached an update.
    let e = wait_until(&url, &id, Duration::from_secs(180), "done", is_done).await;
    control.stop();
    actor.await.expect("join").expect("actor");
    let a = e.accounting.expect("accounting");
    assert_eq!(a.rollouts_rejected, 5, "{a:?}");
    let steps = metrics_column(&PathBuf::from(&e.run_dirs[0]), "env_steps");
    assert_eq!(steps.last().copied(), Some(10.0 * 256.0));
    learner.stop(Duration::from_secs(5)).await.expect("stop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_sweep_trains_on_a_running_learner_and_resumes_without_submitting_twice() {
    let scratch = temp_dir("remote-sweep");
    let data = scratch.path().to_path_buf();
    std::fs::create_dir_all(&data).expect("dir");
    std::fs::write(data.join("base.toml"), config_text(4)).expect("config");
    let file: etmapg::sweep::SweepFile = toml::from_str(
        "name = \"remote\"\nseeds = [3, 4]\n[[variant]]\nname = \"et\"\nconfig = \"base.toml\"\n",
    )
    .expect("a sweep file");
    let sweep = etmapg::sweep::Sweep::new(file, &data, Some(data.join("sweep"))).expect("sweep");
    let learner = start(&data.join("learner"), "127.0.0.1:0", Some(TOKEN)).await;
    let url = learner.url();

    // An earlier sweep submitted seed 4's run and stopped: its directory names the experiment.
    let seed4 = &sweep.runs[1];
    let config = ExperimentConfig::load(&config_text(4), &seed4.overrides).expect("config");
    let earlier = submit(&url, &config.to_toml(), &[4]).await;
    std::fs::create_dir_all(&seed4.dir).expect("dir");
    std::fs::write(
        seed4.dir.join("experiment.json"),
        serde_json::json!({ "learner": url, "id": earlier }).to_string(),
    )
    .expect("experiment.json");

    let (control, _, actor) = spawn_actor(&url, Some(TOKEN), "only", 0);
    let finished = std::sync::Mutex::new(Vec::new());
    let (u, s) = (url.clone(), &sweep);
    tokio::task::block_in_place(|| {
        etmapg::remote_sweep::train(s, &u, Some(TOKEN), &|run, result| {
            let summary = result.as_ref().expect("the run finishes");
            finished.lock().unwrap().push((run.seed, summary.seed));
        })
    })
    .expect("the sweep trains");
    assert_eq!(finished.into_inner().unwrap().len(), 2);

    let listed = experiments(&url, Some(TOKEN))
        .list(proto::ListRequest::default())
        .await
        .expect("list")
        .into_inner()
        .experiments;
    assert_eq!(
        listed.len(),
        2,
        "seed 4's experiment was followed, not submitted again"
    );
    assert!(listed.iter().any(|e| e.id == earlier));
    for run in &sweep.runs {
        // The sweep's run directory holds what the learner's holds, sent over the wire.
        let e = listed
            .iter()
            .find(|e| e.seeds == vec![run.seed])
            .expect("an experiment per run");
        let learner_dir = PathBuf::from(&e.run_dirs[0]);
        assert_eq!(
            metrics_without_timing(&run.dir),
            metrics_without_timing(&learner_dir)
        );
        assert_eq!(metrics_without_timing(&run.dir).len(), 4);
        assert_eq!(summary(&run.dir), summary(&learner_dir));
        assert!(sweep.finished(run));
    }
    // Run again, it has nothing to do.
    tokio::task::block_in_place(|| {
        etmapg::remote_sweep::train(&sweep, &url, Some(TOKEN), &|_, _| {
            panic!("nothing is left to train")
        })
    })
    .expect("the sweep is finished");
    control.stop();
    actor.await.expect("join").expect("the actor ends cleanly");
    learner.stop(Duration::from_secs(5)).await.expect("stop");
}
