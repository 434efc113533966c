//! The formation run's plots, in the manner of the paper's figures 13-26: the trajectory,
//! the angle error theta, position and attitude error, tension against its command, thrust
//! per simulator, and Deployment I against Deployment II.

use super::{FormationFlight, SlotTrace};
use crate::runner::RunError;
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use testbed_config::LoadedScenario;

const SIZE: (u32, u32) = (1200, 900);
const COLOURS: [RGBColor; 3] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
];

type PlotResult = Result<(), Box<dyn std::error::Error>>;

/// One curve: legend label, colour, points.
struct Curve {
    label: String,
    colour: RGBColor,
    points: Vec<(f64, f64)>,
}

fn curve(label: impl Into<String>, colour: RGBColor, t: &[f64], v: &[f64], scale: f64) -> Curve {
    Curve {
        label: label.into(),
        colour,
        points: t
            .iter()
            .zip(v)
            .filter(|(_, v)| v.is_finite())
            .map(|(t, v)| (*t, v * scale))
            .collect(),
    }
}

fn span(curves: &[Curve]) -> (f64, f64, f64, f64) {
    let mut b = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for c in curves {
        for (x, y) in &c.points {
            b = (b.0.min(*x), b.1.max(*x), b.2.min(*y), b.3.max(*y));
        }
    }
    if !b.0.is_finite() {
        return (0.0, 1.0, 0.0, 1.0);
    }
    let pad = ((b.3 - b.2) * 0.05).max(1e-6);
    (b.0, b.1.max(b.0 + 1e-6), b.2 - pad, b.3 + pad)
}

/// Stacked panels of time series, one caption and unit each.
fn panels(path: &Path, title: &str, rows: Vec<(String, &str, Vec<Curve>)>) -> PlotResult {
    let root = BitMapBackend::new(path, SIZE).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 24))?;
    let areas = root.split_evenly((rows.len().max(1), 1));
    for (area, (caption, unit, curves)) in areas.iter().zip(rows) {
        let (x0, x1, y0, y1) = span(&curves);
        let mut chart = ChartBuilder::on(area)
            .caption(caption, ("sans-serif", 18))
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(64)
            .build_cartesian_2d(x0..x1, y0..y1)?;
        chart
            .configure_mesh()
            .x_desc("time (s)")
            .y_desc(unit)
            .draw()?;
        for c in curves {
            let colour = c.colour;
            chart
                .draw_series(LineSeries::new(c.points, &colour))?
                .label(c.label)
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], colour));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
    }
    root.present()?;
    Ok(())
}

fn per_slot(traces: &[SlotTrace], pick: impl Fn(&SlotTrace) -> &[f64], scale: f64) -> Vec<Curve> {
    traces
        .iter()
        .enumerate()
        .map(|(j, t)| {
            curve(
                format!("simulator {}", t.id),
                COLOURS[j % 3],
                &t.t_s,
                pick(t),
                scale,
            )
        })
        .collect()
}

fn trajectory(path: &Path, loaded: &LoadedScenario, flight: &FormationFlight) -> PlotResult {
    let (lx, wy) = (loaded.rig.floor.length_x_m, loaded.rig.floor.width_y_m);
    let root = BitMapBackend::new(path, (1250, 800)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "trajectory on the floor, Deployment {} (dashed: desired)",
                flight.figures.deployment
            ),
            ("sans-serif", 22),
        )
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..lx, 0.0..wy)?;
    chart
        .configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .draw()?;
    for (j, t) in flight.traces.iter().enumerate() {
        let colour = COLOURS[j % 3];
        chart
            .draw_series(LineSeries::new(
                t.x_m.iter().copied().zip(t.y_m.iter().copied()),
                &colour,
            ))?
            .label(format!("simulator {}", t.id))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], colour));
        chart.draw_series(
            t.ref_x_m
                .iter()
                .zip(&t.ref_y_m)
                .step_by(8)
                .map(|(x, y)| Circle::new((*x, *y), 1, colour.mix(0.5).filled())),
        )?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}

