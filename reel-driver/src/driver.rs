//! The reel driver: one thread runs the tension loop (read inputs -> step -> write outputs)
//! at its own period; the on-board control loop talks to it only through [`rig_api::Reel`],
//! which swaps the newest set-point and state through short critical sections and never
//! waits on the serial line.

use crate::controller::{ControllerCounters, ReelController, ReelEvent, StepResult, flags};
use crate::link::{LinkError, ModbusLink, Rs485Mode};
use crate::registers::Outputs;
use rig_api::{Reel, ReelError, ReelMode, ReelSetpoint, ReelState, Timestamp};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use testbed_config::reel::{ReelGains, ReelRig};

/// Why the driver could not start.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DriverError {
    /// The loop thread or its runtime could not be created.
    #[error("cannot start the reel loop: {0}")]
    Start(String),
}

/// What the link and the loop have been through, for telemetry and the summary.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct LinkStats {
    /// Loop periods run.
    pub periods: u64,
    /// Periods whose read and write both succeeded.
    pub good_periods: u64,
    /// Requests that got no reply in time.
    pub timeouts: u64,
    /// Replies that did not decode (wrong CRC, corrupted bytes).
    pub corrupt_replies: u64,
    /// Exception responses.
    pub exceptions: u64,
    /// Late replies: replies to an earlier request (their echoed request tag is not the one
    /// just sent, or their function is another request's). Dropped unread, and the exchange
    /// failed; none of them ever reached the controller.
    pub late_replies: u64,
    /// Port or protocol errors (open failures, malformed replies).
    pub other_errors: u64,
    /// Requests repeated within a period after a failure.
    pub retries: u64,
    /// Times the port was reopened after a failure.
    pub reconnects: u64,
    /// Times the link was declared down.
    pub link_downs: u64,
    /// Whether the link is down now.
    pub link_down: bool,
    /// Periods that started late by more than a period (the schedule skipped ahead).
    pub overruns: u64,
    /// Periods that started too late to leave time for a request (the machine stalled the
    /// loop thread); nothing was sent, and the controller watchdog covers the gap.
    pub skipped_periods: u64,
    /// Periods that held their outputs: no fresh sample was read (every attempt failed, a
    /// late reply among them, or the period was skipped), so the controller did not step and
    /// nothing was written; the controller keeps the outputs of the last good period, and
    /// its watchdog stops the motors if this goes on.
    pub held_periods: u64,
    /// Largest lateness of a period start, us.
    pub max_lateness_us: u64,
    /// Whether the kernel RS-485 mode is in use.
    pub kernel_rs485: bool,
}

impl LinkStats {
    /// Every failed request, of any kind.
    pub fn link_errors(&self) -> u64 {
        self.timeouts
            + self.corrupt_replies
            + self.exceptions
            + self.late_replies
            + self.other_errors
    }
}

#[derive(Debug)]
struct Shared {
    setpoint: Mutex<ReelSetpoint>,
    state: Mutex<Option<ReelState>>,
    last_step: Mutex<Option<StepResult>>,
    new_gains: Mutex<Option<ReelGains>>,
    stats: Mutex<LinkStats>,
    counters: Mutex<ControllerCounters>,
    stop: AtomicBool,
}

/// Ask for SCHED_FIFO at `priority` for the calling thread (0: leave it alone). Refusal (no
/// CAP_SYS_NICE, no RT budget) is not an error: the loop runs at normal priority.
pub fn set_realtime_priority(priority: u8) {
    if priority == 0 {
        return;
    }
    let param = libc::sched_param {
        sched_priority: i32::from(priority),
    };
    // SAFETY: pid 0 is the calling thread; `param` is a valid sched_param for the call.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc == 0 {
        tracing::debug!(priority, "thread runs SCHED_FIFO");
    } else {
        tracing::info!(
            priority,
            error = %std::io::Error::last_os_error(),
            "SCHED_FIFO refused; running at normal priority"
        );
    }
}

