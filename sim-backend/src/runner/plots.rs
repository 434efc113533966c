//! PNG plots of a run: what people would rather look at than read.

use super::RunError;
use super::record::Series;
use plotters::prelude::*;
use rig_api::THRUSTER_COUNT;
use std::path::{Path, PathBuf};
use testbed_config::LoadedScenario;

const SIZE: (u32, u32) = (1200, 800);

/// Draw every plot of the run; returns the files written.
pub(crate) fn draw_all(
    out_dir: &Path,
    loaded: &LoadedScenario,
    series: &[Series],
) -> Result<Vec<PathBuf>, RunError> {
    let mut files = Vec::new();
    for s in series {
        if s.t_s.is_empty() {
            continue;
        }
        let path = out_dir.join(format!("sim{}_tracking_error.png", s.id));
        tracking_error(&path, s, loaded.scenario.settle_s).map_err(plot_error(&path))?;
        files.push(path);
        let path = out_dir.join(format!("sim{}_thrusters.png", s.id));
        let cycle_s = loaded.rig.cycle_s();
        let names: Vec<&str> = loaded
            .rig
            .thrusters
            .iter()
            .map(|t| t.name.as_str())
            .collect();
        thrusters(&path, s, cycle_s, &names).map_err(plot_error(&path))?;
        files.push(path);
    }
    let path = out_dir.join("trajectory.png");
    trajectory(&path, series, loaded).map_err(plot_error(&path))?;
    files.push(path);
    Ok(files)
}

fn plot_error(path: &Path) -> impl FnOnce(Box<dyn std::error::Error>) -> RunError {
    let path = path.to_path_buf();
    move |e| RunError::Plot {
        path,
        reason: e.to_string(),
    }
}

type PlotResult = Result<(), Box<dyn std::error::Error>>;

fn span(values: impl Iterator<Item = f64>, pad: f64) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if !lo.is_finite() || hi - lo < 1e-12 {
        let c = if lo.is_finite() { lo } else { 0.0 };
        return (c - pad, c + pad);
    }
    let m = (hi - lo) * 0.05;
    (lo - m, hi + m)
}

fn tracking_error(path: &Path, s: &Series, settle_s: f64) -> PlotResult {
    let root = BitMapBackend::new(path, SIZE).into_drawing_area();
    root.fill(&WHITE)?;
    let panels = root.split_evenly((2, 1));
    let t_end = s.t_s.last().copied().unwrap_or(1.0);
    let pos_mm: Vec<f64> = s.pos_err_m.iter().map(|e| e * 1e3).collect();
    let head_deg: Vec<f64> = s.heading_err_rad.iter().map(|e| e.to_degrees()).collect();
    for (area, values, caption, unit) in [
        (
            &panels[0],
            &pos_mm,
            "position error against the reference",
            "mm",
        ),
        (
            &panels[1],
            &head_deg,
            "heading error against the reference",
            "deg",
        ),
    ] {
        // Scale to the settled part so the initial transient does not flatten the plot.
        let settled = s
            .t_s
            .iter()
            .zip(values.iter())
            .filter(|(t, _)| **t >= settle_s)
            .map(|(_, v)| *v);
        let (lo, hi) = span(settled, 1.0);
        let mut chart = ChartBuilder::on(area)
            .caption(format!("simulator {}: {caption}", s.id), ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(64)
            .build_cartesian_2d(0.0..t_end, lo.min(0.0)..hi)?;
        chart
            .configure_mesh()
            .x_desc("time (s)")
            .y_desc(unit)
            .draw()?;
        chart.draw_series(LineSeries::new(
            s.t_s.iter().copied().zip(values.iter().copied()),
            &BLUE,
        ))?;
        chart.draw_series(LineSeries::new(
            [(settle_s, lo.min(0.0)), (settle_s, hi)],
            ShapeStyle::from(&BLACK.mix(0.4)).stroke_width(1),
        ))?;
    }
    root.present()?;
    Ok(())
}

fn thrusters(path: &Path, s: &Series, cycle_s: f64, names: &[&str]) -> PlotResult {
    let root = BitMapBackend::new(path, SIZE).into_drawing_area();
    root.fill(&WHITE)?;
    let t_end = s.t_s.last().copied().unwrap_or(1.0) + cycle_s;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "simulator {}: thruster on-time per cycle (row height = whole cycle)",
                s.id
            ),
            ("sans-serif", 22),
        )
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..t_end, 0.0..THRUSTER_COUNT as f64)?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        // Half-row steps, so each name can sit at the middle of its row.
        .y_labels(2 * THRUSTER_COUNT + 1)
        .y_label_formatter(&|y| {
            if (y.fract() - 0.5).abs() > 1e-6 {
                return String::new();
            }
            let i = y.floor() as usize;
            names.get(i).map(|n| n.to_string()).unwrap_or_default()
        })
        .draw()?;
    for (v, on) in s.on_time_s.iter().enumerate() {
        let colour = Palette99::pick(v).to_rgba();
        let base = v as f64;
        chart.draw_series(s.t_s.iter().zip(on.iter()).filter(|(_, d)| **d > 0.0).map(
            |(t, d)| {
                Rectangle::new(
                    [
                        (*t, base + 0.05),
                        (*t + d, base + 0.05 + 0.9 * (d / cycle_s).min(1.0)),
                    ],
                    colour.filled(),
                )
            },
        ))?;
    }
    root.present()?;
    Ok(())
}

fn trajectory(path: &Path, series: &[Series], loaded: &LoadedScenario) -> PlotResult {
    let floor = &loaded.rig.floor;
    let w = 1200u32;
    let h = ((f64::from(w) * floor.width_y_m / floor.length_x_m) as u32).max(300) + 80;
    let root = BitMapBackend::new(path, (w, h)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "{}: path on the floor (reference dashed)",
                loaded.scenario.name
            ),
            ("sans-serif", 22),
        )
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..floor.length_x_m, 0.0..floor.width_y_m)?;
    chart
        .configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .draw()?;
    for s in series {
        let colour = Palette99::pick(usize::from(s.id)).to_rgba();
        chart.draw_series(DashedLineSeries::new(
            s.ref_x_m.iter().copied().zip(s.ref_y_m.iter().copied()),
            6,
            4,
            ShapeStyle::from(&BLACK.mix(0.5)).stroke_width(1),
        ))?;
        chart
            .draw_series(LineSeries::new(
                s.x_m.iter().copied().zip(s.y_m.iter().copied()),
                colour.stroke_width(2),
            ))?
            .label(format!("simulator {}", s.id))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], colour));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}
