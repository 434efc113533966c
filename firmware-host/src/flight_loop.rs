//! The 60 ms loop: absolute deadlines, sensor reads, one flight-software cycle, the valves.

use crate::fsw::FlightSoftware;
use crate::safety::SafeReason;
use crate::telemetry::CycleTelemetry;
use rig_api::{
    CycleClock, Gyro, PositionFeed, Reel, ReelError, ReelSetpoint, ReelState, Timestamp, ValveBank,
    ValveCommand,
};

/// At most this many feed reads per cycle, so a feed that keeps failing cannot hold the loop.
const MAX_FEED_READS: usize = 64;

/// The reel seam of a loop without a reel (single-simulator runs): never measures, accepts
/// nothing.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct NoReel;

impl Reel for NoReel {
    fn command(&mut self, _setpoint: &ReelSetpoint) -> Result<(), ReelError> {
        Ok(())
    }

    fn state(&mut self) -> Result<Option<ReelState>, ReelError> {
        Ok(None)
    }
}

/// The flight software wired to its clock, valves, sensors and (in formation runs) its reel.
#[derive(Debug)]
pub struct FlightLoop<
    C: CycleClock,
    V: rig_api::ValveBank,
    G: Gyro,
    P: PositionFeed,
    R: Reel = NoReel,
> {
    clock: C,
    valves: V,
    gyro: G,
    feed: P,
    reel: R,
    fsw: FlightSoftware,
    cycle_ns: u64,
    next_deadline: Timestamp,
    valves_closed_for_safe: bool,
}

impl<C: CycleClock, V: ValveBank, G: Gyro, P: PositionFeed> FlightLoop<C, V, G, P> {
    /// Wire the loop without a reel. The first deadline is the next point of the cycle grid
    /// after now.
    pub fn new(clock: C, valves: V, gyro: G, feed: P, fsw: FlightSoftware) -> Self {
        FlightLoop::with_reel(clock, valves, gyro, feed, NoReel, fsw)
    }
}

impl<C: CycleClock, V: ValveBank, G: Gyro, P: PositionFeed, R: Reel> FlightLoop<C, V, G, P, R> {
    /// Wire the loop with a reel: every cycle reads its newest measurement before the
    /// flight software runs and sends the cycle's set-point (formation mode) after the
    /// valves.
    pub fn with_reel(clock: C, valves: V, gyro: G, feed: P, reel: R, fsw: FlightSoftware) -> Self {
        let cycle_ns = fsw.cycle_period().as_nanos().max(1) as u64;
        let now = clock.now().as_nanos();
        let next_deadline = Timestamp((now / cycle_ns).saturating_add(1).saturating_mul(cycle_ns));
        FlightLoop {
            clock,
            valves,
            gyro,
            feed,
            reel,
            fsw,
            cycle_ns,
            next_deadline,
            valves_closed_for_safe: false,
        }
    }

    /// Sleep to the next deadline, read the sensors, run the cycle, command the valves (the
    /// schedule starts at the deadline) and return the cycle's record.
    pub fn step(&mut self) -> &CycleTelemetry {
        let deadline = self.next_deadline;
        let wake = self.clock.sleep_until(deadline);
        let cycle = deadline.as_nanos() / self.cycle_ns;

        match self.gyro.latest() {
            Ok(Some(sample)) => self.fsw.on_gyro(sample),
            Ok(None) => {}
            Err(e) => self.fsw.on_gyro_error(&e),
        }
        for _ in 0..MAX_FEED_READS {
            match self.feed.next_fix() {
                Ok(Some(fix)) => self.fsw.on_fix(fix),
                Ok(None) => break,
                Err(e) => self.fsw.on_feed_error(&e),
            }
        }
        match self.reel.state() {
            Ok(Some(state)) => self.fsw.on_reel_state(state),
            Ok(None) => {}
            Err(e) => self.fsw.on_reel_error(&e),
        }

        // `at` is when the clock says the loop woke: real time on CLOCK_MONOTONIC, the
        // deadline itself in lockstep unless the deadline had already passed.
        self.fsw.note_wake_late(wake.at.saturating_since(deadline));
        self.fsw.run_cycle(cycle, deadline, wake.overrun);
        if self.fsw.mode().is_stopped() && !self.valves_closed_for_safe {
            self.close_valves_for_safe();
        }
        let command = self.fsw.telemetry().valves;
        if let Err(e) = self.valves.apply(&command) {
            self.fsw.on_valve_error(&e);
            self.close_valves_for_safe();
        }
        self.send_reel_setpoint();

        // Absolute deadlines: after an overrun skip to the next grid point in the future
        // rather than running catch-up cycles.
        let mut next = deadline.as_nanos().saturating_add(self.cycle_ns);
        if wake.at.as_nanos() >= next {
            next = (wake.at.as_nanos() / self.cycle_ns)
                .saturating_add(1)
                .saturating_mul(self.cycle_ns);
        }
        self.next_deadline = Timestamp(next);
        self.fsw.telemetry()
    }