/// Lock, shrugging off poisoning: the data are plain values that stay valid.
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// Reads a running driver's link statistics and counters from another thread.
#[derive(Clone, Debug)]
pub struct ReelMonitor {
    shared: Arc<Shared>,
}

impl ReelMonitor {
    /// Link and loop statistics so far.
    pub fn stats(&self) -> LinkStats {
        *lock(&self.shared.stats)
    }

    /// Slack and over-tension events so far.
    pub fn counters(&self) -> ControllerCounters {
        *lock(&self.shared.counters)
    }
}

/// The running driver. Dropping it stops the loop, which sends motors-off-brake-on first.
#[derive(Debug)]
pub struct ReelDriver {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

impl ReelDriver {
    /// Start the loop on `port`. `epoch` is the on-board clock's zero, for state timestamps.
    /// The reel starts in [`ReelMode::Brake`] (motors off, brake on, as the controller powers
    /// up) until the first command: a spool released before the flight software commands it
    /// would pay out under the line's tension.
    pub fn spawn(
        port: impl Into<PathBuf>,
        rig: &ReelRig,
        gains: &ReelGains,
        epoch: Instant,
    ) -> Result<Self, DriverError> {
        let shared = Arc::new(Shared {
            setpoint: Mutex::new(ReelSetpoint {
                mode: ReelMode::Brake,
                tension_n: rig.limits.tension_min_n,
                speed_m_s: 0.0,
            }),
            state: Mutex::new(None),
            last_step: Mutex::new(None),
            new_gains: Mutex::new(None),
            stats: Mutex::new(LinkStats::default()),
            counters: Mutex::new(ControllerCounters::default()),
            stop: AtomicBool::new(false),
        });
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_time()
            .enable_io()
            .build()
            .map_err(|e| DriverError::Start(e.to_string()))?;
        let link = ModbusLink::new(&port.into(), rig.link.baud_rate_bit_s, rig.link.slave_id);
        let task = LoopTask {
            shared: Arc::clone(&shared),
            link,
            controller: ReelController::new(rig, gains),
            rig: rig.clone(),
            epoch,
        };
        let priority = rig.loop_rt_priority;
        let thread = std::thread::Builder::new()
            .name("reel-loop".into())
            .spawn(move || {
                set_realtime_priority(priority);
                runtime.block_on(task.run())
            })
            .map_err(|e| DriverError::Start(e.to_string()))?;
        Ok(Self {
            shared,
            thread: Some(thread),
        })
    }

    /// Link and loop statistics so far.
    pub fn stats(&self) -> LinkStats {
        *lock(&self.shared.stats)
    }

    /// A handle that reads the link statistics from another thread (the flight log's status
    /// poller) while the driver itself is the control loop's reel seam.
    pub fn monitor(&self) -> ReelMonitor {
        ReelMonitor {
            shared: Arc::clone(&self.shared),
        }
    }

    /// Slack and over-tension events so far.
    pub fn counters(&self) -> ControllerCounters {
        *lock(&self.shared.counters)
    }

    /// The newest loop step (measurements, outputs, set-point), for logging.
    pub fn last_step(&self) -> Option<StepResult> {
        *lock(&self.shared.last_step)
    }

    /// New gains, applied bumplessly at the next period.
    pub fn set_gains(&self, gains: &ReelGains) {
        *lock(&self.shared.new_gains) = Some(gains.clone());
    }

    /// Stop the loop and wait for it (it sends motors off, brake on, as its last request).
    pub fn shutdown(mut self) {
        self.stop_and_join();
    }

    fn stop_and_join(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            if t.join().is_err() {
                tracing::error!(
                    "reel loop thread panicked; the controller watchdog stops the motors"
                );
            }
        }
    }
}

impl Drop for ReelDriver {
    fn drop(&mut self) {
        self.stop_and_join();
    }
}

impl Reel for ReelDriver {
    fn command(&mut self, setpoint: &ReelSetpoint) -> Result<(), ReelError> {
        *lock(&self.shared.setpoint) = *setpoint;
        if lock(&self.shared.stats).link_down {
            return Err(ReelError::LinkDown(
                "no reply from the reel controller; its watchdog has stopped the motors".into(),
            ));
        }
        Ok(())
    }

