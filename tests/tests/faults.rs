//! Every fault path ends with the valves closed and the reason recorded.

use sim_backend::runner::{run_scenario, summary::SimulatorSummary};
use std::path::Path;
use testbed_config::{Fault, FaultKind, LoadedScenario};

fn station_keep_with(kind: FaultKind, at_s: f64) -> LoadedScenario {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/station-keep.toml");
    let mut loaded = testbed_config::load_scenario(&path).expect("scenario loads");
    loaded.scenario.duration_s = at_s + 10.0;
    loaded.scenario.settle_s = 5.0;
    loaded.scenario.faults = vec![Fault {
        simulator: 1,
        at_s,
        kind,
        for_s: None,
        offset_n: None,
    }];
    loaded
}

fn run(loaded: &LoadedScenario) -> SimulatorSummary {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = run_scenario(loaded, dir.path(), &mut |_| {}).expect("run");
    out.summary.simulators[0].clone()
}

/// The safe mode trips within the timeout (plus a cycle of slack) and no valve opens after.
fn assert_safe_after(sim: &SimulatorSummary, fault_at_s: f64, timeout_s: f64, why: &str) {
    let reason = sim
        .safe_mode
        .as_deref()
        .expect("the fault must trip the safe mode");
    assert!(
        reason.starts_with(why),
        "tripped for the wrong reason: {reason}"
    );
    let at = sim.safe_mode_at_s.expect("trip time recorded");
    assert!(
        at >= fault_at_s && at <= fault_at_s + timeout_s + 0.13,
        "tripped at {at} s for a fault at {fault_at_s} s ({reason})"
    );
    assert_eq!(
        sim.valve_open_in_safe_mode_s,
        Some(0.0),
        "a valve was open after the safe mode tripped ({reason})"
    );
}

#[test]
fn camera_loss_trips_safe_mode_and_closes_valves() {
    let loaded = station_keep_with(FaultKind::CameraLoss, 20.0);
    let timeout = loaded.rig.safety.fix_timeout_ms * 1e-3;
    assert_safe_after(&run(&loaded), 20.0, timeout, "StaleFix");
}

#[test]
fn frozen_pose_is_not_flown_on() {
    // The server keeps resending its last fix: the capture time gives it away.
    let loaded = station_keep_with(FaultKind::FrozenPose, 20.0);
    let timeout = loaded.rig.safety.fix_timeout_ms * 1e-3;
    assert_safe_after(&run(&loaded), 20.0, timeout, "StaleFix");
}

#[test]
fn gyro_loss_trips_safe_mode_and_closes_valves() {
    let loaded = station_keep_with(FaultKind::GyroLoss, 20.0);
    let timeout = loaded.rig.safety.gyro_timeout_ms * 1e-3;
    assert_safe_after(&run(&loaded), 20.0, timeout, "StaleGyro");
}

#[test]
fn a_stalled_loop_is_caught_by_the_valve_deadman() {
    let loaded = station_keep_with(FaultKind::LoopStall, 20.0);
    let sim = run(&loaded);
    // The last schedule goes out at the first cycle boundary after the stall begins (the
    // loop that was waiting for it still runs that cycle); the deadman closes the bank once
    // `valve_deadman_cycles` cycles pass without another.
    let timing = &loaded.rig.timing;
    let cycle_s = f64::from(timing.control_cycle_ms) * 1e-3;
    let deadman_s = f64::from(timing.valve_deadman_cycles) * cycle_s;
    let tripped = sim
        .first_deadman_trip_s
        .expect("the deadman must close the valves by itself");
    assert!(
        tripped >= 20.0 + deadman_s - 1e-6 && tripped <= 20.0 + cycle_s + deadman_s + 1e-6,
        "deadman tripped at {tripped} s for a loop stalled at 20 s ({deadman_s} s deadman)"
    );
    assert_eq!(
        sim.valve_open_after_deadman_s,
        Some(0.0),
        "a valve was open after the deadman closed the bank"
    );
    assert_eq!(sim.deadman_trips, 1);
    assert_eq!(sim.floor_contacts, 0);
}

#[test]
fn no_fault_no_safe_mode() {
    let mut loaded = station_keep_with(FaultKind::CameraLoss, 20.0);
    loaded.scenario.faults.clear();
    let sim = run(&loaded);
    assert_eq!(sim.safe_mode, None);
    assert_eq!(sim.deadman_trips, 0);
}
