//! PNG plots of a plan, with the other deployment kind drawn beside it for comparison.

use anyhow::{Context, Result};
use guidance::plan::{Plan, TracePoint};
use plotters::prelude::*;
use std::path::Path;

const SIZE: (u32, u32) = (1000, 600);

/// One line on a chart.
struct Line<'a> {
    label: String,
    colour: RGBColor,
    points: &'a [(f64, f64)],
}

fn bounds(lines: &[Line<'_>]) -> (f64, f64, f64, f64) {
    let mut b = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for l in lines {
        for &(x, y) in l.points {
            b = (b.0.min(x), b.1.max(x), b.2.min(y), b.3.max(y));
        }
    }
    if !(b.0.is_finite() && b.1.is_finite() && b.2.is_finite() && b.3.is_finite()) {
        b = (0.0, 1.0, 0.0, 1.0);
    }
    if b.0 >= b.1 {
        b.1 = b.0 + 1.0;
    }
    let pad = ((b.3 - b.2) * 0.05).max(1e-9);
    (b.0, b.1, b.2 - pad, b.3 + pad)
}

fn chart(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    lines: &[Line<'_>],
    equal: bool,
) -> Result<()> {
    let root = BitMapBackend::new(path, SIZE).into_drawing_area();
    root.fill(&WHITE)?;
    let (mut x0, mut x1, mut y0, mut y1) = bounds(lines);
    if equal {
        // Same scale on both axes, so the formation keeps its shape.
        let aspect = f64::from(SIZE.0 - 90) / f64::from(SIZE.1 - 90);
        let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
        let half_y = ((y1 - y0) / 2.0).max((x1 - x0) / 2.0 / aspect);
        let half_x = half_y * aspect;
        (x0, x1, y0, y1) = (cx - half_x, cx + half_x, cy - half_y, cy + half_y);
    }
    let mut c = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 26))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(75)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    c.configure_mesh().x_desc(x_label).y_desc(y_label).draw()?;
    for l in lines {
        let colour = l.colour;
        c.draw_series(LineSeries::new(
            l.points.iter().copied(),
            colour.stroke_width(2),
        ))?
        .label(l.label.clone())
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2)));
    }
    c.configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    root.present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

const MAIN: RGBColor = RGBColor(200, 30, 30);
const OTHER: RGBColor = RGBColor(40, 90, 200);
const SLOTS: [RGBColor; 3] = [
    RGBColor(200, 30, 30),
    RGBColor(30, 150, 60),
    RGBColor(40, 90, 200),
];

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
        let (a, b) = (series(plan, f), series(other, f));
        let lines = [
            Line {
                label: name(plan),
                colour: MAIN,
                points: &a,
            },
            Line {
                label: name(other),
                colour: OTHER,
                points: &b,
            },
        ];
        chart(&dir.join(file), title, "time [s]", y, &lines, false)?;
        written.push(file.to_string());
    }
    let tracks: Vec<Vec<(f64, f64)>> = plan
        .simulators
        .iter()
        .map(|s| {
            s.samples
                .iter()
                .map(|p| (p.position_m[0], p.position_m[1]))
                .collect()
        })
        .collect();
    let lines: Vec<Line<'_>> = plan
        .simulators
        .iter()
        .zip(&tracks)
        .zip(SLOTS)
        .map(|((s, t), colour)| Line {
            label: format!("simulator {}", s.header.simulator_id),
            colour,
            points: t,
        })
        .collect();
    let file = "trajectory.png";
    chart(
        &dir.join(file),
        &format!("Desired trajectories, {}", name(plan)),
        "x [m]",
        "y [m]",
        &lines,
        true,
    )?;
    written.push(file.to_string());
    Ok(written)
}
