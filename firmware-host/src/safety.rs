//! The safety state machine (docs/safety.md has the diagram and every trigger's threshold).
//!
//! Boot (valves low) -> Standby once the sensors speak -> Armed on the operator's arm, when
//! the arm check passes -> Running at the start instant. A fault while Running goes to
//! SafeHold (valves closed, reel braked), except a predicted floor-edge contact with a
//! healthy estimate, which goes to Braking first: the thrusters bring the body to rest, then
//! SafeHold. Closing the valves alone would let an air-bearing body drift on into the wall.
//! The operator may re-arm from SafeHold once the cause has cleared. Abort (the operator's,
//! a valve fault, a non-finite number, the program's shutdown) latches until restart.

use crate::cycle::Estimate;
use crate::detail::Detail;
use crate::reel_faults;
use rig_api::Timestamp;
use serde::Serialize;
use testbed_config::{Gains, Rig};

/// The flight software's safety state.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum Mode {
    /// Valves low, waiting for the first gyro sample and the first fix.
    Boot,
    /// Sensors live, valves closed; the operator may arm.
    Standby,
    /// The arm check passed and the operator armed; valves closed until the start instant.
    Armed,
    /// The profile (or reference) is flying.
    Running,
    /// A floor-edge contact is predicted: the thrusters bring the body to rest.
    Braking,
    /// Valves closed, reel braked; the operator may re-arm once the cause has cleared.
    SafeHold,
    /// Valves closed, reel braked; latched until the program restarts.
    Abort,
}

impl Mode {
    /// Whether the thrusters fly in this state.
    pub fn flies(self) -> bool {
        matches!(self, Mode::Running | Mode::Braking)
    }

    /// Whether this is one of the two stopped states a fault leads to.
    pub fn is_stopped(self) -> bool {
        matches!(self, Mode::SafeHold | Mode::Abort)
    }

    /// The state's code on the ground link (`ground_link::command::SafetyState`).
    pub fn code(self) -> u8 {
        match self {
            Mode::Boot => 0,
            Mode::Standby => 1,
            Mode::Armed => 2,
            Mode::Running => 3,
            Mode::Braking => 4,
            Mode::SafeHold => 5,
            Mode::Abort => 6,
        }
    }

    /// The state of a code, as a peer's heartbeat carries it.
    pub fn from_code(code: u8) -> Option<Mode> {
        Some(match code {
            0 => Mode::Boot,
            1 => Mode::Standby,
            2 => Mode::Armed,
            3 => Mode::Running,
            4 => Mode::Braking,
            5 => Mode::SafeHold,
            6 => Mode::Abort,
            _ => return None,
        })
    }
}

/// Why the software left Running (or refused to go on).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum SafeReason {
    /// No accepted camera fix newer than `safety.fix_timeout_ms`.
    StaleFix,
    /// No gyro sample newer than `safety.gyro_timeout_ms` (silent, or frozen and dropped by
    /// the driver).
    StaleGyro,
    /// A floor-edge contact is predicted (or the body is inside the keep-out band).
    NearFloorEdge,
    /// A non-finite number reached the estimator, controllers or allocation.
    NonFinite,
    /// The valve bank reported an error.
    ValveFault,
    /// The program was told to stop (shutdown, signal, error at the edge of the program).
    Shutdown,
    /// Formation mode: no reel measurement newer than the reel timeout, or the reel reports
    /// its link down.
    ReelLost,
    /// Formation mode: the reel reports a fault bit (its controller's, or its watchdog's).
    ReelFault,
    /// Formation mode: the outer tension stayed outside `safety.tension_low_n` ..
    /// `safety.tension_high_n` for longer than `safety.tension_grace_ms`.
    TensionOutOfLimits,
    /// No control cycle ran for longer than `safety.loop_stall_ms` (the program was stopped,
    /// held or starved); what it planned before the gap is not flown.
    LoopStalled,
    /// `safety.overrun_streak` cycles in a row overran their deadline.
    OverrunStreak,
    /// Running: no ground-station HEARTBEAT for `safety.ground_heartbeat_timeout_ms`.
    GroundLinkLost,
    /// The estimated air left fell below `safety.air_reserve_fraction`.
    AirLow,
    /// The operator held.
    OperatorHold,
    /// The operator aborted.
    OperatorAbort,
    /// Formation mode: another simulator of the formation stopped or fell silent.
    PeerStopped,
    /// Braking found no rest within `safety.braking_timeout_ms`.
    BrakingTimeout,
    /// A relay auto-tuning experiment left its allowed excursion (configs/autotune.toml).
    TuningExcursion,
}

impl SafeReason {
    /// A short explanation for logs and STATUSTEXT.
    pub fn describe(self) -> &'static str {
        match self {
            SafeReason::StaleFix => "no fresh camera fix within the fix timeout",
            SafeReason::StaleGyro => "no fresh gyro sample within the gyro timeout",
            SafeReason::NearFloorEdge => "floor-edge contact predicted",
            SafeReason::NonFinite => "a non-finite number in the sensor data or the control path",
            SafeReason::ValveFault => "the valve bank reported an error",
            SafeReason::Shutdown => "shutdown requested",
            SafeReason::ReelLost => "no fresh reel measurement, or the reel's link is down",
            SafeReason::ReelFault => "the reel reports a fault",
            SafeReason::TensionOutOfLimits => "tether tension outside its limits",
            SafeReason::LoopStalled => "no control cycle within safety.loop_stall_ms",
            SafeReason::OverrunStreak => "a streak of cycle overruns",
            SafeReason::GroundLinkLost => "no ground-station heartbeat",
            SafeReason::AirLow => "air below the reserve",
            SafeReason::OperatorHold => "operator hold",
            SafeReason::OperatorAbort => "operator abort",
            SafeReason::PeerStopped => "another simulator of the formation stopped",
            SafeReason::BrakingTimeout => "braking found no rest in time",
            SafeReason::TuningExcursion => "a tuning experiment left its allowed excursion",
        }
    }

    /// The reason's code on the ground link (HEARTBEAT custom mode, COMMAND_ACK), 1-based.
    pub fn code(self) -> u16 {
        self as u16 + 1
    }

    /// Whether the fault latches Abort rather than SafeHold.
    fn aborts(self) -> bool {
        matches!(
            self,
            SafeReason::NonFinite
                | SafeReason::ValveFault
                | SafeReason::Shutdown
                | SafeReason::OperatorAbort
        )
    }
}

