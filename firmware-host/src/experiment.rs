//! Relay experiments flown through the flight software's own cycle, for Astrom-Hagglund
//! auto-tuning (docs/tuning.md, `sim-backend autotune attitude`).
//!
//! The attitude relay replaces the attitude controller on attitude cycles: the torque asked
//! of the allocator is `+-d` by the sign of the heading error (reference minus estimate, with
//! a hysteresis), plus the rate damping `kd (rate_ref - rate)` of the gains in use. A relay
//! on the double integrator alone has no ultimate point (its phase never reaches -180
//! degrees before the delays do, and the limit cycle it finds is set by the cycle's sampling
//! alone); with the rate loop closed the plant is `1 / (s (J s + kd'))` with the valves',
//! PWM's and the alternate cycles' delays, whose phase crosses -180 degrees at a well-defined
//! frequency. So the experiment identifies the heading loop around the closed rate loop, and
//! the tuning adds the rule's derivative to the damping it ran with.
//!
//! Everything else is the flight software's own: the torque goes through allocation, PWM and
//! the valves on attitude cycles only (one cycle in two, 120 ms apart), position cycles keep
//! holding position, and the safety monitor runs as always. A heading error beyond the
//! allowed excursion trips SafeHold through `FlightSoftware::trip` with
//! `SafeReason::TuningExcursion`, and the detail ([`EXCURSION_DETAIL`]) names the relay.
//!
//! The flight software holds the experiment (`FlightSoftware::attitude_relay_mut`: put one
//! in to start it, take it out for its record); this module does not name the flight
//! software, so the two do not import each other.

use crate::cycle::Estimate;
use crate::reference::RefState;
use rig_api::planar::wrap_angle;

/// The SafeHold detail of a relay that left its allowed excursion.
pub const EXCURSION_DETAIL: &str = "attitude relay: heading error beyond its allowed excursion";

/// An attitude relay experiment's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AttitudeRelayConfig {
    /// Attitude time (sum of attitude-cycle periods) the controller flies before the relay
    /// starts, s.
    pub start_after_s: f64,
    /// How long the relay runs, s; the controller takes over again after it.
    pub duration_s: f64,
    /// Relay amplitude d, N m (commanded on attitude cycles, as the gains' convention).
    pub amplitude_nm: f64,
    /// Hysteresis on the heading error, rad.
    pub hysteresis_rad: f64,
    /// Largest allowed |heading error|, rad; beyond it SafeHold.
    pub max_excursion_rad: f64,
    /// Rate damping kept in the loop during the relay, N m s/rad.
    pub rate_damping_nm_s_per_rad: f64,
    /// Torque limit, N m.
    pub max_torque_nm: f64,
}

/// Where the relay stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RelayPhase {
    /// The controller holds the reference until the relay starts.
    Waiting,
    /// The relay flies the attitude cycles.
    Running,
    /// The relay ran its time; the controller flies again.
    Done,
    /// The heading left its allowed excursion: SafeHold was tripped.
    Aborted,
}

/// One attitude cycle of the relay.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RelaySample {
    /// Time since the relay started, s.
    pub time_s: f64,
    /// Heading error, reference minus estimate, rad.
    pub error_rad: f64,
    /// Estimated turn rate, rad/s.
    pub rate_rad_s: f64,
    /// Torque asked, N m.
    pub torque_nm: f64,
}

/// An attitude relay experiment, flown by the flight software while it holds it.
#[derive(Clone, Debug)]
pub struct AttitudeRelay {
    config: AttitudeRelayConfig,
    elapsed_s: f64,
    sign: f64,
    phase: RelayPhase,
    record: Vec<RelaySample>,
}

/// What the relay makes of an attitude cycle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RelayCycle {
    /// The attitude controller flies this cycle (before or after the relay).
    Controller,
    /// The relay's torque, N m.
    Torque(f64),
    /// The heading left its allowed excursion: trip SafeHold.
    Abort,
}

impl AttitudeRelay {
    /// A relay experiment; its record is allocated here, for every attitude cycle of the run
    /// (at the 120 ms of a 60 ms control cycle), so the cycle itself never allocates.
    pub fn new(config: AttitudeRelayConfig, attitude_period_s: f64) -> Self {
        let capacity = if attitude_period_s > 0.0 && config.duration_s.is_finite() {
            (config.duration_s.max(0.0) / attitude_period_s).ceil() as usize + 2
        } else {
            0
        };
        AttitudeRelay {
            config,
            elapsed_s: 0.0,
            sign: 1.0,
            phase: RelayPhase::Waiting,
            record: Vec::with_capacity(capacity),
        }
    }

    /// The settings.
    pub fn config(&self) -> &AttitudeRelayConfig {
        &self.config
    }

    /// Where the relay stands.
    pub fn phase(&self) -> RelayPhase {
        self.phase
    }

    /// The relay's attitude cycles so far.
    pub fn record(&self) -> &[RelaySample] {
        &self.record
    }

    /// One attitude cycle, `dt_s` after the previous one.
    pub fn cycle(&mut self, est: &Estimate, reference: &RefState, dt_s: f64) -> RelayCycle {
        let c = self.config;
        self.elapsed_s += dt_s;
        let relay_s = self.elapsed_s - c.start_after_s;
        match self.phase {
            RelayPhase::Waiting if relay_s > 0.0 => self.phase = RelayPhase::Running,
            RelayPhase::Running if relay_s > c.duration_s => self.phase = RelayPhase::Done,
            _ => {}
        }
        if self.phase != RelayPhase::Running {
            return RelayCycle::Controller;
        }
        let error = wrap_angle(reference.heading_rad - est.heading_rad);
        if !error.is_finite() || error.abs() > c.max_excursion_rad {
            self.phase = RelayPhase::Aborted;
            return RelayCycle::Abort;
        }
        let h = c.hysteresis_rad;
        self.sign = if self.sign >= 0.0 {
            if error < -h { -1.0 } else { 1.0 }
        } else if error > h {
            1.0
        } else {
            -1.0
        };
        let torque = (self.sign * c.amplitude_nm
            + c.rate_damping_nm_s_per_rad * (reference.rate_rad_s - est.rate_rad_s))
            .clamp(-c.max_torque_nm, c.max_torque_nm);
        if self.record.len() < self.record.capacity() {
            self.record.push(RelaySample {
                time_s: relay_s,
                error_rad: error,
                rate_rad_s: est.rate_rad_s,
                torque_nm: torque,
            });
        }
        RelayCycle::Torque(torque)
    }
}
