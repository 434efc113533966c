//! One simulator's flight software as pure computation: sensors in, valve schedule and
//! telemetry out. No I/O, no allocation per cycle.

use crate::allocation::{AllocationError, Allocator};
use crate::control::{AttitudeController, PositionController, body_to_floor, floor_to_body};
use crate::cycle::{CYCLES_PER_KIND, CycleKind, Estimate, Wrench};
use crate::estimator::Estimator;
use crate::formation::{
    FormationLaws, FormationTelemetry, MissingFormationConfig, TetherLaw, heading_torque,
    tangential_demand,
};
use crate::reference::{RefState, ReferenceTrajectory};
use crate::safety::{Mode, SafeReason, SafetyInputs, SafetyLimits, SafetyMonitor};
use crate::telemetry::CycleTelemetry;
use core::time::Duration;
use guidance::profile::{Profile, ProfileError, ProfileSample, load_profile};
use rig_api::{GyroSample, PoseFix, ReelMode, ReelSetpoint, ReelState, Timestamp, ValveCommand};
use std::path::Path;
use testbed_config::{Gains, Rig};

/// Fixes buffered between two cycles (the camera gives about two per cycle).
const FIX_QUEUE: usize = 16;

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

/// A reel set-point in a mode that carries no tension or speed.
fn reel_hold(mode: ReelMode) -> ReelSetpoint {
    ReelSetpoint {
        mode,
        tension_n: 0.0,
        speed_m_s: 0.0,
    }
}

/// The net inward pull of the two tethers on a body of a symmetric triangle, N: each pulls
/// at 30 degrees from the radial line (SPEC Eq. 40), so together sqrt(3) times one tension.
/// The measured tension of this body's tether stands for both; without a measurement, the
/// tension the reel was told to hold; a reel not in Tension mode with no measurement, none.
fn tether_pull_n(state: Option<&ReelState>, setpoint: Option<&ReelSetpoint>) -> f64 {
    let tension_n = match (state, setpoint) {
        (Some(s), _) => s.outer_tension_n.max(0.0),
        (None, Some(sp)) if sp.mode == ReelMode::Tension => sp.tension_n,
        _ => 0.0,
    };
    3f64.sqrt() * tension_n
}

/// Formation mode's profile, laws and tether loop state.
#[derive(Debug)]
struct Formation {
    profile: Profile,
    laws: FormationLaws,
    tether: TetherLaw,
    /// The set-point sent last cycle in Tension mode (the rate limit's memory).
    last_tension_n: Option<f64>,
    /// The newest reel measurement accepted.
    reel_state: Option<ReelState>,
    /// A measurement handed over since the last cycle.
    fresh_reel: Option<ReelState>,
}

impl Formation {
    /// The cycle's wrench demand (Eq. 37 on position cycles, Eq. 38 on attitude cycles) and
    /// what formation mode saw, for telemetry.
    fn demand(
        &self,
        kind: CycleKind,
        estimate: Option<&Estimate>,
        sample: &ProfileSample,
    ) -> (Option<[f64; 2]>, f64, FormationTelemetry) {
        let mut seen = FormationTelemetry {
            ff_tangential_n: sample.ff_tangential_n,
            desired_tension_n: sample.tension_n,
            desired_length_m: sample.tether_length_m,
            desired_rate_m_s: sample.tether_rate_m_s,
            centre_m: sample.centre_m,
            ..FormationTelemetry::default()
        };
        let Some(est) = estimate else {
            return (None, 0.0, seen);
        };
        let tangential = tangential_demand(
            &self.laws,
            sample,
            [est.x_m, est.y_m],
            [est.vx_m_s, est.vy_m_s],
        );
        if let Some(d) = &tangential {
            seen.theta_rad = d.theta_rad;
            seen.theta_rate_rad_s = d.theta_rate_rad_s;
            seen.angle_defined = true;
        }
        let (torque, heading_error) =
            heading_torque(&self.laws, sample, est.heading_rad, est.rate_rad_s);
        seen.heading_error_rad = heading_error;
        match kind {
            // On the centre no tangent exists: no thrust rather than a guessed direction.
            CycleKind::Position => (
                Some(tangential.map_or([0.0; 2], |d| d.force_floor_n)),
                0.0,
                seen,
            ),
            CycleKind::Attitude => (None, torque, seen),
        }
    }

