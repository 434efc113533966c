//! The real gyro driver in the real-time loop: the driver reads a pseudo-terminal that a test
//! thread writes the gyro's messages to, with garbage, corrupt CRCs, truncated messages, a
//! frozen counter, silence or a hang-up mixed in. Every fault is counted by the driver, the
//! loop keeps its 60 ms period, and a frozen, silent or hung-up gyro trips Safe (StaleGyro) at
//! the first cycle after `safety.gyro_timeout_ms` without a fresh message.
//!
//! Real time on the real clock: these tests run in nextest's real-time group.

mod common;

use firmware_host::hw::clock::{MonotonicClock, MonotonicEpoch};
use firmware_host::{FlightLoop, FlightSoftware, Mode, ReferenceTrajectory, SafeReason};
use gyro_driver::frame::{FRAME_LEN, GyroFrame, encode, status};
use gyro_driver::{GyroConfig, GyroDriver};
use nix::pty::openpty;
use nix::sys::termios::{SetArg, cfmakeraw, tcgetattr, tcsetattr};
use rig_api::{
    CycleClock, FeedError, PoseFix, PositionFeed, Timestamp, ValveBank, ValveCommand, ValveError,
};
use std::io::Write;
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const X_M: f64 = 2.5;
const Y_M: f64 = 1.5;

/// What the device thread writes each 10 ms.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
enum Wire {
    Good = 0,
    /// Good messages with 7 bytes of garbage between them.
    Garbage = 1,
    /// Every other message with a corrupt CRC.
    BadCrc = 2,
    /// Every other message cut after 20 bytes.
    Truncated = 3,
    /// The counter stops moving; the messages keep coming.
    Frozen = 4,
    /// Nothing.
    Silent = 5,
    /// Close the pty's master side: the line hangs up.
    HangUp = 6,
}

fn message(seq: u8) -> [u8; FRAME_LEN] {
    encode(&GyroFrame {
        rate_rad_s: [0.0, 0.0, 0.0],
        accel_g: [0.0, 0.0, 1.0],
        status: status::ALL_VALID,
        sequence: seq % 128,
        temperature_c: 30,
    })
}

/// A device thread on a pty; returns the slave path and the mode switch.
fn device() -> (std::path::PathBuf, Arc<AtomicU8>, std::os::fd::OwnedFd) {
    let pty = openpty(None, None).expect("openpty");
    for fd in [&pty.master, &pty.slave] {
        let mut t = tcgetattr(fd).expect("tcgetattr");
        cfmakeraw(&mut t);
        tcsetattr(fd, SetArg::TCSANOW, &t).expect("tcsetattr");
    }
    let path = nix::unistd::ttyname(&pty.slave).expect("ttyname");
    let mode = Arc::new(AtomicU8::new(Wire::Good as u8));
    let switch = Arc::clone(&mode);
    let master = pty.master;
    std::thread::spawn(move || {
        let mut out = Some(std::fs::File::from(master));
        let start = Instant::now();
        let mut seq: u8 = 0;
        for k in 1u32.. {
            let now = mode.load(Ordering::Relaxed);
            let Some(file) = out.as_mut() else { return };
            let m = message(seq);
            let bytes: Vec<u8> = match now {
                x if x == Wire::Good as u8 => m.to_vec(),
                x if x == Wire::Garbage as u8 => {
                    let mut b = vec![0x13, 0xFE, 0x81, 0x00, 0x42, 0xFF, 0x55];
                    b.extend_from_slice(&m);
                    b
                }
                x if x == Wire::BadCrc as u8 && k % 2 == 0 => {
                    let mut b = m.to_vec();
                    b[FRAME_LEN - 1] ^= 0x5A;
                    b
                }
                x if x == Wire::Truncated as u8 && k % 2 == 0 => m[..20].to_vec(),
                x if x == Wire::Frozen as u8 => message(seq.wrapping_sub(1)).to_vec(),
                x if x == Wire::Silent as u8 => Vec::new(),
                x if x == Wire::HangUp as u8 => {
                    out = None;
                    continue;
                }
                _ => m.to_vec(),
            };
            if now != Wire::Frozen as u8 {
                seq = seq.wrapping_add(1);
            }
            if !bytes.is_empty() && file.write_all(&bytes).is_err() {
                return;
            }
            let next = start + Duration::from_millis(10) * k;
            std::thread::sleep(next.saturating_duration_since(Instant::now()));
        }
    });
    (path, switch, pty.slave)
}

/// A fix at the held pose every cycle, stamped now.
struct HereFeed {
    epoch: MonotonicEpoch,
}

impl PositionFeed for HereFeed {
    fn next_fix(&mut self) -> Result<Option<PoseFix>, FeedError> {
        Ok(Some(PoseFix {
            simulator: 1,
            // Captured a little before the cycle's deadline, as a camera fix always is.
            capture_time: Timestamp::from_nanos(
                self.epoch.now().as_nanos().saturating_sub(20_000_000),
            ),
            x_m: X_M,
            y_m: Y_M,
            heading_rad: 0.0,
            sigma_pos_m: 0.001,
            sigma_heading_rad: 0.005,
        }))
    }
}

/// One fix per cycle: the loop drains a feed until it says None, so alternate.
struct OncePerCycle {
    inner: HereFeed,
    given: bool,
}

impl PositionFeed for OncePerCycle {
    fn next_fix(&mut self) -> Result<Option<PoseFix>, FeedError> {
        self.given = !self.given;
        if self.given {
            self.inner.next_fix()
        } else {
            Ok(None)
        }
    }
}

#[derive(Default)]
struct Valves(Arc<Mutex<u64>>);

