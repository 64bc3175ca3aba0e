//! The distributed scenario once more with the real `learner`, `actor` and `etmapg` binaries as
//! separate processes on loopback: submit, kill an actor with SIGKILL, stop the learner with
//! SIGTERM and start it again, and the experiment completes from its checkpoint; and the
//! embedded `etmapg train` stopped by Ctrl-C or killed, then resumed.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

const TOKEN: &str = "process-token-for-tests";

/// A binary of this package, built by cargo for its integration tests.
fn bin(name: &str) -> PathBuf {
    PathBuf::from(match name {
        "learner" => env!("CARGO_BIN_EXE_learner"),
        "actor" => env!("CARGO_BIN_EXE_actor"),
        "etmapg" => env!("CARGO_BIN_EXE_etmapg"),
        other => panic!("no binary {other}"),
    })
}

/// A learner process serving on `listen` (port 0: one the system picks).
fn learner(listen: &str, data: &Path, log: &Path) -> Child {
    Command::new(bin("learner"))
        .args(["--listen", listen, "--data"])
        .arg(data)
        .args(["--session-timeout", "3"])
        .env("ETMAPG_TOKEN", TOKEN)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(log).expect("log"))
        .spawn()
        .expect("the learner starts")
}

/// The address a learner started by [`learner`] serves on, from its `listening on ADDR` line.
fn bound_address(log: &Path) -> String {
    let started = Instant::now();
    loop {
        let text = std::fs::read_to_string(log).unwrap_or_default();
        if let Some(addr) = text
            .lines()
            .find_map(|line| line.strip_prefix("learner: listening on "))
        {
            return addr.trim().to_string();
        }
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "the learner never said where it listens: {text}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn actor(url: &str, name: &str, log: &Path) -> Child {
    Command::new(bin("actor"))
        .args(["--learner", url, "--envs", "4", "--name", name])
        .env("ETMAPG_TOKEN", TOKEN)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(log).expect("log"))
        .spawn()
        .expect("an actor starts")
}

fn etmapg(args: &[&str]) -> Output {
    Command::new(bin("etmapg"))
        .args(args)
        .env("ETMAPG_TOKEN", TOKEN)
        .output()
        .expect("etmapg runs")
}

