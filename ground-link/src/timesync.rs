//! Clock offset between the ground station and the on-board clock, from MAVLink TIMESYNC
//! exchanges (the two-message protocol PX4 uses).
//!
//! The on-board side sends a request with `tc1 = 0` and `ts1 =` its own send time; the
//! ground station answers with `tc1 =` its own time and `ts1` echoed. When the answer comes
//! back at local time `now`, the round trip is `rtt = now - ts1` and, taking the two legs as
//! equal, the remote clock read `tc1` at local time `(ts1 + now) / 2`: one offset sample is
//! `tc1 - (ts1 + now) / 2` (remote minus local, ns). Samples are gated on the round trip and
//! filtered; a run of samples far from the estimate means the remote clock jumped, and the
//! filter restarts from the new value.
//!
//! [`TimesyncEstimator`] is pure (no clock, no I/O) and allocation-free: the caller passes the
//! local time of every send and receive. [`request`], [`answer`] and
//! [`TimesyncEstimator::handle`] are the message side.

use mavlink::dialects::common::{MavMessage, TIMESYNC_DATA};
use rig_api::Timestamp;
use serde::{Deserialize, Serialize};

/// How many requests can be outstanding at once; the oldest is forgotten when a new one is
/// sent into a full table. At 10 Hz this covers 1.6 s of unanswered requests, far beyond any
/// round trip the gate lets through.
pub const PENDING_REQUESTS: usize = 16;

/// Thresholds and gains of the estimator. Times are nanoseconds; gains are dimensionless
/// weights of the newest sample in an exponential filter, in (0, 1].
///
/// The defaults suit a wired or Wi-Fi LAN with requests at about 10 Hz. For comparison, PX4
/// gates at 10 ms, converges over 500 samples with gains 0.05 to 0.003, and resets after 5
/// consecutive deviant samples.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TimesyncConfig {
    /// A reply whose round trip is at or above this is refused, ns. Default 50 ms.
    pub max_rtt_ns: u64,
    /// Once converged, a reply whose round trip is above `adaptive_rtt_factor` times the
    /// filtered round trip (and above `adaptive_rtt_floor_ns`) is refused. Default 3.
    pub adaptive_rtt_factor: f64,
    /// The adaptive gate never goes below this, ns, so that a loopback link with a 50 µs
    /// round trip does not refuse every scheduling hiccup. Default 2 ms.
    pub adaptive_rtt_floor_ns: u64,
    /// After this many consecutive replies refused by the adaptive gate, the next one is
    /// taken anyway, so that the filtered round trip can follow a link that got slower.
    /// Default 5.
    pub max_consecutive_high_rtt: u32,
    /// Offset filter gain for the first accepted samples after a (re)start. Default 0.05.
    pub alpha_fast: f64,
    /// Offset filter gain once converged; the gain goes linearly from `alpha_fast` to this
    /// over `convergence_samples`. Default 0.01.
    pub alpha_slow: f64,
    /// Gain of the round-trip filter. Default 0.05.
    pub rtt_alpha: f64,
    /// Accepted samples since the last (re)start after which the estimate is converged: the
    /// gain is `alpha_slow` and the adaptive round-trip gate is armed. Default 50 (5 s at
    /// 10 Hz).
    pub convergence_samples: u32,
    /// A sample further than this from the filtered offset is deviant, ns. Default 50 ms.
    pub jump_threshold_ns: u64,
    /// This many consecutive deviant samples restart the filter from the last of them (the
    /// remote clock jumped). Deviant samples are not fused. Default 5.
    pub jump_samples: u32,
}

impl Default for TimesyncConfig {
    fn default() -> Self {
        TimesyncConfig {
            max_rtt_ns: 50_000_000,
            adaptive_rtt_factor: 3.0,
            adaptive_rtt_floor_ns: 2_000_000,
            max_consecutive_high_rtt: 5,
            alpha_fast: 0.05,
            alpha_slow: 0.01,
            rtt_alpha: 0.05,
            convergence_samples: 50,
            jump_threshold_ns: 50_000_000,
            jump_samples: 5,
        }
    }
}

