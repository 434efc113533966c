//! The tension loop's modes and fault reactions, on synthetic register inputs.

use reel_driver::controller::{Reaction, ReelController, ReelEvent, flags};
use reel_driver::registers::{self, ENABLE_A, ENABLE_B, Inputs, fault};
use rig_api::{ReelMode, ReelSetpoint};
use std::path::Path;
use testbed_config::reel::{ReelGains, ReelRig};

fn config() -> (ReelRig, ReelGains) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    let (rig, _) = testbed_config::load_rig(&dir.join("rig.toml")).expect("rig");
    let (gains, _) = testbed_config::load_gains(&dir.join("gains.toml")).expect("gains");
    (rig.reel.expect("reel"), gains.reel.expect("reel gains"))
}

/// Inputs that read `inner` and `outer` newtons through the configured calibration.
fn inputs(rig: &ReelRig, inner: f64, outer: f64, encoder: i32) -> Inputs {
    let counts = |c: &testbed_config::reel::GaugeCalibration, t: f64| {
        (c.offset_counts + c.scale_counts_per_n * t).round() as u16
    };
    Inputs {
        gauge_counts: [
            counts(&rig.gauge_a, inner),
            counts(&rig.gauge_b, outer),
            counts(&rig.gauge_c, outer),
        ],
        encoder_count: encoder,
        ..Inputs::default()
    }
}

fn tension(t: f64) -> ReelSetpoint {
    ReelSetpoint {
        mode: ReelMode::Tension,
        tension_n: t,
        speed_m_s: 0.0,
    }
}

const DT: f64 = 0.01;

#[test]
fn stop_and_brake_turn_the_motors_off() {
    let (rig, gains) = config();
    let mut c = ReelController::new(&rig, &gains);
    let sp = ReelSetpoint {
        mode: ReelMode::Brake,
        ..tension(1.0)
    };
    let r = c.step(&inputs(&rig, 1.0, 1.0, 0), &sp, DT);
    assert_eq!(r.outputs.enable, 0);
    assert!(r.outputs.brake);
    assert_eq!(r.outputs.command_ma, [0, 0]);
    let sp = ReelSetpoint {
        mode: ReelMode::Stop,
        ..tension(1.0)
    };
    let r = c.step(&inputs(&rig, 1.0, 1.0, 0), &sp, DT);
    assert_eq!(r.outputs.enable, 0);
    assert!(!r.outputs.brake);
}

#[test]
fn tension_mode_feeds_forward_and_corrects_the_error() {
    let (rig, gains) = config();
    let mut c = ReelController::new(&rig, &gains);
    let at_setpoint = c.step(&inputs(&rig, 1.0, 2.0, 0), &tension(2.0), DT);
    assert_eq!(at_setpoint.outputs.enable, ENABLE_A | ENABLE_B);
    assert!(!at_setpoint.outputs.brake);
    // Feed-forward: (2 N - 1 N inner) x drum radius on motor B.
    let ff = (2.0 - gains.inner.setpoint_n) * rig.drum_radius_m;
    assert!(
        (at_setpoint.torque_nm[1] - ff).abs() < 1e-3,
        "{at_setpoint:?}"
    );
    // Outer tension too low: motor B pulls harder (reel-in positive).
    let mut c = ReelController::new(&rig, &gains);
    c.step(&inputs(&rig, 1.0, 2.0, 0), &tension(2.0), DT);
    let mut last = 0.0;
    for _ in 0..20 {
        last = c
            .step(&inputs(&rig, 1.0, 1.5, 0), &tension(2.0), DT)
            .torque_nm[1];
    }
    assert!(last > ff, "torque {last} should exceed feed-forward {ff}");
    // Set-point outside the limits is clamped to T_max.
    let mut c = ReelController::new(&rig, &gains);
    let mut sp_seen = 0.0;
    for _ in 0..100 {
        sp_seen = c
            .step(&inputs(&rig, 1.0, 2.0, 0), &tension(50.0), DT)
            .tension_setpoint_n;
    }
    assert_eq!(sp_seen, rig.limits.tension_max_n);
}