/// `etmapg submit` of `config` (a path under configs/) with `extra` flags; the experiment id.
fn submit(url: &str, config: &str, extra: &[&str]) -> String {
    let config = format!("{}/../configs/{config}", env!("CARGO_MANIFEST_DIR"));
    let mut args = vec!["submit", config.as_str(), "--learner", url];
    args.extend_from_slice(extra);
    let out = etmapg(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let id = String::from_utf8(out.stdout)
        .expect("UTF-8")
        .lines()
        .last()
        .expect("the id is the last line")
        .to_string();
    assert!(id.starts_with("exp-"), "{id}");
    id
}

fn terminate(child: &mut Child) -> std::process::ExitStatus {
    let status = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .expect("kill runs");
    assert!(status.success());
    let started = Instant::now();
    loop {
        if let Some(status) = child.try_wait().expect("wait") {
            return status;
        }
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "no exit after SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn status(url: &str, id: &str) -> Option<serde_json::Value> {
    let out = etmapg(&["status", id, "--json", "--learner", url]);
    out.status
        .success()
        .then(|| serde_json::from_slice(&out.stdout).expect("status --json prints JSON"))
}

fn wait_for(
    url: &str,
    id: &str,
    what: &str,
    done: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    let started = Instant::now();
    loop {
        if let Some(s) = status(url, id)
            && done(&s)
        {
            return s;
        }
        assert!(
            started.elapsed() < Duration::from_secs(240),
            "{what}: timed out"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn wait_healthy(url: &str) {
    let started = Instant::now();
    while !Command::new(bin("learner"))
        .args(["--health", url])
        .env("ETMAPG_TOKEN", TOKEN)
        .stdout(Stdio::null())
        .status()
        .expect("health runs")
        .success()
    {
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "the learner never became healthy"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn learner_actors_and_client_as_processes_survive_a_killed_actor_and_a_learner_restart() {
    let base_tmp = tempfile::tempdir().expect("a temporary directory");
    let base = base_tmp.path().to_path_buf();
    std::fs::create_dir_all(&base).expect("temp dir");
    let data = base.join("data");

    // Beyond loopback without a token, the learner refuses to start.
    let refused = Command::new(bin("learner"))
        .args(["--listen", "0.0.0.0:0", "--data"])
        .arg(&data)
        .env_remove("ETMAPG_TOKEN")
        .output()
        .expect("runs");
    assert_eq!(refused.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&refused.stderr).contains("without a token"));
    // A blank token, or the example's placeholder, protects nothing: refused too.
    for (token, why) in [
        (" ", "empty or blank"),
        ("replace-with-a-long-random-secret", "placeholder"),
    ] {
        let refused = Command::new(bin("learner"))
            .args(["--listen", "0.0.0.0:0", "--data"])
            .arg(&data)
            .env("ETMAPG_TOKEN", token)
            .output()
            .expect("runs");
        assert_eq!(refused.status.code(), Some(2));
        let stderr = String::from_utf8_lossy(&refused.stderr);
        assert!(stderr.contains(why), "{token:?}: {stderr}");
    }

    let log = base.join("learner1.log");
    let mut server = learner("127.0.0.1:0", &data, &log);
    let addr = bound_address(&log);
    let url = format!("http://{addr}");
    wait_healthy(&url);
    let wrong = Command::new(bin("learner"))
        .args(["--health", &url, "--token", "wrong"])
        .stdout(Stdio::null())
        .status()
        .expect("runs");
    assert_eq!(wrong.code(), Some(1), "a wrong token is not healthy");

    let mut doomed = actor(&url, "doomed", &base.join("actor1.log"));
    let mut steady = actor(&url, "steady", &base.join("actor2.log"));
    let id = submit(
        &url,
        "matrix_game/et_ippo.toml",
        &[
            "--set",
            "train.num_envs=8",
            "--set",
            "train.rollout_len=32",
            "--set",
            "train.total_env_steps=153600",
            "--set",
            "train.checkpoint_every=5",
            "--set",
            "train.eval_episodes=10",
        ],
    );

    let seen = wait_for(&url, &id, "two sessions", |s| s["sessions"] == 2);
    assert_eq!(seen["state"], "running");
    let before = wait_for(&url, &id, "ten updates", |s| {
        s["updates"].as_u64() >= Some(10)
    });

    doomed.kill().expect("SIGKILL");
    doomed.wait().expect("reaped");
    let after_kill = before["updates"].as_u64().expect("updates") + 10;
    wait_for(&url, &id, "progress after the kill", |s| {
        s["updates"].as_u64() >= Some(after_kill)
    });

    // SIGTERM: the learner checkpoints and exits 0; the run stays `running` on disk.
    assert!(
        terminate(&mut server).success(),
        "the learner exits 0 on SIGTERM"
    );
    let run_dir = data.join("experiments").join(&id).join("seed0");
    let state: serde_json::Value = serde_json::from_slice(
        &std::fs::read(run_dir.join("checkpoints/state.json")).expect("state"),
    )
    .expect("JSON");
    let checkpointed = state["updates"].as_u64().expect("updates");
    assert!(
        checkpointed >= after_kill && checkpointed < 600,
        "{checkpointed}"
    );
    let kept = std::fs::read_to_string(run_dir.join("metrics.csv")).expect("metrics");

    std::thread::sleep(Duration::from_secs(1));
    // Restarted where the actors look for it, as an orchestrator restarts a learner.
    let mut server = learner(&addr, &data, &base.join("learner2.log"));
    wait_healthy(&url);
    let resumed = wait_for(&url, &id, "resumed", |s| s["state"] == "running");
    assert!(resumed["updates"].as_u64() >= Some(checkpointed));

    let watch = etmapg(&["watch", &id, "--learner", &url]);
    assert!(
        watch.status.success(),
        "watch ends with the experiment done: {}",
        String::from_utf8_lossy(&watch.stderr)
    );
    let done = status(&url, &id).expect("status");
    assert_eq!(done["state"], "done");
    assert_eq!(done["updates"], 600);
    assert_eq!(done["env_steps"], 153600);
    let metrics = std::fs::read_to_string(run_dir.join("metrics.csv")).expect("metrics");
    assert!(
        metrics.starts_with(&kept),
        "the rows up to the checkpoint are kept as they were"
    );
    let updates: Vec<u64> = metrics
        .lines()
        .skip(1)
        .map(|l| {
            l.split(',')
                .next()
                .expect("update")
                .parse()
                .expect("a number")
        })
        .collect();
    assert_eq!(updates, (1..=600).collect::<Vec<_>>());
    assert!(run_dir.join("summary.json").exists());
    let list = etmapg(&["list", "--learner", &url]);
    assert!(String::from_utf8_lossy(&list.stdout).contains(&id));

    assert!(
        terminate(&mut steady).success(),
        "an actor exits 0 on SIGTERM"
    );
    assert!(terminate(&mut server).success());
}

/// `GET /metrics` from `addr`, the body of the answer.
fn scrape(addr: &str) -> String {
    use std::io::{Read, Write};
    let mut socket = std::net::TcpStream::connect(addr).expect("the metrics endpoint accepts");
    socket
        .write_all(b"GET /metrics HTTP/1.1\r\nHost: learner\r\n\r\n")
        .expect("request");
    let mut answer = String::new();
    socket.read_to_string(&mut answer).expect("answer");
    let (head, body) = answer.split_once("\r\n\r\n").expect("an HTTP answer");
    assert!(head.starts_with("HTTP/1.1 200"), "{head}");
    body.to_string()
}

#[test]
fn a_learner_with_metrics_listen_serves_what_status_shows_in_prometheus_text() {
    let base = tempfile::tempdir().expect("a temporary directory");
    let log = base.path().join("learner.log");
    let mut server = Command::new(bin("learner"))
        .args(["--listen", "127.0.0.1:0", "--metrics-listen", "127.0.0.1:0"])
        .args(["--log-format", "json", "--data"])
        .arg(base.path().join("data"))
        .env("ETMAPG_TOKEN", TOKEN)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).expect("log"))
        .spawn()
        .expect("the learner starts");
    let url = format!("http://{}", bound_address(&log));
    let text = std::fs::read_to_string(&log).expect("log");
    let metrics = text
        .lines()
        .find_map(|line| line.strip_prefix("learner: metrics on "))
        .expect("the learner says where its metrics are")
        .trim()
        .to_string();
    // Every log line that is not one of the two plain announcements is a JSON object.
    for line in text.lines().filter(|l| !l.starts_with("learner: ")) {
        let event: serde_json::Value = serde_json::from_str(line).expect("a JSON log line");
        assert!(
            event["level"].is_string() && event["fields"].is_object(),
            "{line}"
        );
    }
    let mut worker = actor(&url, "steady", &base.path().join("actor.log"));
    let id = submit(
        &url,
        "matrix_game/et_ippo.toml",
        &[
            "--seeds",
            "5",
            "--set",
            "train.num_envs=4",
            "--set",
            "train.rollout_len=16",
            "--set",
            "train.total_env_steps=640",
            "--set",
            "train.eval_episodes=4",
        ],
    );
    let done = wait_for(&url, &id, "the experiment ends", |s| s["state"] == "done");
    let body = scrape(&metrics);
    let value = |series: &str| -> f64 {
        body.lines()
            .find_map(|line| line.strip_prefix(series)?.strip_prefix(' '))
            .unwrap_or_else(|| panic!("no {series} in\n{body}"))
            .parse()
            .expect("a number")
    };
    let labels = format!("{{experiment=\"{id}\",seed=\"5\"}}");
    // 640 env steps in batches of 4 x 16: 10 updates.
    assert_eq!(value(&format!("etmapg_env_steps{labels}")), 640.0);
    assert_eq!(value(&format!("etmapg_updates{labels}")), 10.0);
    let accounting = &done["accounting"];
    for (series, field) in [
        ("etmapg_policy_calls", "policy_calls"),
        ("etmapg_act_requests", "act_requests"),
        ("etmapg_rollouts_accepted", "rollouts_accepted"),
        ("etmapg_agent_steps", "agent_steps"),
    ] {
        let shown = accounting[field].as_f64().expect("a count");
        assert_eq!(value(&format!("{series}{labels}")), shown, "{series}");
    }
    let state = |s: &str| {
        value(&format!(
            "etmapg_experiment_state{{experiment=\"{id}\",state=\"{s}\"}}"
        ))
    };
    assert_eq!((state("done"), state("running")), (1.0, 0.0));
    // Every Act request the run used was answered, and timed.
    assert!(
        value("etmapg_act_latency_seconds_count")
            >= accounting["act_requests"].as_f64().expect("a count")
    );
    assert!(
        body.contains("etmapg_act_latency_seconds_bucket{le=\"+Inf\"}"),
        "{body}"
    );
    terminate(&mut worker);
    terminate(&mut server);
}

/// The metrics rows of `run`, without the columns that time the run.
fn untimed_rows(run: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(run.join("metrics.csv")).expect("metrics.csv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("a header").split(',').collect();
    let keep: Vec<bool> = header
        .iter()
        .map(|c| !matches!(*c, "wall_s" | "env_steps_per_s"))
        .collect();
    lines
        .map(|line| {
            line.split(',')
                .zip(&keep)
                .filter(|(_, keep)| **keep)
                .map(|(cell, _)| cell.to_string())
                .collect()
        })
        .collect()
}

/// `summary.json` of `run` without its timings.
fn untimed_summary(run: &Path) -> serde_json::Value {
    let text = std::fs::read(run.join("summary.json")).expect("summary.json");
    let mut summary: serde_json::Value = serde_json::from_slice(&text).expect("JSON");
    let fields = summary.as_object_mut().expect("an object");
    fields.remove("wall_s").expect("wall_s");
    fields.remove("env_steps_per_s").expect("env_steps_per_s");
    summary
}

#[test]
fn train_stopped_by_ctrl_c_or_killed_resumes_to_the_metrics_of_a_run_never_stopped() {
    use std::os::unix::process::ExitStatusExt;
    let base_tmp = tempfile::tempdir().expect("a temporary directory");
    let base = base_tmp.path();
    // AET on simple_spread (boards, sampled triggers and actions, episodes in progress) stopped
    // by Ctrl-C; ET-IPPO on the matrix game killed outright, resumed from its last periodic
    // checkpoint.
    for (config, steps, signal) in [
        ("simple_spread/aet_ippo.toml", 16_384, "INT"),
        ("matrix_game/et_ippo.toml", 30_000, "KILL"),
    ] {
        let config = format!("{}/../configs/{config}", env!("CARGO_MANIFEST_DIR"));
        let sets = [
            format!("train.total_env_steps={steps}"),
            "train.checkpoint_every=2".into(),
            "train.eval_episodes=5".into(),
        ];
        let train = |out: &Path| {
            let mut command = Command::new(bin("etmapg"));
            command.arg("train").arg(&config).arg("--out").arg(out);
            for set in &sets {
                command.args(["--set", set]);
            }
            command
        };
        let whole = base.join(format!("whole-{signal}"));
        let out = train(&whole).output().expect("etmapg train");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );

        let stopped = base.join(format!("stopped-{signal}"));
        let child = train(&stopped)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("etmapg train starts");
        let started = Instant::now();
        // The header and four rows: two checkpoints written.
        while std::fs::read_to_string(stopped.join("metrics.csv")).map_or(0, |t| t.lines().count())
            < 5
        {
            assert!(started.elapsed() < Duration::from_secs(120), "no rows");
            std::thread::sleep(Duration::from_millis(5));
        }
        let kill = Command::new("kill")
            .args([format!("-{signal}"), child.id().to_string()])
            .status()
            .expect("kill runs");
        assert!(kill.success());
        let end = child.wait_with_output().expect("etmapg train ends");
        let stderr = String::from_utf8_lossy(&end.stderr);
        assert!(!stopped.join("summary.json").exists(), "{stderr}");
        let sidecar: serde_json::Value = serde_json::from_slice(
            &std::fs::read(stopped.join("checkpoints/state.json")).expect("a checkpoint"),
        )
        .expect("JSON");
        let updates = sidecar["updates"].as_u64().expect("updates");
        assert_eq!(
            sidecar["actor_file"].as_str(),
            Some(format!("actor-{updates}.json").as_str())
        );
        if signal == "INT" {
            // Ctrl-C: the update in progress finishes and is checkpointed; exit status 130.
            assert_eq!(end.status.code(), Some(130), "{stderr}");
            assert!(
                stderr.contains(&format!(
                    "continue with: etmapg train --resume {}",
                    stopped.display()
                )),
                "{stderr}"
            );
            assert_eq!(untimed_rows(&stopped).len() as u64, updates);
        } else {
            assert_eq!(end.status.signal(), Some(9));
            assert_eq!(updates % 2, 0, "a periodic checkpoint");
        }

        let resumed = Command::new(bin("etmapg"))
            .arg("train")
            .arg("--resume")
            .arg(&stopped)
            .output()
            .expect("etmapg train --resume");
        assert!(
            resumed.status.success(),
            "{}",
            String::from_utf8_lossy(&resumed.stderr)
        );
        let rows = untimed_rows(&whole);
        assert!(rows.len() as u64 > updates, "{} rows", rows.len());
        assert_eq!(untimed_rows(&stopped), rows, "{config}");
        assert_eq!(
            untimed_summary(&stopped),
            untimed_summary(&whole),
            "{config}"
        );
    }

    // Nothing to resume in a finished run, or in a directory without a run.
    for (dir, why) in [
        (base.join("whole-INT"), "is finished"),
        (base.join("nothing"), "holds no run to resume"),
    ] {
        let out = Command::new(bin("etmapg"))
            .arg("train")
            .arg("--resume")
            .arg(&dir)
            .output()
            .expect("etmapg train --resume");
        assert!(!out.status.success());
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(why), "{stderr}");
    }
}

/// The process ids whose command line names `path` (read from /proc).
fn processes_naming(path: &Path) -> Vec<u32> {
    let needle = path.to_string_lossy().into_owned();
    std::fs::read_dir("/proc")
        .expect("/proc")
        .filter_map(|entry| {
            let entry = entry.ok()?;
            let pid: u32 = entry.file_name().to_str()?.parse().ok()?;
            let cmdline = std::fs::read(entry.path().join("cmdline")).ok()?;
            let cmdline = String::from_utf8_lossy(&cmdline).replace('\0', " ");
            cmdline.contains(&needle).then_some(pid)
        })
        .collect()
}

#[test]
fn a_sweep_whose_training_was_killed_continues_it_from_its_checkpoint() {
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let base = tmp.path();
    let sweep_file = base.join("one.toml");
    let config = format!(
        "{}/../configs/matrix_game/et_ippo.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    std::fs::write(
        &sweep_file,
        format!(
            "name = \"one\"\nseeds = [0]\nset = {{ \"train.total_env_steps\" = 30_000, \
             \"train.checkpoint_every\" = 2, \"train.eval_episodes\" = 5 }}\n\n\
             [[variant]]\nname = \"et\"\nconfig = \"{config}\"\n"
        ),
    )
    .expect("the sweep file");
    let sweep = |out: &Path| {
        let mut command = Command::new(bin("etmapg"));
        command.arg("sweep").arg(&sweep_file).arg("--out").arg(out);
        command
    };
    let whole = base.join("whole");
    let out = sweep(&whole).output().expect("etmapg sweep");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let run_of = |dir: &Path| dir.join("et/default/seed0");
    assert!(run_of(&whole).join("summary.json").exists());

    // The run's training process is killed after two checkpoints; the sweep reports it.
    let stopped = base.join("stopped");
    let child = sweep(&stopped)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("etmapg sweep starts");
    let run = run_of(&stopped);
    let started = Instant::now();
    while std::fs::read_to_string(run.join("metrics.csv")).map_or(0, |t| t.lines().count()) < 5 {
        assert!(started.elapsed() < Duration::from_secs(120), "no rows");
        std::thread::sleep(Duration::from_millis(5));
    }
    let training: Vec<u32> = processes_naming(&run)
        .into_iter()
        .filter(|&pid| pid != child.id())
        .collect();
    assert_eq!(training.len(), 1, "one training process: {training:?}");
    let kill = Command::new("kill")
        .args(["-KILL", &training[0].to_string()])
        .status()
        .expect("kill runs");
    assert!(kill.success());
    let end = child.wait_with_output().expect("etmapg sweep ends");
    assert!(!end.status.success(), "the sweep says a run failed");
    assert!(!run.join("summary.json").exists());
    let sidecar: serde_json::Value = serde_json::from_slice(
        &std::fs::read(run.join("checkpoints/state.json")).expect("a checkpoint"),
    )
    .expect("JSON");
    let updates = sidecar["updates"].as_u64().expect("updates");
    assert!(updates >= 2, "{updates} updates checkpointed");

    // Again: the run continues from that checkpoint (not from the start) to the same end.
    let out = sweep(&stopped).output().expect("etmapg sweep");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let log = std::fs::read_to_string(run.with_extension("log")).expect("the run's log");
    assert!(log.contains("resum"), "{log}");
    assert_eq!(untimed_rows(&run), untimed_rows(&run_of(&whole)));
    assert_eq!(untimed_summary(&run), untimed_summary(&run_of(&whole)));
}

#[test]
fn a_train_whose_actor_fails_ends_with_the_actor_s_error_instead_of_waiting() {
    // A run killed after a checkpoint, whose actor state is then damaged (one held action too
    // many): the resumed actor cannot restore it and stops. The learner would wait for its
    // rollouts forever; `etmapg train` must end with the actor's error.
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let run = tmp.path().join("run");
    let config = format!(
        "{}/../configs/matrix_game/et_ippo.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    let mut child = Command::new(bin("etmapg"))
        .args(["train", &config, "--out"])
        .arg(&run)
        .args(["--set", "train.total_env_steps=30000"])
        .args(["--set", "train.checkpoint_every=2"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("etmapg train starts");
    let started = Instant::now();
    while std::fs::read_to_string(run.join("metrics.csv")).map_or(0, |t| t.lines().count()) < 5 {
        assert!(started.elapsed() < Duration::from_secs(120), "no rows");
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().expect("kill");
    child.wait().expect("the training ends");
    let sidecar: serde_json::Value = serde_json::from_slice(
        &std::fs::read(run.join("checkpoints/state.json")).expect("a checkpoint"),
    )
    .expect("JSON");
    let actor_file = run
        .join("checkpoints")
        .join(sidecar["actor_file"].as_str().expect("an actor state"));
    let mut actor: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&actor_file).expect("the actor state"))
            .expect("JSON");
    let held = actor["worker"]["held"]
        .as_array_mut()
        .expect("held actions");
    let agents = held.len();
    held.push(serde_json::Value::Null);
    std::fs::write(&actor_file, actor.to_string()).expect("write");

    let mut resumed = Command::new(bin("etmapg"))
        .arg("train")
        .arg("--resume")
        .arg(&run)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("etmapg train --resume starts");
    let started = Instant::now();
    let status = loop {
        if let Some(status) = resumed.try_wait().expect("wait") {
            break status;
        }
        if started.elapsed() > Duration::from_secs(60) {
            let _ = resumed.kill();
            panic!("the resumed training waited for its failed actor");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut stderr = String::new();
    std::io::Read::read_to_string(&mut resumed.stderr.take().expect("stderr"), &mut stderr)
        .expect("stderr");
    assert!(!status.success(), "{stderr}");
    assert!(
        stderr.contains(&format!(
            "the stored worker state's held has {} values, this worker's {agents}",
            agents + 1
        )),
        "{stderr}"
    );
}
