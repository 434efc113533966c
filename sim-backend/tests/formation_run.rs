//! The three tethered simulators flown in lockstep on a floor deployment: the scenario is
//! planned, each flight software arms on its profile and flies its thrusters and reel, and
//! the run writes the formation figures, the log and the plots.

use sim_backend::runner::{FormationError, RunError, run_scenario};
use std::path::PathBuf;

fn floor_deploy_2() -> testbed_config::LoadedScenario {
    let path =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/floor-deploy-2.toml");
    testbed_config::load_scenario(&path).expect("scenario loads")
}

#[test]
fn the_formation_spinning_up_holds_its_slots_and_tension_on_the_floor() {
    let mut loaded = floor_deploy_2();
    // The first 8 s of the spin-up from 0.17 rad/s (20 s to 0.35 rad/s).
    loaded.scenario.duration_s = 8.0;
    let dir = tempfile::tempdir().expect("temp dir");
    let out = run_scenario(&loaded, dir.path(), &mut |_| {}).expect("formation runs");
    let f = out.summary.formation.clone().expect("formation figures");
    assert_eq!(f.deployment, "II");
    for s in &out.summary.simulators {
        assert_eq!(s.safe_mode, None, "simulator {} went safe", s.id);
        assert_eq!(s.floor_contacts, 0);
    }
    assert_eq!(f.slack_events, 0, "a tether went slack: {f:?}");
    assert!(f.min_floor_margin_m > 0.2, "{f:?}");
    assert!(f.air_used_fraction < 0.05, "{f:?}");
    // The bodies stay on their slots while the lines carry the centripetal load.
    assert!(f.theta_err_rms_rad < 0.02, "{f:?}");
    assert!(f.heading_err_rms_rad < 0.05, "{f:?}");
    assert!(f.max_radius_m < 0.6, "{f:?}");
    // The reels hold the tension at its command (0.39 N rising with the spin).
    assert!(f.tension_err_rms_n < 0.05, "{f:?}");
    let comparison = out
        .summary
        .formation_comparison
        .clone()
        .expect("comparison");
    assert_eq!(comparison.deployment, "I");
    for name in [
        "summary.json",
        "log.mcap",
        "formation_trajectory.png",
        "formation_theta.png",
        "formation_errors.png",
        "formation_tension.png",
        "formation_thrust.png",
        "formation_comparison.png",
    ] {
        assert!(dir.path().join(name).is_file(), "{name} not written");
    }
    let json: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("summary.json")).expect("summary"),
    )
    .expect("summary parses");
    // The keys are written whatever the run's length (8 s ends before t_sd, so the position
    // error and the thrust window are still empty here: tests/tests/formation_deployment.rs
    // judges their values over the whole deployment).
    for key in [
        "theta_err_rms_rad",
        "pos_err_rms_m",
        "tension_err_rms_N",
        "max_thrust_per_sim_N",
        "slack_events",
        "min_floor_margin_m",
        "air_used_fraction",
    ] {
        assert!(
            json["formation"].get(key).is_some(),
            "formation.{key} missing"
        );
    }
}

#[test]
fn a_simulator_off_its_slot_is_refused_before_anything_flies() {
    let mut loaded = floor_deploy_2();
    loaded.scenario.simulators[1].initial.x_m += 0.1;
    let dir = tempfile::tempdir().expect("temp dir");
    match run_scenario(&loaded, dir.path(), &mut |_| {}) {
        Err(RunError::Formation(FormationError::OffSlot { id, off_m, .. })) => {
            assert_eq!(id, loaded.scenario.simulators[1].id);
            assert!((off_m - 0.1).abs() < 1e-3, "{off_m}");
        }
        other => panic!("expected a refusal, got {other:?}"),
    }
}

