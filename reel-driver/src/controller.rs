//! The reel's tension loop: one step per loop period, from decoded inputs to outputs.
//!
//! Motor B (outer drum) runs the mode: a PID on the calibrated outer tension with
//! `(T_set - T_inner_set) x drum radius` as feed-forward, or a speed loop for pay-out, reel-in
//! and length hold. Motor A (spool) always holds the inner tension at its set-point, which is
//! never below the rig's inner minimum. Slack and over-tension are detected here and answered
//! by taking up or paying out tether until the tension is back inside its limits.
//!
//! `Brake` while a loop is running is a controlled stop: the tension loop brings the line to
//! rest at the rig's stop deceleration, and only then is the brake engaged (see [`Stop`]).
//!
//! The step is pure: no I/O, no allocation, no clock. The driver task and the lockstep bench
//! both call it.

use crate::geometry;
use crate::pid::{OutputLimits, Pid, PidGains};
use crate::registers::{self, ENABLE_A, ENABLE_B, Inputs, Outputs};
use crate::relay::{RelayLoop, RelayState, RelayStatus, TensionRelay};
use rig_api::{ReelMode, ReelSetpoint};
use testbed_config::reel::{ReelGains, ReelRig};

/// Driver-level bits OR-ed into `ReelState::faults` above the controller's own fault bits.
pub mod flags {
    /// The outer tether is slack; the reel is taking it up.
    pub const SLACK: u16 = 1 << 12;
    /// The outer tether is over-tensioned; the reel is paying out.
    pub const OVER_TENSION: u16 = 1 << 13;
    /// The link to the controller is down; its watchdog has stopped the motors.
    pub const LINK_DOWN: u16 = 1 << 14;
    /// The controller reports that its link watchdog tripped.
    pub const WATCHDOG_TRIPPED: u16 = 1 << 15;
}

/// A defined reaction to a tension fault.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reaction {
    /// Slack: stop paying out and reel in at the take-up speed until taut.
    SlackTakeUp,
    /// Over-tension: pay out at the configured speed until the tension falls.
    OverTensionPayOut,
}

/// Something the operator should hear about, from one step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ReelEvent {
    /// Slack detected at this outer tension, N.
    SlackDetected(f64),
    /// Over-tension detected at this outer tension, N.
    OverTensionDetected(f64),
    /// The reaction ended; normal mode resumed.
    Recovered(Reaction),
    /// A controlled stop ended and the brake engaged.
    BrakeEngaged {
        /// How long the stop took, s.
        stop_s: f64,
        /// The measured line rate when the brake engaged, m/s.
        rate_m_s: f64,
        /// Whether the line had come to rest (false: the stop timed out, or a fault cut it
        /// short).
        at_rest: bool,
    },
}

/// A controlled stop in progress. The speed reference runs from the rate measured at the
/// `Brake` set-point down to zero at the rig's stop deceleration, and the length reference
/// with it; the tension loop holds the tension of the stop's start plus a spring and a damper
/// about them (gains `[reel.stop]`), so a line paid out past its reference is pulled harder
/// and one reeled in past it is eased. That is what slows the bodies at the line's end: on a
/// short, stiff line the drum moves with them, and a brake engaged on it at once turns their
/// speed along the line into slack (closing) or a ringing line (parting).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stop {
    /// Time since the `Brake` set-point, s.
    pub elapsed_s: f64,
    /// The speed reference now, m/s, positive paying out.
    pub reference_m_s: f64,
    /// The length reference now (the reference speed's integral), m.
    pub reference_m: f64,
    /// The tension the stop holds about, N.
    pub hold_n: f64,
    /// How long the line has been at rest with the reference at zero, s.
    pub rest_s: f64,
    /// The measured rate filtered again for the stop, m/s.
    pub rate_m_s: f64,
    /// How long the outer tension has been below the slack limit, s.
    pub slack_s: f64,
}

/// The calibrated measurements of one step.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Measurements {
    /// Inner (spool-side) tension, gauge A, N.
    pub inner_tension_n: f64,
    /// Outer tension, mean of gauges B and C, N.
    pub outer_tension_n: f64,
    /// Deployed tether length, m.
    pub length_m: f64,
    /// Filtered length rate, m/s, positive paying out.
    pub rate_m_s: f64,
    /// Spool radius now, m.
    pub spool_radius_m: f64,
    /// Controller fault bits plus [`flags`].
    pub faults: u16,
}

