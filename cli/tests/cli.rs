//! The `etmapg` binary as a user runs it: `replay` on files and standard input, its refusals of
//! bad input, and the reports of `bench env` and `bench products`.

use std::io::Write;
use std::path::Path;
use std::process::{Command, Output, Stdio};

use serde_json::{Value, json};

fn etmapg(args: &[&str], stdin: Option<&str>) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_etmapg"))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the etmapg binary starts");
    if let Some(text) = stdin {
        child
            .stdin
            .take()
            .expect("piped stdin")
            .write_all(text.as_bytes())
            .expect("stdin accepts the document");
    }
    drop(child.stdin.take());
    child.wait_with_output().expect("etmapg finishes")
}

fn spread_doc() -> Value {
    json!({"env": "simple_spread", "params": {"n_agents": 3, "local_ratio": 0.5, "max_cycles": 25},
           "state": {"agent_pos": [[0, 0], [0.2, 0.1], [-0.5, 0.5]], "agent_vel": [[0, 0], [0, 0], [0, 0]],
                     "landmark_pos": [[0.5, 0.5], [-0.5, -0.5], [0.9, -0.1]]},
           "actions": [[2, 4, 0], [1, 3, 3]]})
}

/// Runs a replay that must fail; returns its one-line error message.
fn refused(doc: &str) -> String {
    let out = etmapg(&["replay", "-"], Some(doc));
    assert!(!out.status.success(), "bad input is refused: {doc}");
    assert!(out.stdout.is_empty(), "nothing on stdout for bad input");
    let stderr = String::from_utf8(out.stderr).expect("utf-8 message");
    assert_eq!(
        stderr.trim_end().lines().count(),
        1,
        "one message: {stderr}"
    );
    stderr
}

fn with(mut doc: Value, pointer: &str, value: Value) -> String {
    *doc.pointer_mut(pointer)
        .expect("the pointer exists in the document") = value;
    doc.to_string()
}

#[test]
fn replay_prints_the_golden_episode_with_exactly_round_tripping_floats() {
    let dir_tmp = tempfile::tempdir().expect("a temporary directory");
    let dir = dir_tmp.path().to_path_buf();
    std::fs::create_dir_all(&dir).expect("temp dir");
    let file = dir.join("spread.json");
    std::fs::write(&file, spread_doc().to_string()).expect("write the document");
    let from_file = etmapg(&["replay", file.to_str().expect("utf-8 path")], None);
    assert!(
        from_file.status.success(),
        "{}",
        String::from_utf8_lossy(&from_file.stderr)
    );
    let from_stdin = etmapg(&["replay", "-"], Some(&spread_doc().to_string()));
    assert_eq!(from_file.stdout, from_stdin.stdout);

    let text = String::from_utf8(from_file.stdout).expect("utf-8 JSON");
    assert_eq!(text.lines().count(), 1, "one JSON document");
    let out: Value = serde_json::from_str(&text).expect("stdout is JSON");
    // The golden values of mpe2 1.1.1 (as in common/tests/mpe_golden.rs), compared after a round
    // trip through the printed text.
    assert_eq!(
        out["steps"][0]["rewards"],
        json!([
            -1.4675588850572996,
            -1.4675588850572996,
            -0.9675588850572996
        ])
    );
    assert_eq!(
        out["steps"][0]["agent_vel"][2],
        json!([-1.1098298142995028e-179, 1.1098298142995028e-179])
    );
    assert_eq!(
        out["steps"][1]["agent_pos"][0],
        json!([-0.018328157299974723, -0.03416407864998736])
    );
    assert_eq!(out["steps"][1]["truncated"], json!(false));
    // Observations are float32 printed in their shortest form: 0.2 - 0.0 is printed "0.2" and parses
    // back to the same float32.
    assert_eq!(out["initial_obs"][1][2], json!(0.2));
    assert_eq!(out["initial_obs"][0].as_array().map(Vec::len), Some(18));
}