/// A configuration the estimator cannot run with.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[error("invalid timesync configuration: {0}")]
pub struct InvalidTimesyncConfig(pub &'static str);

impl TimesyncConfig {
    /// Check the gains and counts.
    pub fn validate(&self) -> Result<(), InvalidTimesyncConfig> {
        let gain = |g: f64| g.is_finite() && g > 0.0 && g <= 1.0;
        if !gain(self.alpha_fast) || !gain(self.alpha_slow) || !gain(self.rtt_alpha) {
            return Err(InvalidTimesyncConfig("filter gains must be in (0, 1]"));
        }
        if !(self.adaptive_rtt_factor.is_finite() && self.adaptive_rtt_factor >= 1.0) {
            return Err(InvalidTimesyncConfig(
                "adaptive_rtt_factor must be at least 1",
            ));
        }
        if self.max_rtt_ns == 0 || self.jump_threshold_ns == 0 {
            return Err(InvalidTimesyncConfig(
                "max_rtt_ns and jump_threshold_ns must be positive",
            ));
        }
        if self.convergence_samples == 0 || self.jump_samples == 0 {
            return Err(InvalidTimesyncConfig(
                "convergence_samples and jump_samples must be positive",
            ));
        }
        Ok(())
    }
}

/// Why a reply was not fused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Rejection {
    /// Round trip at or above `max_rtt_ns`.
    RttOverGate,
    /// Round trip above the adaptive gate (converged only).
    RttOverAdaptiveGate,
    /// `ts1` is not one of the outstanding requests (never sent, already answered, or
    /// forgotten).
    NoRequest,
    /// The local time given is before the request's send time or before an earlier reply.
    ClockBackwards,
    /// The sample is more than `jump_threshold_ns` from the estimate, and not yet
    /// `jump_samples` in a row.
    Deviant,
}

/// Rejected replies, by reason.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct TimesyncRejections {
    /// Round trip at or above the fixed gate.
    pub rtt_over_gate: u64,
    /// Round trip above the adaptive gate.
    pub rtt_over_adaptive_gate: u64,
    /// Reply to no outstanding request.
    pub no_request: u64,
    /// Local clock went backwards.
    pub clock_backwards: u64,
    /// Deviant sample not (yet) taken as a clock jump.
    pub deviant: u64,
}

impl TimesyncRejections {
    /// All rejected replies.
    pub fn total(&self) -> u64 {
        self.rtt_over_gate
            + self.rtt_over_adaptive_gate
            + self.no_request
            + self.clock_backwards
            + self.deviant
    }
}

/// The estimator's state for telemetry.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TimesyncHealth {
    /// At least `convergence_samples` accepted since the last (re)start.
    pub converged: bool,
    /// Replies fused, since the start.
    pub accepted: u64,
    /// Replies refused, since the start (sum of `rejections`).
    pub rejected: u64,
    /// Replies fused since the last (re)start.
    pub samples_since_reset: u32,
    /// Filter restarts on a remote clock jump.
    pub resets: u64,
    /// Round trip of the last reply matched to a request (accepted or not), ns.
    pub last_rtt_ns: Option<u64>,
    /// Filtered round trip, ns.
    pub rtt_ns: Option<u64>,
    /// Filtered offset, remote minus local, ns.
    pub offset_ns: Option<i64>,
}

/// What one reply did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ReplyOutcome {
    /// Fused; the new filtered offset (remote minus local, ns) and this reply's round trip.
    Accepted {
        /// Filtered offset after this sample, ns.
        offset_ns: i64,
        /// This reply's round trip, ns.
        rtt_ns: u64,
    },
    /// The filter restarted from this sample (remote clock jump).
    Reset {
        /// The new offset, ns.
        offset_ns: i64,
    },
    /// Not fused.
    Rejected(Rejection),
}

/// Offset between a remote clock and the local clock, filtered from TIMESYNC round trips.
#[derive(Clone, Debug)]
pub struct TimesyncEstimator {
    config: TimesyncConfig,
    /// Send times of outstanding requests (local ns); `None` is a free slot.
    pending: [Option<u64>; PENDING_REQUESTS],
    /// Next slot to overwrite when the table is full.
    next_slot: usize,
    /// The offset is `offset_base + offset_delta`: the integer base is the first sample
    /// since the last restart, the float part stays small and keeps sub-ns precision whatever
    /// the clocks' epochs.
    offset_base: Option<i64>,
    offset_delta: f64,
    rtt_filtered: Option<f64>,
    samples_since_reset: u32,
    deviant_run: u32,
    high_rtt_run: u32,
    last_reply_at: Option<u64>,
    last_rtt: Option<u64>,
    accepted: u64,
    resets: u64,
    rejections: TimesyncRejections,
}

