//! A live learner in Prometheus terms (`learner --metrics-listen ADDR`): `GET /metrics` serves,
//! per experiment and seed, the progress and accounting of its current run (gauges refreshed
//! from the hub at every scrape), the state of each experiment, and the policy server's Act
//! latency (a histogram recorded as requests are answered).
//!
//! The text is made by `metrics-exporter-prometheus` from what `metrics` records. Without a
//! recorder (the embedded trainer, the tests) the recording calls cost nothing.

use std::sync::Arc;
use std::time::Duration;

use etmapg_proto as proto;
use metrics_exporter_prometheus::{
    Matcher, PrometheusBuilder, PrometheusHandle, PrometheusRecorder,
};
use metrics_util::MetricKindMask;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpListener;

use crate::hub::Hub;

/// The Act latency histogram's name, and its buckets in seconds.
pub const ACT_LATENCY: &str = "etmapg_act_latency_seconds";
const ACT_BUCKETS: [f64; 12] = [
    1e-5, 2.5e-5, 5e-5, 1e-4, 2.5e-4, 5e-4, 1e-3, 2.5e-3, 5e-3, 1e-2, 5e-2, 0.25,
];

/// Records the time the policy server took to answer one Act request.
pub fn record_act_latency(elapsed: Duration) {
    metrics::histogram!(ACT_LATENCY).record(elapsed.as_secs_f64());
}

/// The recorder behind the endpoint, with the Act histogram's buckets.
pub fn recorder() -> PrometheusRecorder {
    PrometheusBuilder::new()
        .set_buckets_for_metric(Matcher::Full(ACT_LATENCY.into()), &ACT_BUCKETS)
        .expect("the buckets are not empty")
        // Every scrape sets the gauges of every experiment's current run; a series not set for
        // this long (an experiment's earlier seed) is dropped.
        .idle_timeout(MetricKindMask::GAUGE, Some(GAUGE_IDLE))
        .build_recorder()
}

/// How long a gauge no scrape has set stays exported.
const GAUGE_IDLE: Duration = Duration::from_secs(60);

/// Installs [`recorder`] for the whole process; the handle renders what it recorded.
pub fn install() -> anyhow::Result<PrometheusHandle> {
    let recorder = recorder();
    let handle = recorder.handle();
    metrics::set_global_recorder(recorder)
        .map_err(|err| anyhow::anyhow!("installing the metrics recorder: {err}"))?;
    metrics::describe_histogram!(
        ACT_LATENCY,
        metrics::Unit::Seconds,
        "Time the policy server took to answer an Act request"
    );
    Ok(handle)
}

/// Sets the gauges of every experiment of `hub` to what it shows now, labelled with the
/// experiment's id and the seed of its run `run`, or of each of its runs in progress when several
/// are.
pub fn publish(hub: &Hub) {
    let (experiments, _) = hub.list("", usize::MAX);
    for e in &experiments {
        publish_experiment(e);
    }
}

fn publish_experiment(e: &proto::Experiment) {
    if e.runs.len() <= 1 {
        return publish_run(e);
    }
    for r in &e.runs {
        publish_run(&proto::Experiment {
            run: r.run,
            env_steps: r.env_steps,
            updates: r.updates,
            policy_version: r.policy_version,
            latest_return: r.latest_return,
            latest_trigger_rate: r.latest_trigger_rate,
            accounting: r.accounting,
            sessions: r.sessions,
            ..e.clone()
        });
    }
}

