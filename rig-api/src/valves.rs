//! Thruster valves: the on-board PC's digital outputs.

use crate::time::Timestamp;
use core::time::Duration;
use serde::{Deserialize, Serialize};

/// Number of on/off cold-gas thrusters on each simulator.
///
/// Structural, like the number of wheels on a car: the effectiveness matrix, the valve bank and
/// the PWM schedule are sized by it at compile time so the control path never allocates.
pub const THRUSTER_COUNT: usize = 8;

/// One control cycle's pulse-width schedule: every valve with a non-zero on-time opens at
/// `start` and closes `on_time` later. On-times are multiples of the PWM resolution and never
/// exceed the cycle; a valve commanded for a whole cycle stays open only while commands keep
/// arriving.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ValveCommand {
    /// The control cycle that produced this schedule.
    pub cycle: u64,
    /// When the pulses start.
    pub start: Timestamp,
    /// How long each valve stays open, by thruster index.
    pub on_time: [Duration; THRUSTER_COUNT],
}

impl ValveCommand {
    /// A schedule that keeps every valve closed.
    pub fn all_closed(cycle: u64, start: Timestamp) -> Self {
        ValveCommand {
            cycle,
            start,
            on_time: [Duration::ZERO; THRUSTER_COUNT],
        }
    }

    /// Whether valve `index` is commanded open at time `t` by this schedule.
    pub fn is_open(&self, index: usize, t: Timestamp) -> bool {
        t >= self.start && t < self.start.saturating_add(self.on_time[index])
    }
}

/// Why the valve bank refused or failed a command.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ValveError {
    /// The output device could not be opened or configured.
    #[error("valve output device unavailable: {0}")]
    Device(String),
    /// Writing the output lines failed; the bank tried to close every valve.
    #[error("writing valve outputs failed: {0}")]
    Write(String),
    /// The schedule is malformed (an on-time longer than a cycle, a start in the past).
    #[error("invalid valve schedule: {0}")]
    InvalidSchedule(String),
}

/// The eight thruster valves.
///
/// Implementations must close every valve by themselves when no schedule has arrived for the
/// configured deadman time (two cycles on the rig), and when dropped.
pub trait ValveBank {
    /// Execute a cycle's pulse schedule. Replaces any schedule still running.
    fn apply(&mut self, command: &ValveCommand) -> Result<(), ValveError>;
    /// Close every valve now. `reason` is logged by the backend.
    fn close_all(&mut self, reason: &str) -> Result<(), ValveError>;
}
