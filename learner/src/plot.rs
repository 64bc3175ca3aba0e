//! Dependency-free SVG line charts, next to their users: a run's plots (return and trigger rate
//! over environment steps, `run_output`) and the command line's plots, sweep charts and reports.
//! They open in any browser or image viewer.
//!
//! A [`Chart`] holds one or more [`Series`] over a shared x axis; [`Chart::to_svg`] lays out a
//! title, axes with "nice" ticks, grid lines, axis labels, a legend (when there is more than one
//! series) and one `<polyline>` per finite run of each series.
//!
//! Tick rule: the step is the smallest of 1, 2 or 5 × 10^k whose ticks, extended outward to cover
//! the data, number at most 8 (in practice 4 to 8); the axis spans the first to the last tick.
//!
//! Label rule: an axis whose largest tick magnitude reaches 10^9, 10^6 or 10^3 prints its ticks in
//! units of `G`, `M` or `k`, unless that would need more than two decimals; each label has the
//! decimals that the step needs, with trailing zeros dropped (`0`, `2.5M`, `5M`, `1.5k`, `-20.5`,
//! `0.25`).

/// Size of the SVG document in pixels.
const WIDTH: f64 = 720.0;
const HEIGHT: f64 = 420.0;
/// Upper bound on the number of ticks of an axis.
const MAX_TICKS: usize = 8;
/// Estimated advance of one character of 12 px sans-serif text, for layout.
const CHAR_WIDTH: f64 = 7.0;
/// Line colours, cycled through by series index: Tableau 10 without its grey and olive first,
/// then those two and two more, so that twelve series (a sweep's ten groups and its front) get
/// colours of their own.
const PALETTE: [&str; 12] = [
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf",
    "#7f7f7f", "#bcbd22", "#393b79", "#e7969c",
];
/// Text styles: anchored at the start, middle or end, and the title's.
const START: &str = r#"text-anchor="start""#;
const MIDDLE: &str = r#"text-anchor="middle""#;
const END: &str = r#"text-anchor="end""#;
/// The title's font size, unless a long title needs a smaller one to fit the width.
const TITLE_SIZE: f64 = 16.0;
/// Estimated advance of one character of bold text, in units of its font size.
const BOLD_ADVANCE: f64 = 0.62;

/// One line of a chart.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Name shown in the legend.
    pub label: String,
    /// `(x, y)` points in drawing order; a point with a non-finite coordinate breaks the line.
    pub points: Vec<(f64, f64)>,
    /// Draw each point as a marker and no line (a scatter).
    pub markers: bool,
    /// `(x, low, high)`: a shaded band drawn under the line (e.g. +- one standard deviation
    /// over seeds); empty for none.
    pub band: Vec<(f64, f64, f64)>,
}

/// A line chart: one or more series over a shared x axis.
#[derive(Debug, Clone, PartialEq)]
pub struct Chart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    /// Values the y axis reaches at least (e.g. 0 for a share), whatever the data.
    pub y_include: Vec<f64>,
    pub series: Vec<Series>,
}

