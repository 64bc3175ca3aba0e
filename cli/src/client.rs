//! The client commands: `submit`, `list`, `status`, `watch` and `cancel` against a learner's
//! ExperimentService.

use std::time::Duration;

use anyhow::Context;
use etmapg_common::config::ExperimentConfig;
use etmapg_proto::transport::{ClientAuth, connect};
use etmapg_proto::{
    self as proto, experiment_service_client::ExperimentServiceClient, watch_event::Event,
};
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::{Value, json};
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;

type Client = ExperimentServiceClient<InterceptedService<Channel, ClientAuth>>;

/// Deadline of every unary call.
const DEADLINE: Duration = Duration::from_secs(15);

/// A client of the learner at `url` (within a runtime).
pub fn client(url: &str, token: Option<&str>) -> anyhow::Result<Client> {
    Ok(ExperimentServiceClient::with_interceptor(
        connect(url)?,
        ClientAuth::new(token)?,
    ))
}

fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?)
}

/// What a failed call says to a person.
pub fn explain(status: tonic::Status) -> anyhow::Error {
    match status.code() {
        tonic::Code::Unavailable => {
            anyhow::anyhow!("the learner is not reachable: {}", status.message())
        }
        tonic::Code::Unauthenticated => {
            anyhow::anyhow!("{} (give --token or ETMAPG_TOKEN)", status.message())
        }
        _ => anyhow::anyhow!("{}", status.message()),
    }
}

pub async fn unary<T>(
    call: impl std::future::Future<Output = Result<tonic::Response<T>, tonic::Status>>,
) -> anyhow::Result<T> {
    match tokio::time::timeout(DEADLINE, call).await {
        Ok(Ok(response)) => Ok(response.into_inner()),
        Ok(Err(status)) => Err(explain(status)),
        Err(_) => anyhow::bail!("the learner did not answer within {DEADLINE:?}"),
    }
}

/// Submits the config at `text` (with `overrides`) for `seeds`; returns the experiment id.
pub fn submit(
    url: &str,
    token: Option<&str>,
    text: &str,
    overrides: &[String],
    seeds: &[u64],
) -> anyhow::Result<String> {
    // Checked here first, so that a typo is reported before anything travels.
    let config = ExperimentConfig::load(text, overrides).map_err(|e| anyhow::anyhow!("{e}"))?;
    runtime()?.block_on(async {
        let mut client = client(url, token)?;
        let response = unary(client.submit(proto::SubmitRequest {
            config_toml: config.to_toml(),
            seeds: seeds.to_vec(),
        }))
        .await?;
        Ok(response.id)
    })
}

pub fn get(url: &str, token: Option<&str>, id: &str) -> anyhow::Result<proto::Experiment> {
    runtime()?.block_on(async {
        let mut client = client(url, token)?;
        unary(client.get(proto::ExperimentRef { id: id.into() })).await
    })
}

pub fn list(url: &str, token: Option<&str>) -> anyhow::Result<Vec<proto::Experiment>> {
    runtime()?.block_on(async {
        let mut client = client(url, token)?;
        let mut experiments = Vec::new();
        let mut page_token = String::new();
        loop {
            let page = unary(client.list(proto::ListRequest {
                page_size: 1000,
                page_token,
            }))
            .await?;
            experiments.extend(page.experiments);
            if page.next_page_token.is_empty() {
                return Ok(experiments);
            }
            page_token = page.next_page_token;
        }
    })
}

pub fn cancel(url: &str, token: Option<&str>, id: &str) -> anyhow::Result<proto::Experiment> {
    runtime()?.block_on(async {
        let mut client = client(url, token)?;
        unary(client.cancel(proto::ExperimentRef { id: id.into() })).await
    })
}

pub fn state_name(experiment: &proto::Experiment) -> &'static str {
    experiment.state().name()
}

fn number(x: f64) -> Value {
    if x.is_finite() { json!(x) } else { Value::Null }
}

