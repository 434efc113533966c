//! The PWM executor: a dedicated thread that turns each cycle's valve schedule into output
//! edges with about 1 ms resolution, and the deadman that closes every valve when the
//! schedules stop coming.

use crate::events::Detail;
use crate::hw::clock::MonotonicEpoch;
use core::time::Duration;
use rig_api::{THRUSTER_COUNT, Timestamp, ValveBank, ValveCommand, ValveError};
use serde::Serialize;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;

/// Eight digital outputs, one per thruster valve, true = open.
pub trait OutputLines: Send {
    /// Drive every line to the given level.
    fn set(&mut self, levels: [bool; THRUSTER_COUNT]) -> Result<(), ValveError>;

    /// Drive every line low because the executor closes everything: at start, on the
    /// deadman, on `close_all`, after a failed write and when its thread exits. Edges that
    /// happen to leave every valve closed come through [`OutputLines::set`]. The default is
    /// `set` with every line low; backends that tell the two apart (the valve channel's
    /// all-closed message) override it.
    fn close_all(&mut self) -> Result<(), ValveError> {
        self.set([false; THRUSTER_COUNT])
    }
}

/// Why the executor closed every valve by itself or on request.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum CloseCause {
    /// No schedule arrived for the deadman time.
    Deadman,
    /// Writing the outputs failed.
    WriteFailed,
    /// `close_all` was called.
    Requested,
    /// The executor was dropped.
    Dropped,
}

/// One valve output change as executed by the PWM thread.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct ExecutedEdge {
    /// When the thread wrote the outputs, on the monotonic epoch.
    pub at: Timestamp,
    /// When the schedule wanted it (equal to `at` for a close the executor made itself).
    pub scheduled: Timestamp,
    /// `at - scheduled`, ns (0 when early, which does not happen).
    pub lateness_ns: u64,
    /// The valve, 0-based.
    pub valve: u8,
    /// True when it opened.
    pub open: bool,
    /// The cycle of the schedule it belongs to (the last schedule's, for a close).
    pub cycle: u64,
    /// Set when the executor closed the valve by itself or on request rather than on
    /// schedule: the deadman, a failed write, `close_all`, the executor's end.
    pub forced_by: Option<CloseCause>,
}

/// Told of every executed edge, on the PWM thread: must not block (a lock-free push).
pub trait EdgeObserver: Send {
    /// One edge, just executed.
    fn on_edge(&mut self, edge: &ExecutedEdge);
}

/// Options of [`PwmExecutor::start_with`].
#[derive(Default)]
pub struct PwmOptions {
    /// SCHED_FIFO priority the PWM thread takes for itself; `None` keeps the normal
    /// scheduler. A refusal is logged once and recorded in [`PwmStatus::fifo_priority`].
    pub rt_priority: Option<u8>,
    /// Told of every executed edge.
    pub observer: Option<Box<dyn EdgeObserver>>,
}

impl core::fmt::Debug for PwmOptions {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("PwmOptions")
            .field("rt_priority", &self.rt_priority)
            .field("observer", &self.observer.is_some())
            .finish()
    }
}

/// Counters and edge timing, for telemetry and benchmarks.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct PwmStatus {
    /// Schedules received.
    pub schedules: u64,
    /// Output edges executed on schedule.
    pub edges: u64,
    /// Latest edge after its scheduled time, ns.
    pub max_edge_lateness_ns: u64,
    /// Sum of edge lateness, ns (mean = sum / edges).
    pub sum_edge_lateness_ns: u64,
    /// Times the deadman closed the valves.
    pub deadman_trips: u64,
    /// Failed output writes.
    pub write_failures: u64,
    /// The most recent close and why.
    pub last_close: Option<CloseCause>,
    /// When the most recent close happened.
    pub last_close_at: Option<Timestamp>,
    /// The PWM thread's SCHED_FIFO priority, once granted.
    pub fifo_priority: Option<u8>,
    /// The OS error number of a refused SCHED_FIFO request.
    pub fifo_refused_errno: Option<i32>,
}

impl PwmStatus {
    /// Mean edge lateness, ns.
    pub fn mean_edge_lateness_ns(&self) -> f64 {
        if self.edges == 0 {
            0.0
        } else {
            self.sum_edge_lateness_ns as f64 / self.edges as f64
        }
    }
}