/// Why an operator command was refused (the COMMAND_ACK's denial reason).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum Refusal {
    /// The sensors are not live yet (Boot).
    NotReady,
    /// Aborted: only a restart clears it.
    Aborted,
    /// The arm check failed now: the named check.
    CheckFailed(SafeReason),
    /// The command does not apply in this state (start while not armed, disarm while
    /// running).
    WrongState,
    /// A start for another run is already pending or flying.
    OtherRun,
    /// A formation simulator arms only when every peer is heard and none has aborted.
    PeersNotReady,
}

impl Refusal {
    /// A short explanation.
    pub fn describe(self) -> &'static str {
        match self {
            Refusal::NotReady => "sensors not live yet",
            Refusal::Aborted => "aborted: restart the program",
            Refusal::CheckFailed(r) => r.describe(),
            Refusal::WrongState => "not possible in this state",
            Refusal::OtherRun => "another run is pending or flying",
            Refusal::PeersNotReady => "a peer is silent or aborted",
        }
    }

    /// The denial's code on the ground link: 100 + state refusals, or the failed check's
    /// reason code.
    pub fn code(self) -> u16 {
        match self {
            Refusal::NotReady => 101,
            Refusal::Aborted => 102,
            Refusal::CheckFailed(r) => r.code(),
            Refusal::WrongState => 103,
            Refusal::OtherRun => 104,
            Refusal::PeersNotReady => 105,
        }
    }
}

/// What the operator asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Command {
    /// Standby or SafeHold -> Armed, when the arm check passes.
    Arm,
    /// Armed (or SafeHold) -> Standby.
    Disarm,
    /// Armed -> Running at `at` (on-board clock), on the first cycle at or after it.
    Start {
        /// The start instant on the on-board clock.
        at: Timestamp,
        /// The run's id, for every log of the flight.
        run_id: u32,
    },
    /// Armed, Running or Braking -> SafeHold.
    Hold,
    /// Anything -> Abort.
    Abort,
}

/// The limits the monitor checks, from the rig file and gains.
#[derive(Clone, Debug, PartialEq)]
pub struct SafetyLimits {
    fix_timeout_ns: u64,
    gyro_timeout_ns: u64,
    reel_timeout_ns: u64,
    x_range_m: (f64, f64),
    y_range_m: (f64, f64),
    braking_decel_m_s2: f64,
    braking_margin_m: f64,
    braking_rest_speed_m_s: f64,
    braking_timeout_ns: u64,
    brake_fix_age_ns: u64,
    overrun_streak: u32,
    late_cycle_ns: u64,
    ground_heartbeat_timeout_ns: u64,
    air_reserve_fraction: f64,
    tension_range_n: (f64, f64),
    tension_grace_ns: u64,
    peer_timeout_ns: u64,
}

fn ms_to_ns(ms: f64) -> u64 {
    (ms * 1e6).round().max(0.0) as u64
}

impl SafetyLimits {
    /// From the rig's safety section, floor and body size, and the position controller's
    /// force limit (the braking capability).
    pub fn from_rig(rig: &Rig, gains: &Gains) -> Self {
        let s = &rig.safety;
        let keep_out = rig.body.half_size_m + s.edge_margin_m;
        // Position control owns every other cycle, so the mean deceleration is half the
        // force limit's, derated by `braking_authority_fraction` for valve spread and tilt.
        let braking_decel_m_s2 =
            gains.position.max_force_n / rig.body.mass_kg * 0.5 * s.braking_authority_fraction;
        SafetyLimits {
            fix_timeout_ns: ms_to_ns(s.fix_timeout_ms),
            gyro_timeout_ns: ms_to_ns(s.gyro_timeout_ms),
            reel_timeout_ns: ms_to_ns(s.reel_timeout_ms),
            x_range_m: (keep_out, rig.floor.length_x_m - keep_out),
            y_range_m: (keep_out, rig.floor.width_y_m - keep_out),
            braking_decel_m_s2,
            braking_margin_m: s.braking_margin_m,
            braking_rest_speed_m_s: s.braking_rest_speed_m_s,
            braking_timeout_ns: ms_to_ns(s.braking_timeout_ms),
            brake_fix_age_ns: ms_to_ns(s.brake_fix_age_ms),
            overrun_streak: s.overrun_streak,
            late_cycle_ns: ms_to_ns(s.late_cycle_ms),
            ground_heartbeat_timeout_ns: ms_to_ns(s.ground_heartbeat_timeout_ms),
            air_reserve_fraction: s.air_reserve_fraction,
            tension_range_n: (s.tension_low_n, s.tension_high_n),
            tension_grace_ns: ms_to_ns(s.tension_grace_ms),
            peer_timeout_ns: ms_to_ns(s.peer_timeout_ms),
        }
    }

    /// The oldest reel measurement formation mode flies on, ns (`safety.reel_timeout_ms`).
    pub fn reel_timeout_ns(&self) -> u64 {
        self.reel_timeout_ns
    }

