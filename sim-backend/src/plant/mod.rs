//! The simulated plant: one planar rigid body per simulator on the floor, its eight thrusters
//! with their valve delays, the air-bearing drag and floor tilt, the floor edges, and the
//! gyro and camera-fix sensor models, integrated together on one clock.
//!
//! Time advances in fixed RK4 steps of `plant.integration_step_ms`, split exactly at every
//! valve edge (command edge plus its delay), sensor sample and deadman deadline, so thrust
//! starts and stops at its exact time and every sensor sees the truth at its exact instant.
//! Nothing allocates while advancing.
//!
//! The plant knows nothing of tethers: whatever else pulls on the bodies (the formation's
//! lines, in [`crate::world`]) plugs in through [`ExternalLoads`], stepped on the plant's grid.

mod body;
mod camera;
mod floor;
mod gyro;
mod valves;

pub use body::{ExternalWrench, STANDARD_GRAVITY_M_S2};
pub use floor::Wall;

use crate::noise::{NoiseStream, StreamKind};
use body::{BodyParams, BodyState};
use camera::CameraFixSource;
use floor::FloorBounds;
use gyro::GyroSensor;
use rig_api::planar::BodyKinematics;
use rig_api::{GyroSample, PoseFix, THRUSTER_COUNT, Timestamp, ValveCommand, ValveError};
use testbed_config::LoadedScenario;
use valves::{TrueThruster, ValveModel};

/// Why a world could not be built from a scenario.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PlantError {
    /// The rig does not have one thruster per valve output.
    #[error("the rig lists {found} thrusters; the valve bank drives exactly {expected}")]
    ThrusterCount {
        /// Thrusters in the rig file.
        found: usize,
        /// Valve outputs.
        expected: usize,
    },
    /// A simulator's true thrust scale does not have one value per thruster.
    #[error("simulator {simulator}: true_thrust_scale has {found} values, needs {expected}")]
    ThrustScaleLength {
        /// The simulator.
        simulator: u8,
        /// Values given.
        found: usize,
        /// Values needed.
        expected: usize,
    },
    /// A number the plant needs is out of its range.
    #[error("{key}: {reason}")]
    Invalid {
        /// The configuration key.
        key: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The scenario names the same simulator twice.
    #[error("simulator {0} appears twice in the scenario")]
    DuplicateSimulator(u8),
}

/// The true state of one simulator now.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BodyTruth {
    /// Position along the floor's long side, m.
    pub x_m: f64,
    /// Position along the floor's short side, m.
    pub y_m: f64,
    /// Heading, rad, counter-clockwise from the floor's x axis, unwrapped.
    pub heading_rad: f64,
    /// Velocity along x, m/s.
    pub vx_m_s: f64,
    /// Velocity along y, m/s.
    pub vy_m_s: f64,
    /// Angular rate, rad/s, counter-clockwise positive.
    pub rate_rad_s: f64,
    /// Net force on the body now (thrust, drag, tilt), floor frame x, N.
    pub force_x_n: f64,
    /// Net force on the body now, floor frame y, N.
    pub force_y_n: f64,
    /// Net torque on the body now (thrust, drag), N m.
    pub torque_nm: f64,
    /// Whether the footprint touches a floor edge.
    pub in_contact: bool,
}

impl BodyTruth {
    /// Position, velocity, heading and rate: what a line tied to the body needs.
    pub fn kinematics(&self) -> BodyKinematics {
        BodyKinematics {
            position_m: [self.x_m, self.y_m],
            velocity_m_s: [self.vx_m_s, self.vy_m_s],
            heading_rad: self.heading_rad,
            rate_rad_s: self.rate_rad_s,
        }
    }
}

/// Something outside the plant that pulls on the bodies, such as the formation's tethers.
///
/// The plant calls [`ExternalLoads::step`] once per integration grid step, before it
/// integrates that step, with every body's state at the step's start; the wrench each body
/// gets back acts on it, constant, over the step.
pub trait ExternalLoads {
    /// Step over `dt_s` ending at `end_s`. `bodies` holds every simulator's id and state in
    /// scenario order; set `wrenches[i]` for `bodies[i]` (they arrive zeroed). An error stops
    /// the loads for good: the plant closes every valve, releases the bodies and logs why.
    fn step(
        &mut self,
        end_s: f64,
        dt_s: f64,
        bodies: &[(u8, BodyKinematics)],
        wrenches: &mut [ExternalWrench],
    ) -> Result<(), LoadsFailed>;
}

