//! `etmapg report RUN... --out DIR`: the paper's kinds of figure, and a table, from finished runs
//! (run directories or the records a sweep leaves). Runs are grouped by the directory that holds
//! them, so the seeds of a sweep point (`<variant>/<point>/seed<S>`) form one group, and groups by
//! environment. Per environment it draws:
//!
//! - the return over env steps: the mean over a group's seeds, shaded +- one standard deviation;
//! - the events of one evaluation episode per group: each agent's decision instants, with their
//!   moving average (the communication frequency);
//! - the distribution of inter-event times per group, the minimum in the legend (strictly
//!   positive gaps: no Zeno behaviour);
//! - for `single_integrator`: the states x_i(t) of an evaluation episode per group, and the
//!   decay of V = x_0^2 of its first agent;
//! - return against trigger rate over the groups;
//! - where the groups of a variant sweep one numeric key (`variant/key=value`), the table's
//!   return, trigger rate, messages per agent-step and training speed against the key;
//!
//! and writes `index.md` (the figures and a table: return, trigger rate, inter-event mean (min,
//! max), calls and messages per agent-step and the critic's explained variance over the last
//! updates, mean +- standard deviation over seeds, and the mean KL and clip fraction; groups in
//! the order their first run was given) and `index.html`, which shows the same in a browser. docs/RESULTS.md quotes the table.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context;
use etmapg_common::config::ExperimentConfig;
use etmapg_learner::metrics::{MetricsRow, read_metrics};
use etmapg_learner::plot::{Chart, Series};
use etmapg_learner::run::Summary;
use serde::Deserialize;

use crate::sweep::{Health, mean_se};

/// Steps of the moving average of the event figure.
const MOVING_AVERAGE: usize = 5;

/// One finished run.
struct Run {
    config: ExperimentConfig,
    summary: Summary,
    rows: Vec<MetricsRow>,
    trace: Option<Trace>,
}

/// The evaluation's first episodes, step by step (`eval_trace.json`).
#[derive(Deserialize)]
struct Trace {
    episodes: Vec<TraceEpisode>,
}

#[derive(Deserialize)]
struct TraceEpisode {
    /// `[step][agent]`.
    event: Vec<Vec<u8>>,
    /// `single_integrator` only: each agent's state before the step.
    #[serde(default)]
    x: Vec<Vec<f64>>,
}

/// The seeds of one configuration.
struct Group {
    label: String,
    runs: Vec<Run>,
}

fn load(dir: &Path) -> anyhow::Result<Run> {
    let read = |name: &str| {
        std::fs::read(dir.join(name)).with_context(|| format!("reading {}/{name}", dir.display()))
    };
    let text = String::from_utf8(read("config.toml")?).context("config.toml is not UTF-8")?;
    let config = ExperimentConfig::load(&text, &[])
        .map_err(|err| anyhow::anyhow!("{}/config.toml: {err}", dir.display()))?;
    let summary = serde_json::from_slice(&read("summary.json")?)
        .with_context(|| format!("parsing {}/summary.json", dir.display()))?;
    let rows = read_metrics(&dir.join("metrics.csv"))?;
    let trace = match std::fs::read(dir.join("eval_trace.json")) {
        Ok(bytes) => Some(
            serde_json::from_slice(&bytes)
                .with_context(|| format!("parsing {}/eval_trace.json", dir.display()))?,
        ),
        Err(_) => None,
    };
    Ok(Run {
        config,
        summary,
        rows,
        trace,
    })
}

/// A group's label: the last two parts of the directory that holds its seeds
/// (`et_ippo/penalty=0.02`), or the run's own name for a lone run.
fn group_label(dir: &Path) -> String {
    let parent = dir.parent().unwrap_or(dir);
    let parts: Vec<String> = parent
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    let tail = &parts[parts.len().saturating_sub(2)..];
    if tail.is_empty() {
        dir.display().to_string()
    } else {
        tail.join("/")
    }
}

/// Mean and standard deviation (n - 1 in the denominator; 0 for one value).
fn mean_std(values: &[f64]) -> (f64, f64) {
    let (mean, se) = mean_se(values);
    (mean, se * (values.len() as f64).sqrt())
}

