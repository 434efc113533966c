//! The paper's orbit case (section V) as flown by `orbit-sim`: the orbit, the paper's tether,
//! the spacecraft's actuators, the controller gains (section III.B.3), the integration steps
//! and the seeded noise (`configs/orbit.toml`, named by a scenario's `orbit` key).
//!
//! The spacecraft's mass and inertia and the virtual structure come from the scenario's
//! `[deployment]`, as the planner uses them; this file holds what only the 3-D flight needs.

use crate::error::ConfigError;
use crate::load::{SourceFile, finish, parse, read};
use crate::validate::Checker;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The orbit-case model file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OrbitCase {
    /// The circular reference orbit and the spin axis.
    pub orbit: Orbit,
    /// The paper's tether (section V.A(2)).
    pub tether: OrbitTether,
    /// Thrusters and wheels of each spacecraft.
    pub actuators: Actuators,
    /// Gains of the paper's controllers (Eq. 37-39).
    pub gains: OrbitGains,
    /// Integration and sampling.
    pub integration: Integration,
    /// Seeded perturbations and sensor noise.
    pub noise: OrbitNoise,
}

/// The reference orbit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Orbit {
    /// Altitude of the circular orbit, m.
    pub altitude_m: f64,
    /// Earth's equatorial radius, m.
    pub earth_radius_m: f64,
    /// Earth's gravitational parameter mu, m^3/s^2.
    pub earth_mu_m3_s2: f64,
    /// Angle between the spin axis and the orbit normal, deg; the axis leans toward minus the
    /// along-track direction at t = 0 and is then held inertially.
    pub spin_axis_tilt_deg: f64,
}

impl Orbit {
    /// Mean motion n = sqrt(mu / a^3) of the circular orbit, rad/s.
    pub fn mean_motion_rad_s(&self) -> f64 {
        let a = self.earth_radius_m + self.altitude_m;
        (self.earth_mu_m3_s2 / (a * a * a)).sqrt()
    }
}

/// The paper's lumped-mass tether.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OrbitTether {
    /// Linear density, kg/m.
    pub linear_density_kg_per_m: f64,
    /// Young's modulus E_t, N/mm^2.
    pub youngs_modulus_n_per_mm2: f64,
    /// Cross-section A_t, mm^2.
    pub cross_section_mm2: f64,
    /// Damping coefficient C_t of each element (Eq. 6), N s/m.
    pub damping_n_s_per_m: f64,
    /// Length on each reel, m.
    pub total_length_m: f64,
    /// Lumped elements over the total length; dL = total / elements.
    pub elements: u32,
    /// A mass is released once the reel-side segment exceeds the stretched element length by
    /// this much, m; the nearest is taken back within half of it of the reel (hysteresis).
    pub release_margin_m: f64,
}

impl OrbitTether {
    /// Natural length of one element dL, m.
    pub fn element_length_m(&self) -> f64 {
        self.total_length_m / f64::from(self.elements.max(1))
    }
    /// E_t A_t, N.
    pub fn axial_stiffness_n(&self) -> f64 {
        self.youngs_modulus_n_per_mm2 * self.cross_section_mm2
    }
    /// Mass of one lumped element, kg.
    pub fn element_mass_kg(&self) -> f64 {
        self.linear_density_kg_per_m * self.element_length_m()
    }
}

/// Thrusters (as force commands) and reaction wheels (the inner torquers).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Actuators {
    /// Largest thrust along each axis of the structure frame, N.
    pub thrust_max_per_axis_n: f64,
    /// Largest wheel torque about each body axis, N m.
    pub wheel_torque_max_nm: f64,
    /// Largest wheel momentum about each body axis, N m s; a saturated wheel gives no torque
    /// that would load it further.
    pub wheel_momentum_max_nms: f64,
}

