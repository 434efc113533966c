//! Position and attitude controllers: PD plus integral with reference feed-forward.
//!
//! Each runs only on its own cycles, so the wrench it demands acts half the time. The
//! feed-forward (mass x reference acceleration, inertia x angular acceleration) is multiplied
//! by [`CYCLES_PER_KIND`] so the average over a cycle pair is the reference's; the feedback
//! gains are used as configured (see the convention in `configs/gains.toml`).

use crate::cycle::Estimate;
use crate::reference::RefState;
use rig_api::planar::{rotate, wrap_angle};
use testbed_config::{AttitudeGains, PositionGains};

pub use crate::cycle::CYCLES_PER_KIND;

/// Rotate a floor-frame vector into the body frame of a body at `heading_rad`.
pub fn floor_to_body(v: [f64; 2], heading_rad: f64) -> [f64; 2] {
    let (s, c) = heading_rad.sin_cos();
    [c * v[0] + s * v[1], -s * v[0] + c * v[1]]
}

/// Rotate a body-frame vector into the floor frame.
pub fn body_to_floor(v: [f64; 2], heading_rad: f64) -> [f64; 2] {
    rotate(heading_rad, v)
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

    /// New gains from the next update on. The integral carries over (clamped to the new
    /// limit), so a change does not bump the demand: the integral is the sum of ki * e * dt,
    /// not ki times a sum of errors.
    pub fn set_gains(&mut self, gains: &PositionGains) {
        self.gains = gains.clone();
        let lim = self.gains.integral_limit_n;
        for i in &mut self.integral_n {
            *i = i.clamp(-lim, lim);
        }
    }

    /// Forget the integral (a re-arm starts the controller afresh).
    pub fn reset_integral(&mut self) {
        self.integral_n = [0.0; 2];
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

    /// New gains from the next update on; the integral carries over, clamped to the new
    /// limit (as for position).
    pub fn set_gains(&mut self, gains: &AttitudeGains) {
        self.gains = gains.clone();
        let lim = self.gains.integral_limit_nm;
        self.integral_nm = self.integral_nm.clamp(-lim, lim);
    }

    /// Forget the integral (a re-arm starts the controller afresh).
    pub fn reset_integral(&mut self) {
        self.integral_nm = 0.0;
    }

    /// The integral term, N m.
    pub fn integral_nm(&self) -> f64 {
        self.integral_nm
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    fn position_gains() -> PositionGains {
        PositionGains {
            kp_n_per_m: 30.0,
            ki_n_per_m_s: 3.0,
            kd_n_s_per_m: 80.0,
            integral_limit_n: 0.5,
            max_force_n: 4.44,
            integral_zone_m: 0.05,
        }
    }

    fn attitude_gains() -> AttitudeGains {
        AttitudeGains {
            kp_nm_per_rad: 10.0,
            ki_nm_per_rad_s: 1.0,
            kd_nm_s_per_rad: 11.0,
            integral_limit_nm: 0.1,
            max_torque_nm: 0.888,
            integral_zone_rad: 0.1,
        }
    }

    #[test]
    fn error_towards_floor_x_at_heading_90_deg_pushes_along_body_minus_y() {
        // Facing floor +y, the body's x axis points along floor +y and its y axis along
        // floor -x; a target 1 cm further along floor +x needs a push along body -y.
        let mut c = PositionController::new(&position_gains(), 42.0);
        let estimate = Estimate {
            x_m: 2.0,
            y_m: 1.5,
            heading_rad: FRAC_PI_2,
            ..Estimate::default()
        };
        let reference = RefState {
            x_m: 2.01,
            y_m: 1.5,
            heading_rad: FRAC_PI_2,
            ..RefState::default()
        };
        let floor = c.update(&estimate, &reference, 0.12);
        assert!(floor[0] > 0.0 && floor[1].abs() < 1e-12);
        let body = floor_to_body(floor, estimate.heading_rad);
        assert!(body[0].abs() < 1e-12, "{body:?}");
        assert!(
            body[1] < 0.0 && (body[1] + floor[0]).abs() < 1e-12,
            "{body:?}"
        );
        let back = body_to_floor(body, estimate.heading_rad);
        assert!((back[0] - floor[0]).abs() < 1e-12 && (back[1] - floor[1]).abs() < 1e-12);
    }

    #[test]
    fn velocity_feedback_opposes_motion_and_feed_forward_is_doubled_mass_times_accel() {
        let mut c = PositionController::new(&position_gains(), 42.0);
        let moving = Estimate {
            x_m: 1.0,
            vx_m_s: 0.01,
            ..Estimate::default()
        };
        let here = RefState {
            x_m: 1.0,
            ..RefState::default()
        };
        assert!((c.update(&moving, &here, 0.12)[0] + 80.0 * 0.01).abs() < 1e-12);

        let mut c = PositionController::new(&position_gains(), 42.0);
        let at_rest = Estimate {
            x_m: 1.0,
            ..Estimate::default()
        };
        let accelerating = RefState {
            x_m: 1.0,
            ay_m_s2: 0.02,
            ..RefState::default()
        };
        let f = c.update(&at_rest, &accelerating, 0.12);
        assert!((f[1] - CYCLES_PER_KIND * 42.0 * 0.02).abs() < 1e-12);
    }

    #[test]
    fn integral_only_inside_its_zone_clamped_and_outputs_limited() {
        let mut c = PositionController::new(&position_gains(), 42.0);
        let est = Estimate::default();
        let far = RefState {
            x_m: 1.0,
            ..RefState::default()
        };
        let f = c.update(&est, &far, 0.12);
        assert_eq!(c.integral_n(), [0.0, 0.0], "outside the integral zone");
        assert_eq!(f[0], 4.44, "clamped to max_force_n");
        let near = RefState {
            x_m: 0.04,
            ..RefState::default()
        };
        for _ in 0..10_000 {
            c.update(&est, &near, 0.12);
        }
        assert_eq!(c.integral_n()[0], 0.5, "clamped to integral_limit_n");
    }

    #[test]
    fn attitude_turns_towards_the_reference_the_short_way() {
        let mut c = AttitudeController::new(&attitude_gains(), 2.3);
        let est = Estimate {
            heading_rad: 3.1,
            ..Estimate::default()
        };
        // -3.1 rad is 0.083 rad counter-clockwise of 3.1 rad across the +-pi seam.
        let reference = RefState {
            heading_rad: -3.1,
            ..RefState::default()
        };
        let tau = c.update(&est, &reference, 0.12);
        assert!(tau > 0.0 && tau < 1.0, "{tau}");
        let spinning = Estimate {
            rate_rad_s: 0.1,
            ..Estimate::default()
        };
        let mut c = AttitudeController::new(&attitude_gains(), 2.3);
        assert!(c.update(&spinning, &RefState::default(), 0.12) < 0.0);
    }
}