#[test]
fn replay_of_the_other_environments() {
    let chain = json!({"env": "single_integrator", "params": {"w": 0.0, "c": 0.5},
                       "state": {"x": [10, 4]}, "actions": [[0, 7]]});
    let out = etmapg(&["replay", "-"], Some(&chain.to_string()));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out: Value = serde_json::from_slice(&out.stdout).expect("JSON");
    // By hand: x0' = 10 - 1 = 9, x1' = 4 + 0.1 * (1 + 0.5 * 6) = 4.4 (see single_integrator's tests).
    let x = &out["steps"][0]["x"];
    assert_eq!(x[0], json!(9.0));
    assert!((x[1].as_f64().expect("number") - 4.4).abs() < 1e-12);
    assert!(out["steps"][0].get("agent_pos").is_none());

    let game = json!({"env": "matrix_game", "params": {"max_cycles": 2}, "state": {}, "actions": [[0, 2], [1, 1]]});
    let out = etmapg(&["replay", "-"], Some(&game.to_string()));
    let out: Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(out["steps"][0]["rewards"], json!([10.0, 10.0]));
    assert_eq!(out["steps"][1]["rewards"], json!([2.0, 2.0]));
    assert_eq!(out["steps"][1]["truncated"], json!(true));
}

#[test]
fn replay_refuses_bad_input_naming_the_field() {
    let doc = spread_doc();
    let cases = [
        (with(doc.clone(), "/env", json!("simple_sprad")), "env"),
        (
            with(doc.clone(), "/params/local_ratio", json!(1.5)),
            "params.local_ratio",
        ),
        (
            with(doc.clone(), "/state/agent_pos", json!([[0, 0], [0.2, 0.1]])),
            "state.agent_pos",
        ),
        (with(doc.clone(), "/actions/1", json!([1, 3])), "actions[1]"),
        (with(doc.clone(), "/actions/1/2", json!(5)), "actions[1][2]"),
        (
            with(doc.clone(), "/actions/0/0", json!(-1)),
            "actions[0][0]",
        ),
        (
            with(doc.clone(), "/actions", json!(vec![[0, 0, 0]; 26])),
            "actions",
        ),
        (
            with(doc.clone(), "/state/landmark_pos/1/0", json!("x")),
            "state.landmark_pos[1][0]",
        ),
        (
            doc.to_string().replace("0.9", "1e999"),
            "state.landmark_pos[2][0]: malformed JSON: number out of range",
        ),
        (
            doc.to_string().replace("\"agent_vel\"", "\"agent_speed\""),
            "agent_speed",
        ),
        (doc.to_string()[..40].to_string(), "malformed"),
    ];
    for (input, field) in cases {
        let message = refused(&input);
        assert!(
            message.contains(field),
            "the message names `{field}`: {message}"
        );
    }
    // An unknown parameter is named with its place.
    let mut unknown = spread_doc();
    unknown["params"]["n_agent"] = json!(3);
    let message = refused(&unknown.to_string());
    assert!(
        message.contains("params") && message.contains("n_agent"),
        "{message}"
    );
    // An environment name with a carriage return and an escape sequence cannot forge a line.
    let message = refused(&with(spread_doc(), "/env", json!("x\r\u{1b}[2Ketmapg: ok")));
    assert!(
        !message.contains('\r') && !message.contains('\u{1b}'),
        "{message:?}"
    );
    assert!(message.contains("x\\u{d}\\u{1b}[2Ketmapg: ok"), "{message}");
    // And a replay of 10,000 agents is refused before anything is allocated for them.
    let message = refused(&with(spread_doc(), "/params/n_agents", json!(10_000)));
    assert!(message.contains("n_agents"), "{message}");
}

/// The JSON object `etmapg ARGS` prints as its last line, once it succeeded.
fn last_json(args: &[&str]) -> Value {
    let out = etmapg(args, None);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).expect("utf-8");
    serde_json::from_str(text.lines().last().expect("a last line")).expect("JSON")
}

