//! One simulator's flight software as pure computation: sensors in, valve schedule and
//! telemetry out. No I/O, no allocation per cycle.

use crate::allocation::{AllocationError, Allocator};
use crate::control::{AttitudeController, PositionController, body_to_floor, floor_to_body};
use crate::cycle::{CYCLES_PER_KIND, CycleKind, Estimate, Wrench};
use crate::estimator::Estimator;
use crate::events::{Detail, EventKind, EventRing, FswEvent, reel_faults};
use crate::formation::{
    FormationCycle, FormationLaws, FormationMode, MissingFormationConfig, TetherLaw,
};
use crate::reference::{RefState, ReferenceTrajectory};
use crate::safety::{
    Command, Mode, PeerView, ReelInputs, Refusal, SafeReason, SafetyInputs, SafetyLimits,
    SafetyMonitor, StartPolicy,
};
use crate::telemetry::CycleTelemetry;
use core::time::Duration;
use guidance::profile::{Profile, ProfileError, load_profile};
use rig_api::{
    GyroSample, PoseFix, ReelSetpoint, ReelState, THRUSTER_COUNT, Timestamp, ValveCommand,
};
use std::path::Path;
use testbed_config::params::{PARAMS, ParamGroup, ParamRefusal, check_consistency};
use testbed_config::{Gains, Rig};

/// Fixes buffered between two cycles (the camera gives about two per cycle).
const FIX_QUEUE: usize = 16;
/// Other simulators a formation watches.
const MAX_PEERS: usize = 2;
/// Standard gravity, for mass flow from specific impulse, m/s^2.
const G0_M_S2: f64 = 9.80665;

/// The on-board estimate of the air left: a full tank at start, less what the valves were
/// scheduled to blow and what the bearings take.
#[derive(Clone, Copy, Debug)]
struct AirEstimate {
    tank_kg: f64,
    used_kg: f64,
    /// Mass flow of each valve while open, kg/s.
    valve_kg_s: [f64; THRUSTER_COUNT],
    bearing_kg_s: f64,
}

impl AirEstimate {
    fn new(rig: &Rig) -> Self {
        let mut valve_kg_s = [0.0; THRUSTER_COUNT];
        for (k, t) in rig.thrusters.iter().take(THRUSTER_COUNT).enumerate() {
            valve_kg_s[k] = t.thrust_n / (rig.air.specific_impulse_s * G0_M_S2);
        }
        AirEstimate {
            tank_kg: rig.air.tank_gas_kg(),
            used_kg: 0.0,
            valve_kg_s,
            bearing_kg_s: rig.air.bearing_flow_g_per_s * 1e-3,
        }
    }

    fn spend(&mut self, valves: &ValveCommand, cycle_s: f64) {
        let valves_kg: f64 = valves
            .on_time
            .iter()
            .zip(self.valve_kg_s)
            .map(|(on, flow)| on.as_secs_f64() * flow)
            .sum();
        self.used_kg += valves_kg + self.bearing_kg_s * cycle_s;
    }

    fn left_fraction(&self) -> f64 {
        if self.tank_kg > 0.0 {
            (1.0 - self.used_kg / self.tank_kg).clamp(0.0, 1.0)
        } else {
            0.0
        }
    }
}

/// How a re-armed single simulator slews back to its reference.
#[derive(Clone, Copy, Debug)]
struct RearmSlew {
    speed_m_s: f64,
    turn_rate_rad_s: f64,
    min_s: f64,
}

