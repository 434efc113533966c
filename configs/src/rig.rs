//! The rig: floor, simulator bodies, thrusters, sensors and the air supply (SPEC section 1).

use crate::validate::Checker;
use serde::{Deserialize, Serialize};

/// Everything physical about the testbed that the software needs to know.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Rig {
    /// The flat floor.
    pub floor: Floor,
    /// Control-loop timing.
    pub timing: Timing,
    /// Each simulator's rigid body (the three are built alike).
    pub body: Body,
    /// Valve behaviour common to every thruster.
    pub valves: Valves,
    /// The eight thrusters, in body frame. Index order is the valve output order.
    pub thrusters: Vec<Thruster>,
    /// The on-board air tank.
    pub air: AirSupply,
    /// The attitude sensor's error model.
    pub gyro: GyroModel,
    /// The camera position fixes' error model.
    pub camera: CameraFixModel,
    /// Disturbances of the floor and the air bearings, for the simulated plant.
    pub plant: PlantModel,
    /// Fault limits the on-board program acts on.
    pub safety: Safety,
    /// The simulators on the rig.
    pub simulators: Vec<SimulatorRig>,
    /// The tether reel mechanism, where the rig has one.
    #[serde(default)]
    pub reel: Option<crate::reel::ReelRig>,
    /// The tethers between the simulators, for the simulated plant, where the rig has them.
    #[serde(default)]
    pub tether: Option<crate::tether::TetherModel>,
}

/// The floor: x along the long side, y along the short side, origin at a corner.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Floor {
    /// Extent along x, m.
    pub length_x_m: f64,
    /// Extent along y, m.
    pub width_y_m: f64,
}

/// Control-loop timing.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Timing {
    /// Control cycle, ms (the paper's rig: 60).
    pub control_cycle_ms: u32,
    /// PWM edge resolution inside a cycle, ms.
    pub pwm_resolution_ms: u32,
    /// Cycles without a fresh valve schedule after which the valve backend closes every valve.
    pub valve_deadman_cycles: u32,
}

/// A simulator's rigid body on the air bearings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Body {
    /// Mass, kg.
    pub mass_kg: f64,
    /// Moment of inertia about the vertical axis, kg m^2.
    pub inertia_kg_m2: f64,
    /// Half the side of the square footprint, m (contact with a floor edge).
    pub half_size_m: f64,
}

/// Valve behaviour common to every thruster.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Valves {
    /// Shortest pulse worth commanding, ms; shorter demands are dropped and carried over.
    pub min_on_time_ms: u32,
    /// Real-time HIL: the simulated valve board cuts a simulator's valve power when no
    /// heartbeat has arrived for this long, ms (positive, at most 120).
    #[serde(default = "default_watchdog_timeout_ms")]
    pub watchdog_timeout_ms: f64,
}

/// The valve-power watchdog's timeout shipped in `rig.toml`, ms.
pub const DEFAULT_WATCHDOG_TIMEOUT_MS: f64 = 100.0;

/// Longest valve-power watchdog timeout accepted, ms: two 60 ms cycles.
pub const MAX_WATCHDOG_TIMEOUT_MS: f64 = 120.0;

fn default_watchdog_timeout_ms() -> f64 {
    DEFAULT_WATCHDOG_TIMEOUT_MS
}

/// One cold-gas thruster.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Thruster {
    /// Name on the wiring diagram.
    pub name: String,
    /// Nozzle position in the body frame, m.
    pub position_m: [f64; 2],
    /// Direction of the force on the body, body frame (normalised on load).
    pub direction: [f64; 2],
    /// Thrust when open, N.
    pub thrust_n: f64,
    /// Delay from the command to open until thrust, ms.
    pub open_delay_ms: f64,
    /// Delay from the command to close until thrust stops, ms.
    pub close_delay_ms: f64,
}

impl Thruster {
    /// The unit force direction.
    pub fn unit_direction(&self) -> [f64; 2] {
        let n = self.direction[0].hypot(self.direction[1]);
        [self.direction[0] / n, self.direction[1] / n]
    }