#[test]
fn bench_update_times_the_updates_that_train_makes() {
    let config = format!(
        "{}/../configs/matrix_game/ippo.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    let sets = [
        "--set",
        "train.num_envs=4",
        "--set",
        "train.rollout_len=16",
        "--set",
        "train.total_env_steps=192",
    ];
    let report = last_json(&[&["bench", "update", &config, "--updates", "3"], &sets[..]].concat());
    assert_eq!(report["batch_env_steps"], 64, "4 instances x 16 steps");
    assert_eq!(report["updates"], 3);
    // IPPO decides at every step: both agents of the game, every env step.
    assert_eq!(report["decisions_per_env_step"], 2.0);
    let update_s = report["update_s"].as_f64().expect("update_s");
    let per_step = report["update_us_per_env_step"].as_f64().expect("us");
    assert!(update_s > 0.0);
    assert!((per_step - update_s * 1e6 / (3.0 * 64.0)).abs() < 1e-6 * per_step);
    // The same three updates as `etmapg train` makes with the config: its third row's losses.
    let dir = tempfile::tempdir().expect("a temporary directory");
    let out = dir.path().join("run");
    let run = etmapg(
        &[
            &["train", &config, "--out", out.to_str().expect("utf-8")],
            &sets[..],
            &["--set", "train.eval_episodes=2"],
        ]
        .concat(),
        None,
    );
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let text = std::fs::read_to_string(out.join("metrics.csv")).expect("metrics.csv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("a header").split(',').collect();
    let row: Vec<&str> = lines.nth(2).expect("a third row").split(',').collect();
    let column = |name: &str| -> f64 {
        let at = header.iter().position(|c| *c == name).expect("a column");
        row[at].parse().expect("a number")
    };
    assert_eq!(
        report["last_policy_loss"].as_f64(),
        Some(column("policy_loss"))
    );
    assert_eq!(
        report["last_value_loss"].as_f64(),
        Some(column("value_loss"))
    );
}

#[test]
fn bench_env_reports_its_rates_as_the_last_line() {
    let report = last_json(&[
        "bench",
        "env",
        "--env",
        "simple_spread",
        "--envs",
        "8",
        "--seconds",
        "0.2",
    ]);
    let env_rate = report["env_steps_per_s"].as_f64().expect("env_steps_per_s");
    let agent_rate = report["agent_steps_per_s"]
        .as_f64()
        .expect("agent_steps_per_s");
    assert!(env_rate > 0.0);
    assert!(
        (agent_rate / env_rate - 3.0).abs() < 1e-9,
        "3 agents per env step"
    );
    let steps = report["env_steps"].as_f64().expect("env_steps");
    let seconds = report["seconds"].as_f64().expect("seconds");
    assert!((steps / seconds - env_rate).abs() / env_rate < 1e-9);
    assert_eq!(steps % 8.0, 0.0, "whole vectorised steps of 8 instances");

    let out = etmapg(
        &[
            "bench",
            "env",
            "--env",
            "simple_spread",
            "--param",
            "n_agents=5",
            "--envs",
            "4",
            "--threads",
            "2",
            "--seconds",
            "0.1",
        ],
        None,
    );
    let report: Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(report["n_agents"], json!(5));
    assert_eq!(report["threads"], json!(2));

    let out = etmapg(&["bench", "env", "--env", "nope", "--seconds", "0.1"], None);
    assert!(!out.status.success() && out.stdout.is_empty());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--env"));
}

#[test]
fn bench_ingest_uploads_each_rollout_as_the_sessions_next() {
    let out = etmapg(&["bench", "ingest", "--rollouts", "3"], None);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(report["rollouts"], json!(3));
    // 16 instances x 128 steps, every one taken.
    assert_eq!(report["env_steps_per_rollout"], json!(2048));
    let (rate, seconds) = (
        report["env_steps_per_s"].as_f64().expect("a rate"),
        report["seconds"].as_f64().expect("seconds"),
    );
    assert!((rate * seconds - 3.0 * 2048.0).abs() < 1e-6, "{report}");
}

#[test]
fn train_writes_the_run_directory_and_refuses_bad_configs() {
    let dir_tmp = tempfile::tempdir().expect("a temporary directory");
    let dir = dir_tmp.path().to_path_buf();
    std::fs::create_dir_all(&dir).expect("temp dir");
    let config = dir.join("game.toml");
    std::fs::write(&config, "[env]\nname = \"matrix_game\"\n").expect("write config");
    let out = dir.join("run");
    let args = |extra: &[&str]| -> Vec<String> {
        let mut a: Vec<String> = vec!["train".into(), config.display().to_string()];
        a.extend(extra.iter().map(|s| s.to_string()));
        a
    };
    let run_args = args(&[
        "--set",
        "train.total_env_steps=4096",
        "--set",
        "train.eval_episodes=3",
        "--set",
        "trigger.mode=attention",
        "--out",
        out.to_str().expect("utf-8 path"),
    ]);
    let run: Vec<&str> = run_args.iter().map(String::as_str).collect();
    let output = etmapg(&run, None);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let summary: Value = serde_json::from_str(
        String::from_utf8(output.stdout)
            .expect("utf-8")
            .lines()
            .last()
            .expect("a summary line"),
    )
    .expect("the last line is the summary");
    for key in [
        "eval_return_mean",
        "eval_return_std",
        "eval_trigger_rate",
        "inter_event_mean",
        "inter_event_min",
        "inter_event_max",
        "env_steps",
        "wall_s",
        "env_steps_per_s",
    ] {
        assert!(summary[key].is_number(), "summary has {key}: {summary}");
    }
    assert_eq!(summary["env_steps"], json!(4096), "two updates of 16 x 128");
    assert_eq!(summary["eval_episodes"], json!(3));
    let written: Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("summary.json")).expect("summary.json"),
    )
    .expect("summary.json is JSON");
    assert_eq!(written, summary);

    // `etmapg eval` repeats the final evaluation from the checkpoint exactly; another seed or
    // episode count draws other episodes, the same ones every time.
    let run_dir = out.to_str().expect("utf-8 path");
    let eval = |extra: &[&str]| eval_json(run_dir, extra);
    let again = eval(&[]);
    for key in [
        "eval_episodes",
        "eval_return_mean",
        "eval_return_std",
        "eval_return_se",
        "eval_trigger_rate",
        "inter_event_histogram",
    ] {
        assert_eq!(again[key], summary[key], "{key}");
    }
    let other = eval(&["--episodes", "5", "--seed", "9"]);
    assert_eq!(other["eval_episodes"], json!(5));
    assert_eq!(other, eval(&["--episodes", "5", "--seed", "9"]));
    assert_ne!(other["eval_return_mean"], summary["eval_return_mean"]);
    // eval_trace.json: the 3 evaluation episodes (fewer than the 4 traced), 25 steps of 2 agents;
    // every first step is a forced event, and its events are the summary's trigger rate.
    let trace: Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("eval_trace.json")).expect("eval_trace.json"),
    )
    .expect("the trace is JSON");
    let episodes = trace["episodes"].as_array().expect("episodes");
    assert_eq!(episodes.len(), 3);
    let mut events = 0;
    for episode in episodes {
        let steps = episode["event"].as_array().expect("events");
        assert_eq!(steps.len(), 25);
        assert_eq!(steps[0], json!([1, 1]), "the first step is forced");
        assert_eq!(episode["action"].as_array().expect("actions").len(), 25);
        assert!(episode.get("x").is_none(), "x only for the integrator");
        events += steps
            .iter()
            .flat_map(|s| s.as_array().expect("agents"))
            .filter(|e| **e == json!(1))
            .count();
    }
    let rate = summary["eval_trigger_rate"].as_f64().expect("rate");
    assert!(
        (events as f64 / 150.0 - rate).abs() < 1e-12,
        "{events} events, rate {rate}"
    );
    let trace_path = dir.join("again_trace.json");
    eval(&["--trace", trace_path.to_str().expect("utf-8 path")]);
    let again_trace: Value =
        serde_json::from_str(&std::fs::read_to_string(&trace_path).expect("trace")).expect("JSON");
    assert_eq!(again_trace, trace);

    let missing = etmapg(&["eval", dir.to_str().expect("utf-8 path")], None);
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("has no checkpoint"));

    let metrics = std::fs::read_to_string(out.join("metrics.csv")).expect("metrics.csv");
    let mut lines = metrics.lines();
    let header = lines.next().expect("a header");
    assert!(
        header.starts_with("update,env_steps,episode_return,penalised_return,"),
        "{header}"
    );
    assert_eq!(lines.count(), 2, "one row per update");
    let resolved = std::fs::read_to_string(out.join("config.toml")).expect("config.toml");
    assert!(
        resolved.contains("mode = \"attention\"") && resolved.contains("total_env_steps = 4096"),
        "{resolved}"
    );
    for file in [
        "return.svg",
        "trigger_rate.svg",
        "checkpoints/state.json",
        // 4096 env steps in batches of 2048: the checkpoint of update 2.
        "checkpoints/model-2.safetensors",
        "checkpoints/optimizer-2.safetensors",
    ] {
        assert!(out.join(file).exists(), "{file} is written");
    }

    // The same directory again: refused, nothing overwritten.
    let again = etmapg(&run, None);
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("already holds a run"));
    assert_eq!(
        std::fs::read_to_string(out.join("metrics.csv")).expect("metrics.csv"),
        metrics
    );

    // A bad key or value: one line naming it, nothing trained.
    for (set, field) in [
        ("train.lrr=1", "train.lrr"),
        ("model.heads=5", "model.heads"),
        ("trigger.mode=never", "trigger.mode"),
    ] {
        let bad_args = args(&[
            "--set",
            set,
            "--out",
            dir.join("bad").to_str().expect("utf-8 path"),
        ]);
        let bad: Vec<&str> = bad_args.iter().map(String::as_str).collect();
        let output = etmapg(&bad, None);
        assert!(!output.status.success() && output.stdout.is_empty());
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(
            stderr.contains(field) && stderr.trim_end().lines().count() == 1,
            "{stderr}"
        );
        assert!(!dir.join("bad").exists());
    }
}

