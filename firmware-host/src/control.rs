//! Position and attitude controllers: PD plus integral with reference feed-forward.
//!
//! Each runs only on its own cycles, so the wrench it demands acts half the time. The
//! feed-forward (mass x reference acceleration, inertia x angular acceleration) is multiplied
//! by [`CYCLES_PER_KIND`] so the average over a cycle pair is the reference's; the feedback
//! gains are used as configured (see the convention in `configs/gains.toml`).

use crate::reference::{RefState, wrap_angle};
use crate::telemetry::Estimate;
use testbed_config::{AttitudeGains, PositionGains};

/// Cycle kinds that take turns on the thrusters (position, attitude): each controller's
/// demand acts during one cycle in this many.
pub const CYCLES_PER_KIND: f64 = 2.0;

/// Rotate a floor-frame vector into the body frame of a body at `heading_rad`.
pub fn floor_to_body(v: [f64; 2], heading_rad: f64) -> [f64; 2] {
    let (s, c) = heading_rad.sin_cos();
    [c * v[0] + s * v[1], -s * v[0] + c * v[1]]
}

/// Rotate a body-frame vector into the floor frame.
pub fn body_to_floor(v: [f64; 2], heading_rad: f64) -> [f64; 2] {
    let (s, c) = heading_rad.sin_cos();
    [c * v[0] - s * v[1], s * v[0] + c * v[1]]
}

/// PD plus integral on position, per floor axis.
#[derive(Clone, Debug)]
pub struct PositionController {
    gains: PositionGains,
    mass_kg: f64,
    integral_n: [f64; 2],
}

impl PositionController {
    /// A controller for a body of `mass_kg`.
    pub fn new(gains: &PositionGains, mass_kg: f64) -> Self {
        PositionController {
            gains: gains.clone(),
            mass_kg,
            integral_n: [0.0; 2],
        }
    }

    /// The floor-frame force demand, N. `dt_s` is the time since the last position cycle.
    pub fn update(&mut self, estimate: &Estimate, reference: &RefState, dt_s: f64) -> [f64; 2] {
        let g = &self.gains;
        let error = [reference.x_m - estimate.x_m, reference.y_m - estimate.y_m];
        let rate_error = [
            reference.vx_m_s - estimate.vx_m_s,
            reference.vy_m_s - estimate.vy_m_s,
        ];
        let accel = [reference.ax_m_s2, reference.ay_m_s2];
        let mut force = [0.0; 2];
        for axis in 0..2 {
            if error[axis].abs() < g.integral_zone_m {
                self.integral_n[axis] = (self.integral_n[axis]
                    + g.ki_n_per_m_s * error[axis] * dt_s)
                    .clamp(-g.integral_limit_n, g.integral_limit_n);
            }
            let feed_forward = CYCLES_PER_KIND * self.mass_kg * accel[axis];
            force[axis] = (feed_forward
                + g.kp_n_per_m * error[axis]
                + g.kd_n_s_per_m * rate_error[axis]
                + self.integral_n[axis])
                .clamp(-g.max_force_n, g.max_force_n);
        }
        force
    }

    /// The integral term, N per floor axis.
    pub fn integral_n(&self) -> [f64; 2] {
        self.integral_n
    }
}

/// PD plus integral on heading.
#[derive(Clone, Debug)]
pub struct AttitudeController {
    gains: AttitudeGains,
    inertia_kg_m2: f64,
    integral_nm: f64,
}

impl AttitudeController {
    /// A controller for a body of `inertia_kg_m2` about the vertical.
    pub fn new(gains: &AttitudeGains, inertia_kg_m2: f64) -> Self {
        AttitudeController {
            gains: gains.clone(),
            inertia_kg_m2,
            integral_nm: 0.0,
        }
    }

    /// The torque demand, N m. `dt_s` is the time since the last attitude cycle.
    pub fn update(&mut self, estimate: &Estimate, reference: &RefState, dt_s: f64) -> f64 {
        let g = &self.gains;
        let error = wrap_angle(reference.heading_rad - estimate.heading_rad);
        let rate_error = reference.rate_rad_s - estimate.rate_rad_s;
        if error.abs() < g.integral_zone_rad {
            self.integral_nm = (self.integral_nm + g.ki_nm_per_rad_s * error * dt_s)
                .clamp(-g.integral_limit_nm, g.integral_limit_nm);
        }
        let feed_forward = CYCLES_PER_KIND * self.inertia_kg_m2 * reference.alpha_rad_s2;
        (feed_forward + g.kp_nm_per_rad * error + g.kd_nm_s_per_rad * rate_error + self.integral_nm)
            .clamp(-g.max_torque_nm, g.max_torque_nm)
    }

    /// The integral term, N m.
    pub fn integral_nm(&self) -> f64 {
        self.integral_nm
    }
}