#[derive(Debug, Default)]
struct Shared {
    pending: Option<ValveCommand>,
    close_requests: u64,
    closes_done: u64,
    shutdown: bool,
    failure: Option<String>,
    status: PwmStatus,
    /// The reason given to the latest `close_all`, logged by the PWM thread.
    close_reason: Detail,
}

#[derive(Debug)]
struct Channel {
    state: Mutex<Shared>,
    wake: Condvar,
}

impl Channel {
    fn lock(&self) -> MutexGuard<'_, Shared> {
        // A poisoned lock only means the other side panicked; the data is still usable and
        // the valves must still be closable.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// The executor's timing configuration.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PwmTiming {
    /// The control cycle (the longest on-time a schedule may ask for).
    pub cycle: Duration,
    /// Close everything when no schedule has arrived for this long.
    pub deadman: Duration,
}

impl PwmTiming {
    /// From the rig's timing section.
    pub fn from_rig(timing: &testbed_config::Timing) -> Self {
        let cycle = Duration::from_millis(u64::from(timing.control_cycle_ms));
        PwmTiming {
            cycle,
            deadman: cycle * timing.valve_deadman_cycles,
        }
    }
}

/// Runs valve schedules on a set of output lines from its own thread.
#[derive(Debug)]
pub struct PwmExecutor<L: OutputLines + 'static> {
    channel: Arc<Channel>,
    thread: Option<JoinHandle<()>>,
    timing: PwmTiming,
    _lines: core::marker::PhantomData<fn() -> L>,
}

/// The lines, closed whenever this guard goes away (thread exit or panic).
struct LineGuard<L: OutputLines> {
    lines: L,
    levels: [bool; THRUSTER_COUNT],
    observer: Option<Box<dyn EdgeObserver>>,
    /// The cycle of the latest schedule taken.
    cycle: u64,
}

impl<L: OutputLines> LineGuard<L> {
    fn report(&mut self, edge: ExecutedEdge) {
        if let Some(o) = self.observer.as_mut() {
            o.on_edge(&edge);
        }
    }
}

impl<L: OutputLines> Drop for LineGuard<L> {
    fn drop(&mut self) {
        if let Err(e) = self.lines.close_all() {
            tracing::error!(%e, "closing the valves on executor exit failed");
        }
    }
}

impl<L: OutputLines + 'static> PwmExecutor<L> {
    /// Drive every line low, then start the executor thread.
    pub fn start(lines: L, epoch: MonotonicEpoch, timing: PwmTiming) -> Result<Self, ValveError> {
        Self::start_with(lines, epoch, timing, PwmOptions::default())
    }

    /// [`PwmExecutor::start`] with options: the thread takes SCHED_FIFO at
    /// `options.rt_priority` itself, and tells `options.observer` of every edge it executes,
    /// closes it makes by itself included.
    pub fn start_with(
        mut lines: L,
        epoch: MonotonicEpoch,
        timing: PwmTiming,
        options: PwmOptions,
    ) -> Result<Self, ValveError> {
        lines.close_all()?;
        let channel = Arc::new(Channel {
            state: Mutex::new(Shared::default()),
            wake: Condvar::new(),
        });
        let worker = Arc::clone(&channel);
        let guard = LineGuard {
            lines,
            levels: [false; THRUSTER_COUNT],
            observer: options.observer,
            cycle: 0,
        };
        let rt_priority = options.rt_priority;
        let thread = std::thread::Builder::new()
            .name("valve-pwm".into())
            .spawn(move || {
                if let Some(priority) = rt_priority {
                    take_fifo(&worker, priority);
                }
                run(guard, &worker, epoch, timing);
            })
            .map_err(|e| ValveError::Device(format!("cannot start the PWM thread: {e}")))?;
        Ok(PwmExecutor {
            channel,
            thread: Some(thread),
            timing,
            _lines: core::marker::PhantomData,
        })
    }

    /// Counters and edge timing so far.
    pub fn status(&self) -> PwmStatus {
        self.channel.lock().status
    }

    /// The timing it runs with.
    pub fn timing(&self) -> PwmTiming {
        self.timing
    }
}

