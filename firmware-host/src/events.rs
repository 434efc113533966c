//! Events of the control path: what used to be log lines, as fixed-size records.
//!
//! The control thread must not format log lines (a subscriber may allocate, lock or write),
//! so [`FlightSoftware`](crate::FlightSoftware) records what happened as an [`FswEvent`] in a
//! fixed ring, and whoever owns the loop drains the ring after each cycle: the lockstep runner
//! logs them on the spot with [`log_event`]; the on-board program hands them to the logger
//! thread, which writes them to the flight log and logs them there. Nothing here allocates.

pub use crate::detail::{DETAIL_CAPACITY, Detail};
pub use crate::reel_faults;
use crate::safety::{Mode, SafeReason};
use core::fmt;
use rig_api::Timestamp;
use serde::Serialize;

/// The level a free-form event is logged at.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum EventLevel {
    /// Diagnostic detail.
    Debug,
    /// Normal operation.
    Info,
    /// Something went wrong and was handled.
    Warn,
    /// A fault.
    Error,
}

/// What happened.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub enum EventKind {
    /// The safety state changed (docs/safety.md), with the reason for a stop.
    ModeChanged {
        /// The mode before.
        from: Mode,
        /// The mode after.
        to: Mode,
        /// Why, for a change to Braking, SafeHold or Abort.
        reason: Option<SafeReason>,
    },
    /// A gyro read failed (the detail is the error).
    GyroError,
    /// A position feed read failed.
    FeedError,
    /// A reel read or command failed.
    ReelError,
    /// The valve bank reported an error.
    ValveError,
    /// The estimator rejected a fix (the detail says why).
    FixRejected,
    /// The reel's fault bits changed (slack, over-tension, link down, controller faults).
    ReelFaults {
        /// The bits now.
        faults: u16,
        /// Bits that appeared.
        set: u16,
        /// Bits that cleared.
        cleared: u16,
    },
    /// A live parameter set was applied at the start of this cycle (the detail is its name).
    ParamSet {
        /// Its index in the parameter table (`testbed_config::params::PARAMS`).
        index: u16,
        /// The value before.
        old: f64,
        /// The value applied.
        new: f64,
    },
    /// Anything else the loop or the program reports, at a level.
    Message {
        /// The level to log it at.
        level: EventLevel,
    },
}

/// One event of the control path.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct FswEvent {
    /// The cycle time of the most recent cycle that had started when it happened (zero
    /// before the first): a seam error read for cycle k carries cycle k - 1.
    pub time: Timestamp,
    /// That cycle's number.
    pub cycle: u64,
    /// What happened.
    pub kind: EventKind,
    /// Text: the error, the check that failed, the reason given.
    pub detail: Detail,
}

impl FswEvent {
    const BLANK: FswEvent = FswEvent {
        time: Timestamp::ZERO,
        cycle: 0,
        kind: EventKind::Message {
            level: EventLevel::Debug,
        },
        detail: Detail::EMPTY,
    };
}

/// Events kept between two drains.
pub const EVENT_RING: usize = 64;

/// A fixed ring of events: oldest first; when full, new events are dropped and counted (the
/// first events of a burst say what started it).
#[derive(Clone)]
pub(crate) struct EventRing {
    slots: [FswEvent; EVENT_RING],
    head: usize,
    len: usize,
    dropped: u64,
}

impl fmt::Debug for EventRing {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("EventRing")
            .field("len", &self.len)
            .field("dropped", &self.dropped)
            .finish_non_exhaustive()
    }
}

impl EventRing {
    pub(crate) fn new() -> Self {
        EventRing {
            slots: [FswEvent::BLANK; EVENT_RING],
            head: 0,
            len: 0,
            dropped: 0,
        }
    }

    pub(crate) fn push(&mut self, event: FswEvent) {
        if self.len == EVENT_RING {
            self.dropped = self.dropped.saturating_add(1);
            return;
        }
        self.slots[(self.head + self.len) % EVENT_RING] = event;
        self.len += 1;
    }

    pub(crate) fn drain(&mut self, mut f: impl FnMut(&FswEvent)) {
        while self.len > 0 {
            let event = self.slots[self.head];
            self.head = (self.head + 1) % EVENT_RING;
            self.len -= 1;
            f(&event);
        }
    }

    pub(crate) fn dropped(&self) -> u64 {
        self.dropped
    }
}