    /// Torque about the body centre for a unit force along the direction, m.
    pub fn lever_m(&self) -> f64 {
        let [dx, dy] = self.unit_direction();
        self.position_m[0] * dy - self.position_m[1] * dx
    }
}

/// The on-board air tank feeding thrusters and bearings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AirSupply {
    /// Tank volume, litres.
    pub tank_volume_l: f64,
    /// Fill pressure, MPa.
    pub tank_pressure_mpa: f64,
    /// Gas temperature, K.
    pub gas_temperature_k: f64,
    /// Specific gas constant, J/(kg K) (air: 287).
    pub gas_constant_j_per_kg_k: f64,
    /// Thruster specific impulse, s (mass flow = thrust / (Isp g0)).
    pub specific_impulse_s: f64,
    /// Air the bearings take while the body floats, g/s (the on-board air estimate counts
    /// it; the simulated plant does not model the bearings' flow).
    pub bearing_flow_g_per_s: f64,
}

impl AirSupply {
    /// Mass of gas in a full tank, kg (ideal gas).
    pub fn tank_gas_kg(&self) -> f64 {
        self.tank_pressure_mpa * 1e6 * self.tank_volume_l * 1e-3
            / (self.gas_constant_j_per_kg_k * self.gas_temperature_k)
    }
}

/// Error model of the on-board fibre-optic gyro.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GyroModel {
    /// Output rate, Hz.
    pub sample_rate_hz: f64,
    /// Angle random walk, deg/sqrt(h).
    pub angle_random_walk_deg_per_sqrt_h: f64,
    /// Bias instability (random-walk strength of the bias), deg/h per sqrt(h).
    pub bias_walk_deg_per_h_per_sqrt_h: f64,
    /// One-sigma turn-on bias, deg/h.
    pub turn_on_bias_deg_per_h: f64,
    /// Output quantisation of the rate, deg/s per count.
    pub rate_quantum_deg_s: f64,
    /// How the on-board driver reads it and when it calls it unhealthy.
    pub link: GyroLink,
}

/// The gyro's serial line as the on-board driver sees it (port and baud rate are the PC's,
/// in its on-board file).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GyroLink {
    /// How long one read waits before the reader checks for staleness and stop, ms.
    pub read_timeout_ms: f64,
    /// No valid message for longer than this counts a stale period, ms.
    pub stale_after_ms: f64,
    /// This many messages in a row with the same sequence counter mark the gyro dead.
    pub frozen_messages: u32,
    /// Wait between attempts to reopen a failed port, ms.
    pub reopen_interval_ms: f64,
}

/// Error model of the camera position fixes as delivered on board.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraFixModel {
    /// Fix rate, Hz.
    pub rate_hz: f64,
    /// Capture-to-arrival latency on board, ms.
    pub latency_ms: f64,
    /// One-sigma position noise per axis, m.
    pub position_noise_m: f64,
    /// One-sigma heading noise, deg.
    pub heading_noise_deg: f64,
    /// Probability that a fix is lost, 0..1.
    pub dropout_probability: f64,
}

/// Disturbances the simulated plant applies.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantModel {
    /// Integration step, ms (1 or finer).
    pub integration_step_ms: f64,
    /// Residual air-bearing drag, N per m/s.
    pub linear_drag_n_per_m_s: f64,
    /// Residual rotational drag, N m per rad/s.
    pub angular_drag_nm_per_rad_s: f64,
    /// Floor slope along x and y, mrad (down-slope acceleration = g * slope).
    pub floor_tilt_mrad: [f64; 2],
}