impl TimesyncEstimator {
    /// An estimator with no sample yet.
    pub fn new(config: TimesyncConfig) -> Result<Self, InvalidTimesyncConfig> {
        config.validate()?;
        Ok(TimesyncEstimator {
            config,
            pending: [None; PENDING_REQUESTS],
            next_slot: 0,
            offset_base: None,
            offset_delta: 0.0,
            rtt_filtered: None,
            samples_since_reset: 0,
            deviant_run: 0,
            high_rtt_run: 0,
            last_reply_at: None,
            last_rtt: None,
            accepted: 0,
            resets: 0,
            rejections: TimesyncRejections::default(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &TimesyncConfig {
        &self.config
    }

    /// Record a request sent at local time `now` and return its `ts1` (local ns).
    pub fn record_request(&mut self, now: Timestamp) -> u64 {
        let ts1 = now.as_nanos();
        let slot = match self.pending.iter().position(Option::is_none) {
            Some(free) => free,
            None => {
                let oldest = self.next_slot;
                self.next_slot = (self.next_slot + 1) % PENDING_REQUESTS;
                oldest
            }
        };
        self.pending[slot] = Some(ts1);
        ts1
    }

    /// Filtered offset, remote minus local, ns; `None` before the first accepted sample.
    pub fn offset_ns(&self) -> Option<i64> {
        self.offset_base
            .map(|base| base.saturating_add(self.offset_delta.round() as i64))
    }

    /// Filtered round trip, ns; `None` before the first accepted sample.
    pub fn rtt_ns(&self) -> Option<u64> {
        self.rtt_filtered.map(|r| r.round().max(0.0) as u64)
    }

    /// At least `convergence_samples` accepted since the last (re)start.
    pub fn converged(&self) -> bool {
        self.samples_since_reset >= self.config.convergence_samples
    }

    /// A remote time (ns on the remote clock) on the local clock; `None` before the first
    /// accepted sample. Saturates at the local epoch.
    pub fn to_local(&self, remote: Timestamp) -> Option<Timestamp> {
        let offset = self.offset_ns()?;
        let local = i128::from(remote.as_nanos()) - i128::from(offset);
        Some(Timestamp::from_nanos(
            local.clamp(0, i128::from(u64::MAX)) as u64
        ))
    }

    /// A local time on the remote clock; `None` before the first accepted sample.
    pub fn to_remote(&self, local: Timestamp) -> Option<Timestamp> {
        let offset = self.offset_ns()?;
        let remote = i128::from(local.as_nanos()) + i128::from(offset);
        Some(Timestamp::from_nanos(
            remote.clamp(0, i128::from(u64::MAX)) as u64
        ))
    }

    /// Rejected replies by reason.
    pub fn rejections(&self) -> TimesyncRejections {
        self.rejections
    }

    /// State for telemetry.
    pub fn health(&self) -> TimesyncHealth {
        TimesyncHealth {
            converged: self.converged(),
            accepted: self.accepted,
            rejected: self.rejections.total(),
            samples_since_reset: self.samples_since_reset,
            resets: self.resets,
            last_rtt_ns: self.last_rtt,
            rtt_ns: self.rtt_ns(),
            offset_ns: self.offset_ns(),
        }
    }

    fn reject(&mut self, why: Rejection) -> ReplyOutcome {
        let r = &mut self.rejections;
        match why {
            Rejection::RttOverGate => r.rtt_over_gate += 1,
            Rejection::RttOverAdaptiveGate => r.rtt_over_adaptive_gate += 1,
            Rejection::NoRequest => r.no_request += 1,
            Rejection::ClockBackwards => r.clock_backwards += 1,
            Rejection::Deviant => r.deviant += 1,
        }
        ReplyOutcome::Rejected(why)
    }

    /// Restart the filter from one sample.
    fn restart(&mut self, sample: i64, rtt: u64) {
        self.offset_base = Some(sample);
        self.offset_delta = 0.0;
        self.rtt_filtered = Some(rtt as f64);
        self.samples_since_reset = 1;
        self.deviant_run = 0;
        self.high_rtt_run = 0;
        self.accepted += 1;
    }

    /// A reply to one of our requests: the remote time `tc1` (remote ns) at which it answered
    /// the request sent at local `ts1`, received at local time `now`.
    pub fn on_reply(&mut self, tc1: i64, ts1: i64, now: Timestamp) -> ReplyOutcome {
        let now = now.as_nanos();
        if self.last_reply_at.is_some_and(|last| now < last) {
            return self.reject(Rejection::ClockBackwards);
        }
        let Ok(ts1) = u64::try_from(ts1) else {
            return self.reject(Rejection::NoRequest);
        };
        let Some(slot) = self.pending.iter().position(|p| *p == Some(ts1)) else {
            return self.reject(Rejection::NoRequest);
        };
        self.pending[slot] = None;
        if now < ts1 {
            return self.reject(Rejection::ClockBackwards);
        }
        self.last_reply_at = Some(now);
        let rtt = now - ts1;
        self.last_rtt = Some(rtt);
        if rtt >= self.config.max_rtt_ns {
            return self.reject(Rejection::RttOverGate);
        }
        // Remote time tc1 was read, we assume, half-way through the round trip.
        let midpoint = (i128::from(ts1) + i128::from(now)) / 2;
        let sample =
            (i128::from(tc1) - midpoint).clamp(i128::from(i64::MIN), i128::from(i64::MAX)) as i64;

        let (Some(offset), Some(rtt_filtered)) = (self.offset_ns(), self.rtt_filtered) else {
            self.restart(sample, rtt);
            return ReplyOutcome::Accepted {
                offset_ns: sample,
                rtt_ns: rtt,
            };
        };

        if self.converged() {
            let gate = (self.config.adaptive_rtt_factor * rtt_filtered)
                .max(self.config.adaptive_rtt_floor_ns as f64);
            if rtt as f64 > gate {
                self.high_rtt_run += 1;
                if self.high_rtt_run <= self.config.max_consecutive_high_rtt {
                    return self.reject(Rejection::RttOverAdaptiveGate);
                }
            }
        }
        self.high_rtt_run = 0;

        let deviation = i128::from(sample) - i128::from(offset);
        if deviation.unsigned_abs() > u128::from(self.config.jump_threshold_ns) {
            self.deviant_run += 1;
            if self.deviant_run < self.config.jump_samples {
                return self.reject(Rejection::Deviant);
            }
            tracing::warn!(
                from_ns = offset,
                to_ns = sample,
                "remote clock jumped; timesync restarts"
            );
            self.restart(sample, rtt);
            self.resets += 1;
            return ReplyOutcome::Reset { offset_ns: sample };
        }
        self.deviant_run = 0;

        let progress = (f64::from(self.samples_since_reset)
            / f64::from(self.config.convergence_samples))
        .min(1.0);
        let alpha =
            self.config.alpha_fast + (self.config.alpha_slow - self.config.alpha_fast) * progress;
        let base = self.offset_base.unwrap_or(sample);
        let sample_delta = (i128::from(sample) - i128::from(base)) as f64;
        self.offset_delta += alpha * (sample_delta - self.offset_delta);
        self.rtt_filtered =
            Some(rtt_filtered + self.config.rtt_alpha * (rtt as f64 - rtt_filtered));
        self.samples_since_reset = self.samples_since_reset.saturating_add(1);
        self.accepted += 1;
        ReplyOutcome::Accepted {
            offset_ns: self.offset_ns().unwrap_or(sample),
            rtt_ns: rtt,
        }
    }

    /// A TIMESYNC message received at local time `now`: a request is answered with our own
    /// clock (as the ground station does), a reply is fed to the estimator.
    pub fn handle(&mut self, message: &TIMESYNC_DATA, now: Timestamp) -> TimesyncEvent {
        match answer(message, now) {
            Some(reply) => TimesyncEvent::Answer(reply),
            None => TimesyncEvent::Reply(self.on_reply(message.tc1, message.ts1, now)),
        }
    }
}

/// What a received TIMESYNC message calls for.
#[derive(Clone, Debug, PartialEq)]
pub enum TimesyncEvent {
    /// It was a request: send this answer (as `MavMessage::TIMESYNC`) back to its sender.
    Answer(TIMESYNC_DATA),
    /// It was a reply: what the estimator did with it.
    Reply(ReplyOutcome),
}

/// A TIMESYNC request sent at local time `now`, recorded as outstanding in `estimator`.
pub fn request(estimator: &mut TimesyncEstimator, now: Timestamp) -> TIMESYNC_DATA {
    let ts1 = estimator.record_request(now);
    TIMESYNC_DATA {
        tc1: 0,
        ts1: i64::try_from(ts1).unwrap_or(i64::MAX),
    }
}

/// The same, as the message to send.
pub fn request_message(estimator: &mut TimesyncEstimator, now: Timestamp) -> MavMessage {
    MavMessage::TIMESYNC(request(estimator, now))
}

/// The answer a responder with clock reading `own_now` (its ns) gives to `message`, or `None`
/// if `message` is not a request (`tc1 != 0`). This is the ground station's side, for a
/// simulated ground station in tests and real-time HIL.
pub fn answer(message: &TIMESYNC_DATA, own_now: Timestamp) -> Option<TIMESYNC_DATA> {
    (message.tc1 == 0).then(|| {
        TIMESYNC_DATA {
            // 0 would read as a request: a responder at its epoch answers 1 ns.
            tc1: i64::try_from(own_now.as_nanos()).unwrap_or(i64::MAX).max(1),
            ts1: message.ts1,
        }
    })
}