/// One step's result.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepResult {
    /// What to write to the controller.
    pub outputs: Outputs,
    /// What was measured.
    pub measurements: Measurements,
    /// The tension set-point the PID worked to after rate limiting, N (NaN outside tension
    /// mode).
    pub tension_setpoint_n: f64,
    /// Motor torques commanded A, B, N m (reel-in positive).
    pub torque_nm: [f64; 2],
    /// A fault or recovery in this step.
    pub event: Option<ReelEvent>,
    /// The sample the step ran on, as read from the controller.
    pub inputs: Inputs,
}

/// Counters for the summary and telemetry.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ControllerCounters {
    /// Slack events detected.
    pub slack_events: u32,
    /// Over-tension events detected.
    pub over_tension_events: u32,
}

/// Which loop drives motor B this step (for bumpless hand-over).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Loop {
    Off,
    Tension,
    Speed,
}

/// The tension loop.
#[derive(Debug)]
pub struct ReelController {
    rig: ReelRig,
    gains: ReelGains,
    tension: Pid,
    inner: Pid,
    speed: Pid,
    active: Loop,
    limited_setpoint_n: f64,
    hold_length_m: Option<f64>,
    last_count: Option<i32>,
    rate_m_s: f64,
    below_slack_s: f64,
    above_over_s: f64,
    reaction: Option<Reaction>,
    counters: ControllerCounters,
    stop: Option<Stop>,
    braked: bool,
    /// A relay experiment on the tension loop (auto-tuning), see [`crate::relay`].
    relay: Option<RelayState>,
}

fn tension_gains(g: &ReelGains) -> PidGains {
    PidGains {
        kp: g.tension.kp_nm_per_n,
        ki: g.tension.ki_nm_per_n_s,
        kd: g.tension.kd_nm_s_per_n,
        derivative_filter_s: g.tension.derivative_filter_s,
        tracking_s: g.tension.anti_windup_tracking_s,
    }
}

fn inner_gains(g: &ReelGains) -> PidGains {
    PidGains {
        kp: g.inner.kp_nm_per_n,
        ki: g.inner.ki_nm_per_n_s,
        kd: 0.0,
        derivative_filter_s: 0.0,
        tracking_s: g.tension.anti_windup_tracking_s,
    }
}

fn speed_gains(g: &ReelGains) -> PidGains {
    PidGains {
        kp: g.speed.kp_nm_s_per_m,
        ki: g.speed.ki_nm_per_m,
        kd: 0.0,
        derivative_filter_s: 0.0,
        tracking_s: g.tension.anti_windup_tracking_s,
    }
}

impl ReelController {
    /// A controller at rest (motors off until the first step in an active mode).
    pub fn new(rig: &ReelRig, gains: &ReelGains) -> Self {
        Self {
            rig: rig.clone(),
            gains: gains.clone(),
            tension: Pid::new(tension_gains(gains)),
            inner: Pid::new(inner_gains(gains)),
            speed: Pid::new(speed_gains(gains)),
            active: Loop::Off,
            limited_setpoint_n: f64::NAN,
            hold_length_m: None,
            last_count: None,
            rate_m_s: 0.0,
            below_slack_s: 0.0,
            above_over_s: 0.0,
            reaction: None,
            counters: ControllerCounters::default(),
            stop: None,
            braked: false,
            relay: None,
        }
    }

    /// Start a relay experiment: in tension mode motor B gets the feed-forward +- the relay
    /// amplitude instead of the PID's output (see [`crate::relay`]).
    pub fn start_relay(&mut self, relay: TensionRelay) {
        self.relay = Some(RelayState::new(relay));
    }

    /// End a relay experiment (an aborted one too); the PID resumes from the feed-forward.
    pub fn stop_relay(&mut self) {
        self.relay = None;
    }

    /// Where the relay experiment stands.
    pub fn relay_status(&self) -> RelayStatus {
        self.relay.map_or(RelayStatus::Off, |r| r.status)
    }

    /// New gains, taking effect without a jump in the motor commands.
    pub fn set_gains(&mut self, gains: &ReelGains) {
        self.tension.set_gains(tension_gains(gains));
        self.inner.set_gains(inner_gains(gains));
        self.speed.set_gains(speed_gains(gains));
        self.gains = gains.clone();
    }

    /// Event counters so far.
    pub fn counters(&self) -> ControllerCounters {
        self.counters
    }

    /// The reaction in progress, if any.
    pub fn reaction(&self) -> Option<Reaction> {
        self.reaction
    }

    /// The controlled stop in progress, if any.
    pub fn stop(&self) -> Option<Stop> {
        self.stop
    }