/// Why the flight software could not be built.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FlightError {
    /// The thruster layout or PWM timing is unusable.
    #[error("thruster allocation: {0}")]
    Allocation(#[from] AllocationError),
    /// The simulator is not on the rig.
    #[error("simulator {0} is not listed in the rig file")]
    UnknownSimulator(u8),
    /// A rig value the loop divides by is not positive.
    #[error("rig value `{0}` must be positive")]
    NotPositive(&'static str),
    /// The formation profile was refused: the software does not arm.
    #[error("formation profile refused: {0}")]
    Profile(#[from] ProfileError),
    /// A formation run lacks a gains table or the reel.
    #[error("formation mode: {0}")]
    FormationConfig(#[from] MissingFormationConfig),
}

/// One cycle's place on the grid.
#[derive(Clone, Copy, Debug)]
struct Tick {
    cycle: u64,
    now: Timestamp,
    kind: CycleKind,
    overrun: bool,
}

/// What a cycle flies towards: the reference, and in formation mode the profile's sample and
/// the law's demand.
#[derive(Clone, Copy, Debug)]
struct Target {
    reference: RefState,
    formation: Option<FormationCycle>,
}

/// The peers' views, copied for one check.
#[derive(Clone, Copy, Debug, Default)]
struct PeerList {
    views: [PeerView; MAX_PEERS],
    len: usize,
}

impl PeerList {
    fn as_slice(&self) -> &[PeerView] {
        &self.views[..self.len]
    }
}

/// What a cycle asked the thrusters for.
#[derive(Clone, Copy, Debug)]
struct Thrust {
    demand: Wrench,
    valves: ValveCommand,
    delivered: Wrench,
    /// What the body gets of it after the valves' delays (the estimator's model).
    effective: Wrench,
    saturated: bool,
}

/// The estimator, controllers, allocation and safety monitor of one simulator.
#[derive(Debug)]
pub struct FlightSoftware {
    simulator_id: u8,
    cycle_ns: u64,
    mass_kg: f64,
    reference: ReferenceTrajectory,
    estimator: Estimator,
    position: PositionController,
    attitude: AttitudeController,
    allocator: Allocator,
    safety: SafetyMonitor,
    last_gyro: Option<GyroSample>,
    fresh_gyro: Option<GyroSample>,
    fix_queue: [Option<PoseFix>; FIX_QUEUE],
    fixes_dropped: u32,
    bad_input: bool,
    telemetry: CycleTelemetry,
    formation: Option<FormationMode>,
    /// The reference as configured; a re-arm slews back onto its final pose.
    configured_reference: ReferenceTrajectory,
    rearm: RearmSlew,
    /// A re-arm happened: the next start takes the current pose as the reference's start.
    rebase_on_start: bool,
    /// Profile (or reference) time when the run last stopped; a new start resumes there.
    held_profile_s: f64,
    /// Profile time at the current run's start instant.
    resumed_at_s: f64,
    air: AirEstimate,
    peers: [Option<PeerView>; MAX_PEERS],
    /// `None`: no ground-station heartbeat is watched; else the newest one's receive time.
    ground_heartbeat: Option<Option<Timestamp>>,
    /// The cycle that just ran overran (judged by the monitor at the next command too).
    last_overrun: bool,
    /// How late the running cycle woke after its deadline, ns (0 in lockstep).
    wake_late_ns: u64,
    /// The newest estimate, for commands between cycles.
    last_estimate: Option<Estimate>,
    position_max_force_n: f64,
    attitude_max_torque_nm: f64,
    inertia_kg_m2: f64,
    /// The previous cycle's number, for the stall check.
    last_cycle: Option<u64>,
    /// `safety.loop_stall_ms`, ns.
    loop_stall_ns: u64,
    events: EventRing,
    /// The stamp of events: the most recent cycle that started.
    event_time: Timestamp,
    event_cycle: u64,
    /// The gains and rig as tuned so far: the loaded files, with every live parameter set
    /// applied (`set_param`). Copied once at start, edited in place after.
    tuned_gains: Gains,
    tuned_rig: Rig,
    /// A reel parameter changed since the owner last took the reel's gains.
    reel_gains_changed: bool,
    /// The step test's offsets, while Running; cleared when the run stops.
    step: StepOffset,
    /// Relay auto-tuning (experiment.rs): flies the attitude cycles while it runs.
    experiment: Option<crate::experiment::AttitudeRelay>,
}

/// What a step test steps (`FlightSoftware::step_test`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StepAxis {
    /// The heading reference, rad.
    Heading,
    /// The position reference along the floor's x, m.
    X,
    /// The position reference along the floor's y, m.
    Y,
    /// The tension command, N.
    Tension,
}

/// Why a step test was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum StepRefusal {
    /// Step tests run while Running only.
    #[error("step tests run while Running only")]
    NotRunning,
    /// Beyond `safety.step_*_max` or, for a position, past the keep-out lines.
    #[error("the step is beyond the safety limits")]
    TooLarge,
    /// Not in this mode (a tension step outside formation mode, a position or heading step
    /// in it: the profile owns those).
    #[error("no such step in this mode")]
    NotInThisMode,
}

impl StepRefusal {
    /// The denial's code on the ground link (after the state refusals, 101-107).
    pub fn code(self) -> u16 {
        match self {
            StepRefusal::NotRunning => 108,
            StepRefusal::TooLarge => 109,
            StepRefusal::NotInThisMode => 110,
        }
    }
}

/// The step test's offsets from the reference.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct StepOffset {
    x_m: f64,
    y_m: f64,
    heading_rad: f64,
}

/// A live parameter set that was applied.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ParamApplied {
    /// The value before.
    pub old: f64,
    /// The value now.
    pub new: f64,
}

impl FlightSoftware {
    /// Build the flight software of `simulator_id` for a rig and gains.
    pub fn new(
        rig: &Rig,
        gains: &Gains,
        simulator_id: u8,
        reference: ReferenceTrajectory,
    ) -> Result<Self, FlightError> {
        if !rig.simulators.iter().any(|s| s.id == simulator_id) {
            return Err(FlightError::UnknownSimulator(simulator_id));
        }
        if !rig.body.mass_kg.is_finite() || rig.body.mass_kg <= 0.0 {
            return Err(FlightError::NotPositive("body.mass_kg"));
        }
        if !rig.body.inertia_kg_m2.is_finite() || rig.body.inertia_kg_m2 <= 0.0 {
            return Err(FlightError::NotPositive("body.inertia_kg_m2"));
        }
        let allocator = Allocator::new(rig)?;
        Ok(FlightSoftware {
            simulator_id,
            cycle_ns: u64::from(rig.timing.control_cycle_ms) * 1_000_000,
            mass_kg: rig.body.mass_kg,
            reference: reference.clone(),
            // The floor's acceleration is a formation's state (`formation` below): a
            // single simulator's position integral removes a floor-fixed force.
            estimator: Estimator::new(&gains.estimator).without_floor_state(),
            position: PositionController::new(&gains.position, rig.body.mass_kg),
            attitude: AttitudeController::new(&gains.attitude, rig.body.inertia_kg_m2),
            allocator,
            safety: SafetyMonitor::new(SafetyLimits::from_rig(rig, gains), StartPolicy::AtEpoch),
            last_gyro: None,
            fresh_gyro: None,
            fix_queue: [None; FIX_QUEUE],
            fixes_dropped: 0,
            bad_input: false,
            telemetry: CycleTelemetry::initial(),
            formation: None,
            configured_reference: reference,
            rearm: RearmSlew {
                speed_m_s: rig.safety.rearm_speed_m_s,
                turn_rate_rad_s: rig.safety.rearm_turn_rate_deg_s.to_radians(),
                min_s: rig.safety.rearm_min_slew_s,
            },
            rebase_on_start: false,
            held_profile_s: 0.0,
            resumed_at_s: 0.0,
            air: AirEstimate::new(rig),
            peers: [None; MAX_PEERS],
            ground_heartbeat: None,
            last_overrun: false,
            wake_late_ns: 0,
            last_estimate: None,
            position_max_force_n: gains.position.max_force_n,
            attitude_max_torque_nm: gains.attitude.max_torque_nm,
            inertia_kg_m2: rig.body.inertia_kg_m2,
            last_cycle: None,
            loop_stall_ns: (rig.safety.loop_stall_ms * 1e6).round().max(0.0) as u64,
            events: EventRing::new(),
            event_time: Timestamp::ZERO,
            event_cycle: 0,
            tuned_gains: gains.clone(),
            tuned_rig: rig.clone(),
            reel_gains_changed: false,
            step: StepOffset::default(),
            experiment: None,
        })
    }

