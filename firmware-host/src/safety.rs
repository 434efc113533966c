//! The safety monitor: Init until the sensors speak, Active while they stay fresh and the
//! body stays clear of the floor edges, Safe (latched, valves closed) on any fault.

use crate::cycle::Estimate;
use crate::detail::Detail;
use crate::reel_faults;
use rig_api::Timestamp;
use serde::Serialize;
use testbed_config::Rig;

/// The flight software's mode.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum Mode {
    /// Waiting for the first gyro sample and the first fix; valves closed.
    Init,
    /// Estimating and controlling.
    Active,
    /// Valves closed after a fault; latched until re-armed.
    Safe,
}

/// Why the software went to Safe.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum SafeReason {
    /// No accepted camera fix newer than the fix timeout.
    StaleFix,
    /// No gyro sample newer than the gyro timeout.
    StaleGyro,
    /// The estimated body is within the edge margin of a floor edge.
    NearFloorEdge,
    /// A non-finite number reached the estimator, controllers or allocation.
    NonFinite,
    /// The valve bank reported an error.
    ValveFault,
    /// The program was told to stop (shutdown, signal, error at the edge of the program).
    Shutdown,
    /// Formation mode: no reel measurement newer than the reel timeout, or the reel reports
    /// its link down.
    ReelLost,
    /// No control cycle ran for longer than `safety.loop_stall_ms` (the program was stopped,
    /// held or starved); what it planned before the gap is not flown.
    LoopStalled,
}

impl SafeReason {
    /// A short explanation for logs.
    pub fn describe(self) -> &'static str {
        match self {
            SafeReason::StaleFix => "no fresh camera fix within the fix timeout",
            SafeReason::StaleGyro => "no fresh gyro sample within the gyro timeout",
            SafeReason::NearFloorEdge => "estimated body within the edge margin of the floor",
            SafeReason::NonFinite => "a non-finite number in the sensor data or the control path",
            SafeReason::ValveFault => "the valve bank reported an error",
            SafeReason::Shutdown => "shutdown requested",
            SafeReason::ReelLost => "no fresh reel measurement, or the reel's link is down",
            SafeReason::LoopStalled => "no control cycle within safety.loop_stall_ms",
        }
    }
}

/// The limits the monitor checks, from the rig file.
#[derive(Clone, Debug, PartialEq)]
pub struct SafetyLimits {
    fix_timeout_ns: u64,
    gyro_timeout_ns: u64,
    reel_timeout_ns: u64,
    x_range_m: (f64, f64),
    y_range_m: (f64, f64),
}

impl SafetyLimits {
    /// From the rig's safety section, floor and body size.
    pub fn from_rig(rig: &Rig) -> Self {
        let keep_out = rig.body.half_size_m + rig.safety.edge_margin_m;
        let ns = |ms: f64| (ms * 1e6).round().max(0.0) as u64;
        SafetyLimits {
            fix_timeout_ns: ns(rig.safety.fix_timeout_ms),
            gyro_timeout_ns: ns(rig.safety.gyro_timeout_ms),
            reel_timeout_ns: ns(rig.safety.reel_timeout_ms),
            x_range_m: (keep_out, rig.floor.length_x_m - keep_out),
            y_range_m: (keep_out, rig.floor.width_y_m - keep_out),
        }
    }

    /// The oldest reel measurement formation mode flies on, ns (`safety.reel_timeout_ms`).
    pub fn reel_timeout_ns(&self) -> u64 {
        self.reel_timeout_ns
    }
}

/// The reel as the monitor sees it (formation runs).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ReelInputs {
    /// Measurement time of the newest reel measurement, if any.
    pub last: Option<Timestamp>,
    /// Its fault bits.
    pub faults: u16,
}

/// A change of mode, for the event log.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Transition {
    /// The mode before.
    pub from: Mode,
    /// The mode after.
    pub to: Mode,
    /// Why, for a change to Safe.
    pub reason: Option<SafeReason>,
    /// The check that tripped, or the reason given.
    pub detail: Detail,
}

/// Safe latches, so a monitor changes mode at most twice (Init, Active, Safe).
const MAX_TRANSITIONS: usize = 2;

/// The inputs the monitor judges each cycle.
#[derive(Clone, Copy, Debug)]
pub struct SafetyInputs<'a> {
    /// The cycle time.
    pub now: Timestamp,
    /// Capture time of the newest accepted fix.
    pub last_fix: Option<Timestamp>,
    /// Receive time of the newest gyro sample.
    pub last_gyro: Option<Timestamp>,
    /// The estimate at `now`, once there is one.
    pub estimate: Option<&'a Estimate>,
    /// The reel, in formation mode; `None` without one.
    pub reel: Option<ReelInputs>,
}