    /// The link was lost: the controller's watchdog has stopped the motors and engaged the
    /// brake, so the loops restart from rest when it comes back (a `Brake` set-point then
    /// brakes at once), and the rate estimate restarts.
    pub fn link_lost(&mut self) {
        self.active = Loop::Off;
        self.stop = None;
        self.last_count = None;
        self.rate_m_s = 0.0;
        self.hold_length_m = None;
    }

    /// What to send when the loop must stop the reel: motors off, brake on.
    pub fn safe_outputs(&self) -> Outputs {
        Outputs::safe(self.rig.link.watchdog_timeout_ms)
    }

    fn measure(&mut self, inputs: &Inputs, dt_s: f64) -> Measurements {
        let rig = &self.rig;
        let counts = inputs.gauge_counts.map(f64::from);
        let inner = rig.gauge_a.tension_n(counts[0]);
        let outer = 0.5 * (rig.gauge_b.tension_n(counts[1]) + rig.gauge_c.tension_n(counts[2]));
        let length = geometry::deployed_length_m(rig, inputs.encoder_count);
        let wound = rig.tether_total_length_m - length;
        if let Some(prev) = self.last_count {
            if dt_s > 0.0 {
                let prev_length = geometry::deployed_length_m(rig, prev);
                let raw = (length - prev_length) / dt_s;
                let alpha = dt_s / (self.gains.speed.rate_filter_s + dt_s);
                self.rate_m_s += alpha * (raw - self.rate_m_s);
            }
        }
        self.last_count = Some(inputs.encoder_count);
        let mut faults = inputs.faults & 0x0FFF;
        if inputs.status & registers::status::WATCHDOG_TRIPPED != 0 {
            faults |= flags::WATCHDOG_TRIPPED;
        }
        Measurements {
            inner_tension_n: inner,
            outer_tension_n: outer,
            length_m: length,
            rate_m_s: self.rate_m_s,
            spool_radius_m: geometry::spool_radius_m(rig, wound),
            faults,
        }
    }

    /// Slack and over-tension detection; returns an event when one starts or ends.
    fn detect(&mut self, outer_n: f64, active: bool, dt_s: f64) -> Option<ReelEvent> {
        let lim = &self.rig.limits;
        if !active {
            self.below_slack_s = 0.0;
            self.above_over_s = 0.0;
            return self.reaction.take().map(ReelEvent::Recovered);
        }
        match self.reaction {
            Some(Reaction::SlackTakeUp)
                if outer_n > lim.slack_tension_n + lim.recovery_margin_n =>
            {
                self.reaction = None;
                self.below_slack_s = 0.0;
                return Some(ReelEvent::Recovered(Reaction::SlackTakeUp));
            }
            Some(Reaction::OverTensionPayOut)
                if outer_n < lim.over_tension_n - lim.recovery_margin_n =>
            {
                self.reaction = None;
                self.above_over_s = 0.0;
                return Some(ReelEvent::Recovered(Reaction::OverTensionPayOut));
            }
            _ => {}
        }
        self.below_slack_s = if outer_n < lim.slack_tension_n {
            self.below_slack_s + dt_s
        } else {
            0.0
        };
        self.above_over_s = if outer_n > lim.over_tension_n {
            self.above_over_s + dt_s
        } else {
            0.0
        };
        // A small allowance for the float sum of periods.
        let slack_after_s = f64::from(lim.slack_time_ms) * 1e-3 - 1e-9;
        let over_after_s = f64::from(lim.over_tension_time_ms) * 1e-3 - 1e-9;
        if self.above_over_s >= over_after_s && self.reaction != Some(Reaction::OverTensionPayOut) {
            self.reaction = Some(Reaction::OverTensionPayOut);
            self.counters.over_tension_events += 1;
            return Some(ReelEvent::OverTensionDetected(outer_n));
        }
        if self.below_slack_s >= slack_after_s && self.reaction.is_none() {
            self.reaction = Some(Reaction::SlackTakeUp);
            self.counters.slack_events += 1;
            return Some(ReelEvent::SlackDetected(outer_n));
        }
        None
    }

