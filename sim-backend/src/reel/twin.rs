//! The reel's simulated twin: two DC motors, the spool whose radius grows as tether winds,
//! the dancer-sprung path between spool and drum, encoder quantisation, strain gauges with
//! offset, scale and noise, and the controller's link watchdog.
//!
//! Torques and shaft speeds are positive reeling in; tether rate is positive paying out.
//! The twin speaks in register values ([`Inputs`], [`Outputs`]) exactly as the real I/O
//! controller does, so the same flight code runs against it in process or over a pty.

use crate::noise::NoiseStream;
use reel_driver::geometry;
use reel_driver::registers::{
    self, ENABLE_A, ENABLE_B, Inputs, Outputs, TaggedInputs, fault, status,
};
use testbed_config::reel::{ReelMotor, ReelRig};

/// What pulls on the tether where it leaves the simulator.
pub trait OuterLoad: Send + std::fmt::Debug {
    /// Outer tension at `time_s` for deployed `length_m` changing at `rate_m_s`, N (>= 0).
    fn tension_n(&mut self, time_s: f64, length_m: f64, rate_m_s: f64) -> f64;
}

impl OuterLoad for Box<dyn OuterLoad> {
    fn tension_n(&mut self, time_s: f64, length_m: f64, rate_m_s: f64) -> f64 {
        (**self).tension_n(time_s, length_m, rate_m_s)
    }
}

/// Why the twin refused a write.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum TwinRefusal {
    /// A register outside the map.
    #[error("illegal data address")]
    IllegalAddress,
    /// A value the controller does not accept (a zero watchdog timeout).
    #[error("illegal data value")]
    IllegalValue,
}

/// The true physical state, for plots and figures (never seen by the flight code).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TwinTruth {
    /// Twin time, s.
    pub time_s: f64,
    /// Outer tension, N.
    pub outer_tension_n: f64,
    /// Inner tension, N.
    pub inner_tension_n: f64,
    /// Deployed length, m.
    pub length_m: f64,
    /// Length rate, m/s, positive paying out.
    pub rate_m_s: f64,
    /// Motor currents A, B, A (reel-in positive).
    pub current_a: [f64; 2],
    /// Current commands in force A, B, mA (zero while a drive is disabled).
    pub command_ma: [i16; 2],
}

#[derive(Clone, Copy, Debug, Default)]
struct Shafts {
    spool_angle_rad: f64,
    spool_rate_rad_s: f64,
    drum_rate_rad_s: f64,
    inner_stretch_m: f64,
    length_m: f64,
}

/// The twin, pulled on by its outer load `L` (a boxed load unless the owner needs to reach
/// its own type, as the formation's tether end does).
#[derive(Debug)]
pub struct ReelTwin<L: OuterLoad = Box<dyn OuterLoad>> {
    rig: ReelRig,
    load: L,
    noise: NoiseStream,
    shafts: Shafts,
    outputs: Outputs,
    request_tag: u16,
    time_s: f64,
    silent_s: f64,
    watchdog_tripped: bool,
    watchdog_trips: u16,
    truth: TwinTruth,
    faults: u16,
    /// Fault bits a fault injection holds up (reported on top of the computed ones).
    forced_faults: u16,
    /// A fault injection's error of the outer gauges (B and C), N.
    outer_gauge_error_n: f64,
    /// Integration time not yet stepped, s (kept so real-time advancing stays exact).
    carry_s: f64,
    record_interval_s: Option<f64>,
    next_record_s: f64,
    record: Vec<TwinTruth>,
}

/// Spool angle at which `wound_m` of tether is on the spool (inverse of the geometry).
fn spool_angle_for(rig: &ReelRig, wound_m: f64) -> f64 {
    let g = rig.spool_growth_m_per_m;
    let r_start = geometry::spool_radius_m(rig, rig.wound_at_zero_count_m);
    let added = wound_m - rig.wound_at_zero_count_m;
    if g * added.abs() < 1e-12 {
        added / r_start
    } else {
        (g * added / r_start).ln_1p() / g
    }
}

fn motor_current(m: &ReelMotor, commanded_a: f64, speed_rad_s: f64, supply_v: f64) -> (f64, bool) {
    // The drive's current loop is fast; it can only push what the supply allows against the
    // back-EMF, and never more than its current limit.
    let back_emf = m.torque_constant_nm_per_a * speed_rad_s;
    let hi = ((supply_v - back_emf) / m.resistance_ohm).min(m.max_current_a);
    let lo = ((-supply_v - back_emf) / m.resistance_ohm).max(-m.max_current_a);
    let i = commanded_a.clamp(lo.min(hi), hi.max(lo));
    (i, (i - commanded_a).abs() > 1e-9)
}

