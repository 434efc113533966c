//! Shared set-up for the plant and device tests: the station-keep scenario as loaded from the
//! repository's configuration, with knobs to switch disturbances off.
#![allow(dead_code)]

use core::time::Duration;
use rig_api::{THRUSTER_COUNT, Timestamp, ValveCommand};
use std::path::PathBuf;
use testbed_config::LoadedScenario;

/// The repository's station-keep scenario with its rig and gains.
pub fn station_keep() -> LoadedScenario {
    let path =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/station-keep.toml");
    testbed_config::load_scenario(&path).expect("station-keep scenario loads")
}

/// Station-keep with drag and tilt off, nominal thrust, simulator 1 at rest at a pose.
pub fn quiet(x_m: f64, y_m: f64, heading_deg: f64) -> LoadedScenario {
    let mut l = station_keep();
    l.rig.plant.linear_drag_n_per_m_s = 0.0;
    l.rig.plant.angular_drag_nm_per_rad_s = 0.0;
    l.rig.plant.floor_tilt_mrad = [0.0, 0.0];
    let sim = &mut l.scenario.simulators[0];
    sim.initial.x_m = x_m;
    sim.initial.y_m = y_m;
    sim.initial.heading_deg = heading_deg;
    sim.true_thrust_scale = None;
    l
}

/// 1 ms in nanoseconds.
pub const MS: u64 = 1_000_000;

/// A schedule opening the given valves for `on_ms` from `start_ns`.
pub fn pulse(cycle: u64, start_ns: u64, valves: &[usize], on_ms: u64) -> ValveCommand {
    let mut cmd = ValveCommand::all_closed(cycle, Timestamp(start_ns));
    for &v in valves {
        cmd.on_time[v] = Duration::from_millis(on_ms);
    }
    cmd
}

/// Every valve index.
pub fn all_valves() -> [usize; THRUSTER_COUNT] {
    core::array::from_fn(|i| i)
}

/// Give every valve the same open and close delays, so opposed pairs start and stop together
/// (the rig's valves differ by a fraction of a millisecond, which leaks a little torque).
pub fn equal_delays(l: &mut LoadedScenario) {
    for th in &mut l.rig.thrusters {
        th.open_delay_ms = 6.0;
        th.close_delay_ms = 4.0;
    }
}