    /// A `Brake` set-point's step: the stop's tension set-point while the line is brought to
    /// rest, or None once the brake is (or is to be) engaged. The brake engages at once when
    /// no loop was running (nothing moves the drum), the controller reports a fault or a
    /// watchdog trip (the motors cannot be trusted to stop it), or the line is slack (no
    /// bodies to slow at its end, and a broken line would be reeled in for the whole stop).
    fn brake_step(&mut self, m: &Measurements, dt_s: f64) -> (Option<f64>, Option<ReelEvent>) {
        if self.braked {
            return (None, None);
        }
        let lim = &self.rig.limits;
        let cfg = &self.rig.brake;
        let faulted = m.faults & (0x0FFF | flags::WATCHDOG_TRIPPED) != 0;
        let taking_up_slack = self.reaction == Some(Reaction::SlackTakeUp);
        let stop = match self.stop.take() {
            Some(stop) => Some(stop),
            None if self.active != Loop::Off && !faulted && !taking_up_slack => Some(Stop {
                elapsed_s: 0.0,
                reference_m_s: m.rate_m_s.clamp(-lim.max_speed_m_s, lim.max_speed_m_s),
                reference_m: m.length_m,
                hold_n: if self.active == Loop::Tension && self.limited_setpoint_n.is_finite() {
                    self.limited_setpoint_n
                } else {
                    m.outer_tension_n
                }
                .clamp(lim.tension_min_n, lim.tension_max_n),
                rest_s: 0.0,
                rate_m_s: m.rate_m_s,
                slack_s: 0.0,
            }),
            None => None,
        };
        let Some(mut stop) = stop else {
            self.braked = true;
            return (None, None);
        };
        stop.elapsed_s += dt_s;
        let alpha = dt_s / (self.gains.stop.rate_filter_s + dt_s);
        stop.rate_m_s += alpha * (m.rate_m_s - stop.rate_m_s);
        let slowed = (stop.reference_m_s.abs() - cfg.stop_deceleration_m_s2 * dt_s).max(0.0);
        stop.reference_m_s = slowed.copysign(stop.reference_m_s);
        stop.reference_m += stop.reference_m_s * dt_s;
        let at_rest = stop.reference_m_s == 0.0 && stop.rate_m_s.abs() <= cfg.rest_speed_m_s;
        stop.rest_s = if at_rest { stop.rest_s + dt_s } else { 0.0 };
        // A small allowance for the float sum of periods.
        let rested = stop.rest_s >= f64::from(cfg.rest_time_ms) * 1e-3 - 1e-9;
        let timed_out = stop.elapsed_s >= f64::from(cfg.stop_timeout_ms) * 1e-3 - 1e-9;
        stop.slack_s = if m.outer_tension_n < lim.slack_tension_n {
            stop.slack_s + dt_s
        } else {
            0.0
        };
        let slack = stop.slack_s >= f64::from(lim.slack_time_ms) * 1e-3 - 1e-9;
        if rested || timed_out || faulted || slack {
            self.braked = true;
            return (
                None,
                Some(ReelEvent::BrakeEngaged {
                    stop_s: stop.elapsed_s,
                    rate_m_s: m.rate_m_s,
                    at_rest: rested,
                }),
            );
        }
        self.stop = Some(stop);
        let g = &self.gains.stop;
        let pull_n = g.length_gain_n_per_m * (m.length_m - stop.reference_m)
            + g.speed_gain_n_s_per_m * (stop.rate_m_s - stop.reference_m_s);
        (Some(stop.hold_n + pull_n), None)
    }