#[test]
fn bench_products_reports_each_product_of_each_layer() {
    let out = etmapg(
        &[
            "bench",
            "products",
            "--rows",
            "100",
            "--layers",
            "64x64,64x5,64x1",
            "--rounds",
            "1",
            "--reps",
            "1",
        ],
        None,
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rows: Vec<Value> = String::from_utf8(out.stdout)
        .expect("utf-8")
        .lines()
        .map(|line| serde_json::from_str(line).expect("a JSON line"))
        .collect();
    let products = ["forward", "input_gradient", "weight_gradient"];
    assert_eq!(rows.len(), 9, "three products of three layers");
    for (i, row) in rows.iter().enumerate() {
        let (inputs, outputs) = [(64, 64), (64, 5), (64, 1)][i / 3];
        assert_eq!(
            (
                &row["rows"],
                &row["inputs"],
                &row["outputs"],
                &row["product"]
            ),
            (
                &json!(100),
                &json!(inputs),
                &json!(outputs),
                &json!(products[i % 3])
            ),
            "{row}"
        );
        assert!(row["gemm_us"].as_f64().expect("gemm_us") > 0.0);
        // With one output the products are matrix-vector products, which stay with gemm;
        // training never runs the kernel on a shape it does not take.
        let kernel = row["kernel_us"].as_f64();
        if outputs == 1 {
            assert_eq!(kernel, None, "{row}");
        }
        if row["training_uses_kernel"] == json!(true) {
            let (speedup, gemm, kernel) = (
                row["speedup"].as_f64().expect("speedup"),
                row["gemm_us"].as_f64().expect("gemm_us"),
                kernel.expect("kernel_us"),
            );
            assert!((speedup - gemm / kernel).abs() < 1e-9, "{row}");
        }
    }
    // The forward product of five outputs is narrower than a vector: training leaves it to gemm.
    assert_eq!(rows[3]["training_uses_kernel"], json!(false));

    let out = etmapg(&["bench", "products", "--layers", "64x"], None);
    assert!(!out.status.success() && out.stdout.is_empty());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--layers"));
}

/// `etmapg train` of `config` (a path under configs/, without `.toml`) for 4096 env steps with
/// `extra` flags, into `dir/name`; the run directory.
/// `etmapg eval RUN EXTRA...`, which must succeed: the JSON it prints.
fn eval_json(run: &str, extra: &[&str]) -> Value {
    let mut args = vec!["eval", run];
    args.extend_from_slice(extra);
    let output = etmapg(&args, None);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).expect("eval prints JSON")
}

