//! The metrics row, declared once: the one list of columns below makes the struct, the column
//! names of `metrics.csv` (in order), its writer and readers, access by column name, and the
//! conversions to and from the wire's `MetricsRow` (which must list the same fields, plus `run`:
//! a column added here and not in `proto/etmapg.proto`, or the other way round, does not build).
//!
//! In `metrics.csv` a float that is not finite (NaN: nothing to measure in this update) is an
//! empty field, and an empty field reads as NaN, or 0 for a count.

use std::path::Path;

use anyhow::Context;
use etmapg_proto as proto;
use serde::Serialize;

/// A value of a `metrics.csv` column.
trait Cell: Sized {
    fn write(&self) -> String;
    fn read(field: &str) -> anyhow::Result<Self>;
    fn as_f64(&self) -> f64;
}

impl Cell for u64 {
    fn write(&self) -> String {
        self.to_string()
    }
    fn read(field: &str) -> anyhow::Result<Self> {
        if field.is_empty() {
            Ok(0)
        } else {
            field
                .parse()
                .with_context(|| format!("integer field {field:?}"))
        }
    }
    fn as_f64(&self) -> f64 {
        *self as f64
    }
}

impl Cell for f64 {
    fn write(&self) -> String {
        if self.is_finite() {
            format!("{self}")
        } else {
            String::new()
        }
    }
    fn read(field: &str) -> anyhow::Result<Self> {
        if field.is_empty() {
            Ok(f64::NAN)
        } else {
            field
                .parse()
                .with_context(|| format!("number field {field:?}"))
        }
    }
    fn as_f64(&self) -> f64 {
        *self
    }
}