/// The experiment as `status --json` prints it.
pub fn status_json(e: &proto::Experiment) -> Value {
    let a = e.accounting.unwrap_or_default();
    let per = |count: u64| {
        if a.agent_steps == 0 {
            Value::Null
        } else {
            json!(count as f64 / a.agent_steps as f64)
        }
    };
    json!({
        "id": e.id,
        "state": state_name(e),
        "run": e.run,
        "seeds": e.seeds,
        "env_steps": e.env_steps,
        "total_env_steps": e.total_env_steps,
        "updates": e.updates,
        "policy_version": e.policy_version,
        "latest_return": number(e.latest_return),
        "latest_trigger_rate": number(e.latest_trigger_rate),
        "sessions": e.sessions,
        "error": e.error,
        "run_dirs": e.run_dirs,
        "runs": e.runs.iter().map(|r| json!({
            "run": r.run,
            "env_steps": r.env_steps,
            "updates": r.updates,
            "policy_version": r.policy_version,
            "latest_return": number(r.latest_return),
            "latest_trigger_rate": number(r.latest_trigger_rate),
            "sessions": r.sessions,
        })).collect::<Vec<_>>(),
        "accounting": {
            "policy_calls": a.policy_calls,
            "act_requests": a.act_requests,
            "messages": a.messages,
            "bytes_up": a.bytes_up,
            "bytes_down": a.bytes_down,
            "agent_steps": a.agent_steps,
            "max_policy_lag": a.max_policy_lag,
            "rollouts_accepted": a.rollouts_accepted,
            "rollouts_stale": a.rollouts_stale,
            "rollouts_rejected": a.rollouts_rejected,
            "uploads_incomplete": a.uploads_incomplete,
            "decisions_served": a.decisions_served,
            "sessions_expired": a.sessions_expired,
            "per_agent_step": {
                "policy_calls": per(a.policy_calls),
                "messages": per(a.messages),
                "bytes_up": per(a.bytes_up),
                "bytes_down": per(a.bytes_down),
            },
        },
    })
}

/// The experiment as `status` prints it for a person.
pub fn status_text(e: &proto::Experiment) -> String {
    let a = e.accounting.unwrap_or_default();
    let mut text = format!(
        "{}  {}  run {}/{} (seed {})\n  env steps {}/{}  updates {}  policy version {}\n  \
         latest return {:.3}  trigger rate {:.3}  actor sessions {}\n  \
         policy calls {}  Act requests {}  messages {}  bytes up {}  down {}\n  \
         rollouts accepted {}  stale {}  rejected {}  incomplete uploads {}  max policy lag {}\n  \
         sessions expired {}",
        e.id,
        state_name(e),
        e.run + 1,
        e.seeds.len(),
        e.seeds.get(e.run as usize).copied().unwrap_or_default(),
        e.env_steps,
        e.total_env_steps,
        e.updates,
        e.policy_version,
        e.latest_return,
        e.latest_trigger_rate,
        e.sessions,
        a.policy_calls,
        a.act_requests,
        a.messages,
        a.bytes_up,
        a.bytes_down,
        a.rollouts_accepted,
        a.rollouts_stale,
        a.rollouts_rejected,
        a.uploads_incomplete,
        a.max_policy_lag,
        a.sessions_expired,
    );
    // Beside run `run`, shown above, the other runs in progress, one line each.
    for r in e.runs.iter().filter(|r| r.run != e.run) {
        text.push_str(&format!(
            "\n  run {}/{} (seed {})  env steps {}/{}  updates {}  latest return {:.3}  \
             trigger rate {:.3}  actor sessions {}",
            r.run + 1,
            e.seeds.len(),
            e.seeds.get(r.run as usize).copied().unwrap_or_default(),
            r.env_steps,
            e.total_env_steps,
            r.updates,
            r.latest_return,
            r.latest_trigger_rate,
            r.sessions,
        ));
    }
    if !e.error.is_empty() {
        text.push_str(&format!("\n  error: {}", e.error));
    }
    text
}

/// Follows an experiment until it ends, with a progress bar; returns its final state.
pub fn watch(url: &str, token: Option<&str>, id: &str) -> anyhow::Result<proto::Experiment> {
    runtime()?.block_on(async {
        let mut client = client(url, token)?;
        let mut events = tokio::time::timeout(
            DEADLINE,
            client.watch_metrics(proto::ExperimentRef { id: id.into() }),
        )
        .await
        .context("the learner did not answer")?
        .map_err(explain)?
        .into_inner();
        let bar = ProgressBar::new(0);
        bar.set_style(
            ProgressStyle::with_template(
                "{elapsed_precise} [{bar:30}] {human_pos}/{human_len} env steps  {msg}",
            )
            .expect("the template is valid")
            .progress_chars("=> "),
        );
        let mut last = None;
        while let Some(event) = events.message().await.map_err(explain)? {
            match event.event {
                Some(Event::Experiment(e)) => {
                    bar.set_length(e.total_env_steps);
                    bar.set_position(e.env_steps);
                    bar.set_message(format!(
                        "{}, run {}/{}",
                        state_name(&e),
                        e.run + 1,
                        e.seeds.len()
                    ));
                    last = Some(e);
                }
                Some(Event::Metrics(row)) => {
                    bar.set_position(row.env_steps);
                    bar.set_message(format!(
                        "run {}  return {:.3}  trigger rate {:.3}  {:.0} steps/s",
                        row.run + 1,
                        row.episode_return,
                        row.trigger_rate,
                        row.env_steps_per_s
                    ));
                }
                None => {}
            }
        }
        bar.finish();
        last.context("the learner sent nothing")
    })
}
