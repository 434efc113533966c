//! The flight loop against small in-test fakes of the seams: cycle timing and alternation,
//! the safety trips (stale, frozen or missing fixes, gyro silence, floor edge, non-finite
//! data, valve faults) and determinism. A point-mass plant closes the loop for the
//! station-keeping check.

mod common;

use core::time::Duration;
use firmware_host::{
    CycleKind, CycleTelemetry, FlightLoop, FlightSoftware, Mode, ReferenceTrajectory, SafeReason,
};
use rig_api::{
    CycleClock, FeedError, Gyro, GyroSample, PoseFix, PositionFeed, SensorError, Timestamp,
    ValveBank, ValveCommand, ValveError, Wake,
};
use std::cell::RefCell;
use std::rc::Rc;

/// What the fakes share: time, the true pose and the faults to inject.
#[derive(Debug)]
struct World {
    now: Timestamp,
    pose: [f64; 3],
    velocity: [f64; 3],
    gyro_alive: bool,
    feed: FeedMode,
    valve_fails: bool,
    commands: Vec<ValveCommand>,
    closes: Vec<String>,
    last_fix: Option<PoseFix>,
    next_capture: u64,
    nan_fix: bool,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum FeedMode {
    Live,
    Silent,
    Frozen,
}

type Shared = Rc<RefCell<World>>;

#[derive(Debug)]
struct FakeClock(Shared);
impl CycleClock for FakeClock {
    fn now(&self) -> Timestamp {
        self.0.borrow().now
    }
    fn sleep_until(&mut self, deadline: Timestamp) -> Wake {
        let mut w = self.0.borrow_mut();
        let overrun = w.now > deadline;
        w.now = w.now.max(deadline);
        Wake { at: w.now, overrun }
    }
}

#[derive(Debug)]
struct FakeValves(Shared);
impl ValveBank for FakeValves {
    fn apply(&mut self, command: &ValveCommand) -> Result<(), ValveError> {
        let mut w = self.0.borrow_mut();
        if w.valve_fails {
            return Err(ValveError::Write("injected".into()));
        }
        w.commands.push(*command);
        Ok(())
    }
    fn close_all(&mut self, reason: &str) -> Result<(), ValveError> {
        self.0.borrow_mut().closes.push(reason.to_string());
        Ok(())
    }
}

#[derive(Debug)]
struct FakeGyro(Shared, u32);
impl Gyro for FakeGyro {
    fn latest(&mut self) -> Result<Option<GyroSample>, SensorError> {
        let w = self.0.borrow();
        if !w.gyro_alive {
            return Err(SensorError::LinkDown("injected".into()));
        }
        self.1 += 1;
        Ok(Some(GyroSample {
            time: w.now,
            counter: self.1,
            rate_rad_s: w.velocity[2],
            heading_rad: w.pose[2],
        }))
    }
}

const LATENCY_NS: u64 = 50_000_000;
const FIX_PERIOD_NS: u64 = 33_333_333;

/// Fixes of the current true pose, captured every 33 ms, arriving 50 ms later. (The pose
/// moves slowly enough in these tests that using the pose at arrival is within the noise.)
#[derive(Debug)]
struct FakeFeed(Shared);
impl PositionFeed for FakeFeed {
    fn next_fix(&mut self) -> Result<Option<PoseFix>, FeedError> {
        let mut w = self.0.borrow_mut();
        match w.feed {
            FeedMode::Silent => Ok(None),
            FeedMode::Frozen => {
                // A crashed server repeating its last message: same pose, same capture time.
                let repeat = w.last_fix;
                if w.next_capture + LATENCY_NS <= w.now.0 {
                    w.next_capture += FIX_PERIOD_NS;
                    Ok(repeat)
                } else {
                    Ok(None)
                }
            }
            FeedMode::Live => {
                if w.next_capture + LATENCY_NS > w.now.0 {
                    return Ok(None);
                }
                let fix = PoseFix {
                    simulator: 1,
                    capture_time: Timestamp(w.next_capture),
                    x_m: if w.nan_fix { f64::NAN } else { w.pose[0] },
                    y_m: w.pose[1],
                    heading_rad: w.pose[2],
                    sigma_pos_m: 0.001,
                    sigma_heading_rad: 0.005,
                };
                w.next_capture += FIX_PERIOD_NS;
                w.last_fix = Some(fix);
                Ok(Some(fix))
            }
        }
    }
}

type Loop = FlightLoop<FakeClock, FakeValves, FakeGyro, FakeFeed>;

fn world(pose: [f64; 3]) -> Shared {
    Rc::new(RefCell::new(World {
        now: Timestamp(5_000_000),
        pose,
        velocity: [0.0; 3],
        gyro_alive: true,
        feed: FeedMode::Live,
        valve_fails: false,
        commands: Vec::new(),
        closes: Vec::new(),
        last_fix: None,
        next_capture: 0,
        nan_fix: false,
    }))
}

fn flight_loop(w: &Shared, reference: ReferenceTrajectory) -> Loop {
    let fsw = FlightSoftware::new(&common::rig(), &common::gains(), 1, reference)
        .expect("flight software builds");
    FlightLoop::new(
        FakeClock(w.clone()),
        FakeValves(w.clone()),
        FakeGyro(w.clone(), 0),
        FakeFeed(w.clone()),
        fsw,
    )
}

fn run_until_active(l: &mut Loop) -> CycleTelemetry {
    for _ in 0..10 {
        let t = l.step().clone();
        if t.mode == Mode::Running {
            return t;
        }
    }
    panic!("never became active");
}

#[test]
fn cycles_sit_on_the_grid_alternate_and_start_their_schedules_at_the_deadline() {
    let w = world([2.5, 1.5, 0.0]);
    let mut l = flight_loop(&w, ReferenceTrajectory::hold(2.5, 1.5, 0.0));
    w.borrow_mut().next_capture = 100_000_000; // the first fix arrives at 150 ms
    let first = l.step().clone();
    assert_eq!(
        first.cycle, 1,
        "first deadline is the next grid point after 5 ms"
    );
    assert_eq!(first.mode, Mode::Boot, "no fix has arrived yet");
    assert_eq!(first.valves.on_time, [Duration::ZERO; 8]);
    run_until_active(&mut l);
    for _ in 0..6 {
        let t = l.step().clone();
        assert!((t.time_s - t.cycle as f64 * 0.06).abs() < 1e-12);
        assert_eq!(t.valves.start, Timestamp(t.cycle * 60_000_000));
        assert_eq!(t.valves.cycle, t.cycle);
        let expected = if t.cycle % 2 == 0 {
            CycleKind::Position
        } else {
            CycleKind::Attitude
        };
        assert_eq!(t.kind, expected);
        assert_eq!(t.mode, Mode::Running);
        assert!(t.fix_age_s.expect("fixes") < 0.1);
    }
}

#[test]
fn an_offset_is_pushed_back_with_the_right_sign_on_the_right_cycles() {
    // The body faces floor +y and sits 3 cm short of the target along floor x.
    let heading = std::f64::consts::FRAC_PI_2;
    let w = world([2.47, 1.5, heading]);
    let mut l = flight_loop(&w, ReferenceTrajectory::hold(2.5, 1.5, heading));
    run_until_active(&mut l);
    for _ in 0..4 {
        let t = l.step().clone();
        match t.kind {
            CycleKind::Position => {
                assert!(t.demand.fy_n < -0.5, "floor +x is body -y: {:?}", t.demand);
                assert!(t.demand.fx_n.abs() < 0.05 && t.demand.torque_nm == 0.0);
                assert!(t.delivered.fy_n < 0.0);
                // Body -y comes from T7/T8 (they push -y).
                assert!(!t.valves.on_time[6].is_zero() && !t.valves.on_time[7].is_zero());
            }
            CycleKind::Attitude => {
                assert_eq!((t.demand.fx_n, t.demand.fy_n), (0.0, 0.0));
            }
        }
    }
}

/// Step until Safe; check the trip and the latch; return the trip's cycle time.
fn assert_trips(l: &mut Loop, w: &Shared, reason: SafeReason, within_cycles: usize) -> f64 {
    for _ in 0..within_cycles {
        let t = l.step().clone();
        if t.mode.is_stopped() {
            assert_eq!(t.safe_reason, Some(reason));
            let stopped = t.mode;
            assert_eq!(
                t.valves.on_time,
                [Duration::ZERO; 8],
                "valves closed on the trip"
            );
            assert!(!w.borrow().closes.is_empty(), "close_all was called");
            // Latched: it stays Safe with valves closed even when the fault clears.
            w.borrow_mut().feed = FeedMode::Live;
            w.borrow_mut().gyro_alive = true;
            for _ in 0..5 {
                let t = l.step().clone();
                assert_eq!(t.mode, stopped);
                assert_eq!(t.valves.on_time, [Duration::ZERO; 8]);
            }
            return t.time_s;
        }
    }
    panic!("did not trip {reason:?} within {within_cycles} cycles");
}

#[test]
fn silent_feed_trips_safe_after_the_fix_timeout() {
    let w = world([2.45, 1.5, 0.0]);
    let mut l = flight_loop(&w, ReferenceTrajectory::hold(2.5, 1.5, 0.0));
    run_until_active(&mut l);
    let stopped_at = w.borrow().now;
    w.borrow_mut().feed = FeedMode::Silent;
    // 300 ms timeout + 50 ms latency: six cycles at most.
    let tripped = assert_trips(&mut l, &w, SafeReason::StaleFix, 7);
    let after = tripped - stopped_at.as_secs_f64();
    assert!(
        after <= 0.3 + 0.05 + 0.06 + 1e-9,
        "tripped {after} s after the feed stopped"
    );
}

#[test]
fn a_frozen_feed_repeating_its_last_fix_is_never_flown_on() {
    let w = world([2.45, 1.5, 0.0]);
    let mut l = flight_loop(&w, ReferenceTrajectory::hold(2.5, 1.5, 0.0));
    run_until_active(&mut l);
    w.borrow_mut().feed = FeedMode::Frozen;
    assert_trips(&mut l, &w, SafeReason::StaleFix, 8);
}

#[test]
fn a_silent_gyro_trips_safe() {
    let w = world([2.5, 1.5, 0.0]);
    let mut l = flight_loop(&w, ReferenceTrajectory::hold(2.5, 1.5, 0.0));
    run_until_active(&mut l);
    w.borrow_mut().gyro_alive = false;
    assert_trips(&mut l, &w, SafeReason::StaleGyro, 3);
    assert!(l.flight_software().telemetry().seam_errors.gyro > 0);
}

#[test]
fn near_a_floor_edge_trips_safe() {
    // Body half size 0.3 m plus 0.05 m margin: x = 0.33 m is too close to the x = 0 edge.
    let w = world([0.33, 1.5, 0.0]);
    let mut l = flight_loop(&w, ReferenceTrajectory::hold(0.33, 1.5, 0.0));
    assert_trips(&mut l, &w, SafeReason::NearFloorEdge, 6);
}

#[test]
fn a_non_finite_fix_trips_safe() {
    let w = world([2.5, 1.5, 0.0]);
    let mut l = flight_loop(&w, ReferenceTrajectory::hold(2.5, 1.5, 0.0));
    run_until_active(&mut l);
    w.borrow_mut().nan_fix = true;
    assert_trips(&mut l, &w, SafeReason::NonFinite, 3);
}

#[test]
fn a_valve_error_closes_everything_and_latches_safe() {
    let w = world([2.45, 1.5, 0.0]);
    let mut l = flight_loop(&w, ReferenceTrajectory::hold(2.5, 1.5, 0.0));
    run_until_active(&mut l);
    w.borrow_mut().valve_fails = true;
    let t = l.step().clone();
    assert_eq!(t.mode, Mode::Abort, "a valve fault latches until restart");
    assert_eq!(t.safe_reason, Some(SafeReason::ValveFault));
    assert_eq!(t.seam_errors.valve, 1);
    assert_eq!(t.valves.on_time, [Duration::ZERO; 8]);
    assert_eq!(w.borrow().closes.len(), 1);
}

#[test]
fn shutdown_closes_the_valves_and_latches_safe() {
    let w = world([2.45, 1.5, 0.0]);
    let mut l = flight_loop(&w, ReferenceTrajectory::hold(2.5, 1.5, 0.0));
    run_until_active(&mut l);
    l.shutdown("operator abort");
    assert_eq!(
        w.borrow().closes.last().map(String::as_str),
        Some("operator abort")
    );
    assert_eq!(
        w.borrow().commands.last().expect("sent").on_time,
        [Duration::ZERO; 8]
    );
    let t = l.step().clone();
    assert_eq!(
        (t.mode, t.safe_reason),
        (Mode::Abort, Some(SafeReason::Shutdown))
    );
}

/// A rigid body on a frictionless floor integrated at 1 ms from the valve schedules.
fn integrate(w: &Shared, rig: &testbed_config::Rig, until: Timestamp) {
    let mut world = w.borrow_mut();
    let Some(command) = world.commands.last().copied() else {
        world.now = until;
        return;
    };
    let step = 1_000_000u64;
    let mut t = world.now.0;
    while t < until.0 {
        let (mut fx, mut fy, mut tau) = (0.0, 0.0, 0.0);
        for (i, th) in rig.thrusters.iter().enumerate() {
            if command.is_open(i, Timestamp(t)) {
                let [dx, dy] = th.unit_direction();
                fx += th.thrust_n * dx;
                fy += th.thrust_n * dy;
                tau += th.thrust_n * th.lever_m();
            }
        }
        let psi = world.pose[2];
        let (s, c) = psi.sin_cos();
        let ax = (c * fx - s * fy) / rig.body.mass_kg;
        let ay = (s * fx + c * fy) / rig.body.mass_kg;
        let alpha = tau / rig.body.inertia_kg_m2;
        let dt = 1e-3;
        for (k, a) in [ax, ay, alpha].into_iter().enumerate() {
            world.pose[k] += world.velocity[k] * dt + 0.5 * a * dt * dt;
            world.velocity[k] += a * dt;
        }
        t += step;
    }
    world.now = until;
}

fn station_keep(seed_offset: [f64; 3]) -> Vec<CycleTelemetry> {
    let rig = common::rig();
    let w = world([2.5 + seed_offset[0], 1.5 + seed_offset[1], seed_offset[2]]);
    let mut l = flight_loop(&w, ReferenceTrajectory::hold(2.5, 1.5, 0.0));
    let mut log = Vec::new();
    for _ in 0..1000 {
        let next = l.next_deadline();
        integrate(&w, &rig, next);
        log.push(l.step().clone());
    }
    log
}

#[test]
fn holds_the_floor_centre_from_an_offset_in_closed_loop() {
    let log = station_keep([0.05, -0.03, 3f64.to_radians()]);
    let last = log.last().expect("ran");
    assert_eq!(last.mode, Mode::Running);
    let settled = &log[log.len() - 200..];
    let worst_pos = settled
        .iter()
        .map(|t| (t.estimate.x_m - 2.5).hypot(t.estimate.y_m - 1.5))
        .fold(0.0, f64::max);
    let worst_heading = settled
        .iter()
        .map(|t| t.estimate.heading_rad.abs())
        .fold(0.0, f64::max);
    println!(
        "last 12 s: worst position error {worst_pos:.4} m, heading {:.3} deg",
        worst_heading.to_degrees()
    );
    assert!(worst_pos < 0.01, "{worst_pos}");
    assert!(worst_heading < 0.5f64.to_radians(), "{worst_heading}");
}

#[test]
fn the_same_inputs_give_the_same_telemetry_bit_for_bit() {
    let a = serde_json::to_string(&station_keep([0.04, 0.02, -0.05])).expect("serialises");
    let b = serde_json::to_string(&station_keep([0.04, 0.02, -0.05])).expect("serialises");
    assert_eq!(a, b);
}

#[test]
fn an_overrun_is_flagged_and_skips_to_the_next_grid_point_without_catch_up() {
    let w = world([2.5, 1.5, 0.0]);
    let mut l = flight_loop(&w, ReferenceTrajectory::hold(2.5, 1.5, 0.0));
    run_until_active(&mut l);
    let before = l.step().cycle;
    // The loop is held up for 130 ms: the next deadline (before + 1) has passed by 70 ms.
    let held = Timestamp(w.borrow().now.0 + 130_000_000);
    w.borrow_mut().now = held;
    let late = l.step().clone();
    assert!(late.overrun);
    assert_eq!(late.cycle, before + 1);
    assert_eq!(
        late.wake_late_us, 70_000.0,
        "the simulated lateness, exactly"
    );
    assert_eq!(l.next_deadline(), Timestamp((before + 3) * 60_000_000));
    let next = l.step().clone();
    assert!(!next.overrun);
    assert_eq!(
        next.cycle,
        before + 3,
        "cycle before + 2 is skipped, not run late"
    );
    assert_eq!(next.wake_late_us, 0.0);
}

#[test]
fn a_clock_that_wakes_at_the_deadline_records_no_wake_lateness() {
    let w = world([2.5, 1.5, 0.0]);
    let mut l = flight_loop(&w, ReferenceTrajectory::hold(2.5, 1.5, 0.0));
    for _ in 0..20 {
        assert_eq!(l.step().wake_late_us, 0.0);
    }
}

#[test]
fn on_the_monotonic_clock_each_cycle_records_how_late_it_woke() {
    use firmware_host::hw::clock::MonotonicClock;
    let w = world([2.5, 1.5, 0.0]);
    let fsw = FlightSoftware::new(
        &common::rig(),
        &common::gains(),
        1,
        ReferenceTrajectory::hold(2.5, 1.5, 0.0),
    )
    .expect("flight software builds");
    let mut l = FlightLoop::new(
        MonotonicClock::new(),
        FakeValves(w.clone()),
        FakeGyro(w.clone(), 0),
        FakeFeed(w.clone()),
        fsw,
    );
    for _ in 0..5 {
        let t = l.step().clone();
        // Timing is noisy: no bound, only that it is a real, non-negative figure.
        assert!(t.wake_late_us.is_finite() && t.wake_late_us >= 0.0);
        let json = serde_json::to_value(&t).expect("serialises");
        assert!(
            json["wake_late_us"].as_f64().is_some_and(|v| v >= 0.0),
            "wake_late_us in the record: {json}"
        );
    }
    assert!(
        l.clock().max_wake_lateness_ns() > 0,
        "the clock slept and measured"
    );
}
