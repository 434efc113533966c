//! One flight of the orbit case: set-up from the scenario and the orbit file, the control
//! loop, and the figures of the summary.

use crate::OrbitError;
use crate::control::{self, Measured, StructureInput};
use crate::math::{V3, quat_angle, quat_axis_angle, quat_mul, rotate};
use crate::plant::{BodyParams, BodyState, Commands, Plant, RelativeGravity, TetherParams};
use crate::rng::Rng;
use guidance::plan::Formation;
use guidance::virtual_structure::{StructureState, VirtualStructure};
use nalgebra::Matrix3;
use serde::Serialize;
use std::path::Path;
use std::time::Instant;
use testbed_config::deployment::{Deployment, DeploymentKind};
use testbed_config::orbit::OrbitCase;

/// Which run of the paper's set.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RunChoice {
    /// Deployment I or II.
    pub kind: DeploymentKind,
    /// X, the momentum share during deployment (Deployment I).
    pub x: f64,
    /// gamma of the radius profile.
    pub gamma: f64,
}

/// Everything a flight needs, loaded and validated.
#[derive(Clone, Debug)]
pub struct Setup {
    /// The scenario's deployment (with the run's kind, X and gamma).
    pub deployment: Deployment,
    /// The floor rig the scenario names (the planner needs it; the flight does not).
    pub rig: testbed_config::Rig,
    /// The orbit model.
    pub case: OrbitCase,
    /// Seed of the perturbations and the noise.
    pub seed: u64,
    /// Flight time, s.
    pub duration_s: f64,
}

impl Setup {
    /// Load `scenario` (which must have a `[deployment]` and an `orbit` file).
    pub fn load(scenario: &Path) -> Result<Self, OrbitError> {
        let loaded = testbed_config::load_scenario(scenario)?;
        let s = &loaded.scenario;
        let deployment = s.deployment.clone().ok_or(OrbitError::NoDeployment)?;
        let orbit = s.orbit.clone().ok_or(OrbitError::NoOrbitFile)?;
        let dir = scenario.parent().unwrap_or(Path::new("."));
        let (case, _) = testbed_config::orbit::load_orbit(&dir.join(orbit))?;
        Ok(Self {
            deployment,
            rig: loaded.rig,
            case,
            seed: s.seed,
            duration_s: s.duration_s,
        })
    }

    /// The same set-up for another run of the set.
    pub fn with_run(&self, run: RunChoice) -> Self {
        let mut out = self.clone();
        out.deployment.kind = run.kind;
        out.deployment.momentum_share_x = run.x;
        out.deployment.gamma = run.gamma;
        out
    }
}

/// Per control cycle, what the summary is computed from.
#[derive(Clone, Debug, Default)]
pub struct Samples {
    /// Time, s.
    pub t_s: Vec<f64>,
    /// Thrust magnitude of each spacecraft, N.
    pub thrust_n: [Vec<f64>; 3],
    /// Signed tangential thrust (along the spin) of each spacecraft, N.
    pub thrust_tangential_n: [Vec<f64>; 3],
    /// Reel tension of each tether, N.
    pub tension_n: [Vec<f64>; 3],
    /// Tension at the far body of each tether, N.
    pub far_tension_n: [Vec<f64>; 3],
    /// Eq. 40 on the structure (the tension command's f_d), N.
    pub equilibrium_n: Vec<f64>,
    /// Eq. 54's tension profile, N.
    pub profile_tension_n: Vec<f64>,
    /// Position error of each spacecraft against Eq. 36, m.
    pub position_error_m: [Vec<f64>; 3],
    /// Attitude error angle of each spacecraft, rad.
    pub attitude_error_rad: [Vec<f64>; 3],
    /// Structure radius, m.
    pub radius_m: Vec<f64>,
    /// Structure spin, rad/s.
    pub spin_rad_s: Vec<f64>,
    /// Masses out of each reel.
    pub masses: [Vec<u32>; 3],
}