/// Log `event` as the line it stands for: error for a fault's stop, info for the other state
/// changes and for a requested stop, warn for seam errors and reel faults that appear, debug
/// for rejected fixes.
pub fn log_event(event: &FswEvent) {
    let cycle = event.cycle;
    let detail = event.detail.as_str();
    match event.kind {
        EventKind::ModeChanged {
            from,
            to: to @ (Mode::SafeHold | Mode::Abort | Mode::Braking),
            reason,
        } => {
            let why = reason.map_or("unknown reason", SafeReason::describe);
            let valves = if to == Mode::Braking {
                "braking to rest"
            } else {
                "valves closed"
            };
            // A requested stop is the normal end of a run, not a fault.
            if matches!(
                reason,
                Some(SafeReason::Shutdown | SafeReason::OperatorHold | SafeReason::OperatorAbort)
            ) {
                tracing::info!(
                    cycle,
                    ?from,
                    ?to,
                    ?reason,
                    detail,
                    "{to:?}: {why}; {valves}"
                );
            } else {
                tracing::error!(
                    cycle,
                    ?from,
                    ?to,
                    ?reason,
                    detail,
                    "{to:?}: {why}; {valves}"
                );
            }
        }
        EventKind::ModeChanged { from, to, .. } => {
            tracing::info!(cycle, ?from, ?to, detail, "{from:?} -> {to:?}: {detail}");
        }
        EventKind::GyroError => tracing::warn!(cycle, error = detail, "gyro read failed"),
        EventKind::FeedError => {
            tracing::warn!(cycle, error = detail, "position feed read failed");
        }
        EventKind::ReelError => tracing::warn!(cycle, error = detail, "reel exchange failed"),
        EventKind::ValveError => tracing::warn!(cycle, error = detail, "valve bank failed"),
        EventKind::FixRejected => tracing::debug!(cycle, why = detail, "fix rejected"),
        EventKind::ReelFaults {
            faults,
            set,
            cleared,
        } => {
            if set != 0 {
                tracing::warn!(
                    cycle,
                    faults,
                    set,
                    cleared,
                    detail,
                    "reel fault bits changed"
                );
            } else {
                tracing::info!(
                    cycle,
                    faults,
                    set,
                    cleared,
                    detail,
                    "reel fault bits cleared"
                );
            }
        }
        EventKind::ParamSet { index, old, new } => {
            tracing::info!(
                cycle,
                index,
                old,
                new,
                "parameter {detail} set: {old} -> {new}"
            );
        }
        EventKind::Message { level } => match level {
            EventLevel::Debug => tracing::debug!(cycle, "{detail}"),
            EventLevel::Info => tracing::info!(cycle, "{detail}"),
            EventLevel::Warn => tracing::warn!(cycle, "{detail}"),
            EventLevel::Error => tracing::error!(cycle, "{detail}"),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detail_cuts_at_a_character_boundary() {
        let long = "é".repeat(60); // 120 bytes
        let d = Detail::new(&long);
        assert_eq!(d.as_str().len(), 96);
        assert!(d.is_truncated());
        let d = Detail::new(&format!("a{long}"));
        assert_eq!(
            d.as_str().len(),
            95,
            "the 2-byte character at 95..97 is cut"
        );
        assert_eq!(Detail::new("short").as_str(), "short");
        assert!(!Detail::new("short").is_truncated());
        let d = Detail::display(&format_args!("{} {}", 1, "two"));
        assert_eq!(d.as_str(), "1 two");
        assert_eq!(serde_json::to_string(&d).expect("json"), "\"1 two\"");
    }

    #[test]
    fn the_ring_is_oldest_first_and_counts_what_it_drops() {
        let mut ring = EventRing::new();
        for k in 0..(EVENT_RING as u64 + 5) {
            ring.push(FswEvent {
                cycle: k,
                ..FswEvent::BLANK
            });
        }
        assert_eq!(ring.dropped(), 5);
        let mut seen = Vec::new();
        ring.drain(|e| seen.push(e.cycle));
        assert_eq!(seen, (0..EVENT_RING as u64).collect::<Vec<_>>());
        ring.push(FswEvent::BLANK);
        let mut n = 0;
        ring.drain(|_| n += 1);
        assert_eq!(n, 1);
    }

    #[test]
    fn reel_fault_bits_are_named() {
        let mut d = Detail::EMPTY;
        reel_faults::describe(reel_faults::SLACK | reel_faults::LINK_DOWN | 0x3, &mut d);
        assert_eq!(d.as_str(), "SLACK|LINK_DOWN|controller 0x003");
    }
}
