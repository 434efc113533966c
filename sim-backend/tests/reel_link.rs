//! The real reel driver against the served twin over a pseudo-terminal, with faults on the
//! line: corrupted bytes, a wrong CRC, an exception response, a timeout, late replies, and a
//! slave that vanishes and comes back. Each is counted, nothing panics, the loop keeps its
//! period, and no late reply ever passes as a fresh sample, in the loop or in a calibration
//! reading. The twin's register map is checked function by function too.

mod reel_support;

use reel_driver::calibration::{self, Sampling};
use reel_driver::driver::{LinkStats, ReelDriver};
use reel_driver::link::ModbusLink;
use reel_driver::registers::{self, Outputs, TaggedInputs};
use reel_support::bench_twin;
use rig_api::{Reel, ReelMode, ReelSetpoint};
use sim_backend::reel::slave::{InjectedFault, ServedTwin};
use std::collections::HashSet;
use std::time::{Duration, Instant};
use testbed_config::reel::ReelRig;

struct Rig {
    _serial: std::sync::MutexGuard<'static, ()>,
    served: ServedTwin,
    driver: ReelDriver,
    started: Instant,
    period: Duration,
    response_timeout: Duration,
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
        response_timeout: response_timeout(&rig),
    }
}

fn response_timeout(rig: &ReelRig) -> Duration {
    Duration::from_millis(u64::from(rig.link.response_timeout_ms))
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
        late_replies: after.late_replies - before.late_replies,
        other_errors: after.other_errors - before.other_errors,
        retries: after.retries - before.retries,
        reconnects: after.reconnects - before.reconnects,
        ..after
    }
}