/// Writes the report of `runs` into `out`; returns the paths written.
pub fn report(runs: &[PathBuf], out: &Path) -> anyhow::Result<Vec<PathBuf>> {
    anyhow::ensure!(!runs.is_empty(), "no runs given");
    // Per environment, the groups in the order their first run was given.
    let mut envs: BTreeMap<String, Vec<(PathBuf, Group)>> = BTreeMap::new();
    for dir in runs {
        let run = load(dir)?;
        let env = run.config.env.name().to_string();
        let parent = dir.parent().unwrap_or(dir).to_path_buf();
        let groups = envs.entry(env).or_default();
        let at = match groups.iter().position(|(p, _)| *p == parent) {
            Some(at) => at,
            None => {
                let label = group_label(dir);
                groups.push((
                    parent,
                    Group {
                        label,
                        runs: Vec::new(),
                    },
                ));
                groups.len() - 1
            }
        };
        groups[at].1.runs.push(run);
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut written = Vec::new();
    let mut index = String::from("# Report\n\n");
    let _ = writeln!(
        index,
        "Generated by `etmapg report` from {} run(s). Each group is the seeds of one \
         configuration (the directory that holds them); tables give mean +- standard deviation \
         over seeds.\n",
        runs.len()
    );
    for (env, groups) in &envs {
        let groups: Vec<&Group> = groups.iter().map(|(_, group)| group).collect();
        let _ = writeln!(index, "## {env}\n");
        index.push_str(&table(&groups));
        index.push('\n');
        let mut figure = |name: String, chart: Chart, index: &mut String| -> anyhow::Result<()> {
            let path = out.join(&name);
            std::fs::write(&path, chart.to_svg())
                .with_context(|| format!("writing {}", path.display()))?;
            let _ = writeln!(index, "![{}]({name})\n", chart.title);
            written.push(path);
            Ok(())
        };
        figure(
            format!("{env}__return.svg"),
            return_chart(env, &groups),
            &mut index,
        )?;
        figure(
            format!("{env}__gaps.svg"),
            gaps_chart(env, &groups),
            &mut index,
        )?;
        figure(
            format!("{env}__tradeoff.svg"),
            tradeoff_chart(env, &groups),
            &mut index,
        )?;
        for (key, metric, chart) in against_charts(env, &groups) {
            figure(format!("{env}__{key}__{metric}.svg"), chart, &mut index)?;
        }
        for (k, group) in groups.iter().enumerate() {
            let Some((run, episode)) = first_trace(group) else {
                continue;
            };
            let label = &group.label;
            figure(
                format!("{env}__events_{k}.svg"),
                events_chart(env, label, run, episode),
                &mut index,
            )?;
            if !episode.x.is_empty() {
                figure(
                    format!("{env}__states_{k}.svg"),
                    states_chart(env, label, episode),
                    &mut index,
                )?;
                figure(
                    format!("{env}__lyapunov_{k}.svg"),
                    lyapunov_chart(env, label, episode),
                    &mut index,
                )?;
            }
        }
    }
    let md = out.join("index.md");
    std::fs::write(&md, &index).with_context(|| format!("writing {}", md.display()))?;
    let html = out.join("index.html");
    std::fs::write(&html, to_html(&index))
        .with_context(|| format!("writing {}", html.display()))?;
    written.push(md);
    written.push(html);
    Ok(written)
}

/// The first evaluation episode of the group's first run that kept a trace.
fn first_trace(group: &Group) -> Option<(&Run, &TraceEpisode)> {
    group
        .runs
        .iter()
        .find_map(|run| Some((run, run.trace.as_ref()?.episodes.first()?)))
}

fn table(groups: &[&Group]) -> String {
    let mut text = String::from(
        "| group | seeds | return | trigger rate | inter-event mean (min, max) | calls / agent-step | messages / agent-step | EV (last 10) | KL | clipfrac |\n\
         |---|---|---|---|---|---|---|---|---|---|\n",
    );
    for group in groups {
        let of = |f: &dyn Fn(&Run) -> f64| -> (f64, f64) {
            mean_std(&group.runs.iter().map(f).collect::<Vec<_>>())
        };
        let ret = of(&|r| r.summary.eval_return_mean);
        let rate = of(&|r| r.summary.eval_trigger_rate);
        let gap = of(&|r| r.summary.inter_event_mean);
        let min = group
            .runs
            .iter()
            .map(|r| r.summary.inter_event_min)
            .fold(f64::INFINITY, f64::min);
        let max = group
            .runs
            .iter()
            .map(|r| r.summary.inter_event_max)
            .fold(f64::NEG_INFINITY, f64::max);
        let calls = of(&|r| per_agent_step(r, r.summary.policy_calls));
        let messages = of(&|r| per_agent_step(r, r.summary.messages));
        let health: Vec<Health> = group.runs.iter().map(|r| Health::of(&r.rows)).collect();
        let over = |f: fn(&Health) -> f64| health.iter().map(f).sum::<f64>() / health.len() as f64;
        let ev = mean_std(
            &health
                .iter()
                .map(|h| h.explained_variance)
                .collect::<Vec<_>>(),
        );
        let _ = writeln!(
            text,
            "| `{}` | {} | {:.3} +- {:.3} | {:.3} +- {:.3} | {:.2} ({min}, {max}) | {:.3} +- {:.3} | {:.3} +- {:.3} | {:.2} +- {:.2} | {:.4} | {:.3} |",
            group.label,
            group.runs.len(),
            ret.0,
            ret.1,
            rate.0,
            rate.1,
            gap.0,
            calls.0,
            calls.1,
            messages.0,
            messages.1,
            ev.0,
            ev.1,
            over(|h| h.approx_kl),
            over(|h| h.clipfrac)
        );
    }
    text
}

/// The return over env steps: per group, the mean over seeds at the env steps every seed logged,
/// with a band of +- one standard deviation.
fn return_chart(env: &str, groups: &[&Group]) -> Chart {
    let series = groups
        .iter()
        .map(|group| {
            let mut at: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
            for run in &group.runs {
                for row in run.rows.iter().filter(|r| r.episode_return.is_finite()) {
                    at.entry(row.env_steps)
                        .or_default()
                        .push(row.episode_return);
                }
            }
            let seeds = group.runs.len();
            let stats: Vec<(f64, f64, f64)> = at
                .into_iter()
                .filter(|(_, values)| values.len() == seeds)
                .map(|(steps, values)| {
                    let (mean, std) = mean_std(&values);
                    (steps as f64, mean, std)
                })
                .collect();
            Series {
                label: format!(
                    "{} ({seeds} seed{})",
                    group.label,
                    if seeds == 1 { "" } else { "s" }
                ),
                points: stats.iter().map(|&(x, m, _)| (x, m)).collect(),
                markers: false,
                band: stats.iter().map(|&(x, m, s)| (x, m - s, m + s)).collect(),
            }
        })
        .collect();
    Chart {
        title: format!("{env}: return per agent, mean +- std over seeds"),
        x_label: "env steps".into(),
        y_label: "episode return per agent".into(),
        y_include: Vec::new(),
        series,
    }
}

/// The share of inter-event times of each length in the groups' final evaluations.
fn gaps_chart(env: &str, groups: &[&Group]) -> Chart {
    let series = groups
        .iter()
        .map(|group| {
            let mut counts: Vec<u64> = Vec::new();
            for run in &group.runs {
                let h = &run.summary.inter_event_histogram;
                if counts.len() < h.len() {
                    counts.resize(h.len(), 0);
                }
                for (c, n) in counts.iter_mut().zip(h) {
                    *c += n;
                }
            }
            let total = counts.iter().sum::<u64>().max(1) as f64;
            let min = counts.iter().position(|&c| c > 0).map_or(0, |k| k + 1);
            Series {
                label: format!("{} (min {min})", group.label),
                points: counts
                    .iter()
                    .enumerate()
                    .filter(|(_, c)| **c > 0)
                    .map(|(k, &c)| ((k + 1) as f64, c as f64 / total))
                    .collect(),
                markers: true,
                band: Vec::new(),
            }
        })
        .collect();
    Chart {
        title: format!("{env}: inter-event times in the final evaluations"),
        x_label: "steps between an agent's events".into(),
        y_label: "share of inter-event times".into(),
        y_include: Vec::new(),
        series,
    }
}

/// A group label `variant/key=value` with one numeric key: `(variant, key, value)`.
fn swept(label: &str) -> Option<(&str, &str, f64)> {
    let (variant, point) = label.rsplit_once('/')?;
    let (key, value) = point.split_once('=')?;
    if value.contains('=') {
        return None;
    }
    Some((variant, key, value.parse().ok()?))
}

/// What the table shows, per group: the figures drawn against a swept key.
const AGAINST: [(&str, &str); 4] = [
    ("return", "episode return per agent"),
    ("trigger_rate", "trigger rate (events / agent-step)"),
    ("messages", "messages per agent-step"),
    ("env_steps_per_s", "training env steps/s"),
];

/// For every key that groups of one variant sweep over two or more values (the group labels
/// `variant/key=value`: `n_agents=6`, `comm_radius=0.5`), the table's return, trigger rate,
/// messages per agent-step and training speed against the key, one line per variant, mean
/// +- one standard deviation over seeds.
fn against_charts(env: &str, groups: &[&Group]) -> Vec<(String, &'static str, Chart)> {
    let mut keys: Vec<&str> = Vec::new();
    for group in groups {
        if let Some((_, key, _)) = swept(&group.label)
            && !keys.contains(&key)
        {
            keys.push(key);
        }
    }
    let mut charts = Vec::new();
    for key in keys {
        // Per variant, its groups on this key in the order of the key's values.
        let mut variants: Vec<(&str, Vec<(f64, &Group)>)> = Vec::new();
        for group in groups {
            let Some((variant, k, value)) = swept(&group.label) else {
                continue;
            };
            if k != key {
                continue;
            }
            match variants.iter_mut().find(|(v, _)| *v == variant) {
                Some((_, points)) => points.push((value, group)),
                None => variants.push((variant, vec![(value, group)])),
            }
        }
        if variants.iter().all(|(_, points)| points.len() < 2) {
            continue;
        }
        for (metric, y_label) in AGAINST {
            let series = variants
                .iter_mut()
                .map(|(variant, points)| {
                    points.sort_by(|a, b| a.0.total_cmp(&b.0));
                    let stats: Vec<(f64, (f64, f64))> = points
                        .iter()
                        .map(|(x, group)| {
                            let values: Vec<f64> =
                                group.runs.iter().map(|r| figure_of(metric, r)).collect();
                            (*x, mean_std(&values))
                        })
                        .collect();
                    Series {
                        label: variant.to_string(),
                        points: stats.iter().map(|(x, (m, _))| (*x, *m)).collect(),
                        markers: stats.len() == 1,
                        band: stats
                            .iter()
                            .map(|(x, (m, sd))| (*x, m - sd, m + sd))
                            .collect(),
                    }
                })
                .collect();
            charts.push((
                key.to_string(),
                metric,
                Chart {
                    title: format!("{env}: {y_label} against {key}"),
                    x_label: key.to_string(),
                    y_label: y_label.into(),
                    y_include: if metric == "return" {
                        Vec::new()
                    } else {
                        vec![0.0]
                    },
                    series,
                },
            ));
        }
    }
    charts
}

/// A training count of a run per agent-step.
fn per_agent_step(run: &Run, count: u64) -> f64 {
    let agent_steps = run.summary.env_steps as f64 * run.config.env.spec().n_agents as f64;
    count as f64 / agent_steps.max(1.0)
}

/// One of [`AGAINST`]'s figures of a run.
fn figure_of(metric: &str, run: &Run) -> f64 {
    match metric {
        "return" => run.summary.eval_return_mean,
        "trigger_rate" => run.summary.eval_trigger_rate,
        "messages" => per_agent_step(run, run.summary.messages),
        "env_steps_per_s" => run.summary.env_steps_per_s,
        other => unreachable!("no figure {other}"),
    }
}

/// Each group's mean return against its mean trigger rate.
fn tradeoff_chart(env: &str, groups: &[&Group]) -> Chart {
    let mut series: Vec<Series> = groups
        .iter()
        .map(|group| {
            let rate = mean_std(
                &group
                    .runs
                    .iter()
                    .map(|r| r.summary.eval_trigger_rate)
                    .collect::<Vec<_>>(),
            );
            let ret = mean_std(
                &group
                    .runs
                    .iter()
                    .map(|r| r.summary.eval_return_mean)
                    .collect::<Vec<_>>(),
            );
            Series {
                label: group.label.clone(),
                points: vec![(rate.0, ret.0)],
                markers: true,
                band: Vec::new(),
            }
        })
        .collect();
    // The groups that no other beats on both axes, joined by a line from the lowest rate up.
    let points: Vec<(f64, f64)> = series.iter().map(|s| s.points[0]).collect();
    series.push(crate::sweep::front_series(&points));
    Chart {
        title: format!("{env}: return against trigger rate (group means)"),
        x_label: "trigger rate (events / agent-step)".into(),
        y_label: "episode return per agent".into(),
        y_include: Vec::new(),
        series,
    }
}

/// One evaluation episode's events: agent `i`'s decisions as markers at height `i + 1`, and the
/// team's share of agents deciding, averaged over the last steps, as a line under them.
fn events_chart(env: &str, label: &str, run: &Run, episode: &TraceEpisode) -> Chart {
    let n = episode.event.first().map_or(0, Vec::len);
    let mut series: Vec<Series> = (0..n)
        .map(|agent| Series {
            label: format!("agent {agent} events (at height {})", agent + 1),
            points: episode
                .event
                .iter()
                .enumerate()
                .filter(|(_, e)| e[agent] != 0)
                .map(|(t, _)| (t as f64, (agent + 1) as f64))
                .collect(),
            markers: true,
            band: Vec::new(),
        })
        .collect();
    let share: Vec<f64> = episode
        .event
        .iter()
        .map(|e| e.iter().map(|&v| f64::from(v)).sum::<f64>() / n.max(1) as f64)
        .collect();
    series.push(Series {
        label: format!("share of agents deciding, moving average of {MOVING_AVERAGE} steps"),
        points: (0..share.len())
            .map(|t| {
                let from = (t + 1).saturating_sub(MOVING_AVERAGE);
                let window = &share[from..=t];
                (t as f64, window.iter().sum::<f64>() / window.len() as f64)
            })
            .collect(),
        markers: false,
        band: Vec::new(),
    });
    Chart {
        title: format!(
            "{env} {label}: events of one evaluation episode (seed {})",
            run.summary.seed
        ),
        x_label: "step".into(),
        y_label: "agent (markers) / share deciding (line)".into(),
        // The share runs from 0 to 1: its axis starts at 0 even when every agent decides.
        y_include: vec![0.0],
        series,
    }
}

/// The integrators' states x_i(t) over one evaluation episode.
fn states_chart(env: &str, label: &str, episode: &TraceEpisode) -> Chart {
    let n = episode.x.first().map_or(0, Vec::len);
    let series = (0..n)
        .map(|agent| Series {
            label: format!("x_{agent}"),
            points: episode
                .x
                .iter()
                .enumerate()
                .map(|(t, x)| (t as f64, x[agent]))
                .collect(),
            markers: false,
            band: Vec::new(),
        })
        .collect();
    Chart {
        title: format!("{env} {label}: states of one evaluation episode"),
        x_label: "step".into(),
        y_label: "x_i".into(),
        y_include: Vec::new(),
        series,
    }
}

/// V = x_0^2 of the first agent over the same episode: its decay is the stability the
/// event-triggered policy keeps.
fn lyapunov_chart(env: &str, label: &str, episode: &TraceEpisode) -> Chart {
    Chart {
        title: format!("{env} {label}: V = x_0^2 of agent 0"),
        x_label: "step".into(),
        y_label: "V".into(),
        y_include: Vec::new(),
        series: vec![Series {
            label: "V = x_0^2".into(),
            points: episode
                .x
                .iter()
                .enumerate()
                .map(|(t, x)| (t as f64, x[0] * x[0]))
                .collect(),
            markers: false,
            band: Vec::new(),
        }],
    }
}

/// The index as a page for a browser: headings, paragraphs, the table and the figures.
fn to_html(markdown: &str) -> String {
    let escape = |s: &str| {
        s.replace('&', "&amp;")
            .replace('<', "&lt;")
            .replace('>', "&gt;")
    };
    let inline = |s: &str| {
        let mut out = String::new();
        for (k, part) in escape(s).split('`').enumerate() {
            if k % 2 == 1 {
                let _ = write!(out, "<code>{part}</code>");
            } else {
                out.push_str(part);
            }
        }
        out
    };
    let mut html = String::from(
        "<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>etmapg report</title>\
         <style>body{font-family:sans-serif;max-width:1000px;margin:2em auto}\
         table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 6px}\
         img{max-width:100%}</style></head><body>\n",
    );
    let mut in_table = false;
    for line in markdown.lines() {
        if let Some(row) = line.strip_prefix('|') {
            if row.starts_with("---") {
                continue;
            }
            if !in_table {
                html.push_str("<table>\n");
                in_table = true;
            }
            let cells: Vec<String> = row
                .trim_end_matches('|')
                .split('|')
                .map(|c| format!("<td>{}</td>", inline(c.trim())))
                .collect();
            let _ = writeln!(html, "<tr>{}</tr>", cells.join(""));
            continue;
        }
        if in_table {
            html.push_str("</table>\n");
            in_table = false;
        }
        if let Some(h) = line.strip_prefix("## ") {
            let _ = writeln!(html, "<h2>{}</h2>", inline(h));
        } else if let Some(h) = line.strip_prefix("# ") {
            let _ = writeln!(html, "<h1>{}</h1>", inline(h));
        } else if let Some(image) = line.strip_prefix("![") {
            if let Some((alt, rest)) = image.split_once("](") {
                let src = rest.trim_end_matches(')');
                let _ = writeln!(
                    html,
                    "<p><img src=\"{}\" alt=\"{}\"></p>",
                    escape(src),
                    escape(alt)
                );
            }
        } else if !line.is_empty() {
            let _ = writeln!(html, "<p>{}</p>", inline(line));
        }
    }
    if in_table {
        html.push_str("</table>\n");
    }
    html.push_str("</body></html>\n");
    html
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::{Quiet, train};

    /// A finished run of `single_integrator` with only the summary figures the charts read.
    fn run_with(ret: f64, rate: f64, messages: u64) -> Run {
        let summary = format!(
            r#"{{"env":"single_integrator","algo":"ippo","trigger_mode":"attention","seed":0,
            "eval_episodes":8,"eval_return_mean":{ret},"eval_return_std":0.5,"eval_return_se":0.1,
            "eval_penalised_return_mean":{ret},"eval_trigger_rate":{rate},"inter_event_mean":2.0,
            "inter_event_min":1.0,"inter_event_max":5.0,"inter_event_histogram":[1],
            "env_steps":1000,"updates":1,"policy_calls":10,"act_requests":10,
            "messages":{messages},"bytes_up":80,"bytes_down":80,"wall_s":0.5,
            "env_steps_per_s":2000.0}}"#
        );
        Run {
            config: ExperimentConfig::load("[env]\nname = \"single_integrator\"\n", &[])
                .expect("config"),
            summary: serde_json::from_str(&summary).expect("summary"),
            rows: Vec::new(),
            trace: None,
        }
    }

    #[test]
    fn a_swept_key_gets_the_tables_figures_against_it_per_variant() {
        assert_eq!(
            swept("aet_ippo/comm_radius=0.5"),
            Some(("aet_ippo", "comm_radius", 0.5))
        );
        assert_eq!(swept("ippo/lr=0.002_penalty=0.08"), None, "two keys");
        assert_eq!(swept("ippo/default"), None);
        let group = |label: &str, runs: Vec<Run>| Group {
            label: label.into(),
            runs,
        };
        // Given out of order: 1.0 before 0.5; two seeds at 0.5.
        let groups = [
            group("aet/r=1.0", vec![run_with(-5.0, 0.4, 6000)]),
            group(
                "aet/r=0.5",
                vec![run_with(-7.0, 0.2, 1000), run_with(-9.0, 0.4, 3000)],
            ),
            group("ippo/default", vec![run_with(-4.0, 1.0, 0)]),
        ];
        let refs: Vec<&Group> = groups.iter().collect();
        let charts = against_charts("single_integrator", &refs);
        let names: Vec<(&str, &str)> = charts.iter().map(|(k, m, _)| (k.as_str(), *m)).collect();
        assert_eq!(
            names,
            [
                ("r", "return"),
                ("r", "trigger_rate"),
                ("r", "messages"),
                ("r", "env_steps_per_s")
            ]
        );
        // One line, for the one variant that sweeps r; the mean and its band over seeds.
        let ret = &charts[0].2.series;
        assert_eq!(ret.len(), 1);
        assert_eq!(ret[0].label, "aet");
        assert_eq!(ret[0].points, [(0.5, -8.0), (1.0, -5.0)]);
        let sd = std::f64::consts::SQRT_2;
        assert_eq!(ret[0].band[0], (0.5, -8.0 - sd, -8.0 + sd));
        // 1000 env steps of 2 agents: 1000 and 3000 messages are 0.5 and 1.5 per agent-step.
        assert_eq!(charts[2].2.series[0].points, [(0.5, 1.0), (1.0, 3.0)]);
    }

    #[test]
    fn a_report_of_two_seeds_has_their_table_row_and_the_events_of_their_trace() {
        let base_tmp = tempfile::tempdir().expect("a temporary directory");
        let base = base_tmp.path().to_path_buf();
        let mut dirs = Vec::new();
        for seed in [0, 1] {
            let config = ExperimentConfig::load(
                "[env]\nname = \"single_integrator\"\n",
                &[
                    "train.num_envs=4".into(),
                    "train.rollout_len=32".into(),
                    "train.total_env_steps=1024".into(),
                    "train.eval_episodes=4".into(),
                    format!("train.seed={seed}"),
                ],
            )
            .expect("config");
            let dir = base
                .join("et_ippo")
                .join("default")
                .join(format!("seed{seed}"));
            train(&config, &dir, &mut Quiet).expect("training");
            dirs.push(dir);
        }
        let out = base.join("report");
        let written = report(&dirs, &out).expect("report");
        let index = std::fs::read_to_string(out.join("index.md")).expect("index.md");

        // The table's return: the mean of the two summaries, worked out here.
        let returns: Vec<f64> = dirs
            .iter()
            .map(|d| {
                let s: serde_json::Value =
                    serde_json::from_slice(&std::fs::read(d.join("summary.json")).unwrap())
                        .unwrap();
                s["eval_return_mean"].as_f64().unwrap()
            })
            .collect();
        let mean = (returns[0] + returns[1]) / 2.0;
        let row = index
            .lines()
            .find(|l| l.starts_with("| `et_ippo/default` |"))
            .expect("a row for the group");
        assert!(
            row.starts_with(&format!("| `et_ippo/default` | 2 | {mean:.3} +- ")),
            "{row}"
        );
        // Its learning health: 8 updates per run, all within the last 10; KL over every row.
        let column = |d: &PathBuf, name: &str| -> Vec<f64> {
            let text = std::fs::read_to_string(d.join("metrics.csv")).unwrap();
            let mut lines = text.lines();
            let at = lines
                .next()
                .unwrap()
                .split(',')
                .position(|c| c == name)
                .unwrap();
            lines
                .map(|l| l.split(',').nth(at).unwrap().parse().unwrap())
                .collect()
        };
        let per_run = |name: &str| -> f64 {
            let means: Vec<f64> = dirs
                .iter()
                .map(|d| {
                    let values = column(d, name);
                    assert_eq!(values.len(), 8);
                    values.iter().sum::<f64>() / 8.0
                })
                .collect();
            (means[0] + means[1]) / 2.0
        };
        let (ev, kl) = (per_run("explained_variance"), per_run("approx_kl"));
        assert!(
            row.contains(&format!("| {ev:.2} +- ")) && row.contains(&format!("| {kl:.4} |")),
            "{row}: EV {ev}, KL {kl}"
        );

        // One event figure for the group, its markers the events of seed 0's first episode.
        let trace: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dirs[0].join("eval_trace.json")).unwrap())
                .unwrap();
        let events: u64 = trace["episodes"][0]["event"]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|step| step.as_array().unwrap())
            .map(|e| e.as_u64().unwrap())
            .sum();
        let svg = std::fs::read_to_string(out.join("single_integrator__events_0.svg")).unwrap();
        assert_eq!(svg.matches("<circle").count() as u64, events);
        // One group: it is its own Pareto front, a line of one point, named in the legend.
        let tradeoff =
            std::fs::read_to_string(out.join("single_integrator__tradeoff.svg")).unwrap();
        assert!(tradeoff.contains(">Pareto front</text>"), "{tradeoff}");
        for name in [
            "return",
            "gaps",
            "tradeoff",
            "events_0",
            "states_0",
            "lyapunov_0",
        ] {
            let file = out.join(format!("single_integrator__{name}.svg"));
            assert!(written.contains(&file), "{} written", file.display());
            assert!(index.contains(&format!("(single_integrator__{name}.svg)")));
        }
        let html = std::fs::read_to_string(out.join("index.html")).unwrap();
        assert_eq!(html.matches("<img ").count(), 6);
        assert!(html.contains("<td><code>et_ippo/default</code></td><td>2</td>"));
    }
}