    /// Build the flight software of `simulator_id` in formation mode, flying `profile`.
    ///
    /// This is the arm check: the profile is checked against this simulator and rig
    /// (`Profile::check_for`: id, rig numbers, floor, reel limits), and the `[formation]` and
    /// `[reel.outer]` gains and the rig's reel must exist. Anything wrong is refused.
    pub fn formation(
        rig: &Rig,
        gains: &Gains,
        simulator_id: u8,
        profile: Profile,
    ) -> Result<Self, FlightError> {
        profile.check_for(simulator_id, rig)?;
        let laws = FormationLaws::from_gains(gains)?;
        let tether = TetherLaw::from_config(rig, gains)?;
        let start = profile.sample_at(0.0);
        let reference =
            ReferenceTrajectory::hold(start.position_m[0], start.position_m[1], start.heading_rad);
        let reel_timeout_ns = SafetyLimits::from_rig(rig, gains).reel_timeout_ns();
        let mut fsw = Self::new(rig, gains, simulator_id, reference)?;
        // The bodies move as the profile starts (a slow spin): the first cycles do not push
        // against a velocity estimate of rest.
        fsw.estimator = Estimator::new(&gains.estimator);
        fsw.estimator.set_start_velocity(start.velocity_m_s);
        // The slope's feed-forward is a small steady force flown in short pulses: the valves'
        // delays would take a quarter of it (docs/formation.md, "Floor tilt").
        fsw.allocator.carry_valve_losses(true);
        fsw.formation = Some(FormationMode::new(
            profile,
            laws,
            tether,
            reel_timeout_ns,
            rig.body.mass_kg,
        ));
        Ok(fsw)
    }

    /// Load this simulator's profile file (time increasing, every value finite, the id and
    /// rig matching; see `guidance::profile::load_profile`) and build the flight software in
    /// formation mode. A bad file is refused with `FlightError::Profile` naming the reason.
    pub fn formation_from_file(
        rig: &Rig,
        gains: &Gains,
        simulator_id: u8,
        profile_path: &Path,
    ) -> Result<Self, FlightError> {
        let profile = load_profile(profile_path, simulator_id, rig)?;
        Self::formation(rig, gains, simulator_id, profile)
    }

    /// Set how the software starts flying: [`StartPolicy::AtEpoch`] (the default: arm and
    /// start at the on-board epoch once the sensors are live) or [`StartPolicy::Operator`]
    /// (only an operator's arm and start). Set it before the first cycle.
    pub fn with_start_policy(mut self, policy: StartPolicy) -> Self {
        let limits = self.safety.limits().clone();
        self.safety = SafetyMonitor::new(limits, policy);
        self
    }

    /// Watch these other simulators' heartbeats (a formation run): one that stops, brakes
    /// or falls silent holds this one too. Ids beyond the first two and this simulator's own
    /// are ignored.
    pub fn watch_peers(&mut self, ids: &[u8]) {
        let mut k = 0;
        for &id in ids {
            if id != self.simulator_id && k < MAX_PEERS {
                self.peers[k] = Some(PeerView {
                    id,
                    mode: None,
                    last: None,
                });
                k += 1;
            }
        }
    }

    /// A peer's heartbeat, received at `received` (on-board clock). Unknown ids and unknown
    /// state codes are ignored.
    pub fn on_peer(&mut self, id: u8, state_code: u8, received: Timestamp) {
        let Some(mode) = Mode::from_code(state_code) else {
            return;
        };
        for peer in self.peers.iter_mut().flatten() {
            if peer.id == id {
                peer.mode = Some(mode);
                peer.last = Some(received);
            }
        }
    }

    /// Watch the ground station's heartbeat: while running, none for
    /// `safety.ground_heartbeat_timeout_ms` holds the simulator.
    pub fn watch_ground_heartbeat(&mut self) {
        self.ground_heartbeat.get_or_insert(None);
    }

    /// A ground-station heartbeat was received at `received` (on-board clock).
    pub fn on_ground_heartbeat(&mut self, received: Timestamp) {
        if let Some(last) = self.ground_heartbeat.as_mut() {
            *last = Some(last.map_or(received, |t| t.max(received)));
        }
    }

    /// An operator command, applied between cycles on what the last cycle saw. Every
    /// command is idempotent. A re-arm from SafeHold restarts the estimator's integrators
    /// and the controllers' integrals, and the next start takes the current pose as its
    /// start (docs/safety.md).
    pub fn command(&mut self, command: Command) -> Result<(), Refusal> {
        let before = self.safety.mode();
        let estimate = self.last_estimate;
        let peers = self.peer_views();
        let inputs = SafetyInputs {
            now: self.event_time,
            last_fix: self.estimator.last_fix_time(),
            last_gyro: self.last_gyro.map(|g| g.time),
            estimate: estimate.as_ref(),
            reel: self.reel_inputs(),
            overrun: false,
            wake_late_ns: 0,
            ground_heartbeat: None,
            air_left_fraction: self.air.left_fraction(),
            peers: peers.as_slice(),
        };
        let result = self.safety.command(command, &inputs);
        self.take_transitions();
        let after = self.safety.mode();
        if before == Mode::SafeHold && after == Mode::Armed {
            self.estimator.restart_integrators();
            self.position.reset_integral();
            self.attitude.reset_integral();
            self.allocator.reset_carry();
            self.rebase_on_start = true;
        }
        if !after.flies() && before.flies() {
            self.stop_flying();
        }
        result
    }

    /// The id of the run flying or last flown (0: started at the epoch, or not yet).
    pub fn run_id(&self) -> u32 {
        self.safety.run_id()
    }

    /// The estimated fraction of a full tank's air left.
    pub fn air_left_fraction(&self) -> f64 {
        self.air.left_fraction()
    }

