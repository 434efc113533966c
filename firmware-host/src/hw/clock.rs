//! The cycle clock on CLOCK_MONOTONIC with absolute-deadline sleeps.

use nix::sys::time::TimeSpec;
use nix::time::{ClockId, ClockNanosleepFlags, clock_gettime, clock_nanosleep};
use rig_api::{CycleClock, Timestamp, Wake};

/// A point on CLOCK_MONOTONIC that defines the run's epoch, shared by the loop's clock and
/// the PWM executor so both speak the same [`Timestamp`]s.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MonotonicEpoch {
    origin_ns: u64,
}

fn monotonic_ns() -> u64 {
    // CLOCK_MONOTONIC cannot fail on Linux with a valid pointer; a zero reading would only
    // make the epoch earlier, never move time backwards.
    match clock_gettime(ClockId::CLOCK_MONOTONIC) {
        Ok(ts) => (ts.tv_sec() as u64)
            .saturating_mul(1_000_000_000)
            .saturating_add(ts.tv_nsec() as u64),
        Err(_) => 0,
    }
}

impl MonotonicEpoch {
    /// The epoch is now.
    pub fn now_epoch() -> Self {
        MonotonicEpoch {
            origin_ns: monotonic_ns(),
        }
    }

    /// The epoch is now, with the `std::time::Instant` of the same moment, for the drivers
    /// that stamp their samples against an `Instant` (gyro, reel, ground link). Both are
    /// CLOCK_MONOTONIC on Linux; they are read back to back, well under a microsecond apart.
    pub fn now_with_instant() -> (Self, std::time::Instant) {
        let instant = std::time::Instant::now();
        (Self::now_epoch(), instant)
    }

    /// Time since the epoch.
    pub fn now(&self) -> Timestamp {
        Timestamp(monotonic_ns().saturating_sub(self.origin_ns))
    }

    /// The absolute CLOCK_MONOTONIC time of `t`.
    pub fn absolute(&self, t: Timestamp) -> TimeSpec {
        let ns = self.origin_ns.saturating_add(t.as_nanos());
        TimeSpec::new(
            (ns / 1_000_000_000) as libc::time_t,
            (ns % 1_000_000_000) as libc::c_long,
        )
    }

    /// Sleep until `t` on an absolute deadline, unless a signal arrives and `interrupted`
    /// then says so; returns false if the sleep was cut short that way. A signal for which
    /// `interrupted` is false resumes the sleep.
    pub fn sleep_until_unless(&self, t: Timestamp, interrupted: impl Fn() -> bool) -> bool {
        let target = self.absolute(t);
        loop {
            match clock_nanosleep(
                ClockId::CLOCK_MONOTONIC,
                ClockNanosleepFlags::TIMER_ABSTIME,
                &target,
            ) {
                Err(nix::errno::Errno::EINTR) if interrupted() => return false,
                Err(nix::errno::Errno::EINTR) => {}
                _ => return true,
            }
        }
    }

    /// Sleep until `t` on an absolute deadline (retrying after signals).
    pub fn sleep_until(&self, t: Timestamp) {
        let target = self.absolute(t);
        while let Err(nix::errno::Errno::EINTR) = clock_nanosleep(
            ClockId::CLOCK_MONOTONIC,
            ClockNanosleepFlags::TIMER_ABSTIME,
            &target,
        ) {}
    }
}

/// The real cycle clock: CLOCK_MONOTONIC, epoch at creation.
#[derive(Clone, Debug)]
pub struct MonotonicClock {
    epoch: MonotonicEpoch,
    overruns: u64,
    wakes: u64,
    max_wake_lateness_ns: u64,
    sum_wake_lateness_ns: u64,
}

impl MonotonicClock {
    /// A clock whose epoch is now.
    pub fn new() -> Self {
        Self::with_epoch(MonotonicEpoch::now_epoch())
    }

    /// A clock on an existing epoch (shared with the PWM executor).
    pub fn with_epoch(epoch: MonotonicEpoch) -> Self {
        MonotonicClock {
            epoch,
            overruns: 0,
            wakes: 0,
            max_wake_lateness_ns: 0,
            sum_wake_lateness_ns: 0,
        }
    }

    /// The epoch.
    pub fn epoch(&self) -> MonotonicEpoch {
        self.epoch
    }

    /// Deadlines that had already passed when the loop asked to sleep.
    pub fn overruns(&self) -> u64 {
        self.overruns
    }

    /// Worst wake-up after a deadline the loop slept to, ns (the loop's own jitter, to set
    /// beside `cyclictest`).
    pub fn max_wake_lateness_ns(&self) -> u64 {
        self.max_wake_lateness_ns
    }

    /// Mean wake-up after a deadline the loop slept to, ns.
    pub fn mean_wake_lateness_ns(&self) -> f64 {
        if self.wakes == 0 {
            0.0
        } else {
            self.sum_wake_lateness_ns as f64 / self.wakes as f64
        }
    }
}

impl Default for MonotonicClock {
    fn default() -> Self {
        Self::new()
    }
}

impl MonotonicClock {
    /// Sleep to `deadline` as [`CycleClock::sleep_until`] does, unless a signal arrives and
    /// `interrupted` then says so: `None` means the sleep was cut short (no wake-up counted).
    pub fn sleep_until_unless(
        &mut self,
        deadline: Timestamp,
        interrupted: impl Fn() -> bool,
    ) -> Option<Wake> {
        if self.epoch.now() >= deadline {
            self.overruns += 1;
            return Some(Wake {
                at: self.epoch.now(),
                overrun: true,
            });
        }
        if !self.epoch.sleep_until_unless(deadline, interrupted) {
            return None;
        }
        let at = self.epoch.now();
        let late = at.as_nanos().saturating_sub(deadline.as_nanos());
        self.wakes += 1;
        self.sum_wake_lateness_ns = self.sum_wake_lateness_ns.saturating_add(late);
        self.max_wake_lateness_ns = self.max_wake_lateness_ns.max(late);
        Some(Wake { at, overrun: false })
    }
}

impl CycleClock for MonotonicClock {
    fn now(&self) -> Timestamp {
        self.epoch.now()
    }

    fn sleep_until(&mut self, deadline: Timestamp) -> Wake {
        if self.epoch.now() >= deadline {
            self.overruns += 1;
            return Wake {
                at: self.epoch.now(),
                overrun: true,
            };
        }
        self.epoch.sleep_until(deadline);
        let at = self.epoch.now();
        let late = at.as_nanos().saturating_sub(deadline.as_nanos());
        self.wakes += 1;
        self.sum_wake_lateness_ns = self.sum_wake_lateness_ns.saturating_add(late);
        self.max_wake_lateness_ns = self.max_wake_lateness_ns.max(late);
        Wake { at, overrun: false }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sleeps_to_absolute_deadlines_and_counts_overruns() {
        let mut clock = MonotonicClock::new();
        let start = clock.now();
        let deadline = Timestamp(start.0 + 20_000_000);
        let wake = clock.sleep_until(deadline);
        assert!(!wake.overrun);
        assert!(wake.at >= deadline);
        assert!(
            wake.at.0 - deadline.0 < 10_000_000,
            "woke {} ns late",
            wake.at.0 - deadline.0
        );
        let late = clock.sleep_until(start);
        assert!(late.overrun);
        assert_eq!(clock.overruns(), 1);
        assert_eq!(clock.max_wake_lateness_ns(), wake.at.0 - deadline.0);
        assert!(clock.mean_wake_lateness_ns() > 0.0);
    }
}
