//! The reel in the safety monitor (formation mode): a measurement older than
//! `safety.reel_timeout_ms` counts as none, none for that long while active or the reel's
//! LINK_DOWN bit trips Safe with `ReelLost`, and slack and over-tension bits become events
//! when they appear and clear. The mode changes are events too.

mod common;

use common::{CENTRE_M, RADIUS_M, SPIN_RAD_S, slot_one};
use firmware_host::events::reel_faults;
use firmware_host::{EventKind, FlightSoftware, FswEvent, Mode, SafeReason};
use rig_api::{GyroSample, PoseFix, ReelState, Timestamp};

const CYCLE_NS: u64 = 60_000_000;

fn software() -> FlightSoftware {
    FlightSoftware::formation(
        &common::rig(),
        &common::gains(),
        1,
        common::circle(30.0, 0.0),
    )
    .expect("formation software arms")
}

fn timeout_ns() -> u64 {
    (common::rig().safety.reel_timeout_ms * 1e6).round() as u64
}

/// Gyro and fix of a body on slot 1 at `now`.
fn sense(fsw: &mut FlightSoftware, now: Timestamp) {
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
        x_m: CENTRE_M[0] + RADIUS_M * c,
        y_m: CENTRE_M[1] + RADIUS_M * s,
        heading_rad: angle,
        sigma_pos_m: 0.001,
        sigma_heading_rad: 0.005,
    });
}

fn reel(now: Timestamp, faults: u16) -> ReelState {
    ReelState {
        time: now,
        outer_tension_n: 0.8,
        inner_tension_n: 0.5,
        length_m: 3f64.sqrt() * RADIUS_M,
        rate_m_s: 0.0,
        faults,
    }
}

fn events(fsw: &mut FlightSoftware) -> Vec<FswEvent> {
    let mut out = Vec::new();
    fsw.drain_events(|e| out.push(*e));
    out
}

#[test]
fn the_fault_bit_names_match_the_reel_driver() {
    use reel_driver::controller::flags;
    assert_eq!(reel_faults::SLACK, flags::SLACK);
    assert_eq!(reel_faults::OVER_TENSION, flags::OVER_TENSION);
    assert_eq!(reel_faults::LINK_DOWN, flags::LINK_DOWN);
    assert_eq!(reel_faults::WATCHDOG_TRIPPED, flags::WATCHDOG_TRIPPED);
}

#[test]
fn a_reel_that_falls_silent_trips_reel_lost_after_the_timeout() {
    let mut fsw = software();
    let mut last_reel = Timestamp::ZERO;
    for cycle in 0..20u64 {
        let now = Timestamp(cycle * CYCLE_NS);
        sense(&mut fsw, now);
        fsw.on_reel_state(reel(now, 0));
        last_reel = now;
        assert_eq!(fsw.run_cycle(cycle, now, false).mode, Mode::Running);
    }
    let first = events(&mut fsw);
    assert!(
        first.iter().any(|e| e.kind
            == EventKind::ModeChanged {
                from: Mode::Armed,
                to: Mode::Running,
                reason: None
            }
            && e.cycle == 0),
        "{first:?}"
    );

    // The reel stops answering; gyro and camera go on.
    let mut tripped_at = None;
    for cycle in 20..40u64 {
        let now = Timestamp(cycle * CYCLE_NS);
        sense(&mut fsw, now);
        let t = fsw.run_cycle(cycle, now, false);
        if t.mode == Mode::SafeHold {
            assert_eq!(t.safe_reason, Some(SafeReason::ReelLost));
            tripped_at = Some(now);
            break;
        }
        assert!(
            now.as_nanos() - last_reel.as_nanos() <= timeout_ns(),
            "still active at an age past the timeout"
        );
    }
    let at = tripped_at.expect("the silent reel trips Safe");
    assert!(at.as_nanos() - last_reel.as_nanos() > timeout_ns());
    assert!(at.as_nanos() - last_reel.as_nanos() <= timeout_ns() + CYCLE_NS);
    let trip: Vec<_> = events(&mut fsw)
        .into_iter()
        .filter(|e| {
            matches!(
                e.kind,
                EventKind::ModeChanged {
                    to: Mode::SafeHold,
                    ..
                }
            )
        })
        .collect();
    assert_eq!(trip.len(), 1, "{trip:?}");
    assert_eq!(
        trip[0].kind,
        EventKind::ModeChanged {
            from: Mode::Running,
            to: Mode::SafeHold,
            reason: Some(SafeReason::ReelLost)
        }
    );
    assert_eq!(trip[0].time, at);
    assert!(trip[0].detail.as_str().contains("reel_timeout_ms"));
}