    /// The safety limits in force.
    pub fn safety_limits(&self) -> &SafetyLimits {
        self.safety.limits()
    }

    fn peer_views(&self) -> PeerList {
        let mut list = PeerList::default();
        for p in self.peers.iter().flatten() {
            list.views[list.len] = *p;
            list.len += 1;
        }
        list
    }

    fn reel_inputs(&self) -> Option<ReelInputs> {
        self.formation.as_ref().map(|f| {
            let newest = f.reel_state();
            ReelInputs {
                last: newest.map(|r| r.time),
                faults: newest.map_or(0, |r| r.faults),
                outer_tension_n: newest.map_or(0.0, |r| r.outer_tension_n),
            }
        })
    }

    /// Profile (or reference) time at `now`: time since the start instant plus where the
    /// run resumed; frozen where it stopped while not flying.
    fn profile_time_s(&self, now: Timestamp) -> f64 {
        match (self.safety.mode().flies(), self.safety.running_since()) {
            (true, Some(t0)) => self.resumed_at_s + now.secs_since(t0),
            _ => self.held_profile_s,
        }
    }

    /// The run left Running or Braking: remember where, for a resume.
    fn stop_flying(&mut self) {
        self.held_profile_s = self.telemetry.profile_time_s;
        self.step = StepOffset::default();
    }

    /// The run entered Running at this cycle.
    fn on_start(&mut self, estimate: Option<&Estimate>) {
        self.resumed_at_s = self.held_profile_s;
        if !self.rebase_on_start {
            return;
        }
        self.rebase_on_start = false;
        if self.formation.is_some() {
            // A formation resumes its profile where it held (docs/safety.md).
            return;
        }
        if let Some(e) = estimate {
            // A reference without an end (a drive) holds where the body is instead.
            let to =
                self.configured_reference
                    .final_pose()
                    .unwrap_or([e.x_m, e.y_m, e.heading_rad]);
            let dist = (to[0] - e.x_m).hypot(to[1] - e.y_m);
            let turn = rig_api::planar::wrap_angle(to[2] - e.heading_rad).abs();
            let duration_s = (dist / self.rearm.speed_m_s)
                .max(turn / self.rearm.turn_rate_rad_s)
                .max(self.rearm.min_s);
            self.reference = ReferenceTrajectory::slew_between(
                [e.x_m, e.y_m, e.heading_rad],
                to,
                self.resumed_at_s,
                duration_s,
            );
        }
    }

    /// Whether this software flies a formation profile.
    pub fn is_formation(&self) -> bool {
        self.formation.is_some()
    }

    /// The formation profile, in formation mode.
    pub fn profile(&self) -> Option<&Profile> {
        self.formation.as_ref().map(FormationMode::profile)
    }

    /// Hand over the newest reel measurement (used at the next cycle). A non-finite one trips
    /// Safe at the next cycle, as a bad gyro sample does.
    pub fn on_reel_state(&mut self, state: ReelState) {
        let finite = [
            state.outer_tension_n,
            state.inner_tension_n,
            state.length_m,
            state.rate_m_s,
        ]
        .iter()
        .all(|v| v.is_finite());
        if !finite {
            self.bad_input = true;
        } else if let Some(f) = self.formation.as_mut() {
            f.on_reel_state(state);
        }
    }

    /// Count a reel read or command error. Eq. 39 keeps running on the newest measurement;
    /// the reel's own loop handles slack and a silent link.
    pub fn on_reel_error(&mut self, error: &rig_api::ReelError) {
        self.push_event(EventKind::ReelError, Detail::display(error));
        self.telemetry.seam_errors.reel = self.telemetry.seam_errors.reel.saturating_add(1);
    }

    /// The control cycle.
    pub fn cycle_period(&self) -> Duration {
        Duration::from_nanos(self.cycle_ns)
    }

    /// The simulator this software flies.
    pub fn simulator_id(&self) -> u8 {
        self.simulator_id
    }

    /// The thruster allocator (effectiveness matrix and pairs).
    pub fn allocator(&self) -> &Allocator {
        &self.allocator
    }

    /// The current mode.
    pub fn mode(&self) -> Mode {
        self.safety.mode()
    }

    /// Why the software left Running, while Braking, SafeHold or Abort.
    pub fn safe_reason(&self) -> Option<SafeReason> {
        self.safety.reason()
    }

    /// The controllers' integral terms: position (N per floor axis) and attitude (N m). A
    /// re-arm starts them from zero.
    pub fn control_integrals(&self) -> ([f64; 2], f64) {
        (self.position.integral_n(), self.attitude.integral_nm())
    }

    /// The record of the last cycle.
    pub fn telemetry(&self) -> &CycleTelemetry {
        &self.telemetry
    }

    /// Note in the last cycle's record how late the loop woke after that cycle's deadline
    /// (the loop knows; the cycle's computation does not depend on it).
    /// Call before the cycle's [`FlightSoftware::run_cycle`]: the safety monitor counts a
    /// late wake-up like an overrun (`safety.late_cycle_ms`).
    pub fn note_wake_late(&mut self, late: core::time::Duration) {
        self.wake_late_ns = u64::try_from(late.as_nanos()).unwrap_or(u64::MAX);
        self.telemetry.wake_late_us = late.as_secs_f64() * 1e6;
    }

    /// Hand over the newest gyro sample (used at the next cycle).
    pub fn on_gyro(&mut self, sample: GyroSample) {
        self.fresh_gyro = Some(sample);
    }

    /// Hand over an arrived fix (fused at the next cycle, in arrival order). When more than
    /// the buffer holds arrive in one cycle, the oldest are dropped and counted as rejected.
    pub fn on_fix(&mut self, fix: PoseFix) {
        if let Some(slot) = self.fix_queue.iter_mut().find(|f| f.is_none()) {
            *slot = Some(fix);
        } else {
            self.fix_queue.rotate_left(1);
            self.fix_queue[FIX_QUEUE - 1] = Some(fix);
            self.fixes_dropped += 1;
        }
    }