impl<L: OutputLines + 'static> ValveBank for PwmExecutor<L> {
    fn apply(&mut self, command: &ValveCommand) -> Result<(), ValveError> {
        if let Some(i) = command.on_time.iter().position(|t| *t > self.timing.cycle) {
            return Err(ValveError::InvalidSchedule(format!(
                "valve {i} on-time {:?} is longer than the {:?} cycle",
                command.on_time[i], self.timing.cycle
            )));
        }
        let mut shared = self.channel.lock();
        if let Some(failure) = &shared.failure {
            return Err(ValveError::Write(failure.clone()));
        }
        shared.pending = Some(*command);
        drop(shared);
        self.channel.wake.notify_all();
        Ok(())
    }

    fn close_all(&mut self, reason: &str) -> Result<(), ValveError> {
        // Logged by the PWM thread: the caller is the control thread.
        let mut shared = self.channel.lock();
        shared.close_reason = Detail::new(reason);
        // A schedule handed over but not yet started must not open the valves after the close.
        shared.pending = None;
        shared.close_requests += 1;
        let wanted = shared.close_requests;
        self.channel.wake.notify_all();
        // Wait briefly for the thread to confirm, so "closed" means closed.
        let (shared, _) = self
            .channel
            .wake
            .wait_timeout_while(shared, self.timing.cycle, |s| {
                s.closes_done < wanted && s.failure.is_none()
            })
            .unwrap_or_else(|p| p.into_inner());
        match &shared.failure {
            Some(f) => Err(ValveError::Write(f.clone())),
            None if shared.closes_done < wanted => Err(ValveError::Write(
                "the PWM thread did not confirm closing".into(),
            )),
            None => Ok(()),
        }
    }
}

impl<L: OutputLines + 'static> Drop for PwmExecutor<L> {
    fn drop(&mut self) {
        self.channel.lock().shutdown = true;
        self.channel.wake.notify_all();
        if let Some(thread) = self.thread.take() {
            if thread.join().is_err() {
                tracing::error!("the PWM thread panicked; its line guard closed the valves");
            }
        }
    }
}

fn levels_at(command: &ValveCommand, t: Timestamp) -> [bool; THRUSTER_COUNT] {
    core::array::from_fn(|i| command.is_open(i, t))
}

/// The first edge of `command` after `t`.
fn next_edge(command: &ValveCommand, t: Timestamp) -> Option<Timestamp> {
    let mut next: Option<Timestamp> = None;
    for on in command.on_time.iter().filter(|d| !d.is_zero()) {
        let close = command.start.saturating_add(*on);
        let edge = if t < command.start {
            command.start
        } else if t < close {
            close
        } else {
            continue;
        };
        next = Some(next.map_or(edge, |n| n.min(edge)));
    }
    next
}

/// SCHED_FIFO at `priority` for the calling (PWM) thread; a refusal is logged once and
/// recorded in the status.
fn take_fifo(channel: &Channel, priority: u8) {
    match crate::hw::realtime::set_thread_fifo(priority) {
        Ok(()) => {
            channel.lock().status.fifo_priority = Some(priority);
            tracing::info!(priority, "PWM thread runs SCHED_FIFO");
        }
        Err(e) => {
            channel.lock().status.fifo_refused_errno = e.raw_os_error();
            tracing::warn!(
                priority,
                %e,
                "PWM thread: SCHED_FIFO refused; running on the normal scheduler"
            );
        }
    }
}

fn close<L: OutputLines>(
    guard: &mut LineGuard<L>,
    channel: &Channel,
    cause: CloseCause,
    at: Timestamp,
) {
    let result = guard.lines.close_all();
    let was = core::mem::replace(&mut guard.levels, [false; THRUSTER_COUNT]);
    if result.is_ok() {
        for (valve, _) in was.iter().enumerate().filter(|(_, open)| **open) {
            guard.report(ExecutedEdge {
                at,
                scheduled: at,
                lateness_ns: 0,
                valve: valve as u8,
                open: false,
                cycle: guard.cycle,
                forced_by: Some(cause),
            });
        }
    }
    let mut shared = channel.lock();
    shared.status.last_close = Some(cause);
    shared.status.last_close_at = Some(at);
    if let Err(e) = result {
        shared.status.write_failures += 1;
        shared.failure = Some(format!("closing the valves failed: {e}"));
        tracing::error!(%e, ?cause, "closing the valves failed");
    }
}