fn friction_nm(m: &ReelMotor, speed_rad_s: f64) -> f64 {
    // tanh keeps Coulomb friction smooth through zero speed for the explicit integrator.
    m.viscous_friction_nm_s_per_rad * speed_rad_s
        + m.coulomb_friction_nm * (speed_rad_s / 0.05).tanh()
}

impl<L: OuterLoad> ReelTwin<L> {
    /// A twin at rest with `initial_length_m` deployed, the inner path at `inner_tension_n`,
    /// brake on and motors off, as the controller powers up.
    pub fn new(
        rig: &ReelRig,
        initial_length_m: f64,
        inner_tension_n: f64,
        load: L,
        seed: u64,
    ) -> Self {
        let wound = (rig.tether_total_length_m - initial_length_m).max(0.0);
        let shafts = Shafts {
            spool_angle_rad: spool_angle_for(rig, wound),
            spool_rate_rad_s: 0.0,
            drum_rate_rad_s: 0.0,
            inner_stretch_m: inner_tension_n.max(0.0) / rig.twin.inner_path_stiffness_n_per_m,
            length_m: initial_length_m,
        };
        let mut twin = Self {
            rig: rig.clone(),
            load,
            noise: NoiseStream::from_seed(seed),
            shafts,
            outputs: Outputs::safe(rig.link.watchdog_timeout_ms),
            request_tag: 0,
            time_s: 0.0,
            silent_s: 0.0,
            watchdog_tripped: false,
            watchdog_trips: 0,
            truth: TwinTruth::default(),
            faults: 0,
            forced_faults: 0,
            outer_gauge_error_n: 0.0,
            carry_s: 0.0,
            record_interval_s: None,
            next_record_s: 0.0,
            record: Vec::new(),
        };
        // The sensors must read the resting state from the first sample on.
        let inner = twin.inner_tension(0.0);
        let outer = twin.load.tension_n(0.0, initial_length_m, 0.0).max(0.0);
        twin.truth = twin.compute_truth(outer, inner);
        twin
    }

    /// A fault: the controller reports its drive-supply fault bit (`on`) or stops.
    pub fn force_supply_fault(&mut self, on: bool) {
        self.forced_faults = if on { fault::SUPPLY } else { 0 };
    }

    /// A fault: the outer gauges (B and C) read `error_n` off the true tension (0: none).
    pub fn set_outer_gauge_error(&mut self, error_n: f64) {
        self.outer_gauge_error_n = if error_n.is_finite() { error_n } else { 0.0 };
    }

    /// The outer load, to update what it pulls with between steps.
    pub fn load_mut(&mut self) -> &mut L {
        &mut self.load
    }

    /// The true state now.
    pub fn truth(&self) -> TwinTruth {
        self.truth
    }

    /// The outputs in force (after any watchdog trip).
    pub fn outputs(&self) -> Outputs {
        self.outputs
    }

    /// Whether the link watchdog has stopped the motors.
    pub fn watchdog_tripped(&self) -> bool {
        self.watchdog_tripped
    }

    fn inner_tension(&self, stretch_rate: f64) -> f64 {
        let t = &self.rig.twin;
        if self.shafts.inner_stretch_m <= 0.0 {
            0.0
        } else {
            (t.inner_path_stiffness_n_per_m * self.shafts.inner_stretch_m
                + t.inner_path_damping_n_s_per_m * stretch_rate)
                .max(0.0)
        }
    }

    fn spool_radius(&self) -> f64 {
        let wound = geometry::wound_length_m(&self.rig, self.shafts.spool_angle_rad);
        geometry::spool_radius_m(&self.rig, wound)
    }

    fn compute_truth(&mut self, outer: f64, inner: f64) -> TwinTruth {
        TwinTruth {
            time_s: self.time_s,
            outer_tension_n: outer,
            inner_tension_n: inner,
            length_m: self.shafts.length_m,
            rate_m_s: -self.rig.drum_radius_m * self.shafts.drum_rate_rad_s,
            current_a: self.truth.current_a,
            command_ma: [0, 0],
        }
    }

    /// Keep the true state every `interval_s` of twin time from now on.
    pub fn record_every(&mut self, interval_s: f64) {
        self.record_interval_s = Some(interval_s.max(1e-6));
        self.next_record_s = self.time_s;
    }

    /// The recorded true states so far (emptied).
    pub fn take_record(&mut self) -> Vec<TwinTruth> {
        std::mem::take(&mut self.record)
    }

    /// Advance by `dt_s` in integration steps; a remainder shorter than a step is carried.
    pub fn advance(&mut self, dt_s: f64) {
        let step = self.rig.twin.integration_step_ms * 1e-3;
        self.carry_s += dt_s.max(0.0);
        while self.carry_s >= step {
            self.carry_s -= step;
            self.step(step);
        }
    }

