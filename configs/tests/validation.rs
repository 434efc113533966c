//! Every kind of bad input gets an error that names the file, the key and the reason.

use std::path::{Path, PathBuf};
use testbed_config::{ConfigError, load_gains, load_rig, load_scenario};

fn configs_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).to_path_buf()
}

/// Copy the shipped rig file with one textual edit into a temp dir and load it.
fn rig_with(from: &str, to: &str) -> (tempfile::TempDir, PathBuf, Result<(), ConfigError>) {
    let text = std::fs::read_to_string(configs_dir().join("rig.toml")).expect("shipped rig");
    assert!(
        text.contains(from),
        "test edit target `{from}` not in rig.toml"
    );
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("rig.toml");
    std::fs::write(&path, text.replacen(from, to, 1)).expect("write");
    let result = load_rig(&path).map(|_| ());
    (dir, path, result)
}

fn message(err: &ConfigError) -> String {
    err.to_string()
}

#[test]
fn shipped_files_load() {
    let mut scenarios: Vec<_> = std::fs::read_dir(configs_dir().join("scenarios"))
        .expect("scenarios folder")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    scenarios.sort();
    assert!(scenarios.len() >= 6, "{scenarios:?}");
    for s in &scenarios {
        let loaded = load_scenario(s).unwrap_or_else(|e| panic!("{}: {e}", s.display()));
        assert_eq!(loaded.sources.len(), 3);
        assert_eq!(loaded.rig.thrusters.len(), 8);
    }
    load_gains(&configs_dir().join("gains.toml")).expect("gains");
}

#[test]
fn wrong_type_names_file_and_key() {
    let (_d, path, r) = rig_with("mass_kg = 42.0", "mass_kg = \"heavy\"");
    let e = r.expect_err("a string mass must be refused");
    let m = message(&e);
    assert!(matches!(e, ConfigError::Parse { .. }), "{m}");
    assert!(m.contains(&path.display().to_string()), "{m}");
    assert!(m.contains("body.mass_kg"), "{m}");
    assert!(m.contains("invalid type"), "{m}");
}

#[test]
fn unknown_key_is_refused() {
    let (_d, _p, r) = rig_with("mass_kg = 42.0", "mass_kg = 42.0\nmass_lb = 92.6");
    let m = message(&r.expect_err("unknown key must be refused"));
    assert!(m.contains("body"), "{m}");
    assert!(m.contains("unknown field `mass_lb`"), "{m}");
}

#[test]
fn negative_mass_is_out_of_range() {
    let (_d, _p, r) = rig_with("mass_kg = 42.0", "mass_kg = -42.0");
    let e = r.expect_err("negative mass must be refused");
    assert!(matches!(e, ConfigError::Invalid { .. }));
    let p = e.problems();
    assert_eq!(p.len(), 1, "{p:?}");
    assert_eq!(p[0].key, "body.mass_kg");
    assert!(p[0].reason.contains("greater than 0"), "{}", p[0].reason);
}

#[test]
fn min_on_time_longer_than_cycle_is_refused() {
    let (_d, _p, r) = rig_with("min_on_time_ms = 8", "min_on_time_ms = 75");
    let p = r.expect_err("must be refused").problems();
    assert_eq!(p[0].key, "valves.min_on_time_ms");
    assert!(
        p[0].reason.contains("shorter than the control cycle"),
        "{}",
        p[0].reason
    );
}

#[test]
fn zero_thruster_direction_is_refused() {
    let (_d, _p, r) = rig_with("direction = [0.0, -1.0]", "direction = [0.0, 0.0]");
    let p = r.expect_err("must be refused").problems();
    assert_eq!(p[0].key, "thrusters[6].direction");
    assert!(p[0].reason.contains("non-zero"), "{}", p[0].reason);
}

#[test]
fn every_problem_is_listed_at_once() {
    let text = std::fs::read_to_string(configs_dir().join("rig.toml")).expect("rig");
    let text = text
        .replacen("mass_kg = 42.0", "mass_kg = 0.0", 1)
        .replacen("inertia_kg_m2 = 2.3", "inertia_kg_m2 = -1.0", 1);
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("rig.toml");
    std::fs::write(&path, text).expect("write");
    let e = load_rig(&path).expect_err("refused");
    let keys: Vec<_> = e.problems().into_iter().map(|p| p.key).collect();
    assert_eq!(keys, ["body.mass_kg", "body.inertia_kg_m2"]);
}

#[test]
fn toml_syntax_error_names_the_line() {
    let (_d, path, r) = rig_with("mass_kg = 42.0", "mass_kg = = 42.0");
    let m = message(&r.expect_err("refused"));
    assert!(m.contains(&path.display().to_string()), "{m}");
    assert!(m.contains("line"), "{m}");
}

