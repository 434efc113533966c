//! The shipped scenarios, flown in lockstep against the simulated rig, meet their figures.

use sim_backend::runner::{RunOutput, run_scenario};
use std::path::{Path, PathBuf};

fn scenario(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../configs/scenarios")
        .join(name)
}

fn run(name: &str, out: &Path) -> RunOutput {
    let loaded = testbed_config::load_scenario(&scenario(name)).expect("scenario loads");
    run_scenario(&loaded, out, &mut |_| {}).expect("scenario runs")
}

#[test]
fn station_keep_holds_the_floor_centre() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = run("station-keep.toml", dir.path());
    let s = &out.summary;
    assert_eq!(s.simulators.len(), 1);
    let sim = &s.simulators[0];
    assert!(
        sim.safe_mode.is_none(),
        "went to safe mode: {:?}",
        sim.safe_mode
    );
    assert!(
        sim.pos_err_rms_m <= 0.005,
        "pos rms {} m",
        sim.pos_err_rms_m
    );
    assert!(
        sim.pos_err_max_m <= 0.015,
        "pos max {} m",
        sim.pos_err_max_m
    );
    assert!(
        sim.heading_err_rms_rad <= 0.005,
        "heading rms {} rad",
        sim.heading_err_rms_rad
    );
    assert_eq!(sim.floor_contacts, 0);
    assert_eq!(s.cycles, 2000);
    assert!(sim.valve_open_s > 0.0, "the thrusters must have worked");
    for file in [
        "summary.json",
        "log.mcap",
        "trajectory.png",
        "sim1_tracking_error.png",
        "sim1_thrusters.png",
    ] {
        let meta = std::fs::metadata(dir.path().join(file)).expect(file);
        assert!(meta.len() > 0, "{file} is empty");
    }
}

#[test]
fn slew_reaches_its_target_within_40_s_and_stays() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = run("slew.toml", dir.path());
    let sim = &out.summary.simulators[0];
    assert!(
        sim.safe_mode.is_none(),
        "went to safe mode: {:?}",
        sim.safe_mode
    );
    let reached = sim.target_reached_s.expect("never settled at the target");
    assert!(reached <= 40.0, "at the target only from {reached} s");
    assert!(sim.final_pos_err_m <= 0.01);
    assert!(sim.final_heading_err_rad <= 0.5f64.to_radians());
    assert_eq!(sim.floor_contacts, 0);
}