#[test]
fn inner_tension_low_makes_motor_a_wind_harder() {
    let (rig, gains) = config();
    let mut c = ReelController::new(&rig, &gains);
    let ok = c
        .step(&inputs(&rig, 1.0, 1.0, 0), &tension(1.0), DT)
        .torque_nm[0];
    let mut low = ok;
    for _ in 0..10 {
        low = c
            .step(&inputs(&rig, 0.3, 1.0, 0), &tension(1.0), DT)
            .torque_nm[0];
    }
    assert!(low > ok + 0.01, "motor A torque {low} vs {ok}");
}

#[test]
fn slack_is_detected_after_its_time_and_taken_up() {
    let (rig, gains) = config();
    let mut c = ReelController::new(&rig, &gains);
    c.step(&inputs(&rig, 1.0, 1.0, 0), &tension(1.0), DT);
    let needed = (f64::from(rig.limits.slack_time_ms) * 1e-3 / DT).round() as usize;
    let mut detected_at = None;
    for k in 1..=needed + 2 {
        let r = c.step(&inputs(&rig, 1.0, 0.0, 0), &tension(1.0), DT);
        if let Some(ReelEvent::SlackDetected(_)) = r.event {
            detected_at = Some(k);
            assert!(r.measurements.faults & flags::SLACK != 0);
        }
    }
    assert_eq!(
        detected_at,
        Some(needed),
        "slack after exactly {needed} periods"
    );
    assert_eq!(c.counters().slack_events, 1);
    assert_eq!(c.reaction(), Some(Reaction::SlackTakeUp));
    // Taking up: motor B's torque exceeds what the inner tension pulls back with (net
    // reel-in) while the encoder shows no motion yet.
    let r = c.step(&inputs(&rig, 1.0, 0.0, 0), &tension(1.0), DT);
    let inner_pull = -gains.inner.setpoint_n * rig.drum_radius_m;
    assert!(
        r.torque_nm[1] > inner_pull,
        "{} vs {inner_pull}",
        r.torque_nm[1]
    );
    // Taut again: recovery, back to tension mode, one event only.
    let back = rig.limits.slack_tension_n + rig.limits.recovery_margin_n + 0.05;
    let r = c.step(&inputs(&rig, 1.0, back, 0), &tension(1.0), DT);
    assert_eq!(r.event, Some(ReelEvent::Recovered(Reaction::SlackTakeUp)));
    assert_eq!(c.reaction(), None);
    assert_eq!(c.counters().slack_events, 1);
}

#[test]
fn a_short_dip_is_not_slack() {
    let (rig, gains) = config();
    let mut c = ReelController::new(&rig, &gains);
    let needed = (f64::from(rig.limits.slack_time_ms) * 1e-3 / DT).round() as usize;
    for _ in 0..3 {
        for _ in 0..needed - 1 {
            c.step(&inputs(&rig, 1.0, 0.0, 0), &tension(1.0), DT);
        }
        c.step(&inputs(&rig, 1.0, 1.0, 0), &tension(1.0), DT);
    }
    assert_eq!(c.counters().slack_events, 0);
}

#[test]
fn over_tension_pays_out() {
    let (rig, gains) = config();
    let mut c = ReelController::new(&rig, &gains);
    let high = rig.limits.over_tension_n + 0.5;
    let mut seen = false;
    for _ in 0..20 {
        let r = c.step(&inputs(&rig, 1.0, high, 0), &tension(2.0), DT);
        seen |= matches!(r.event, Some(ReelEvent::OverTensionDetected(_)));
    }
    assert!(seen);
    assert_eq!(c.reaction(), Some(Reaction::OverTensionPayOut));
    assert_eq!(c.counters().over_tension_events, 1);
    // Paying out: motor B torque below the load it holds (net pay-out).
    let r = c.step(&inputs(&rig, 1.0, high, 0), &tension(2.0), DT);
    let load = (high - gains.inner.setpoint_n) * rig.drum_radius_m;
    assert!(r.torque_nm[1] < load, "{} vs {load}", r.torque_nm[1]);
    assert!(r.measurements.faults & flags::OVER_TENSION != 0);
}