    /// The mean deceleration braking is planned with, m/s^2.
    pub fn braking_decel_m_s2(&self) -> f64 {
        self.braking_decel_m_s2
    }

    /// Braking ends (SafeHold) below this speed, m/s.
    pub fn braking_rest_speed_m_s(&self) -> f64 {
        self.braking_rest_speed_m_s
    }

    /// Whether the body, moving as estimated and braking at the planned deceleration, would
    /// stop past a keep-out line (half the body plus `safety.edge_margin_m` from an edge),
    /// with `safety.braking_margin_m` to spare: v |v| / 2 a per axis, not the present
    /// position alone.
    pub fn contact_predicted(&self, e: &Estimate) -> bool {
        let a = self.braking_decel_m_s2.max(1e-9);
        let stop = |p: f64, v: f64| p + v * v.abs() / (2.0 * a);
        let m = self.braking_margin_m;
        // At rest or moving toward an edge; moving away from a band the body is in is no
        // new contact.
        let hits = |p: f64, v: f64, (lo, hi): (f64, f64)| {
            let s = stop(p, v);
            (s > hi - m && v >= 0.0) || (s < lo + m && v <= 0.0)
        };
        hits(e.x_m, e.vx_m_s, self.x_range_m) || hits(e.y_m, e.vy_m_s, self.y_range_m)
    }
}

/// The reel as the monitor sees it (formation runs).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ReelInputs {
    /// Measurement time of the newest reel measurement, if any.
    pub last: Option<Timestamp>,
    /// Its fault bits.
    pub faults: u16,
    /// Its outer tension, N.
    pub outer_tension_n: f64,
}

/// Another simulator of the formation, as its heartbeats tell.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PeerView {
    /// Its simulator id.
    pub id: u8,
    /// Its state, from its newest heartbeat.
    pub mode: Option<Mode>,
    /// When that heartbeat was received, on-board clock.
    pub last: Option<Timestamp>,
}

/// A change of state, for the event log.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Transition {
    /// The state before.
    pub from: Mode,
    /// The state after.
    pub to: Mode,
    /// Why, for a change to Braking, SafeHold or Abort.
    pub reason: Option<SafeReason>,
    /// The check that tripped, or the reason given.
    pub detail: Detail,
}

/// State changes buffered between two drains (a cycle makes at most four: Boot, Standby,
/// Armed, Running; a trip adds two).
const MAX_TRANSITIONS: usize = 8;

/// The inputs the monitor judges each cycle.
#[derive(Clone, Copy, Debug)]
pub struct SafetyInputs<'a> {
    /// The cycle time.
    pub now: Timestamp,
    /// Capture time of the newest accepted fix.
    pub last_fix: Option<Timestamp>,
    /// Receive time of the newest gyro sample.
    pub last_gyro: Option<Timestamp>,
    /// The estimate at `now`, once there is one.
    pub estimate: Option<&'a Estimate>,
    /// The reel, in formation mode; `None` without one.
    pub reel: Option<ReelInputs>,
    /// Whether this cycle overran its deadline.
    pub overrun: bool,
    /// How late after its deadline this cycle woke, ns.
    pub wake_late_ns: u64,
    /// The newest ground-station heartbeat, where the program listens for one; `None`
    /// switches the check off (the lockstep simulator).
    pub ground_heartbeat: Option<Option<Timestamp>>,
    /// Estimated fraction of the tank's air left.
    pub air_left_fraction: f64,
    /// The other simulators of a formation (empty otherwise, or when not watched).
    pub peers: &'a [PeerView],
}

/// How the software starts flying.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum StartPolicy {
    /// Only the operator arms and starts (the on-board program on the rig).
    #[default]
    Operator,
    /// Arm and start by itself at the on-board epoch, as soon as the sensors are live: the
    /// lockstep simulator and the launcher's shared start instant. Profile time is on-board
    /// time.
    AtEpoch,
}

/// The state machine.
#[derive(Clone, Debug)]
pub struct SafetyMonitor {
    limits: SafetyLimits,
    policy: StartPolicy,
    mode: Mode,
    reason: Option<SafeReason>,
    running_since: Option<Timestamp>,
    /// The cycle the current run entered Running: the grace of the checks that need a
    /// first message (reel, ground heartbeat, peers) counts from it.
    running_entered: Option<Timestamp>,
    braking_since: Option<Timestamp>,
    pending_start: Option<(Timestamp, u32)>,
    run_id: u32,
    overruns_in_a_row: u32,
    tension_bad_since: Option<Timestamp>,
    transitions: [Option<Transition>; MAX_TRANSITIONS],
    transitions_dropped: u32,
    /// The latest cycle time seen, for command checks between cycles.
    last_now: Timestamp,
}

impl SafetyMonitor {
    /// Start in Boot.
    pub fn new(limits: SafetyLimits, policy: StartPolicy) -> Self {
        SafetyMonitor {
            limits,
            policy,
            mode: Mode::Boot,
            reason: None,
            running_since: None,
            running_entered: None,
            braking_since: None,
            pending_start: None,
            run_id: 0,
            overruns_in_a_row: 0,
            tension_bad_since: None,
            transitions: [None; MAX_TRANSITIONS],
            transitions_dropped: 0,
            last_now: Timestamp::ZERO,
        }
    }

    /// New thresholds from the next check on (a live parameter set); the state, its reason
    /// and the running timers carry over.
    pub fn set_limits(&mut self, limits: SafetyLimits) {
        self.limits = limits;
    }

    /// The limits.
    pub fn limits(&self) -> &SafetyLimits {
        &self.limits
    }

    /// Hand over the state changes since the last call, oldest first.
    pub fn drain_transitions(&mut self, mut f: impl FnMut(&Transition)) {
        for slot in &mut self.transitions {
            if let Some(t) = slot.take() {
                f(&t);
            }
        }
    }