    fn state(&mut self) -> Result<Option<ReelState>, ReelError> {
        let state = lock(&self.shared.state).take();
        if state.is_none() && lock(&self.shared.stats).link_down {
            return Err(ReelError::LinkDown(
                "no reply from the reel controller".into(),
            ));
        }
        Ok(state)
    }
}

struct LoopTask {
    shared: Arc<Shared>,
    link: ModbusLink,
    controller: ReelController,
    rig: ReelRig,
    epoch: Instant,
}

impl LoopTask {
    fn count(&self, error: &LinkError) {
        let mut s = lock(&self.shared.stats);
        match error {
            LinkError::Timeout(_) => s.timeouts += 1,
            LinkError::CorruptReply(_) => s.corrupt_replies += 1,
            LinkError::Exception(_) => s.exceptions += 1,
            e if e.is_late_reply() => s.late_replies += 1,
            _ => s.other_errors += 1,
        }
    }

    /// Time left before `deadline`, capped at the configured response timeout.
    fn budget(&self, deadline: Instant) -> Option<Duration> {
        let left = deadline.checked_duration_since(Instant::now())?;
        let cap = Duration::from_millis(u64::from(self.rig.link.response_timeout_ms));
        (left > Duration::from_micros(500)).then(|| left.min(cap))
    }

    async fn read_with_retries(
        &mut self,
        deadline: Instant,
    ) -> Result<crate::registers::Inputs, LinkError> {
        let mut attempt = 0;
        loop {
            let Some(budget) = self.budget(deadline) else {
                if attempt == 0 {
                    lock(&self.shared.stats).skipped_periods += 1;
                }
                return Err(LinkError::Timeout(Duration::ZERO));
            };
            let opens_before = self.link.opens();
            let result = self.link.read_inputs(budget).await;
            if self.link.opens() > opens_before && opens_before > 0 {
                lock(&self.shared.stats).reconnects += 1;
            }
            match result {
                Ok(inputs) => return Ok(inputs),
                Err(e) => {
                    self.count(&e);
                    tracing::debug!(error = %e, attempt, "reel read failed");
                    if attempt >= self.rig.link.max_retries {
                        return Err(e);
                    }
                    attempt += 1;
                    lock(&self.shared.stats).retries += 1;
                }
            }
        }
    }

    async fn write_with_retries(
        &mut self,
        outputs: &Outputs,
        deadline: Instant,
    ) -> Result<(), LinkError> {
        let mut attempt = 0;
        loop {
            let Some(budget) = self.budget(deadline) else {
                return Err(LinkError::Timeout(Duration::ZERO));
            };
            match self.link.write_outputs(outputs, budget).await {
                Ok(()) => return Ok(()),
                Err(e) => {
                    self.count(&e);
                    tracing::debug!(error = %e, attempt, "reel write failed");
                    if attempt >= self.rig.link.max_retries {
                        return Err(e);
                    }
                    attempt += 1;
                    lock(&self.shared.stats).retries += 1;
                }
            }
        }
    }

    fn publish(&self, step: &StepResult, now: Instant) {
        let m = step.measurements;
        let state = ReelState {
            time: Timestamp::from_nanos(
                u64::try_from(now.saturating_duration_since(self.epoch).as_nanos())
                    .unwrap_or(u64::MAX),
            ),
            outer_tension_n: m.outer_tension_n,
            inner_tension_n: m.inner_tension_n,
            length_m: m.length_m,
            rate_m_s: m.rate_m_s,
            faults: m.faults,
        };
        *lock(&self.shared.state) = Some(state);
        *lock(&self.shared.last_step) = Some(*step);
        *lock(&self.shared.counters) = self.controller.counters();
    }

