//! The wire contract to the letter, on real gRPC over loopback: what `proto/etmapg.proto` says of
//! Register, Submit, Cancel, the experiment's state and length, and uploads that come too late or
//! too large is what the learner does.

use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use etmapg_common::config::ExperimentConfig;
use etmapg_learner::server::ServeOptions;
use etmapg_proto as proto;
use etmapg_proto::wire::rollout_parts;
use etmapg_tests::*;
use tonic::Code;

/// `config_text` with `total_env_steps` that is not a whole number of batches.
fn config_with_total(total_env_steps: u64) -> String {
    ExperimentConfig::load(
        &config_text(1),
        &[format!("train.total_env_steps={total_env_steps}")],
    )
    .expect("a valid config")
    .to_toml()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_running_experiment_takes_actors_at_once_and_says_what_it_will_train() {
    let scratch = temp_dir("contract-running");
    let data = scratch.path().to_path_buf();
    let learner = start(&data, "127.0.0.1:0", Some(TOKEN)).await;
    let url = learner.url();
    // 1000 env steps in batches of 8 instances x 32 steps: 3 whole batches.
    let id = submit(&url, &config_with_total(1000), &[]).await;
    let queued = get(&url, &id).await;
    assert_eq!(queued.total_env_steps, 768, "rounded down to whole batches");
    assert_eq!(queued.seeds, vec![7], "no seeds: the config's seed");

    // The moment the experiment reads `running`, Register assigns an actor to it.
    let started = Instant::now();
    loop {
        let e = get(&url, &id).await;
        if e.state() == proto::ExperimentState::Running {
            break;
        }
        assert_eq!(e.state(), proto::ExperimentState::Queued, "{e:?}");
        assert!(started.elapsed() < Duration::from_secs(30), "never running");
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    // No instance count: the experiment's own.
    let assignment = register(&url, 0).await;
    assert!(!assignment.idle, "running, yet idle: {assignment:?}");
    assert_eq!(assignment.num_envs, 8);
    assert_eq!(assignment.experiment_id, id);

    let (control, _, actor) = spawn_actor(&url, Some(TOKEN), "worker", 0);
    let e = wait_until(&url, &id, Duration::from_secs(120), "done", is_done).await;
    control.stop();
    actor.await.expect("join").expect("actor");
    assert_eq!((e.updates, e.env_steps), (3, 768));
    learner.stop(Duration::from_secs(5)).await.expect("stop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cancel_answers_the_cancelled_experiment_once_and_the_queue_goes_on() {
    let scratch = temp_dir("contract-cancel");
    let data = scratch.path().to_path_buf();
    let learner = start(&data, "127.0.0.1:0", Some(TOKEN)).await;
    let url = learner.url();
    let long = submit(&url, &config_text(100_000), &[]).await;
    let next = submit(&url, &config_text(2), &[]).await;
    let (control, _, actor) = spawn_actor(&url, Some(TOKEN), "worker", 4);
    wait_until(&url, &long, Duration::from_secs(60), "training", |e| {
        e.updates >= 1
    })
    .await;

    let mut client = experiments(&url, Some(TOKEN));
    let answer = client
        .cancel(proto::ExperimentRef { id: long.clone() })
        .await
        .expect("cancel")
        .into_inner();
    assert_eq!(answer.state(), proto::ExperimentState::Cancelled);
    let again = client
        .cancel(proto::ExperimentRef { id: long.clone() })
        .await
        .expect_err("a second cancel");
    assert_eq!(again.code(), Code::FailedPrecondition, "{again:?}");
    assert!(again.message().contains("cancelled"), "{}", again.message());
    // The record says so at once: a learner restarted now would not resume the run.
    let record: serde_json::Value = serde_json::from_slice(
        &std::fs::read(data.join("experiments").join(&long).join("experiment.json"))
            .expect("record"),
    )
    .expect("JSON");
    assert_eq!(record["state"], "cancelled");

    // The next experiment trains, served by the same actor; the cancelled run stopped early.
    wait_until(&url, &next, Duration::from_secs(120), "done", is_done).await;
    control.stop();
    actor.await.expect("join").expect("actor");
    let cancelled = get(&url, &long).await;
    assert_eq!(cancelled.state(), proto::ExperimentState::Cancelled);
    let rows = metrics_column(&PathBuf::from(&cancelled.run_dirs[0]), "update");
    assert!(
        !rows.is_empty() && rows.len() < 1000,
        "{} updates",
        rows.len()
    );
    // It shows the update that was in progress at the cancel, and a restarted learner shows it
    // as it was.
    assert_eq!(cancelled.updates, rows.len() as u64);
    let addr = learner.addr().to_string();
    learner.stop(Duration::from_secs(5)).await.expect("stop");
    let learner = start(&data, &addr, Some(TOKEN)).await;
    assert_eq!(
        get(&url, &long).await,
        cancelled,
        "a cancelled experiment after a restart"
    );
    learner.stop(Duration::from_secs(5)).await.expect("stop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn uploads_too_late_or_too_large_are_refused_with_the_documented_codes() {
    let scratch = temp_dir("contract-uploads");
    let data = scratch.path().to_path_buf();
    let learner = start(&data, "127.0.0.1:0", Some(TOKEN)).await;
    let url = learner.url();
    let uploader = actor_client(&url, Some(TOKEN));
    let upload = |parts: Vec<proto::RolloutPart>| {
        let mut client = uploader.clone();
        async move { client.upload_trajectories(tokio_stream::iter(parts)).await }
    };

    // The run opens, and waits for actors: the by-hand uploads come while it runs.
    let id = submit_open(&url, &config_text(12)).await;
    let assignment = register(&url, 4).await;
    let session = assignment.session_id;
    let rollout = rollout_for(&assignment);

    // A part over the 16 MiB message limit: RESOURCE_EXHAUSTED, and counted.
    let mut parts = rollout_parts(&rollout, session, 0, 64);
    parts[0].obs.resize(5 << 20, 0.0);
    let err = upload(parts).await.expect_err("too large");
    assert_eq!(err.code(), Code::ResourceExhausted, "{err:?}");
    assert!(
        err.message()
            .starts_with("a rollout part over the 16777216-byte limit"),
        "{err:?}"
    );

    // The run trains to its end; its final accounting keeps the refusal.
    let (control, _, actor) = spawn_actor(&url, Some(TOKEN), "worker", 4);
    let e = wait_until(&url, &id, Duration::from_secs(120), "done", is_done).await;
    let a = e.accounting.expect("accounting");
    assert_eq!((a.rollouts_rejected, a.uploads_incomplete), (1, 0), "{a:?}");

    // The run is over: the by-hand session's rollout comes too late.
    let err = upload(rollout_parts(&rollout, session, 0, 64))
        .await
        .expect_err("after the run");
    assert_eq!(err.code(), Code::FailedPrecondition, "{err:?}");
    // With no experiment at all, any session is unknown.
    let err = upload(rollout_parts(&rollout, 424242, 0, 64))
        .await
        .expect_err("no run");
    assert_eq!(err.code(), Code::FailedPrecondition, "{err:?}");

    control.stop();
    actor.await.expect("join").expect("actor");
    learner.stop(Duration::from_secs(5)).await.expect("stop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn refusals_count_the_moment_they_happen_and_act_takes_one_decision_per_agent() {
    let scratch = temp_dir("contract-refusals");
    let data = scratch.path().to_path_buf();
    let learner = start(&data, "127.0.0.1:0", Some(TOKEN)).await;
    let url = learner.url();
    // No actor: the run is open, and nothing updates.
    let id = submit_open(&url, &config_text(4)).await;
    let assignment = register(&url, 4).await;
    let rollout = rollout_for(&assignment);
    let err = actor_client(&url, Some(TOKEN))
        .upload_trajectories(tokio_stream::iter(rollout_parts(&rollout, 424242, 0, 64)))
        .await
        .expect_err("unknown session");
    assert_eq!(err.code(), Code::FailedPrecondition);
    let e = get(&url, &id).await;
    assert_eq!(e.updates, 0);
    assert_eq!(e.accounting.expect("accounting").rollouts_rejected, 1);

    // A session's rollouts count from 0, each once; versions come from the learner.
    let session = assignment.session_id;
    let upload = |seq: u64, version: u64| {
        let mut rollout = rollout.clone();
        rollout.policy_version.iter_mut().for_each(|v| *v = version);
        let mut client = actor_client(&url, Some(TOKEN));
        async move {
            client
                .upload_trajectories(tokio_stream::iter(rollout_parts(
                    &rollout, session, seq, 64,
                )))
                .await
        }
    };
    let ack = upload(0, 0).await.expect("the first rollout").into_inner();
    assert_eq!(ack.accepted_env_steps, 4 * 32);
    for (seq, version, why) in [
        (0, 0, "rollout_seq: rollout 0 of session"),
        (2, 0, "rollout_seq: expected rollout 1"),
        (1, 99, "policy_version: 99 is newer than the learner's 0"),
    ] {
        let err = upload(seq, version).await.expect_err(why);
        assert_eq!(err.code(), Code::InvalidArgument, "{err:?}");
        assert!(err.message().starts_with(why), "{}", err.message());
    }
    upload(1, 0).await.expect("the next rollout, at last");
    let a = get(&url, &id).await.accounting.expect("accounting");
    assert_eq!(a.rollouts_rejected, 4);

    // The same agent of the same instance twice in one step.
    let obs_dim = rollout.obs_dim;
    let request = proto::ActRequest {
        session_id: assignment.session_id,
        envs: vec![2, 1, 2],
        agents: vec![0, 0, 0],
        obs: vec![0.0; 3 * obs_dim],
    };
    let mut policy = policy_client(&url, Some(TOKEN));
    let mut answers = policy
        .act(tokio_stream::iter(vec![request]))
        .await
        .expect("the stream opens")
        .into_inner();
    let err = answers.message().await.expect_err("a duplicate");
    assert_eq!(err.code(), Code::InvalidArgument, "{err:?}");
    assert!(
        err.message()
            .starts_with("agents[2]: agent 0 of instance 2 is listed twice"),
        "{}",
        err.message()
    );
    assert_eq!(
        get(&url, &id)
            .await
            .accounting
            .expect("accounting")
            .decisions_served,
        0
    );
    learner.stop(Duration::from_secs(5)).await.expect("stop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn act_requests_beyond_the_policy_servers_queue_are_refused_with_resource_exhausted() {
    let scratch = temp_dir("contract-act-queue");
    let serve = ServeOptions {
        act_queue: 1,
        ..ServeOptions::default()
    };
    let learner = start_serving(scratch.path(), "127.0.0.1:0", Some(TOKEN), serve).await;
    let url = learner.url();
    let id = submit_open(&url, &config_text(4)).await;
    let assignment = register(&url, 4).await;
    let obs_dim = rollout_for(&assignment).obs_dim;
    let request = proto::ActRequest {
        session_id: assignment.session_id,
        envs: vec![0, 1],
        agents: vec![0, 1],
        obs: vec![1.0; 2 * obs_dim],
    };
    let ask = |request: proto::ActRequest| {
        let url = url.clone();
        async move {
            let mut answers = policy_client(&url, Some(TOKEN))
                .act(tokio_stream::iter(vec![request]))
                .await?
                .into_inner();
            answers.message().await
        }
    };
    // The policy server's thread takes the first request and waits for the policy, held here;
    // the second fills the queue of one; the third finds it full.
    let active = learner
        .hub()
        .active_runs()
        .pop()
        .expect("the run is active");
    let (release, released) = std::sync::mpsc::channel::<()>();
    let (locked, is_locked) = std::sync::mpsc::channel();
    let holder = std::thread::spawn(move || {
        let _held = active.policy.lock().expect("the policy");
        locked.send(()).expect("the test waits");
        let _ = released.recv();
    });
    is_locked.recv().expect("the policy is held");
    let first = tokio::spawn(ask(request.clone()));
    tokio::time::sleep(Duration::from_millis(300)).await;
    let second = tokio::spawn(ask(request.clone()));
    tokio::time::sleep(Duration::from_millis(300)).await;
    let err = ask(request.clone()).await.expect_err("the queue is full");
    assert_eq!(err.code(), Code::ResourceExhausted, "{err:?}");
    assert!(
        err.message().contains("1 requests waiting"),
        "{}",
        err.message()
    );
    // A real actor meets the same full queue: it sends its request again, on a new stream,
    // until the queue has room, and trains the run in the session it has.
    let (control, stats, actor) = spawn_actor(&url, Some(TOKEN), "patient", 8);
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert_eq!(stats.rollouts_uploaded.load(Ordering::Relaxed), 0);
    release.send(()).expect("the holder waits");
    holder.join().expect("the holder");
    for answer in [first, second] {
        let answer = answer.await.expect("the task").expect("an answer");
        assert_eq!(answer.expect("a response").actions.len(), 2);
    }
    let done = wait_until(&url, &id, Duration::from_secs(60), "done", is_done).await;
    control.stop();
    actor.await.expect("the actor's task").expect("the actor");
    assert_eq!(stats.sessions.load(Ordering::Relaxed), 1);
    assert_eq!(stats.reconnects.load(Ordering::Relaxed), 0);
    assert_eq!(stats.rollouts_uploaded.load(Ordering::Relaxed), 4);
    let accounting = done.accounting.expect("accounting");
    // The two requests by hand, and every decision of the actor's rollouts.
    assert_eq!(accounting.decisions_served, 4 + accounting.policy_calls);
    learner.stop(Duration::from_secs(5)).await.expect("stop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn watch_metrics_tells_each_change_of_state_once() {
    let scratch = temp_dir("contract-watch");
    let data = scratch.path().to_path_buf();
    let learner = start(&data, "127.0.0.1:0", Some(TOKEN)).await;
    let url = learner.url();
    // Watched from before its first run opens: queued first.
    let blocker = submit(&url, &config_text(100_000), &[]).await;
    let id = submit(&url, &config_text(3), &[1, 2]).await;
    let mut events = experiments(&url, Some(TOKEN))
        .watch_metrics(proto::ExperimentRef { id: id.clone() })
        .await
        .expect("watch")
        .into_inner();
    experiments(&url, Some(TOKEN))
        .cancel(proto::ExperimentRef { id: blocker })
        .await
        .expect("cancel");
    let (control, _, actor) = spawn_actor(&url, Some(TOKEN), "worker", 0);
    let mut states = Vec::new();
    let mut rows = Vec::new();
    while let Some(event) = tokio::time::timeout(Duration::from_secs(120), events.message())
        .await
        .expect("an event within the deadline")
        .expect("the stream")
    {
        match event.event.expect("an event") {
            proto::watch_event::Event::Experiment(e) => states.push((e.state(), e.run)),
            proto::watch_event::Event::Metrics(m) => rows.push((m.run, m.update)),
        }
    }
    control.stop();
    actor.await.expect("join").expect("actor");
    use proto::ExperimentState::{Done, Queued, Running};
    assert_eq!(
        states,
        vec![(Queued, 0), (Running, 0), (Running, 1), (Done, 1)]
    );
    assert_eq!(rows, vec![(0, 1), (0, 2), (0, 3), (1, 1), (1, 2), (1, 3)]);
    learner.stop(Duration::from_secs(5)).await.expect("stop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn open_health_answers_probes_without_the_token_and_nothing_else_does() {
    let scratch = temp_dir("contract-health");
    let data = scratch.path().to_path_buf();
    let serve = ServeOptions {
        open_health: true,
        ..Default::default()
    };
    let learner = start_serving(&data, "127.0.0.1:0", Some(TOKEN), serve).await;
    let url = learner.url();
    let mut health = tonic_health::pb::health_client::HealthClient::new(
        etmapg_proto::transport::connect(&url).expect("url"),
    );
    let status = health
        .check(tonic_health::pb::HealthCheckRequest::default())
        .await
        .expect("a probe without the token")
        .into_inner();
    assert_eq!(
        status.status(),
        tonic_health::pb::health_check_response::ServingStatus::Serving
    );
    let err = experiments(&url, None)
        .list(proto::ListRequest::default())
        .await
        .expect_err("the rest needs the token");
    assert_eq!(err.code(), Code::Unauthenticated);
    learner.stop(Duration::from_secs(5)).await.expect("stop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn list_pages_through_every_experiment_in_order() {
    let scratch = temp_dir("contract-list");
    let data = scratch.path().to_path_buf();
    let learner = start(&data, "127.0.0.1:0", Some(TOKEN)).await;
    let url = learner.url();
    let mut ids = Vec::new();
    for _ in 0..5 {
        ids.push(submit(&url, &config_text(100_000), &[]).await);
    }
    let mut client = experiments(&url, Some(TOKEN));
    let mut seen = Vec::new();
    let mut pages = 0;
    let mut page_token = String::new();
    loop {
        let page = client
            .list(proto::ListRequest {
                page_size: 2,
                page_token,
            })
            .await
            .expect("a page")
            .into_inner();
        pages += 1;
        assert!(page.experiments.len() <= 2);
        seen.extend(page.experiments.into_iter().map(|e| e.id));
        if page.next_page_token.is_empty() {
            break;
        }
        page_token = page.next_page_token;
    }
    assert_eq!((seen, pages), (ids.clone(), 3));
    // The default page holds them all; a made-up token and an oversized page are refused.
    let all = client
        .list(proto::ListRequest::default())
        .await
        .expect("list")
        .into_inner();
    assert_eq!(all.experiments.len(), 5);
    assert!(all.next_page_token.is_empty());
    for request in [
        proto::ListRequest {
            page_size: 0,
            page_token: "exp-9999".into(),
        },
        proto::ListRequest {
            page_size: 1001,
            page_token: String::new(),
        },
    ] {
        let err = client.list(request).await.expect_err("refused");
        assert_eq!(err.code(), Code::InvalidArgument, "{err:?}");
    }
    learner.stop(Duration::from_secs(5)).await.expect("stop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn idle_and_excess_connections_are_closed_and_health_still_answers() {
    let scratch = temp_dir("contract-connections");
    let data = scratch.path().to_path_buf();
    let serve = ServeOptions {
        max_connections: 40,
        handshake_timeout: Duration::from_millis(2000),
        ..Default::default()
    };
    let learner = start_serving(&data, "127.0.0.1:0", Some(TOKEN), serve).await;
    let url = learner.url();
    let health = || async {
        let mut client = tonic_health::pb::health_client::HealthClient::with_interceptor(
            etmapg_proto::transport::connect(&url).expect("url"),
            etmapg_proto::transport::ClientAuth::new(Some(TOKEN)).expect("token"),
        );
        tokio::time::timeout(
            Duration::from_secs(1),
            client.check(tonic_health::pb::HealthCheckRequest::default()),
        )
        .await
        .expect("health within 1 s")
        .expect("serving")
    };
    // 30 connections that never say anything: the learner still answers.
    let mut idle = Vec::new();
    for _ in 0..30 {
        idle.push(
            tokio::net::TcpStream::connect(learner.addr())
                .await
                .expect("connect"),
        );
    }
    health().await;
    // 20 more: the 11 over the limit of 40 (the health probe's included) are closed at once.
    let mut excess = Vec::new();
    for _ in 0..20 {
        excess.push(
            tokio::net::TcpStream::connect(learner.addr())
                .await
                .expect("connect"),
        );
    }
    // Each is read for 200 ms, all at once: well before the handshake timeout.
    let refused = count_closed(excess).await;
    assert!(
        (10..=11).contains(&refused),
        "{refused} of 20 closed, not the 10 over the limit"
    );
    // After the handshake timeout, every silent connection is gone, and there is room again.
    tokio::time::sleep(Duration::from_millis(2200)).await;
    for stream in &mut idle {
        assert!(closed(stream).await, "an idle connection is still open");
    }
    health().await;
    learner.stop(Duration::from_secs(5)).await.expect("stop");
}

/// Whether the peer closed `stream`: reading it (past what the learner sent, its HTTP/2
/// settings) comes to the end, or an error, within 200 ms.
async fn closed(stream: &mut tokio::net::TcpStream) -> bool {
    use tokio::io::AsyncReadExt;
    let mut buf = [0u8; 256];
    let deadline = tokio::time::Instant::now() + Duration::from_millis(200);
    loop {
        match tokio::time::timeout_at(deadline, stream.read(&mut buf)).await {
            Ok(Ok(0)) | Ok(Err(_)) => return true,
            Ok(Ok(_)) => continue,
            Err(_) => return false,
        }
    }
}

/// How many of `streams` the peer closed (each read as in `closed`, all at once).
async fn count_closed(streams: Vec<tokio::net::TcpStream>) -> usize {
    let mut tasks = tokio::task::JoinSet::new();
    for mut stream in streams {
        tasks.spawn(async move { closed(&mut stream).await });
    }
    let mut count = 0;
    while let Some(was_closed) = tasks.join_next().await {
        count += usize::from(was_closed.expect("join"));
    }
    count
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn refusals_name_the_field_as_a_bad_request_violation() {
    use tonic_types::StatusExt;
    let scratch = temp_dir("contract-details");
    let data = scratch.path().to_path_buf();
    let learner = start(&data, "127.0.0.1:0", Some(TOKEN)).await;
    let url = learner.url();
    let mut client = experiments(&url, Some(TOKEN));
    let submit = |config_toml: &str| proto::SubmitRequest {
        config_toml: config_toml.into(),
        seeds: vec![],
    };
    let err = client
        .submit(submit(
            "[env]\nname = \"matrix_game\"\n[train]\nlr = -1.0\n",
        ))
        .await
        .expect_err("invalid");
    assert_eq!(err.code(), Code::InvalidArgument);
    let violations = err
        .get_details_bad_request()
        .expect("a BadRequest")
        .field_violations;
    assert_eq!(violations.len(), 1);
    assert_eq!(violations[0].field, "train.lr");
    assert!(
        err.message().starts_with("train.lr: ") && err.message().ends_with("(line 4)"),
        "{}",
        err.message()
    );
    assert_eq!(
        format!("train.lr: {}", violations[0].description),
        err.message()
    );
    // A document that is not TOML has no field to name: the message says where instead.
    let err = client
        .submit(submit("[env\n"))
        .await
        .expect_err("malformed");
    assert_eq!(err.code(), Code::InvalidArgument);
    assert!(err.get_details_bad_request().is_none());
    assert!(err.message().contains("line 1"), "{}", err.message());
    // An upload's field, down to the index.
    let id = submit_open(&url, &config_text(4)).await;
    let assignment = register(&url, 4).await;
    let mut rollout = rollout_for(&assignment);
    rollout.reward[3] = f32::INFINITY;
    let err = actor_client(&url, Some(TOKEN))
        .upload_trajectories(tokio_stream::iter(rollout_parts(
            &rollout,
            assignment.session_id,
            0,
            64,
        )))
        .await
        .expect_err("non-finite");
    let violations = err
        .get_details_bad_request()
        .expect("a BadRequest")
        .field_violations;
    assert_eq!(violations[0].field, "reward[3]", "{}", err.message());
    experiments(&url, Some(TOKEN))
        .cancel(proto::ExperimentRef { id })
        .await
        .expect("cancel");
    learner.stop(Duration::from_secs(5)).await.expect("stop");
}

/// Every event a watch of `id` sends until the stream ends.
async fn watch_all(url: &str, id: &str) -> Vec<proto::watch_event::Event> {
    let mut stream = experiments(url, Some(TOKEN))
        .watch_metrics(proto::ExperimentRef { id: id.into() })
        .await
        .expect("watch")
        .into_inner();
    let mut events = Vec::new();
    while let Some(event) = stream.message().await.expect("the stream holds") {
        events.extend(event.event);
    }
    events
}

fn updates_of(events: &[proto::watch_event::Event]) -> Vec<u64> {
    events
        .iter()
        .filter_map(|e| match e {
            proto::watch_event::Event::Metrics(row) => Some(row.update),
            _ => None,
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_late_watcher_sees_the_whole_run_once_and_a_finished_one_its_rows_and_summary() {
    let scratch = temp_dir("contract-replay");
    let data = scratch.path().to_path_buf();
    let learner = start(&data, "127.0.0.1:0", Some(TOKEN)).await;
    let url = learner.url();
    let id = submit(&url, &config_text(8), &[]).await;
    let (control, _, actor) = spawn_actor(&url, Some(TOKEN), "only", 0);
    // Joins after the run's third update.
    wait_until(&url, &id, Duration::from_secs(60), "3 updates", |e| {
        e.updates >= 3
    })
    .await;
    let late = watch_all(&url, &id).await;
    control.stop();
    actor.await.expect("join").expect("the actor ends cleanly");
    assert_eq!(
        updates_of(&late),
        (1..=8).collect::<Vec<_>>(),
        "every update once, in order, from the first"
    );

    let after = watch_all(&url, &id).await;
    let proto::watch_event::Event::Experiment(e) = &after[0] else {
        panic!("the experiment first, got {:?}", after[0]);
    };
    assert!(is_done(e));
    assert_eq!(updates_of(&after), (1..=8).collect::<Vec<_>>());
    // The rows are the run's metrics.csv, and the summary its summary.json.
    let run_dir = PathBuf::from(&e.run_dirs[0]);
    let returns: Vec<f64> = after
        .iter()
        .filter_map(|e| match e {
            proto::watch_event::Event::Metrics(row) => Some(row.episode_return),
            _ => None,
        })
        .collect();
    assert_eq!(returns, metrics_column(&run_dir, "episode_return"));
    assert_eq!(e.summaries.len(), 1, "one summary per seed");
    let sent: serde_json::Value = serde_json::from_str(&e.summaries[0]).expect("JSON");
    assert_eq!(sent, summary(&run_dir));
    learner.stop(Duration::from_secs(5)).await.expect("stop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn streams_that_are_never_read_hold_up_neither_health_nor_training() {
    let scratch = temp_dir("contract-unread");
    let data = scratch.path().to_path_buf();
    let learner = start(&data, "127.0.0.1:0", Some(TOKEN)).await;
    let url = learner.url();
    let id = submit_open(&url, &config_text(12)).await;
    // Weights streams of sessions that never read them, each on its own connection (so that no
    // connection's flow-control window is shared with the real actor's), and metrics streams
    // of the experiment that are never read either.
    let mut unread_weights = Vec::new();
    for _ in 0..8 {
        let assignment = register(&url, 1).await;
        let stream = actor_client(&url, Some(TOKEN))
            .watch_weights(proto::WatchWeightsRequest {
                session_id: assignment.session_id,
            })
            .await
            .expect("watch weights")
            .into_inner();
        unread_weights.push(stream);
    }
    let mut unread_metrics = Vec::new();
    for _ in 0..20 {
        let stream = experiments(&url, Some(TOKEN))
            .watch_metrics(proto::ExperimentRef { id: id.clone() })
            .await
            .expect("watch metrics")
            .into_inner();
        unread_metrics.push(stream);
    }
    let (control, _, actor) = spawn_actor(&url, Some(TOKEN), "only", 0);
    let mut health = tonic_health::pb::health_client::HealthClient::with_interceptor(
        etmapg_proto::transport::connect(&url).expect("url"),
        etmapg_proto::transport::ClientAuth::new(Some(TOKEN)).expect("token"),
    );
    let started = Instant::now();
    loop {
        tokio::time::timeout(
            Duration::from_secs(1),
            health.check(tonic_health::pb::HealthCheckRequest::default()),
        )
        .await
        .expect("health within 1 s")
        .expect("serving");
        if is_done(&get(&url, &id).await) {
            break;
        }
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "the experiment did not finish beside the unread streams"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert_eq!(get(&url, &id).await.updates, 12);
    control.stop();
    actor.await.expect("join").expect("the actor ends cleanly");
    drop((unread_weights, unread_metrics));
    learner.stop(Duration::from_secs(5)).await.expect("stop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_session_that_falls_silent_is_closed_counted_and_refused() {
    let scratch = temp_dir("contract-expired");
    let data = scratch.path().to_path_buf();
    let learner = start(&data, "127.0.0.1:0", Some(TOKEN)).await;
    let url = learner.url();
    let id = submit_open(&url, &config_text(2)).await;
    let assignment = register(&url, 1).await;
    // The tests' session timeout is 2 s.
    let e = wait_until(&url, &id, Duration::from_secs(10), "expired", |e| {
        e.accounting.is_some_and(|a| a.sessions_expired > 0)
    })
    .await;
    assert_eq!(e.accounting.expect("accounting").sessions_expired, 1);
    let refused = actor_client(&url, Some(TOKEN))
        .watch_weights(proto::WatchWeightsRequest {
            session_id: assignment.session_id,
        })
        .await
        .expect_err("the session is closed");
    assert_eq!(refused.code(), Code::FailedPrecondition);
    learner.stop(Duration::from_secs(5)).await.expect("stop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_says_not_serving_once_the_scheduler_is_gone() {
    let scratch = temp_dir("contract-scheduler-gone");
    let data = scratch.path().to_path_buf();
    let options = etmapg_learner::hub::HubOptions {
        data: Some(data.clone()),
        ..Default::default()
    };
    let listener = etmapg_learner::server::bind("127.0.0.1:0".parse().expect("addr"))
        .await
        .expect("a port");
    let learner = etmapg_learner::server::LearnerServer::serve_scheduled(
        listener,
        options,
        Some(TOKEN),
        ServeOptions::default(),
        |_| panic!("the scheduler fails"),
    )
    .await
    .expect("the learner starts");
    let mut health = tonic_health::pb::health_client::HealthClient::with_interceptor(
        etmapg_proto::transport::connect(&learner.url()).expect("url"),
        etmapg_proto::transport::ClientAuth::new(Some(TOKEN)).expect("token"),
    );
    let started = Instant::now();
    loop {
        let status = health
            .check(tonic_health::pb::HealthCheckRequest::default())
            .await
            .expect("health answers")
            .into_inner()
            .status();
        if status == tonic_health::pb::health_check_response::ServingStatus::NotServing {
            break;
        }
        assert!(
            started.elapsed() < Duration::from_secs(5),
            "still {status:?} with no scheduler"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let stopped = learner.stop(Duration::from_secs(5)).await;
    assert!(stopped.is_err(), "stop reports the scheduler's panic");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_learner_run_on_a_bound_socket_serves_until_its_shutdown_resolves() {
    let scratch = temp_dir("contract-run");
    let listener = etmapg_learner::server::bind("127.0.0.1:0".parse().expect("addr"))
        .await
        .expect("a port");
    let addr = listener.local_addr().expect("the bound address");
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let options = etmapg_learner::hub::HubOptions {
        data: Some(scratch.path().to_path_buf()),
        ..Default::default()
    };
    let learner = tokio::spawn(async move {
        etmapg_learner::server::run(
            listener,
            options,
            Some(TOKEN),
            ServeOptions::default(),
            async {
                let _ = stopped.await;
            },
            Duration::from_secs(5),
        )
        .await
    });
    let url = format!("http://{addr}");
    let id = experiments(&url, Some(TOKEN))
        .submit(proto::SubmitRequest {
            config_toml: config_text(1),
            seeds: vec![],
        })
        .await
        .expect("the learner serves")
        .into_inner()
        .id;
    assert!(id.starts_with("exp-"), "{id}");
    stop.send(()).expect("the learner waits");
    learner
        .await
        .expect("the learner's task")
        .expect("it stops cleanly");
    // Stopped: the port is free again and the experiment was stored.
    std::net::TcpListener::bind(addr).expect("the port is free once run returns");
    assert!(
        scratch
            .path()
            .join("experiments")
            .join(&id)
            .join("experiment.json")
            .exists()
    );
}
