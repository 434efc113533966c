//! The comparison's plots, in the formation run's figure style: each simulator's experiment
//! (solid) against its simulation (dashed, same colour).

use super::{CompareError, Track};
use plot_kit::{Chart, Figure, LegendPosition, Line, Style, colours};
use std::path::{Path, PathBuf};
use testbed_config::LoadedScenario;

const SIZE: (u32, u32) = (1200, 900);

fn pick<'a>(t: &'a Track, what: &str) -> &'a [f64] {
    match what {
        "theta" => &t.theta_rad,
        "tension" => &t.tension_n,
        "floor_accel" => &t.floor_accel_mag_m_s2,
        _ => &t.thrust_n,
    }
}

/// One panel per simulator: experiment and simulation of one quantity.
fn panels(
    title: &str,
    unit: &str,
    what: &str,
    scale: f64,
    experiment: &[Track],
    simulation: &[Track],
) -> Figure {
    let charts = experiment.iter().enumerate().map(|(j, e)| {
        let colour = colours::series(j);
        let mut chart = Chart::new(format!("simulator {}", e.id))
            .x_label("time (s)")
            .y_label(unit)
            .legend(Some(LegendPosition::MiddleRight))
            .line(Line::time_series(
                "experiment",
                colour,
                &e.t_s,
                pick(e, what),
                scale,
            ));
        if let Some(s) = simulation.iter().find(|s| s.id == e.id) {
            chart = chart.line(
                Line::time_series("simulation", colour, &s.t_s, pick(s, what), scale)
                    .dashed()
                    .faded(0.7),
            );
        }
        chart
    });
    Figure::new(SIZE)
        .title(title)
        .style(Style::panel())
        .panels(charts)
}

fn trajectory(loaded: &LoadedScenario, experiment: &[Track], simulation: &[Track]) -> Figure {
    let (lx, wy) = (loaded.rig.floor.length_x_m, loaded.rig.floor.width_y_m);
    let mut chart = Chart::new(
        "trajectory on the floor, on-board estimates: experiment (solid) against simulation \
         (dashed)",
    )
    .x_label("x (m)")
    .y_label("y (m)")
    .x_range(0.0, lx)
    .y_range(0.0, wy)
    .legend(Some(LegendPosition::MiddleRight));
    for (j, e) in experiment.iter().enumerate() {
        let colour = colours::series(j);
        chart = chart.line(Line::xy(
            format!("simulator {} experiment", e.id),
            colour,
            &e.x_m,
            &e.y_m,
        ));
        if let Some(s) = simulation.iter().find(|s| s.id == e.id) {
            chart = chart.line(
                Line::xy(
                    format!("simulator {} simulation", e.id),
                    colour,
                    &s.x_m,
                    &s.y_m,
                )
                .dashed()
                .faded(0.7),
            );
        }
    }
    Figure::new((1250, 800)).panel(chart)
}

/// Draw the five plots; returns the files written.
pub(super) fn draw_all(
    out: &Path,
    loaded: &LoadedScenario,
    experiment: &[Track],
    simulation: &[Track],
) -> Result<Vec<PathBuf>, CompareError> {
    let figures = [
        (
            "compare_trajectory.png",
            trajectory(loaded, experiment, simulation),
        ),
        (
            "compare_theta.png",
            panels(
                "theta error against the profile (Eq. 37): experiment (solid) against simulation (dashed)",
                "mrad",
                "theta",
                1e3,
                experiment,
                simulation,
            ),
        ),
        (
            "compare_tension.png",
            panels(
                "the reel's measured tension: experiment (solid) against simulation (dashed)",
                "N",
                "tension",
                1.0,
                experiment,
                simulation,
            ),
        ),
        (
            "compare_thrust.png",
            panels(
                "delivered thrust, mean over 20 cycles: experiment (solid) against simulation (dashed)",
                "N",
                "thrust",
                1.0,
                experiment,
                simulation,
            ),
        ),
        (
            "compare_floor_accel.png",
            panels(
                "the on-board floor-acceleration estimate's magnitude (the program's reading of an unmodelled force): experiment (solid) against simulation (dashed)",
                "mm/s^2",
                "floor_accel",
                1e3,
                experiment,
                simulation,
            ),
        ),
    ];
    let mut files = Vec::new();
    for (name, figure) in figures {
        let path = out.join(name);
        figure.draw(&path)?;
        files.push(path);
    }
    Ok(files)
}