    /// This cycle's reel set-point in `mode`: hold the laid-out length until the software
    /// is active, track Eq. 39 while active, brake once safe.
    fn reel_setpoint(&mut self, mode: Mode, sample: &ProfileSample, dt_s: f64) -> ReelSetpoint {
        match mode {
            Mode::Init => {
                self.last_tension_n = None;
                reel_hold(ReelMode::LengthHold)
            }
            Mode::Active => {
                let measured = self.reel_state.map(|r| (r.length_m, r.rate_m_s));
                // The first active cycle starts from the measured tension (bumpless).
                let previous = self
                    .last_tension_n
                    .or(self.reel_state.map(|r| r.outer_tension_n));
                let tension_n = self.tether.setpoint(sample, measured, previous, dt_s);
                self.last_tension_n = Some(tension_n);
                ReelSetpoint {
                    mode: ReelMode::Tension,
                    tension_n,
                    speed_m_s: 0.0,
                }
            }
            Mode::Safe => {
                self.last_tension_n = None;
                reel_hold(ReelMode::Brake)
            }
        }
    }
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
    formation: Option<Formation>,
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
            reference,
            estimator: Estimator::new(&gains.estimator),
            position: PositionController::new(&gains.position, rig.body.mass_kg),
            attitude: AttitudeController::new(&gains.attitude, rig.body.inertia_kg_m2),
            allocator,
            safety: SafetyMonitor::new(SafetyLimits::from_rig(rig)),
            last_gyro: None,
            fresh_gyro: None,
            fix_queue: [None; FIX_QUEUE],
            fixes_dropped: 0,
            bad_input: false,
            telemetry: CycleTelemetry::initial(),
            formation: None,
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
        let mut fsw = Self::new(rig, gains, simulator_id, reference)?;
        fsw.formation = Some(Formation {
            profile,
            laws,
            tether,
            last_tension_n: None,
            reel_state: None,
            fresh_reel: None,
        });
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

    /// Whether this software flies a formation profile.
    pub fn is_formation(&self) -> bool {
        self.formation.is_some()
    }

