//! The cycle clock: what paces the 60 ms control loop.

use crate::time::Timestamp;

/// What happened when the loop slept until a deadline.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Wake {
    /// When the clock says the loop woke.
    pub at: Timestamp,
    /// True if the deadline had already passed when the loop asked to sleep (an overrun).
    pub overrun: bool,
}

/// A monotonic clock that the control loop sleeps on with absolute deadlines.
///
/// The real backend sleeps a dedicated thread to the deadline; the lockstep backend advances the
/// simulated rig to the deadline and returns at once. Absolute deadlines mean an overrun never
/// produces catch-up cycles: the loop skips to the next deadline in the future and counts it.
pub trait CycleClock {
    /// The current time.
    fn now(&self) -> Timestamp;
    /// Sleep until `deadline` (or return at once if it has passed).
    fn sleep_until(&mut self, deadline: Timestamp) -> Wake;
}