/// Why external loads stopped (the cause is logged where it happened, and kept by the owner).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{what} stopped acting on the bodies")]
pub struct LoadsFailed {
    /// Which loads stopped ("the tethers").
    pub what: &'static str,
}

/// Gas use and events of one simulator since the start.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GasStats {
    /// Valve open time as commanded, summed over the valves, s.
    pub valve_open_s: f64,
    /// Impulse actually delivered, the integral of |thrust| over all valves, N s.
    pub impulse_n_s: f64,
    /// Gas used by the thrusters, kg (impulse / (Isp g0)).
    pub gas_kg: f64,
    /// Times the footprint came into contact with a floor edge.
    pub floor_contacts: u32,
    /// Times the valve deadman closed the bank because schedules stopped.
    pub deadman_trips: u32,
    /// When the deadman first closed the bank, s (None if it never tripped).
    pub first_deadman_trip_s: Option<f64>,
    /// Valve open time as commanded when the deadman first tripped, s.
    pub valve_open_at_first_deadman_s: f64,
    /// Schedules refused as malformed (each also closed the bank).
    pub rejected_schedules: u32,
}

/// Sensor bookkeeping of one simulator.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SensorStats {
    /// Gyro samples produced.
    pub gyro_samples: u64,
    /// Camera frames captured (fixes made or lost).
    pub fixes_captured: u64,
    /// Fixes lost to dropouts.
    pub fixes_dropped: u64,
    /// Arrived fixes discarded because nobody took them.
    pub fixes_overflowed: u64,
}

#[derive(Clone, Debug)]
struct SimulatorPlant {
    id: u8,
    state: BodyState,
    params: BodyParams,
    valves: ValveModel,
    gyro: GyroSensor,
    camera: CameraFixSource,
    stats: GasStats,
    external: ExternalWrench,
    in_contact: bool,
    /// When the deadman closes the bank unless a schedule arrives first, ns.
    deadman_at_ns: Option<u64>,
}

impl SimulatorPlant {
    fn next_event_ns(&self) -> u64 {
        let mut next = self.valves.next_event_ns;
        next = next.min(self.gyro.next_sample_ns);
        next = next.min(self.camera.next_capture_ns);
        if let Some(d) = self.deadman_at_ns {
            next = next.min(d);
        }
        next
    }
}

/// Every simulator on the floor, on one simulated clock.
#[derive(Debug)]
pub struct Plant {
    now_ns: u64,
    step_ns: u64,
    cycle_ns: u64,
    deadman_ns: u64,
    floor: FloorBounds,
    gas_per_impulse_kg_per_n_s: f64,
    sims: Vec<SimulatorPlant>,
    /// When the external loads are next due, ns; None once they have failed.
    next_loads_ns: Option<u64>,
    /// The bodies as handed to the external loads, kept to step without allocating.
    load_bodies: Vec<(u8, BodyKinematics)>,
    load_wrenches: Vec<ExternalWrench>,
}

/// Fastest sensor the plant will sample: one sample per microsecond keeps every sample time
/// distinct on the nanosecond clock with room to spare.
const MAX_SENSOR_RATE_HZ: f64 = 1e6;

fn ms_to_ns(ms: f64) -> u64 {
    (ms * 1e6).round() as u64
}

fn invalid(key: &str, reason: impl Into<String>) -> PlantError {
    PlantError::Invalid {
        key: key.to_string(),
        reason: reason.into(),
    }
}

