//! Learning happens: the shipped example configs, trained in-process on small budgets, beat
//! references measured independently (each test states its own), and the critic explains the
//! returns it is trained on.

use etmapg::train::{Quiet, Summary, train};
use etmapg_common::config::ExperimentConfig;
use etmapg_common::model::{Macs, ModelSpec, PolicyModel};
use etmapg_learner::algo::ppo::UpdateThreads;
use etmapg_learner::metrics::{MetricsRow, read_metrics};

fn train_config(path: &str, overrides: &[&str]) -> Summary {
    train_config_rows(path, overrides).0
}

/// The example config at `path` (from the repository's root) with `overrides`.
fn example_config(path: &str, overrides: &[&str]) -> ExperimentConfig {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
    let text =
        std::fs::read_to_string(format!("{root}/{path}")).expect("the example config exists");
    let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    ExperimentConfig::load(&text, &overrides).expect("the example config is valid")
}

/// The summary and the metrics rows of a run of the config at `path`.
fn train_config_rows(path: &str, overrides: &[&str]) -> (Summary, Vec<MetricsRow>) {
    let config = example_config(path, overrides);
    let out_tmp = tempfile::tempdir().expect("a temporary directory");
    let out = out_tmp.path().to_path_buf();
    let summary = train(&config, &out, &mut Quiet).expect("training runs");
    let rows = read_metrics(&out.join("metrics.csv")).expect("metrics");
    (summary, rows)
}

/// Mean explained variance of the critic over the last 10 updates.
fn final_explained_variance(rows: &[MetricsRow]) -> f64 {
    let tail = &rows[rows.len().saturating_sub(10)..];
    tail.iter().map(|r| r.explained_variance).sum::<f64>() / tail.len() as f64
}

#[test]
fn event_triggered_ippo_reaches_the_safe_return_of_the_penalty_game() {
    // Repeated penalty game, l = -100, 25 steps: the safe equilibrium (1, 1) returns 2 x 25 = 50
    // per agent, miscoordination next to the optimum costs 100 a step; uniform play returns
    // 25 * (2*10 + 2 - 200) / 9 = -494.
    let summary = train_config("configs/matrix_game/et_ippo.toml", &[]);
    assert!(
        summary.eval_return_mean >= 45.0,
        "return {}",
        summary.eval_return_mean
    );
    // The trigger starts firing at 90% of the steps (`model.trigger_init_rate`); here it learns
    // to hold the safe action: this run decides at 5.5% of the steps, 12.4 steps apart on
    // average (with the default penalty warm-up).
    assert!(
        summary.eval_trigger_rate < 0.3,
        "trigger rate {}",
        summary.eval_trigger_rate
    );
    assert!(
        summary.inter_event_mean > 3.0,
        "mean inter-event time {}",
        summary.inter_event_mean
    );
}

/// Trains ET-IPPO on the integrator chain with `overrides`: from x = 10 +- 1, the agents must
/// bring |x| below 0.5 within the 100-step episode while deciding again at fewer than 40% of the
/// steps.
fn assert_stabilises_the_chain_with_few_events(overrides: &[&str]) {
    let summary = train_config("configs/single_integrator/et_ippo.toml", overrides);
    let final_abs_x = summary
        .eval_final_abs_x_mean
        .expect("the integrator reports its final state");
    assert!(final_abs_x < 0.5, "final |x| {final_abs_x}");
    assert!(
        summary.eval_trigger_rate < 0.4,
        "trigger rate {}",
        summary.eval_trigger_rate
    );
}

#[test]
fn event_triggered_ippo_stabilises_the_integrator_chain_with_few_events() {
    assert_stabilises_the_chain_with_few_events(&[]);
}

#[test]
fn event_triggered_ippo_with_a_quarter_of_instances_deciding_every_step_stabilises_the_chain() {
    // 4 of the 16 training instances decide at every step (trigger.every_step_share); the
    // evaluation runs the learned trigger alone.
    assert_stabilises_the_chain_with_few_events(&["trigger.every_step_share=0.25"]);
}

#[test]
fn event_triggered_ippo_on_two_update_threads_stabilises_the_chain() {
    // The critic's thread also takes the actor's part of some of each minibatch's steps here
    // (a learned trigger makes the actor the larger part), so the shards are summed.
    let config = example_config("configs/single_integrator/et_ippo.toml", &[]);
    let spec = ModelSpec::new(&config, &config.env.spec());
    let model = PolicyModel::new(spec.clone(), 0).expect("model");
    let parts = Macs::of(&model).update_forward_per_sample(&spec, spec.n_agents as f64);
    assert!(
        UpdateThreads::balanced(2, parts).beside_critic > 0,
        "{parts:?}"
    );
    assert_stabilises_the_chain_with_few_events(&["train.update_threads=2"]);
}

#[test]
fn event_triggered_ippo_beats_the_random_policy_on_simple_spread() {
    // The random policy's per-agent return is -26.1 (measured with mpe2 1.1.1's own
    // simple_spread); a clear margin after 400k environment steps. The critic, with the time into
    // the episode and normalised targets, explains most of the return's variance well before
    // (0.90 to 0.93 over the last 10 updates here; a critic that cannot follow its targets sits at 0).
    let (summary, rows) = train_config_rows(
        "configs/simple_spread/et_ippo.toml",
        &["train.total_env_steps=400000", "train.eval_episodes=200"],
    );
    assert!(
        summary.eval_return_mean > -24.0,
        "return {}",
        summary.eval_return_mean
    );
    // From the 90% it starts at, the trigger learns to drop most events (0.156 in this run).
    assert!(
        summary.eval_trigger_rate < 0.5,
        "trigger rate {}",
        summary.eval_trigger_rate
    );
    let ev = final_explained_variance(&rows);
    assert!(ev > 0.6, "explained variance {ev}");
}

#[test]
fn event_triggered_ippo_with_continuous_velocities_stabilises_the_integrator_chain() {
    // The same chain with a continuous velocity u = 10 a, a in [-1, 1]: from x = 10 +- 1 the
    // agents must bring |x| below 0.5 within the episode; the initial policy, Gaussian around
    // a = 0, returns -0.82 per agent (the first update's episodes of this run). At the discrete
    // chain's penalty (0.005) the trigger keeps firing at about 92% of the steps with continuous
    // velocities (docs/RESULTS.md, sweep `continuous`); at 0.05 it learns to hold (0.22 here).
    let summary = train_config(
        "configs/single_integrator/et_ippo.toml",
        &["env.continuous_actions=true", "trigger.penalty=0.05"],
    );
    let final_abs_x = summary
        .eval_final_abs_x_mean
        .expect("the integrator reports its final state");
    assert!(final_abs_x < 0.5, "final |x| {final_abs_x}");
    assert!(
        summary.eval_return_mean > 9.0,
        "return {}",
        summary.eval_return_mean
    );
    assert!(
        summary.eval_trigger_rate < 0.4,
        "trigger rate {}",
        summary.eval_trigger_rate
    );
}
