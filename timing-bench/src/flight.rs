//! The real flight loop on the real clock and PWM executor, with fake sensors that keep it
//! Active and firing thrusters, and a clock wrapper that records every wake-up.

use crate::hist::Histogram;
use anyhow::{Context, Result, bail};
use firmware_host::hw::clock::{MonotonicClock, MonotonicEpoch};
use firmware_host::hw::pwm::{OutputLines, PwmExecutor, PwmStatus, PwmTiming};
use firmware_host::hw::realtime::set_thread_fifo;
use firmware_host::{FlightLoop, FlightSoftware, ReferenceTrajectory};
use rig_api::{
    CycleClock, FeedError, Gyro, GyroSample, PoseFix, PositionFeed, SensorError, THRUSTER_COUNT,
    Timestamp, ValveError, Wake,
};
use serde::Serialize;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use testbed_config::{Gains, Rig};

/// Where the fake simulator holds: the middle of the floor.
const HOLD_M: [f64; 2] = [2.5, 1.5];
/// The fake position wanders this far from the hold point in x and y, m.
const WANDER_M: f64 = 0.03;
/// ... with this period, s (x and y a quarter period apart).
const WANDER_PERIOD_S: f64 = 8.0;
/// The fake camera's frame interval, ns (30 Hz).
const FIX_INTERVAL_NS: u64 = 33_333_333;
/// The fake camera's latency (capture to arrival), ns.
const FIX_LATENCY_NS: u64 = 50_000_000;

/// A [`CycleClock`] on [`MonotonicClock`] that records every wake-up lateness (wake time
/// minus deadline, overruns included) into a preallocated histogram, and counts overruns
/// and deadlines the loop skipped.
#[derive(Debug)]
pub struct RecordingClock {
    inner: MonotonicClock,
    hist: Histogram,
    cycle_ns: u64,
    last_deadline: Option<u64>,
    overruns: u64,
    skipped: u64,
    wakes: u64,
    worst_wake: u64,
    live: Arc<Live>,
}

/// Figures the main thread reads while the loop runs (progress lines).
#[derive(Debug, Default)]
pub struct Live {
    /// Cycles done.
    pub cycles: AtomicU64,
    /// Worst wake-up lateness so far, ns.
    pub max_late_ns: AtomicU64,
    /// Overruns plus skipped deadlines so far.
    pub missed: AtomicU64,
}

impl RecordingClock {
    fn new(inner: MonotonicClock, hist_max_us: usize, cycle_ns: u64, live: Arc<Live>) -> Self {
        RecordingClock {
            inner,
            hist: Histogram::new(hist_max_us),
            cycle_ns: cycle_ns.max(1),
            last_deadline: None,
            overruns: 0,
            skipped: 0,
            wakes: 0,
            worst_wake: 0,
            live,
        }
    }
}

impl CycleClock for RecordingClock {
    fn now(&self) -> Timestamp {
        self.inner.now()
    }

    fn sleep_until(&mut self, deadline: Timestamp) -> Wake {
        let wake = self.inner.sleep_until(deadline);
        let late = wake.at.as_nanos().saturating_sub(deadline.as_nanos());
        if late > self.hist.max_ns() || self.wakes == 0 {
            self.worst_wake = self.wakes;
        }
        self.wakes += 1;
        self.hist.record_ns(late);
        if wake.overrun {
            self.overruns += 1;
        }
        if let Some(last) = self.last_deadline {
            let steps = deadline.as_nanos().saturating_sub(last) / self.cycle_ns;
            self.skipped += steps.saturating_sub(1);
        }
        self.last_deadline = Some(deadline.as_nanos());
        self.live.cycles.fetch_add(1, Ordering::Relaxed);
        self.live.max_late_ns.fetch_max(late, Ordering::Relaxed);
        self.live
            .missed
            .store(self.overruns + self.skipped, Ordering::Relaxed);
        wake
    }
}

/// Output lines that only count writes: the PWM executor's timing without a device.
#[derive(Debug, Default)]
pub struct CountingLines(Arc<AtomicU64>);

impl OutputLines for CountingLines {
    fn set(&mut self, _levels: [bool; THRUSTER_COUNT]) -> Result<(), ValveError> {
        self.0.fetch_add(1, Ordering::Relaxed);
        Ok(())
    }
}

/// A gyro at rest, sampled whenever asked.
#[derive(Debug)]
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

/// A 30 Hz camera whose fixes wander a few cm around the hold point, so the position
/// controller keeps commanding changing pulses.
#[derive(Debug)]
struct WanderingFeed {
    epoch: MonotonicEpoch,
    simulator: u8,
    next_capture_ns: u64,
}