    /// One loop period: `dt_s` is the time since the previous step.
    pub fn step(&mut self, inputs: &Inputs, setpoint: &ReelSetpoint, dt_s: f64) -> StepResult {
        let m = self.measure(inputs, dt_s);
        let watchdog_ms = self.rig.link.watchdog_timeout_ms;
        let running = matches!(
            setpoint.mode,
            ReelMode::Tension | ReelMode::LengthHold | ReelMode::Speed
        );
        let (stop_tension_n, brake_event) = if setpoint.mode == ReelMode::Brake {
            self.brake_step(&m, dt_s)
        } else {
            self.stop = None;
            self.braked = false;
            (None, None)
        };
        let event = self
            .detect(m.outer_tension_n, running, dt_s)
            .or(brake_event);
        let mut measurements = m;
        match self.reaction {
            Some(Reaction::SlackTakeUp) => measurements.faults |= flags::SLACK,
            Some(Reaction::OverTensionPayOut) => measurements.faults |= flags::OVER_TENSION,
            None => {}
        }

        let relay_aborted = self.relay.is_some_and(|r| r.aborted());
        if (!running && stop_tension_n.is_none()) || relay_aborted {
            self.active = Loop::Off;
            self.hold_length_m = None;
            let mut outputs = Outputs::safe(watchdog_ms);
            outputs.brake = setpoint.mode == ReelMode::Brake || relay_aborted;
            return StepResult {
                outputs,
                measurements,
                tension_setpoint_n: f64::NAN,
                torque_nm: [0.0, 0.0],
                event,
                inputs: *inputs,
            };
        }

        let rig = &self.rig;
        let g = &self.gains;
        let lim = &rig.limits;
        let max_torque_a = rig.motor_a.max_current_a * rig.motor_a.torque_constant_nm_per_a;
        let max_torque_b = rig.motor_b.max_current_a * rig.motor_b.torque_constant_nm_per_a;
        let reel_in_speed = -m.rate_m_s;

        // Motor A's set-point is needed by motor B's feed-forward; motor A runs after B so it
        // can follow the drum's acceleration.
        let inner_sp = g.inner.setpoint_n.max(lim.inner_tension_min_n);
        let was_off = self.active == Loop::Off;

        // Motor B: the mode's loop. A reaction overrides the commanded mode.
        let load_ff = (m.outer_tension_n - inner_sp) * rig.drum_radius_m;
        let speed_target = match (self.reaction, setpoint.mode) {
            (Some(Reaction::SlackTakeUp), _) => Some(g.reactions.slack_take_up_speed_m_s),
            (Some(Reaction::OverTensionPayOut), _) => {
                Some(-g.reactions.over_tension_pay_out_speed_m_s)
            }
            (None, ReelMode::Speed) => Some(-setpoint.speed_m_s),
            (None, ReelMode::LengthHold) => {
                let hold = *self.hold_length_m.get_or_insert(m.length_m);
                Some(g.speed.length_hold_gain_per_s * (m.length_m - hold))
            }
            _ => None,
        };
        if setpoint.mode != ReelMode::LengthHold {
            self.hold_length_m = None;
        }
        let rate_limit = g.tension.output_rate_limit_nm_per_s;
        let (torque_b, tension_sp) = match speed_target {
            Some(target) => {
                let target = target.clamp(-lim.max_speed_m_s, lim.max_speed_m_s);
                if self.active != Loop::Speed {
                    self.speed
                        .preload(self.tension.last_output(), load_ff, target, reel_in_speed);
                    if self.active == Loop::Off {
                        self.speed.preload(load_ff, load_ff, target, reel_in_speed);
                    }
                    self.active = Loop::Speed;
                }
                let speed_relay = match self.relay.as_mut() {
                    Some(relay) if self.reaction.is_none() && relay.spec.on == RelayLoop::Speed => {
                        let reference = *relay.reference_n.get_or_insert(m.outer_tension_n);
                        let e = target - reel_in_speed;
                        let limits = (-max_torque_b, max_torque_b);
                        Some(relay.torque(e, (reference, m.outer_tension_n), load_ff, limits))
                    }
                    _ => None,
                };
                let u = match speed_relay {
                    Some(Some(u)) => {
                        self.speed.preload(load_ff, load_ff, target, reel_in_speed);
                        u
                    }
                    Some(None) => {
                        // The excursion was exceeded: the reel's safe state from this step on.
                        self.active = Loop::Off;
                        let mut outputs = Outputs::safe(watchdog_ms);
                        outputs.brake = true;
                        return StepResult {
                            outputs,
                            measurements,
                            tension_setpoint_n: f64::NAN,
                            torque_nm: [0.0, 0.0],
                            event,
                            inputs: *inputs,
                        };
                    }
                    None => self.speed.update(
                        target,
                        reel_in_speed,
                        load_ff,
                        dt_s,
                        OutputLimits {
                            min: -max_torque_b,
                            max: max_torque_b,
                            rate_per_s: rate_limit,
                        },
                    ),
                };
                self.limited_setpoint_n = f64::NAN;
                (u, f64::NAN)
            }
            None => {
                let requested_n = stop_tension_n.unwrap_or(setpoint.tension_n);
                let wanted = if requested_n.is_finite() {
                    requested_n.clamp(lim.tension_min_n, lim.tension_max_n)
                } else {
                    lim.tension_min_n
                };
                if self.active != Loop::Tension || !self.limited_setpoint_n.is_finite() {
                    // Start the set-point ramp from where the tether is, and continue the
                    // torque the previous loop was giving.
                    self.limited_setpoint_n = m
                        .outer_tension_n
                        .clamp(lim.tension_min_n, lim.tension_max_n);
                    let previous = match self.active {
                        Loop::Speed => self.speed.last_output(),
                        _ => (self.limited_setpoint_n - inner_sp) * rig.drum_radius_m,
                    };
                    // The same feed-forward as the update below, damping included, so a
                    // moving drum does not see a step in torque at the hand-over.
                    let ff = (self.limited_setpoint_n - inner_sp) * rig.drum_radius_m
                        - g.tension.drum_damping_nm_s_per_m * reel_in_speed;
                    self.tension
                        .preload(previous, ff, self.limited_setpoint_n, m.outer_tension_n);
                    self.active = Loop::Tension;
                }
                let step = g.tension.setpoint_rate_limit_n_per_s * dt_s;
                self.limited_setpoint_n = wanted.clamp(
                    self.limited_setpoint_n - step,
                    self.limited_setpoint_n + step,
                );
                let sp = self.limited_setpoint_n;
                let ff = (sp - inner_sp) * rig.drum_radius_m
                    - g.tension.drum_damping_nm_s_per_m * reel_in_speed;
                // Speed governor: the tension loop may not drive the tether faster than the
                // rig's speed limit either way.
                let kv = g.speed.kp_nm_s_per_m;
                let gov_max = load_ff + kv * (lim.max_speed_m_s - reel_in_speed);
                let gov_min = load_ff + kv * (-lim.max_speed_m_s - reel_in_speed);
                let max = gov_max.clamp(-max_torque_b, max_torque_b);
                let min = gov_min.clamp(-max_torque_b, max_torque_b).min(max);
                let relay_torque = match self.relay.as_mut() {
                    Some(relay)
                        if stop_tension_n.is_none() && relay.spec.on == RelayLoop::Tension =>
                    {
                        let e = sp - m.outer_tension_n;
                        relay.torque(e, (sp, m.outer_tension_n), ff, (min, max))
                    }
                    _ => None,
                };
                if self.relay.is_some_and(|r| r.aborted()) {
                    // The excursion was exceeded: the reel's safe state from this step on.
                    self.active = Loop::Off;
                    let mut outputs = Outputs::safe(watchdog_ms);
                    outputs.brake = true;
                    return StepResult {
                        outputs,
                        measurements,
                        tension_setpoint_n: f64::NAN,
                        torque_nm: [0.0, 0.0],
                        event,
                        inputs: *inputs,
                    };
                }
                let u = match relay_torque {
                    Some(u) => {
                        // The PID follows on the feed-forward, to resume without a jump.
                        self.tension.preload(ff, ff, sp, m.outer_tension_n);
                        u
                    }
                    None => self.tension.update(
                        sp,
                        m.outer_tension_n,
                        ff,
                        dt_s,
                        OutputLimits {
                            min,
                            max,
                            rate_per_s: rate_limit,
                        },
                    ),
                };
                (u, sp)
            }
        };

        // Motor A: inner tension, never below the rig's minimum. Besides holding the tension
        // it must give the spool the tether acceleration the drum is about to give, or the
        // path between them loosens: the drum's accelerating torque (its command less the
        // tension load) scaled by the spool-to-drum inertia ratio.
        let drum_accel_m_s2 = (torque_b - load_ff) * rig.drum_radius_m / rig.motor_b.inertia_kg_m2;
        let spool_accel_nm = rig.motor_a.inertia_kg_m2 / m.spool_radius_m * drum_accel_m_s2;
        let inner_ff = inner_sp * m.spool_radius_m
            + g.inner.rate_feedforward_nm_s_per_m * reel_in_speed
            + g.inner.drum_acceleration_feedforward_ratio * spool_accel_nm;
        if was_off {
            self.inner
                .preload(inner_ff, inner_ff, inner_sp, m.inner_tension_n);
        }
        let torque_a = self.inner.update(
            inner_sp,
            m.inner_tension_n,
            inner_ff,
            dt_s,
            OutputLimits {
                min: -max_torque_a,
                max: max_torque_a,
                rate_per_s: f64::INFINITY,
            },
        );

        let current_a = torque_a / rig.motor_a.torque_constant_nm_per_a;
        let current_b = torque_b / rig.motor_b.torque_constant_nm_per_a;
        StepResult {
            outputs: Outputs {
                command_ma: [
                    registers::amps_to_ma(current_a),
                    registers::amps_to_ma(current_b),
                ],
                enable: ENABLE_A | ENABLE_B,
                brake: false,
                watchdog_ms,
            },
            measurements,
            tension_setpoint_n: tension_sp,
            torque_nm: [torque_a, torque_b],
            event,
            inputs: *inputs,
        }
    }
}