    /// The formation profile, in formation mode.
    pub fn profile(&self) -> Option<&Profile> {
        self.formation.as_ref().map(|f| &f.profile)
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
            f.fresh_reel = Some(state);
        }
    }

    /// Count a reel read or command error. Eq. 39 keeps running on the newest measurement;
    /// the reel's own loop handles slack and a silent link.
    pub fn on_reel_error(&mut self, error: &rig_api::ReelError) {
        tracing::warn!(%error, "reel exchange failed");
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

    /// The record of the last cycle.
    pub fn telemetry(&self) -> &CycleTelemetry {
        &self.telemetry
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
        tracing::warn!(%error, "gyro read failed");
        self.telemetry.seam_errors.gyro = self.telemetry.seam_errors.gyro.saturating_add(1);
    }

    /// Count a position feed error. A feed that stays silent trips Safe through its timeout.
    pub fn on_feed_error(&mut self, error: &rig_api::FeedError) {
        tracing::warn!(%error, "position feed read failed");
        self.telemetry.seam_errors.feed = self.telemetry.seam_errors.feed.saturating_add(1);
    }

    /// A valve error: latch Safe and record it in this cycle's telemetry. The caller closes
    /// the valves.
    pub fn on_valve_error(&mut self, error: &rig_api::ValveError) {
        self.telemetry.seam_errors.valve = self.telemetry.seam_errors.valve.saturating_add(1);
        tracing::error!(%error, "valve bank failed");
        self.trip(SafeReason::ValveFault, "valve bank error");
    }

    /// Latch Safe now: the valves of the current telemetry record are closed and the carried
    /// impulse is forgotten.
    pub fn trip(&mut self, reason: SafeReason, detail: &str) {
        self.safety.trip(reason, detail);
        self.allocator.reset_carry();
        let t = &mut self.telemetry;
        t.mode = self.safety.mode();
        t.safe_reason = self.safety.reason();
        t.valves = ValveCommand::all_closed(t.valves.cycle, t.valves.start);
        t.delivered = Wrench::default();
        if let Some(f) = self.formation.as_mut() {
            f.last_tension_n = None;
            t.reel_setpoint = Some(reel_hold(ReelMode::Brake));
        }
    }

    /// Run cycle `cycle` at time `now` (its deadline) and return its record.
    pub fn run_cycle(&mut self, cycle: u64, now: Timestamp, overrun: bool) -> &CycleTelemetry {
        let kind = CycleKind::of_cycle(cycle);
        if let Some(sample) = self.fresh_gyro.take() {
            if sample.rate_rad_s.is_finite() && sample.heading_rad.is_finite() {
                self.last_gyro = Some(sample);
            } else {
                self.bad_input = true;
            }
        }

        if let Some(f) = self.formation.as_mut() {
            if let Some(state) = f.fresh_reel.take() {
                f.reel_state = Some(state);
            }
        }

        let (used, rejected) = self.fuse_fixes(now);
        let rate = self.last_gyro.map(|g| g.rate_rad_s);
        self.estimator.propagate_heading(now, rate);
        let estimate = self.estimator.estimate_at(now);

        if self.bad_input {
            self.bad_input = false;
            if self.safety.mode() != Mode::Safe {
                self.safety
                    .trip(SafeReason::NonFinite, "non-finite sensor data");
            }
        }
        let mode = self.safety.check(&SafetyInputs {
            now,
            last_fix: self.estimator.last_fix_time(),
            last_gyro: self.last_gyro.map(|g| g.time),
            estimate: estimate.as_ref(),
        });

        let t_s = now.as_secs_f64();
        let sample = self.formation.as_ref().map(|f| f.profile.sample_at(t_s));
        let reference = match &sample {
            Some(s) => RefState {
                x_m: s.position_m[0],
                y_m: s.position_m[1],
                heading_rad: s.heading_rad,
                vx_m_s: s.velocity_m_s[0],
                vy_m_s: s.velocity_m_s[1],
                rate_rad_s: s.rate_rad_s,
                ..RefState::default()
            },
            None => self.reference.sample(t_s),
        };
        let (formation_force, formation_torque, formation_seen) =
            match (self.formation.as_ref(), sample.as_ref()) {
                (Some(f), Some(s)) => {
                    let (force, torque, seen) = f.demand(kind, estimate.as_ref(), s);
                    (force, torque, Some(seen))
                }
                _ => (None, 0.0, None),
            };
        let mut demand = Wrench::default();
        let mut valves = ValveCommand::all_closed(cycle, now);
        let mut delivered = Wrench::default();
        if let (Mode::Active, Some(est)) = (mode, estimate.as_ref()) {
            let dt_s = CYCLES_PER_KIND * self.cycle_ns as f64 * 1e-9;
            demand = match kind {
                CycleKind::Position if formation_seen.is_some() => {
                    let floor = formation_force.unwrap_or([0.0; 2]);
                    let [fx_n, fy_n] = floor_to_body(floor, est.heading_rad);
                    Wrench {
                        fx_n,
                        fy_n,
                        torque_nm: 0.0,
                    }
                }
                CycleKind::Attitude if formation_seen.is_some() => Wrench {
                    fx_n: 0.0,
                    fy_n: 0.0,
                    torque_nm: formation_torque,
                },
                CycleKind::Position => {
                    let floor = self.position.update(est, &reference, dt_s);
                    let [fx_n, fy_n] = floor_to_body(floor, est.heading_rad);
                    Wrench {
                        fx_n,
                        fy_n,
                        torque_nm: 0.0,
                    }
                }
                CycleKind::Attitude => Wrench {
                    fx_n: 0.0,
                    fy_n: 0.0,
                    torque_nm: self.attitude.update(est, &reference, dt_s),
                },
            };
            if demand.is_finite() {
                let allocation = self.allocator.allocate(kind, &demand);
                valves.on_time = allocation.on_time;
                delivered = allocation.delivered;
            } else {
                self.safety
                    .trip(SafeReason::NonFinite, "non-finite wrench demand");
            }
        }
        let mode = self.safety.mode();
        if mode != Mode::Active {
            valves = ValveCommand::all_closed(cycle, now);
            delivered = Wrench::default();
            self.allocator.reset_carry();
        }

        let cycle_s = self.cycle_ns as f64 * 1e-9;
        let reel_state = self.formation.as_ref().and_then(|f| f.reel_state);
        let reel_setpoint = match (self.formation.as_mut(), sample.as_ref()) {
            (Some(f), Some(s)) => Some(f.reel_setpoint(mode, s, cycle_s)),
            _ => None,
        };

        // The estimator predicts delayed fixes with what the thrusters were told to do, and
        // in formation mode with the tethers' pull too: a constant-velocity model that does
        // not know the centripetal load lags the circle, which Eq. 37's rate term turns into
        // a steady offset from the slot.
        let heading = estimate.map_or(0.0, |e| e.heading_rad);
        let [mut fx, mut fy] = body_to_floor([delivered.fx_n, delivered.fy_n], heading);
        if let (Some(est), Some(s)) = (estimate.as_ref(), sample.as_ref()) {
            let pull = tether_pull_n(reel_state.as_ref(), reel_setpoint.as_ref());
            let r = [est.x_m - s.centre_m[0], est.y_m - s.centre_m[1]];
            let dist = r[0].hypot(r[1]);
            if dist > 0.0 && pull.is_finite() {
                fx -= pull * r[0] / dist;
                fy -= pull * r[1] / dist;
            }
        }
        self.estimator.record_accel(
            now,
            Timestamp(now.0.saturating_add(self.cycle_ns)),
            [fx / self.mass_kg, fy / self.mass_kg],
        );

        let t = &mut self.telemetry;
        t.cycle = cycle;
        t.time_s = now.as_secs_f64();
        t.kind = kind;
        t.mode = mode;
        t.safe_reason = self.safety.reason();
        t.overrun = overrun;
        t.estimate = estimate.unwrap_or_default();
        t.reference = reference;
        t.demand = demand;
        t.delivered = delivered;
        t.valves = valves;
        t.fix_age_s = self.estimator.last_fix_time().map(|f| now.secs_since(f));
        t.fixes_used = used;
        t.fixes_rejected = rejected;
        t.formation = formation_seen;
        t.reel_setpoint = reel_setpoint;
        t.reel_state = reel_state;
        t.reel_state_age_s = reel_state.map(|r| now.secs_since(r.time));
        &self.telemetry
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
                    tracing::debug!(?why, "fix rejected");
                    rejected += 1;
                }
            }
        }
        (used, rejected)
    }
}