impl Chart {
    /// The chart as a standalone SVG document (width 720, height 420 px).
    pub fn to_svg(&self) -> String {
        let runs: Vec<Vec<&[(f64, f64)]>> =
            self.series.iter().map(|s| finite_runs(&s.points)).collect();
        let finite = || runs.iter().flatten().flat_map(|run| run.iter());
        let band = || {
            self.series
                .iter()
                .flat_map(|s| s.band.iter())
                .filter(|b| b.0.is_finite() && b.1.is_finite() && b.2.is_finite())
        };
        let x_axis = Axis::new(range(finite().map(|p| p.0)).unwrap_or((0.0, 1.0)));
        let y_axis = Axis::new(
            range(
                finite()
                    .map(|p| p.1)
                    .chain(band().flat_map(|b| [b.1, b.2]))
                    .chain(self.y_include.iter().copied()),
            )
            .unwrap_or((0.0, 1.0)),
        );
        let area = Layout::new(self, &y_axis);
        let (centre_x, centre_y) = area.pixel(0.5, 0.5);

        let mut svg = Svg::new();
        let title = format!(
            r#"text-anchor="middle" font-size="{:.1}" font-weight="bold""#,
            title_size(&self.title)
        );
        svg.text((WIDTH / 2.0, 26.0), &title, &self.title);
        for (&tick, label) in x_axis.ticks.iter().zip(&x_axis.labels) {
            let (x, _) = area.pixel(x_axis.fraction(tick), 0.0);
            svg.grid_line((x, area.top), (x, area.bottom));
            svg.text((x, area.bottom + 18.0), MIDDLE, label);
        }
        for (&tick, label) in y_axis.ticks.iter().zip(&y_axis.labels) {
            let (_, y) = area.pixel(0.0, y_axis.fraction(tick));
            svg.grid_line((area.left, y), (area.right, y));
            svg.text((area.left - 6.0, y + 4.0), END, label);
        }
        svg.push(&format!(
            r##"<rect x="{:.2}" y="{:.2}" width="{:.2}" height="{:.2}" fill="none" stroke="#444"/>"##,
            area.left,
            area.top,
            area.right - area.left,
            area.bottom - area.top
        ));
        for (index, series) in self.series.iter().enumerate() {
            let edge =
                |b: &&(f64, f64, f64), y: f64| area.pixel(x_axis.fraction(b.0), y_axis.fraction(y));
            let finite: Vec<&(f64, f64, f64)> = series
                .band
                .iter()
                .filter(|b| b.0.is_finite() && b.1.is_finite() && b.2.is_finite())
                .collect();
            if finite.len() >= 2 {
                let outline: Vec<String> = finite
                    .iter()
                    .map(|b| edge(b, b.2))
                    .chain(finite.iter().rev().map(|b| edge(b, b.1)))
                    .map(|(x, y)| format!("{x:.2},{y:.2}"))
                    .collect();
                svg.push(&format!(
                    r#"<polygon points="{}" fill="{}" fill-opacity="0.18" stroke="none"/>"#,
                    outline.join(" "),
                    colour(index)
                ));
            }
        }
        for (index, series_runs) in runs.iter().enumerate() {
            for run in series_runs {
                let pixels: Vec<(f64, f64)> = run
                    .iter()
                    .map(|&(x, y)| area.pixel(x_axis.fraction(x), y_axis.fraction(y)))
                    .collect();
                if self.series[index].markers {
                    for &(x, y) in &pixels {
                        svg.marker((x, y), colour(index));
                    }
                } else {
                    svg.run(&pixels, colour(index));
                }
            }
        }
        if finite().next().is_none() {
            let style = r##"text-anchor="middle" fill="#888" font-size="14""##;
            svg.text((centre_x, centre_y), style, "no data");
        }
        svg.text((centre_x, HEIGHT - 14.0), MIDDLE, &self.x_label);
        let rotated = format!(r#"{MIDDLE} transform="rotate(-90 20 {centre_y:.2})""#);
        svg.text((20.0, centre_y), &rotated, &self.y_label);
        for (index, (series, &(x, y))) in self.series.iter().zip(&area.legend).enumerate() {
            svg.push(&format!(
                r#"<rect x="{x:.2}" y="{:.2}" width="14" height="10" fill="{}"/>"#,
                y - 5.0,
                colour(index)
            ));
            svg.text((x + 20.0, y + 4.0), START, &series.label);
        }
        svg.finish()
    }
}

/// The line colour of series number `index`.
pub fn colour(index: usize) -> &'static str {
    PALETTE[index % PALETTE.len()]
}

/// Ticks of one axis, their labels and the value range the axis spans.
struct Axis {
    ticks: Vec<f64>,
    labels: Vec<String>,
    lo: f64,
    hi: f64,
}

