//! The tether reel (RS-485): tension, length and rate out; a mode and set-point in.

use crate::time::Timestamp;
use serde::{Deserialize, Serialize};

/// What the reel's tension loop is asked to do.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum ReelMode {
    /// Motors off, brake off.
    Stop,
    /// Brake engaged, motors off.
    Brake,
    /// Hold the outer tension at the set-point.
    Tension,
    /// Hold the tether length.
    LengthHold,
    /// Pay out (positive speed) or reel in (negative) at a set speed.
    Speed,
}

/// The reel set-point sent every control cycle.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReelSetpoint {
    /// The mode.
    pub mode: ReelMode,
    /// Outer tension set-point, N (Tension mode).
    pub tension_n: f64,
    /// Tether speed set-point, m/s, positive paying out (Speed mode).
    pub speed_m_s: f64,
}

/// The reel's latest measurements.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReelState {
    /// When the measurement was taken, on the on-board clock.
    pub time: Timestamp,
    /// Tension of the tether leaving the simulator, N.
    pub outer_tension_n: f64,
    /// Tension on the spool side, N (kept above zero so the tether never loosens on the spool).
    pub inner_tension_n: f64,
    /// Deployed tether length, m.
    pub length_m: f64,
    /// Rate of change of deployed length, m/s.
    pub rate_m_s: f64,
    /// Fault bits reported by the reel controller (0 = healthy).
    pub faults: u16,
}

/// Why a reel exchange failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ReelError {
    /// The link to the reel controller is down or timed out.
    #[error("reel link down: {0}")]
    LinkDown(String),
    /// The controller answered with an error or a malformed reply.
    #[error("reel controller error: {0}")]
    Controller(String),
}

/// The reel. Both calls are non-blocking: the driver runs its own I/O and tension loop, and the
/// control loop only exchanges the newest set-point and state with it.
pub trait Reel {
    /// Send the newest set-point.
    fn command(&mut self, setpoint: &ReelSetpoint) -> Result<(), ReelError>;
    /// The newest measurement, if any arrived since the last call.
    fn state(&mut self) -> Result<Option<ReelState>, ReelError>;
}