/// The numbers of summary.json.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Summary {
    /// "I" or "II".
    pub deployment: String,
    /// X.
    pub x: f64,
    /// gamma.
    pub gamma: f64,
    /// Seed.
    pub seed: u64,
    /// Simulated time, s.
    pub duration_s: f64,
    /// Deployment window the figures are measured over, s.
    pub window_s: [f64; 2],
    /// RMS over the window and the three tethers of reel tension less Eq. 54's command, N.
    pub tension_rms_dev_from_profile_n: f64,
    /// RMS of reel tension less the Eq. 40 f_d it is commanded around, N.
    pub tension_rms_dev_from_equilibrium_n: f64,
    /// Smallest and largest 1 s mean reel tension in the window, N.
    pub tension_min_n: f64,
    /// See `tension_min_n`.
    pub tension_max_n: f64,
    /// Their difference, N.
    pub tension_range_n: f64,
    /// Mean thrust magnitude of each spacecraft over the window, N.
    pub thrust_per_spacecraft_n: [f64; 3],
    /// (max - min) / mean of each spacecraft's 1 s mean thrust magnitude in the window.
    pub thrust_constancy: [f64; 3],
    /// The largest of the three.
    pub thrust_constancy_max: f64,
    /// Largest 1 s mean thrust magnitude of any spacecraft over the whole flight, N.
    pub max_thrust_n: f64,
    /// Largest thrust magnitude of any control cycle, N.
    pub max_thrust_cycle_n: f64,
    /// Most negative 1 s mean tangential thrust (reverse thrust) over the flight, N.
    pub min_tangential_thrust_n: f64,
    /// Largest position error in the window, m.
    pub position_error_max_m: f64,
    /// RMS position error in the window, m.
    pub position_error_rms_m: f64,
    /// Largest attitude error in the window, rad.
    pub attitude_error_max_rad: f64,
    /// Masses released and taken back.
    pub masses_released: u32,
    /// See `masses_released`.
    pub masses_absorbed: u32,
    /// Wall time of the flight, s.
    pub wall_time_s: f64,
    /// duration / wall time.
    pub real_time_factor: f64,
    /// FNV-1a hash of every control cycle's samples, hex.
    pub trace_hash: String,
}

/// A flown run.
#[derive(Clone, Debug)]
pub struct Flight {
    /// The choice.
    pub run: RunChoice,
    /// Per cycle samples.
    pub samples: Samples,
    /// The figures.
    pub summary: Summary,
    /// Control cycles per trace row.
    pub trace_every: usize,
}

fn formation(setup: &Setup) -> Result<Formation, OrbitError> {
    Ok(Formation::new(&setup.deployment, &setup.rig, None)?)
}