impl Axis {
    /// The axis covering the finite data range `(lo, hi)`; an empty range is padded around its
    /// value so that a constant series or a single point sits in the middle of the plot.
    fn new((lo, hi): (f64, f64)) -> Self {
        let (lo, hi) = if hi - lo > 1e-9 * lo.abs().max(hi.abs()) {
            (lo, hi)
        } else {
            let pad = if lo == 0.0 { 1.0 } else { 0.1 * lo.abs() };
            (lo - pad, hi + pad)
        };
        let (ticks, labels) = match nice_step(lo, hi) {
            Some(step) => {
                let ticks = step.ticks(lo, hi);
                let labels = step.labels(&ticks);
                (ticks, labels)
            }
            None => (vec![lo, hi], vec![format!("{lo:e}"), format!("{hi:e}")]),
        };
        let first = ticks.first().map_or(lo, |&t| t.min(lo));
        let last = ticks.last().map_or(hi, |&t| t.max(hi));
        Self {
            ticks,
            labels,
            lo: first,
            hi: last,
        }
    }

    /// Where `value` lies between the ends of the axis, from 0 to 1.
    fn fraction(&self, value: f64) -> f64 {
        (value - self.lo) / (self.hi - self.lo)
    }
}

/// A tick step `mantissa` × 10^`exponent`, with `mantissa` one of 1, 2, 5.
#[derive(Clone, Copy)]
struct Step {
    mantissa: f64,
    exponent: i32,
}

impl Step {
    /// The multiples of the step from the last at or below `lo` to the first at or above `hi`
    /// (with a little slack for rounding).
    fn ticks(self, lo: f64, hi: f64) -> Vec<f64> {
        let size = self.mantissa * 10f64.powi(self.exponent);
        let first = (lo / size + 1e-9).floor();
        let last = (hi / size - 1e-9).ceil();
        (0..=(last - first) as usize)
            .map(|i| (first + i as f64) * size)
            .collect()
    }

    /// Compact labels of `ticks` (see the module documentation for the rule).
    fn labels(self, ticks: &[f64]) -> Vec<String> {
        let largest = ticks.iter().fold(0.0f64, |m, t| m.max(t.abs()));
        let (power, suffix) = [(9, "G"), (6, "M"), (3, "k")]
            .into_iter()
            .find(|&(power, _)| largest >= 10f64.powi(power) && self.exponent >= power - 2)
            .unwrap_or((0, ""));
        let decimals = (power - self.exponent).max(0) as usize;
        let label = |tick: f64| {
            let mut label = format!("{:.*}", decimals, tick / 10f64.powi(power));
            if label.contains('.') {
                label.truncate(label.trim_end_matches('0').trim_end_matches('.').len());
            }
            match label.as_str() {
                "0" | "-0" => "0".to_string(),
                _ => label + suffix,
            }
        };
        ticks.iter().map(|&tick| label(tick)).collect()
    }
}

/// The smallest 1-2-5 step whose ticks covering `lo..hi` number at most [`MAX_TICKS`], or `None`
/// when the range is too wide for `f64` arithmetic.
fn nice_step(lo: f64, hi: f64) -> Option<Step> {
    let magnitude = (hi - lo).log10().floor();
    if !magnitude.is_finite() {
        return None;
    }
    // A step of a tenth of the span's magnitude gives more than 10 ticks and ten times it at most
    // 3, so the answer lies in between.
    let magnitude = magnitude as i32;
    (magnitude - 1..=magnitude + 1)
        .flat_map(|exponent| [1.0, 2.0, 5.0].map(|mantissa| Step { mantissa, exponent }))
        .find(|step| (2..=MAX_TICKS).contains(&step.ticks(lo, hi).len()))
}

/// Pixel geometry of a chart: the plot area and the position of each legend entry.
struct Layout {
    left: f64,
    right: f64,
    top: f64,
    bottom: f64,
    /// Left edge and vertical centre of each series' legend swatch; empty for a single series.
    legend: Vec<(f64, f64)>,
}