#[test]
fn corrupted_bytes_are_counted_as_corrupt_replies() {
    let s = fault_case(InjectedFault::CorruptByte, 3);
    // Most flipped bytes fail the CRC. One that lands on the function code reads as a reply
    // to another function, and one on the byte count as a frame cut short: refused all the
    // same, but counted under those errors.
    assert!(s.corrupt_replies >= 1, "{s:?}");
    assert!(
        s.corrupt_replies + s.other_errors + s.timeouts >= 3,
        "every corrupted reply refused: {s:?}"
    );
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

/// Until the flight software commands it, the loop holds the brake with the motors off, as
/// the controller powers up: a spool released at start-up would pay out under the line's
/// tension before the first command.
#[test]
fn before_its_first_command_the_loop_holds_the_brake() {
    let (rig, gains, _bench, twin) = bench_twin(7);
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let served =
        ServedTwin::start(twin, rig.link.slave_id, rig.loop_rt_priority).expect("pty slave");
    let driver =
        ReelDriver::spawn(served.port_path(), &rig, &gains, Instant::now()).expect("driver");
    std::thread::sleep(Duration::from_millis(300));
    let stats = driver.stats();
    assert!(
        stats.good_periods >= 10,
        "the loop is not running: {stats:?}"
    );
    let twin = served.twin();
    assert!(
        !twin.watchdog_tripped(),
        "the loop's writes keep the watchdog fed"
    );
    assert!(
        twin.outputs().brake,
        "the brake is released before any command"
    );
    assert_eq!(twin.outputs().enable, 0, "motors on before any command");
    drop(twin);
    driver.shutdown();
}

/// Late replies: `in_a_row` requests answered `timeouts` response timeouts late.
const LATE_CASES: [(usize, f64); 6] = [(1, 1.5), (3, 1.5), (5, 1.5), (1, 4.0), (3, 4.0), (5, 4.0)];

/// The twin stamps every input read with the number of the request it answers; the test
/// watches the step results the loop publishes (every millisecond, so none is missed: each
/// stays published for a period) and checks that none ran on a late reply's sample, and that
/// samples only ever move forward.
fn late_reply_case(in_a_row: usize, timeouts: f64) {
    let case = format!("{in_a_row} late replies in a row, {timeouts} x the response timeout");
    let rig = start();
    rig.served.stamp_requests(true);
    let before = settle(&rig, Duration::from_millis(300));
    assert!(
        before.good_periods > 10,
        "{case}: link never came up: {before:?}"
    );
    let delay = rig.response_timeout.mul_f64(timeouts);
    rig.served
        .inject(InjectedFault::LateReply { delay }, in_a_row);
    let mut stamps: Vec<u16> = Vec::new();
    let watch_until = Instant::now() + Duration::from_millis(500);
    while Instant::now() < watch_until {
        if let Some(step) = rig.driver.last_step() {
            let stamp = step.inputs.supply_mv;
            if stamps.last() != Some(&stamp) {
                stamps.push(stamp);
            }
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let after = rig.driver.stats();
    let late: HashSet<u16> = rig
        .served
        .late_reply_requests()
        .iter()
        .map(|&n| n as u16)
        .collect();
    assert_eq!(late.len(), in_a_row, "{case}: every fault was served");
    let stale: Vec<u16> = stamps
        .iter()
        .copied()
        .filter(|s| late.contains(s))
        .collect();
    assert!(
        stale.is_empty(),
        "{case}: the loop ran on late replies to requests {stale:?} (late: {late:?})"
    );
    assert!(
        stamps.windows(2).all(|w| w[1] > w[0]),
        "{case}: a step ran on an older sample than the one before: {stamps:?}"
    );
    assert!(stamps.len() > 20, "{case}: too few steps seen: {stamps:?}");
    let late_replies = after.late_replies - before.late_replies;
    let timeouts_seen = after.timeouts - before.timeouts;
    let held = after.held_periods - before.held_periods;
    assert!(
        late_replies >= 1,
        "{case}: late replies must be counted: {after:?}"
    );
    assert!(
        late_replies + timeouts_seen >= in_a_row as u64,
        "{case}: every late request fails its exchange: {after:?}"
    );
    let periods = after.periods - before.periods;
    let good = after.good_periods - before.good_periods;
    assert!(held <= periods - good, "{case}: {after:?}");
    if in_a_row >= 5 {
        // Five in a row fill both attempts of a period whichever request the first one hits.
        assert!(
            held >= 1,
            "{case}: a period without a fresh sample is held: {after:?}"
        );
    }
    assert!(good > periods / 2, "{case}: the loop carries on: {after:?}");
    assert!(!after.link_down, "{case}: {after:?}");
    assert_kept_period(&rig, &after);
    let state = rig.driver.last_step().expect("a step ran");
    assert!(
        (state.measurements.outer_tension_n - 1.0).abs() < 0.1,
        "{case}: {state:?}"
    );
    eprintln!(
        "{case}: {late_replies} late replies and {timeouts_seen} timeouts counted, {held} of \
         {periods} periods held, {} steps seen",
        stamps.len()
    );
}

#[test]
fn late_replies_never_reach_the_tension_loop() {
    // Every case runs, and every failing one is named.
    let failed: Vec<String> = LATE_CASES
        .iter()
        .filter(|&&(in_a_row, timeouts)| {
            std::panic::catch_unwind(|| late_reply_case(in_a_row, timeouts)).is_err()
        })
        .map(|(in_a_row, timeouts)| format!("{in_a_row} in a row at {timeouts} x timeout"))
        .collect();
    assert!(failed.is_empty(), "failed: {failed:?}");
}

/// A tare of 200 samples taken while the twin answers five requests in a row late: the
/// gauges step up by 3000 counts from the request after the late ones, so each late reply
/// carries the old counts, and one stale sample in the reading would show.
#[test]
fn a_tare_through_late_replies_holds_only_fresh_samples() {
    let (rig, _gains, _bench, twin) = bench_twin(11);
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let served =
        ServedTwin::start(twin, rig.link.slave_id, rig.loop_rt_priority).expect("pty slave");
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("runtime");
    let mut link = ModbusLink::new(
        served.port_path(),
        rig.link.baud_rate_bit_s,
        rig.link.slave_id,
    );
    let sampling = |samples| Sampling {
        samples,
        period: Duration::from_millis(u64::from(rig.loop_period_ms)),
        timeout: response_timeout(&rig),
        safe: Outputs::safe(rig.link.watchdog_timeout_ms),
        max_failures: 20,
    };
    let quiet = runtime
        .block_on(calibration::sample_gauges(&mut link, &sampling(50)))
        .expect("a quiet reading");
    assert_eq!(quiet.failures, 0, "{quiet:?}");
    let old = quiet.readings(20.0).expect("steady").map(|r| r.mean_counts);
    const STEP_COUNTS: i32 = 3000;
    for timeouts in [1.5, 4.0] {
        let first_late = served.stats().requests_heard + 1;
        served.inject(
            InjectedFault::LateReply {
                delay: response_timeout(&rig).mul_f64(timeouts),
            },
            5,
        );
        let step = if timeouts < 2.0 {
            STEP_COUNTS
        } else {
            2 * STEP_COUNTS
        };
        served.step_gauges(first_late + 5, step);
        let tare = runtime
            .block_on(calibration::sample_gauges(&mut link, &sampling(200)))
            .expect("the reading collects its fresh samples");
        let expected = old.map(|c| c + f64::from(step));
        for ((g, counts), expected) in tare.counts.iter().enumerate().zip(expected) {
            assert_eq!(counts.len(), 200);
            let low = counts.iter().min().copied().unwrap_or_default();
            assert!(
                f64::from(low) > expected - 100.0,
                "{timeouts} x timeout: gauge {g} took a stale sample ({low} counts, fresh ones \
                 read about {expected:.0}): {tare:?}"
            );
        }
        assert_eq!(served.late_reply_requests().len() % 5, 0);
        assert!(tare.late_replies >= 1, "late replies are counted: {tare:?}");
        let readings = tare.readings(20.0).expect("a steady reading");
        for (r, expected) in readings.iter().zip(expected) {
            assert!((r.mean_counts - expected).abs() < 20.0, "{readings:?}");
        }
        eprintln!(
            "tare at {timeouts} x timeout: {} failed exchanges, {} late replies skipped, \
             gauge B {:.1} counts (spread {:.1})",
            tare.failures, tare.late_replies, readings[1].mean_counts, readings[1].std_counts
        );
    }
}

/// The twin serves its map by every function the driver and tools use: 0x17 writes the tag
/// before it reads the mirror, 0x04 reads the input registers with the echo, 0x03 reads the
/// holding registers and the mirror, 0x06 and 0x10 write; a tag-only write leaves the outputs.
#[test]
fn the_twin_serves_the_register_map_by_every_function() {
    use tokio_modbus::client::{Reader, Writer};
    let (rig, _gains, _bench, twin) = bench_twin(5);
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let served =
        ServedTwin::start(twin, rig.link.slave_id, rig.loop_rt_priority).expect("pty slave");
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("runtime");
    runtime.block_on(async {
        use tokio_serial::SerialPortBuilderExt;
        let port = tokio_serial::new(served.port_path().to_string_lossy(), 115_200)
            .open_native_async()
            .expect("port opens");
        let mut ctx =
            tokio_modbus::client::rtu::attach_slave(port, tokio_modbus::Slave(rig.link.slave_id));
        let t = Duration::from_millis(200);
        let tagged = tokio::time::timeout(
            t,
            ctx.read_write_multiple_registers(
                registers::MIRROR_BASE,
                registers::TAGGED_READ_COUNT,
                registers::holding::REQUEST_TAG,
                &[0x1234],
            ),
        )
        .await
        .expect("answers")
        .expect("transport")
        .expect("no exception");
        let tagged = TaggedInputs::decode(&tagged).expect("decodes");
        assert_eq!(tagged.tag_echo, 0x1234);
        let inputs = tokio::time::timeout(
            t,
            ctx.read_input_registers(registers::INPUT_BASE, registers::INPUT_MAP_COUNT),
        )
        .await
        .expect("answers")
        .expect("transport")
        .expect("no exception");
        assert_eq!(inputs[usize::from(registers::input::TAG_ECHO)], 0x1234);
        assert_eq!(
            inputs[usize::from(registers::input::SUPPLY)],
            tagged.inputs.supply_mv
        );
        let outputs = Outputs {
            command_ma: [100, -200],
            enable: registers::ENABLE_A,
            brake: false,
            watchdog_ms: 500,
        };
        tokio::time::timeout(
            t,
            ctx.write_multiple_registers(registers::HOLDING_BASE, &outputs.encode()),
        )
        .await
        .expect("answers")
        .expect("transport")
        .expect("no exception");
        tokio::time::timeout(
            t,
            ctx.write_single_register(registers::holding::REQUEST_TAG, 0x4321),
        )
        .await
        .expect("answers")
        .expect("transport")
        .expect("no exception");
        let holding = tokio::time::timeout(
            t,
            ctx.read_holding_registers(registers::HOLDING_BASE, registers::HOLDING_MAP_COUNT),
        )
        .await
        .expect("answers")
        .expect("transport")
        .expect("no exception");
        assert_eq!(
            Outputs::decode(&holding[..usize::from(registers::HOLDING_COUNT)]),
            Ok(outputs)
        );
        assert_eq!(
            holding[usize::from(registers::holding::REQUEST_TAG)],
            0x4321
        );
        let echo = tokio::time::timeout(
            t,
            ctx.read_holding_registers(registers::MIRROR_BASE + registers::input::TAG_ECHO, 1),
        )
        .await
        .expect("answers")
        .expect("transport")
        .expect("no exception");
        assert_eq!(echo, vec![0x4321]);
        let refused = tokio::time::timeout(
            t,
            ctx.read_input_registers(registers::INPUT_BASE, registers::INPUT_MAP_COUNT + 1),
        )
        .await
        .expect("answers")
        .expect("transport");
        assert_eq!(
            refused,
            Err(tokio_modbus::ExceptionCode::IllegalDataAddress)
        );
    });
    assert_eq!(served.twin().outputs().command_ma, [100, -200]);
    assert_eq!(served.twin().request_tag(), 0x4321);
}