/// Fly one run.
pub fn fly(setup: &Setup) -> Result<Flight, OrbitError> {
    let started = Instant::now();
    let case = &setup.case;
    let f = formation(setup)?;
    let d = &setup.deployment;
    let run = RunChoice {
        kind: d.kind,
        x: d.momentum_share_x,
        gamma: d.gamma,
    };
    let body = f.structure.body;
    let vs: VirtualStructure = f.structure;
    let geometry = f.geometry;
    let inertia = Matrix3::from_diagonal_element(body.inertia_kg_m2);
    let inertia_inv = Matrix3::from_diagonal_element(1.0 / body.inertia_kg_m2);
    let attach = |a: [f64; 2]| V3::new(a[0], a[1], 0.0);
    let params = [BodyParams {
        inertia,
        inertia_inv,
        out_attach_m: attach(d.tether_out_attach_m),
        in_attach_m: attach(d.tether_in_attach_m),
    }; 3];
    let t = &case.tether;
    let tether = TetherParams {
        element_length_m: t.element_length_m(),
        element_mass_kg: t.element_mass_kg(),
        stiffness_n_per_m: t.axial_stiffness_n() / t.element_length_m(),
        axial_stiffness_n: t.axial_stiffness_n(),
        damping_n_s_per_m: t.damping_n_s_per_m,
        max_masses: t.elements as usize,
        release_margin_m: t.release_margin_m,
    };
    let gravity = RelativeGravity {
        mean_motion_rad_s: case.orbit.mean_motion_rad_s(),
        tilt_rad: case.orbit.spin_axis_tilt_deg.to_radians(),
    };
    let mut rng = Rng::new(setup.seed);
    let noise = &case.noise;
    let target0 = f.target(0.0)?;
    let mut s: StructureState =
        VirtualStructure::state_on(&target0, d.initial_phase_deg.to_radians());
    // Bodies on the structure, perturbed (position offsets with their mean removed).
    let mut offsets = [V3::zeros(); 3];
    for o in offsets.iter_mut() {
        *o = V3::new(rng.normal(), rng.normal(), rng.normal()) * noise.initial_position_sigma_m;
    }
    let mean = (offsets[0] + offsets[1] + offsets[2]) / 3.0;
    let mut bodies = [BodyState {
        position_m: V3::zeros(),
        velocity_m_s: V3::zeros(),
        attitude: [1.0, 0.0, 0.0, 0.0],
        rate_rad_s: V3::zeros(),
        wheel_nms: V3::zeros(),
    }; 3];
    for (j, b) in bodies.iter_mut().enumerate() {
        let des = geometry.desired(&s, j);
        b.position_m = V3::new(des.position_m[0], des.position_m[1], 0.0) + offsets[j] - mean;
        b.velocity_m_s = V3::new(des.velocity_m_s[0], des.velocity_m_s[1], 0.0);
        let tilt =
            V3::new(rng.normal(), rng.normal(), rng.normal()) * noise.initial_attitude_sigma_rad;
        let small = match tilt.try_normalize(0.0) {
            Some(axis) => quat_axis_angle(&axis, tilt.norm()),
            None => [1.0, 0.0, 0.0, 0.0],
        };
        b.attitude = quat_mul(&control::desired_attitude(des.heading_rad), &small);
        b.rate_rad_s = V3::new(0.0, 0.0, des.rate_rad_s);
    }
    let mass = body.mass_kg;
    let mut plant = Plant::new(params, [mass; 3], tether, gravity, bodies);

    let step_s = case.integration.step_ms * 1e-3;
    let period_s = case.integration.control_period_ms * 1e-3;
    let steps_per_cycle =
        (case.integration.control_period_ms / case.integration.step_ms).round() as usize;
    let trace_every =
        (case.integration.trace_period_ms / case.integration.control_period_ms).round() as usize;
    let cycles = (setup.duration_s / period_s).round() as usize;
    let mut samples = Samples::default();
    let mut hash = Fnv::default();
    let gains = &case.gains;
    let limits = &case.actuators;
    for cycle in 0..cycles {
        let t_s = cycle as f64 * period_s;
        let target = f.target(t_s)?;
        let rates = vs.rates(&s, &target);
        let radius = s.scale * geometry.r0_m;
        let vs_in = StructureInput {
            torque_nm: rates.torque_nm,
            body_inertia_kg_m2: body.inertia_kg_m2,
            spin_accel_rad_s2: rates.spin_accel_rad_s2,
            radius_m: radius,
        };
        let equilibrium = geometry.tension(&body, &s, rates.scale_accel);
        let mut cmd = Commands::default();
        let measured: [Measured; 3] = std::array::from_fn(|j| {
            let b = plant.body(j);
            Measured {
                position_m: b.position_m
                    + V3::new(rng.normal(), rng.normal(), rng.normal()) * noise.position_sigma_m,
                velocity_m_s: b.velocity_m_s
                    + V3::new(rng.normal(), rng.normal(), rng.normal()) * noise.velocity_sigma_m_s,
                attitude: b.attitude,
                rate_rad_s: b.rate_rad_s,
                wheel_nms: b.wheel_nms,
            }
        });
        samples.t_s.push(t_s);
        for j in 0..3 {
            let des = geometry.desired(&s, j);
            let m = &measured[j];
            let (force, along) = control::thrust(gains, limits, m, &des, &vs_in);
            cmd.thrust_n[j] = force;
            cmd.wheel_torque_nm[j] = control::wheel_torque(
                gains,
                limits,
                &inertia,
                m,
                des.heading_rad,
                s.spin_rad_s,
                rates.spin_accel_rad_s2,
            );
            // Line length between the measured attachment points (Eq. 39's L_j, L_j').
            let k = (j + 1) % 3;
            let mk = &measured[k];
            let p = m.position_m + rotate(&m.attitude, &params[j].out_attach_m);
            let vp =
                m.velocity_m_s + rotate(&m.attitude, &m.rate_rad_s.cross(&params[j].out_attach_m));
            let a = mk.position_m + rotate(&mk.attitude, &params[k].in_attach_m);
            let va = mk.velocity_m_s
                + rotate(&mk.attitude, &mk.rate_rad_s.cross(&params[k].in_attach_m));
            let chord = a - p;
            let length = chord.norm();
            let rate = if length > 0.0 {
                chord.dot(&(va - vp)) / length
            } else {
                0.0
            };
            cmd.tension_n[j] = control::tension(gains, equilibrium, length, rate, &des);

            // The truth, for the figures.
            let b = plant.body(j);
            let want = V3::new(des.position_m[0], des.position_m[1], 0.0);
            let (_, qe) =
                control::attitude_error(&b.attitude, &control::desired_attitude(des.heading_rad));
            samples.thrust_n[j].push(force.norm());
            samples.thrust_tangential_n[j].push(along);
            samples.tension_n[j].push(cmd.tension_n[j]);
            samples.far_tension_n[j].push(plant.far_tension_n(j, cmd.tension_n[j]));
            samples.position_error_m[j].push((b.position_m - want).norm());
            samples.attitude_error_rad[j].push(quat_angle(&qe));
            samples.masses[j].push(plant.masses[j] as u32);
            hash.f64(force.x);
            hash.f64(force.y);
            hash.f64(force.z);
            hash.f64(cmd.tension_n[j]);
            hash.f64(b.position_m.x);
            hash.f64(b.position_m.y);
            hash.f64(b.position_m.z);
            hash.f64(b.attitude[0]);
        }
        samples.equilibrium_n.push(equilibrium);
        samples.profile_tension_n.push(f.tension.tension(t_s).0);
        samples.radius_m.push(radius);
        samples.spin_rad_s.push(s.spin_rad_s);
        for _ in 0..steps_per_cycle {
            plant.step(step_s, &cmd);
        }
        s = vs.step(&s, t_s, period_s, |t| f.target(t))?;
    }
    let wall_time_s = started.elapsed().as_secs_f64();
    let summary = summarise(setup, run, &samples, &plant, wall_time_s, hash.hex());
    Ok(Flight {
        run,
        samples,
        summary,
        trace_every,
    })
}