impl Layout {
    /// Room on the left for the y label and the widest y tick label, on top for the title and the
    /// legend, at the bottom for the x tick labels and the x label.
    fn new(chart: &Chart, y_axis: &Axis) -> Self {
        let widest = y_axis
            .labels
            .iter()
            .map(|l| text_width(l))
            .fold(0.0, f64::max);
        let left = (36.0 + widest).max(56.0);
        let right = WIDTH - 24.0;
        let mut legend = Vec::new();
        let mut top = 40.0;
        if chart.series.len() > 1 {
            // Entries flow left to right in rows under the title, wrapping at the plot's width.
            let (mut x, mut y) = (left, 48.0);
            for series in &chart.series {
                let width = 20.0 + text_width(&series.label) + 18.0;
                if x > left && x + width > right {
                    (x, y) = (left, y + 18.0);
                }
                legend.push((x, y));
                x += width;
            }
            top = y + 18.0;
        }
        let bottom = HEIGHT - 56.0;
        Self {
            left,
            right,
            top,
            bottom,
            legend,
        }
    }

    /// The pixel at fractions `(fx, fy)` of the plot area's width and height, y growing upward.
    fn pixel(&self, fx: f64, fy: f64) -> (f64, f64) {
        (
            self.left + fx * (self.right - self.left),
            self.bottom - fy * (self.bottom - self.top),
        )
    }
}

/// The title's font size: [`TITLE_SIZE`], or less for a title that would not fit inside the
/// chart's width with a margin of 12 px each side (never below 9 px).
fn title_size(title: &str) -> f64 {
    let chars = title.chars().count().max(1) as f64;
    TITLE_SIZE
        .min((WIDTH - 24.0) / (BOLD_ADVANCE * chars))
        .max(9.0)
}

/// Estimated width in pixels of `s` in the 12 px font.
fn text_width(s: &str) -> f64 {
    s.chars().count() as f64 * CHAR_WIDTH
}

/// The maximal runs of consecutive points with both coordinates finite.
fn finite_runs(points: &[(f64, f64)]) -> Vec<&[(f64, f64)]> {
    points
        .split(|(x, y)| !(x.is_finite() && y.is_finite()))
        .filter(|run| !run.is_empty())
        .collect()
}

/// The smallest and largest of `values`, or `None` when there are none.
fn range(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    values.fold(None, |acc, v| match acc {
        None => Some((v, v)),
        Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
    })
}

/// An SVG document being written, one element a line.
struct Svg(String);