impl PositionFeed for WanderingFeed {
    fn next_fix(&mut self) -> Result<Option<PoseFix>, FeedError> {
        if self.next_capture_ns.saturating_add(FIX_LATENCY_NS) > self.epoch.now().as_nanos() {
            return Ok(None);
        }
        let t = self.next_capture_ns;
        self.next_capture_ns += FIX_INTERVAL_NS;
        let phase = std::f64::consts::TAU * (t as f64 * 1e-9) / WANDER_PERIOD_S;
        Ok(Some(PoseFix {
            simulator: self.simulator,
            capture_time: Timestamp(t),
            x_m: HOLD_M[0] + WANDER_M * phase.sin(),
            y_m: HOLD_M[1] + WANDER_M * phase.cos(),
            heading_rad: 0.0,
            sigma_pos_m: 0.001,
            sigma_heading_rad: 0.005,
        }))
    }
}

/// What one loop run asks for.
#[derive(Clone, Debug)]
pub struct LoopPlan {
    /// The rig file.
    pub rig: Rig,
    /// The gains file.
    pub gains: Gains,
    /// The simulator flown.
    pub simulator: u8,
    /// Cycles to run.
    pub cycles: u64,
    /// SCHED_FIFO priority of the loop thread; `None` keeps the normal scheduler.
    pub loop_priority: Option<u8>,
    /// SCHED_FIFO priority of the PWM thread; `None` keeps the normal scheduler.
    pub pwm_priority: Option<u8>,
    /// Histogram limit, µs.
    pub hist_max_us: usize,
}

/// Scheduling a thread actually ran with, read back from /proc.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct ThreadSched {
    /// Thread name.
    pub name: String,
    /// "SCHED_FIFO", "SCHED_OTHER", ...
    pub policy: String,
    /// Real-time priority (0 for the normal scheduler).
    pub rt_priority: u32,
}

/// What one loop run measured.
#[derive(Debug)]
pub struct LoopResult {
    /// Wake-up lateness of every cycle.
    pub hist: Histogram,
    /// Deadlines that had passed when the loop asked to sleep.
    pub overruns: u64,
    /// Cycle deadlines the loop skipped after an overrun.
    pub skipped: u64,
    /// Which wake-up of the run (0 = first) was the latest.
    pub worst_wake: u64,
    /// Cycles run.
    pub cycles: u64,
    /// Cycles that ended in Active mode.
    pub active_cycles: u64,
    /// Why the loop went Safe, if it did.
    pub safe_reason: Option<String>,
    /// The PWM executor's counters and edge timing.
    pub pwm: PwmStatus,
    /// Cycles whose schedule opened at least one valve.
    pub firing_cycles: u64,
    /// Writes to the output lines (edges of any valve at one instant count once).
    pub line_writes: u64,
    /// Real-time requests the system refused.
    pub refused: Vec<String>,
    /// The loop and PWM threads' scheduling, read back while running.
    pub threads: Vec<ThreadSched>,
}

/// Run the flight loop for `plan.cycles` cycles on the calling thread (a fresh thread of
/// the normal scheduler: it gives the PWM thread its priority by starting it while at that
/// priority, then takes the loop's).
pub fn run_loop(plan: &LoopPlan, live: Arc<Live>) -> Result<LoopResult> {
    let mut refused = Vec::new();
    let mut fifo = |priority: Option<u8>, who: &str| {
        if let Some(p) = priority {
            if let Err(e) = set_thread_fifo(p) {
                refused.push(format!("SCHED_FIFO priority {p} for the {who} thread: {e}"));
            }
        }
    };
    // The executor's thread inherits the scheduling of the thread that starts it.
    fifo(plan.pwm_priority, "PWM");
    let epoch = MonotonicEpoch::now_epoch();
    let timing = PwmTiming::from_rig(&plan.rig.timing);
    let writes = Arc::new(AtomicU64::new(0));
    let exec = PwmExecutor::start(CountingLines(writes.clone()), epoch, timing)
        .map_err(|e| anyhow::anyhow!("starting the PWM executor: {e}"))?;
    fifo(plan.loop_priority, "loop");

    let fsw = FlightSoftware::new(
        &plan.rig,
        &plan.gains,
        plan.simulator,
        ReferenceTrajectory::hold(HOLD_M[0], HOLD_M[1], 0.0),
    )
    .map_err(|e| anyhow::anyhow!("building the flight software: {e}"))?;
    let cycle_ns = timing.cycle.as_nanos() as u64;
    let clock = RecordingClock::new(
        MonotonicClock::with_epoch(epoch),
        plan.hist_max_us,
        cycle_ns,
        live,
    );
    let feed = WanderingFeed {
        epoch,
        simulator: plan.simulator,
        next_capture_ns: 0,
    };
    let mut l = FlightLoop::new(clock, exec, StillGyro(epoch), feed, fsw);

    let mut active_cycles = 0;
    let mut firing_cycles = 0;
    let mut threads = Vec::new();
    for k in 0..plan.cycles {
        let t = l.step();
        if t.mode.flies() {
            active_cycles += 1;
        }
        if t.valves.on_time.iter().any(|d| !d.is_zero()) {
            firing_cycles += 1;
        }
        if k == 2 {
            threads = read_thread_sched();
        }
    }
    let safe_reason = l
        .flight_software()
        .telemetry()
        .safe_reason
        .map(|r| r.describe().to_string());
    let pwm = l.valves().status();
    // Dropping the loop drops the executor, whose thread closes every line on exit.
    let clock = l.clock();
    if clock.hist.total() != plan.cycles {
        bail!(
            "recorded {} wake-ups for {} cycles",
            clock.hist.total(),
            plan.cycles
        );
    }
    Ok(LoopResult {
        hist: clock.hist.clone(),
        overruns: clock.overruns,
        skipped: clock.skipped,
        worst_wake: clock.worst_wake,
        cycles: plan.cycles,
        active_cycles,
        safe_reason,
        pwm,
        firing_cycles,
        line_writes: writes.load(Ordering::Relaxed),
        refused,
        threads,
    })
}

