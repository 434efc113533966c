//! The record written for every control cycle.

use crate::formation::FormationTelemetry;
use crate::reference::RefState;
use crate::safety::{Mode, SafeReason};
use rig_api::{ReelSetpoint, ReelState, Timestamp, ValveCommand};
use serde::Serialize;

// The shared per-cycle types lived here first; their old paths stay valid.
pub use crate::cycle::{CycleKind, Estimate, Wrench};

/// Errors reported by the hardware seams since start-up.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct SeamErrors {
    /// Gyro read errors.
    pub gyro: u32,
    /// Position feed errors.
    pub feed: u32,
    /// Valve bank errors.
    pub valve: u32,
    /// Reel read and command errors.
    pub reel: u32,
}

/// One control cycle, as flown.
#[derive(Clone, Debug, Serialize)]
pub struct CycleTelemetry {
    /// Cycle number (cycle k runs at t = k T).
    pub cycle: u64,
    /// Cycle time, s since the run's epoch.
    pub time_s: f64,
    /// Which controller owned the cycle.
    pub kind: CycleKind,
    /// Profile (or reference) time the cycle flew, s: time since the run's start instant,
    /// plus where a resumed run picked up; frozen while not flying.
    pub profile_time_s: f64,
    /// The id of the run flying or last flown (0: started at the epoch, or not yet).
    pub run_id: u32,
    /// The safety state after this cycle's checks (docs/safety.md).
    pub mode: Mode,
    /// Why the software left Running (Braking, SafeHold, Abort), once it has.
    pub safe_reason: Option<SafeReason>,
    /// The estimated fraction of a full tank's air left.
    pub air_left_fraction: f64,
    /// The allocation scaled the demand down to what the valves can give.
    pub saturated: bool,
    /// True if the loop woke after its deadline had passed.
    pub overrun: bool,
    /// How late the control thread woke after the cycle's deadline, µs, as the cycle clock
    /// measured it (on an overrun: how far past the deadline it was when it asked to sleep).
    /// Zero on the lockstep simulator's clock, which wakes exactly at the deadline.
    pub wake_late_us: f64,
    /// The state estimate at the cycle time.
    pub estimate: Estimate,
    /// The reference at the cycle time.
    pub reference: RefState,
    /// The wrench the active controller asked for, body frame.
    pub demand: Wrench,
    /// The wrench the quantised valve schedule gives with the configured thrusts.
    pub delivered: Wrench,
    /// The valve schedule sent.
    pub valves: ValveCommand,
    /// Age of the newest accepted fix at the cycle time, s.
    pub fix_age_s: Option<f64>,
    /// Fixes accepted this cycle.
    pub fixes_used: u32,
    /// Fixes rejected this cycle (gate, wrong simulator, out of order, from the future).
    pub fixes_rejected: u32,
    /// Seam errors since start-up.
    pub seam_errors: SeamErrors,
    /// Formation mode's angle, heading error and profile values (formation runs only).
    pub formation: Option<FormationTelemetry>,
    /// The reel set-point sent this cycle (formation runs only).
    pub reel_setpoint: Option<ReelSetpoint>,
    /// The newest reel measurement the cycle used.
    pub reel_state: Option<ReelState>,
    /// Age of that measurement at the cycle time, s.
    pub reel_state_age_s: Option<f64>,
    /// The fault bits of that measurement (0 without one): the reel controller's own in the
    /// low 12 bits, then SLACK, OVER_TENSION, LINK_DOWN, WATCHDOG_TRIPPED (`events::reel_faults`).
    pub reel_faults: u16,
}

impl CycleTelemetry {
    /// The record before the first cycle has run.
    pub(crate) fn initial() -> Self {
        CycleTelemetry {
            cycle: 0,
            time_s: 0.0,
            kind: CycleKind::Position,
            profile_time_s: 0.0,
            run_id: 0,
            mode: Mode::Boot,
            safe_reason: None,
            air_left_fraction: 1.0,
            saturated: false,
            overrun: false,
            wake_late_us: 0.0,
            estimate: Estimate::default(),
            reference: RefState::default(),
            demand: Wrench::default(),
            delivered: Wrench::default(),
            valves: ValveCommand::all_closed(0, Timestamp::ZERO),
            fix_age_s: None,
            fixes_used: 0,
            fixes_rejected: 0,
            seam_errors: SeamErrors::default(),
            formation: None,
            reel_setpoint: None,
            reel_state: None,
            reel_state_age_s: None,
            reel_faults: 0,
        }
    }
}