impl Svg {
    /// The document's opening: XML declaration, root element and a white background.
    fn new() -> Self {
        let mut svg = Self(String::new());
        svg.push(r#"<?xml version="1.0" encoding="UTF-8"?>"#);
        svg.push(&format!(
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{WIDTH}" height="{HEIGHT}" viewBox="0 0 {WIDTH} {HEIGHT}" font-family="sans-serif" font-size="12">"#
        ));
        svg.push(r#"<rect width="100%" height="100%" fill="white"/>"#);
        svg
    }

    /// Appends one element (or closing tag) on its own line.
    fn push(&mut self, element: &str) {
        self.0.push_str(element);
        self.0.push('\n');
    }

    /// Closes the root element and returns the document.
    fn finish(mut self) -> String {
        self.push("</svg>");
        self.0
    }

    /// A light grid line.
    fn grid_line(&mut self, (x1, y1): (f64, f64), (x2, y2): (f64, f64)) {
        self.push(&format!(
            r##"<line x1="{x1:.2}" y1="{y1:.2}" x2="{x2:.2}" y2="{y2:.2}" stroke="#ddd"/>"##
        ));
    }

    /// A text element at `(x, y)` with attributes `attrs` (valid XML) and escaped `content`.
    fn text(&mut self, (x, y): (f64, f64), attrs: &str, content: &str) {
        let content = escape(content);
        self.push(&format!(
            r#"<text x="{x:.2}" y="{y:.2}" {attrs}>{content}</text>"#
        ));
    }

    /// One run of a series in pixels: a polyline, or a dot for a lone point (which a polyline
    /// would not show).
    /// A hollow circle: markers of several series stay visible where they overlap.
    fn marker(&mut self, (x, y): (f64, f64), colour: &str) {
        self.push(&format!(
            r#"<circle cx="{x:.2}" cy="{y:.2}" r="4.5" fill="none" stroke="{colour}" stroke-width="2"/>"#
        ));
    }

    fn run(&mut self, pixels: &[(f64, f64)], colour: &str) {
        if let [(x, y)] = pixels {
            self.push(&format!(
                r#"<circle cx="{x:.2}" cy="{y:.2}" r="3" fill="{colour}"/>"#
            ));
            return;
        }
        let points: Vec<String> = pixels
            .iter()
            .map(|(x, y)| format!("{x:.2},{y:.2}"))
            .collect();
        self.push(&format!(
            r#"<polyline points="{}" fill="none" stroke="{colour}" stroke-width="1.8" stroke-linejoin="round"/>"#,
            points.join(" ")
        ));
    }
}

/// `s` made safe for XML text and attribute values: the five special characters become entities
/// and the control characters that XML 1.0 forbids (below U+0020 except tab, newline and carriage
/// return) are dropped.
pub fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            '\t' | '\n' | '\r' => out.push(c),
            '\0'..='\x1f' => {}
            c => out.push(c),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn series(label: &str, points: &[(f64, f64)]) -> Series {
        Series {
            label: label.to_string(),
            points: points.to_vec(),
            markers: false,
            band: Vec::new(),
        }
    }

    fn chart(series: Vec<Series>) -> Chart {
        Chart {
            title: "Return".to_string(),
            x_label: "environment steps".to_string(),
            y_label: "mean return".to_string(),
            y_include: Vec::new(),
            series,
        }
    }

    fn assert_close(actual: &[f64], expected: &[f64]) {
        assert_eq!(actual.len(), expected.len(), "{actual:?} vs {expected:?}");
        for (a, e) in actual.iter().zip(expected) {
            assert!(
                (a - e).abs() <= 1e-9 * e.abs().max(1.0),
                "{actual:?} vs {expected:?}"
            );
        }
    }

    /// The points of every `<polyline>` of `svg`, in pixels.
    fn polylines(svg: &str) -> Vec<Vec<(f64, f64)>> {
        svg.split("<polyline points=\"")
            .skip(1)
            .map(|rest| {
                let end = rest.find('"').expect("points attribute is terminated");
                rest[..end]
                    .split_whitespace()
                    .map(|pair| {
                        let (x, y) = pair.split_once(',').expect("point is x,y");
                        (
                            x.parse().expect("x is a number"),
                            y.parse().expect("y is a number"),
                        )
                    })
                    .collect()
            })
            .collect()
    }

    /// Text or an attribute value: no `<`, and `&` only as one of the five predefined entities.
    fn check_text(text: &str) -> Result<(), String> {
        if text.contains('<') {
            return Err(format!("unescaped < in {text:?}"));
        }
        for (i, _) in text.match_indices('&') {
            let entities = ["&amp;", "&lt;", "&gt;", "&quot;", "&apos;"];
            if !entities.iter().any(|e| text[i..].starts_with(e)) {
                return Err(format!("bare & in {text:?}"));
            }
        }
        Ok(())
    }

    fn is_name(s: &str) -> bool {
        s.starts_with(|c: char| c.is_ascii_alphabetic() || c == '_')
            && s.chars()
                .all(|c| c.is_ascii_alphanumeric() || "_-.:".contains(c))
    }

    /// A small well-formedness check covering what this module emits: an optional XML declaration,
    /// then exactly one root element; tags properly nested and closed; attributes `name="value"`
    /// separated by whitespace; escaped text and values.
    fn check_well_formed(doc: &str) -> Result<(), String> {
        let mut rest = doc.trim_start();
        if let Some(after) = rest.strip_prefix("<?xml") {
            let end = after.find("?>").ok_or("unterminated XML declaration")?;
            rest = &after[end + 2..];
        }
        let mut open: Vec<&str> = Vec::new();
        let mut roots = 0;
        loop {
            let (text, tag) = match rest.find('<') {
                Some(i) => (&rest[..i], Some(&rest[i + 1..])),
                None => (rest, None),
            };
            check_text(text)?;
            if open.is_empty() && !text.trim().is_empty() {
                return Err(format!("text outside the root element: {text:?}"));
            }
            let Some(tag) = tag else { break };
            if let Some(tag) = tag.strip_prefix('/') {
                let end = tag.find('>').ok_or("unterminated closing tag")?;
                let name = tag[..end].trim_end();
                match open.pop() {
                    Some(expected) if expected == name => {}
                    other => return Err(format!("</{name}> closes {other:?}")),
                }
                rest = &tag[end + 1..];
                continue;
            }
            if open.is_empty() {
                roots += 1;
            }
            let name_end = tag
                .find(|c: char| c.is_whitespace() || c == '/' || c == '>')
                .ok_or("unterminated tag")?;
            let name = &tag[..name_end];
            if !is_name(name) {
                return Err(format!("bad element name {name:?}"));
            }
            let mut attrs = &tag[name_end..];
            loop {
                let trimmed = attrs.trim_start();
                if let Some(after) = trimmed.strip_prefix("/>") {
                    rest = after;
                    break;
                }
                if let Some(after) = trimmed.strip_prefix('>') {
                    open.push(name);
                    rest = after;
                    break;
                }
                if trimmed.len() == attrs.len() {
                    return Err(format!("attribute not separated by whitespace in <{name}>"));
                }
                let eq = trimmed.find('=').ok_or("attribute without a value")?;
                if !is_name(&trimmed[..eq]) {
                    return Err(format!("bad attribute name {:?}", &trimmed[..eq]));
                }
                let value = trimmed[eq + 1..]
                    .strip_prefix('"')
                    .ok_or("unquoted attribute value")?;
                let end = value.find('"').ok_or("unterminated attribute value")?;
                check_text(&value[..end])?;
                attrs = &value[end + 1..];
            }
        }
        match (open.last(), roots) {
            (Some(name), _) => Err(format!("<{name}> is never closed")),
            (None, 1) => Ok(()),
            (None, n) => Err(format!("{n} root elements")),
        }
    }

    #[test]
    fn ticks_of_ten_million_env_steps() {
        // Span 1e7: step 1M gives 11 ticks, too many; 2M gives 0, 2M, ..., 10M.
        let axis = Axis::new((0.0, 10_000_000.0));
        assert_close(&axis.ticks, &[0.0, 2e6, 4e6, 6e6, 8e6, 1e7]);
        assert_eq!(axis.labels, ["0", "2M", "4M", "6M", "8M", "10M"]);
        assert_eq!((axis.lo, axis.hi), (0.0, 1e7));
    }

    #[test]
    fn ticks_of_negative_returns() {
        // Step 1 covers -27..-19 with 9 ticks, too many; step 2 covers -28..-18 with 6.
        let axis = Axis::new((-26.1, -19.8));
        assert_close(&axis.ticks, &[-28.0, -26.0, -24.0, -22.0, -20.0, -18.0]);
        assert_eq!(axis.labels, ["-28", "-26", "-24", "-22", "-20", "-18"]);
    }

    #[test]
    fn ticks_of_unit_interval() {
        // Step 0.1 gives 11 ticks; 0.2 gives 6, and 3 x 0.2 must print as 0.6.
        let axis = Axis::new((0.0, 1.0));
        assert_close(&axis.ticks, &[0.0, 0.2, 0.4, 0.6, 0.8, 1.0]);
        assert_eq!(axis.labels, ["0", "0.2", "0.4", "0.6", "0.8", "1"]);
    }

    #[test]
    fn ticks_of_thousands_and_fractions() {
        // Steps 100 and 200 give 16 and 9 ticks; 500 gives 4, labelled in thousands.
        let axis = Axis::new((0.0, 1500.0));
        assert_close(&axis.ticks, &[0.0, 500.0, 1000.0, 1500.0]);
        assert_eq!(axis.labels, ["0", "0.5k", "1k", "1.5k"]);
        // Span 0.7: step 0.1 gives 0.1..0.8 (8 ticks), two-decimal steps give too many.
        let axis = Axis::new((0.12, 0.75));
        assert_eq!(
            axis.labels,
            ["0.1", "0.2", "0.3", "0.4", "0.5", "0.6", "0.7", "0.8"]
        );
        // Steps too fine for a suffix keep plain numbers.
        let axis = Axis::new((1000.0, 1000.5));
        assert_eq!(
            axis.labels,
            ["1000", "1000.1", "1000.2", "1000.3", "1000.4", "1000.5"]
        );
    }

    #[test]
    fn empty_ranges_are_padded() {
        // 5 is padded by 10 % to 4.5..5.5: step 0.1 gives 11 ticks, 0.2 gives 4.4..5.6.
        let axis = Axis::new((5.0, 5.0));
        assert_close(&axis.ticks, &[4.4, 4.6, 4.8, 5.0, 5.2, 5.4, 5.6]);
        assert!((axis.fraction(5.0) - 0.5).abs() < 1e-9);
        // 0 is padded by 1 to -1..1: steps 0.1 and 0.2 give 21 and 11 ticks, 0.5 gives 5.
        let axis = Axis::new((0.0, 0.0));
        assert_eq!(axis.labels, ["-1", "-0.5", "0", "0.5", "1"]);
    }

    #[test]
    fn the_y_axis_reaches_the_values_it_must_include() {
        // Every point at 1 or 2 (an episode in which every agent decides): without the floor the
        // axis would be 1..2 and the share line at 1 would lie on agent 0's markers at the
        // bottom; with 0 included it runs 0..2 and the line at y = 1 is halfway up the plot area.
        let mut c = chart(vec![
            series("share", &[(0.0, 1.0), (10.0, 1.0)]),
            series("agent 1", &[(0.0, 2.0), (10.0, 2.0)]),
        ]);
        let area = |svg: &str| -> (f64, f64) {
            let rect = &svg[svg.find("<rect x=").expect("the plot area")..];
            let attr = |name: &str| -> f64 {
                let at = rect.find(&format!(" {name}=\"")).expect("attribute") + name.len() + 3;
                rect[at..at + rect[at..].find('"').expect("quote")]
                    .parse()
                    .expect("number")
            };
            (attr("y"), attr("height"))
        };
        let svg = c.to_svg();
        let (top, height) = area(&svg);
        assert_eq!(
            polylines(&svg)[0][0].1,
            top + height,
            "without a floor, 1 is the bottom"
        );
        c.y_include = vec![0.0];
        let svg = c.to_svg();
        let (top, height) = area(&svg);
        let line = &polylines(&svg)[0];
        assert!((line[0].1 - (top + height / 2.0)).abs() < 1e-9, "{line:?}");
        assert!(svg.contains(">0</text>"), "a 0 tick");
    }

    #[test]
    fn polyline_spans_plot_area_corners() {
        let svg = chart(vec![series("a", &[(0.0, 0.0), (10.0, 1.0)])]).to_svg();
        let lines = polylines(&svg);
        assert_eq!(lines.len(), 1);
        // Both axes' ticks end exactly at the data (0..10 by 2, 0..1 by 0.2). The widest y label
        // ("0.2") is 3 x 7 px, so the plot area's left edge is max(36 + 21, 56) = 57; the right edge
        // is 720 - 24 = 696, the top 40 (no legend) and the bottom 420 - 56 = 364.
        assert_eq!(lines[0], [(57.0, 364.0), (696.0, 40.0)]);
        assert!(svg.contains("<rect x=\"57.00\" y=\"40.00\" width=\"639.00\" height=\"324.00\""));
    }

    #[test]
    fn a_title_too_long_for_the_width_is_set_smaller_to_fit() {
        let mut c = chart(vec![series("a", &[(0.0, 1.0), (1.0, 2.0)])]);
        c.title = "Return".to_string();
        assert!(
            c.to_svg()
                .contains(r#"font-size="16.0" font-weight="bold">Return<"#)
        );
        // 100 characters at 16 px would be 100 x 0.62 x 16 = 992 px, wider than 720: set at
        // (720 - 24) / (0.62 x 100) = 11.2 px, which is 696 px wide.
        c.title = "x".repeat(100);
        assert!(
            c.to_svg()
                .contains(r#"font-size="11.2" font-weight="bold""#)
        );
        // A title can shrink only so far.
        assert_eq!(title_size(&"x".repeat(1000)), 9.0);
    }

    #[test]
    fn labels_are_escaped() {
        let mut c = chart(vec![
            series("a<&>b", &[(0.0, 1.0), (1.0, 2.0)]),
            series("c", &[]),
        ]);
        c.title = "\"quoted\" 'title'".to_string();
        let svg = c.to_svg();
        assert!(svg.contains(">a&lt;&amp;&gt;b</text>"), "{svg}");
        assert!(
            svg.contains(">&quot;quoted&quot; &apos;title&apos;</text>"),
            "{svg}"
        );
        assert!(!svg.contains("a<&>b"));
        check_well_formed(&svg).expect("escaped chart is well formed");
    }

    #[test]
    fn non_finite_point_splits_series() {
        let points = [
            (0.0, 0.0),
            (1.0, 1.0),
            (2.0, f64::NAN),
            (3.0, 3.0),
            (f64::INFINITY, 1.0),
            (4.0, 4.0),
            (5.0, 5.0),
        ];
        let svg = chart(vec![series("a", &points)]).to_svg();
        let lines = polylines(&svg);
        assert_eq!(lines.iter().map(Vec::len).collect::<Vec<_>>(), [2, 2]);
        // The lone point (3, 3) between the two gaps is drawn as a dot.
        assert_eq!(svg.matches("<circle").count(), 1);
    }

    #[test]
    fn chart_without_finite_points_says_no_data() {
        let svg = chart(vec![series("a", &[(f64::NAN, 1.0)]), series("b", &[])]).to_svg();
        assert!(svg.contains(">no data</text>"));
        assert!(polylines(&svg).is_empty());
        check_well_formed(&svg).expect("empty chart is well formed");
    }

    #[test]
    fn output_is_well_formed_xml() {
        let many: Vec<Series> = (0..10)
            .map(|i| {
                series(
                    &format!("seed {i} with a long label"),
                    &[(0.0, i as f64), (1e7, -(i as f64))],
                )
            })
            .collect();
        let charts = [
            chart(vec![]),
            chart(vec![series(
                "constant",
                &[(0.0, -20.5), (5e6, -20.5), (1e7, -20.5)],
            )]),
            chart(vec![series("single", &[(3.0, 7.0)])]),
            chart(many),
        ];
        for c in &charts {
            let svg = c.to_svg();
            check_well_formed(&svg).unwrap_or_else(|e| panic!("{e}:\n{svg}"));
            assert!(!svg.contains("NaN") && !svg.contains("inf"), "{svg}");
        }
    }

    #[test]
    fn well_formedness_checker_rejects_malformed_documents() {
        assert_eq!(
            check_well_formed("<?xml version=\"1.0\"?>\n<a x=\"1\"><b/>t &amp; u</a>\n"),
            Ok(())
        );
        for bad in [
            "<a><b></a></b>",
            "<a>",
            "<a x=1/>",
            "<a x=\"1\"y=\"2\"/>",
            "<a>&</a>",
            "<a/><b/>",
            "x<a/>",
            "<a x=\"<\"/>",
        ] {
            assert!(check_well_formed(bad).is_err(), "{bad} accepted");
        }
    }
}