    fn report(event: &ReelEvent) {
        match event {
            ReelEvent::SlackDetected(t) => {
                tracing::warn!(
                    outer_tension_n = t,
                    "tether slack: stop paying out, taking up"
                )
            }
            ReelEvent::OverTensionDetected(t) => {
                tracing::warn!(outer_tension_n = t, "tether over-tension: paying out")
            }
            ReelEvent::Recovered(r) => tracing::info!(reaction = ?r, "tension back in limits"),
            ReelEvent::BrakeEngaged {
                stop_s,
                rate_m_s,
                at_rest: true,
            } => tracing::info!(stop_s, rate_m_s, "line at rest: brake engaged"),
            ReelEvent::BrakeEngaged {
                stop_s,
                rate_m_s,
                at_rest: false,
            } => tracing::warn!(
                stop_s,
                rate_m_s,
                "brake engaged before the line came to rest"
            ),
        }
    }

    async fn run(mut self) {
        let period = Duration::from_millis(u64::from(self.rig.loop_period_ms.max(1)));
        let mut next = Instant::now();
        let mut last_good: Option<Instant> = None;
        let mut failed_periods: u32 = 0;
        loop {
            let start = Instant::now();
            let deadline = next + period;
            {
                let mut s = lock(&self.shared.stats);
                s.periods += 1;
                let late = start.saturating_duration_since(next).as_micros();
                s.max_lateness_us = s
                    .max_lateness_us
                    .max(u64::try_from(late).unwrap_or(u64::MAX));
            }
            if self.shared.stop.load(Ordering::Acquire) {
                break;
            }
            if let Some(g) = lock(&self.shared.new_gains).take() {
                self.controller.set_gains(&g);
                tracing::info!("reel gains changed");
            }
            let setpoint = *lock(&self.shared.setpoint);

            let outcome = match self.read_with_retries(deadline).await {
                Ok(inputs) => {
                    let now = Instant::now();
                    let nominal = period.as_secs_f64();
                    let dt = last_good
                        .map(|t| now.saturating_duration_since(t).as_secs_f64())
                        .unwrap_or(nominal)
                        .clamp(0.5 * nominal, 5.0 * nominal);
                    let step = self.controller.step(&inputs, &setpoint, dt);
                    if let Some(ev) = &step.event {
                        Self::report(ev);
                    }
                    let written = self.write_with_retries(&step.outputs, deadline).await;
                    self.publish(&step, now);
                    last_good = Some(now);
                    written
                }
                Err(e) => {
                    // No fresh sample: hold. No step runs on old data and nothing is written.
                    lock(&self.shared.stats).held_periods += 1;
                    Err(e)
                }
            };
            {
                let mut s = lock(&self.shared.stats);
                s.kernel_rs485 = self.link.rs485_mode() == Some(Rs485Mode::Kernel);
                match outcome {
                    Ok(()) => {
                        s.good_periods += 1;
                        if s.link_down {
                            s.link_down = false;
                            tracing::info!("reel link back");
                        }
                        failed_periods = 0;
                    }
                    Err(e) => {
                        failed_periods = failed_periods.saturating_add(1);
                        if failed_periods >= self.rig.link.link_down_after_failures && !s.link_down
                        {
                            s.link_down = true;
                            s.link_downs += 1;
                            drop(s);
                            tracing::error!(error = %e, "reel link down; the controller's watchdog stops the motors");
                            self.controller.link_lost();
                            last_good = None;
                            let mut state = lock(&self.shared.state);
                            if let Some(st) = state.as_mut() {
                                st.faults |= flags::LINK_DOWN;
                            }
                        }
                    }
                }
            }

            next += period;
            let now = Instant::now();
            if now > next + period {
                // Far behind: skip ahead rather than firing a burst of catch-up periods.
                lock(&self.shared.stats).overruns += 1;
                next = now;
            }
            tokio::time::sleep_until(tokio::time::Instant::from_std(next)).await;
        }
        // Last words: motors off, brake on.
        let safe = self.controller.safe_outputs();
        let until = Instant::now() + Duration::from_millis(50);
        if let Err(e) = self.write_with_retries(&safe, until).await {
            tracing::warn!(error = %e, "could not send the stop; the controller watchdog stops the motors");
        } else {
            tracing::info!("reel stopped: motors off, brake on");
        }
    }
}
