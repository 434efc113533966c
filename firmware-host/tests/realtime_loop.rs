//! The flight loop on the real backends, in real time: MonotonicClock paces it and the PWM
//! executor drives recording output lines. When the loop stops (a hung or crashed process),
//! the executor's deadman closes every valve by itself.

mod common;

use core::time::Duration;
use firmware_host::hw::clock::{MonotonicClock, MonotonicEpoch};
use firmware_host::hw::pwm::{CloseCause, OutputLines, PwmExecutor, PwmTiming};
use firmware_host::{FlightLoop, FlightSoftware, Mode, ReferenceTrajectory};
use rig_api::{
    FeedError, Gyro, GyroSample, PoseFix, PositionFeed, SensorError, THRUSTER_COUNT, Timestamp,
    ValveError,
};
use std::sync::{Arc, Mutex};

type Log = Arc<Mutex<Vec<(Timestamp, [bool; THRUSTER_COUNT])>>>;

struct RecordingLines(MonotonicEpoch, Log);
impl OutputLines for RecordingLines {
    fn set(&mut self, levels: [bool; THRUSTER_COUNT]) -> Result<(), ValveError> {
        self.1
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push((self.0.now(), levels));
        Ok(())
    }
}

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
    let exec = PwmExecutor::start(
        RecordingLines(epoch, log.clone()),
        epoch,
        PwmTiming::from_rig(&rig.timing),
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
        assert_ne!(t.mode, Mode::Safe, "{:?}", t.safe_reason);
        last_cycle = t.cycle;
    }
    assert_eq!(l.flight_software().mode(), Mode::Active);
    let stopped = epoch.now();
    println!(
        "loop wake lateness: mean {:.0} us, max {:.0} us over {} cycles",
        l.clock().mean_wake_lateness_ns() / 1e3,
        l.clock().max_wake_lateness_ns() as f64 / 1e3,
        12
    );
    assert!(last_cycle >= 12);
    {
        let log = log.lock().unwrap_or_else(|p| p.into_inner());
        assert!(
            log.iter().any(|e| e.1.iter().any(|v| *v)),
            "the loop fired thrusters"
        );
    }

    // The loop stops stepping; nothing closes the valves but the executor's deadman.
    let give_up = std::time::Instant::now() + Duration::from_secs(1);
    while l.valves().status().last_close != Some(CloseCause::Deadman)
        && std::time::Instant::now() < give_up
    {
        std::thread::sleep(Duration::from_millis(1));
    }
    let status = l.valves().status();
    assert_eq!(status.last_close, Some(CloseCause::Deadman), "{status:?}");
    let closed_at = status.last_close_at.expect("closed");
    // Two cycles after the last schedule, plus the deadman thread's wake-up on a loaded machine.
    assert!(closed_at.secs_since(stopped) <= 0.120 + 0.040);
    let log = log.lock().unwrap_or_else(|p| p.into_inner());
    assert_eq!(log.last().map(|e| e.1), Some([false; THRUSTER_COUNT]));
}
