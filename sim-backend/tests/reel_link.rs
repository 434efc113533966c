//! The real reel driver against the served twin over a pseudo-terminal, with faults on the
//! line: corrupted bytes, a wrong CRC, an exception response, a timeout, and a slave that
//! vanishes and comes back. Each is counted, nothing panics, and the loop keeps its period.

mod reel_support;

use reel_driver::driver::{LinkStats, ReelDriver};
use reel_support::bench_twin;
use rig_api::{Reel, ReelMode, ReelSetpoint};
use sim_backend::reel::slave::{InjectedFault, ServedTwin};
use std::time::{Duration, Instant};

struct Rig {
    _serial: std::sync::MutexGuard<'static, ()>,
    served: ServedTwin,
    driver: ReelDriver,
    started: Instant,
    period: Duration,
}

/// The cases run one at a time: each is a real-time loop, and two cores are shared.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn start() -> Rig {
    let (rig, gains, _bench, twin) = bench_twin(7);
    let serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let served =
        ServedTwin::start(twin, rig.link.slave_id, rig.loop_rt_priority).expect("pty slave");
    let started = Instant::now();
    let mut driver =
        ReelDriver::spawn(served.port_path(), &rig, &gains, started).expect("driver starts");
    driver
        .command(&ReelSetpoint {
            mode: ReelMode::Tension,
            tension_n: 1.0,
            speed_m_s: 0.0,
        })
        .expect("command");
    Rig {
        _serial: serial,
        served,
        driver,
        started,
        period: Duration::from_millis(u64::from(rig.loop_period_ms)),
    }
}

fn settle(rig: &Rig, d: Duration) -> LinkStats {
    std::thread::sleep(d);
    rig.driver.stats()
}

/// The loop ran close to one period per period of wall time. A period start can still slip
/// when the shared test machine does not schedule the thread; the fault handling itself never
/// waits past a period's end, so at most one such slip is allowed.
fn assert_kept_period(rig: &Rig, stats: &LinkStats) {
    let expected = rig.started.elapsed().as_secs_f64() / rig.period.as_secs_f64();
    let ran = stats.periods as f64;
    assert!(
        (ran - expected).abs() <= 0.05 * expected + 3.0,
        "ran {ran} periods, expected about {expected:.0}: {stats:?}"
    );
    assert!(stats.overruns <= 1, "{stats:?}");
}

/// Inject `count` faults into a running link; returns the counters' growth over the faults.
fn fault_case(fault: InjectedFault, count: usize) -> LinkStats {
    let rig = start();
    let before = settle(&rig, Duration::from_millis(300));
    assert!(before.good_periods > 10, "link never came up: {before:?}");
    rig.served.inject(fault, count);
    let after = settle(&rig, Duration::from_millis(400));
    assert!(
        after.good_periods > before.good_periods + 20,
        "the loop must carry on after the faults: {after:?}"
    );
    assert!(!after.link_down, "{after:?}");
    assert_kept_period(&rig, &after);
    // The reel still holds tension after the faults.
    let state = rig.driver.last_step().expect("a step ran");
    assert!(
        (state.measurements.outer_tension_n - 1.0).abs() < 0.1,
        "{state:?}"
    );
    assert!(rig.served.stats().injected as usize >= count);
    LinkStats {
        timeouts: after.timeouts - before.timeouts,
        corrupt_replies: after.corrupt_replies - before.corrupt_replies,
        exceptions: after.exceptions - before.exceptions,
        other_errors: after.other_errors - before.other_errors,
        retries: after.retries - before.retries,
        reconnects: after.reconnects - before.reconnects,
        ..after
    }
}

#[test]
fn corrupted_bytes_are_counted_as_corrupt_replies() {
    let s = fault_case(InjectedFault::CorruptByte, 3);
    assert!(s.corrupt_replies >= 3, "{s:?}");
    assert!(
        s.reconnects >= 1,
        "the port must be reopened to resynchronise: {s:?}"
    );
}

#[test]
fn wrong_crc_is_counted_as_corrupt_reply() {
    let s = fault_case(InjectedFault::WrongCrc, 2);
    assert!(s.corrupt_replies >= 2, "{s:?}");
}

#[test]
fn exception_response_is_counted() {
    let s = fault_case(InjectedFault::Exception, 2);
    assert!(s.exceptions >= 2, "{s:?}");
    assert_eq!(s.corrupt_replies, 0, "{s:?}");
}

#[test]
fn missing_reply_is_a_timeout_and_is_retried() {
    let s = fault_case(InjectedFault::NoReply, 2);
    assert!(s.timeouts >= 2, "{s:?}");
    assert!(s.retries >= 1, "{s:?}");
}

#[test]
fn vanished_slave_stops_the_motors_and_the_link_recovers() {
    let mut rig = start();
    let before = settle(&rig, Duration::from_millis(300));
    assert!(before.good_periods > 10, "{before:?}");
    rig.served.set_silent(true);
    let gone = settle(&rig, Duration::from_millis(400));
    assert!(gone.link_down, "the link must be declared down: {gone:?}");
    assert_eq!(gone.link_downs, before.link_downs + 1);
    assert!(
        rig.driver
            .command(&ReelSetpoint {
                mode: ReelMode::Tension,
                tension_n: 1.0,
                speed_m_s: 0.0,
            })
            .is_err(),
        "commands must report the dead link"
    );
    {
        // The controller's own watchdog has stopped the motors and set the brake.
        let twin = rig.served.twin();
        assert!(twin.watchdog_tripped());
        assert_eq!(twin.outputs().enable, 0);
        assert!(twin.outputs().brake);
    }
    assert_kept_period(&rig, &gone);
    rig.served.set_silent(false);
    let back = settle(&rig, Duration::from_millis(600));
    assert!(!back.link_down, "{back:?}");
    assert!(back.good_periods > gone.good_periods + 20, "{back:?}");
    assert!(!rig.served.twin().watchdog_tripped());
    assert_kept_period(&rig, &back);
    // Tension is back under control.
    let state = rig.driver.last_step().expect("a step ran");
    assert!(
        (state.measurements.outer_tension_n - 1.0).abs() < 0.15,
        "{state:?}"
    );
    assert!(rig.driver.state().expect("link up").is_some());
}

#[test]
fn stopping_the_driver_leaves_motors_off_and_brake_on() {
    let rig = start();
    std::thread::sleep(Duration::from_millis(300));
    assert_ne!(
        rig.served.twin().outputs().enable,
        0,
        "running in tension mode"
    );
    rig.driver.shutdown();
    let twin = rig.served.twin();
    assert_eq!(twin.outputs().enable, 0);
    assert!(twin.outputs().brake);
}
