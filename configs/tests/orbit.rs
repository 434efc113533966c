//! configs/orbit.toml: the shipped orbit case loads; unknown keys, bad ranges and an
//! integration step too long for the tether are refused with their keys.

use std::path::{Path, PathBuf};
use testbed_config::ConfigError;
use testbed_config::orbit::load_orbit;

fn shipped() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("orbit.toml")
}

fn variant(dir: &Path, from: &str, to: &str) -> PathBuf {
    let text = std::fs::read_to_string(shipped()).expect("orbit.toml");
    assert!(text.contains(from), "{from} not in orbit.toml");
    let path = dir.join("orbit.toml");
    std::fs::write(&path, text.replacen(from, to, 1)).expect("write");
    path
}

fn keys(e: ConfigError) -> Vec<String> {
    match e {
        ConfigError::Invalid { problems, .. } => problems.into_iter().map(|p| p.key).collect(),
        ConfigError::Parse { problem, .. } => vec![problem.key],
        other => panic!("unexpected {other}"),
    }
}

#[test]
fn the_shipped_orbit_case_is_the_papers() {
    let (case, _) = load_orbit(&shipped()).expect("orbit.toml loads");
    assert_eq!(case.tether.elements, 15);
    assert!((case.tether.element_length_m() - 64.0 / 15.0).abs() < 1e-12);
    assert!((case.tether.element_mass_kg() - 7.4667e-3).abs() < 1e-6);
    // n = sqrt(mu / (R_e + H)^3) for 800 km.
    assert!((case.orbit.mean_motion_rad_s() - 1.0381e-3).abs() < 1e-6);
    // The scenario names it.
    let scenario = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/paper-orbit.toml");
    let loaded = testbed_config::load_scenario(&scenario).expect("paper-orbit loads");
    assert_eq!(loaded.scenario.orbit, Some(PathBuf::from("../orbit.toml")));
}

#[test]
fn bad_orbit_files_are_refused_with_their_keys() {
    let dir = tempfile::tempdir().expect("tempdir");
    let unknown = variant(dir.path(), "elements = 15", "elements = 15\nsegments = 3");
    assert_eq!(
        keys(load_orbit(&unknown).expect_err("refused")),
        ["tether.segments"]
    );
    // 60 elements of 1.07 m ring at 3600 rad/s: 1 ms is too long a step for them.
    let stiff = variant(dir.path(), "elements = 15", "elements = 60");
    assert_eq!(
        keys(load_orbit(&stiff).expect_err("refused")),
        ["integration.step_ms"]
    );
    let uneven = variant(
        dir.path(),
        "control_period_ms = 10.0",
        "control_period_ms = 10.5",
    );
    // Neither a whole number of 1 ms steps nor a divisor of the 100 ms trace period.
    assert_eq!(
        keys(load_orbit(&uneven).expect_err("refused")),
        [
            "integration.control_period_ms",
            "integration.trace_period_ms"
        ]
    );
    let tilt = variant(
        dir.path(),
        "spin_axis_tilt_deg = 45.0",
        "spin_axis_tilt_deg = 135.0",
    );
    assert_eq!(
        keys(load_orbit(&tilt).expect_err("refused")),
        ["orbit.spin_axis_tilt_deg"]
    );
}