    /// Advance until twin time reaches `time_s` (no-op if already there).
    pub fn advance_to(&mut self, time_s: f64) {
        let step = self.rig.twin.integration_step_ms * 1e-3;
        while self.time_s + 0.5 * step < time_s {
            self.step(step);
        }
    }

    /// Twin time, s.
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    fn step(&mut self, dt: f64) {
        let rig = &self.rig;
        // The watchdog: silence longer than the timeout stops the motors, brake on.
        self.silent_s += dt;
        if !self.watchdog_tripped && self.silent_s * 1e3 > f64::from(self.outputs.watchdog_ms) {
            self.watchdog_tripped = true;
            self.watchdog_trips = self.watchdog_trips.wrapping_add(1);
            self.outputs = Outputs::safe(self.outputs.watchdog_ms);
            tracing::warn!(
                time_s = self.time_s,
                "reel twin: link watchdog tripped, motors off, brake on"
            );
        }
        let r_s = self.spool_radius();
        let r_d = rig.drum_radius_m;
        let s = self.shafts;
        let stretch_rate = r_s * s.spool_rate_rad_s - r_d * s.drum_rate_rad_s;
        let inner = self.inner_tension(stretch_rate);
        let length_rate = -r_d * s.drum_rate_rad_s;
        let outer = self
            .load
            .tension_n(self.time_s, s.length_m, length_rate)
            .max(0.0);

        let command = |bit: u16, ma: i16| {
            if self.outputs.enable & bit != 0 {
                f64::from(ma) / registers::MA_PER_A
            } else {
                0.0
            }
        };
        let supply = rig.twin.supply_voltage_v;
        let (i_a, lim_a) = motor_current(
            &rig.motor_a,
            command(ENABLE_A, self.outputs.command_ma[0]),
            s.spool_rate_rad_s,
            supply,
        );
        let (i_b, lim_b) = motor_current(
            &rig.motor_b,
            command(ENABLE_B, self.outputs.command_ma[1]),
            s.drum_rate_rad_s,
            supply,
        );
        let mut faults = 0;
        if lim_a {
            faults |= fault::MOTOR_A_CURRENT_LIMIT;
        }
        if lim_b {
            faults |= fault::MOTOR_B_CURRENT_LIMIT;
        }
        self.faults = faults | (self.faults & fault::GAUGE_SATURATED);

        let mut next = s;
        if self.outputs.brake {
            next.spool_rate_rad_s = 0.0;
            next.drum_rate_rad_s = 0.0;
        } else {
            let torque_a = rig.motor_a.torque_constant_nm_per_a * i_a
                - inner * r_s
                - friction_nm(&rig.motor_a, s.spool_rate_rad_s);
            let torque_b = rig.motor_b.torque_constant_nm_per_a * i_b + inner * r_d
                - outer * r_d
                - friction_nm(&rig.motor_b, s.drum_rate_rad_s);
            // Semi-implicit Euler: rates first, then positions with the new rates.
            next.spool_rate_rad_s += torque_a / rig.motor_a.inertia_kg_m2 * dt;
            next.drum_rate_rad_s += torque_b / rig.motor_b.inertia_kg_m2 * dt;
        }
        next.spool_angle_rad += next.spool_rate_rad_s * dt;
        next.inner_stretch_m += (r_s * next.spool_rate_rad_s - r_d * next.drum_rate_rad_s) * dt;
        next.length_m -= r_d * next.drum_rate_rad_s * dt;
        next.length_m = next.length_m.clamp(0.0, rig.tether_total_length_m);
        self.shafts = next;
        self.time_s += dt;
        self.truth = TwinTruth {
            time_s: self.time_s,
            outer_tension_n: outer,
            inner_tension_n: inner,
            length_m: next.length_m,
            rate_m_s: -r_d * next.drum_rate_rad_s,
            current_a: [i_a, i_b],
            command_ma: [
                if self.outputs.enable & ENABLE_A != 0 {
                    self.outputs.command_ma[0]
                } else {
                    0
                },
                if self.outputs.enable & ENABLE_B != 0 {
                    self.outputs.command_ma[1]
                } else {
                    0
                },
            ],
        };
        if let Some(interval) = self.record_interval_s {
            if self.time_s + 1e-9 >= self.next_record_s {
                self.record.push(self.truth);
                self.next_record_s += interval;
            }
        }
    }

    /// The master was heard: the watchdog restarts.
    pub fn heard_master(&mut self) {
        self.silent_s = 0.0;
    }