    /// Count a gyro read error. A gyro that stays silent trips Safe through its timeout.
    pub fn on_gyro_error(&mut self, error: &rig_api::SensorError) {
        self.push_event(EventKind::GyroError, Detail::display(error));
        self.telemetry.seam_errors.gyro = self.telemetry.seam_errors.gyro.saturating_add(1);
    }

    /// Count a position feed error. A feed that stays silent trips Safe through its timeout.
    pub fn on_feed_error(&mut self, error: &rig_api::FeedError) {
        self.push_event(EventKind::FeedError, Detail::display(error));
        self.telemetry.seam_errors.feed = self.telemetry.seam_errors.feed.saturating_add(1);
    }

    /// A valve error: latch Safe and record it in this cycle's telemetry. The caller closes
    /// the valves.
    pub fn on_valve_error(&mut self, error: &rig_api::ValveError) {
        self.telemetry.seam_errors.valve = self.telemetry.seam_errors.valve.saturating_add(1);
        self.push_event(EventKind::ValveError, Detail::display(error));
        self.trip(SafeReason::ValveFault, "valve bank error");
    }

    /// Latch Safe now: the valves of the current telemetry record are closed and the carried
    /// impulse is forgotten.
    pub fn trip(&mut self, reason: SafeReason, detail: &str) {
        let was_flying = self.safety.mode().flies();
        self.safety.trip(reason, detail);
        self.take_transitions();
        if was_flying {
            self.stop_flying();
        }
        self.allocator.reset_carry();
        let t = &mut self.telemetry;
        t.mode = self.safety.mode();
        t.safe_reason = self.safety.reason();
        t.valves = ValveCommand::all_closed(t.valves.cycle, t.valves.start);
        t.delivered = Wrench::default();
        if let Some(f) = self.formation.as_mut() {
            t.reel_setpoint = Some(f.on_safe());
        }
    }

    /// Record an event (stamped with the most recent cycle that started). Nothing is
    /// allocated: `detail` is cut to `events::DETAIL_CAPACITY` bytes; when the ring is full
    /// the event is dropped and counted ([`FlightSoftware::events_dropped`]).
    pub fn record_event(&mut self, kind: EventKind, detail: &str) {
        self.push_event(kind, Detail::new(detail));
    }

    /// Set live parameter `index` of `testbed_config::params::PARAMS` between two cycles: the
    /// value is range-checked, checked against the values it is tied to, applied to the loop
    /// it tunes from the next cycle on, and recorded as a `ParamSet` event with the old and new
    /// value. Integrators, filters and the carried impulse continue. A refused set changes
    /// nothing. Nothing allocates.
    pub fn set_param(&mut self, index: usize, value: f64) -> Result<ParamApplied, ParamRefusal> {
        let spec = PARAMS.get(index).ok_or(ParamRefusal::Unknown)?;
        let old = spec.set(&mut self.tuned_gains, &mut self.tuned_rig, value)?;
        let applied = check_consistency(&self.tuned_gains, &self.tuned_rig)
            .and_then(|()| self.apply_tuned(spec.group));
        if let Err(refusal) = applied {
            // Put the old value back; it was valid, so this cannot fail.
            let _ = spec.set(&mut self.tuned_gains, &mut self.tuned_rig, old);
            let _ = self.apply_tuned(spec.group);
            return Err(refusal);
        }
        self.record_event(
            EventKind::ParamSet {
                index: index as u16,
                old,
                new: value,
            },
            spec.name,
        );
        Ok(ParamApplied { old, new: value })
    }

    /// A step test: from the next cycle on the reference steps by `step` (rad or m) along
    /// `axis`, on top of earlier steps (a step of the opposite sign steps back). The total
    /// offset from the configured reference is bounded by `safety.step_heading_max_deg` and
    /// `step_position_max_m`, and a position target must stay inside the keep-out lines with
    /// the braking margin. The offsets clear when the run stops.
    pub fn step_test(&mut self, axis: StepAxis, step: f64) -> Result<(), StepRefusal> {
        if self.safety.mode() != Mode::Running {
            return Err(StepRefusal::NotRunning);
        }
        let s = &self.tuned_rig.safety;
        if let Some(f) = self.formation.as_mut() {
            // The profile owns position and heading; the tension command steps on top of
            // Eq. 39's, within the safety monitor's tension limits.
            if axis != StepAxis::Tension {
                return Err(StepRefusal::NotInThisMode);
            }
            let range = (s.tension_low_n, s.tension_high_n);
            return if f.step_tension(step, s.step_tension_max_n, range) {
                Ok(())
            } else {
                Err(StepRefusal::TooLarge)
            };
        }
        if !step.is_finite() {
            return Err(StepRefusal::TooLarge);
        }
        let offset = step
            + match axis {
                StepAxis::Heading => self.step.heading_rad,
                StepAxis::X => self.step.x_m,
                StepAxis::Y => self.step.y_m,
                StepAxis::Tension => 0.0,
            };
        match axis {
            StepAxis::Heading => {
                if offset.abs() > s.step_heading_max_deg.to_radians() {
                    return Err(StepRefusal::TooLarge);
                }
                self.step.heading_rad = offset;
            }
            StepAxis::X | StepAxis::Y => {
                if offset.abs() > s.step_position_max_m {
                    return Err(StepRefusal::TooLarge);
                }
                let t_s = self.telemetry.profile_time_s;
                let reference = self.reference.sample(t_s);
                let keep_out =
                    self.tuned_rig.body.half_size_m + s.edge_margin_m + s.braking_margin_m;
                let (value, length) = match axis {
                    StepAxis::X => (reference.x_m + offset, self.tuned_rig.floor.length_x_m),
                    _ => (reference.y_m + offset, self.tuned_rig.floor.width_y_m),
                };
                if value < keep_out || value > length - keep_out {
                    return Err(StepRefusal::TooLarge);
                }
                match axis {
                    StepAxis::X => self.step.x_m = offset,
                    _ => self.step.y_m = offset,
                }
            }
            StepAxis::Tension => return Err(StepRefusal::NotInThisMode),
        }
        Ok(())
    }

