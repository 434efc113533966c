//! A constant-velocity Kalman filter per simulator: x, y and heading, each with its rate.

use crate::pose::{PlanarPose, PoseFit};
use rig_api::planar::wrap_angle;

/// One axis: position and rate, with their 2 x 2 covariance.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Axis {
    value: f64,
    rate: f64,
    p: [[f64; 2]; 2],
}

impl Axis {
    fn new(value: f64, sigma: f64, rate_sigma: f64) -> Self {
        Axis {
            value,
            rate: 0.0,
            p: [[sigma * sigma, 0.0], [0.0, rate_sigma * rate_sigma]],
        }
    }

    /// Propagate by `dt` with white acceleration of spectral density `q`.
    fn predict(&mut self, dt: f64, q: f64) {
        self.value += self.rate * dt;
        let p = self.p;
        let p00 = p[0][0] + dt * (p[1][0] + p[0][1]) + dt * dt * p[1][1];
        let p01 = p[0][1] + dt * p[1][1];
        let p11 = p[1][1];
        let (dt2, dt3) = (dt * dt, dt * dt * dt);
        self.p = [
            [p00 + q * dt3 / 3.0, p01 + q * dt2 / 2.0],
            [p01 + q * dt2 / 2.0, p11 + q * dt],
        ];
    }

    fn update(&mut self, innovation: f64, r: f64) {
        let s = self.p[0][0] + r;
        let k0 = self.p[0][0] / s;
        let k1 = self.p[1][0] / s;
        self.value += k0 * innovation;
        self.rate += k1 * innovation;
        let p = self.p;
        self.p = [
            [(1.0 - k0) * p[0][0], (1.0 - k0) * p[0][1]],
            [p[1][0] - k1 * p[0][0], p[1][1] - k1 * p[0][1]],
        ];
    }
}

/// The filtered state of one simulator.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FilterState {
    /// Pose.
    pub pose: PlanarPose,
    /// Velocity along x and y, m/s.
    pub velocity_m_s: [f64; 2],
    /// Yaw rate, rad/s.
    pub yaw_rate_rad_s: f64,
    /// Position variance per axis, m^2.
    pub position_variance_m2: [f64; 2],
    /// Velocity variance per axis, (m/s)^2.
    pub velocity_variance_m2_s2: [f64; 2],
    /// Heading variance, rad^2.
    pub heading_variance_rad2: f64,
}

/// Constant-velocity filter; no allocation, fixed size.
#[derive(Clone, Debug, PartialEq)]
pub struct ConstantVelocityFilter {
    axes: [Axis; 3],
    time_s: f64,
    accel_noise: f64,
    angular_noise: f64,
}

/// Rate uncertainty when a track starts: a simulator drifts at up to about this, m/s or rad/s.
const START_RATE_SIGMA: f64 = 0.5;

impl ConstantVelocityFilter {
    /// Start a track on a fresh fit at `time_s`, velocity unknown.
    pub fn start(fit: &PoseFit, time_s: f64, accel_noise: f64, angular_noise: f64) -> Self {
        let p = fit.pose;
        ConstantVelocityFilter {
            axes: [
                Axis::new(p.x_m, fit.sigma_position_m, START_RATE_SIGMA),
                Axis::new(p.y_m, fit.sigma_position_m, START_RATE_SIGMA),
                Axis::new(p.heading_rad, fit.sigma_heading_rad, START_RATE_SIGMA),
            ],
            time_s,
            accel_noise,
            angular_noise,
        }
    }

    /// The pose predicted at `time_s` (the filter is not changed).
    pub fn predicted(&self, time_s: f64) -> PlanarPose {
        let dt = time_s - self.time_s;
        PlanarPose {
            x_m: self.axes[0].value + self.axes[0].rate * dt,
            y_m: self.axes[1].value + self.axes[1].rate * dt,
            heading_rad: wrap_angle(self.axes[2].value + self.axes[2].rate * dt),
        }
    }

    /// Time of the last update, s.
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// Propagate to `time_s` and fold in a fit taken then.
    pub fn update(&mut self, fit: &PoseFit, time_s: f64) {
        let dt = (time_s - self.time_s).max(0.0);
        let qa = self.accel_noise * self.accel_noise;
        let qh = self.angular_noise * self.angular_noise;
        self.axes[0].predict(dt, qa);
        self.axes[1].predict(dt, qa);
        self.axes[2].predict(dt, qh);
        self.time_s = time_s;
        let rp = fit.sigma_position_m.powi(2);
        let rh = fit.sigma_heading_rad.powi(2);
        self.axes[0].update(fit.pose.x_m - self.axes[0].value, rp);
        self.axes[1].update(fit.pose.y_m - self.axes[1].value, rp);
        let dh = wrap_angle(fit.pose.heading_rad - self.axes[2].value);
        self.axes[2].update(dh, rh);
        self.axes[2].value = wrap_angle(self.axes[2].value);
    }

    /// The current estimate.
    pub fn state(&self) -> FilterState {
        let [x, y, h] = &self.axes;
        FilterState {
            pose: PlanarPose {
                x_m: x.value,
                y_m: y.value,
                heading_rad: h.value,
            },
            velocity_m_s: [x.rate, y.rate],
            yaw_rate_rad_s: h.rate,
            position_variance_m2: [x.p[0][0], y.p[0][0]],
            velocity_variance_m2_s2: [x.p[1][1], y.p[1][1]],
            heading_variance_rad2: h.p[0][0],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fit(x: f64, y: f64, h: f64) -> PoseFit {
        PoseFit {
            pose: PlanarPose {
                x_m: x,
                y_m: y,
                heading_rad: h,
            },
            residual_m: 0.0,
            sigma_position_m: 0.0005,
            sigma_heading_rad: 0.001,
        }
    }

    #[test]
    fn converges_on_a_constant_velocity() {
        let mut f = ConstantVelocityFilter::start(&fit(1.0, 1.0, 3.1), 0.0, 0.5, 1.0);
        for k in 1..=60 {
            let t = f64::from(k) / 30.0;
            f.update(
                &fit(1.0 + 0.1 * t, 1.0 - 0.05 * t, wrap_angle(3.1 + 0.2 * t)),
                t,
            );
        }
        let s = f.state();
        assert!((s.velocity_m_s[0] - 0.1).abs() < 0.005, "{s:?}");
        assert!((s.velocity_m_s[1] + 0.05).abs() < 0.005, "{s:?}");
        // Heading crossed +-pi without a jump in the rate.
        assert!((s.yaw_rate_rad_s - 0.2).abs() < 0.01, "{s:?}");
        let t = 2.0 + 1.0 / 30.0;
        assert!((f.predicted(t).x_m - (1.0 + 0.1 * t)).abs() < 1e-3);
    }
}
