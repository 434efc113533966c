//! PNG plots of a plan, with the other deployment kind drawn beside it for comparison.

use anyhow::Result;
use guidance::plan::{Plan, TracePoint};
use plot_kit::{Chart, Figure, Line, Style, colours};
use std::path::Path;

const SIZE: (u32, u32) = (1000, 600);

/// A single chart per file, with room for the planner's longer axis labels.
fn style() -> Style {
    Style {
        caption_px: 26,
        x_label_area_px: 45,
        y_label_area_px: 75,
        ..Style::default()
    }
}

fn draw(path: &Path, chart: Chart) -> Result<()> {
    Figure::new(SIZE).style(style()).panel(chart).draw(path)?;
    Ok(())
}

/// The plan being written, and the other deployment kind beside it.
const MAIN: plot_kit::RGBColor = colours::SERIES[1];
const OTHER: plot_kit::RGBColor = colours::SERIES[0];

/// File, title, axis label and the value plotted against time.
type Quantity = (
    &'static str,
    &'static str,
    &'static str,
    fn(&TracePoint) -> f64,
);

fn series(plan: &Plan, f: fn(&TracePoint) -> f64) -> Vec<(f64, f64)> {
    plan.trace.iter().map(|p| (p.t_s, f(p))).collect()
}

/// Write the plots of `plan` (and `other`, the other deployment kind) into `dir`; returns
/// the file names.
pub fn write_all(dir: &Path, plan: &Plan, other: &Plan) -> Result<Vec<String>> {
    let name = |p: &Plan| format!("Deployment {}", p.formation.kind.label());
    let mut written = Vec::new();
    let quantities: [Quantity; 5] = [
        ("radius.png", "Spin radius d", "d [m]", |p| p.radius_m),
        ("spin.png", "Spin rate omega", "omega [rad/s]", |p| {
            p.spin_rad_s
        }),
        ("momentum.png", "Angular momentum H_vs", "H [N m s]", |p| {
            p.momentum_nms
        }),
        ("tension.png", "Tension command (Eq. 40)", "f_d [N]", |p| {
            p.tension_n
        }),
        (
            "feedforward.png",
            "Feed-forward tangential thrust per simulator",
            "thrust [N]",
            |p| p.ff_per_body_n,
        ),
    ];
    for (file, title, y, f) in quantities {
        let chart = Chart::new(title)
            .x_label("time [s]")
            .y_label(y)
            .line(Line::new(name(plan), MAIN, series(plan, f)).width(2))
            .line(Line::new(name(other), OTHER, series(other, f)).width(2));
        draw(&dir.join(file), chart)?;
        written.push(file.to_string());
    }
    let tracks = plan.simulators.iter().enumerate().map(|(j, s)| {
        Line::new(
            format!("simulator {}", s.header.simulator_id),
            colours::series(j),
            s.samples.iter().map(|p| (p.position_m[0], p.position_m[1])),
        )
        .width(2)
    });
    let file = "trajectory.png";
    draw(
        &dir.join(file),
        // Same scale on both axes, so the formation keeps its shape.
        Chart::new(format!("Desired trajectories, {}", name(plan)))
            .x_label("x [m]")
            .y_label("y [m]")
            .lines(tracks)
            .equal_aspect(),
    )?;
    written.push(file.to_string());
    Ok(written)
}