#[test]
fn mode_change_is_bumpless() {
    let (rig, gains) = config();
    let mut c = ReelController::new(&rig, &gains);
    let mut last = 0.0;
    for _ in 0..50 {
        last = c
            .step(&inputs(&rig, 1.0, 1.2, 0), &tension(1.5), DT)
            .torque_nm[1];
    }
    let speed = ReelSetpoint {
        mode: ReelMode::Speed,
        tension_n: 1.5,
        speed_m_s: 0.0,
    };
    let first = c.step(&inputs(&rig, 1.0, 1.2, 0), &speed, DT).torque_nm[1];
    let step_limit = gains.tension.output_rate_limit_nm_per_s * DT + 1e-12;
    assert!((first - last).abs() <= step_limit, "{first} after {last}");
    let back = c
        .step(&inputs(&rig, 1.0, 1.2, 0), &tension(1.5), DT)
        .torque_nm[1];
    assert!((back - first).abs() <= step_limit, "{back} after {first}");
}

#[test]
fn pay_out_speed_mode_drives_outward_and_length_follows_the_encoder() {
    let (rig, gains) = config();
    let mut c = ReelController::new(&rig, &gains);
    let sp = ReelSetpoint {
        mode: ReelMode::Speed,
        tension_n: 1.0,
        speed_m_s: 0.1,
    };
    let mut r = c.step(&inputs(&rig, 1.0, 1.0, 0), &sp, DT);
    for _ in 0..20 {
        r = c.step(&inputs(&rig, 1.0, 1.0, 0), &sp, DT);
    }
    let hold = (1.0 - gains.inner.setpoint_n) * rig.drum_radius_m;
    assert!(
        r.torque_nm[1] < hold,
        "pay-out torque {} vs hold {hold}",
        r.torque_nm[1]
    );
    // Unwinding one spool turn pays out about one circumference.
    let l0 = r.measurements.length_m;
    let turn = -(rig.encoder_counts_per_rev as i32);
    let r = c.step(&inputs(&rig, 1.0, 1.0, turn), &sp, DT);
    let circumference = std::f64::consts::TAU * r.measurements.spool_radius_m;
    assert!(((r.measurements.length_m - l0) - circumference).abs() < 1e-3);
    assert!(
        r.measurements.rate_m_s > 0.0,
        "paying out is a positive rate"
    );
}

fn brake() -> ReelSetpoint {
    ReelSetpoint {
        mode: ReelMode::Brake,
        ..tension(1.0)
    }
}

/// A controller holding 1 N while the line pays out one encoder count (about 3 mm/s) a
/// period; returns it and the last count.
fn paying_out(rig: &ReelRig, gains: &ReelGains) -> (ReelController, i32) {
    let mut c = ReelController::new(rig, gains);
    let mut count = 0;
    for _ in 0..50 {
        count -= 1;
        c.step(&inputs(rig, 1.0, 1.0, count), &tension(1.0), DT);
    }
    (c, count)
}

fn periods(ms: u32) -> usize {
    (f64::from(ms) * 1e-3 / DT).round() as usize
}