/// The scheduling of this process's threads, from /proc/self/task/*/stat.
fn read_thread_sched() -> Vec<ThreadSched> {
    let Ok(dir) = std::fs::read_dir("/proc/self/task") else {
        return Vec::new();
    };
    let mut out: Vec<ThreadSched> = dir
        .filter_map(|e| e.ok())
        .filter_map(|e| std::fs::read_to_string(e.path().join("stat")).ok())
        .filter_map(|s| parse_stat(&s))
        .collect();
    out.sort_by(|a, b| a.name.cmp(&b.name));
    out
}

/// Name, policy and rt priority from one `stat` line (fields 2, 41 and 40).
fn parse_stat(stat: &str) -> Option<ThreadSched> {
    let open = stat.find('(')?;
    let close = stat.rfind(')')?;
    let name = stat.get(open + 1..close)?.to_string();
    let rest: Vec<&str> = stat.get(close + 1..)?.split_whitespace().collect();
    // `rest[0]` is field 3 (state).
    let rt_priority = rest.get(37)?.parse().ok()?;
    let policy = match rest.get(38)?.parse::<i32>().ok()? {
        libc::SCHED_OTHER => "SCHED_OTHER",
        libc::SCHED_FIFO => "SCHED_FIFO",
        libc::SCHED_RR => "SCHED_RR",
        libc::SCHED_BATCH => "SCHED_BATCH",
        libc::SCHED_IDLE => "SCHED_IDLE",
        _ => "other",
    }
    .to_string();
    Some(ThreadSched {
        name,
        policy,
        rt_priority,
    })
}

/// Run a loop on a new thread named `flight-loop`.
pub fn spawn_loop(
    plan: LoopPlan,
    live: Arc<Live>,
) -> Result<std::thread::JoinHandle<Result<LoopResult>>> {
    std::thread::Builder::new()
        .name("flight-loop".into())
        .spawn(move || run_loop(&plan, live))
        .context("cannot start the loop thread")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_name_policy_and_priority_from_a_stat_line() {
        let line = "1234 (valve pwm) S 1 1234 1234 0 -1 4194560 100 0 0 0 0 0 0 0 -82 0 1 \
                    0 100 1000 10 18446744073709551615 1 1 0 0 0 0 0 0 0 0 0 0 17 1 81 1 0 0 0";
        let s = parse_stat(line).expect("parses");
        assert_eq!(s.name, "valve pwm");
        assert_eq!(s.rt_priority, 81);
        assert_eq!(s.policy, "SCHED_FIFO");
    }

    #[test]
    fn the_clock_counts_skipped_deadlines() {
        let live = Arc::new(Live::default());
        let mut c = RecordingClock::new(MonotonicClock::new(), 10, 1_000_000, live.clone());
        let now = c.now().as_nanos();
        let base = (now / 1_000_000 + 2) * 1_000_000;
        c.sleep_until(Timestamp(base));
        c.sleep_until(Timestamp(base + 3_000_000));
        assert_eq!(c.skipped, 2);
        assert_eq!(c.hist.total(), 2);
        assert_eq!(live.cycles.load(Ordering::Relaxed), 2);
    }
}