    fn change_mode(&mut self, to: Mode, reason: Option<SafeReason>, detail: &str) {
        let t = Transition {
            from: self.mode,
            to,
            reason,
            detail: Detail::new(detail),
        };
        match self.transitions.iter_mut().find(|s| s.is_none()) {
            Some(slot) => *slot = Some(t),
            None => self.transitions_dropped = self.transitions_dropped.saturating_add(1),
        }
        self.mode = to;
    }

    /// The current state.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Why the software left Running, while Braking, SafeHold or Abort.
    pub fn reason(&self) -> Option<SafeReason> {
        self.reason
    }

    /// The id of the run flying or last flown (0 before the first start).
    pub fn run_id(&self) -> u32 {
        self.run_id
    }

    /// When the current run's profile time zero is, on the on-board clock.
    pub fn running_since(&self) -> Option<Timestamp> {
        self.running_since
    }

    /// Stop now: Abort for the reasons that latch, SafeHold for the others. The first
    /// reason is kept until a re-arm; nothing leaves Abort.
    pub fn trip(&mut self, reason: SafeReason, detail: &str) {
        let to = if reason.aborts() {
            Mode::Abort
        } else {
            Mode::SafeHold
        };
        match (self.mode, to) {
            (Mode::Abort, _) | (Mode::SafeHold, Mode::SafeHold) => {}
            _ => {
                if self.mode != Mode::SafeHold || self.reason.is_none() {
                    self.reason = Some(reason);
                }
                if to == Mode::Abort {
                    self.reason = Some(reason);
                }
                self.pending_start = None;
                self.braking_since = None;
                self.change_mode(to, Some(reason), detail);
            }
        }
    }

    fn brake(&mut self, now: Timestamp, detail: &str) {
        self.reason = Some(SafeReason::NearFloorEdge);
        self.braking_since = Some(now);
        self.change_mode(Mode::Braking, Some(SafeReason::NearFloorEdge), detail);
    }

    /// Apply an operator command. Every command is idempotent: asking for the state the
    /// software is already in (or heading to) is accepted and changes nothing.
    pub fn command(&mut self, command: Command, inputs: &SafetyInputs<'_>) -> Result<(), Refusal> {
        match command {
            Command::Abort => {
                self.trip(SafeReason::OperatorAbort, "operator abort");
                Ok(())
            }
            Command::Hold => match self.mode {
                Mode::Armed | Mode::Running | Mode::Braking => {
                    self.trip(SafeReason::OperatorHold, "operator hold");
                    Ok(())
                }
                Mode::Boot | Mode::Standby | Mode::SafeHold | Mode::Abort => Ok(()),
            },
            Command::Arm => match self.mode {
                Mode::Boot => Err(Refusal::NotReady),
                Mode::Abort => Err(Refusal::Aborted),
                Mode::Armed | Mode::Running | Mode::Braking => Ok(()),
                Mode::Standby | Mode::SafeHold => {
                    if let Some(failed) = self.arm_check(inputs) {
                        return Err(Refusal::CheckFailed(failed));
                    }
                    if !self.peers_armable(inputs) {
                        return Err(Refusal::PeersNotReady);
                    }
                    let detail = if self.mode == Mode::SafeHold {
                        "re-armed by the operator; the cause has cleared"
                    } else {
                        "armed by the operator"
                    };
                    self.reason = None;
                    self.overruns_in_a_row = 0;
                    self.tension_bad_since = None;
                    self.change_mode(Mode::Armed, None, detail);
                    Ok(())
                }
            },
            Command::Disarm => match self.mode {
                Mode::Standby | Mode::Boot => Ok(()),
                Mode::Armed | Mode::SafeHold => {
                    self.pending_start = None;
                    self.change_mode(Mode::Standby, None, "disarmed by the operator");
                    Ok(())
                }
                Mode::Running | Mode::Braking => Err(Refusal::WrongState),
                Mode::Abort => Err(Refusal::Aborted),
            },
            Command::Start { at, run_id } => match self.mode {
                Mode::Armed => match self.pending_start {
                    Some((_, pending)) if pending != run_id => Err(Refusal::OtherRun),
                    _ => {
                        self.pending_start = Some((at, run_id));
                        Ok(())
                    }
                },
                Mode::Running | Mode::Braking if self.run_id == run_id => Ok(()),
                Mode::Running | Mode::Braking => Err(Refusal::OtherRun),
                Mode::Abort => Err(Refusal::Aborted),
                Mode::Boot | Mode::Standby | Mode::SafeHold => Err(Refusal::WrongState),
            },
        }
    }

    /// The first check that fails now, for arming: everything a Running cycle checks except
    /// the ground heartbeat (the operator is talking to us), with the body at rest.
    fn arm_check(&self, inputs: &SafetyInputs<'_>) -> Option<SafeReason> {
        if let Some((reason, _)) = self.health(inputs, false) {
            return Some(reason);
        }
        let estimate = inputs.estimate?;
        if self.limits.contact_predicted(estimate) {
            return Some(SafeReason::NearFloorEdge);
        }
        None
    }

    fn peers_armable(&self, inputs: &SafetyInputs<'_>) -> bool {
        inputs.peers.iter().all(|p| {
            let heard = p.last.is_some_and(|t| {
                inputs.now.saturating_since(t).as_nanos() as u64 <= self.limits.peer_timeout_ns
            });
            heard && p.mode != Some(Mode::Abort)
        })
    }