/// Fault limits.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Safety {
    /// Oldest camera fix the controller may fly on, ms; older trips the safe mode.
    pub fix_timeout_ms: f64,
    /// Oldest gyro sample the controller may fly on, ms.
    pub gyro_timeout_ms: f64,
    /// Distance from a floor edge below which the safe mode trips, m.
    pub edge_margin_m: f64,
    /// Oldest reel measurement formation mode may fly on, ms: an older one counts as none,
    /// and none for this long while active trips the safe mode.
    pub reel_timeout_ms: f64,
    /// Longest gap between two control cycles, ms: a longer one (the program was stopped,
    /// a debugger held it, the machine starved it) trips the safe mode, so a loop that comes
    /// back never flies on what it planned before the gap.
    pub loop_stall_ms: f64,
    /// Braking plans with this fraction of the position controller's force limit (averaged
    /// over the alternate cycles), for valve spread and floor tilt; 0..1.
    pub braking_authority_fraction: f64,
    /// Distance kept between the predicted stopping point and a keep-out line, m.
    pub braking_margin_m: f64,
    /// Braking ends (SafeHold) once the estimated speed is below this, m/s.
    pub braking_rest_speed_m_s: f64,
    /// Braking that finds no rest within this time ends in SafeHold anyway, ms.
    pub braking_timeout_ms: f64,
    /// Braking needs a fix at most this old; with an older one the valves close instead, ms.
    pub brake_fix_age_ms: f64,
    /// This many overrun cycles in a row trip SafeHold.
    pub overrun_streak: u32,
    /// A cycle that woke later than this after its deadline counts as overrun too (a
    /// starved CPU delays the wake-up rather than the work), ms.
    pub late_cycle_ms: f64,
    /// Running: no ground-station HEARTBEAT for this long trips SafeHold, ms.
    pub ground_heartbeat_timeout_ms: f64,
    /// Estimated air left below this fraction of a full tank trips SafeHold (the rest keeps
    /// the air bearings floating while the body stops); 0..1.
    pub air_reserve_fraction: f64,
    /// Formation: outer tension below this for longer than the grace trips SafeHold, N.
    pub tension_low_n: f64,
    /// Formation: outer tension above this for longer than the grace trips SafeHold, N.
    pub tension_high_n: f64,
    /// How long tension may stay outside its limits, ms (the reel's own slack and
    /// over-tension reactions get this long first).
    pub tension_grace_ms: f64,
    /// Formation: a peer's HEARTBEAT older than this counts as the peer silent, ms.
    pub peer_timeout_ms: f64,
    /// Re-arm of a single simulator: the slew back to its reference moves at most this fast
    /// on average, m/s ...
    pub rearm_speed_m_s: f64,
    /// ... and turns at most this fast on average, deg/s ...
    pub rearm_turn_rate_deg_s: f64,
    /// ... and takes at least this long, s.
    pub rearm_min_slew_s: f64,
    /// Largest heading step a step test may command, deg.
    pub step_heading_max_deg: f64,
    /// Largest position step a step test may command, m (the target must also stay inside
    /// the keep-out lines).
    pub step_position_max_m: f64,
    /// Largest tension step a step test may command, N (the command must also stay inside
    /// `tension_low_n`..`tension_high_n`).
    pub step_tension_max_n: f64,
}

/// One simulator on the rig.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimulatorRig {
    /// Simulator id, 1-based.
    pub id: u8,
}

impl Rig {
    /// The control cycle, s.
    pub fn cycle_s(&self) -> f64 {
        f64::from(self.timing.control_cycle_ms) * 1e-3
    }