fn train_small(dir: &std::path::Path, config: &str, name: &str, extra: &[&str]) -> String {
    let out = dir.join(name);
    let config = format!("{}/../configs/{config}.toml", env!("CARGO_MANIFEST_DIR"));
    let out_arg = out.display().to_string();
    let mut args = vec![
        "train",
        config.as_str(),
        "--set",
        "train.total_env_steps=4096",
        "--out",
        out_arg.as_str(),
    ];
    args.extend_from_slice(extra);
    let output = etmapg(&args, None);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    out_arg
}

#[test]
fn eval_runs_the_policy_in_a_changed_environment_where_the_model_allows() {
    let dir = tempfile::tempdir().expect("a temporary directory");
    let train = |name: &str, agent_id: &str| -> String {
        let agent_id = format!("model.agent_id={agent_id}");
        train_small(
            dir.path(),
            "single_integrator/et_ippo",
            name,
            &["--set", "train.eval_episodes=3", "--set", &agent_id],
        )
    };
    let eval = |run: &str, extra: &[&str]| -> Output {
        let mut args = vec!["eval", run];
        args.extend_from_slice(extra);
        etmapg(&args, None)
    };
    let json = |output: Output| -> Value {
        assert!(
            output.status.success(),
            "{}",
            String::from_utf8_lossy(&output.stderr)
        );
        serde_json::from_slice(&output.stdout).expect("eval prints JSON")
    };
    // Without agent ids every input of the integrator's model is the agent's own and its two
    // neighbours' states: the chain can grow. Setting what the run had changes nothing.
    let shared = train("shared", "false");
    let mut same = json(eval(&shared, &["--set", "env.n_agents=2"]));
    assert_eq!(same["overrides"], json!(["env.n_agents=2"]));
    same.as_object_mut().expect("an object").remove("overrides");
    let plain = json(eval(&shared, &[]));
    assert!(plain.get("overrides").is_none(), "no changes, no field");
    assert_eq!(same, plain);
    let trace = dir.path().join("five.json");
    let five = json(eval(
        &shared,
        &[
            "--set",
            "env.n_agents=5",
            "--trace",
            trace.to_str().expect("utf-8 path"),
        ],
    ));
    assert_eq!(five["eval_episodes"], json!(3));
    assert_eq!(five["overrides"], json!(["env.n_agents=5"]));
    let traced: Value =
        serde_json::from_str(&std::fs::read_to_string(&trace).expect("trace")).expect("JSON");
    let first = &traced["episodes"][0];
    assert_eq!(
        first["event"][0],
        json!([1, 1, 1, 1, 1]),
        "five agents, all forced at the start"
    );
    assert_eq!(first["x"][0].as_array().expect("x").len(), 5);
    // A centralised critic (MAPPO) sees the global state, which grows with N; the evaluation
    // does not use it, so only the policy's inputs decide.
    let central = train_small(
        dir.path(),
        "single_integrator/et_mappo",
        "central",
        &[
            "--set",
            "train.eval_episodes=3",
            "--set",
            "model.agent_id=false",
        ],
    );
    json(eval(&central, &["--set", "env.n_agents=5"]));
    // With agent ids the critic and encoder inputs grow with N: refused, saying why.
    let with_ids = train("ids", "true");
    let refused = eval(&with_ids, &["--set", "env.n_agents=5"]);
    assert!(!refused.status.success());
    let why = String::from_utf8_lossy(&refused.stderr);
    assert!(
        why.contains("does not fit the environment") && why.contains("agent_id"),
        "{why}"
    );
    let other = eval(&with_ids, &["--set", "train.lr=0.1"]);
    assert!(String::from_utf8_lossy(&other.stderr).contains("changes only the environment"));
}