/// Gains of Eq. 37-39. The tangential gains are per metre of arc (K_theta = d x stiffness), so
/// one set holds from d = 1 m to 20 m.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OrbitGains {
    /// Tangential stiffness K_theta / d, N/m.
    pub tangential_stiffness_n_per_m: f64,
    /// Tangential damping K_theta' / d, N s/m.
    pub tangential_damping_n_s_per_m: f64,
    /// Out-of-plane stiffness K_r, N/m.
    pub out_of_plane_stiffness_n_per_m: f64,
    /// Out-of-plane damping K_r', N s/m.
    pub out_of_plane_damping_n_s_per_m: f64,
    /// Wheel loop natural frequency (K_e = I w_n^2), rad/s.
    pub attitude_natural_frequency_rad_s: f64,
    /// Wheel loop damping ratio (K_w = 2 zeta w_n I).
    pub attitude_damping_ratio: f64,
    /// K_L of Eq. 39, N/m.
    pub tether_length_gain_n_per_m: f64,
    /// K_L' of Eq. 39, N s/m.
    pub tether_rate_gain_n_s_per_m: f64,
}

/// Integration and sampling.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Integration {
    /// Fixed RK4 step of the whole system, ms.
    pub step_ms: f64,
    /// Control cycle (zero-order hold of thrust, wheel torque and tension), ms; a whole
    /// number of steps.
    pub control_period_ms: f64,
    /// Row spacing of the CSV trace, ms; a whole number of control cycles.
    pub trace_period_ms: f64,
}

/// Seeded perturbations (drawn from the scenario's seed).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OrbitNoise {
    /// Standard deviation of each initial position component (the mean over the three is
    /// removed, so the centre of mass starts on the orbit), m.
    pub initial_position_sigma_m: f64,
    /// Standard deviation of each component of the initial attitude error, rad.
    pub initial_attitude_sigma_rad: f64,
    /// Standard deviation of the position the controllers see, per component and cycle, m.
    pub position_sigma_m: f64,
    /// Standard deviation of the velocity the controllers see, per component and cycle, m/s.
    pub velocity_sigma_m_s: f64,
}

