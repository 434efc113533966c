//! summary.json, the CSV trace and the figures laid out as the paper's figures 19-26.

use crate::OrbitError;
use crate::flight::{Flight, Summary};
use plot_kit::{Chart, Figure, Line, colours};
use std::fmt::Write as _;
use std::path::Path;
use testbed_config::deployment::DeploymentKind;

fn write(path: &Path, text: &str) -> Result<(), OrbitError> {
    std::fs::write(path, text).map_err(|source| OrbitError::Write {
        path: path.to_path_buf(),
        source,
    })
}

/// The trace as CSV, one row per trace period.
pub fn trace_csv(f: &Flight) -> String {
    let s = &f.samples;
    let mut out = String::from("t_s,radius_m,spin_rad_s,tension_profile_n,tension_equilibrium_n");
    for j in 1..=3 {
        let _ = write!(
            out,
            ",tension{j}_n,far_tension{j}_n,thrust{j}_n,thrust_tangential{j}_n,position_error{j}_m,attitude_error{j}_rad,masses{j}"
        );
    }
    out.push('\n');
    let mut i = 0;
    while i < s.t_s.len() {
        let _ = write!(
            out,
            "{:.3},{:.6},{:.6},{:.6},{:.6}",
            s.t_s[i], s.radius_m[i], s.spin_rad_s[i], s.profile_tension_n[i], s.equilibrium_n[i]
        );
        for j in 0..3 {
            let _ = write!(
                out,
                ",{:.6},{:.6},{:.6},{:.6},{:.3e},{:.3e},{}",
                s.tension_n[j][i],
                s.far_tension_n[j][i],
                s.thrust_n[j][i],
                s.thrust_tangential_n[j][i],
                s.position_error_m[j][i],
                s.attitude_error_rad[j][i],
                s.masses[j][i]
            );
        }
        out.push('\n');
        i += f.trace_every.max(1);
    }
    out
}

/// Write summary.json and trace.csv of one flight into `dir`.
pub fn write_flight(f: &Flight, dir: &Path) -> Result<(), OrbitError> {
    std::fs::create_dir_all(dir).map_err(|source| OrbitError::Write {
        path: dir.to_path_buf(),
        source,
    })?;
    write(
        &dir.join("summary.json"),
        &serde_json::to_string_pretty(&f.summary)?,
    )?;
    write(&dir.join("trace.csv"), &trace_csv(f))
}

/// The 1 s means of a per-cycle series, with their times (for the figures).
fn seconds(f: &Flight, values: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let per = f.trace_every.max(1) * 10;
    let means = crate::flight::window_means(values, 0, values.len(), per);
    let t = (0..means.len())
        .map(|i| f.samples.t_s[i * per] + 0.5 * per as f64 * (f.samples.t_s[1] - f.samples.t_s[0]))
        .collect();
    (t, means)
}

fn tension_chart(caption: &str, flights: &[(&str, &Flight)]) -> Chart {
    let mut c = Chart::new(caption)
        .x_label("time (s)")
        .y_label("tension of tether 1 (N)");
    let mut fit = Vec::new();
    for (i, (label, f)) in flights.iter().enumerate() {
        let colour = colours::SERIES[i % 6];
        let (t, v) = seconds(f, &f.samples.tension_n[0]);
        if tracked(f) {
            fit.extend_from_slice(&v);
        }
        c = c.line(Line::time_series(*label, colour, &t, &v, 1.0));
        if f.run.kind == DeploymentKind::TensionProfile {
            let (t, v) = seconds(f, &f.samples.profile_tension_n);
            let name = format!("{label}: Eq. 54 command");
            c = c.line(Line::time_series(name, colour, &t, &v, 1.0).dashed());
        }
    }
    c.y_fit(fit).include_zero()
}

fn thrust_chart(caption: &str, flights: &[(&str, &Flight)]) -> Chart {
    let mut c = Chart::new(caption)
        .x_label("time (s)")
        .y_label("thrust of spacecraft 1 along the spin (N)");
    let mut fit = Vec::new();
    for (i, (label, f)) in flights.iter().enumerate() {
        let (t, v) = seconds(f, &f.samples.thrust_tangential_n[0]);
        if tracked(f) {
            fit.extend_from_slice(&v);
        }
        c = c.line(Line::time_series(
            *label,
            colours::SERIES[i % 6],
            &t,
            &v,
            1.0,
        ));
    }
    c.y_fit(fit).include_zero()
}

