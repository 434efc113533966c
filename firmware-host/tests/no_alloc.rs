//! The control path does not allocate: a counting global allocator watches 1000 cycles of
//! `FlightLoop::step` (estimation, control, allocation, safety) against allocation-free fakes.
//! One test in this binary, so no other test thread allocates while it counts.

mod common;

use firmware_host::{FlightLoop, FlightSoftware, Mode, ReferenceTrajectory};
use rig_api::{
    CycleClock, FeedError, Gyro, GyroSample, PoseFix, PositionFeed, SensorError, Timestamp,
    ValveBank, ValveCommand, ValveError, Wake,
};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::rc::Rc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

struct Counting;
static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

// SAFETY: forwards to the system allocator unchanged; only counts calls.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

type Now = Rc<Cell<Timestamp>>;

struct Clock(Now);
impl CycleClock for Clock {
    fn now(&self) -> Timestamp {
        self.0.get()
    }
    fn sleep_until(&mut self, deadline: Timestamp) -> Wake {
        let overrun = self.0.get() > deadline;
        self.0.set(self.0.get().max(deadline));
        Wake {
            at: self.0.get(),
            overrun,
        }
    }
}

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
    assert_eq!(l.flight_software().mode(), Mode::Active);
    COUNTING.store(true, Ordering::SeqCst);
    let mut pulses = 0;
    for _ in 0..1000 {
        let t = l.step();
        pulses += t.valves.on_time.iter().filter(|d| !d.is_zero()).count();
    }
    COUNTING.store(false, Ordering::SeqCst);
    assert_eq!(l.flight_software().mode(), Mode::Active);
    assert!(pulses > 0, "the loop flew");
    assert_eq!(
        ALLOCATIONS.load(Ordering::SeqCst),
        0,
        "the control path allocated"
    );
}
