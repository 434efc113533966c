//! One simulator's flight software as pure computation: sensors in, valve schedule and
//! telemetry out. No I/O, no allocation per cycle.

use crate::allocation::{AllocationError, Allocator};
use crate::control::{
    AttitudeController, CYCLES_PER_KIND, PositionController, body_to_floor, floor_to_body,
};
use crate::estimator::Estimator;
use crate::reference::ReferenceTrajectory;
use crate::safety::{Mode, SafeReason, SafetyInputs, SafetyLimits, SafetyMonitor};
use crate::telemetry::{CycleKind, CycleTelemetry, Wrench};
use core::time::Duration;
use rig_api::{GyroSample, PoseFix, Timestamp, ValveCommand};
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
        })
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

        let reference = self.reference.sample(now.as_secs_f64());
        let mut demand = Wrench::default();
        let mut valves = ValveCommand::all_closed(cycle, now);
        let mut delivered = Wrench::default();
        if let (Mode::Active, Some(est)) = (mode, estimate.as_ref()) {
            let dt_s = CYCLES_PER_KIND * self.cycle_ns as f64 * 1e-9;
            demand = match kind {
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

        // The estimator predicts delayed fixes with what the thrusters were told to do.
        let heading = estimate.map_or(0.0, |e| e.heading_rad);
        let [fx, fy] = body_to_floor([delivered.fx_n, delivered.fy_n], heading);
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
