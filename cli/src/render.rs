//! `etmapg render RUN --out episode.svg`: one evaluation episode as an animated SVG that plays in
//! a browser (SMIL, no script), one frame per environment step.
//!
//! - The particle tasks: the landmarks, each agent with its trail, a ring that flashes at the
//!   agent's events and, in AET (`attention`), a line from the deciding agent to every other at
//!   each message.
//! - The integrators: the states x_i(t) drawn up to the current step, with a mark at each event.
//!
//! Every animated value is `calcMode="discrete"` with one value per step over the same duration,
//! so frame k of every element shows step k, and a step counter runs beside them.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Context;
use etmapg_learner::plot::{colour, escape};
use etmapg_learner::run::{Deciding, EvalTrace, TRACED_EPISODES, TracedEpisode};

const WIDTH: f64 = 640.0;
/// The drawing area: below the title lines, above the legend.
const TOP: f64 = 80.0;
const AREA_BOTTOM: f64 = 660.0;
const MARGIN: f64 = 40.0;
/// Legend entries per row, and the height of a row.
const LEGEND_PER_ROW: usize = 8;
const LEGEND_ROW: f64 = 18.0;

/// What the picture is of, for its title.
pub struct Caption {
    /// The run, as the user named it.
    pub run: String,
    pub seed: u64,
    pub episode: usize,
}

/// Renders episode `caption.episode` of `trace` as an animated SVG document.
pub fn render(trace: &EvalTrace, caption: &Caption) -> anyhow::Result<String> {
    let episode = trace.episodes.get(caption.episode).with_context(|| {
        format!(
            "episode {} is not in the trace ({} traced)",
            caption.episode,
            trace.episodes.len()
        )
    })?;
    let steps = episode.event.len();
    anyhow::ensure!(steps > 0, "the traced episode has no steps");
    let n = trace.n_agents;
    let events: usize = episode
        .event
        .iter()
        .flatten()
        .map(|&e| usize::from(e))
        .sum();
    let team_return: f64 = episode
        .reward
        .iter()
        .flatten()
        .map(|&r| f64::from(r))
        .sum::<f64>()
        / n.max(1) as f64;
    let frames = Frames::new(steps);
    // The legend: a line for the marks, then the agents, LEGEND_PER_ROW to a row.
    let height = AREA_BOTTOM + LEGEND_ROW * (2 + n.div_ceil(LEGEND_PER_ROW)) as f64 + 8.0;
    let mut svg = String::new();
    let _ = write!(
        svg,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{WIDTH}" height="{height}" viewBox="0 0 {WIDTH} {height}" font-family="sans-serif">"#
    );
    let _ = write!(
        svg,
        r#"<rect width="{WIDTH}" height="{height}" fill="white"/>"#
    );
    let title = format!(
        "{} ({}): evaluation episode {} of {}, seed {}",
        trace.env, trace.trigger_mode, caption.episode, caption.run, caption.seed
    );
    let _ = write!(
        svg,
        r#"<text x="{}" y="26" text-anchor="middle" font-size="{:.1}" font-weight="bold">{}</text>"#,
        WIDTH / 2.0,
        (15.0f64).min((WIDTH - 20.0) / (0.6 * title.chars().count() as f64)),
        escape(&title)
    );
    let subtitle = format!(
        "return {team_return:.3} per agent; {events} decisions in {} agent-steps ({:.1}%)",
        steps * n,
        100.0 * events as f64 / (steps * n).max(1) as f64
    );
    let _ = write!(
        svg,
        r##"<text x="{}" y="48" text-anchor="middle" font-size="12" fill="#333">{}</text>"##,
        WIDTH / 2.0,
        escape(&subtitle)
    );
    if !episode.agent_pos.is_empty() {
        particles(&mut svg, trace, episode, &frames)?;
    } else if !episode.x.is_empty() {
        states(&mut svg, episode, &frames);
    } else if trace.env == "simple_spread" || trace.env == "simple_reference" {
        anyhow::bail!(
            "this trace of {} has no positions: it was written before traces recorded them; \
             render a run directory that has its checkpoint, or train the run again",
            trace.env
        );
    } else {
        anyhow::bail!("{} has no state to draw, only its events", trace.env);
    }
    // The step counter: one text per step, shown in its own frame.
    for t in 0..steps {
        let _ = write!(
            svg,
            r#"<text class="step" x="{}" y="68" text-anchor="middle" font-size="12" opacity="0">step {} of {steps}{}</text>"#,
            WIDTH / 2.0,
            t + 1,
            frames.animate("opacity", |k| if k == t { "1".into() } else { "0".into() })
        );
    }
    svg.push_str("</svg>\n");
    Ok(svg)
}