#[test]
fn eval_runs_an_aet_policy_on_another_communication_graph() {
    let dir = tempfile::tempdir().expect("a temporary directory");
    let eval = |run: &str, extra: &[&str]| -> Value {
        let mut report = eval_json(run, extra);
        let set = report
            .as_object_mut()
            .expect("an object")
            .remove("overrides");
        let expected: Vec<&str> = extra.iter().skip(1).step_by(2).copied().collect();
        if extra.is_empty() {
            assert!(set.is_none(), "no changes, no field");
        } else {
            assert_eq!(set, Some(json!(expected)));
        }
        report
    };
    // Enough episodes that a policy which reads the messages acts differently without them.
    let episodes = ["--set", "train.eval_episodes=200"];
    let named = [
        "--set",
        "trigger.comm_graph=radius",
        "--set",
        "trigger.comm_radius=0.4",
    ];
    let radius = train_small(
        dir.path(),
        "simple_spread/aet_ippo",
        "radius",
        &[&episodes[..], &named[..]].concat(),
    );
    let as_trained = eval(&radius, &[]);
    // The run's own graph, named again: the same evaluation; the graph named alone keeps the
    // run's radius.
    assert_eq!(eval(&radius, &named), as_trained);
    assert_eq!(eval(&radius, &named[..2]), as_trained);
    // `none`, which drops the run's radius with its graph, is a radius that reaches no one.
    let none = eval(&radius, &["--set", "trigger.comm_graph=none"]);
    let tiny = eval(&radius, &["--set", "trigger.comm_radius=1e-9"]);
    assert_eq!(none, tiny);
    // And the messages the policy no longer hears change what it does.
    assert_ne!(none["eval_return_mean"], as_trained["eval_return_mean"]);
    // Only AET has a graph, and only the graph and the environment may change.
    let learned = train_small(dir.path(), "simple_spread/et_ippo", "learned", &episodes);
    let refused = etmapg(
        &["eval", &learned, "--set", "trigger.comm_graph=none"],
        None,
    );
    assert!(!refused.status.success());
    let why = String::from_utf8_lossy(&refused.stderr);
    assert!(why.contains("only AET sends messages"), "{why}");
    let refused = etmapg(&["eval", &radius, "--set", "trigger.penalty=0.1"], None);
    let why = String::from_utf8_lossy(&refused.stderr);
    assert!(
        !refused.status.success() && why.contains("trigger.comm_graph"),
        "{why}"
    );
}