#[test]
fn a_reel_never_heard_from_trips_once_active_for_the_timeout() {
    let mut fsw = software();
    let mut active_at = None;
    for cycle in 0..40u64 {
        let now = Timestamp(cycle * CYCLE_NS);
        sense(&mut fsw, now);
        let t = fsw.run_cycle(cycle, now, false);
        match t.mode {
            Mode::Running => {
                active_at.get_or_insert(now);
            }
            Mode::SafeHold => {
                assert_eq!(t.safe_reason, Some(SafeReason::ReelLost));
                let since = now.as_nanos() - active_at.expect("was active").as_nanos();
                assert!(since > timeout_ns() && since <= timeout_ns() + CYCLE_NS);
                return;
            }
            _ => {}
        }
    }
    panic!("never tripped");
}

#[test]
fn slack_and_over_tension_are_events_and_link_down_trips_reel_lost() {
    let mut fsw = software();
    let mut cycle = 0u64;
    let mut run = |fsw: &mut FlightSoftware, faults: u16| {
        let now = Timestamp(cycle * CYCLE_NS);
        sense(fsw, now);
        fsw.on_reel_state(reel(now, faults));
        let t = fsw.run_cycle(cycle, now, false).clone();
        cycle += 1;
        t
    };
    for _ in 0..5 {
        run(&mut fsw, 0);
    }
    events(&mut fsw);

    let t = run(&mut fsw, reel_faults::SLACK);
    assert_eq!(t.mode, Mode::Running, "slack is the reel's to handle");
    assert_eq!(t.reel_faults, reel_faults::SLACK);
    let e = events(&mut fsw);
    assert_eq!(e.len(), 1, "{e:?}");
    assert_eq!(
        e[0].kind,
        EventKind::ReelFaults {
            faults: reel_faults::SLACK,
            set: reel_faults::SLACK,
            cleared: 0
        }
    );
    assert_eq!(e[0].detail.as_str(), "set SLACK");
    // Still slack: no new event.
    run(&mut fsw, reel_faults::SLACK);
    assert!(events(&mut fsw).is_empty());

    let t = run(&mut fsw, reel_faults::OVER_TENSION);
    assert_eq!(t.mode, Mode::Running);
    let e = events(&mut fsw);
    assert_eq!(
        e[0].kind,
        EventKind::ReelFaults {
            faults: reel_faults::OVER_TENSION,
            set: reel_faults::OVER_TENSION,
            cleared: reel_faults::SLACK
        }
    );
    assert_eq!(e[0].detail.as_str(), "set OVER_TENSION; cleared SLACK");
    let t = run(&mut fsw, 0);
    assert_eq!((t.mode, t.reel_faults), (Mode::Running, 0));
    let e = events(&mut fsw);
    assert!(
        matches!(e[0].kind, EventKind::ReelFaults { set: 0, cleared, .. } if cleared == reel_faults::OVER_TENSION),
        "{e:?}"
    );

    let t = run(&mut fsw, reel_faults::LINK_DOWN);
    assert_eq!(t.mode, Mode::SafeHold);
    assert_eq!(t.safe_reason, Some(SafeReason::ReelLost));
    assert_eq!(t.reel_faults, reel_faults::LINK_DOWN);
    let kinds: Vec<_> = events(&mut fsw).iter().map(|e| e.kind).collect();
    assert_eq!(
        kinds,
        [
            EventKind::ReelFaults {
                faults: reel_faults::LINK_DOWN,
                set: reel_faults::LINK_DOWN,
                cleared: 0
            },
            EventKind::ModeChanged {
                from: Mode::Running,
                to: Mode::SafeHold,
                reason: Some(SafeReason::ReelLost)
            }
        ]
    );
}

#[test]
fn seam_errors_are_events_and_a_full_ring_counts_its_drops() {
    let mut fsw = software();
    let error = rig_api::ReelError::LinkDown("no answer from the reel controller".into());
    fsw.on_reel_error(&error);
    let e = events(&mut fsw);
    assert_eq!(e.len(), 1);
    assert_eq!(e[0].kind, EventKind::ReelError);
    assert_eq!(
        e[0].detail.as_str(),
        "reel link down: no answer from the reel controller"
    );
    for _ in 0..(firmware_host::events::EVENT_RING + 3) {
        fsw.on_reel_error(&error);
    }
    assert_eq!(fsw.events_dropped(), 3);
    assert_eq!(events(&mut fsw).len(), firmware_host::events::EVENT_RING);
    fsw.record_event(
        EventKind::Message {
            level: firmware_host::EventLevel::Info,
        },
        "from the loop",
    );
    assert_eq!(events(&mut fsw)[0].detail.as_str(), "from the loop");
}