    /// The first failed health check: (reason, detail). `running` adds the checks that only
    /// apply in flight (ground heartbeat, overruns, peers).
    fn health(
        &self,
        inputs: &SafetyInputs<'_>,
        running: bool,
    ) -> Option<(SafeReason, &'static str)> {
        let age_ns = |t: Option<Timestamp>| {
            t.map_or(u64::MAX, |t| {
                inputs.now.saturating_since(t).as_nanos() as u64
            })
        };
        let l = &self.limits;
        if age_ns(inputs.last_fix) > l.fix_timeout_ns {
            return Some((
                SafeReason::StaleFix,
                "newest accepted fix is older than safety.fix_timeout_ms",
            ));
        }
        if age_ns(inputs.last_gyro) > l.gyro_timeout_ns {
            return Some((
                SafeReason::StaleGyro,
                "newest gyro sample is older than safety.gyro_timeout_ms",
            ));
        }
        let Some(estimate) = inputs.estimate else {
            return Some((SafeReason::StaleFix, "no estimate"));
        };
        if !estimate.is_finite() {
            return Some((SafeReason::NonFinite, "estimate is not finite"));
        }
        if let Some(reel) = inputs.reel {
            // A measurement older than the limit counts as none; with none yet, the time
            // since the run started counts.
            let fresh = reel.last.filter(|t| age_ns(Some(*t)) <= l.reel_timeout_ns);
            let silent_since = reel.last.or(self.running_entered);
            if fresh.is_none() && (!running || age_ns(silent_since) > l.reel_timeout_ns) {
                return Some((
                    SafeReason::ReelLost,
                    "no reel measurement newer than safety.reel_timeout_ms",
                ));
            }
            if fresh.is_some() && reel.faults & reel_faults::LINK_DOWN != 0 {
                return Some((SafeReason::ReelLost, "the reel reports LINK_DOWN"));
            }
            if fresh.is_some() && reel.faults & (reel_faults::WATCHDOG_TRIPPED | 0x0FFF) != 0 {
                return Some((
                    SafeReason::ReelFault,
                    "the reel reports a controller or watchdog fault bit",
                ));
            }
        }
        if inputs.air_left_fraction < l.air_reserve_fraction {
            return Some((
                SafeReason::AirLow,
                "estimated air left below safety.air_reserve_fraction",
            ));
        }
        if !running {
            return None;
        }
        if self.overruns_in_a_row >= l.overrun_streak {
            return Some((
                SafeReason::OverrunStreak,
                "safety.overrun_streak cycles in a row overran",
            ));
        }
        if let Some(heartbeat) = inputs.ground_heartbeat {
            let since = heartbeat.or(self.running_entered);
            if age_ns(since) > l.ground_heartbeat_timeout_ns {
                return Some((
                    SafeReason::GroundLinkLost,
                    "no ground-station HEARTBEAT within safety.ground_heartbeat_timeout_ms",
                ));
            }
        }
        if let Some(since) = self.tension_bad_since {
            if age_ns(Some(since)) > l.tension_grace_ns {
                return Some((
                    SafeReason::TensionOutOfLimits,
                    "outer tension outside safety.tension_low_n..tension_high_n",
                ));
            }
        }
        for peer in inputs.peers {
            let silent = age_ns(peer.last.or(self.running_entered)) > l.peer_timeout_ns;
            if silent {
                return Some((
                    SafeReason::PeerStopped,
                    "a peer's HEARTBEAT is older than safety.peer_timeout_ms",
                ));
            }
            if peer
                .mode
                .is_some_and(|m| m.is_stopped() || m == Mode::Braking)
            {
                return Some((
                    SafeReason::PeerStopped,
                    "a peer is braking, in SafeHold or aborted",
                ));
            }
        }
        None
    }

    /// Judge one cycle and return the state to fly in.
    pub fn check(&mut self, inputs: &SafetyInputs<'_>) -> Mode {
        self.last_now = inputs.now;
        let late = inputs.wake_late_ns > self.limits.late_cycle_ns;
        self.overruns_in_a_row = if inputs.overrun || late {
            self.overruns_in_a_row.saturating_add(1)
        } else {
            0
        };
        if let Some(reel) = inputs.reel.filter(|r| r.last.is_some()) {
            let (lo, hi) = self.limits.tension_range_n;
            let bad = !(lo..=hi).contains(&reel.outer_tension_n);
            self.tension_bad_since = match (bad, self.tension_bad_since) {
                (true, None) => Some(inputs.now),
                (true, since) => since,
                (false, _) => None,
            };
        }
        if self.mode == Mode::Boot && inputs.last_gyro.is_some() && inputs.estimate.is_some() {
            self.change_mode(Mode::Standby, None, "first gyro sample and fix received");
            if self.policy == StartPolicy::AtEpoch {
                self.change_mode(Mode::Armed, None, "armed at start-up (start at the epoch)");
                self.pending_start = Some((Timestamp::ZERO, 0));
            }
        }
        if self.mode == Mode::Armed {
            // An operator's arm passed the arm check; staying armed needs it to keep passing.
            // Arming at the epoch starts at once and is judged as a run from its start.
            if self.policy == StartPolicy::Operator {
                if let Some((reason, detail)) = self.health(inputs, false) {
                    self.trip(reason, detail);
                    return self.mode;
                }
            }
            if let Some((at, run_id)) = self.pending_start {
                if inputs.now >= at {
                    self.pending_start = None;
                    self.run_id = run_id;
                    // Profile time zero: the start instant itself at the epoch policy (the
                    // first cycle flies the profile one cycle in, as it always has), else
                    // the first cycle on the grid at or after it.
                    self.running_since = Some(if self.policy == StartPolicy::AtEpoch {
                        at
                    } else {
                        inputs.now
                    });
                    self.running_entered = Some(inputs.now);
                    self.change_mode(Mode::Running, None, "start instant reached");
                }
            }
        }
        match self.mode {
            Mode::Running => self.check_running(inputs),
            Mode::Braking => self.check_braking(inputs),
            _ => {}
        }
        self.mode
    }