impl OrbitCase {
    pub(crate) fn check(&self, c: &mut Checker) {
        let o = &self.orbit;
        c.in_range("orbit.altitude_m", o.altitude_m, 1.0e5, 1.0e8);
        c.in_range("orbit.earth_radius_m", o.earth_radius_m, 1.0e6, 1.0e7);
        c.in_range("orbit.earth_mu_m3_s2", o.earth_mu_m3_s2, 1.0e13, 1.0e15);
        c.in_range("orbit.spin_axis_tilt_deg", o.spin_axis_tilt_deg, 0.0, 90.0);
        let t = &self.tether;
        c.positive("tether.linear_density_kg_per_m", t.linear_density_kg_per_m);
        c.positive(
            "tether.youngs_modulus_n_per_mm2",
            t.youngs_modulus_n_per_mm2,
        );
        c.positive("tether.cross_section_mm2", t.cross_section_mm2);
        c.non_negative("tether.damping_n_s_per_m", t.damping_n_s_per_m);
        c.in_range("tether.total_length_m", t.total_length_m, 1.0, 1.0e4);
        if t.elements == 0 || t.elements > 1000 {
            c.fail(
                "tether.elements",
                format!("must be between 1 and 1000, got {}", t.elements),
            );
        }
        c.in_range("tether.release_margin_m", t.release_margin_m, 1e-3, 0.5);
        let a = &self.actuators;
        c.positive("actuators.thrust_max_per_axis_n", a.thrust_max_per_axis_n);
        c.positive("actuators.wheel_torque_max_nm", a.wheel_torque_max_nm);
        c.positive("actuators.wheel_momentum_max_nms", a.wheel_momentum_max_nms);
        let g = &self.gains;
        for (key, v) in [
            (
                "gains.tangential_stiffness_n_per_m",
                g.tangential_stiffness_n_per_m,
            ),
            (
                "gains.tangential_damping_n_s_per_m",
                g.tangential_damping_n_s_per_m,
            ),
            (
                "gains.out_of_plane_stiffness_n_per_m",
                g.out_of_plane_stiffness_n_per_m,
            ),
            (
                "gains.out_of_plane_damping_n_s_per_m",
                g.out_of_plane_damping_n_s_per_m,
            ),
            (
                "gains.tether_length_gain_n_per_m",
                g.tether_length_gain_n_per_m,
            ),
            (
                "gains.tether_rate_gain_n_s_per_m",
                g.tether_rate_gain_n_s_per_m,
            ),
        ] {
            c.in_range(key, v, 0.0, 1.0e4);
        }
        c.in_range(
            "gains.attitude_natural_frequency_rad_s",
            g.attitude_natural_frequency_rad_s,
            1e-3,
            100.0,
        );
        c.in_range(
            "gains.attitude_damping_ratio",
            g.attitude_damping_ratio,
            0.05,
            5.0,
        );
        let i = &self.integration;
        c.in_range("integration.step_ms", i.step_ms, 1e-3, 2.0);
        c.in_range(
            "integration.control_period_ms",
            i.control_period_ms,
            1e-3,
            1000.0,
        );
        c.in_range(
            "integration.trace_period_ms",
            i.trace_period_ms,
            1e-3,
            1.0e4,
        );
        let whole = |a: f64, b: f64| {
            let r = a / b;
            r >= 1.0 && (r - r.round()).abs() < 1e-9
        };
        if i.step_ms > 0.0 && !whole(i.control_period_ms, i.step_ms) {
            c.fail(
                "integration.control_period_ms",
                "must be a whole number of integration steps",
            );
        }
        if i.control_period_ms > 0.0 && !whole(i.trace_period_ms, i.control_period_ms) {
            c.fail(
                "integration.trace_period_ms",
                "must be a whole number of control cycles",
            );
        }
        // Explicit RK4 on the stiffest element: two masses m on a spring k oscillate at
        // sqrt(2 k / m); RK4 is stable below 2.8 rad per step.
        if t.elements > 0 && t.total_length_m > 0.0 && t.linear_density_kg_per_m > 0.0 {
            let k = t.axial_stiffness_n() / t.element_length_m();
            let w = (2.0 * k / t.element_mass_kg()).sqrt();
            if w * i.step_ms * 1e-3 > 2.0 {
                c.fail(
                    "integration.step_ms",
                    format!(
                        "{} ms is too long for the tether: its elements ring at {w:.0} rad/s, \
                         so RK4 needs a step below {:.3} ms",
                        i.step_ms,
                        2.0e3 / w
                    ),
                );
            }
        }
        let n = &self.noise;
        c.in_range(
            "noise.initial_position_sigma_m",
            n.initial_position_sigma_m,
            0.0,
            0.1,
        );
        c.in_range(
            "noise.initial_attitude_sigma_rad",
            n.initial_attitude_sigma_rad,
            0.0,
            0.1,
        );
        c.in_range("noise.position_sigma_m", n.position_sigma_m, 0.0, 0.1);
        c.in_range("noise.velocity_sigma_m_s", n.velocity_sigma_m_s, 0.0, 0.1);
    }
}

/// Load and validate an orbit-case file.
pub fn load_orbit(path: &Path) -> Result<(OrbitCase, SourceFile), ConfigError> {
    let src = read(path)?;
    let case: OrbitCase = parse(&src)?;
    let mut c = Checker::default();
    case.check(&mut c);
    finish(path, c)?;
    Ok((case, src))
}

/// The problems the loader would find in this orbit case (none: valid), for values changed
/// after loading (a test's variant).
pub fn orbit_problems(case: &OrbitCase) -> Vec<crate::Problem> {
    let mut c = Checker::default();
    case.check(&mut c);
    c.problems
}