/// The animation's clock: one frame per step.
struct Frames {
    steps: usize,
    /// Seconds the whole episode takes.
    duration: f64,
}

impl Frames {
    fn new(steps: usize) -> Self {
        // About 10 s an episode, between 0.08 and 0.4 s a step.
        let per_step = (10.0 / steps as f64).clamp(0.08, 0.4);
        Self {
            steps,
            duration: per_step * steps as f64,
        }
    }

    /// An `<animate>` of `attribute` through one value per step, looping.
    fn animate(&self, attribute: &str, value: impl Fn(usize) -> String) -> String {
        let values: Vec<String> = (0..self.steps).map(value).collect();
        format!(
            r#"<animate attributeName="{attribute}" values="{}" dur="{:.3}s" calcMode="discrete" repeatCount="indefinite"/>"#,
            values.join(";"),
            self.duration
        )
    }
}

/// The particle tasks: landmarks, trails, agents, event flashes, AET's messages.
fn particles(
    svg: &mut String,
    trace: &EvalTrace,
    episode: &TracedEpisode,
    frames: &Frames,
) -> anyhow::Result<()> {
    let n = trace.n_agents;
    let positions = &episode.agent_pos;
    anyhow::ensure!(
        positions.iter().all(|p| p.len() == n) && positions.len() == episode.event.len(),
        "the trace's positions do not match its {n} agents and {} steps",
        episode.event.len()
    );
    // One scale for both axes, so that distances look like distances.
    let points = positions.iter().flatten().chain(&episode.landmark_pos);
    let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
    for p in points {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let span = (hi[0] - lo[0]).max(hi[1] - lo[1]).max(0.5) as f64 * 1.1;
    let centre = [(lo[0] + hi[0]) as f64 / 2.0, (lo[1] + hi[1]) as f64 / 2.0];
    let side = (WIDTH - 2.0 * MARGIN).min(AREA_BOTTOM - TOP);
    let scale = side / span;
    let origin = (WIDTH / 2.0, TOP + (AREA_BOTTOM - TOP) / 2.0);
    let pixel = |p: [f32; 2]| {
        (
            origin.0 + (f64::from(p[0]) - centre[0]) * scale,
            // World y grows upwards, SVG's downwards.
            origin.1 - (f64::from(p[1]) - centre[1]) * scale,
        )
    };
    let radius = (0.05 * scale).clamp(4.0, 14.0);
    let _ = write!(
        svg,
        r##"<rect x="{:.1}" y="{:.1}" width="{side:.1}" height="{side:.1}" fill="none" stroke="#ccc"/>"##,
        origin.0 - side / 2.0,
        origin.1 - side / 2.0
    );
    for (l, &landmark) in episode.landmark_pos.iter().enumerate() {
        let (x, y) = pixel(landmark);
        let _ = write!(
            svg,
            r##"<circle class="landmark" cx="{x:.1}" cy="{y:.1}" r="{:.1}" fill="#bbb"/><text x="{x:.1}" y="{:.1}" text-anchor="middle" font-size="10" fill="#666">L{l}</text>"##,
            radius * 0.8,
            y - radius - 3.0
        );
    }
    for agent in 0..n {
        let trail: Vec<String> = positions
            .iter()
            .map(|p| {
                let (x, y) = pixel(p[agent]);
                format!("{x:.1},{y:.1}")
            })
            .collect();
        let _ = write!(
            svg,
            r#"<polyline class="trail" points="{}" fill="none" stroke="{}" stroke-opacity="0.3" stroke-width="1.5"/>"#,
            trail.join(" "),
            colour(agent)
        );
    }
    // AET: each event broadcasts the agent's message to every other agent.
    if trace.trigger_mode == "attention" {
        for (t, step) in episode.event.iter().enumerate() {
            for sender in (0..n).filter(|&i| step[i] != 0) {
                let (x1, y1) = pixel(positions[t][sender]);
                for receiver in (0..n).filter(|&j| j != sender) {
                    let (x2, y2) = pixel(positions[t][receiver]);
                    let _ = write!(
                        svg,
                        r#"<line class="message" x1="{x1:.1}" y1="{y1:.1}" x2="{x2:.1}" y2="{y2:.1}" stroke="{}" stroke-width="1.5" stroke-dasharray="4 3" opacity="0">{}</line>"#,
                        colour(sender),
                        frames.animate("opacity", |k| if k == t {
                            "0.8".into()
                        } else {
                            "0".into()
                        })
                    );
                }
            }
        }
    }
    for (agent, &start) in positions[0].iter().enumerate() {
        let at = |k: usize, axis: usize| {
            let (x, y) = pixel(positions[k][agent]);
            format!("{:.1}", if axis == 0 { x } else { y })
        };
        let (x0, y0) = pixel(start);
        let _ = write!(
            svg,
            r#"<circle class="flash" cx="{x0:.1}" cy="{y0:.1}" r="{:.1}" fill="none" stroke="{}" stroke-width="3" opacity="0">{}{}{}</circle>"#,
            radius * 1.9,
            colour(agent),
            frames.animate("cx", |k| at(k, 0)),
            frames.animate("cy", |k| at(k, 1)),
            frames.animate("opacity", |k| if episode.event[k][agent] != 0 {
                "1".into()
            } else {
                "0".into()
            })
        );
        let _ = write!(
            svg,
            r#"<circle class="agent" cx="{x0:.1}" cy="{y0:.1}" r="{radius:.1}" fill="{}">{}{}</circle>"#,
            colour(agent),
            frames.animate("cx", |k| at(k, 0)),
            frames.animate("cy", |k| at(k, 1))
        );
    }
    legend(
        svg,
        n,
        if trace.trigger_mode == "attention" {
            "ring: the agent decides; dashed line: its message to the others"
        } else {
            "ring: the agent decides (between decisions it holds its action)"
        },
    );
    Ok(())
}

/// The integrators: x_i(t) revealed step by step, a mark at each event.
fn states(svg: &mut String, episode: &TracedEpisode, frames: &Frames) {
    let steps = episode.x.len();
    let n = episode.x.first().map_or(0, Vec::len);
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for &x in episode.x.iter().flatten() {
        lo = lo.min(x);
        hi = hi.max(x);
    }
    let (lo, hi) = (lo.min(0.0), hi.max(0.0));
    let pad = ((hi - lo) * 0.05).max(1e-3);
    let (lo, hi) = (lo - pad, hi + pad);
    let (left, right, top, bottom) = (
        MARGIN + 30.0,
        WIDTH - MARGIN,
        TOP + 10.0,
        AREA_BOTTOM - MARGIN,
    );
    let px = |t: f64| left + (right - left) * t / (steps.max(2) - 1) as f64;
    let py = |x: f64| bottom - (bottom - top) * (x - lo) / (hi - lo);
    let _ = write!(
        svg,
        r##"<rect x="{left}" y="{top}" width="{}" height="{}" fill="none" stroke="#444"/>"##,
        right - left,
        bottom - top
    );
    let _ = write!(
        svg,
        r##"<line x1="{left}" y1="{y:.1}" x2="{right}" y2="{y:.1}" stroke="#999" stroke-dasharray="3 3"/><text x="{:.1}" y="{:.1}" text-anchor="end" font-size="11">0</text>"##,
        left - 6.0,
        py(0.0) + 4.0,
        y = py(0.0)
    );
    for (value, anchor) in [(lo + pad, "end"), (hi - pad, "end")] {
        let _ = write!(
            svg,
            r#"<text x="{:.1}" y="{:.1}" text-anchor="{anchor}" font-size="11">{value:.2}</text>"#,
            left - 6.0,
            py(value) + 4.0
        );
    }
    let _ = write!(
        svg,
        r#"<text x="{:.1}" y="{:.1}" text-anchor="middle" font-size="12">step</text><text x="{left}" y="{:.1}" text-anchor="middle" font-size="11">0</text><text x="{right}" y="{:.1}" text-anchor="middle" font-size="11">{}</text>"#,
        (left + right) / 2.0,
        bottom + 34.0,
        bottom + 16.0,
        bottom + 16.0,
        steps - 1
    );
    let _ = write!(
        svg,
        r#"<text x="18" y="{:.1}" font-size="12" transform="rotate(-90 18 {:.1})" text-anchor="middle">x_i (marks: events)</text>"#,
        (top + bottom) / 2.0,
        (top + bottom) / 2.0
    );
    // What is drawn so far: a clip whose width reaches step k's x in frame k. Its static width
    // shows the whole episode, for a viewer that does not animate.
    let _ = write!(
        svg,
        r#"<clipPath id="so-far"><rect x="{left}" y="{top}" width="{:.1}" height="{}">{}</rect></clipPath><g clip-path="url(#so-far)">"#,
        right - left + 3.0,
        bottom - top,
        frames.animate("width", |k| format!("{:.1}", px(k as f64) - left + 3.0))
    );
    for agent in 0..n {
        let line: Vec<String> = (0..steps)
            .map(|t| format!("{:.1},{:.1}", px(t as f64), py(episode.x[t][agent])))
            .collect();
        let _ = write!(
            svg,
            r#"<polyline class="state" points="{}" fill="none" stroke="{}" stroke-width="2"/>"#,
            line.join(" "),
            colour(agent)
        );
        for t in (0..steps).filter(|&t| episode.event[t][agent] != 0) {
            let _ = write!(
                svg,
                r#"<circle class="event" cx="{:.1}" cy="{:.1}" r="3.5" fill="{}"/>"#,
                px(t as f64),
                py(episode.x[t][agent]),
                colour(agent)
            );
        }
    }
    svg.push_str("</g>");
    let _ = write!(
        svg,
        r##"<line class="now" x1="{right}" y1="{top}" x2="{right}" y2="{bottom}" stroke="#888">{}{}</line>"##,
        frames.animate("x1", |k| format!("{:.1}", px(k as f64))),
        frames.animate("x2", |k| format!("{:.1}", px(k as f64)))
    );
    legend(
        svg,
        n,
        "dot: the agent decides (between decisions it holds its action)",
    );
}

fn legend(svg: &mut String, n: usize, marks: &str) {
    let _ = write!(
        svg,
        r##"<text x="{MARGIN}" y="{:.1}" font-size="11" fill="#555">{}</text>"##,
        AREA_BOTTOM + LEGEND_ROW + 4.0,
        escape(marks)
    );
    for agent in 0..n {
        let x = MARGIN + 70.0 * (agent % LEGEND_PER_ROW) as f64;
        let y = AREA_BOTTOM + LEGEND_ROW * (2 + agent / LEGEND_PER_ROW) as f64;
        let _ = write!(
            svg,
            r#"<rect x="{x}" y="{:.1}" width="12" height="12" fill="{}"/><text x="{:.1}" y="{y:.1}" font-size="12">agent {agent}</text>"#,
            y - 10.0,
            colour(agent),
            x + 16.0
        );
    }
}

/// The trace to draw episode `episode` of, and the seed of its evaluation: evaluated again from
/// the checkpoint of `run` when it has one, else read from its `eval_trace.json`.
pub fn trace_of(run: &Path, episode: usize, seed: Option<u64>) -> anyhow::Result<(EvalTrace, u64)> {
    anyhow::ensure!(
        episode < TRACED_EPISODES,
        "--episode: one of the first {TRACED_EPISODES} evaluation episodes (0 to {}), got {episode}",
        TRACED_EPISODES - 1
    );
    if run.join("checkpoints").join("state.json").exists() {
        // The run's own evaluation (its episode count and, by default, its seed), so that the
        // episodes drawn are those of its final evaluation and of its eval_trace.json.
        let (report, trace) = crate::eval::eval_run(run, None, seed, &[], Deciding::AsTrained)?;
        return Ok((trace, report.seed));
    }
    let path = run.join("eval_trace.json");
    anyhow::ensure!(
        path.exists(),
        "{} has neither a checkpoint nor an eval_trace.json",
        run.display()
    );
    anyhow::ensure!(
        seed.is_none(),
        "--seed needs the run's checkpoint: {} has only its eval_trace.json",
        run.display()
    );
    let text = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
    let trace: EvalTrace =
        serde_json::from_slice(&text).with_context(|| format!("parsing {}", path.display()))?;
    let summary = run.join("summary.json");
    let seed = std::fs::read(&summary)
        .ok()
        .and_then(|text| serde_json::from_slice::<serde_json::Value>(&text).ok())
        .and_then(|s| s["seed"].as_u64())
        .with_context(|| format!("{} has no seed (summary.json)", run.display()))?;
    Ok((trace, seed))
}

/// Writes `svg` to `out`.
pub fn write(out: &Path, svg: &str) -> anyhow::Result<()> {
    std::fs::write(out, svg).with_context(|| format!("writing {}", out.display()))
}