/// The mode machine.
#[derive(Clone, Debug)]
pub struct SafetyMonitor {
    limits: SafetyLimits,
    mode: Mode,
    reason: Option<SafeReason>,
    active_since: Option<Timestamp>,
    transitions: [Option<Transition>; MAX_TRANSITIONS],
}

impl SafetyMonitor {
    /// Start in Init.
    pub fn new(limits: SafetyLimits) -> Self {
        SafetyMonitor {
            limits,
            mode: Mode::Init,
            reason: None,
            active_since: None,
            transitions: [None; MAX_TRANSITIONS],
        }
    }

    /// Hand over the mode changes since the last call, oldest first.
    pub fn drain_transitions(&mut self, mut f: impl FnMut(&Transition)) {
        for slot in &mut self.transitions {
            if let Some(t) = slot.take() {
                f(&t);
            }
        }
    }

    fn change_mode(&mut self, to: Mode, reason: Option<SafeReason>, detail: &str) {
        let t = Transition {
            from: self.mode,
            to,
            reason,
            detail: Detail::new(detail),
        };
        if let Some(slot) = self.transitions.iter_mut().find(|s| s.is_none()) {
            *slot = Some(t);
        }
        self.mode = to;
    }

    /// The current mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Why the mode is Safe.
    pub fn reason(&self) -> Option<SafeReason> {
        self.reason
    }

    /// Latch Safe. The first reason is kept; the trip is recorded once, as a transition.
    pub fn trip(&mut self, reason: SafeReason, detail: &str) {
        if self.mode != Mode::Safe {
            self.reason = Some(reason);
            self.change_mode(Mode::Safe, Some(reason), detail);
        }
    }

    /// Judge one cycle and return the mode to fly in.
    pub fn check(&mut self, inputs: &SafetyInputs<'_>) -> Mode {
        match self.mode {
            Mode::Safe => {}
            Mode::Init => {
                if inputs.last_gyro.is_some() && inputs.estimate.is_some() {
                    self.change_mode(Mode::Active, None, "first gyro sample and fix received");
                    self.active_since = Some(inputs.now);
                    self.check_active(inputs);
                }
            }
            Mode::Active => self.check_active(inputs),
        }
        self.mode
    }

    fn check_active(&mut self, inputs: &SafetyInputs<'_>) {
        let age_ns = |t: Option<Timestamp>| {
            t.map_or(u64::MAX, |t| {
                inputs.now.saturating_since(t).as_nanos() as u64
            })
        };
        let fix_age = age_ns(inputs.last_fix);
        if fix_age > self.limits.fix_timeout_ns {
            self.trip(
                SafeReason::StaleFix,
                "newest accepted fix is older than safety.fix_timeout_ms",
            );
            return;
        }
        if age_ns(inputs.last_gyro) > self.limits.gyro_timeout_ns {
            self.trip(
                SafeReason::StaleGyro,
                "newest gyro sample is older than safety.gyro_timeout_ms",
            );
            return;
        }
        let Some(estimate) = inputs.estimate else {
            self.trip(SafeReason::StaleFix, "no estimate");
            return;
        };
        if !estimate.is_finite() {
            self.trip(SafeReason::NonFinite, "estimate is not finite");
            return;
        }
        if let Some(reel) = inputs.reel {
            // A measurement older than the limit counts as none; with none yet, the time
            // since the software went active counts.
            let fresh = reel
                .last
                .filter(|t| age_ns(Some(*t)) <= self.limits.reel_timeout_ns);
            let silent_since = reel.last.or(self.active_since);
            if fresh.is_none() && age_ns(silent_since) > self.limits.reel_timeout_ns {
                self.trip(
                    SafeReason::ReelLost,
                    "no reel measurement newer than safety.reel_timeout_ms",
                );
                return;
            }
            if fresh.is_some() && reel.faults & reel_faults::LINK_DOWN != 0 {
                self.trip(SafeReason::ReelLost, "the reel reports LINK_DOWN");
                return;
            }
        }
        let (x0, x1) = self.limits.x_range_m;
        let (y0, y1) = self.limits.y_range_m;
        if estimate.x_m < x0 || estimate.x_m > x1 || estimate.y_m < y0 || estimate.y_m > y1 {
            self.trip(
                SafeReason::NearFloorEdge,
                "body within safety.edge_margin_m of a floor edge",
            );
        }
    }
}
