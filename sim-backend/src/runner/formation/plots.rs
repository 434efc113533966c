//! The formation run's plots, in the manner of the paper's figures 13-26: the trajectory,
//! the angle error theta, position and attitude error, tension against its command, thrust
//! per simulator, and Deployment I against Deployment II.

use super::{FormationFlight, SlotTrace};
use crate::runner::RunError;
use plot_kit::{Chart, Figure, LegendPosition, Line, Style, colours};
use std::path::{Path, PathBuf};
use testbed_config::LoadedScenario;

const SIZE: (u32, u32) = (1200, 900);

/// Stacked panels of time series under one title: a caption, a unit and lines per row.
fn panels(title: &str, rows: Vec<(String, &str, Vec<Line>)>) -> Figure {
    Figure::new(SIZE)
        .title(title)
        .style(Style::panel())
        .panels(rows.into_iter().map(|(caption, unit, lines)| {
            Chart::new(caption)
                .x_label("time (s)")
                .y_label(unit)
                .lines(lines)
                .legend(Some(LegendPosition::MiddleRight))
        }))
}

fn per_slot(traces: &[SlotTrace], pick: impl Fn(&SlotTrace) -> &[f64], scale: f64) -> Vec<Line> {
    traces
        .iter()
        .enumerate()
        .map(|(j, t)| {
            Line::time_series(
                format!("simulator {}", t.id),
                colours::series(j),
                &t.t_s,
                pick(t),
                scale,
            )
        })
        .collect()
}

fn trajectory(loaded: &LoadedScenario, flight: &FormationFlight) -> Figure {
    let (lx, wy) = (loaded.rig.floor.length_x_m, loaded.rig.floor.width_y_m);
    let mut chart = Chart::new(format!(
        "trajectory on the floor, Deployment {} (dashed: desired)",
        flight.figures.deployment
    ))
    .x_label("x (m)")
    .y_label("y (m)")
    .x_range(0.0, lx)
    .y_range(0.0, wy)
    .legend(Some(LegendPosition::MiddleRight));
    for (j, t) in flight.traces.iter().enumerate() {
        let colour = colours::series(j);
        let desired = t.ref_x_m.iter().copied().zip(t.ref_y_m.iter().copied());
        chart = chart
            .line(Line::xy(
                format!("simulator {}", t.id),
                colour,
                &t.x_m,
                &t.y_m,
            ))
            .line(Line::unlabelled(colour, desired).dots(8, 1).faded(0.5));
    }
    Figure::new((1250, 800)).panel(chart)
}

/// Draw every plot; returns the files written. The comparison with the other deployment is
/// drawn only when `other` was flown.
pub(crate) fn draw_all(
    out_dir: &Path,
    loaded: &LoadedScenario,
    main: &FormationFlight,
    other: Option<&FormationFlight>,
) -> Result<Vec<PathBuf>, RunError> {
    let kind = main.figures.deployment.clone();
    let deg = 1f64.to_degrees();
    let mut figures = vec![
        ("formation_trajectory.png", trajectory(loaded, main)),
        (
            "formation_theta.png",
            panels(
                &format!("Deployment {kind}: tangential angle error theta (Eq. 37)"),
                vec![(
                    "theta, slot angle minus true angle about the centre".into(),
                    "deg",
                    per_slot(&main.traces, |t| &t.theta_rad, deg),
                )],
            ),
        ),
        (
            "formation_errors.png",
            panels(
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
                        per_slot(&main.traces, |t| &t.heading_err_rad, deg),
                    ),
                ],
            ),
        ),
        (
            "formation_tension.png",
            panels(
                &format!("Deployment {kind}: tension against its command"),
                main.traces
                    .iter()
                    .map(|t| {
                        let c = colours::SERIES;
                        (
                            format!("tether reeled by simulator {}", t.id),
                            "N",
                            vec![
                                Line::time_series(
                                    "true outer tension",
                                    c[0],
                                    &t.t_s,
                                    &t.tension_n,
                                    1.0,
                                ),
                                Line::time_series(
                                    "reel set-point (Eq. 39)",
                                    c[1],
                                    &t.t_s,
                                    &t.tension_cmd_n,
                                    1.0,
                                ),
                                Line::time_series(
                                    "profile f_d (Eq. 40)",
                                    c[2],
                                    &t.t_s,
                                    &t.tension_profile_n,
                                    1.0,
                                ),
                            ],
                        )
                    })
                    .collect(),
            ),
        ),
        (
            "formation_thrust.png",
            panels(
                &format!("Deployment {kind}: thrust per simulator"),
                main.traces
                    .iter()
                    .enumerate()
                    .map(|(j, t)| {
                        (
                            format!("simulator {}", t.id),
                            "N",
                            vec![Line::time_series(
                                "delivered thrust, cycle mean",
                                colours::series(j),
                                &t.t_s,
                                &t.thrust_n,
                                1.0,
                            )],
                        )
                    })
                    .collect(),
            ),
        ),
        ("formation_tilt.png", tilt(main)),
    ];
    if let Some(other) = other {
        figures.push(("formation_comparison.png", comparison(main, other)));
    }
    let mut files = Vec::new();
    for (name, figure) in figures {
        let path = out_dir.join(name);
        figure.draw(&path)?;
        files.push(path);
    }
    Ok(files)
}

/// Deployment I against Deployment II, slot 1 of each: radius, thrust and tension error.
fn comparison(main: &FormationFlight, other: &FormationFlight) -> Figure {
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
    let pair = |va: &[f64], vb: &[f64]| {
        vec![
            Line::time_series("I", colours::SERIES[0], &ta.t_s, va, 1.0),
            Line::time_series("II", colours::SERIES[1], &tb.t_s, vb, 1.0),
        ]
    };
    panels(
        "Deployment I against Deployment II (slot 1)",
        vec![
            ("spin radius".into(), "m", pair(&ta.radius_m, &tb.radius_m)),
            ("thrust".into(), "N", pair(&ta.thrust_n, &tb.thrust_n)),
            (
                "tension minus its set-point".into(),
                "N",
                pair(&err(&ta), &err(&tb)),
            ),
        ],
    )
}

/// Each simulator's estimate of the floor's slope against the plant's, per floor axis.
fn tilt(flight: &FormationFlight) -> Figure {
    let f = &flight.figures;
    let axis = |k: usize, name: &str| {
        let mut lines = Vec::new();
        for (j, t) in flight.traces.iter().enumerate() {
            let v = if k == 0 {
                &t.tilt_est_x_mrad
            } else {
                &t.tilt_est_y_mrad
            };
            lines.push(Line::time_series(
                format!("simulator {} estimate", t.id),
                colours::series(j),
                &t.t_s,
                v,
                1.0,
            ));
        }
        if let Some(t) = flight.traces.first() {
            let truth = vec![f.floor_tilt_true_mrad[k]; t.t_s.len()];
            lines.push(
                Line::time_series("plant (truth)", colours::series(3), &t.t_s, &truth, 1.0)
                    .dots(8, 1),
            );
        }
        (
            format!(
                "floor slope along {name}: estimated {:.3}, true {:.3} mrad",
                f.floor_tilt_est_mrad[k], f.floor_tilt_true_mrad[k]
            ),
            "mrad",
            lines,
        )
    };
    panels(
        &format!(
            "Deployment {}: the floor's slope, on-board estimate against the plant's",
            f.deployment
        ),
        vec![axis(0, "x"), axis(1, "y")],
    )
}
