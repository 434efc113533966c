//! The control path does not allocate: a counting global allocator watches 1000 cycles of
//! `FlightLoop::step` (estimation, control, allocation, safety) against allocation-free fakes,
//! once holding a pose and once in formation mode (profile sampling, Eq. 37 / 38, the Eq. 39
//! reel set-point and the reel seam), with every live parameter set and tension steps between
//! its cycles. The count is per thread: only the loop's thread counts.

mod common;
mod counting_alloc;

use counting_alloc::{allocations, counting};

use common::{Clock, Now};

use firmware_host::{FlightLoop, FlightSoftware, Mode, ReferenceTrajectory};
use rig_api::{
    FeedError, Gyro, GyroSample, PoseFix, PositionFeed, Reel, ReelError, ReelMode, ReelSetpoint,
    ReelState, SensorError, Timestamp, ValveBank, ValveCommand, ValveError,
};
use std::cell::Cell;
use std::rc::Rc;

#[global_allocator]
static GLOBAL: counting_alloc::PerThread = counting_alloc::PerThread;

struct Valves(Option<ValveCommand>);
impl ValveBank for Valves {
    fn apply(&mut self, command: &ValveCommand) -> Result<(), ValveError> {
        self.0 = Some(*command);
        Ok(())
    }
    fn close_all(&mut self, _reason: &str) -> Result<(), ValveError> {
        self.0 = None;
        Ok(())
    }
}

struct Imu(Now);
impl Gyro for Imu {
    fn latest(&mut self) -> Result<Option<GyroSample>, SensorError> {
        Ok(Some(GyroSample {
            time: self.0.get(),
            counter: 0,
            rate_rad_s: 0.0,
            heading_rad: 0.0,
        }))
    }
}

struct Camera(Now, u64);
impl PositionFeed for Camera {
    fn next_fix(&mut self) -> Result<Option<PoseFix>, FeedError> {
        if self.1 + 50_000_000 > self.0.get().0 {
            return Ok(None);
        }
        let t = self.1;
        self.1 += 33_333_333;
        // A slow wobble so the controllers and the allocation do real work.
        let wobble = 0.01 * (t as f64 * 1e-9).sin();
        Ok(Some(PoseFix {
            simulator: 1,
            capture_time: Timestamp(t),
            x_m: 2.5 + wobble,
            y_m: 1.5 - wobble,
            heading_rad: 0.5 * wobble,
            sigma_pos_m: 0.001,
            sigma_heading_rad: 0.005,
        }))
    }
}

/// Gyro of a body spinning with slot 1 of the test formation.
struct SpinningImu(Now);
impl Gyro for SpinningImu {
    fn latest(&mut self) -> Result<Option<GyroSample>, SensorError> {
        let (angle, _, _) = common::slot_one(self.0.get().as_secs_f64());
        Ok(Some(GyroSample {
            time: self.0.get(),
            counter: 0,
            rate_rad_s: common::SPIN_RAD_S,
            heading_rad: angle,
        }))
    }
}

/// Camera fixes of a body near slot 1, wobbling about it, 50 ms late.
struct CircleCamera(Now, u64);
impl PositionFeed for CircleCamera {
    fn next_fix(&mut self) -> Result<Option<PoseFix>, FeedError> {
        if self.1 + 50_000_000 > self.0.get().0 {
            return Ok(None);
        }
        let t = self.1;
        self.1 += 33_333_333;
        let t_s = t as f64 * 1e-9;
        let (angle, p, _) = common::slot_one(t_s);
        let wobble = 0.01 * t_s.sin();
        Ok(Some(PoseFix {
            simulator: 1,
            capture_time: Timestamp(t),
            x_m: p[0] + wobble,
            y_m: p[1] - wobble,
            heading_rad: angle + 0.5 * wobble,
            sigma_pos_m: 0.001,
            sigma_heading_rad: 0.005,
        }))
    }
}