    fn check_running(&mut self, inputs: &SafetyInputs<'_>) {
        if let Some((reason, detail)) = self.health(inputs, true) {
            self.trip(reason, detail);
            return;
        }
        let Some(estimate) = inputs.estimate else {
            return;
        };
        if self.limits.contact_predicted(estimate) {
            let fix_age = inputs.last_fix.map_or(u64::MAX, |t| {
                inputs.now.saturating_since(t).as_nanos() as u64
            });
            if fix_age <= self.limits.brake_fix_age_ns {
                self.brake(
                    inputs.now,
                    "stopping distance v^2/2a + safety.braking_margin_m reaches a keep-out line",
                );
            } else {
                self.trip(
                    SafeReason::NearFloorEdge,
                    "floor-edge contact predicted with no fix fresh enough to brake on",
                );
            }
        }
    }

    fn check_braking(&mut self, inputs: &SafetyInputs<'_>) {
        // Any other fault ends braking with the valves closed.
        if let Some((reason, detail)) = self.health(inputs, false) {
            self.trip(reason, detail);
            return;
        }
        let Some(estimate) = inputs.estimate else {
            return;
        };
        let fix_age = inputs.last_fix.map_or(u64::MAX, |t| {
            inputs.now.saturating_since(t).as_nanos() as u64
        });
        let speed = estimate.vx_m_s.hypot(estimate.vy_m_s);
        let braking_for = self
            .braking_since
            .map_or(0, |t| inputs.now.saturating_since(t).as_nanos() as u64);
        if fix_age > self.limits.brake_fix_age_ns {
            self.force_hold(
                SafeReason::NearFloorEdge,
                "braking lost its fresh fix; valves closed",
            );
        } else if speed < self.limits.braking_rest_speed_m_s {
            self.force_hold(SafeReason::NearFloorEdge, "at rest short of the floor edge");
        } else if braking_for > self.limits.braking_timeout_ns {
            self.force_hold(
                SafeReason::BrakingTimeout,
                "no rest within safety.braking_timeout_ms",
            );
        }
    }