fn run<L: OutputLines>(
    mut guard: LineGuard<L>,
    channel: &Channel,
    epoch: MonotonicEpoch,
    timing: PwmTiming,
) {
    let deadman_ns = timing.deadman.as_nanos() as u64;
    let mut current: Option<ValveCommand> = None;
    let mut last_schedule_at: Option<Timestamp> = None;
    loop {
        let mut shared = channel.lock();
        if shared.shutdown {
            drop(shared);
            close(&mut guard, channel, CloseCause::Dropped, epoch.now());
            return;
        }
        if shared.closes_done < shared.close_requests {
            let wanted = shared.close_requests;
            let reason = shared.close_reason;
            drop(shared);
            current = None;
            last_schedule_at = None;
            close(&mut guard, channel, CloseCause::Requested, epoch.now());
            channel.lock().closes_done = wanted;
            channel.wake.notify_all();
            // Logged after the close and its confirmation: a slow log writer never delays them.
            tracing::warn!(reason = reason.as_str(), "every valve closed");
            continue;
        }
        if let Some(command) = shared.pending.take() {
            if shared.failure.is_none() {
                guard.cycle = command.cycle;
                current = Some(command);
                last_schedule_at = Some(epoch.now());
                shared.status.schedules += 1;
            }
        }
        drop(shared);

        let now = epoch.now();
        if let Some(received) = last_schedule_at {
            if now.as_nanos() >= received.as_nanos().saturating_add(deadman_ns) {
                current = None;
                last_schedule_at = None;
                close(&mut guard, channel, CloseCause::Deadman, now);
                channel.lock().status.deadman_trips += 1;
                tracing::warn!(
                    deadman_ms = timing.deadman.as_millis() as u64,
                    "valve deadman: no schedule within the deadman time, every valve closed"
                );
                continue;
            }
        }

        let desired = current.map_or([false; THRUSTER_COUNT], |c| levels_at(&c, now));
        if desired != guard.levels {
            match guard.lines.set(desired) {
                Ok(()) => {
                    let mut edges = [None; THRUSTER_COUNT];
                    let mut shared = channel.lock();
                    if let Some(c) = &current {
                        let changes = desired.iter().zip(guard.levels).zip(c.on_time);
                        for (valve, ((&open, was_open), on_time)) in changes.enumerate() {
                            if open == was_open {
                                continue;
                            }
                            let scheduled = if open {
                                c.start
                            } else {
                                c.start.saturating_add(on_time)
                            };
                            let late = now.as_nanos().saturating_sub(scheduled.as_nanos());
                            let s = &mut shared.status;
                            s.edges += 1;
                            s.sum_edge_lateness_ns = s.sum_edge_lateness_ns.saturating_add(late);
                            s.max_edge_lateness_ns = s.max_edge_lateness_ns.max(late);
                            edges[valve] = Some(ExecutedEdge {
                                at: now,
                                scheduled,
                                lateness_ns: late,
                                valve: valve as u8,
                                open,
                                cycle: c.cycle,
                                forced_by: None,
                            });
                        }
                    }
                    drop(shared);
                    guard.levels = desired;
                    for edge in edges.into_iter().flatten() {
                        guard.report(edge);
                    }
                }
                Err(e) => {
                    tracing::error!(%e, "valve output write failed; closing every valve");
                    {
                        let mut shared = channel.lock();
                        shared.status.write_failures += 1;
                        shared.failure = Some(e.to_string());
                    }
                    current = None;
                    last_schedule_at = None;
                    close(&mut guard, channel, CloseCause::WriteFailed, now);
                    continue;
                }
            }
        }

        // Sleep until the next edge or the deadman, whichever comes first, unless woken by a
        // new schedule, a close request or shutdown.
        let mut wake_at = current.and_then(|c| next_edge(&c, now));
        if let Some(received) = last_schedule_at {
            let deadman_at = Timestamp(received.as_nanos().saturating_add(deadman_ns));
            wake_at = Some(wake_at.map_or(deadman_at, |w| w.min(deadman_at)));
        }
        let shared = channel.lock();
        let idle = |s: &mut Shared| {
            s.pending.is_none() && !s.shutdown && s.closes_done >= s.close_requests
        };
        match wake_at {
            Some(at) => {
                let wait = at.saturating_since(epoch.now());
                if !wait.is_zero() {
                    drop(
                        channel
                            .wake
                            .wait_timeout_while(shared, wait, idle)
                            .unwrap_or_else(|p| p.into_inner()),
                    );
                }
            }
            None => {
                drop(
                    channel
                        .wake
                        .wait_while(shared, idle)
                        .unwrap_or_else(|p| p.into_inner()),
                );
            }
        }
    }
}