#[test]
fn brake_on_a_moving_line_slows_it_to_rest_before_the_brake_engages() {
    let (rig, gains) = config();
    let (mut c, mut count) = paying_out(&rig, &gains);
    // The line keeps paying out for a few periods: the loop stays on, brake released.
    let mut references = Vec::new();
    for _ in 0..5 {
        count -= 1;
        let r = c.step(&inputs(&rig, 1.0, 1.0, count), &brake(), DT);
        assert_eq!(r.outputs.enable, ENABLE_A | ENABLE_B, "{r:?}");
        assert!(!r.outputs.brake);
        assert_eq!(r.event, None);
        references.push(c.stop().expect("stopping").reference_m_s);
    }
    // The speed reference falls at the rig's deceleration, from the measured pay-out rate.
    let slowing = rig.brake.stop_deceleration_m_s2 * DT;
    assert!(references[0] > 0.0, "{references:?}");
    for w in references.windows(2) {
        assert!(
            (w[0] - w[1] - slowing).abs() < 1e-12 || w[1] == 0.0,
            "{references:?}"
        );
    }
    // The line stops: the brake engages once the reference is zero and the line has been at
    // rest for the rest time, not before.
    let mut engaged = None;
    let mut rest_from = None;
    for k in 1..=periods(rig.brake.stop_timeout_ms) {
        let r = c.step(&inputs(&rig, 1.0, 1.0, count), &brake(), DT);
        if let Some(stop) = c.stop() {
            if stop.reference_m_s == 0.0 && stop.rest_s > 0.0 && rest_from.is_none() {
                rest_from = Some(k);
            }
            assert!(!r.outputs.brake);
        }
        if let Some(ReelEvent::BrakeEngaged {
            at_rest, rate_m_s, ..
        }) = r.event
        {
            assert!(at_rest);
            assert!(rate_m_s.abs() <= rig.brake.rest_speed_m_s, "{rate_m_s}");
            assert!(r.outputs.brake);
            assert_eq!(r.outputs.enable, 0);
            assert_eq!(r.outputs.command_ma, [0, 0]);
            engaged = Some(k);
            break;
        }
    }
    let (from, at) = (rest_from.expect("came to rest"), engaged.expect("braked"));
    assert_eq!(
        at - from + 1,
        periods(rig.brake.rest_time_ms),
        "{from} {at}"
    );
    // Braked it stays, without a new stop or event.
    for _ in 0..5 {
        let r = c.step(&inputs(&rig, 1.0, 1.0, count), &brake(), DT);
        assert!(r.outputs.brake && r.outputs.enable == 0 && r.event.is_none());
        assert!(c.stop().is_none());
    }
}

#[test]
fn the_stop_pulls_a_line_paying_out_past_its_reference_and_eases_one_reeling_in() {
    let (rig, gains) = config();
    let (mut c, mut count) = paying_out(&rig, &gains);
    let mut setpoint = f64::NAN;
    for _ in 0..10 {
        count -= 1;
        setpoint = c
            .step(&inputs(&rig, 1.0, 1.0, count), &brake(), DT)
            .tension_setpoint_n;
    }
    assert!(setpoint > 1.0 + 0.05, "{setpoint}");
    let (mut c, mut count) = paying_out(&rig, &gains);
    for _ in 0..30 {
        count += 1;
        setpoint = c
            .step(&inputs(&rig, 1.0, 1.0, count), &brake(), DT)
            .tension_setpoint_n;
    }
    assert!(setpoint < 1.0 - 0.05, "{setpoint}");
    // Never below the loop's lowest set-point: the stop does not slacken the line.
    assert!(setpoint >= rig.limits.tension_min_n, "{setpoint}");
}

#[test]
fn a_stop_that_never_comes_to_rest_brakes_at_its_timeout() {
    let (rig, gains) = config();
    let (mut c, mut count) = paying_out(&rig, &gains);
    let timeout = periods(rig.brake.stop_timeout_ms);
    for k in 1..=timeout {
        count -= 1;
        let r = c.step(&inputs(&rig, 1.0, 1.0, count), &brake(), DT);
        if k < timeout {
            assert!(!r.outputs.brake, "braked after {k} periods");
        } else {
            assert!(r.outputs.brake && r.outputs.enable == 0);
            assert!(
                matches!(
                    r.event,
                    Some(ReelEvent::BrakeEngaged { at_rest: false, .. })
                ),
                "{:?}",
                r.event
            );
        }
    }
}

