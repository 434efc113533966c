//! Live parameter sets and step tests on the flight software between two cycles
//! (docs/parameters.md): applied from the next cycle without a bump, refused out of range,
//! recorded with old and new value; the reel's gains handed over once; a formation's tension
//! step on top of Eq. 39's command, bounded by the safety limits.

mod common;

use common::{CENTRE_M, RADIUS_M, SPIN_RAD_S, slot_one};
use firmware_host::{EventKind, FlightSoftware, Mode, StepAxis, StepRefusal};
use rig_api::{GyroSample, PoseFix, ReelState, Timestamp};
use testbed_config::params::{ParamRefusal, find};

const CYCLE_NS: u64 = 60_000_000;

fn formation() -> FlightSoftware {
    FlightSoftware::formation(
        &common::rig(),
        &common::gains(),
        1,
        common::circle(30.0, 0.0),
    )
    .expect("formation software arms")
}

/// Gyro, fix and reel of a body on slot 1 at `now`, its position off by `dx`.
fn sense(fsw: &mut FlightSoftware, now: Timestamp, dx: f64) {
    let (angle, _, _) = slot_one(now.as_secs_f64());
    let (s, c) = angle.sin_cos();
    fsw.on_gyro(GyroSample {
        time: now,
        counter: 0,
        rate_rad_s: SPIN_RAD_S,
        heading_rad: angle,
    });
    fsw.on_fix(PoseFix {
        simulator: 1,
        capture_time: now,
        x_m: CENTRE_M[0] + RADIUS_M * c + dx,
        y_m: CENTRE_M[1] + RADIUS_M * s,
        heading_rad: angle,
        sigma_pos_m: 0.001,
        sigma_heading_rad: 0.005,
    });
    fsw.on_reel_state(ReelState {
        time: now,
        outer_tension_n: 0.8,
        inner_tension_n: 0.5,
        length_m: 3f64.sqrt() * RADIUS_M,
        rate_m_s: 0.0,
        faults: 0,
    });
}

fn fly(fsw: &mut FlightSoftware, cycles: std::ops::Range<u64>, dx: f64) -> Vec<(f64, f64)> {
    cycles
        .map(|cycle| {
            let now = Timestamp(cycle * CYCLE_NS);
            sense(fsw, now, dx);
            let t = fsw.run_cycle(cycle, now, false);
            assert_eq!(t.mode, Mode::Running, "cycle {cycle}");
            (
                t.reel_setpoint.map_or(f64::NAN, |s| s.tension_n),
                t.demand.fx_n.hypot(t.demand.fy_n),
            )
        })
        .collect()
}

fn index(name: &str) -> usize {
    find(name).expect("a parameter").0
}

#[test]
fn a_set_applies_from_the_next_cycle_keeps_the_integrals_and_is_recorded() {
    let (mut tuned, mut twin) = (formation(), formation());
    fly(&mut tuned, 0..30, 0.004);
    fly(&mut twin, 0..30, 0.004);
    let integrals = tuned.control_integrals();
    let applied = tuned.set_param(index("FRM_K_TH"), 60.0).expect("in range");
    assert_eq!((applied.old, applied.new), (30.0, 60.0));
    assert_eq!(tuned.param(index("FRM_K_TH")), Some(60.0));
    assert_eq!(
        tuned.control_integrals(),
        integrals,
        "a set resets no integral"
    );
    let mut set = Vec::new();
    tuned.drain_events(|e| set.push(*e));
    assert!(
        set.iter().any(|e| e.kind
            == EventKind::ParamSet {
                index: index("FRM_K_TH") as u16,
                old: 30.0,
                new: 60.0
            }
            && e.detail.as_str() == "FRM_K_TH"),
        "{set:?}"
    );
    // Same inputs from here: the doubled K_theta shows in the next position cycle's demand.
    let after = fly(&mut tuned, 30..32, 0.004);
    let same = fly(&mut twin, 30..32, 0.004);
    assert!(
        after
            .iter()
            .zip(&same)
            .any(|(a, b)| (a.1 - b.1).abs() > 1e-6),
        "the set changed nothing: {after:?} {same:?}"
    );
}

#[test]
fn an_out_of_range_or_inconsistent_set_is_refused_and_changes_nothing() {
    let mut fsw = formation();
    fly(&mut fsw, 0..5, 0.0);
    assert!(matches!(
        fsw.set_param(index("ATT_KP"), 1000.0),
        Err(ParamRefusal::AboveMax { .. })
    ));
    assert_eq!(fsw.param(index("ATT_KP")), Some(10.0));
    // A low limit of 1.5 N is in range; a high limit below it is not.
    assert!(fsw.set_param(index("SAFE_TENS_LO_N"), 1.5).is_ok());
    fsw.set_param(index("SAFE_TENS_HI_N"), 1.0)
        .expect_err("high below low");
    assert_eq!(fsw.param(index("SAFE_TENS_HI_N")), Some(6.0));
}

#[test]
fn the_reels_gains_are_handed_over_once_per_change() {
    let mut fsw = formation();
    assert!(fsw.take_reel_gains_change().is_none());
    fsw.set_param(index("REEL_T_KP"), 0.01).expect("in range");
    let gains = fsw.take_reel_gains_change().expect("handed over");
    assert_eq!(gains.tension.kp_nm_per_n, 0.01);
    assert!(fsw.take_reel_gains_change().is_none(), "only once");
}

#[test]
fn a_tension_step_rides_on_eq_39_within_the_safety_limits() {
    let (mut stepped, mut twin) = (formation(), formation());
    fly(&mut stepped, 0..30, 0.0);
    fly(&mut twin, 0..30, 0.0);
    assert_eq!(
        stepped.step_test(StepAxis::Heading, 0.1),
        Err(StepRefusal::NotInThisMode),
        "the profile owns the heading"
    );
    assert_eq!(
        stepped.step_test(StepAxis::Tension, 2.5),
        Err(StepRefusal::TooLarge),
        "beyond safety.step_tension_max_n"
    );
    stepped.step_test(StepAxis::Tension, 0.3).expect("a step");
    let a = fly(&mut stepped, 30..40, 0.0);
    let b = fly(&mut twin, 30..40, 0.0);
    for (s, t) in a.iter().zip(&b) {
        assert!((s.0 - t.0 - 0.3).abs() < 1e-9, "{} against {}", s.0, t.0);
    }
    stepped.step_test(StepAxis::Tension, -0.3).expect("back");
    let a = fly(&mut stepped, 40..41, 0.0);
    let b = fly(&mut twin, 40..41, 0.0);
    assert!((a[0].0 - b[0].0).abs() < 1e-9);
}

#[test]
fn a_step_needs_running() {
    let mut fsw = formation();
    assert_eq!(
        fsw.step_test(StepAxis::Tension, 0.1),
        Err(StepRefusal::NotRunning)
    );
}