/// Runs that kept the formation (position error within 5 cm during deployment) set the y
/// range; a run that lost it runs off the chart instead of flattening the others.
fn tracked(f: &Flight) -> bool {
    f.summary.position_error_max_m <= 0.05
}

/// The ten runs of the paper's set, in order: I at X = 0, 0.5, 1, 1.5, 2 (gamma 0.8); I at
/// gamma = 0, 0.4 (X = 1); II at gamma = 0, 0.4, 0.8.
pub fn figures(flights: &[Flight], dir: &Path) -> Result<(), OrbitError> {
    if flights.len() != 10 {
        return Ok(());
    }
    let labels_x = ["X = 0", "X = 0.5", "X = 1", "X = 1.5", "X = 2"];
    let by_x: Vec<(&str, &Flight)> = labels_x.iter().copied().zip(flights[0..5].iter()).collect();
    let i_gamma: Vec<(&str, &Flight)> = vec![
        ("gamma = 0", &flights[5]),
        ("gamma = 0.4", &flights[6]),
        ("gamma = 0.8", &flights[2]),
    ];
    let ii_gamma: Vec<(&str, &Flight)> = vec![
        ("gamma = 0", &flights[7]),
        ("gamma = 0.4", &flights[8]),
        ("gamma = 0.8", &flights[9]),
    ];
    let both: Vec<(&str, &Flight)> = vec![
        ("Deployment I", &flights[2]),
        ("Deployment II", &flights[9]),
    ];
    let size = (760, 360);
    let figs: [(&str, Chart); 8] = [
        (
            "fig19-tension-each-x.png",
            tension_chart(
                "Fig. 19: Deployment I, tension for each X (gamma 0.8)",
                &by_x,
            ),
        ),
        (
            "fig20-thrust-each-x.png",
            thrust_chart(
                "Fig. 20: Deployment I, thrust for each X (gamma 0.8)",
                &by_x,
            ),
        ),
        (
            "fig21-tension-each-gamma-I.png",
            tension_chart(
                "Fig. 21: Deployment I, tension for each gamma (X = 1)",
                &i_gamma,
            ),
        ),
        (
            "fig22-thrust-each-gamma-I.png",
            thrust_chart(
                "Fig. 22: Deployment I, thrust for each gamma (X = 1)",
                &i_gamma,
            ),
        ),
        (
            "fig23-tension-each-gamma-II.png",
            tension_chart("Fig. 23: Deployment II, tension for each gamma", &ii_gamma),
        ),
        (
            "fig24-thrust-each-gamma-II.png",
            thrust_chart("Fig. 24: Deployment II, thrust for each gamma", &ii_gamma),
        ),
        (
            "fig25-tension-I-vs-II.png",
            tension_chart(
                "Fig. 25: tension, Deployment I (X = 1) and II (gamma 0.8)",
                &both,
            ),
        ),
        (
            "fig26-thrust-I-vs-II.png",
            thrust_chart(
                "Fig. 26: thrust, Deployment I (X = 1) and II (gamma 0.8)",
                &both,
            ),
        ),
    ];
    for (name, chart) in figs {
        Figure::new(size).panel(chart).draw(&dir.join(name))?;
    }
    Ok(())
}

/// The table of the ten runs in Markdown.
pub fn table(summaries: &[Summary]) -> String {
    let mut out = String::from(
        "| run | X | gamma | tension RMS dev from Eq. 54 (N) | tension range (N) | thrust per spacecraft (N) | constancy | max thrust (N) | min tangential thrust (N) | position error max (m) | attitude error max (rad) | real-time factor |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for s in summaries {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {:.4} | {:.3} .. {:.3} | {:.4} / {:.4} / {:.4} | {:.3} | {:.4} | {:.4} | {:.4} | {:.2e} | {:.0} |",
            s.deployment,
            s.x,
            s.gamma,
            s.tension_rms_dev_from_profile_n,
            s.tension_min_n,
            s.tension_max_n,
            s.thrust_per_spacecraft_n[0],
            s.thrust_per_spacecraft_n[1],
            s.thrust_per_spacecraft_n[2],
            s.thrust_constancy_max,
            s.max_thrust_n,
            s.min_tangential_thrust_n,
            s.position_error_max_m,
            s.attitude_error_max_rad,
            s.real_time_factor
        );
    }
    out
}