impl Plant {
    /// Build the plant from a loaded scenario: the rig's bodies, thrusters (times each
    /// simulator's true thrust scale), disturbances and sensor models, the simulators at their
    /// initial poses at rest, and every noise stream seeded from the scenario seed.
    pub fn new(loaded: &LoadedScenario) -> Result<Self, PlantError> {
        let rig = &loaded.rig;
        let scenario = &loaded.scenario;
        if rig.thrusters.len() != THRUSTER_COUNT {
            return Err(PlantError::ThrusterCount {
                found: rig.thrusters.len(),
                expected: THRUSTER_COUNT,
            });
        }
        let step_ms = rig.plant.integration_step_ms;
        if !(step_ms.is_finite() && step_ms > 0.0 && step_ms <= 1.0) {
            return Err(invalid(
                "plant.integration_step_ms",
                format!("must be in (0, 1] ms, got {step_ms}"),
            ));
        }
        let step_ns = ms_to_ns(step_ms).max(1);
        let cycle_ns = u64::from(rig.timing.control_cycle_ms) * 1_000_000;
        if cycle_ns == 0 {
            return Err(invalid("timing.control_cycle_ms", "must be greater than 0"));
        }
        if rig.timing.valve_deadman_cycles == 0 {
            return Err(invalid("timing.valve_deadman_cycles", "must be at least 1"));
        }
        let body = &rig.body;
        // Sensors sample at most once per nanosecond tick of the clock.
        for (key, rate_hz) in [
            ("gyro.sample_rate_hz", rig.gyro.sample_rate_hz),
            ("camera.rate_hz", rig.camera.rate_hz),
        ] {
            if rate_hz > MAX_SENSOR_RATE_HZ {
                return Err(invalid(
                    key,
                    format!("{rate_hz} Hz is beyond what the simulated clock resolves"),
                ));
            }
        }
        for (key, v) in [
            ("body.mass_kg", body.mass_kg),
            ("body.inertia_kg_m2", body.inertia_kg_m2),
            ("body.half_size_m", body.half_size_m),
            ("air.specific_impulse_s", rig.air.specific_impulse_s),
            ("gyro.sample_rate_hz", rig.gyro.sample_rate_hz),
            ("camera.rate_hz", rig.camera.rate_hz),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(key, format!("must be greater than 0, got {v}")));
            }
        }
        let floor = FloorBounds {
            length_x_m: rig.floor.length_x_m,
            width_y_m: rig.floor.width_y_m,
            half_size_m: body.half_size_m,
        };
        let plant = &rig.plant;
        let params = BodyParams {
            mass_kg: body.mass_kg,
            inv_mass_per_kg: 1.0 / body.mass_kg,
            inv_inertia_per_kg_m2: 1.0 / body.inertia_kg_m2,
            linear_drag_per_s: plant.linear_drag_n_per_m_s / body.mass_kg,
            angular_drag_per_s: plant.angular_drag_nm_per_rad_s / body.inertia_kg_m2,
            linear_drag_n_per_m_s: plant.linear_drag_n_per_m_s,
            angular_drag_nm_per_rad_s: plant.angular_drag_nm_per_rad_s,
            // Positive tilt means the floor falls away toward +x (+y): the body drifts that way.
            tilt_accel_m_s2: [
                STANDARD_GRAVITY_M_S2 * plant.floor_tilt_mrad[0] * 1e-3,
                STANDARD_GRAVITY_M_S2 * plant.floor_tilt_mrad[1] * 1e-3,
            ],
        };

        let mut sims = Vec::with_capacity(scenario.simulators.len());
        for sim in &scenario.simulators {
            if sims.iter().any(|s: &SimulatorPlant| s.id == sim.id) {
                return Err(PlantError::DuplicateSimulator(sim.id));
            }
            let scale = match &sim.true_thrust_scale {
                None => [1.0; THRUSTER_COUNT],
                Some(v) => <[f64; THRUSTER_COUNT]>::try_from(v.as_slice()).map_err(|_| {
                    PlantError::ThrustScaleLength {
                        simulator: sim.id,
                        found: v.len(),
                        expected: THRUSTER_COUNT,
                    }
                })?,
            };
            let mut thrusters = [TrueThruster {
                force_body_n: [0.0; 2],
                torque_nm: 0.0,
                thrust_n: 0.0,
                open_delay_ns: 0,
                close_delay_ns: 0,
            }; THRUSTER_COUNT];
            for (i, (th, out)) in rig.thrusters.iter().zip(thrusters.iter_mut()).enumerate() {
                let thrust_n = th.thrust_n * scale[i];
                let [dx, dy] = th.unit_direction();
                let lever_m = th.lever_m();
                let usable = |v: f64| v.is_finite() && v >= 0.0;
                if !(dx.is_finite() && dy.is_finite() && usable(thrust_n) && lever_m.is_finite()) {
                    return Err(invalid(
                        &format!("thrusters[{i}]"),
                        "direction, position and thrust must be finite, thrust not negative",
                    ));
                }
                if !(usable(th.open_delay_ms) && usable(th.close_delay_ms)) {
                    return Err(invalid(
                        &format!("thrusters[{i}].open_delay_ms"),
                        "valve delays must be finite and not negative",
                    ));
                }
                *out = TrueThruster {
                    force_body_n: [dx * thrust_n, dy * thrust_n],
                    torque_nm: lever_m * thrust_n,
                    thrust_n,
                    open_delay_ns: ms_to_ns(th.open_delay_ms),
                    close_delay_ns: ms_to_ns(th.close_delay_ms),
                };
            }
            let heading_rad = sim.initial.heading_deg.to_radians();
            let state = BodyState {
                x_m: sim.initial.x_m,
                y_m: sim.initial.y_m,
                heading_rad,
                vx_m_s: 0.0,
                vy_m_s: 0.0,
                rate_rad_s: 0.0,
            };
            let seed = scenario.seed;
            sims.push(SimulatorPlant {
                id: sim.id,
                state,
                params,
                valves: ValveModel::new(thrusters),
                gyro: GyroSensor::new(
                    &rig.gyro,
                    NoiseStream::for_stream(seed, sim.id, StreamKind::Gyro),
                    heading_rad,
                ),
                camera: CameraFixSource::new(
                    &rig.camera,
                    NoiseStream::for_stream(seed, sim.id, StreamKind::CameraFix),
                    sim.id,
                ),
                stats: GasStats::default(),
                external: ExternalWrench::default(),
                in_contact: false,
                deadman_at_ns: None,
            });
        }
        let bodies = sims.len();
        let mut world = Plant {
            now_ns: 0,
            step_ns,
            cycle_ns,
            deadman_ns: cycle_ns * u64::from(rig.timing.valve_deadman_cycles),
            floor,
            gas_per_impulse_kg_per_n_s: 1.0 / (rig.air.specific_impulse_s * STANDARD_GRAVITY_M_S2),
            sims,
            next_loads_ns: Some(0),
            load_bodies: Vec::with_capacity(bodies),
            load_wrenches: Vec::with_capacity(bodies),
        };
        // Sensors due at the epoch (the first camera frame) see the initial poses.
        world.handle_events_due();
        Ok(world)
    }

    /// The simulated time now.
    pub fn now(&self) -> Timestamp {
        Timestamp(self.now_ns)
    }

    /// The ids of the simulators in this world, in scenario order.
    pub fn simulator_ids(&self) -> impl Iterator<Item = u8> + '_ {
        self.sims.iter().map(|s| s.id)
    }

    fn sim(&self, simulator: u8) -> Option<&SimulatorPlant> {
        self.sims.iter().find(|s| s.id == simulator)
    }

    fn sim_mut(&mut self, simulator: u8) -> Option<&mut SimulatorPlant> {
        self.sims.iter_mut().find(|s| s.id == simulator)
    }

    /// Integrate every body up to `t` (nothing happens if `t` is not after now), taking every
    /// sensor sample and applying every valve edge and deadman deadline on the way at its
    /// exact time.
    pub fn advance_to(&mut self, t: Timestamp) {
        self.advance(t, None);
    }

    /// [`Plant::advance_to`] with `loads` pulling on the bodies, stepped at every grid point.
    pub fn advance_with(&mut self, t: Timestamp, loads: &mut dyn ExternalLoads) {
        self.advance(t, Some(loads));
    }

    fn advance(&mut self, t: Timestamp, mut loads: Option<&mut dyn ExternalLoads>) {
        let target_ns = t.as_nanos();
        while self.now_ns < target_ns {
            if let Some(l) = loads.as_deref_mut() {
                self.step_loads_if_due(l);
            }
            let next_grid_ns = (self.now_ns / self.step_ns)
                .saturating_add(1)
                .saturating_mul(self.step_ns);
            let mut next_ns = target_ns.min(next_grid_ns);
            for sim in &self.sims {
                next_ns = next_ns.min(sim.next_event_ns());
            }
            // Events are always in the future once handled; the guard keeps time moving even
            // if one were not.
            let next_ns = next_ns.max(self.now_ns + 1);
            let h_s = (next_ns - self.now_ns) as f64 * 1e-9;
            for sim in &mut self.sims {
                sim.state = sim
                    .params
                    .rk4_step(&sim.state, &sim.valves.wrench, &sim.external, h_s);
                sim.stats.valve_open_s += f64::from(sim.valves.commanded_count) * h_s;
                sim.stats.impulse_n_s += sim.valves.thrust_sum_n * h_s;
                sim.stats.gas_kg = sim.stats.impulse_n_s * self.gas_per_impulse_kg_per_n_s;
                let wall = self.floor.resolve(&mut sim.state);
                let touching = wall.is_some();
                if touching && !sim.in_contact {
                    sim.stats.floor_contacts += 1;
                    tracing::warn!(
                        simulator = sim.id,
                        wall = ?wall,
                        t_s = next_ns as f64 * 1e-9,
                        x_m = sim.state.x_m,
                        y_m = sim.state.y_m,
                        "simulator footprint touched a floor edge"
                    );
                }
                sim.in_contact = touching;
            }
            self.now_ns = next_ns;
            self.handle_events_due();
        }
    }

    /// At each grid point: step the external loads over the coming grid step and set their
    /// pull on the bodies for it. Loads that fail close every valve and leave the bodies free.
    fn step_loads_if_due(&mut self, loads: &mut dyn ExternalLoads) {
        let Some(due_ns) = self.next_loads_ns else {
            return;
        };
        if self.now_ns < due_ns {
            return;
        }
        let end_ns = (self.now_ns / self.step_ns + 1) * self.step_ns;
        self.next_loads_ns = Some(end_ns);
        self.load_bodies.clear();
        self.load_wrenches.clear();
        for sim in &self.sims {
            let st = &sim.state;
            self.load_bodies.push((
                sim.id,
                BodyKinematics {
                    position_m: [st.x_m, st.y_m],
                    velocity_m_s: [st.vx_m_s, st.vy_m_s],
                    heading_rad: st.heading_rad,
                    rate_rad_s: st.rate_rad_s,
                },
            ));
            self.load_wrenches.push(ExternalWrench::default());
        }
        let result = loads.step(
            end_ns as f64 * 1e-9,
            (end_ns - self.now_ns) as f64 * 1e-9,
            &self.load_bodies,
            &mut self.load_wrenches,
        );
        match result {
            Ok(()) => {
                for (sim, w) in self.sims.iter_mut().zip(&self.load_wrenches) {
                    sim.external = *w;
                }
            }
            Err(failed) => {
                let now_ns = self.now_ns;
                tracing::error!(
                    %failed,
                    t_s = now_ns as f64 * 1e-9,
                    "every valve closed, the bodies released"
                );
                self.next_loads_ns = None;
                for sim in &mut self.sims {
                    sim.valves.close_all(now_ns);
                    sim.deadman_at_ns = None;
                    sim.external = ExternalWrench::default();
                }
            }
        }
    }

    /// Set a simulator's velocity and rate now (a formation that starts already spun up).
    /// Non-finite values are refused (false), as is an unknown simulator.
    pub fn set_body_motion(
        &mut self,
        simulator: u8,
        vx_m_s: f64,
        vy_m_s: f64,
        rate_rad_s: f64,
    ) -> bool {
        if !(vx_m_s.is_finite() && vy_m_s.is_finite() && rate_rad_s.is_finite()) {
            tracing::error!(simulator, "non-finite body motion refused");
            return false;
        }
        match self.sim_mut(simulator) {
            Some(sim) => {
                sim.state.vx_m_s = vx_m_s;
                sim.state.vy_m_s = vy_m_s;
                sim.state.rate_rad_s = rate_rad_s;
                true
            }
            None => false,
        }
    }

    /// Everything due at `now`: deadman trips, valve level changes, sensor samples.
    fn handle_events_due(&mut self) {
        let now_ns = self.now_ns;
        for sim in &mut self.sims {
            if sim.deadman_at_ns.is_some_and(|d| d <= now_ns) {
                sim.deadman_at_ns = None;
                sim.stats.deadman_trips += 1;
                if sim.stats.first_deadman_trip_s.is_none() {
                    sim.stats.first_deadman_trip_s = Some(now_ns as f64 * 1e-9);
                    sim.stats.valve_open_at_first_deadman_s = sim.stats.valve_open_s;
                }
                sim.valves.close_all(now_ns);
                tracing::warn!(
                    simulator = sim.id,
                    t_s = now_ns as f64 * 1e-9,
                    "valve deadman: no schedule arrived in time, all valves closed"
                );
            }
            if sim.valves.next_event_ns <= now_ns {
                sim.valves.refresh(now_ns);
            }
            if sim.gyro.next_sample_ns <= now_ns {
                sim.gyro.sample(now_ns, sim.state.heading_rad);
            }
            if sim.camera.next_capture_ns <= now_ns {
                let s = sim.state;
                sim.camera.capture(now_ns, s.x_m, s.y_m, s.heading_rad);
            }
        }
    }

    /// Hand a cycle's pulse schedule to a simulator's valves. It replaces whatever the
    /// previous schedule still had to do from `cmd.start` on, and re-arms the deadman.
    ///
    /// A malformed schedule (start in the past or more than a cycle ahead, an on-time longer
    /// than a cycle) is refused, and the simulator's valves are closed.
    pub fn apply_valves(&mut self, simulator: u8, cmd: &ValveCommand) -> Result<(), ValveError> {
        let now_ns = self.now_ns;
        let cycle_ns = self.cycle_ns;
        let deadman_ns = self.deadman_ns;
        let Some(sim) = self.sim_mut(simulator) else {
            return Err(ValveError::Device(format!(
                "no simulator {simulator} in the simulated rig"
            )));
        };
        let start_ns = cmd.start.as_nanos();
        let problem = if start_ns < now_ns {
            Some(format!(
                "cycle {} starts at {} ns, before now ({now_ns} ns)",
                cmd.cycle, start_ns
            ))
        } else if start_ns - now_ns > cycle_ns {
            Some(format!(
                "cycle {} starts {} ns ahead, more than a cycle",
                cmd.cycle,
                start_ns - now_ns
            ))
        } else {
            cmd.on_time
                .iter()
                .position(|d| d.as_nanos() > u128::from(cycle_ns))
                .map(|i| {
                    format!(
                        "cycle {}: valve {i} on-time {:?} is longer than the cycle",
                        cmd.cycle, cmd.on_time[i]
                    )
                })
        };
        if let Some(reason) = problem {
            sim.stats.rejected_schedules += 1;
            sim.valves.close_all(now_ns);
            sim.deadman_at_ns = None;
            tracing::error!(simulator, %reason, "valve schedule refused, all valves closed");
            return Err(ValveError::InvalidSchedule(reason));
        }
        let dropped = sim.valves.schedule(now_ns, cmd);
        if dropped > 0 {
            tracing::warn!(
                simulator,
                dropped,
                "schedules arrive faster than valve pulses end; oldest pulses dropped"
            );
        }
        // Strictly more than the deadman time without a schedule trips it: a schedule arriving
        // exactly on time at the deadline keeps the bank running.
        sim.deadman_at_ns = Some(now_ns.saturating_add(deadman_ns).saturating_add(1));
        Ok(())
    }

    /// Close every valve of a simulator now and log why. The deadman is disarmed until the
    /// next schedule (there is nothing left for it to close). Unknown ids are logged only.
    /// A close that finds a valve open is logged at info; a close of a closed bank (the
    /// normal end of a run) at debug.
    pub fn close_valves(&mut self, simulator: u8, reason: &str) {
        let now_ns = self.now_ns;
        match self.sim_mut(simulator) {
            Some(sim) => {
                let was_open = sim.valves.commanded_count > 0;
                sim.valves.close_all(now_ns);
                sim.deadman_at_ns = None;
                if was_open {
                    tracing::info!(simulator, reason, "open valves closed");
                } else {
                    tracing::debug!(simulator, reason, "valves closed");
                }
            }
            None => tracing::error!(simulator, reason, "close requested for unknown simulator"),
        }
    }

    /// Empty a simulator's air tank now (a fault): its valves still open and close as
    /// commanded, but its thrusters give no thrust from now on (`impulse_n_s` stops growing).
    /// False for an unknown simulator.
    pub fn empty_air_tank(&mut self, simulator: u8) -> bool {
        let now_ns = self.now_ns;
        match self.sim_mut(simulator) {
            Some(sim) => {
                sim.valves.empty_supply(now_ns);
                tracing::warn!(
                    simulator,
                    t_s = now_ns as f64 * 1e-9,
                    "air tank empty: no thrust from now on"
                );
                true
            }
            None => false,
        }
    }

    /// The true state of a simulator now.
    pub fn truth(&self, simulator: u8) -> Option<BodyTruth> {
        let sim = self.sim(simulator)?;
        let s = &sim.state;
        let (force, torque_nm) = sim.params.net_wrench(s, &sim.valves.wrench, &sim.external);
        Some(BodyTruth {
            x_m: s.x_m,
            y_m: s.y_m,
            heading_rad: s.heading_rad,
            vx_m_s: s.vx_m_s,
            vy_m_s: s.vy_m_s,
            rate_rad_s: s.rate_rad_s,
            force_x_n: force[0],
            force_y_n: force[1],
            torque_nm,
            in_contact: sim.in_contact,
        })
    }

    /// Apply an outside force (floor frame, N) and torque (N m) to a simulator, such as a
    /// tether's pull, from now until it is changed. Whoever models the tether updates it as
    /// often as the world advances. Non-finite values are refused (false), as are unknown ids.
    pub fn set_external_wrench(
        &mut self,
        simulator: u8,
        force_x_n: f64,
        force_y_n: f64,
        torque_nm: f64,
    ) -> bool {
        if !(force_x_n.is_finite() && force_y_n.is_finite() && torque_nm.is_finite()) {
            tracing::error!(
                simulator,
                force_x_n,
                force_y_n,
                torque_nm,
                "non-finite external wrench refused"
            );
            return false;
        }
        match self.sim_mut(simulator) {
            Some(sim) => {
                sim.external = ExternalWrench {
                    force_n: [force_x_n, force_y_n],
                    torque_nm,
                };
                true
            }
            None => false,
        }
    }

    /// The newest gyro sample since the last call.
    pub fn take_gyro(&mut self, simulator: u8) -> Option<GyroSample> {
        self.sim_mut(simulator)?.gyro.take()
    }

    /// The oldest camera fix that has arrived on board and not been taken yet.
    pub fn take_fix(&mut self, simulator: u8) -> Option<PoseFix> {
        let now_ns = self.now_ns;
        self.sim_mut(simulator)?.camera.take(now_ns)
    }

    /// Gas use and event counts of a simulator.
    pub fn stats(&self, simulator: u8) -> Option<&GasStats> {
        self.sim(simulator).map(|s| &s.stats)
    }

    /// Sensor sample counts of a simulator.
    pub fn sensor_stats(&self, simulator: u8) -> Option<SensorStats> {
        let sim = self.sim(simulator)?;
        Some(SensorStats {
            gyro_samples: sim.gyro.samples(),
            fixes_captured: sim.camera.captured,
            fixes_dropped: sim.camera.dropped,
            fixes_overflowed: sim.camera.overflowed,
        })
    }

    /// The commanded level of each valve now.
    pub fn valve_levels(&self, simulator: u8) -> Option<[bool; THRUSTER_COUNT]> {
        self.sim(simulator).map(|s| s.valves.commanded)
    }

    /// Which valves produce thrust now (the commanded levels seen through the valve delays).
    pub fn thrust_levels(&self, simulator: u8) -> Option<[bool; THRUSTER_COUNT]> {
        self.sim(simulator).map(|s| s.valves.producing)
    }

    /// The gyro's true rate bias now, rad/s (for logs and estimator checks).
    pub fn gyro_bias_rad_s(&self, simulator: u8) -> Option<f64> {
        self.sim(simulator).map(|s| s.gyro.bias_rad_s())
    }

    /// The control cycle the valve bank checks schedules against, as a duration.
    pub fn control_cycle(&self) -> core::time::Duration {
        core::time::Duration::from_nanos(self.cycle_ns)
    }
}