/// A reel whose tether breathes about its desired length.
struct BreathingReel(Now, Option<ReelSetpoint>);
impl Reel for BreathingReel {
    fn command(&mut self, setpoint: &ReelSetpoint) -> Result<(), ReelError> {
        self.1 = Some(*setpoint);
        Ok(())
    }
    fn state(&mut self) -> Result<Option<ReelState>, ReelError> {
        let t_s = self.0.get().as_secs_f64();
        Ok(Some(ReelState {
            time: self.0.get(),
            outer_tension_n: 0.8,
            inner_tension_n: 0.5,
            length_m: 3f64.sqrt() * common::RADIUS_M + 0.05 * (0.7 * t_s).sin(),
            rate_m_s: 0.035 * (0.7 * t_s).cos(),
            faults: 0,
        }))
    }
}

#[test]
fn a_thousand_cycles_allocate_nothing() {
    let now: Now = Rc::new(Cell::new(Timestamp(0)));
    let fsw = FlightSoftware::new(
        &common::rig(),
        &common::gains(),
        1,
        ReferenceTrajectory::hold(2.5, 1.5, 0.0),
    )
    .expect("builds");
    let mut l = FlightLoop::new(
        Clock(now.clone()),
        Valves(None),
        Imu(now.clone()),
        Camera(now.clone(), 0),
        fsw,
    );
    for _ in 0..10 {
        l.step();
    }
    assert_eq!(l.flight_software().mode(), Mode::Running);
    counting(true);
    let mut pulses = 0;
    for _ in 0..1000 {
        let t = l.step();
        pulses += t.valves.on_time.iter().filter(|d| !d.is_zero()).count();
    }
    counting(false);
    assert_eq!(l.flight_software().mode(), Mode::Running);
    assert!(pulses > 0, "the loop flew");
    assert_eq!(allocations(), 0, "the control path allocated");

    // Formation mode, with a reel.
    let now: Now = Rc::new(Cell::new(Timestamp(0)));
    let fsw = FlightSoftware::formation(
        &common::rig(),
        &common::gains(),
        1,
        common::circle(75.0, 0.05),
    )
    .expect("formation arms");
    let mut l = FlightLoop::with_reel(
        Clock(now.clone()),
        Valves(None),
        SpinningImu(now.clone()),
        CircleCamera(now.clone(), 0),
        BreathingReel(now.clone(), None),
        fsw,
    );
    for _ in 0..10 {
        l.step();
    }
    assert_eq!(l.flight_software().mode(), Mode::Running);
    counting(true);
    let (mut pulses, mut setpoints, mut min_n, mut max_n) = (0, 0, f64::MAX, f64::MIN);
    let mut sets = 0;
    for k in 0..1000usize {
        // Between cycles, as the command link's operator does: every parameter set in turn
        // (to its own value, so the flight goes on unchanged, through every loop's retune),
        // the reel's gains taken, and tension steps up and back.
        if k % 10 == 0 {
            let fsw = l.flight_software_mut();
            let i = (k / 10) % testbed_config::params::PARAMS.len();
            if let Some(v) = fsw.param(i) {
                fsw.set_param(i, v).expect("its own value is in range");
                sets += 1;
            }
            let _ = fsw.take_reel_gains_change();
            if k % 100 == 0 {
                let step = if (k / 100) % 2 == 0 { 0.1 } else { -0.1 };
                let _ = fsw.step_test(firmware_host::StepAxis::Tension, step);
            }
            fsw.drain_events(|_| {});
        }
        let t = l.step();
        pulses += t.valves.on_time.iter().filter(|d| !d.is_zero()).count();
        if let Some(sp) = t.reel_setpoint.filter(|s| s.mode == ReelMode::Tension) {
            setpoints += 1;
            min_n = min_n.min(sp.tension_n);
            max_n = max_n.max(sp.tension_n);
        }
    }
    counting(false);
    assert_eq!(l.flight_software().mode(), Mode::Running);
    assert!(pulses > 0, "the formation flew");
    assert_eq!(setpoints, 1000, "a tension set-point every cycle");
    assert!(
        max_n - min_n > 0.05,
        "Eq. 39 followed the length: {min_n} .. {max_n}"
    );
    assert!(l.reel().1.is_some());
    assert!(
        sets >= testbed_config::params::PARAMS.len(),
        "every parameter was set: {sets}"
    );
    assert_eq!(
        allocations(),
        0,
        "the formation control path allocated (with {sets} parameter sets)"
    );
}
