//! The flight loop on the real backends, in real time: MonotonicClock paces it and the PWM
//! executor drives recording output lines. When the loop stops (a hung or crashed process)
//! after handing over a schedule that would hold the valves open, the executor's deadman
//! closes every valve by itself.

mod common;
mod recording;

use core::time::Duration;
use firmware_host::hw::clock::{MonotonicClock, MonotonicEpoch};
use firmware_host::hw::pwm::{PwmExecutor, PwmTiming};
use firmware_host::{FlightLoop, FlightSoftware, Mode, ReferenceTrajectory};
use recording::{Log, RecordingLines, assert_closed_by_deadman, entries, open_then_closed};
use rig_api::{
    FeedError, Gyro, GyroSample, PoseFix, PositionFeed, SensorError, THRUSTER_COUNT, Timestamp,
    ValveBank, ValveCommand,
};
use std::sync::Arc;

/// Slack on the deadman's close time for the executor thread's wake-up on a loaded machine.
const DEADMAN_SLACK_S: f64 = 0.060;

struct StillGyro(MonotonicEpoch);
impl Gyro for StillGyro {
    fn latest(&mut self) -> Result<Option<GyroSample>, SensorError> {
        Ok(Some(GyroSample {
            time: self.0.now(),
            counter: 0,
            rate_rad_s: 0.0,
            heading_rad: 0.0,
        }))
    }
}

/// Fixes 3 cm short of the target in x, every 33 ms, 50 ms old on arrival.
struct OffsetFeed(MonotonicEpoch, u64);
impl PositionFeed for OffsetFeed {
    fn next_fix(&mut self) -> Result<Option<PoseFix>, FeedError> {
        if self.1 + 50_000_000 > self.0.now().0 {
            return Ok(None);
        }
        let t = self.1;
        self.1 += 33_333_333;
        Ok(Some(PoseFix {
            simulator: 1,
            capture_time: Timestamp(t),
            x_m: 2.47,
            y_m: 1.5,
            heading_rad: 0.0,
            sigma_pos_m: 0.001,
            sigma_heading_rad: 0.005,
        }))
    }
}

#[test]
fn valves_close_by_themselves_when_the_real_time_loop_stops() {
    let rig = common::rig();
    let epoch = MonotonicEpoch::now_epoch();
    let log: Log = Arc::default();
    let timing = PwmTiming::from_rig(&rig.timing);
    // The loop's own pulses last at most one cycle, so each ends by itself before the
    // two-cycle deadman. This executor also accepts pulses of four cycles, so that the last
    // schedule handed over below can hold the valves open past the deadman.
    let long_pulse = 4 * timing.cycle;
    let exec = PwmExecutor::start(
        RecordingLines::new(epoch, log.clone()),
        epoch,
        PwmTiming {
            cycle: long_pulse,
            ..timing
        },
    )
    .expect("executor starts");
    let fsw = FlightSoftware::new(
        &rig,
        &common::gains(),
        1,
        ReferenceTrajectory::hold(2.5, 1.5, 0.0),
    )
    .expect("builds");
    let mut l = FlightLoop::new(
        MonotonicClock::with_epoch(epoch),
        exec,
        StillGyro(epoch),
        OffsetFeed(epoch, 0),
        fsw,
    );
    let mut last_cycle = 0;
    for _ in 0..12 {
        let t = l.step();
        assert_ne!(t.mode, Mode::SafeHold, "{:?}", t.safe_reason);
        last_cycle = t.cycle;
    }
    assert_eq!(l.flight_software().mode(), Mode::Running);
    println!(
        "loop wake lateness: mean {:.0} us, max {:.0} us over {} cycles",
        l.clock().mean_wake_lateness_ns() / 1e3,
        l.clock().max_wake_lateness_ns() as f64 / 1e3,
        12
    );
    assert!(last_cycle >= 12);
    assert!(
        entries(&log).iter().any(|e| e.1.iter().any(|v| *v)),
        "the loop fired thrusters"
    );
    assert!(
        entries(&log).iter().all(|e| e.1 != [true; THRUSTER_COUNT]),
        "the loop never opens every valve (opposed pairs)"
    );

    // The last schedule before the loop stops: every valve open for four cycles. Nothing
    // but the executor's deadman can close them before the pulse ends.
    let sent = epoch.now();
    let mut stuck = ValveCommand::all_closed(last_cycle + 1, sent);
    stuck.on_time = [long_pulse; THRUSTER_COUNT];
    l.valves_mut().apply(&stuck).expect("accepted");
    let give_up = std::time::Instant::now() + Duration::from_secs(1);
    while open_then_closed(&entries(&log)).is_none() && std::time::Instant::now() < give_up {
        std::thread::sleep(Duration::from_millis(1));
    }

    let (opened, closed) =
        open_then_closed(&entries(&log)).expect("the schedule opened the valves and they closed");
    assert!(opened.0 >= sent && opened.0 < closed.0);
    assert_eq!(
        closed.1, [false; THRUSTER_COUNT],
        "every valve closes at once"
    );
    let deadman_s = timing.deadman.as_secs_f64();
    let after = closed.0.secs_since(sent);
    assert!(
        (deadman_s..=deadman_s + DEADMAN_SLACK_S).contains(&after),
        "valves closed {after} s after the last schedule: the deadman is {deadman_s} s, the \
         pulse would have ended at {} s",
        long_pulse.as_secs_f64()
    );
    let give_up = std::time::Instant::now() + Duration::from_secs(1);
    while l.valves().status().last_close.is_none() && std::time::Instant::now() < give_up {
        std::thread::sleep(Duration::from_millis(1));
    }
    assert_closed_by_deadman(&l.valves().status(), &log, sent, deadman_s, DEADMAN_SLACK_S);
}
