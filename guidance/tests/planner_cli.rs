//! The `formation-planner` command end to end: files written, plan.json's keys, and clear
//! failures on bad input.

use std::path::{Path, PathBuf};
use std::process::Command;

fn scenario(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../configs/scenarios")
        .join(name)
}

fn planner() -> Command {
    Command::new(env!("CARGO_BIN_EXE_formation-planner"))
}

#[test]
fn plans_the_paper_case_into_profiles_plots_and_plan_json() {
    let out = tempfile::tempdir().expect("tempdir");
    let status = planner()
        .arg(scenario("paper-orbit.toml"))
        .arg("--out")
        .arg(out.path())
        .status()
        .expect("runs");
    assert!(status.success());
    let json: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.path().join("plan.json")).expect("plan.json"),
    )
    .expect("valid JSON");
    assert_eq!(json["deployment"], "II");
    for key in [
        "H_all_Nms",
        "F1_N",
        "F2_N",
        "T_s_N",
        "T_e_N",
        "max_ff_thrust_per_sim_N",
        "tension_min_N",
        "tension_max_N",
    ] {
        assert!(json[key].is_f64(), "{key} missing or not a number: {json}");
    }
    let t_s = json["T_s_N"].as_f64().expect("number");
    assert!((t_s - 2.0 / 3.0_f64.sqrt()).abs() < 1e-12);
    for id in 1..=3 {
        let text = std::fs::read_to_string(out.path().join(format!("profile-sim{id}.csv")))
            .expect("profile");
        let p = guidance::profile::parse_profile(&text).expect("parses");
        assert_eq!(p.header.simulator_id, id);
        assert_eq!(p.samples.len(), 16_667);
    }
    for png in [
        "radius",
        "spin",
        "momentum",
        "tension",
        "feedforward",
        "trajectory",
    ] {
        let bytes = std::fs::read(out.path().join(format!("{png}.png"))).expect("png");
        assert!(bytes.starts_with(b"\x89PNG"), "{png}.png is not a PNG");
        assert!(bytes.len() > 10_000, "{png}.png looks empty");
    }
}

#[test]
fn kind_flag_overrides_the_scenario() {
    let out = tempfile::tempdir().expect("tempdir");
    let status = planner()
        .arg(scenario("paper-orbit.toml"))
        .args(["--kind", "I", "--no-plots", "--out"])
        .arg(out.path())
        .status()
        .expect("runs");
    assert!(status.success());
    let json: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.path().join("plan.json")).expect("plan.json"),
    )
    .expect("valid JSON");
    assert_eq!(json["deployment"], "I");
    assert!((json["F1_N"].as_f64().expect("F1") - 2369.00016 / 7302.5).abs() < 1e-9);
    assert!(!out.path().join("radius.png").exists());
}

#[test]
fn a_scenario_without_a_deployment_fails_with_a_clear_message() {
    let out = tempfile::tempdir().expect("tempdir");
    let result = planner()
        .arg(scenario("station-keep.toml"))
        .arg("--out")
        .arg(out.path())
        .output()
        .expect("runs");
    assert!(!result.status.success());
    let err = String::from_utf8_lossy(&result.stderr);
    assert!(err.contains("no [deployment] section"), "{err}");

    let result = planner()
        .arg(scenario("no-such-file.toml"))
        .arg("--out")
        .arg(out.path())
        .output()
        .expect("runs");
    assert!(!result.status.success());
    assert!(String::from_utf8_lossy(&result.stderr).contains("cannot read"));
}