#[test]
fn a_start_pose_error_within_the_bound_flies_with_its_lines_laid_at_the_actual_span() {
    let mut loaded = floor_deploy_2();
    // The first 4 s of the spin-up: long enough for a line laid at the wrong length to go
    // slack or pull the reel out of its tension band.
    loaded.scenario.duration_s = 4.0;
    loaded
        .scenario
        .deployment
        .as_mut()
        .expect("deployment")
        .start_pose_tolerance_m = 0.03;
    loaded.scenario.simulators[1].initial.x_m += 0.015;
    loaded.scenario.simulators[1].initial.y_m -= 0.015;
    loaded.scenario.simulators[2].initial.y_m += 0.01;
    let summary = sim_backend::runner::summarise_scenario(&loaded, false, false)
        .expect("a 2 cm start-pose error inside a 3 cm bound flies");
    let f = summary.formation.clone().expect("formation figures");
    assert_eq!(f.slack_events, 0, "a line started slack: {f:?}");
    assert!(f.tension_err_rms_n < 0.05, "{f:?}");
    for s in &summary.simulators {
        assert_eq!(s.safe_mode, None, "simulator {} went safe", s.id);
    }
    // Beyond the bound: refused, naming the bound.
    loaded.scenario.simulators[1].initial.x_m += 0.02;
    match sim_backend::runner::summarise_scenario(&loaded, false, false) {
        Err(RunError::Formation(e @ FormationError::OffSlot { tolerance_m, .. })) => {
            assert_eq!(tolerance_m, 0.03);
            assert!(e.to_string().contains("start_pose_tolerance_m"), "{e}");
        }
        other => panic!("expected a refusal, got {other:?}"),
    }
}

/// Fly the whole of floor-deploy-2 (seed 21) with the plant's floor slope set to `tilt_mrad`
/// in memory only: the flight software's rig carries no slope (`runner::flight_rig`), so what
/// it flies against is its estimate.
fn fly_on_slope(tilt_mrad: [f64; 2]) -> sim_backend::runner::summary::FormationFigures {
    let mut loaded = floor_deploy_2();
    loaded.rig.plant.floor_tilt_mrad = tilt_mrad;
    let dir = tempfile::tempdir().expect("temp dir");
    let out = run_scenario(&loaded, dir.path(), &mut |_| {}).expect("formation runs");
    assert!(dir.path().join("formation_tilt.png").is_file());
    let f = out.summary.formation.clone().expect("formation figures");
    assert_eq!(f.floor_tilt_true_mrad, tilt_mrad);
    assert_eq!(f.slack_events, 0, "{f:?}");
    f
}

#[test]
fn the_floor_slope_is_estimated_on_board_and_fed_forward() {
    // The shipped floor (0.15, -0.10 mrad): the slope was most of the 12 mm and 0.010 rad.
    let f = fly_on_slope([0.15, -0.10]);
    assert!(f.pos_err_rms_m <= 0.005, "{f:?}");
    assert!(f.theta_err_rms_rad <= 0.004, "{f:?}");
    // No more air than without the estimate: 0.02269 of the tank on the same seed
    // (docs/formation.md, "Floor tilt").
    assert!(f.air_used_fraction <= 0.02269, "{f:?}");
    let err = f.floor_tilt_est_err_fraction.expect("a slope");
    // The bound is 20 %; it reads about 11 %.
    assert!(
        err <= 0.15,
        "estimate {:?} against the plant's (0.15, -0.10)",
        f.floor_tilt_est_mrad
    );
    // Two slopes no file holds.
    for tilt in [[0.30, 0.20], [-0.25, 0.10]] {
        let f = fly_on_slope(tilt);
        let err = f.floor_tilt_est_err_fraction.expect("a slope");
        assert!(
            err <= 0.15,
            "estimate {:?} against {tilt:?}",
            f.floor_tilt_est_mrad
        );
        assert!(f.pos_err_rms_m <= 0.005, "{f:?}");
    }
}

#[test]
fn on_a_level_floor_the_lines_tension_errors_are_not_taken_for_slope() {
    // Each body's state also sees its neighbour's line's tension error, which turns with the
    // formation; the three estimates' mean, what the slope is, stays near zero.
    let f = fly_on_slope([0.0, 0.0]);
    let [x, y] = f.floor_tilt_est_mrad;
    assert!(
        x.hypot(y) < 0.01,
        "level floor read as {:?} mrad",
        f.floor_tilt_est_mrad
    );
    for per in &f.floor_tilt_est_per_sim_mrad {
        assert!(
            per[0].hypot(per[1]) < 0.03,
            "{:?}",
            f.floor_tilt_est_per_sim_mrad
        );
    }
    assert!(f.floor_tilt_est_err_fraction.is_none());
}