/// The gauges of experiment `e` as its run `run`'s.
fn publish_run(e: &proto::Experiment) {
    let seed = e
        .seeds
        .get(e.run as usize)
        .map_or_else(String::new, u64::to_string);
    let labels = [("experiment", e.id.clone()), ("seed", seed)];
    let a = e.accounting.unwrap_or_default();
    let gauges: [(&'static str, &'static str, f64); 18] = [
        (
            "etmapg_env_steps",
            "Env steps trained in the current run",
            e.env_steps as f64,
        ),
        (
            "etmapg_total_env_steps",
            "The current run's length in env steps",
            e.total_env_steps as f64,
        ),
        (
            "etmapg_updates",
            "Updates done in the current run",
            e.updates as f64,
        ),
        (
            "etmapg_policy_version",
            "The policy version published last",
            e.policy_version as f64,
        ),
        (
            "etmapg_episode_return",
            "Latest per-agent episode return (NaN before the first)",
            e.latest_return,
        ),
        (
            "etmapg_trigger_rate",
            "Latest trigger rate: events per agent-step",
            e.latest_trigger_rate,
        ),
        (
            "etmapg_actors_connected",
            "Actor sessions serving the run",
            f64::from(e.sessions),
        ),
        (
            "etmapg_policy_calls",
            "Agent decisions that entered updates",
            a.policy_calls as f64,
        ),
        (
            "etmapg_act_requests",
            "Act requests that entered updates",
            a.act_requests as f64,
        ),
        (
            "etmapg_messages",
            "AET messages that entered updates",
            a.messages as f64,
        ),
        (
            "etmapg_agent_steps",
            "Agent-steps that entered updates",
            a.agent_steps as f64,
        ),
        (
            "etmapg_policy_lag_max",
            "Largest policy lag of a decision in an update",
            a.max_policy_lag as f64,
        ),
        (
            "etmapg_rollouts_accepted",
            "Rollouts ingested into updates",
            a.rollouts_accepted as f64,
        ),
        (
            "etmapg_rollouts_stale",
            "Rollouts dropped as too stale",
            a.rollouts_stale as f64,
        ),
        (
            "etmapg_rollouts_rejected",
            "Uploads refused as malformed or from an unknown session",
            a.rollouts_rejected as f64,
        ),
        (
            "etmapg_uploads_incomplete",
            "Uploads cut off before their last part",
            a.uploads_incomplete as f64,
        ),
        (
            "etmapg_decisions_served",
            "Agent decisions the policy server made for the run",
            a.decisions_served as f64,
        ),
        (
            "etmapg_sessions_expired",
            "Actor sessions closed after falling silent",
            a.sessions_expired as f64,
        ),
    ];
    for (name, help, value) in gauges {
        metrics::describe_gauge!(name, help);
        metrics::gauge!(name, &labels).set(value);
    }
    // One series per state, 1 for the state the experiment is in.
    let state = proto::ExperimentState::try_from(e.state).unwrap_or_default();
    for candidate in [
        proto::ExperimentState::Queued,
        proto::ExperimentState::Running,
        proto::ExperimentState::Done,
        proto::ExperimentState::Failed,
        proto::ExperimentState::Cancelled,
    ] {
        let labels = [
            ("experiment", e.id.clone()),
            ("state", candidate.name().to_string()),
        ];
        metrics::describe_gauge!(
            "etmapg_experiment_state",
            "1 for the state the experiment is in, 0 for the others"
        );
        metrics::gauge!("etmapg_experiment_state", &labels)
            .set(f64::from(u8::from(candidate == state)));
    }
}

/// What a scrape answers: the hub's gauges refreshed, then everything recorded.
pub fn scrape(hub: &Hub, handle: &PrometheusHandle) -> String {
    publish(hub);
    handle.run_upkeep();
    handle.render()
}

/// Scrapes answered at once; a connection over is closed as it is accepted.
const MAX_SCRAPES: usize = 16;
/// The longest a scrape may take, reading the request and writing the answer together.
const SCRAPE_TIMEOUT: Duration = Duration::from_secs(10);
/// The longest request read.
const MAX_REQUEST: usize = 16 * 1024;

/// Serves `GET /metrics` on `listener` until the task is dropped: plain HTTP/1.1, one request per
/// connection, at most [`MAX_SCRAPES`] at once, each within [`SCRAPE_TIMEOUT`]; read-only and
/// without the gRPC token (it shows progress, never configs or data).
pub async fn serve(listener: TcpListener, hub: Arc<Hub>, handle: PrometheusHandle) {
    let places = Arc::new(tokio::sync::Semaphore::new(MAX_SCRAPES));
    loop {
        let (mut socket, peer) = match listener.accept().await {
            Ok(accepted) => accepted,
            Err(err) => {
                // Out of descriptors, say: wait rather than spin.
                tracing::warn!("metrics endpoint: accepting a connection: {err}");
                tokio::time::sleep(Duration::from_millis(100)).await;
                continue;
            }
        };
        let Ok(place) = places.clone().try_acquire_owned() else {
            tracing::warn!(%peer, "metrics endpoint: {MAX_SCRAPES} scrapes open, refused one");
            continue;
        };
        let (hub, handle) = (hub.clone(), handle.clone());
        tokio::spawn(async move {
            let _place = place;
            match tokio::time::timeout(SCRAPE_TIMEOUT, answer(&mut socket, &hub, &handle)).await {
                Ok(Ok(())) => {}
                Ok(Err(err)) => tracing::debug!(%peer, "metrics request: {err}"),
                Err(_) => tracing::debug!(%peer, "metrics request: no answer within the timeout"),
            }
        });
    }
}