#[test]
fn eval_sets_a_floor_under_a_learned_triggers_firing_probability() {
    let dir = tempfile::tempdir().expect("a temporary directory");
    // A trigger that starts at 0.2 and has had two updates: its sampled steps still fire with
    // about 0.2, the forced first of each 25-step episode always, a rate of about
    // (1 + 24 x 0.2) / 25 = 0.232. At a floor of 0.5 a sampled step fires with
    // 0.5 + 0.5 x 0.2 = 0.6: (1 + 24 x 0.6) / 25 = 0.616.
    let learned = train_small(
        dir.path(),
        "simple_spread/et_ippo",
        "learned",
        &[
            "--set",
            "train.eval_episodes=200",
            "--set",
            "model.trigger_init_rate=0.2",
        ],
    );
    let rate = |extra: &[&str]| {
        eval_json(&learned, extra)["eval_trigger_rate"]
            .as_f64()
            .expect("a rate")
    };
    let as_trained = rate(&[]);
    assert!((as_trained - 0.232).abs() < 0.03, "{as_trained}");
    assert_eq!(rate(&["--set", "trigger.fire_floor=0"]), as_trained);
    let floored = rate(&["--set", "trigger.fire_floor=0.5"]);
    assert!((floored - 0.616).abs() < 0.03, "{floored}");
    // A trigger without a head has no probability to floor.
    let always = train_small(
        dir.path(),
        "simple_spread/ippo",
        "always",
        &["--set", "train.eval_episodes=3"],
    );
    let refused = etmapg(&["eval", &always, "--set", "trigger.fire_floor=0.5"], None);
    let why = String::from_utf8_lossy(&refused.stderr);
    assert!(
        !refused.status.success() && why.contains("only a learned trigger"),
        "{why}"
    );
}

#[test]
fn eval_every_step_lets_every_agent_decide_at_every_step() {
    let dir = tempfile::tempdir().expect("a temporary directory");
    let eval = eval_json;
    let psi = 0.05;
    let learned = train_small(
        dir.path(),
        "single_integrator/et_ippo",
        "learned",
        &[
            "--set",
            "train.eval_episodes=3",
            "--set",
            &format!("trigger.penalty={psi}"),
        ],
    );
    let trace = dir.path().join("every.json");
    let as_trained = eval(&learned, &[]);
    assert!(
        as_trained.get("every_step").is_none(),
        "as trained: no field"
    );
    let every = eval(
        &learned,
        &[
            "--every-step",
            "--trace",
            trace.to_str().expect("utf-8 path"),
        ],
    );
    assert_eq!(every["every_step"], json!(true));
    // The learned trigger of this short run still holds some of the time; deciding at every step
    // leaves no gap longer than one step.
    assert!(as_trained["eval_trigger_rate"].as_f64().expect("rate") < 1.0);
    assert_eq!(every["eval_trigger_rate"], json!(1.0));
    assert_eq!(every["inter_event_min"], json!(1.0));
    assert_eq!(every["inter_event_max"], json!(1.0));
    // Every step but the (forced, unpenalised) first of an episode is a penalised event: per
    // agent and episode, T - 1 of them.
    let traced: Value =
        serde_json::from_str(&std::fs::read_to_string(&trace).expect("trace")).expect("JSON");
    let episode = &traced["episodes"][0];
    let steps = episode["event"].as_array().expect("events").len();
    let agents = episode["event"][0].as_array().expect("agents").len();
    assert!(
        episode["event"]
            .as_array()
            .expect("events")
            .iter()
            .all(|step| step == &json!(vec![1; agents])),
        "every agent decides at every step"
    );
    assert_eq!(
        every["inter_event_histogram"]
            .as_array()
            .expect("histogram")[0],
        json!(3 * agents * (steps - 1)),
        "3 episodes of {agents} agents, each with {} gaps of one step",
        steps - 1
    );
    let returned = every["eval_return_mean"].as_f64().expect("return");
    let penalised = every["eval_penalised_return_mean"]
        .as_f64()
        .expect("penalised");
    let expected = returned - psi * (steps - 1) as f64;
    assert!(
        (penalised - expected).abs() < 1e-9,
        "{penalised} against {expected}"
    );
    // Where every step already decides, --every-step changes nothing.
    let always = train_small(
        dir.path(),
        "single_integrator/et_ippo",
        "always",
        &[
            "--set",
            "train.eval_episodes=3",
            "--set",
            "trigger.mode=always",
        ],
    );
    let mut same = eval(&always, &["--every-step"]);
    same.as_object_mut()
        .expect("an object")
        .remove("every_step");
    assert_eq!(same, eval(&always, &[]));
}