    /// The current value of live parameter `index`, `None` where these files lack its
    /// section.
    pub fn param(&mut self, index: usize) -> Option<f64> {
        PARAMS
            .get(index)?
            .get(&mut self.tuned_gains, &mut self.tuned_rig)
    }

    /// The gains with every live set applied.
    pub fn tuned_gains(&self) -> &Gains {
        &self.tuned_gains
    }

    /// The rig with every live set applied.
    pub fn tuned_rig(&self) -> &Rig {
        &self.tuned_rig
    }

    /// The reel's gains, once after each change of a reel parameter: the owner hands them to
    /// the reel's own loop (`ReelDriver::set_gains`).
    pub fn take_reel_gains_change(&mut self) -> Option<testbed_config::reel::ReelGains> {
        if !core::mem::take(&mut self.reel_gains_changed) {
            return None;
        }
        // Plain numbers: the copy does not allocate.
        self.tuned_gains.reel.clone()
    }

    /// Hand the tuned files to the loop a group of parameters tunes.
    fn apply_tuned(&mut self, group: ParamGroup) -> Result<(), ParamRefusal> {
        let (gains, rig) = (&self.tuned_gains, &self.tuned_rig);
        match group {
            ParamGroup::Position => {
                self.position.set_gains(&gains.position);
                self.position_max_force_n = gains.position.max_force_n;
                // Braking plans with the force limit.
                self.safety.set_limits(SafetyLimits::from_rig(rig, gains));
            }
            ParamGroup::Attitude => {
                self.attitude.set_gains(&gains.attitude);
                self.attitude_max_torque_nm = gains.attitude.max_torque_nm;
            }
            ParamGroup::Formation | ParamGroup::Tether => {
                if let Some(f) = self.formation.as_mut() {
                    let laws =
                        FormationLaws::from_gains(gains).map_err(|_| ParamRefusal::Absent)?;
                    let tether =
                        TetherLaw::from_config(rig, gains).map_err(|_| ParamRefusal::Absent)?;
                    let reel_timeout_ns = SafetyLimits::from_rig(rig, gains).reel_timeout_ns();
                    f.retune(laws, tether, reel_timeout_ns);
                }
            }
            ParamGroup::Reel => self.reel_gains_changed = true,
            ParamGroup::Thrusters => self
                .allocator
                .retune(rig)
                .map_err(|_| ParamRefusal::Inconsistent("a thruster set the allocation accepts"))?,
            ParamGroup::Safety => self.safety.set_limits(SafetyLimits::from_rig(rig, gains)),
        }
        Ok(())
    }

    /// Hand every event recorded since the last drain to `f`, oldest first.
    pub fn drain_events(&mut self, f: impl FnMut(&FswEvent)) {
        self.events.drain(f);
    }

    /// Events dropped because the ring was full when they happened.
    pub fn events_dropped(&self) -> u64 {
        self.events.dropped()
    }

    fn push_event(&mut self, kind: EventKind, detail: Detail) {
        self.events.push(FswEvent {
            time: self.event_time,
            cycle: self.event_cycle,
            kind,
            detail,
        });
    }

    /// Move the monitor's mode changes into the event ring.
    fn take_transitions(&mut self) {
        let (time, cycle) = (self.event_time, self.event_cycle);
        let events = &mut self.events;
        self.safety.drain_transitions(|t| {
            events.push(FswEvent {
                time,
                cycle,
                kind: EventKind::ModeChanged {
                    from: t.from,
                    to: t.to,
                    reason: t.reason,
                },
                detail: t.detail,
            });
        });
    }

    /// Latch Safe when cycles were skipped for longer than `safety.loop_stall_ms`: a loop
    /// that was stopped and resumes must not fly on its old plan and a backlog of samples.
    fn check_cycle_gap(&mut self, cycle: u64) {
        if let Some(previous) = self.last_cycle {
            let gap_ns = cycle.saturating_sub(previous).saturating_mul(self.cycle_ns);
            if gap_ns > self.loop_stall_ns && !self.safety.mode().is_stopped() {
                self.trip(
                    SafeReason::LoopStalled,
                    "no control cycle for longer than safety.loop_stall_ms",
                );
            }
        }
        self.last_cycle = Some(cycle);
    }

    /// The attitude relay experiment (experiment.rs): put one in to start it, take it out
    /// for its record.
    pub fn attitude_relay_mut(&mut self) -> &mut Option<crate::experiment::AttitudeRelay> {
        &mut self.experiment
    }

    /// Run cycle `cycle` at time `now` (its deadline) and return its record.
    pub fn run_cycle(&mut self, cycle: u64, now: Timestamp, overrun: bool) -> &CycleTelemetry {
        let tick = Tick {
            cycle,
            now,
            kind: CycleKind::of_cycle(cycle),
            overrun,
        };
        self.event_time = now;
        self.event_cycle = cycle;
        self.check_cycle_gap(cycle);
        self.take_handed_over_samples(now);
        let fixes = self.fuse_fixes(now);
        let estimate = self.estimate_at(now);
        let was_flying = self.safety.mode().flies();
        self.check_safety(now, estimate.as_ref(), overrun);
        match (was_flying, self.safety.mode().flies()) {
            (false, true) => self.on_start(estimate.as_ref()),
            (true, false) => self.stop_flying(),
            _ => {}
        }
        self.last_estimate = estimate;
        let target = self.target(tick, estimate.as_ref());
        let thrust = self.thrust(tick, estimate.as_ref(), &target);
        let reel_setpoint = self.reel_setpoint(&target);
        self.record_accel(
            now,
            estimate.as_ref(),
            &thrust,
            &target,
            reel_setpoint.as_ref(),
        );
        self.record(tick, estimate, fixes, &target, &thrust, reel_setpoint);
        &self.telemetry
    }

