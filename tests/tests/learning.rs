//! Learning happens: the shipped example configs, trained in-process on small budgets, beat the
//! references of `specs/envs.md` and the issue tracker. Each test states its reference.

use etmapg::train::{Quiet, Summary, train};
use etmapg_common::config::ExperimentConfig;

fn train_config(path: &str, overrides: &[&str]) -> Summary {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
    let text =
        std::fs::read_to_string(format!("{root}/{path}")).expect("the example config exists");
    let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    let config = ExperimentConfig::load(&text, &overrides).expect("the example config is valid");
    let out = std::env::temp_dir().join(format!(
        "etmapg-learn-{}-{}",
        std::process::id(),
        path.replace('/', "_")
    ));
    std::fs::remove_dir_all(&out).ok();
    let summary = train(&config, &out, &mut Quiet).expect("training runs");
    std::fs::remove_dir_all(&out).ok();
    summary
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
    assert!(summary.eval_trigger_rate < 1.0);
    assert!(summary.inter_event_min >= 1.0, "no Zeno behaviour");
}

#[test]
fn event_triggered_ippo_stabilises_the_integrator_chain_with_few_events() {
    // From x = 10 +- 1, the agents must bring |x| below 0.5 within the 100-step episode while
    // deciding again at fewer than 40% of the steps.
    let summary = train_config("configs/single_integrator/et_ippo.toml", &[]);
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
fn event_triggered_ippo_beats_the_random_policy_on_simple_spread() {
    // The random policy's per-agent return is -26.1 (measured with mpe2, specs/envs.md and the
    // tracker); a clear margin after 400k environment steps.
    let summary = train_config(
        "configs/simple_spread/et_ippo.toml",
        &["train.total_env_steps=400000"],
    );
    assert!(
        summary.eval_return_mean > -24.0,
        "return {}",
        summary.eval_return_mean
    );
    assert!(summary.eval_trigger_rate < 1.0);
}