    /// Sample every sensor, as the controller does when its inputs are read.
    pub fn read_inputs(&mut self) -> Inputs {
        let rig = &self.rig;
        let t = &rig.twin;
        let truth = self.truth;
        let mut saturated = false;
        let mut gauge = |i: usize, tension: f64, noise: &mut NoiseStream| {
            let raw = t.gauge_offset_counts[i]
                + t.gauge_scale_counts_per_n[i] * tension
                + noise.normal(t.gauge_noise_counts);
            let counts = raw.round();
            if !(0.0..=65535.0).contains(&counts) {
                saturated = true;
            }
            counts.clamp(0.0, 65535.0) as u16
        };
        let outer_read_n = truth.outer_tension_n + self.outer_gauge_error_n;
        let gauges = [
            gauge(0, truth.inner_tension_n, &mut self.noise),
            gauge(1, outer_read_n, &mut self.noise),
            gauge(2, outer_read_n, &mut self.noise),
        ];
        if saturated {
            self.faults |= fault::GAUGE_SATURATED;
        } else {
            self.faults &= !fault::GAUGE_SATURATED;
        }
        let counts_per_rad = rig.encoder_counts_per_rev / std::f64::consts::TAU;
        let encoder = (self.shafts.spool_angle_rad * counts_per_rad).floor();
        let encoder = encoder.clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32;
        let layer_mm = (self.spool_radius() - rig.spool_core_radius_m) * 1e3;
        let laser = ((rig.laser_empty_spool_mm - layer_mm) * registers::LASER_COUNTS_PER_MM)
            .round()
            .clamp(0.0, 65535.0) as u16;
        let current = |a: f64| {
            let q = (a / t.current_resolution_a).round() * t.current_resolution_a;
            registers::amps_to_ma(q)
        };
        let mut st = 0;
        if self.outputs.enable & ENABLE_A != 0 {
            st |= status::MOTOR_A_ENABLED;
        }
        if self.outputs.enable & ENABLE_B != 0 {
            st |= status::MOTOR_B_ENABLED;
        }
        if self.outputs.brake {
            st |= status::BRAKE_ENGAGED;
        }
        if self.watchdog_tripped {
            st |= status::WATCHDOG_TRIPPED;
        }
        Inputs {
            gauge_counts: gauges,
            encoder_count: encoder,
            laser_counts: laser,
            current_ma: [current(truth.current_a[0]), current(truth.current_a[1])],
            supply_mv: (t.supply_voltage_v * registers::MV_PER_V)
                .round()
                .clamp(0.0, 65535.0) as u16,
            status: st,
            faults: self.faults | self.forced_faults,
            watchdog_trips: self.watchdog_trips,
        }
    }

    /// Sample every sensor with the request tag in force, as the controller serves its input
    /// registers (the block and [`registers::input::TAG_ECHO`]).
    pub fn read_tagged_inputs(&mut self) -> TaggedInputs {
        TaggedInputs {
            inputs: self.read_inputs(),
            tag_echo: self.request_tag,
        }
    }

    /// The request tag last written.
    pub fn request_tag(&self) -> u16 {
        self.request_tag
    }

    /// Write holding registers starting at `address` (a partial block keeps the rest). A
    /// write that touches the output block applies the outputs and clears a watchdog trip; a
    /// write of [`registers::holding::REQUEST_TAG`] alone changes only the tag.
    pub fn write_holding(&mut self, address: u16, words: &[u16]) -> Result<(), TwinRefusal> {
        let end = usize::from(address) + words.len();
        if words.is_empty() || end > usize::from(registers::HOLDING_MAP_COUNT) {
            return Err(TwinRefusal::IllegalAddress);
        }
        let mut block = self.holding_words();
        block[usize::from(address)..end].copy_from_slice(words);
        let tag = block[usize::from(registers::holding::REQUEST_TAG)];
        if usize::from(address) < usize::from(registers::HOLDING_COUNT) {
            let outputs = Outputs::decode(&block[..usize::from(registers::HOLDING_COUNT)])
                .map_err(|_| TwinRefusal::IllegalAddress)?;
            if outputs.watchdog_ms == 0 {
                return Err(TwinRefusal::IllegalValue);
            }
            self.outputs = outputs;
            self.watchdog_tripped = false;
        }
        self.request_tag = tag;
        Ok(())
    }

    fn holding_words(&self) -> [u16; registers::HOLDING_MAP_COUNT as usize] {
        let mut block = [0u16; registers::HOLDING_MAP_COUNT as usize];
        block[..usize::from(registers::HOLDING_COUNT)].copy_from_slice(&self.outputs.encode());
        block[usize::from(registers::holding::REQUEST_TAG)] = self.request_tag;
        block
    }

    /// Read holding registers back (the read/write registers; the input mirror is served by
    /// the slave, which samples the sensors for it).
    pub fn read_holding(&self, address: u16, count: u16) -> Result<Vec<u16>, TwinRefusal> {
        let end = usize::from(address) + usize::from(count);
        if count == 0 || end > usize::from(registers::HOLDING_MAP_COUNT) {
            return Err(TwinRefusal::IllegalAddress);
        }
        Ok(self.holding_words()[usize::from(address)..end].to_vec())
    }
}
