//! Time on the testbed: nanoseconds since the run's epoch, on one monotonic clock.

use core::time::Duration;
use serde::{Deserialize, Serialize};

/// A point in time, in nanoseconds since the start of the run.
///
/// Integer nanoseconds keep lockstep runs bit-for-bit repeatable: no float drift in the cycle
/// schedule, no dependence on the host's wall clock.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize,
)]
pub struct Timestamp(pub u64);

impl Timestamp {
    /// The run's epoch.
    pub const ZERO: Timestamp = Timestamp(0);

    /// From nanoseconds since the epoch.
    pub const fn from_nanos(ns: u64) -> Self {
        Timestamp(ns)
    }

    /// From seconds since the epoch, rounded to the nearest nanosecond (negative saturates to 0).
    pub fn from_secs_f64(s: f64) -> Self {
        Timestamp((s * 1e9).round().max(0.0) as u64)
    }

    /// Nanoseconds since the epoch.
    pub const fn as_nanos(self) -> u64 {
        self.0
    }

    /// Seconds since the epoch.
    pub fn as_secs_f64(self) -> f64 {
        self.0 as f64 * 1e-9
    }

    /// This time plus a duration, saturating at the end of time.
    pub fn saturating_add(self, d: Duration) -> Self {
        Timestamp(
            self.0
                .saturating_add(d.as_nanos().min(u64::MAX as u128) as u64),
        )
    }

    /// Time elapsed since `earlier`, or zero if `earlier` is later.
    pub fn saturating_since(self, earlier: Timestamp) -> Duration {
        Duration::from_nanos(self.0.saturating_sub(earlier.0))
    }

    /// Signed seconds from `earlier` to `self`.
    pub fn secs_since(self, earlier: Timestamp) -> f64 {
        (self.0 as i128 - earlier.0 as i128) as f64 * 1e-9
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_and_saturates() {
        let t = Timestamp::from_secs_f64(1.5);
        assert_eq!(t.as_nanos(), 1_500_000_000);
        assert_eq!(Timestamp::from_secs_f64(-1.0), Timestamp::ZERO);
        assert_eq!(t.saturating_since(Timestamp(2_000_000_000)), Duration::ZERO);
        assert!((Timestamp(0).secs_since(t) + 1.5).abs() < 1e-12);
        assert_eq!(
            Timestamp(u64::MAX).saturating_add(Duration::from_secs(1)).0,
            u64::MAX
        );
    }
}
