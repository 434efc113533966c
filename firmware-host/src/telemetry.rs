//! The record written for every control cycle.

use crate::formation::FormationTelemetry;
use crate::reference::RefState;
use crate::safety::{Mode, SafeReason};
use rig_api::{ReelSetpoint, ReelState, Timestamp, ValveCommand};
use serde::Serialize;

/// Which controller owns a cycle: the rig has no reaction wheels, so position and attitude
/// take turns on the same thrusters.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum CycleKind {
    /// Even cycle numbers: force in the plane.
    Position,
    /// Odd cycle numbers: torque about the vertical.
    Attitude,
}

impl CycleKind {
    /// The kind of cycle `cycle` (cycle k runs at t = k T).
    pub fn of_cycle(cycle: u64) -> Self {
        if cycle % 2 == 0 {
            CycleKind::Position
        } else {
            CycleKind::Attitude
        }
    }

    /// 0 for position, 1 for attitude: an index into per-kind state.
    pub fn index(self) -> usize {
        match self {
            CycleKind::Position => 0,
            CycleKind::Attitude => 1,
        }
    }
}

/// A planar wrench in the body frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Wrench {
    /// Force along body x, N.
    pub fx_n: f64,
    /// Force along body y, N.
    pub fy_n: f64,
    /// Torque about the vertical, counter-clockwise positive, N m.
    pub torque_nm: f64,
}

impl Wrench {
    /// Whether every component is finite.
    pub fn is_finite(&self) -> bool {
        self.fx_n.is_finite() && self.fy_n.is_finite() && self.torque_nm.is_finite()
    }
}

/// The on-board state estimate at the cycle time.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Estimate {
    /// Position x in the floor frame, m.
    pub x_m: f64,
    /// Position y in the floor frame, m.
    pub y_m: f64,
    /// Velocity x in the floor frame, m/s.
    pub vx_m_s: f64,
    /// Velocity y in the floor frame, m/s.
    pub vy_m_s: f64,
    /// Heading, rad, counter-clockwise from the floor's x axis, wrapped to (-pi, pi].
    pub heading_rad: f64,
    /// Bias-corrected angular rate, rad/s.
    pub rate_rad_s: f64,
    /// Estimated gyro bias, rad/s.
    pub gyro_bias_rad_s: f64,
    /// One-sigma position uncertainty (the larger axis), m.
    pub pos_sigma_m: f64,
}

impl Estimate {
    /// Whether every number is finite.
    pub fn is_finite(&self) -> bool {
        [
            self.x_m,
            self.y_m,
            self.vx_m_s,
            self.vy_m_s,
            self.heading_rad,
            self.rate_rad_s,
            self.gyro_bias_rad_s,
            self.pos_sigma_m,
        ]
        .iter()
        .all(|v| v.is_finite())
    }
}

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
    /// The safety mode after this cycle's checks.
    pub mode: Mode,
    /// Why the software is in Safe, once it is.
    pub safe_reason: Option<SafeReason>,
    /// True if the loop woke after its deadline had passed.
    pub overrun: bool,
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
}

impl CycleTelemetry {
    /// The record before the first cycle has run.
    pub(crate) fn initial() -> Self {
        CycleTelemetry {
            cycle: 0,
            time_s: 0.0,
            kind: CycleKind::Position,
            mode: Mode::Init,
            safe_reason: None,
            overrun: false,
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
        }
    }
}