    /// Take the gyro sample and reel measurement handed over since the last cycle. A
    /// non-finite gyro sample is dropped and trips Safe at the safety check.
    fn take_handed_over_samples(&mut self, now: Timestamp) {
        if let Some(sample) = self.fresh_gyro.take() {
            if sample.rate_rad_s.is_finite() && sample.heading_rad.is_finite() {
                self.last_gyro = Some(sample);
            } else {
                self.bad_input = true;
            }
        }
        let change = self.formation.as_mut().and_then(|f| f.take_reel_state(now));
        if let Some(c) = change {
            // The reel's own loop reacts to slack and over-tension; the software reports them.
            let mut detail = Detail::EMPTY;
            if c.set != 0 {
                detail.push_str("set ");
                reel_faults::describe(c.set, &mut detail);
            }
            if c.cleared != 0 {
                if c.set != 0 {
                    detail.push_str("; ");
                }
                detail.push_str("cleared ");
                reel_faults::describe(c.cleared, &mut detail);
            }
            self.push_event(
                EventKind::ReelFaults {
                    faults: c.faults,
                    set: c.set,
                    cleared: c.cleared,
                },
                detail,
            );
        }
    }

    /// Advance the heading filter with the newest gyro rate and predict the state to `now`.
    fn estimate_at(&mut self, now: Timestamp) -> Option<Estimate> {
        let rate = self.last_gyro.map(|g| g.rate_rad_s);
        self.estimator.propagate_heading(now, rate);
        self.estimator.estimate_at(now)
    }

    /// Latch Safe on bad sensor data, then let the monitor judge the cycle.
    fn check_safety(&mut self, now: Timestamp, estimate: Option<&Estimate>, overrun: bool) {
        if self.bad_input {
            self.bad_input = false;
            self.safety
                .trip(SafeReason::NonFinite, "non-finite sensor data");
        }
        self.last_overrun = overrun;
        let peers = self.peer_views();
        self.safety.check(&SafetyInputs {
            now,
            last_fix: self.estimator.last_fix_time(),
            last_gyro: self.last_gyro.map(|g| g.time),
            estimate,
            reel: self.reel_inputs(),
            overrun,
            wake_late_ns: self.wake_late_ns,
            ground_heartbeat: self.ground_heartbeat,
            air_left_fraction: self.air.left_fraction(),
            peers: peers.as_slice(),
        });
        self.take_transitions();
    }

    /// The reference at the cycle time: the profile's sample in formation mode (with the
    /// law's demand), else the held pose or slew.
    fn target(&self, tick: Tick, estimate: Option<&Estimate>) -> Target {
        let t_s = self.profile_time_s(tick.now);
        match &self.formation {
            Some(f) => {
                let formation = f.cycle(tick.kind, t_s, estimate);
                Target {
                    reference: formation.reference(),
                    formation: Some(formation),
                }
            }
            None => {
                let mut reference = self.reference.sample(t_s);
                reference.x_m += self.step.x_m;
                reference.y_m += self.step.y_m;
                reference.heading_rad += self.step.heading_rad;
                Target {
                    reference,
                    formation: None,
                }
            }
        }
    }

    /// While active, the demand of the controller that owns the cycle (or of formation
    /// mode's law), allocated to a valve schedule; every valve closed otherwise.
    fn thrust(&mut self, tick: Tick, estimate: Option<&Estimate>, target: &Target) -> Thrust {
        let mut thrust = Thrust {
            demand: Wrench::default(),
            valves: ValveCommand::all_closed(tick.cycle, tick.now),
            delivered: Wrench::default(),
            effective: Wrench::default(),
            saturated: false,
        };
        let mode = self.safety.mode();
        if let (true, Some(est)) = (mode.flies(), estimate) {
            thrust.demand = if mode == Mode::Braking {
                self.braking_demand(tick.kind, est)
            } else {
                self.demand(tick.kind, est, target)
            };
            if thrust.demand.is_finite() {
                let force_every_cycle = mode != Mode::Braking
                    && target
                        .formation
                        .as_ref()
                        .is_some_and(|f| f.force_every_cycle);
                let allocation =
                    self.allocator
                        .allocate_on(tick.kind, &thrust.demand, force_every_cycle);
                thrust.valves.on_time = allocation.on_time;
                thrust.delivered = allocation.delivered;
                thrust.effective = allocation.effective;
                thrust.saturated = allocation.saturated;
            } else {
                self.safety
                    .trip(SafeReason::NonFinite, "non-finite wrench demand");
                self.take_transitions();
            }
        }
        if !self.safety.mode().flies() {
            thrust.valves = ValveCommand::all_closed(tick.cycle, tick.now);
            thrust.delivered = Wrench::default();
            thrust.effective = Wrench::default();
            self.allocator.reset_carry();
        }
        thrust
    }

    /// Braking: the force that would null the velocity over two cycles (position cycles) or
    /// the torque that would null the turn rate (attitude cycles), within the controllers'
    /// limits, so the body comes to rest instead of drifting on into the wall.
    fn braking_demand(&self, kind: CycleKind, est: &Estimate) -> Wrench {
        let horizon_s = CYCLES_PER_KIND * self.cycle_ns as f64 * 1e-9;
        match kind {
            CycleKind::Position => {
                let mut f = [
                    -self.mass_kg * est.vx_m_s / horizon_s,
                    -self.mass_kg * est.vy_m_s / horizon_s,
                ];
                let norm = f[0].hypot(f[1]);
                if norm > self.position_max_force_n {
                    let k = self.position_max_force_n / norm;
                    f = [f[0] * k, f[1] * k];
                }
                let [fx_n, fy_n] = floor_to_body(f, est.heading_rad);
                Wrench::force(fx_n, fy_n)
            }
            CycleKind::Attitude => {
                let t = (-self.inertia_kg_m2 * est.rate_rad_s / horizon_s)
                    .clamp(-self.attitude_max_torque_nm, self.attitude_max_torque_nm);
                Wrench::torque(t)
            }
        }
    }

