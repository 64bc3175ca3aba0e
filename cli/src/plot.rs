//! `etmapg plot`: one metric of several runs over environment steps, in one SVG chart, from
//! their `metrics.csv` files.

use std::path::Path;

use etmapg_learner::metrics::{METRICS_COLUMNS, read_metrics};
use etmapg_learner::plot::{Chart, Series};

/// The `(env_steps, metric)` points of a run's `metrics.csv`; updates where the metric has no
/// value (an empty field) are skipped.
pub fn read_metric(run: &Path, metric: &str) -> anyhow::Result<Vec<(f64, f64)>> {
    anyhow::ensure!(
        METRICS_COLUMNS.contains(&metric),
        "metrics.csv has no column `{metric}` (its columns: {})",
        METRICS_COLUMNS.join(", ")
    );
    let rows = read_metrics(&run.join("metrics.csv"))?;
    Ok(rows
        .iter()
        .filter_map(|row| {
            let y = row.value(metric)?;
            y.is_finite().then_some((row.env_steps as f64, y))
        })
        .collect())
}

/// A chart of `metric` for every run, each labelled by the last three parts of its path.
pub fn chart(runs: &[&Path], metric: &str, title: &str) -> anyhow::Result<Chart> {
    let series = runs
        .iter()
        .map(|run| {
            // The last three path components (`et_ippo/penalty=0.04/seed0`): enough to tell the
            // runs of a sweep or of results/ apart.
            let parts: Vec<String> = run
                .components()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .collect();
            let label = parts[parts.len().saturating_sub(3)..].join("/");
            Ok(Series {
                label,
                points: read_metric(run, metric)?,
                markers: false,
                band: Vec::new(),
            })
        })
        .collect::<anyhow::Result<_>>()?;
    Ok(Chart {
        title: title.to_string(),
        x_label: "environment steps".into(),
        y_label: metric.replace('_', " "),
        y_include: Vec::new(),
        series,
    })
}

/// One run's `(env_steps, metric)` points.
type Points = Vec<(f64, f64)>;

/// A chart of `metric` averaged over the seeds of each group of runs: runs whose directories
/// share a parent (`et_ippo/penalty=0.04/seed0`, `.../seed1`) form one group, drawn as one line
/// labelled by the parent's last two path parts, at the env steps every run of the group has.
pub fn seed_mean_chart(runs: &[&Path], metric: &str, title: &str) -> anyhow::Result<Chart> {
    let mut groups: Vec<(std::path::PathBuf, Vec<Points>)> = Vec::new();
    for run in runs {
        let parent = run.parent().unwrap_or(Path::new("")).to_path_buf();
        let points = read_metric(run, metric)?;
        match groups.iter_mut().find(|(p, _)| *p == parent) {
            Some((_, members)) => members.push(points),
            None => groups.push((parent, vec![points])),
        }
    }
    let series = groups
        .into_iter()
        .map(|(parent, members)| {
            let parts: Vec<String> = parent
                .components()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .collect();
            let seeds = members.len();
            let label = format!(
                "{} ({seeds} seed{})",
                parts[parts.len().saturating_sub(2)..].join("/"),
                if seeds == 1 { "" } else { "s" }
            );
            let points = members[0]
                .iter()
                .filter_map(|&(x, _)| {
                    let ys: Vec<f64> = members
                        .iter()
                        .filter_map(|m| m.iter().find(|p| p.0 == x).map(|p| p.1))
                        .collect();
                    (ys.len() == seeds).then(|| (x, ys.iter().sum::<f64>() / seeds as f64))
                })
                .collect();
            Series {
                label,
                points,
                markers: false,
                band: Vec::new(),
            }
        })
        .collect();
    Ok(Chart {
        title: title.to_string(),
        x_label: "environment steps".into(),
        y_label: format!("{} (mean over seeds)", metric.replace('_', " ")),
        y_include: Vec::new(),
        series,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_a_column_against_env_steps_and_skips_empty_fields() {
        let dir_tmp = tempfile::tempdir().expect("a temporary directory");
        let dir = dir_tmp.path().to_path_buf();
        std::fs::create_dir_all(&dir).expect("temp dir");
        std::fs::write(
            dir.join("metrics.csv"),
            "update,env_steps,episode_return\n1,2048,-25.5\n2,4096,\n3,6144,-20\n",
        )
        .expect("write");
        assert_eq!(
            read_metric(&dir, "episode_return").expect("points"),
            vec![(2048.0, -25.5), (6144.0, -20.0)]
        );
        let err = read_metric(&dir, "nope").expect_err("unknown column");
        assert!(err.to_string().contains("no column `nope`"), "{err}");
        let chart = chart(&[dir.as_path()], "episode_return", "t").expect("chart");
        assert_eq!(chart.series.len(), 1);
        assert_eq!(chart.y_label, "episode return");
        // Two seeds of one group: the mean at the steps both have.
        let (a, b) = (dir.join("g/seed0"), dir.join("g/seed1"));
        for (run, text) in [
            (
                &a,
                "update,env_steps,episode_return\n1,2048,-10\n2,4096,-6\n",
            ),
            (&b, "update,env_steps,episode_return\n1,2048,-20\n2,4096,\n"),
        ] {
            std::fs::create_dir_all(run).expect("run dir");
            std::fs::write(run.join("metrics.csv"), text).expect("write");
        }
        let mean =
            seed_mean_chart(&[a.as_path(), b.as_path()], "episode_return", "t").expect("chart");
        assert_eq!(mean.series.len(), 1);
        assert_eq!(mean.series[0].points, vec![(2048.0, -15.0)]);
        assert!(
            mean.series[0].label.ends_with("/g (2 seeds)"),
            "{}",
            mean.series[0].label
        );
    }
}