#[test]
fn a_fault_or_a_watchdog_trip_during_the_stop_brakes_at_once() {
    let (rig, gains) = config();
    for (faults, status) in [
        (fault::MOTOR_B_CURRENT_LIMIT, 0),
        (fault::GAUGE_SATURATED, 0),
        (0, registers::status::WATCHDOG_TRIPPED),
    ] {
        let (mut c, mut count) = paying_out(&rig, &gains);
        count -= 1;
        let r = c.step(&inputs(&rig, 1.0, 1.0, count), &brake(), DT);
        assert!(!r.outputs.brake && c.stop().is_some());
        let bad = Inputs {
            faults,
            status,
            ..inputs(&rig, 1.0, 1.0, count - 1)
        };
        let r = c.step(&bad, &brake(), DT);
        assert!(r.outputs.brake, "{faults:#x} {status:#x}");
        assert_eq!(r.outputs.enable, 0);
        assert!(matches!(
            r.event,
            Some(ReelEvent::BrakeEngaged { at_rest: false, .. })
        ));
        // A fault present at the Brake set-point brakes on its first step.
        let (mut c, count) = paying_out(&rig, &gains);
        let bad = Inputs {
            faults,
            status,
            ..inputs(&rig, 1.0, 1.0, count - 1)
        };
        let r = c.step(&bad, &brake(), DT);
        assert!(r.outputs.brake && r.outputs.enable == 0);
        assert!(c.stop().is_none());
    }
}

#[test]
fn after_a_lost_link_a_brake_engages_at_once() {
    let (rig, gains) = config();
    let (mut c, count) = paying_out(&rig, &gains);
    c.link_lost();
    let r = c.step(&inputs(&rig, 1.0, 1.0, count - 1), &brake(), DT);
    assert!(r.outputs.brake && r.outputs.enable == 0);
    assert!(c.stop().is_none());
    assert_eq!(r.event, None);
    // And the motors-off-brake-on words of a stopping driver are immediate too.
    assert!(c.safe_outputs().brake && c.safe_outputs().enable == 0);
}

#[test]
fn a_running_mode_during_the_stop_ends_it_and_the_next_brake_stops_again() {
    let (rig, gains) = config();
    let (mut c, mut count) = paying_out(&rig, &gains);
    count -= 1;
    c.step(&inputs(&rig, 1.0, 1.0, count), &brake(), DT);
    assert!(c.stop().is_some());
    count -= 1;
    let r = c.step(&inputs(&rig, 1.0, 1.0, count), &tension(1.0), DT);
    assert!(c.stop().is_none());
    assert_eq!(r.outputs.enable, ENABLE_A | ENABLE_B);
    count -= 1;
    let r = c.step(&inputs(&rig, 1.0, 1.0, count), &brake(), DT);
    assert!(!r.outputs.brake);
    assert!(c.stop().is_some_and(|s| s.elapsed_s <= DT + 1e-12));
}

#[test]
fn a_line_that_goes_slack_during_the_stop_is_braked_after_the_slack_time() {
    let (rig, gains) = config();
    let (mut c, mut count) = paying_out(&rig, &gains);
    let slack_after = periods(rig.limits.slack_time_ms);
    for k in 1..=slack_after {
        count -= 1;
        let r = c.step(&inputs(&rig, 1.0, 0.0, count), &brake(), DT);
        if k < slack_after {
            assert!(!r.outputs.brake, "braked after {k} periods");
        } else {
            assert!(r.outputs.brake && r.outputs.enable == 0);
            assert!(matches!(
                r.event,
                Some(ReelEvent::BrakeEngaged { at_rest: false, .. })
            ));
        }
    }
    // A Brake while the loop is already taking up slack brakes at once.
    let mut c = ReelController::new(&rig, &gains);
    c.step(&inputs(&rig, 1.0, 1.0, 0), &tension(1.0), DT);
    for _ in 0..=slack_after {
        c.step(&inputs(&rig, 1.0, 0.0, 0), &tension(1.0), DT);
    }
    assert_eq!(c.reaction(), Some(Reaction::SlackTakeUp));
    let r = c.step(&inputs(&rig, 1.0, 0.0, 0), &brake(), DT);
    assert!(r.outputs.brake && r.outputs.enable == 0);
    assert!(c.stop().is_none());
}