    pub(crate) fn check(&self, c: &mut Checker) {
        c.positive("floor.length_x_m", self.floor.length_x_m);
        c.positive("floor.width_y_m", self.floor.width_y_m);

        let t = &self.timing;
        if t.control_cycle_ms == 0 {
            c.fail("timing.control_cycle_ms", "must be greater than 0");
        }
        if t.pwm_resolution_ms == 0 || t.pwm_resolution_ms > t.control_cycle_ms {
            c.fail(
                "timing.pwm_resolution_ms",
                "must be between 1 and the control cycle",
            );
        } else if t.control_cycle_ms % t.pwm_resolution_ms != 0 {
            c.fail(
                "timing.pwm_resolution_ms",
                "must divide the control cycle exactly",
            );
        }
        if t.valve_deadman_cycles == 0 {
            c.fail("timing.valve_deadman_cycles", "must be at least 1");
        }

        c.positive("body.mass_kg", self.body.mass_kg);
        c.positive("body.inertia_kg_m2", self.body.inertia_kg_m2);
        c.positive("body.half_size_m", self.body.half_size_m);

        if self.valves.min_on_time_ms >= t.control_cycle_ms {
            c.fail(
                "valves.min_on_time_ms",
                format!(
                    "minimum on-time {} ms must be shorter than the control cycle ({} ms)",
                    self.valves.min_on_time_ms, t.control_cycle_ms
                ),
            );
        }

        let w = self.valves.watchdog_timeout_ms;
        if c.finite("valves.watchdog_timeout_ms", w) && !(w > 0.0 && w <= MAX_WATCHDOG_TIMEOUT_MS) {
            c.fail(
                "valves.watchdog_timeout_ms",
                format!("must be positive and at most {MAX_WATCHDOG_TIMEOUT_MS} ms, got {w}"),
            );
        }

        if self.thrusters.len() != rig_api::THRUSTER_COUNT {
            c.fail(
                "thrusters",
                format!(
                    "the valve bank drives exactly {} thrusters, found {}",
                    rig_api::THRUSTER_COUNT,
                    self.thrusters.len()
                ),
            );
        }
        for (i, th) in self.thrusters.iter().enumerate() {
            let key = |f: &str| format!("thrusters[{i}].{f}");
            for (axis, v) in th.position_m.iter().enumerate() {
                c.finite(&format!("{}[{axis}]", key("position_m")), *v);
            }
            let n = th.direction[0].hypot(th.direction[1]);
            if !n.is_finite() || n < 1e-9 {
                c.fail(
                    key("direction"),
                    "must be a non-zero direction (got a zero or non-finite vector)",
                );
            }
            c.positive(&key("thrust_n"), th.thrust_n);
            c.non_negative(&key("open_delay_ms"), th.open_delay_ms);
            c.non_negative(&key("close_delay_ms"), th.close_delay_ms);
            let cycle = f64::from(t.control_cycle_ms);
            if th.open_delay_ms >= cycle || th.close_delay_ms >= cycle {
                c.fail(
                    key("open_delay_ms"),
                    "valve delays must be shorter than a cycle",
                );
            }
        }

        let a = &self.air;
        c.positive("air.tank_volume_l", a.tank_volume_l);
        c.positive("air.tank_pressure_mpa", a.tank_pressure_mpa);
        c.positive("air.gas_temperature_k", a.gas_temperature_k);
        c.positive("air.gas_constant_j_per_kg_k", a.gas_constant_j_per_kg_k);
        c.positive("air.specific_impulse_s", a.specific_impulse_s);
        c.non_negative("air.bearing_flow_g_per_s", a.bearing_flow_g_per_s);

        let g = &self.gyro;
        c.positive("gyro.sample_rate_hz", g.sample_rate_hz);
        c.non_negative(
            "gyro.angle_random_walk_deg_per_sqrt_h",
            g.angle_random_walk_deg_per_sqrt_h,
        );
        c.non_negative(
            "gyro.bias_walk_deg_per_h_per_sqrt_h",
            g.bias_walk_deg_per_h_per_sqrt_h,
        );
        c.non_negative("gyro.turn_on_bias_deg_per_h", g.turn_on_bias_deg_per_h);
        c.non_negative("gyro.rate_quantum_deg_s", g.rate_quantum_deg_s);
        c.positive("gyro.link.read_timeout_ms", g.link.read_timeout_ms);
        c.positive("gyro.link.stale_after_ms", g.link.stale_after_ms);
        c.positive("gyro.link.reopen_interval_ms", g.link.reopen_interval_ms);
        if g.link.frozen_messages < 2 {
            c.fail(
                "gyro.link.frozen_messages",
                format!("must be at least 2, got {}", g.link.frozen_messages),
            );
        }

        let cam = &self.camera;
        c.positive("camera.rate_hz", cam.rate_hz);
        c.non_negative("camera.latency_ms", cam.latency_ms);
        c.non_negative("camera.position_noise_m", cam.position_noise_m);
        c.non_negative("camera.heading_noise_deg", cam.heading_noise_deg);
        c.in_range(
            "camera.dropout_probability",
            cam.dropout_probability,
            0.0,
            1.0,
        );

        let p = &self.plant;
        c.in_range(
            "plant.integration_step_ms",
            p.integration_step_ms,
            1e-3,
            1.0,
        );
        c.non_negative("plant.linear_drag_n_per_m_s", p.linear_drag_n_per_m_s);
        c.non_negative(
            "plant.angular_drag_nm_per_rad_s",
            p.angular_drag_nm_per_rad_s,
        );
        for (axis, v) in p.floor_tilt_mrad.iter().enumerate() {
            c.in_range(&format!("plant.floor_tilt_mrad[{axis}]"), *v, -50.0, 50.0);
        }

        let s = &self.safety;
        c.positive("safety.fix_timeout_ms", s.fix_timeout_ms);
        c.positive("safety.gyro_timeout_ms", s.gyro_timeout_ms);
        c.non_negative("safety.edge_margin_m", s.edge_margin_m);
        c.positive("safety.reel_timeout_ms", s.reel_timeout_ms);
        c.positive("safety.loop_stall_ms", s.loop_stall_ms);
        c.in_range(
            "safety.braking_authority_fraction",
            s.braking_authority_fraction,
            0.05,
            1.0,
        );
        c.non_negative("safety.braking_margin_m", s.braking_margin_m);
        c.positive("safety.braking_rest_speed_m_s", s.braking_rest_speed_m_s);
        c.positive("safety.braking_timeout_ms", s.braking_timeout_ms);
        c.positive("safety.brake_fix_age_ms", s.brake_fix_age_ms);
        if s.overrun_streak == 0 {
            c.fail("safety.overrun_streak", "must be at least 1".to_string());
        }
        c.positive("safety.late_cycle_ms", s.late_cycle_ms);
        if s.late_cycle_ms >= f64::from(self.timing.control_cycle_ms) {
            c.fail(
                "safety.late_cycle_ms",
                format!(
                    "must be shorter than a cycle (timing.control_cycle_ms = {}), got {}",
                    self.timing.control_cycle_ms, s.late_cycle_ms
                ),
            );
        }
        c.positive(
            "safety.ground_heartbeat_timeout_ms",
            s.ground_heartbeat_timeout_ms,
        );
        c.in_range(
            "safety.air_reserve_fraction",
            s.air_reserve_fraction,
            0.0,
            1.0,
        );
        c.non_negative("safety.tension_low_n", s.tension_low_n);
        c.positive("safety.tension_high_n", s.tension_high_n);
        if s.tension_low_n >= s.tension_high_n {
            c.fail(
                "safety.tension_low_n",
                format!(
                    "must be below safety.tension_high_n ({}), got {}",
                    s.tension_high_n, s.tension_low_n
                ),
            );
        }
        c.positive("safety.tension_grace_ms", s.tension_grace_ms);
        c.positive("safety.peer_timeout_ms", s.peer_timeout_ms);
        c.positive("safety.rearm_speed_m_s", s.rearm_speed_m_s);
        c.positive("safety.rearm_turn_rate_deg_s", s.rearm_turn_rate_deg_s);
        c.non_negative("safety.rearm_min_slew_s", s.rearm_min_slew_s);
        c.in_range(
            "safety.step_heading_max_deg",
            s.step_heading_max_deg,
            0.0,
            90.0,
        );
        c.in_range(
            "safety.step_position_max_m",
            s.step_position_max_m,
            0.0,
            1.0,
        );
        c.in_range("safety.step_tension_max_n", s.step_tension_max_n, 0.0, 5.0);
        if s.loop_stall_ms.is_finite() && s.loop_stall_ms <= f64::from(self.timing.control_cycle_ms)
        {
            c.fail(
                "safety.loop_stall_ms",
                format!(
                    "must be longer than one control cycle ({} ms), got {}",
                    self.timing.control_cycle_ms, s.loop_stall_ms
                ),
            );
        }

        if self.simulators.is_empty() {
            c.fail("simulators", "at least one simulator is needed");
        }
        for (i, s) in self.simulators.iter().enumerate() {
            if s.id == 0 {
                c.fail(format!("simulators[{i}].id"), "ids start at 1");
            }
            if self.simulators[..i].iter().any(|o| o.id == s.id) {
                c.fail(
                    format!("simulators[{i}].id"),
                    format!("id {} is used twice", s.id),
                );
            }
        }
        if let Some(r) = &self.reel {
            r.check(c);
        }
        if let Some(t) = &self.tether {
            t.check(c);
        }
    }
}