macro_rules! metrics_row {
    ($( $(#[doc = $doc:literal])* $name:ident: $ty:ty, )*) => {
        /// One row of `metrics.csv`: per-update values (counts are those of the update's
        /// rollout).
        #[derive(Debug, Clone, Default, PartialEq, Serialize)]
        pub struct MetricsRow {
            $( $(#[doc = $doc])* pub $name: $ty, )*
        }

        /// The column names of `metrics.csv`, in order.
        pub const METRICS_COLUMNS: &[&str] = &[$(stringify!($name)),*];

        impl MetricsRow {
            /// The row as CSV fields, in [`METRICS_COLUMNS`] order.
            fn fields(&self) -> Vec<String> {
                vec![$(Cell::write(&self.$name)),*]
            }

            /// The row of `fields`, in [`METRICS_COLUMNS`] order.
            fn from_fields(fields: &[&str]) -> anyhow::Result<Self> {
                let mut fields = fields.iter();
                Ok(Self {
                    $($name: Cell::read(fields.next().copied().unwrap_or(""))
                        .with_context(|| format!("column {}", stringify!($name)))?,)*
                })
            }

            /// The value of `column` as a number; `None` for a name that is not a column.
            pub fn value(&self, column: &str) -> Option<f64> {
                match column {
                    $(stringify!($name) => Some(Cell::as_f64(&self.$name)),)*
                    _ => None,
                }
            }

            /// The row on the wire, as a row of experiment run `run`.
            pub fn to_wire(&self, run: u32) -> proto::MetricsRow {
                proto::MetricsRow { run, $($name: self.$name,)* }
            }

            /// A wire row as a row of `metrics.csv` (its `run` is the file's).
            pub fn from_wire(row: &proto::MetricsRow) -> Self {
                Self { $($name: row.$name,)* }
            }
        }
    };
}

metrics_row! {
    /// Updates done so far, this one included.
    update: u64,
    /// Environment steps so far, summed over instances.
    env_steps: u64,
    /// Mean per-agent environment return of the episodes that ended in this rollout.
    episode_return: f64,
    /// The same with the trigger penalty subtracted.
    penalised_return: f64,
    /// Episodes that ended in this rollout.
    episodes: u64,
    /// Events / agent-steps, forced events included.
    trigger_rate: f64,
    /// Decisions made by the policy server (events).
    policy_calls: u64,
    /// Act requests (actor steps with at least one event).
    act_requests: u64,
    /// AET messages: per event, the agents that hear its sender (all others on the complete
    /// graph, `trigger.comm_graph` otherwise).
    messages: u64,
    /// Payload bytes of the Act requests and of their responses.
    bytes_up: u64,
    bytes_down: u64,
    inter_event_mean: f64,
    inter_event_min: f64,
    inter_event_max: f64,
    policy_loss: f64,
    value_loss: f64,
    action_entropy: f64,
    trigger_entropy: f64,
    approx_kl: f64,
    clipfrac: f64,
    explained_variance: f64,
    /// Norms of the policy's and the critic's gradients before clipping (averaged over the
    /// update's gradient steps).
    grad_norm: f64,
    value_grad_norm: f64,
    lr: f64,
    /// Largest policy-version lag of a decision in the batch.
    policy_lag: u64,
    policy_version: u64,
    /// Training throughput of this update (rollout and update).
    env_steps_per_s: f64,
    /// Wall-clock seconds since the run started.
    wall_s: f64,
}

impl MetricsRow {
    /// Parses a line of `metrics.csv` written by this build (every column, in order).
    pub fn parse(line: &str) -> anyhow::Result<Self> {
        let fields: Vec<&str> = line.split(',').collect();
        anyhow::ensure!(
            fields.len() == METRICS_COLUMNS.len(),
            "{} fields where metrics.csv has {}",
            fields.len(),
            METRICS_COLUMNS.len()
        );
        Self::from_fields(&fields)
    }

    /// The row as a line of `metrics.csv`.
    pub fn line(&self) -> String {
        self.fields().join(",")
    }
}

/// The header line of `metrics.csv`.
pub fn metrics_header() -> String {
    METRICS_COLUMNS.join(",")
}

/// Every row of a `metrics.csv`, read by its header: columns the file lacks (a record written
/// before they existed) read as empty fields, columns it has beyond these are ignored.
pub fn read_metrics(path: &Path) -> anyhow::Result<Vec<MetricsRow>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    parse_metrics(&text).with_context(|| format!("reading {}", path.display()))
}

/// A whole `metrics.csv` of `rows`: the header, then a line per row.
pub fn metrics_csv(rows: &[MetricsRow]) -> String {
    let mut text = metrics_header();
    text.push('\n');
    for row in rows {
        text.push_str(&row.line());
        text.push('\n');
    }
    text
}

/// The rows of a `metrics.csv`'s text, by its header (see [`read_metrics`]).
pub fn parse_metrics(text: &str) -> anyhow::Result<Vec<MetricsRow>> {
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().context("no header")?.split(',').collect();
    let positions: Vec<Option<usize>> = METRICS_COLUMNS
        .iter()
        .map(|name| header.iter().position(|h| h == name))
        .collect();
    let mut rows = Vec::new();
    for (n, line) in lines.enumerate().filter(|(_, l)| !l.is_empty()) {
        let fields: Vec<&str> = line.split(',').collect();
        let ordered: Vec<&str> = positions
            .iter()
            .map(|p| p.and_then(|i| fields.get(i).copied()).unwrap_or(""))
            .collect();
        rows.push(MetricsRow::from_fields(&ordered).with_context(|| format!("line {}", n + 2))?);
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row() -> MetricsRow {
        MetricsRow {
            update: 3,
            env_steps: 6144,
            episode_return: -20.5,
            penalised_return: -21.25,
            episodes: 4,
            trigger_rate: 0.25,
            approx_kl: f64::NAN,
            lr: 2.5e-4,
            wall_s: 1.5,
            ..MetricsRow::default()
        }
    }

    #[test]
    fn a_row_is_written_in_column_order_with_nan_as_an_empty_field() {
        // Written out by hand from the column order of metrics.csv.
        assert_eq!(
            metrics_header(),
            "update,env_steps,episode_return,penalised_return,episodes,trigger_rate,\
             policy_calls,act_requests,messages,bytes_up,bytes_down,inter_event_mean,\
             inter_event_min,inter_event_max,policy_loss,value_loss,action_entropy,\
             trigger_entropy,approx_kl,clipfrac,explained_variance,grad_norm,value_grad_norm,\
             lr,policy_lag,policy_version,env_steps_per_s,wall_s"
        );
        let line = "3,6144,-20.5,-21.25,4,0.25,0,0,0,0,0,0,0,0,0,0,0,0,,0,0,0,0,0.00025,0,0,0,1.5";
        assert_eq!(row().line(), line);
        let back = MetricsRow::parse(line).expect("parse");
        assert!(back.approx_kl.is_nan());
        assert_eq!(back.line(), line);
        assert!(MetricsRow::parse("3,6144").is_err());
    }

    #[test]
    fn a_file_is_read_by_its_header_whatever_its_order_and_missing_columns() {
        let rows =
            parse_metrics("wall_s,update,extra,episode_return\n1.5,3,x,-20.5\n\n").expect("parse");
        assert_eq!(rows.len(), 1);
        let r = &rows[0];
        assert_eq!((r.update, r.episode_return, r.wall_s), (3, -20.5, 1.5));
        // Columns the file lacks: a count reads 0, a measurement NaN.
        assert_eq!(r.env_steps, 0);
        assert!(r.trigger_rate.is_nan());
        let err = parse_metrics("update\n1.5\n").expect_err("not an integer");
        assert!(format!("{err:#}").contains("line 2"), "{err:#}");
    }

    #[test]
    fn columns_are_reached_by_name_and_the_wire_form_carries_every_one() {
        let r = row();
        assert_eq!(r.value("episode_return"), Some(-20.5));
        assert_eq!(r.value("env_steps"), Some(6144.0));
        assert_eq!(r.value("nope"), None);
        let wire = r.to_wire(7);
        assert_eq!((wire.run, wire.update, wire.trigger_rate), (7, 3, 0.25));
        assert_eq!(MetricsRow::from_wire(&wire).line(), r.line());
        assert_eq!(metrics_csv(std::slice::from_ref(&r)).lines().count(), 2);
    }

    #[test]
    fn the_readme_lists_the_columns_in_order() {
        let readme = include_str!("../../README.md");
        let lead = "`metrics.csv`: one row per update, flushed as written: `";
        let start = readme.find(lead).expect("the README's metrics.csv item") + lead.len();
        let list = &readme[start..start + readme[start..].find('`').expect("closing quote")];
        let named: Vec<&str> = list.split(',').map(str::trim).collect();
        assert_eq!(named, METRICS_COLUMNS);
    }
}