    /// The body-frame wrench the cycle's controller asks for.
    fn demand(&mut self, kind: CycleKind, est: &Estimate, target: &Target) -> Wrench {
        if let Some(f) = &target.formation {
            return f.demand.unwrap_or_default();
        }
        let dt_s = CYCLES_PER_KIND * self.cycle_ns as f64 * 1e-9;
        match kind {
            CycleKind::Position => {
                let floor = self.position.update(est, &target.reference, dt_s);
                let [fx_n, fy_n] = floor_to_body(floor, est.heading_rad);
                Wrench::force(fx_n, fy_n)
            }
            CycleKind::Attitude => {
                // --- relay auto-tuning hook (experiment.rs) ---
                use crate::experiment::{EXCURSION_DETAIL, RelayCycle};
                match self
                    .experiment
                    .as_mut()
                    .map(|r| r.cycle(est, &target.reference, dt_s))
                {
                    Some(RelayCycle::Torque(t)) => return Wrench::torque(t),
                    Some(RelayCycle::Abort) => {
                        self.trip(SafeReason::TuningExcursion, EXCURSION_DETAIL);
                        return Wrench::default();
                    }
                    Some(RelayCycle::Controller) | None => {}
                }
                // --- end of the hook ---
                Wrench::torque(self.attitude.update(est, &target.reference, dt_s))
            }
        }
    }

    /// Formation mode's reel set-point for the mode the cycle ends in.
    fn reel_setpoint(&mut self, target: &Target) -> Option<ReelSetpoint> {
        let mode = self.safety.mode();
        let cycle_s = self.cycle_ns as f64 * 1e-9;
        match (self.formation.as_mut(), &target.formation) {
            (Some(f), Some(c)) => Some(f.reel_setpoint(mode, &c.sample, cycle_s)),
            _ => None,
        }
    }

    /// Tell the estimator what acts on the body until the next cycle, for predicting delayed
    /// fixes: what the thrusters were told to do, and in formation mode the tethers' pull
    /// too (a constant-velocity model that does not know the centripetal load lags the
    /// circle, which Eq. 37's rate term turns into a steady offset from the slot).
    fn record_accel(
        &mut self,
        now: Timestamp,
        estimate: Option<&Estimate>,
        thrust: &Thrust,
        target: &Target,
        reel_setpoint: Option<&ReelSetpoint>,
    ) {
        // In formation mode, what the valves give after their delays, so that the
        // floor-acceleration state sees the slope and not the pulses' shortfall (25 % of an
        // 8 ms pulse). The single-simulator modes have no such state and keep the on-times'
        // wrench, which their integral and relay experiments were tuned with.
        let given = if self.formation.is_some() {
            &thrust.effective
        } else {
            &thrust.delivered
        };
        let heading = estimate.map_or(0.0, |e| e.heading_rad);
        let [mut fx, mut fy] = body_to_floor([given.fx_n, given.fy_n], heading);
        if let (Some(f), Some(_), Some(c)) = (&self.formation, estimate, &target.formation) {
            if let Some(pull) = f.tether_force_floor_n(&c.sample, reel_setpoint) {
                fx += pull[0];
                fy += pull[1];
            }
        }
        self.estimator.record_accel(
            now,
            Timestamp(now.0.saturating_add(self.cycle_ns)),
            [fx / self.mass_kg, fy / self.mass_kg],
        );
    }

    /// Write the cycle's record.
    fn record(
        &mut self,
        tick: Tick,
        estimate: Option<Estimate>,
        (fixes_used, fixes_rejected): (u32, u32),
        target: &Target,
        thrust: &Thrust,
        reel_setpoint: Option<ReelSetpoint>,
    ) {
        let now = tick.now;
        let reel_state = self.formation.as_ref().and_then(FormationMode::reel_state);
        let cycle_s = self.cycle_ns as f64 * 1e-9;
        self.air.spend(&thrust.valves, cycle_s);
        let profile_time_s = self.profile_time_s(now);
        let t = &mut self.telemetry;
        t.cycle = tick.cycle;
        t.time_s = now.as_secs_f64();
        t.profile_time_s = profile_time_s;
        t.run_id = self.safety.run_id();
        t.air_left_fraction = self.air.left_fraction();
        t.saturated = thrust.saturated;
        t.kind = tick.kind;
        t.mode = self.safety.mode();
        t.safe_reason = self.safety.reason();
        t.overrun = tick.overrun;
        t.estimate = estimate.unwrap_or_default();
        t.reference = target.reference;
        t.demand = thrust.demand;
        t.delivered = thrust.delivered;
        t.valves = thrust.valves;
        t.fix_age_s = self.estimator.last_fix_time().map(|f| now.secs_since(f));
        t.fixes_used = fixes_used;
        t.fixes_rejected = fixes_rejected;
        t.formation = target.formation.map(|c| c.seen);
        t.reel_setpoint = reel_setpoint;
        t.reel_state = reel_state;
        t.reel_faults = reel_state.map_or(0, |r| r.faults);
        t.reel_state_age_s = reel_state.map(|r| now.secs_since(r.time));
    }

    /// Fuse the queued fixes in arrival order; returns (used, rejected).
    fn fuse_fixes(&mut self, now: Timestamp) -> (u32, u32) {
        let mut used = 0;
        let mut rejected = core::mem::take(&mut self.fixes_dropped);
        for k in 0..FIX_QUEUE {
            let Some(fix) = self.fix_queue[k].take() else {
                continue;
            };
            if fix.simulator != self.simulator_id || fix.capture_time > now {
                rejected += 1;
                continue;
            }
            if !(fix.x_m.is_finite() && fix.y_m.is_finite() && fix.heading_rad.is_finite()) {
                self.bad_input = true;
                rejected += 1;
                continue;
            }
            match self.estimator.apply_fix(&fix) {
                Ok(()) => used += 1,
                Err(why) => {
                    self.push_event(
                        EventKind::FixRejected,
                        Detail::display(&format_args!("{why:?}")),
                    );
                    rejected += 1;
                }
            }
        }
        (used, rejected)
    }
}
