//! A loop that was stopped and comes back (SIGSTOP, a debugger, a starved machine) latches
//! Safe with `LoopStalled` instead of flying on its old plan: cycles skipped for longer than
//! `safety.loop_stall_ms` trip it; a skip within it does not.

mod common;

use firmware_host::{FlightSoftware, Mode, ReferenceTrajectory, SafeReason};
use rig_api::{GyroSample, PoseFix, Timestamp};

const T_NS: u64 = 60_000_000;

fn feed(fsw: &mut FlightSoftware, cycle: u64) {
    let now = Timestamp(cycle * T_NS);
    fsw.on_gyro(GyroSample {
        time: now,
        counter: u32::try_from(cycle).unwrap_or(0),
        rate_rad_s: 0.0,
        heading_rad: 0.0,
    });
    fsw.on_fix(PoseFix {
        simulator: 1,
        capture_time: Timestamp(now.0.saturating_sub(20_000_000)),
        x_m: 2.5,
        y_m: 1.5,
        heading_rad: 0.0,
        sigma_pos_m: 0.001,
        sigma_heading_rad: 0.005,
    });
}

fn active_software() -> FlightSoftware {
    let mut fsw = FlightSoftware::new(
        &common::rig(),
        &common::gains(),
        1,
        ReferenceTrajectory::hold(2.5, 1.5, 0.0),
    )
    .expect("builds");
    for cycle in 1..=20 {
        feed(&mut fsw, cycle);
        fsw.run_cycle(cycle, Timestamp(cycle * T_NS), false);
    }
    assert_eq!(fsw.mode(), Mode::Running);
    fsw
}

#[test]
fn a_gap_longer_than_the_stall_limit_latches_safe_and_a_shorter_one_does_not() {
    let rig = common::rig();
    let limit_cycles = (rig.safety.loop_stall_ms * 1e6 / T_NS as f64).floor() as u64;
    assert!(
        limit_cycles >= 2,
        "the shipped limit allows one skipped cycle"
    );

    // Skipping up to the limit (an overrun or two) keeps flying.
    let mut fsw = active_software();
    let resumed = 20 + limit_cycles;
    feed(&mut fsw, resumed);
    fsw.run_cycle(resumed, Timestamp(resumed * T_NS), true);
    assert_eq!(
        fsw.mode(),
        Mode::Running,
        "{:?}",
        fsw.telemetry().safe_reason
    );

    // A second's stop, with fresh samples waiting when it resumes: Safe, and the valves shut.
    let mut fsw = active_software();
    let resumed = 20 + 17;
    feed(&mut fsw, resumed);
    let t = fsw.run_cycle(resumed, Timestamp(resumed * T_NS), true);
    assert_eq!(t.mode, Mode::SafeHold);
    assert_eq!(t.safe_reason, Some(SafeReason::LoopStalled));
    assert!(t.valves.on_time.iter().all(|d| d.is_zero()));
    // Latched: fresh samples afterwards do not bring it back.
    for cycle in resumed + 1..resumed + 10 {
        feed(&mut fsw, cycle);
        fsw.run_cycle(cycle, Timestamp(cycle * T_NS), false);
    }
    assert_eq!(fsw.mode(), Mode::SafeHold);
}