/// Draw every plot; returns the files written.
pub(crate) fn draw_all(
    out_dir: &Path,
    loaded: &LoadedScenario,
    main: &FormationFlight,
    other: Option<&FormationFlight>,
) -> Result<Vec<PathBuf>, RunError> {
    let kind = main.figures.deployment.clone();
    let mut files = Vec::new();
    let mut out = |name: &str, draw: &dyn Fn(&Path) -> PlotResult| -> Result<(), RunError> {
        let path = out_dir.join(name);
        draw(&path).map_err(|e| RunError::Plot {
            path: path.clone(),
            reason: e.to_string(),
        })?;
        files.push(path);
        Ok(())
    };
    out("formation_trajectory.png", &|p| trajectory(p, loaded, main))?;
    out("formation_theta.png", &|p| {
        panels(
            p,
            &format!("Deployment {kind}: tangential angle error theta (Eq. 37)"),
            vec![(
                "theta, slot angle minus true angle about the centre".into(),
                "deg",
                per_slot(&main.traces, |t| &t.theta_rad, 180.0 / std::f64::consts::PI),
            )],
        )
    })?;
    out("formation_errors.png", &|p| {
        panels(
            p,
            &format!("Deployment {kind}: position and attitude error against the profile"),
            vec![
                (
                    "position error".into(),
                    "mm",
                    per_slot(&main.traces, |t| &t.pos_err_m, 1e3),
                ),
                (
                    "heading error".into(),
                    "deg",
                    per_slot(
                        &main.traces,
                        |t| &t.heading_err_rad,
                        180.0 / std::f64::consts::PI,
                    ),
                ),
            ],
        )
    })?;
    out("formation_tension.png", &|p| {
        let rows = main
            .traces
            .iter()
            .map(|t| {
                (
                    format!("tether reeled by simulator {}", t.id),
                    "N",
                    vec![
                        curve("true outer tension", COLOURS[0], &t.t_s, &t.tension_n, 1.0),
                        curve(
                            "reel set-point (Eq. 39)",
                            COLOURS[1],
                            &t.t_s,
                            &t.tension_cmd_n,
                            1.0,
                        ),
                        curve(
                            "profile f_d (Eq. 40)",
                            COLOURS[2],
                            &t.t_s,
                            &t.tension_profile_n,
                            1.0,
                        ),
                    ],
                )
            })
            .collect();
        panels(
            p,
            &format!("Deployment {kind}: tension against its command"),
            rows,
        )
    })?;
    out("formation_thrust.png", &|p| {
        let rows = main
            .traces
            .iter()
            .enumerate()
            .map(|(j, t)| {
                (
                    format!("simulator {}", t.id),
                    "N",
                    vec![curve(
                        "delivered thrust, cycle mean",
                        COLOURS[j % 3],
                        &t.t_s,
                        &t.thrust_n,
                        1.0,
                    )],
                )
            })
            .collect();
        panels(p, &format!("Deployment {kind}: thrust per simulator"), rows)
    })?;
    let Some(other) = other else {
        return Ok(files);
    };
    out("formation_comparison.png", &|p| {
        let (a, b) = if main.figures.deployment == "I" {
            (main, other)
        } else {
            (other, main)
        };
        let slot = |f: &FormationFlight| f.traces.first().cloned().unwrap_or_default();
        let (ta, tb) = (slot(a), slot(b));
        let err = |t: &SlotTrace| -> Vec<f64> {
            t.tension_n
                .iter()
                .zip(&t.tension_cmd_n)
                .map(|(x, c)| x - c)
                .collect()
        };
        panels(
            p,
            "Deployment I against Deployment II (slot 1)",
            vec![
                (
                    "spin radius".into(),
                    "m",
                    vec![
                        curve("I", COLOURS[0], &ta.t_s, &ta.radius_m, 1.0),
                        curve("II", COLOURS[1], &tb.t_s, &tb.radius_m, 1.0),
                    ],
                ),
                (
                    "thrust".into(),
                    "N",
                    vec![
                        curve("I", COLOURS[0], &ta.t_s, &ta.thrust_n, 1.0),
                        curve("II", COLOURS[1], &tb.t_s, &tb.thrust_n, 1.0),
                    ],
                ),
                (
                    "tension minus its set-point".into(),
                    "N",
                    vec![
                        curve("I", COLOURS[0], &ta.t_s, &err(&ta), 1.0),
                        curve("II", COLOURS[1], &tb.t_s, &err(&tb), 1.0),
                    ],
                ),
            ],
        )
    })?;
    Ok(files)
}
