//! `fly`'s control thread allocates nothing per cycle while the real drivers run on their own
//! threads: the gyro driver on a pseudo-terminal, the reel driver against the Modbus RTU twin,
//! the ground link receiving ODOMETRY and TIMESYNC over UDP, the PWM executor sending on the
//! valve channel, and the flight logger writing the MCAP.
//!
//! A counting global allocator counts per thread (a const-initialised thread-local, which
//! needs no allocation itself). `fly` runs in this process on a thread of its own, exactly as
//! the binary runs it; its per-cycle hook reads that thread's count after every cycle into a
//! buffer reserved beforehand. One test in this binary.

mod common;
mod counting_alloc;
mod onboard_rig;

use firmware_host::Mode;
use firmware_host::onboard::fly::fly;
use firmware_host::onboard::signals::StopCause;
use std::sync::atomic::{AtomicBool, Ordering};

#[global_allocator]
static GLOBAL: counting_alloc::PerThread = counting_alloc::PerThread;

/// Cycles flown before stopping (9 s).
const CYCLES: usize = 150;
/// Cycles allowed for start-up: the first fixes, the clock offset, Init -> Active.
const WARM_UP: usize = 60;

static STOP: AtomicBool = AtomicBool::new(false);

fn stop_after_enough() -> Option<StopCause> {
    // As if SIGTERM (15) had come.
    STOP.load(Ordering::SeqCst).then_some(StopCause::Signal(15))
}

#[test]
fn the_control_thread_allocates_nothing_per_cycle_with_the_real_drivers_running() {
    let rig = onboard_rig::Rig::start();
    let onboard = rig.onboard.clone();
    let control = std::thread::Builder::new()
        .name("control".into())
        .spawn(move || {
            counting_alloc::counting(true);
            let mut per_cycle: Vec<(u64, Mode)> = Vec::with_capacity(CYCLES + 8);
            let outcome = fly(&onboard, stop_after_enough, &mut |t| {
                let n = counting_alloc::allocations();
                if per_cycle.len() < per_cycle.capacity() {
                    per_cycle.push((n, t.mode));
                }
                if per_cycle.len() >= CYCLES {
                    STOP.store(true, Ordering::SeqCst);
                }
            })
            .expect("fly starts");
            (per_cycle, outcome)
        })
        .expect("control thread");
    let (per_cycle, outcome) = control.join().expect("the control thread ran");
    assert!(outcome.log.is_ok(), "flight log: {:?}", outcome.log);

    let steady = &per_cycle[WARM_UP..];
    assert!(
        steady.iter().all(|(_, m)| *m == Mode::Running),
        "not Active through the counted cycles: {:?}",
        steady.iter().map(|(_, m)| m).collect::<Vec<_>>()
    );
    let first = steady.first().expect("cycles").0;
    let last = steady.last().expect("cycles").0;
    assert_eq!(
        last - first,
        0,
        "the control thread allocated {} times over {} cycles",
        last - first,
        steady.len() - 1
    );
    // The counter works: start-up on the same thread allocated (files, threads, buffers).
    assert!(per_cycle[0].0 > 0, "the counter counted nothing at all");
}
