//! PNG plots of a run: what people would rather look at than read.

use super::RunError;
use super::record::Series;
use plot_kit::{Boxes, Chart, Figure, LegendPosition, Line, PlotError, colours};
use std::path::{Path, PathBuf};
use testbed_config::LoadedScenario;

const SIZE: (u32, u32) = (1200, 800);

/// A plot that could not be drawn is a run error naming the same file, for the same reason.
impl From<PlotError> for RunError {
    fn from(e: PlotError) -> Self {
        RunError::Plot {
            path: e.path,
            reason: e.reason,
        }
    }
}

/// Draw every plot of the run; returns the files written.
pub(crate) fn draw_all(
    out_dir: &Path,
    loaded: &LoadedScenario,
    series: &[Series],
) -> Result<Vec<PathBuf>, RunError> {
    let mut files = Vec::new();
    let names: Vec<&str> = loaded
        .rig
        .thrusters
        .iter()
        .map(|t| t.name.as_str())
        .collect();
    for s in series {
        if s.t_s.is_empty() {
            continue;
        }
        let path = out_dir.join(format!("sim{}_tracking_error.png", s.id));
        tracking_error(s, loaded.scenario.settle_s).draw(&path)?;
        files.push(path);
        let path = out_dir.join(format!("sim{}_thrusters.png", s.id));
        thrusters(s, loaded.rig.cycle_s(), &names).draw(&path)?;
        files.push(path);
    }
    let path = out_dir.join("trajectory.png");
    trajectory(series, loaded).draw(&path)?;
    files.push(path);
    Ok(files)
}

fn tracking_error(s: &Series, settle_s: f64) -> Figure {
    let t_end = s.t_s.last().copied().unwrap_or(1.0);
    let panel = |caption: &str, unit: &str, values: &[f64], scale: f64| {
        let line = Line::time_series(caption, colours::SERIES[0], &s.t_s, values, scale);
        // Scale to the settled part so the initial transient does not flatten the plot.
        let settled: Vec<f64> = line
            .points
            .iter()
            .filter(|(t, _)| *t >= settle_s)
            .map(|(_, v)| *v)
            .collect();
        Chart::new(format!("simulator {}: {caption}", s.id))
            .x_label("time (s)")
            .y_label(unit)
            .x_range(0.0, t_end)
            .y_fit(settled)
            .include_zero()
            .vline(settle_s, colours::BLACK)
            .line(line)
            .legend(None)
    };
    Figure::new(SIZE)
        .panel(panel(
            "position error against the reference",
            "mm",
            &s.pos_err_m,
            1e3,
        ))
        .panel(panel(
            "heading error against the reference",
            "deg",
            &s.heading_err_rad,
            1f64.to_degrees(),
        ))
}

fn thrusters(s: &Series, cycle_s: f64, names: &[&str]) -> Figure {
    let t_end = s.t_s.last().copied().unwrap_or(1.0) + cycle_s;
    let mut chart = Chart::new(format!(
        "simulator {}: thruster on-time per cycle (row height = whole cycle)",
        s.id
    ))
    .x_label("time (s)")
    .rows(names.iter().copied())
    .x_range(0.0, t_end)
    .legend(None);
    for (v, on) in s.on_time_s.iter().enumerate() {
        let base = v as f64;
        chart = chart.boxes(Boxes {
            colour: colours::series(v),
            corners: s
                .t_s
                .iter()
                .zip(on)
                .filter(|(_, d)| **d > 0.0)
                .map(|(t, d)| {
                    [
                        (*t, base + 0.05),
                        (*t + d, base + 0.05 + 0.9 * (d / cycle_s).min(1.0)),
                    ]
                })
                .collect(),
        });
    }
    Figure::new(SIZE).panel(chart)
}

fn trajectory(series: &[Series], loaded: &LoadedScenario) -> Figure {
    let floor = &loaded.rig.floor;
    let w = 1200u32;
    let h = ((f64::from(w) * floor.width_y_m / floor.length_x_m) as u32).max(300) + 80;
    let mut chart = Chart::new(format!(
        "{}: path on the floor (reference dashed)",
        loaded.scenario.name
    ))
    .x_label("x (m)")
    .y_label("y (m)")
    .x_range(0.0, floor.length_x_m)
    .y_range(0.0, floor.width_y_m)
    .legend(Some(LegendPosition::MiddleRight));
    for (j, s) in series.iter().enumerate() {
        let reference = s.ref_x_m.iter().copied().zip(s.ref_y_m.iter().copied());
        chart = chart
            .line(
                Line::unlabelled(colours::BLACK, reference)
                    .dashed()
                    .faded(0.5),
            )
            .line(
                Line::xy(
                    format!("simulator {}", s.id),
                    colours::series(j),
                    &s.x_m,
                    &s.y_m,
                )
                .width(2),
            );
    }
    Figure::new((w, h)).panel(chart)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plot_that_cannot_be_written_is_a_run_error_naming_the_file() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("no such dir").join("x.png");
        let e = Figure::new((100, 100))
            .panel(Chart::new("x"))
            .draw(&path)
            .expect_err("the directory is missing");
        let reason = e.reason.clone();
        match RunError::from(e) {
            RunError::Plot { path: p, reason: r } => {
                assert_eq!(p, path);
                assert_eq!(r, reason);
                assert!(!r.is_empty());
            }
            other => panic!("expected a plot error, got {other:?}"),
        }
    }
}