#[test]
fn render_draws_every_step_event_and_message_of_the_episode() {
    let dir = tempfile::tempdir().expect("a temporary directory");
    let train = |config: &str, name: &str| -> String {
        train_small(
            dir.path(),
            config,
            name,
            &["--set", "train.eval_episodes=4"],
        )
    };
    let path = |name: &str| dir.path().join(name).display().to_string();
    // The episode the renderer draws (the final evaluation's first) as the training run's own
    // eval_trace.json recorded it.
    let episode_of = |run: &str| -> Value {
        let text = std::fs::read_to_string(Path::new(run).join("eval_trace.json")).expect("trace");
        let trace: Value = serde_json::from_str(&text).expect("JSON");
        trace["episodes"][0].clone()
    };
    let render = |run: &str, out: &str| -> String {
        let output = etmapg(&["render", run, "--out", out], None);
        assert!(
            output.status.success(),
            "{}",
            String::from_utf8_lossy(&output.stderr)
        );
        std::fs::read_to_string(out).expect("the SVG")
    };
    let elements = |svg: &str, class: &str| -> Vec<String> {
        svg.split(&format!("class=\"{class}\""))
            .skip(1)
            .map(|rest| rest.split("</").next().unwrap_or_default().to_string())
            .collect()
    };
    let opacity_frames = |element: &str| -> Vec<String> {
        let animate = element
            .split("<animate attributeName=\"opacity\" values=\"")
            .nth(1)
            .expect("an opacity animation");
        animate
            .split('"')
            .next()
            .unwrap_or_default()
            .split(';')
            .map(str::to_string)
            .collect()
    };

    // AET on simple_spread: 25 frames, 3 agents, a flash at every event, N - 1 message lines
    // per event.
    let spread = train("simple_spread/aet_ippo", "spread");
    let episode = episode_of(&spread);
    let events: Vec<Vec<u64>> = serde_json::from_value(episode["event"].clone()).expect("events");
    let svg = render(&spread, &path("spread.svg"));
    assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
    assert_eq!(elements(&svg, "step").len(), 25);
    assert_eq!(elements(&svg, "agent").len(), 3);
    assert_eq!(elements(&svg, "landmark").len(), 3);
    let flashes = elements(&svg, "flash");
    assert_eq!(flashes.len(), 3);
    for (agent, flash) in flashes.iter().enumerate() {
        let shown: Vec<u64> = opacity_frames(flash)
            .iter()
            .map(|v| u64::from(v == "1"))
            .collect();
        let decided: Vec<u64> = events.iter().map(|step| step[agent]).collect();
        assert_eq!(shown, decided, "agent {agent}'s flashes are its events");
    }
    let total: u64 = events.iter().flatten().sum();
    assert_eq!(
        elements(&svg, "message").len() as u64,
        total * 2,
        "each event to 2 others"
    );
    let first = &episode["agent_pos"][0];
    assert_eq!(first.as_array().expect("agents").len(), 3);

    // The integrator: a state line per agent and a mark at each of its events.
    let chain = train("single_integrator/et_ippo", "chain");
    let events: Vec<Vec<u64>> =
        serde_json::from_value(episode_of(&chain)["event"].clone()).expect("events");
    let svg = render(&chain, &path("chain.svg"));
    assert_eq!(elements(&svg, "state").len(), 2);
    assert_eq!(elements(&svg, "step").len(), 100);
    assert_eq!(
        elements(&svg, "event").len() as u64,
        events.iter().flatten().sum::<u64>()
    );
    assert!(
        elements(&svg, "message").is_empty(),
        "no messages outside AET"
    );

    let bad = etmapg(
        &["render", &chain, "--out", &path("x.svg"), "--episode", "4"],
        None,
    );
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--episode"));
}