impl ValveBank for Valves {
    fn apply(&mut self, _command: &ValveCommand) -> Result<(), ValveError> {
        *self.0.lock().expect("lock") += 1;
        Ok(())
    }
    fn close_all(&mut self, _reason: &str) -> Result<(), ValveError> {
        Ok(())
    }
}

struct Run {
    /// Cycle times and modes.
    cycles: Vec<(Timestamp, Mode, bool)>,
    /// When the wire fault started, on-board time.
    fault_at: Timestamp,
    safe_reason: Option<SafeReason>,
    stats: gyro_driver::GyroStats,
    seam_errors: u32,
    overruns: u64,
}

/// Fly 1.5 s with a good gyro, then `fault` for 1.5 s.
fn fly_with(fault: Wire) -> Run {
    let rig = common::rig();
    let gains = common::gains();
    let (path, mode, _slave) = device();
    let (epoch, instant) = MonotonicEpoch::now_with_instant();
    let gyro = GyroDriver::start(GyroConfig::new(&path, 921_600), instant).expect("gyro driver");
    let fsw = FlightSoftware::new(&rig, &gains, 1, ReferenceTrajectory::hold(X_M, Y_M, 0.0))
        .expect("flight software");
    let feed = OncePerCycle {
        inner: HereFeed { epoch },
        given: false,
    };
    let mut flight = FlightLoop::new(
        MonotonicClock::with_epoch(epoch),
        Valves::default(),
        gyro,
        feed,
        fsw,
    );
    let mut cycles = Vec::new();
    let mut fault_at = None;
    let end = Duration::from_secs(3);
    while flight.clock().now().as_nanos() < end.as_nanos() as u64 {
        let t = flight.step();
        cycles.push((
            Timestamp::from_nanos((t.time_s * 1e9) as u64),
            t.mode,
            t.overrun,
        ));
        if fault_at.is_none() && t.time_s >= 1.5 {
            mode.store(fault as u8, Ordering::Relaxed);
            fault_at = Some(flight.clock().now());
        }
    }
    let telemetry = flight.flight_software().telemetry().clone();
    let overruns = flight.clock().overruns();
    let stats = flight.gyro_mut().stats();
    Run {
        cycles,
        fault_at: fault_at.expect("the fault was switched on"),
        safe_reason: telemetry.safe_reason,
        stats,
        seam_errors: telemetry.seam_errors.gyro,
        overruns,
    }
}

fn assert_period_kept(run: &Run, fault: Wire) {
    let times: Vec<u64> = run.cycles.iter().map(|(t, _, _)| t.as_nanos()).collect();
    for pair in times.windows(2) {
        assert_eq!(
            pair[1] - pair[0],
            60_000_000,
            "{fault:?}: cycles not on the 60 ms grid: {pair:?}"
        );
    }
    assert_eq!(run.overruns, 0, "{fault:?}: overruns");
    assert!(
        run.cycles.iter().any(|(_, m, _)| *m == Mode::Running),
        "{fault:?}: never Active: {:?} {:?}",
        run.safe_reason,
        run.stats
    );
}

/// The trip comes at the first cycle after the gyro timeout: no later than one cycle past it.
fn assert_trips_on_time(run: &Run, fault: Wire) {
    let rig = common::rig();
    let limit_ns = (rig.safety.gyro_timeout_ms * 1e6) as u64 + 60_000_000;
    let tripped = run
        .cycles
        .iter()
        .find(|(_, m, _)| *m == Mode::SafeHold)
        .unwrap_or_else(|| panic!("{fault:?}: never tripped; {:?}", run.stats));
    let after = tripped.0.as_nanos().saturating_sub(run.fault_at.as_nanos());
    eprintln!("{fault:?}: Safe {} ms after the fault", after / 1_000_000);
    assert!(
        after <= limit_ns,
        "{fault:?}: Safe {} ms after the fault (gyro_timeout_ms {} + one cycle)",
        after / 1_000_000,
        rig.safety.gyro_timeout_ms
    );
    assert_eq!(run.safe_reason, Some(SafeReason::StaleGyro), "{fault:?}");
}

#[test]
fn garbage_corrupt_and_truncated_messages_are_counted_and_the_loop_stays_active() {
    for fault in [Wire::Garbage, Wire::BadCrc, Wire::Truncated] {
        let run = fly_with(fault);
        assert_period_kept(&run, fault);
        assert!(
            run.cycles.iter().all(|(_, m, _)| *m != Mode::SafeHold),
            "{fault:?}: tripped: {:?}",
            run.safe_reason
        );
        match fault {
            Wire::Garbage => assert!(run.stats.bytes_discarded >= 7 * 100, "{:?}", run.stats),
            Wire::BadCrc => assert!(run.stats.crc_errors >= 50, "{:?}", run.stats),
            Wire::Truncated => assert!(
                run.stats.bytes_discarded + run.stats.crc_errors >= 50,
                "{:?}",
                run.stats
            ),
            _ => {}
        }
        assert_eq!(run.seam_errors, 0, "{fault:?}");
    }
}

#[test]
fn a_frozen_silent_or_hung_up_gyro_trips_safe_within_the_gyro_timeout() {
    for fault in [Wire::Frozen, Wire::Silent, Wire::HangUp] {
        let run = fly_with(fault);
        assert_period_kept(&run, fault);
        assert_trips_on_time(&run, fault);
        match fault {
            Wire::Frozen => assert_eq!(run.stats.frozen_events, 1, "{:?}", run.stats),
            Wire::Silent => assert!(run.stats.stale_periods >= 1, "{:?}", run.stats),
            Wire::HangUp => {
                assert!(run.stats.link_downs >= 1, "{:?}", run.stats);
                assert!(run.seam_errors > 0, "a link down is a seam error");
            }
            _ => {}
        }
    }
}
