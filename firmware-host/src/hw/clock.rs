//! The cycle clock on CLOCK_MONOTONIC with absolute-deadline sleeps.

use core::time::Duration;
use nix::sys::time::TimeSpec;
use nix::time::{ClockId, ClockNanosleepFlags, clock_gettime, clock_nanosleep};
use rig_api::{CycleClock, Timestamp, Wake};
use std::time::Instant;

/// A start time further ahead than this is refused: more likely a typo or clocks that
/// disagree than a plan.
pub const START_AT_MAX_AHEAD: core::time::Duration = core::time::Duration::from_secs(3600);

/// Why a start time on CLOCK_REALTIME cannot be the flight's epoch.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum StartAtError {
    /// Not a finite, non-negative number of seconds.
    #[error("{0} is not a Unix time in seconds")]
    NotATime(f64),
    /// CLOCK_REALTIME could not be read.
    #[error("CLOCK_REALTIME cannot be read: {0}")]
    Realtime(nix::Error),
    /// Before the monotonic clock's origin (boot): no CLOCK_MONOTONIC time stands for it.
    #[error("the start time is before this machine booted")]
    BeforeBoot,
    /// Already past by more than the tolerance.
    #[error("the start time passed {late_s:.3} s ago (at most {tolerance_s:.3} s is accepted)")]
    Past {
        /// How long ago, s.
        late_s: f64,
        /// The tolerance, s.
        tolerance_s: f64,
    },
    /// Further ahead than allowed.
    #[error("the start time is {ahead_s:.1} s ahead (at most {limit_s:.0} s is accepted)")]
    TooFarAhead {
        /// How far ahead, s.
        ahead_s: f64,
        /// The limit, s.
        limit_s: f64,
    },
}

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

    /// The epoch at the Unix time `unix_s` (CLOCK_REALTIME, s), with the
    /// `std::time::Instant` of the same moment for the drivers. The two clocks are read back
    /// to back once, here: the epoch is then a fixed CLOCK_MONOTONIC point, which a later
    /// step of the wall clock (NTP, PTP) does not move. Until the epoch, [`Self::now`] reads
    /// zero. Range checks are [`Self::check_start`]'s.
    pub fn at_unix_time(unix_s: f64) -> Result<(Self, Instant), StartAtError> {
        if !unix_s.is_finite() || unix_s < 0.0 {
            return Err(StartAtError::NotATime(unix_s));
        }
        let instant = Instant::now();
        let monotonic = monotonic_ns();
        let realtime = clock_gettime(ClockId::CLOCK_REALTIME).map_err(StartAtError::Realtime)?;
        let realtime_ns =
            i128::from(realtime.tv_sec()) * 1_000_000_000 + i128::from(realtime.tv_nsec());
        let origin_ns = origin_for(unix_s, realtime_ns, monotonic)?;
        // The Instant is CLOCK_MONOTONIC too: shift it by the same amount.
        let shift = i128::from(origin_ns) - i128::from(monotonic);
        let magnitude =
            Duration::from_nanos(u64::try_from(shift.unsigned_abs()).unwrap_or(u64::MAX));
        let instant = if shift >= 0 {
            instant.checked_add(magnitude)
        } else {
            instant.checked_sub(magnitude)
        }
        .ok_or(StartAtError::BeforeBoot)?;
        Ok((MonotonicEpoch { origin_ns }, instant))
    }

    /// Whether the epoch is a start the loop can keep: at most `late` past and at most
    /// `ahead` to come. Returns how long until it (zero if it has passed).
    pub fn check_start(&self, late: Duration, ahead: Duration) -> Result<Duration, StartAtError> {
        check_start_at(self.origin_ns, monotonic_ns(), late, ahead)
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

    /// Sleep until the epoch itself, when it is still to come (a start at a given time),
    /// on absolute CLOCK_MONOTONIC points at most `poll` apart, asking `interrupted` after
    /// each and after every signal: a stop, or a panic elsewhere that sends no signal, is
    /// seen within `poll` however far ahead the start is. False if it said to stop first.
    pub fn sleep_to_origin_unless(&self, poll: Duration, interrupted: impl Fn() -> bool) -> bool {
        let poll_ns = u64::try_from(poll.as_nanos()).unwrap_or(u64::MAX).max(1);
        loop {
            if interrupted() {
                return false;
            }
            let now = monotonic_ns();
            if now >= self.origin_ns {
                return true;
            }
            let ns = self.origin_ns.min(now.saturating_add(poll_ns));
            let target = TimeSpec::new(
                (ns / 1_000_000_000) as libc::time_t,
                (ns % 1_000_000_000) as libc::c_long,
            );
            // EINTR or not, the loop asks again.
            let _ = clock_nanosleep(
                ClockId::CLOCK_MONOTONIC,
                ClockNanosleepFlags::TIMER_ABSTIME,
                &target,
            );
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

/// The CLOCK_MONOTONIC origin of the Unix time `unix_s`, given both clocks read at one moment.
fn origin_for(unix_s: f64, realtime_ns: i128, monotonic_ns: u64) -> Result<u64, StartAtError> {
    // An f64 of today's Unix time resolves about 0.24 µs; whole and fractional seconds
    // apart, the conversion adds no rounding of its own to that.
    let whole = unix_s.trunc();
    let target_ns = (whole as i128) * 1_000_000_000 + ((unix_s - whole) * 1e9).round() as i128;
    let origin = i128::from(monotonic_ns) + (target_ns - realtime_ns);
    u64::try_from(origin).map_err(|_| StartAtError::BeforeBoot)
}

fn check_start_at(
    origin_ns: u64,
    now_ns: u64,
    late: Duration,
    ahead: Duration,
) -> Result<Duration, StartAtError> {
    if origin_ns >= now_ns {
        let until = Duration::from_nanos(origin_ns - now_ns);
        if until > ahead {
            return Err(StartAtError::TooFarAhead {
                ahead_s: until.as_secs_f64(),
                limit_s: ahead.as_secs_f64(),
            });
        }
        Ok(until)
    } else {
        let ago = Duration::from_nanos(now_ns - origin_ns);
        if ago > late {
            return Err(StartAtError::Past {
                late_s: ago.as_secs_f64(),
                tolerance_s: late.as_secs_f64(),
            });
        }
        Ok(Duration::ZERO)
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

    const S: u64 = 1_000_000_000;

    #[test]
    fn a_unix_time_becomes_the_monotonic_point_of_the_same_instant() {
        // Wall clock at 1.7e9 s, monotonic clock at 1000 s: T 1.5 s ahead is 1001.5 s.
        let realtime = 1_700_000_000 * i128::from(S);
        let origin = origin_for(1_700_000_001.5, realtime, 1000 * S).expect("converts");
        assert_eq!(origin, 1001 * S + S / 2);
        // Past by 0.25 s.
        let origin = origin_for(1_699_999_999.75, realtime, 1000 * S).expect("converts");
        assert_eq!(origin, 999 * S + 3 * S / 4);
        // A microsecond survives the large whole part, within the f64's own resolution.
        let origin = origin_for(1_700_000_000.000_001, realtime, 1000 * S).expect("converts");
        assert!(origin.abs_diff(1000 * S + 1000) <= 240, "{origin}");
        // Before boot there is no monotonic time for it.
        assert_eq!(
            origin_for(1_699_990_000.0, realtime, 1000 * S),
            Err(StartAtError::BeforeBoot)
        );
    }

    #[test]
    fn a_start_is_refused_when_past_by_more_than_the_tolerance_or_too_far_ahead() {
        let cycle = Duration::from_millis(60);
        let hour = Duration::from_secs(3600);
        let now = 5000 * S;
        assert_eq!(
            check_start_at(now + 3 * S / 2, now, cycle, hour),
            Ok(Duration::from_millis(1500))
        );
        assert_eq!(
            check_start_at(now - 50_000_000, now, cycle, hour),
            Ok(Duration::ZERO)
        );
        assert!(matches!(
            check_start_at(now - 70_000_000, now, cycle, hour),
            Err(StartAtError::Past { .. })
        ));
        assert!(matches!(
            check_start_at(now + 3601 * S, now, cycle, hour),
            Err(StartAtError::TooFarAhead { .. })
        ));
    }

    #[test]
    fn a_future_epoch_reads_zero_and_its_instant_is_as_far_ahead() {
        let unix_now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .expect("after 1970")
            .as_secs_f64();
        let (epoch, instant) = MonotonicEpoch::at_unix_time(unix_now + 0.3).expect("converts");
        let after = Instant::now();
        assert_eq!(epoch.now(), Timestamp::ZERO, "saturates until the epoch");
        let until = instant.saturating_duration_since(after).as_secs_f64();
        assert!((0.25..=0.31).contains(&until), "instant {until} s ahead");
        let until = epoch
            .check_start(Duration::from_millis(60), Duration::from_secs(3600))
            .expect("in range")
            .as_secs_f64();
        assert!((0.25..=0.31).contains(&until), "epoch {until} s ahead");
        assert!(epoch.sleep_to_origin_unless(Duration::from_millis(20), || false));
        assert!(Instant::now() >= instant, "woke before the epoch");
        assert!(!epoch.sleep_to_origin_unless(Duration::from_millis(20), || true));
        // Sleeping to the first grid point wakes one cycle after the epoch.
        let mut clock = MonotonicClock::with_epoch(epoch);
        let wake = clock.sleep_until(Timestamp(60_000_000));
        assert!(!wake.overrun);
        assert!(Instant::now() >= instant + Duration::from_millis(60));
        assert!(MonotonicEpoch::at_unix_time(f64::NAN).is_err());
        assert!(MonotonicEpoch::at_unix_time(-1.0).is_err());
    }
}