    fn close_valves_for_safe(&mut self) {
        let why = self
            .fsw
            .telemetry()
            .safe_reason
            .map_or("safe mode", |r| r.describe());
        if let Err(e) = self.valves.close_all(why) {
            // An event, not a log line: this runs on the control thread.
            let detail = crate::events::Detail::display(&e);
            self.fsw
                .record_event(crate::events::EventKind::ValveError, detail.as_str());
        }
        self.valves_closed_for_safe = true;
    }

    /// Send the cycle's reel set-point, if the software made one.
    fn send_reel_setpoint(&mut self) {
        if let Some(setpoint) = self.fsw.telemetry().reel_setpoint {
            if let Err(e) = self.reel.command(&setpoint) {
                self.fsw.on_reel_error(&e);
            }
        }
    }

    /// Close every valve, brake the reel (formation mode) and latch Safe with a reason
    /// (shutdown, signals, errors at the edge of the program).
    pub fn shutdown(&mut self, reason: &str) {
        tracing::info!(reason, "flight loop shutdown");
        self.fsw.trip(SafeReason::Shutdown, reason);
        if let Err(e) = self.valves.close_all(reason) {
            tracing::error!(%e, "closing the valves at shutdown failed");
        }
        let closed = ValveCommand::all_closed(self.fsw.telemetry().cycle, self.clock.now());
        if let Err(e) = self.valves.apply(&closed) {
            tracing::error!(%e, "sending the closed schedule at shutdown failed");
        }
        self.valves_closed_for_safe = true;
        self.send_reel_setpoint();
    }

    /// Take the loop apart (after [`FlightLoop::shutdown`]) so that its devices can be
    /// stopped in order: clock, valves, gyro, feed, reel, flight software.
    pub fn into_parts(self) -> (C, V, G, P, R, FlightSoftware) {
        (
            self.clock,
            self.valves,
            self.gyro,
            self.feed,
            self.reel,
            self.fsw,
        )
    }

    /// The next deadline.
    pub fn next_deadline(&self) -> Timestamp {
        self.next_deadline
    }

    /// The flight software.
    pub fn flight_software(&self) -> &FlightSoftware {
        &self.fsw
    }

    /// The flight software, mutable.
    pub fn flight_software_mut(&mut self) -> &mut FlightSoftware {
        &mut self.fsw
    }

    /// The clock.
    pub fn clock(&self) -> &C {
        &self.clock
    }

    /// The clock, mutable.
    pub fn clock_mut(&mut self) -> &mut C {
        &mut self.clock
    }

    /// The valve bank.
    pub fn valves(&self) -> &V {
        &self.valves
    }

    /// The valve bank, mutable.
    pub fn valves_mut(&mut self) -> &mut V {
        &mut self.valves
    }

    /// The gyro.
    pub fn gyro_mut(&mut self) -> &mut G {
        &mut self.gyro
    }

    /// The position feed.
    pub fn feed_mut(&mut self) -> &mut P {
        &mut self.feed
    }

    /// The reel.
    pub fn reel(&self) -> &R {
        &self.reel
    }

    /// The reel, mutable.
    pub fn reel_mut(&mut self) -> &mut R {
        &mut self.reel
    }
}