#[test]
fn missing_file_names_the_file() {
    let e = load_rig(Path::new("/nonexistent/rig.toml")).expect_err("refused");
    assert!(message(&e).contains("/nonexistent/rig.toml"));
}

#[test]
fn scenario_off_the_floor_and_unknown_simulator_are_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let text = std::fs::read_to_string(configs_dir().join("scenarios/station-keep.toml"))
        .expect("read")
        .replace(
            "\"../rig.toml\"",
            &format!("{:?}", configs_dir().join("rig.toml")),
        )
        .replace(
            "\"../gains.toml\"",
            &format!("{:?}", configs_dir().join("gains.toml")),
        )
        .replace("id = 1", "id = 7")
        .replace("x_m = 2.55", "x_m = 6.0");
    let path = dir.path().join("s.toml");
    std::fs::write(&path, text).expect("write");
    let e = load_scenario(&path).expect_err("refused");
    let keys: Vec<_> = e.problems().into_iter().map(|p| p.key).collect();
    assert_eq!(keys, ["simulators[0].id", "simulators[0].initial"], "{e}");
}

#[test]
fn unknown_reference_kind_is_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let text = std::fs::read_to_string(configs_dir().join("scenarios/station-keep.toml"))
        .expect("read")
        .replace("kind = \"hold\"", "kind = \"hover\"");
    let path = dir.path().join("s.toml");
    std::fs::write(&path, text).expect("write");
    let m = message(&load_scenario(&path).expect_err("refused"));
    assert!(m.contains("simulators[0].reference"), "{m}");
    assert!(m.contains("hover"), "{m}");
}

#[test]
fn a_reel_stop_that_could_not_come_to_rest_is_refused() {
    let (_d, _p, r) = rig_with("rest_time_ms = 100", "rest_time_ms = 5");
    let p = r.expect_err("a rest shorter than a loop period").problems();
    assert_eq!(p[0].key, "reel.brake.rest_time_ms");
    let (_d, _p, r) = rig_with("stop_timeout_ms = 2000", "stop_timeout_ms = 100");
    let p = r
        .expect_err("a timeout no longer than the rest time")
        .problems();
    assert_eq!(p[0].key, "reel.brake.stop_timeout_ms");
    let (_d, _p, r) = rig_with("rest_speed_m_s = 0.0005", "rest_speed_m_s = 0.5");
    let p = r
        .expect_err("a rest speed above the reel's top speed")
        .problems();
    assert_eq!(p[0].key, "reel.brake.rest_speed_m_s");
    let (_d, _p, r) = rig_with(
        "stop_deceleration_m_s2 = 0.03",
        "stop_deceleration_m_s2 = 0.0",
    );
    let p = r.expect_err("a stop that never slows").problems();
    assert_eq!(p[0].key, "reel.brake.stop_deceleration_m_s2");
}

#[test]
fn a_negative_reel_stop_gain_is_refused() {
    let text = std::fs::read_to_string(configs_dir().join("gains.toml")).expect("gains");
    let from = "speed_gain_n_s_per_m = 80.0";
    assert!(text.contains(from));
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("gains.toml");
    std::fs::write(
        &path,
        text.replacen(from, "speed_gain_n_s_per_m = -80.0", 1),
    )
    .expect("write");
    let p = load_gains(&path).expect_err("refused").problems();
    assert_eq!(p[0].key, "reel.stop.speed_gain_n_s_per_m");
}

#[test]
fn a_held_tension_command_out_of_range_is_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let text = std::fs::read_to_string(configs_dir().join("scenarios/floor-spinup.toml"))
        .expect("read")
        .replace(
            "\"../rig.toml\"",
            &format!("{:?}", configs_dir().join("rig.toml")),
        )
        .replace(
            "\"../gains.toml\"",
            &format!("{:?}", configs_dir().join("gains.toml")),
        );
    assert!(text.contains("min_tension_command_n = 0.7"));
    let path = dir.path().join("s.toml");
    for bad in ["-0.5", "0.0", "12.0", "nan"] {
        std::fs::write(
            &path,
            text.replace(
                "min_tension_command_n = 0.7",
                &format!("min_tension_command_n = {bad}"),
            ),
        )
        .expect("write");
        let e = load_scenario(&path).expect_err("refused");
        let keys: Vec<_> = e.problems().into_iter().map(|p| p.key).collect();
        assert_eq!(keys, ["deployment.min_tension_command_n"], "{bad}: {e}");
    }
    std::fs::write(
        &path,
        text.replace(
            "min_tension_command_n = 0.7",
            "min_tension_command_n = 0.7\nmin_tension_command_lbf = 0.16",
        ),
    )
    .expect("write");
    let m = message(&load_scenario(&path).expect_err("an unknown key is refused"));
    assert!(m.contains("min_tension_command_lbf"), "{m}");
}
