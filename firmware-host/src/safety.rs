//! The safety monitor: Init until the sensors speak, Active while they stay fresh and the
//! body stays clear of the floor edges, Safe (latched, valves closed) on any fault.

use crate::cycle::Estimate;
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
        }
    }
}

/// The limits the monitor checks, from the rig file.
#[derive(Clone, Debug, PartialEq)]
pub struct SafetyLimits {
    fix_timeout_ns: u64,
    gyro_timeout_ns: u64,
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
            x_range_m: (keep_out, rig.floor.length_x_m - keep_out),
            y_range_m: (keep_out, rig.floor.width_y_m - keep_out),
        }
    }
}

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
}

/// The mode machine.
#[derive(Clone, Debug)]
pub struct SafetyMonitor {
    limits: SafetyLimits,
    mode: Mode,
    reason: Option<SafeReason>,
}

impl SafetyMonitor {
    /// Start in Init.
    pub fn new(limits: SafetyLimits) -> Self {
        SafetyMonitor {
            limits,
            mode: Mode::Init,
            reason: None,
        }
    }

    /// The current mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Why the mode is Safe.
    pub fn reason(&self) -> Option<SafeReason> {
        self.reason
    }

    /// Latch Safe. The first reason is kept; the trip is logged once.
    pub fn trip(&mut self, reason: SafeReason, detail: &str) {
        if self.mode != Mode::Safe {
            // A requested stop is the normal end of a run, not a fault.
            if reason == SafeReason::Shutdown {
                tracing::info!(
                    ?reason,
                    detail,
                    "safe mode: {}; valves closed",
                    reason.describe()
                );
            } else {
                tracing::error!(
                    ?reason,
                    detail,
                    "safe mode: {}; valves closed",
                    reason.describe()
                );
            }
            self.mode = Mode::Safe;
            self.reason = Some(reason);
        }
    }

    /// Judge one cycle and return the mode to fly in.
    pub fn check(&mut self, inputs: &SafetyInputs<'_>) -> Mode {
        match self.mode {
            Mode::Safe => {}
            Mode::Init => {
                if inputs.last_gyro.is_some() && inputs.estimate.is_some() {
                    tracing::info!("first gyro sample and fix received: active");
                    self.mode = Mode::Active;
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