/// Where the request's head ends (a blank line, CRLF or bare LF), if it has.
fn head_end(request: &[u8]) -> Option<usize> {
    let crlf = request.windows(4).position(|w| w == b"\r\n\r\n");
    let lf = request.windows(2).position(|w| w == b"\n\n");
    crlf.into_iter().chain(lf).min()
}

async fn answer(
    socket: &mut tokio::net::TcpStream,
    hub: &Hub,
    handle: &PrometheusHandle,
) -> std::io::Result<()> {
    let mut request = Vec::with_capacity(1024);
    let mut buf = [0u8; 1024];
    while head_end(&request).is_none() && request.len() < MAX_REQUEST {
        let n = socket.read(&mut buf).await?;
        if n == 0 {
            break;
        }
        request.extend_from_slice(&buf[..n]);
    }
    let line = request.split(|&b| b == b'\n').next().unwrap_or_default();
    let line = String::from_utf8_lossy(line);
    let mut parts = line.split_whitespace();
    let method = parts.next();
    let path = parts.next().map(|p| p.split('?').next().unwrap_or(p));
    let (status, body) = match (method, path) {
        (Some("GET"), Some("/metrics")) => ("200 OK", scrape(hub, handle)),
        (Some("GET"), Some(_)) => ("404 Not Found", "only /metrics is served\n".to_string()),
        _ => ("405 Method Not Allowed", "GET /metrics\n".to_string()),
    };
    let head = format!(
        "HTTP/1.1 {status}\r\nContent-Type: text/plain; version=0.0.4\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        body.len()
    );
    socket.write_all(head.as_bytes()).await?;
    socket.write_all(body.as_bytes()).await?;
    socket.shutdown().await
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hub::HubOptions;

    #[test]
    fn a_request_head_ends_at_a_blank_line_of_either_kind() {
        // "GET /metrics HTTP/1.1" is 21 bytes, CRLF 2, "Host: x" 7: the blank line starts at 30.
        assert_eq!(
            head_end(b"GET /metrics HTTP/1.1\r\nHost: x\r\n\r\n"),
            Some(30)
        );
        assert_eq!(head_end(b"GET /metrics\n\n"), Some(12));
        assert_eq!(head_end(b"GET /metrics HTTP/1.1\r\nHost: x\r\n"), None);
    }

    #[test]
    fn a_scrape_shows_every_experiment_with_its_seed_state_and_counts() {
        let hub = Hub::open(HubOptions::default()).expect("hub");
        let config = "[env]\nname = \"matrix_game\"\n[train]\ntotal_env_steps = 4096\n";
        let queued = hub.submit(config, &[7, 8], None).expect("submitted");
        let cancelled = hub.submit(config, &[], None).expect("submitted");
        hub.cancel(&cancelled).expect("cancelled");
        let recorder = recorder();
        let handle = recorder.handle();
        let text = metrics::with_local_recorder(&recorder, || {
            record_act_latency(Duration::from_micros(300));
            record_act_latency(Duration::from_micros(30));
            scrape(&hub, &handle)
        });
        let value = |series: &str| -> f64 {
            text.lines()
                .find_map(|line| line.strip_prefix(series)?.strip_prefix(' '))
                .unwrap_or_else(|| panic!("no {series} in\n{text}"))
                .parse()
                .expect("a number")
        };
        // The run of seed 7 is next; 4096 steps are two batches of 16 x 128.
        let labels = format!("{{experiment=\"{queued}\",seed=\"7\"}}");
        assert_eq!(value(&format!("etmapg_total_env_steps{labels}")), 4096.0);
        assert_eq!(value(&format!("etmapg_env_steps{labels}")), 0.0);
        assert!(value(&format!("etmapg_episode_return{labels}")).is_nan());
        let state = |id: &str, s: &str| {
            value(&format!(
                "etmapg_experiment_state{{experiment=\"{id}\",state=\"{s}\"}}"
            ))
        };
        assert_eq!(
            (state(&queued, "queued"), state(&queued, "cancelled")),
            (1.0, 0.0)
        );
        assert_eq!(
            (state(&cancelled, "queued"), state(&cancelled, "cancelled")),
            (0.0, 1.0)
        );
        // Both Act answers are counted; one took under 50 us, both under 0.5 ms.
        assert_eq!(value("etmapg_act_latency_seconds_count"), 2.0);
        assert_eq!(
            value("etmapg_act_latency_seconds_bucket{le=\"0.00005\"}"),
            1.0
        );
        assert_eq!(
            value("etmapg_act_latency_seconds_bucket{le=\"0.0005\"}"),
            2.0
        );
        assert!((value("etmapg_act_latency_seconds_sum") - 330e-6).abs() < 1e-9);
    }
}