    /// Braking -> SafeHold with a reason of its own (braking keeps NearFloorEdge until then).
    fn force_hold(&mut self, reason: SafeReason, detail: &str) {
        self.reason = Some(reason);
        self.braking_since = None;
        self.change_mode(Mode::SafeHold, Some(reason), detail);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> SafetyLimits {
        let (rig, _) = testbed_config::load_rig(&crate_config("rig.toml")).expect("rig");
        let (gains, _) = testbed_config::load_gains(&crate_config("gains.toml")).expect("gains");
        SafetyLimits::from_rig(&rig, &gains)
    }

    fn crate_config(name: &str) -> std::path::PathBuf {
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../configs")
            .join(name)
    }

    fn at(x: f64, y: f64, vx: f64, vy: f64) -> Estimate {
        Estimate {
            x_m: x,
            y_m: y,
            vx_m_s: vx,
            vy_m_s: vy,
            ..Estimate::default()
        }
    }

    #[test]
    fn contact_is_predicted_from_speed_not_position_alone() {
        let l = limits();
        let a = l.braking_decel_m_s2();
        // Floor 5 m long: the keep-out line is at 5 - 0.35 m; 0.2 m/s needs v^2/2a to stop.
        let stop_m = 0.2 * 0.2 / (2.0 * a);
        let line = 5.0 - 0.35 - l.braking_margin_m;
        assert!(!l.contact_predicted(&at(line - stop_m - 0.01, 1.5, 0.2, 0.0)));
        assert!(l.contact_predicted(&at(line - stop_m + 0.01, 1.5, 0.2, 0.0)));
        // The same place at rest, or moving away, is no contact.
        assert!(!l.contact_predicted(&at(line - stop_m + 0.01, 1.5, 0.0, 0.0)));
        assert!(!l.contact_predicted(&at(line - stop_m + 0.01, 1.5, -0.2, 0.0)));
        // Inside the band, moving away from the edge, is not a new contact either.
        assert!(!l.contact_predicted(&at(line + 0.02, 1.5, -0.05, 0.0)));
        assert!(l.contact_predicted(&at(line + 0.02, 1.5, 0.0, 0.0)));
    }

    fn inputs<'a>(now_s: f64, e: &'a Estimate) -> SafetyInputs<'a> {
        let now = Timestamp::from_secs_f64(now_s);
        SafetyInputs {
            now,
            last_fix: Some(now),
            last_gyro: Some(now),
            estimate: Some(e),
            reel: None,
            overrun: false,
            wake_late_ns: 0,
            ground_heartbeat: None,
            air_left_fraction: 1.0,
            peers: &[],
        }
    }

    #[test]
    fn the_operator_arms_starts_holds_and_re_arms() {
        let mut m = SafetyMonitor::new(limits(), StartPolicy::Operator);
        let e = at(2.5, 1.5, 0.0, 0.0);
        assert_eq!(
            m.command(Command::Arm, &inputs(0.0, &e)),
            Err(Refusal::NotReady)
        );
        assert_eq!(m.check(&inputs(0.06, &e)), Mode::Standby);
        let start = Command::Start {
            at: Timestamp::from_secs_f64(1.0),
            run_id: 7,
        };
        assert_eq!(
            m.command(start, &inputs(0.06, &e)),
            Err(Refusal::WrongState)
        );
        assert_eq!(m.command(Command::Arm, &inputs(0.06, &e)), Ok(()));
        assert_eq!(
            m.command(Command::Arm, &inputs(0.06, &e)),
            Ok(()),
            "idempotent"
        );
        assert_eq!(m.command(start, &inputs(0.1, &e)), Ok(()));
        assert_eq!(m.command(start, &inputs(0.1, &e)), Ok(()), "idempotent");
        let other = Command::Start {
            at: Timestamp::from_secs_f64(1.0),
            run_id: 8,
        };
        assert_eq!(m.command(other, &inputs(0.1, &e)), Err(Refusal::OtherRun));
        assert_eq!(
            m.check(&inputs(0.96, &e)),
            Mode::Armed,
            "before the instant"
        );
        assert_eq!(m.check(&inputs(1.02, &e)), Mode::Running);
        assert_eq!(m.run_id(), 7);
        assert_eq!(m.running_since(), Some(Timestamp::from_secs_f64(1.02)));
        assert_eq!(m.command(Command::Hold, &inputs(2.0, &e)), Ok(()));
        assert_eq!(m.mode(), Mode::SafeHold);
        assert_eq!(m.reason(), Some(SafeReason::OperatorHold));
        assert_eq!(m.command(Command::Arm, &inputs(3.0, &e)), Ok(()));
        assert_eq!(m.mode(), Mode::Armed);
        assert_eq!(m.command(Command::Abort, &inputs(3.0, &e)), Ok(()));
        assert_eq!(
            m.command(Command::Arm, &inputs(3.0, &e)),
            Err(Refusal::Aborted)
        );
        assert_eq!(m.mode(), Mode::Abort);
    }

    #[test]
    fn re_arm_is_refused_until_the_cause_has_cleared() {
        let mut m = SafetyMonitor::new(limits(), StartPolicy::AtEpoch);
        let e = at(2.5, 1.5, 0.0, 0.0);
        assert_eq!(m.check(&inputs(0.06, &e)), Mode::Running);
        let mut stale = inputs(1.0, &e);
        stale.last_fix = Some(Timestamp::from_secs_f64(0.5));
        assert_eq!(m.check(&stale), Mode::SafeHold);
        assert_eq!(m.reason(), Some(SafeReason::StaleFix));
        assert_eq!(
            m.command(Command::Arm, &stale),
            Err(Refusal::CheckFailed(SafeReason::StaleFix))
        );
        assert_eq!(m.command(Command::Arm, &inputs(1.1, &e)), Ok(()));
    }

    #[test]
    fn a_predicted_contact_brakes_with_a_fresh_fix_and_closes_the_valves_without() {
        let l = limits();
        let near = at(4.2, 1.5, 0.2, 0.0);
        let mut m = SafetyMonitor::new(l.clone(), StartPolicy::AtEpoch);
        m.check(&inputs(0.06, &near));
        assert_eq!(m.mode(), Mode::Braking);
        let slow = at(4.4, 1.5, 0.001, 0.0);
        assert_eq!(m.check(&inputs(2.0, &slow)), Mode::SafeHold);
        assert_eq!(m.reason(), Some(SafeReason::NearFloorEdge));

        let mut m = SafetyMonitor::new(l, StartPolicy::AtEpoch);
        let mut old_fix = inputs(0.06, &near);
        old_fix.last_fix = Some(Timestamp::from_secs_f64(0.0));
        let mut first = inputs(0.0, &near);
        first.now = Timestamp::from_secs_f64(0.0);
        m.check(&first);
        old_fix.now = Timestamp::from_secs_f64(0.25);
        assert_eq!(m.check(&old_fix), Mode::SafeHold);
    }

    #[test]
    fn a_stopped_or_silent_peer_holds_the_formation() {
        let e = at(2.5, 1.5, 0.0, 0.0);
        let mut m = SafetyMonitor::new(limits(), StartPolicy::AtEpoch);
        let now = Timestamp::from_secs_f64(0.06);
        let mut peers = [
            PeerView {
                id: 2,
                mode: Some(Mode::Running),
                last: Some(now),
            },
            PeerView {
                id: 3,
                mode: Some(Mode::Running),
                last: Some(now),
            },
        ];
        let mut i = inputs(0.06, &e);
        i.peers = &peers;
        assert_eq!(m.check(&i), Mode::Running);
        peers[1].mode = Some(Mode::SafeHold);
        let mut i = inputs(0.12, &e);
        i.peers = &peers;
        assert_eq!(m.check(&i), Mode::SafeHold);
        assert_eq!(m.reason(), Some(SafeReason::PeerStopped));
    }

    #[test]
    fn tension_outside_its_limits_for_the_grace_holds_and_a_reel_fault_bit_holds() {
        let e = at(2.5, 1.5, 0.0, 0.0);
        let l = limits();
        let reel = |now: f64, tension: f64, faults: u16| ReelInputs {
            last: Some(Timestamp::from_secs_f64(now)),
            faults,
            outer_tension_n: tension,
        };
        let mut m = SafetyMonitor::new(l.clone(), StartPolicy::AtEpoch);
        let grace_s = l.tension_grace_ns as f64 * 1e-9;
        let slack = l.tension_range_n.0 * 0.5;
        let mut t = 0.06;
        let mut i = inputs(t, &e);
        i.reel = Some(reel(t, 1.0, 0));
        assert_eq!(m.check(&i), Mode::Running);
        let low_from = t + 0.06;
        while t + 0.06 <= low_from + grace_s {
            t += 0.06;
            let mut i = inputs(t, &e);
            i.reel = Some(reel(t, slack, 0));
            assert_eq!(m.check(&i), Mode::Running, "within the grace at {t}");
        }
        t += 0.06;
        let mut i = inputs(t, &e);
        i.reel = Some(reel(t, slack, 0));
        assert_eq!(m.check(&i), Mode::SafeHold, "one cycle past the grace");
        assert_eq!(m.reason(), Some(SafeReason::TensionOutOfLimits));

        let mut m = SafetyMonitor::new(l, StartPolicy::AtEpoch);
        let mut i = inputs(0.06, &e);
        i.reel = Some(reel(0.06, 1.0, 0));
        m.check(&i);
        let mut i = inputs(0.12, &e);
        i.reel = Some(reel(0.12, 1.0, reel_faults::WATCHDOG_TRIPPED));
        assert_eq!(m.check(&i), Mode::SafeHold);
        assert_eq!(m.reason(), Some(SafeReason::ReelFault));
    }

    #[test]
    fn a_silent_ground_station_holds_a_running_simulator_after_its_timeout() {
        let e = at(2.5, 1.5, 0.0, 0.0);
        let l = limits();
        let timeout_ns = l.ground_heartbeat_timeout_ns;
        let mut m = SafetyMonitor::new(l, StartPolicy::AtEpoch);
        let heard = Timestamp::from_secs_f64(0.06);
        for k in 1u32.. {
            let t = 0.06 * f64::from(k);
            let mut i = inputs(t, &e);
            i.ground_heartbeat = Some(Some(heard));
            let mode = m.check(&i);
            let age_ns = i.now.saturating_since(heard).as_nanos() as u64;
            if age_ns <= timeout_ns {
                assert_eq!(mode, Mode::Running, "at {t}");
            } else {
                assert_eq!(mode, Mode::SafeHold, "at {t}");
                assert_eq!(m.reason(), Some(SafeReason::GroundLinkLost));
                assert!(
                    age_ns <= timeout_ns + 60_000_000,
                    "within a cycle of the timeout"
                );
                break;
            }
        }
    }

    #[test]
    fn an_overrun_streak_and_air_below_the_reserve_hold() {
        let e = at(2.5, 1.5, 0.0, 0.0);
        let l = limits();
        let streak = l.overrun_streak;
        let mut m = SafetyMonitor::new(l.clone(), StartPolicy::AtEpoch);
        for k in 1..=streak {
            let mut i = inputs(0.06 * f64::from(k), &e);
            i.overrun = k > 1;
            m.check(&i);
        }
        assert_eq!(m.mode(), Mode::Running, "one short of the streak");
        let mut i = inputs(0.06 * f64::from(streak + 1), &e);
        i.overrun = true;
        assert_eq!(m.check(&i), Mode::SafeHold);
        assert_eq!(m.reason(), Some(SafeReason::OverrunStreak));

        let mut m = SafetyMonitor::new(l.clone(), StartPolicy::AtEpoch);
        m.check(&inputs(0.06, &e));
        let mut i = inputs(0.12, &e);
        i.air_left_fraction = l.air_reserve_fraction * 0.99;
        assert_eq!(m.check(&i), Mode::SafeHold);
        assert_eq!(m.reason(), Some(SafeReason::AirLow));
    }

    /// The ground station names a reason from its code with ground-link's table: each
    /// reason's code must give its own name there.
    #[test]
    fn reason_codes_name_the_reasons_on_the_ground() {
        use ground_link::command::{REASON_NAMES, reason_name};
        let all = [
            SafeReason::StaleFix,
            SafeReason::StaleGyro,
            SafeReason::NearFloorEdge,
            SafeReason::NonFinite,
            SafeReason::ValveFault,
            SafeReason::Shutdown,
            SafeReason::ReelLost,
            SafeReason::ReelFault,
            SafeReason::TensionOutOfLimits,
            SafeReason::LoopStalled,
            SafeReason::OverrunStreak,
            SafeReason::GroundLinkLost,
            SafeReason::AirLow,
            SafeReason::OperatorHold,
            SafeReason::OperatorAbort,
            SafeReason::PeerStopped,
            SafeReason::BrakingTimeout,
            SafeReason::TuningExcursion,
        ];
        assert_eq!(all.len(), REASON_NAMES.len());
        for r in all {
            assert_eq!(reason_name(r.code()), Some(format!("{r:?}").as_str()));
        }
        for r in [
            Refusal::NotReady,
            Refusal::Aborted,
            Refusal::WrongState,
            Refusal::OtherRun,
            Refusal::PeersNotReady,
        ] {
            assert_eq!(reason_name(r.code()), Some(format!("{r:?}").as_str()));
        }
        assert_eq!(reason_name(0), None);
    }

    /// A starved CPU wakes every cycle late without any cycle overrunning its work: a streak
    /// of late wake-ups trips like a streak of overruns, a late one now and then does not.
    #[test]
    fn a_streak_of_late_wake_ups_counts_as_overruns() {
        let e = at(2.5, 1.5, 0.0, 0.0);
        let l = limits();
        let late_ns = l.late_cycle_ns + 1_000_000;
        let mut m = SafetyMonitor::new(l.clone(), StartPolicy::AtEpoch);
        for k in 1..=3 * l.overrun_streak {
            let mut i = inputs(0.06 * f64::from(k), &e);
            // Every other cycle late: never a streak.
            i.wake_late_ns = if k % 2 == 0 { late_ns } else { 0 };
            assert_eq!(m.check(&i), Mode::Running, "cycle {k}");
        }
        let first = 3 * l.overrun_streak + 1;
        for k in first..first + l.overrun_streak {
            let mut i = inputs(0.06 * f64::from(k), &e);
            i.wake_late_ns = late_ns;
            m.check(&i);
        }
        assert_eq!(m.mode(), Mode::SafeHold);
        assert_eq!(m.reason(), Some(SafeReason::OverrunStreak));
        // Just under the limit is on time.
        let mut m = SafetyMonitor::new(l.clone(), StartPolicy::AtEpoch);
        for k in 1..=2 * l.overrun_streak {
            let mut i = inputs(0.06 * f64::from(k), &e);
            i.wake_late_ns = l.late_cycle_ns;
            assert_eq!(m.check(&i), Mode::Running, "cycle {k}");
        }
    }
}