/// Means over consecutive windows of `per` samples starting at index `from` up to `to`.
pub fn window_means(values: &[f64], from: usize, to: usize, per: usize) -> Vec<f64> {
    let mut out = Vec::new();
    let mut i = from;
    while i + per <= to.min(values.len()) {
        out.push(values[i..i + per].iter().sum::<f64>() / per as f64);
        i += per;
    }
    out
}

/// (max - min) / mean.
pub fn constancy(means: &[f64]) -> f64 {
    let (lo, hi) = means
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
    let mean = means.iter().sum::<f64>() / means.len().max(1) as f64;
    (hi - lo) / mean
}

fn summarise(
    setup: &Setup,
    run: RunChoice,
    s: &Samples,
    plant: &Plant,
    wall_time_s: f64,
    trace_hash: String,
) -> Summary {
    let sch = &setup.deployment.schedule;
    let period = setup.case.integration.control_period_ms * 1e-3;
    let per = (1.0 / period).round().max(1.0) as usize;
    let idx = |t: f64| ((t / period).round() as usize).min(s.t_s.len());
    let (from, to) = (idx(sch.t1_s), idx(sch.t2_s));
    let n_all = s.t_s.len();
    let mut thrust_per = [0.0; 3];
    let mut const_per = [0.0; 3];
    let mut max_thrust: f64 = 0.0;
    let mut max_cycle: f64 = 0.0;
    let mut min_tan = f64::INFINITY;
    let (mut tmin, mut tmax) = (f64::INFINITY, f64::NEG_INFINITY);
    let (mut dev_p, mut dev_e, mut count) = (0.0, 0.0, 0usize);
    let (mut pmax, mut psum, mut amax): (f64, f64, f64) = (0.0, 0.0, 0.0);
    for j in 0..3 {
        let w = window_means(&s.thrust_n[j], from, to, per);
        thrust_per[j] = w.iter().sum::<f64>() / w.len().max(1) as f64;
        const_per[j] = constancy(&w);
        for v in window_means(&s.thrust_n[j], 0, n_all, per) {
            max_thrust = max_thrust.max(v);
        }
        for v in window_means(&s.thrust_tangential_n[j], 0, n_all, per) {
            min_tan = min_tan.min(v);
        }
        max_cycle = s.thrust_n[j].iter().fold(max_cycle, |a, &b| a.max(b));
        for v in window_means(&s.tension_n[j], from, to, per) {
            tmin = tmin.min(v);
            tmax = tmax.max(v);
        }
        for i in from..to {
            dev_p += (s.tension_n[j][i] - s.profile_tension_n[i]).powi(2);
            dev_e += (s.tension_n[j][i] - s.equilibrium_n[i]).powi(2);
            count += 1;
            let p = s.position_error_m[j][i];
            pmax = pmax.max(p);
            psum += p * p;
            amax = amax.max(s.attitude_error_rad[j][i]);
        }
    }
    let count = count.max(1) as f64;
    Summary {
        deployment: run.kind.label().to_string(),
        x: run.x,
        gamma: run.gamma,
        seed: setup.seed,
        duration_s: n_all as f64 * period,
        window_s: [sch.t1_s, sch.t2_s],
        tension_rms_dev_from_profile_n: (dev_p / count).sqrt(),
        tension_rms_dev_from_equilibrium_n: (dev_e / count).sqrt(),
        tension_min_n: tmin,
        tension_max_n: tmax,
        tension_range_n: tmax - tmin,
        thrust_per_spacecraft_n: thrust_per,
        thrust_constancy: const_per,
        thrust_constancy_max: const_per.iter().fold(0.0, |a: f64, &b| a.max(b)),
        max_thrust_n: max_thrust,
        max_thrust_cycle_n: max_cycle,
        min_tangential_thrust_n: min_tan,
        position_error_max_m: pmax,
        position_error_rms_m: (psum / count).sqrt(),
        attitude_error_max_rad: amax,
        masses_released: plant.events.released,
        masses_absorbed: plant.events.absorbed,
        wall_time_s,
        real_time_factor: n_all as f64 * period / wall_time_s.max(1e-9),
        trace_hash,
    }
}

/// FNV-1a, 64 bit.
#[derive(Clone, Copy, Debug)]
pub struct Fnv(u64);

impl Default for Fnv {
    fn default() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
}

impl Fnv {
    /// Mix in the bits of `v`.
    pub fn f64(&mut self, v: f64) {
        for b in v.to_bits().to_le_bytes() {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    /// The hash as 16 hex digits.
    pub fn hex(&self) -> String {
        format!("{:016x}", self.0)
    }
}
