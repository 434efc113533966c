//! Controller and estimator gains: the numbers the researchers tune from the terminal.

use crate::validate::Checker;
use serde::{Deserialize, Serialize};

/// All tunable gains of the on-board program.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gains {
    /// Position controller (position cycles).
    pub position: PositionGains,
    /// Attitude controller (attitude cycles).
    pub attitude: AttitudeGains,
    /// State estimator tuning.
    pub estimator: EstimatorGains,
    /// Reel tension loop gains, where the rig has a reel.
    #[serde(default)]
    pub reel: Option<crate::reel::ReelGains>,
    /// Formation-mode thruster laws (Eq. 37 and 38 on the floor), where the program flies a
    /// formation profile.
    #[serde(default)]
    pub formation: Option<FormationGains>,
}

/// The formation-mode laws of one simulator: the tangential angle PD of Eq. 37 (position
/// cycles) and the heading PD of Eq. 38 (attitude cycles).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FormationGains {
    /// K_theta: tangential force per radian of angle error about the structure's centre, N/rad.
    pub k_theta_n_per_rad: f64,
    /// K_theta': tangential force per rad/s of angle-rate error, N s/rad.
    pub k_theta_rate_n_s_per_rad: f64,
    /// K_e: torque per radian of heading error, N m/rad.
    pub k_e_nm_per_rad: f64,
    /// K_w: torque per rad/s of heading-rate error, N m s/rad.
    pub k_w_nm_s_per_rad: f64,
    /// Largest tangential force demand (feedback plus feed-forward), N.
    pub max_tangential_force_n: f64,
    /// Largest torque demand, N m.
    pub max_torque_nm: f64,
}

/// PD plus integral on position, in the floor frame, per axis.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PositionGains {
    /// Proportional gain, N/m.
    pub kp_n_per_m: f64,
    /// Integral gain, N/(m s).
    pub ki_n_per_m_s: f64,
    /// Derivative gain, N s/m.
    pub kd_n_s_per_m: f64,
    /// Integral term limit, N.
    pub integral_limit_n: f64,
    /// Force demand limit per axis, N.
    pub max_force_n: f64,
    /// Position error beyond which the integral is frozen, m.
    pub integral_zone_m: f64,
}

/// PD plus integral on heading.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AttitudeGains {
    /// Proportional gain, N m/rad.
    pub kp_nm_per_rad: f64,
    /// Integral gain, N m/(rad s).
    pub ki_nm_per_rad_s: f64,
    /// Derivative gain, N m s/rad.
    pub kd_nm_s_per_rad: f64,
    /// Integral term limit, N m.
    pub integral_limit_nm: f64,
    /// Torque demand limit, N m.
    pub max_torque_nm: f64,
    /// Heading error beyond which the integral is frozen, rad.
    pub integral_zone_rad: f64,
}

/// Estimator tuning.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstimatorGains {
    /// White acceleration noise driving the constant-velocity position filter, m/s^2 per sqrt(Hz).
    pub accel_noise_m_s2_per_sqrt_hz: f64,
    /// Gyro rate noise used by the heading filter, rad/s per sqrt(Hz).
    pub gyro_rate_noise_rad_s_per_sqrt_hz: f64,
    /// Gyro bias random walk used by the heading filter, rad/s per sqrt(s).
    pub gyro_bias_walk_rad_s_per_sqrt_s: f64,
    /// Innovation gate: fixes further than this many sigmas from the prediction are rejected.
    pub innovation_gate_sigma: f64,
    /// One-sigma velocity uncertainty when the position filter starts from its first fix, m/s.
    pub initial_velocity_sigma_m_s: f64,
    /// One-sigma gyro bias uncertainty when the heading filter starts, rad/s.
    pub initial_gyro_bias_sigma_rad_s: f64,
    /// Random walk of the floor's acceleration (the slope's pull, a state of the position
    /// filter), m/s^2 per sqrt(s); 0 with a zero initial sigma: no such state.
    pub floor_accel_walk_m_s2_per_sqrt_s: f64,
    /// One-sigma floor acceleration uncertainty when the position filter starts, m/s^2.
    pub initial_floor_accel_sigma_m_s2: f64,
    /// How long after the first fix the floor acceleration is held at zero, s (the start's
    /// transients are not taken for slope).
    pub floor_accel_hold_s: f64,
}

impl Gains {
    pub(crate) fn check(&self, c: &mut Checker) {
        let p = &self.position;
        c.non_negative("position.kp_n_per_m", p.kp_n_per_m);
        c.non_negative("position.ki_n_per_m_s", p.ki_n_per_m_s);
        c.non_negative("position.kd_n_s_per_m", p.kd_n_s_per_m);
        c.non_negative("position.integral_limit_n", p.integral_limit_n);
        c.positive("position.max_force_n", p.max_force_n);
        c.positive("position.integral_zone_m", p.integral_zone_m);
        let a = &self.attitude;
        c.non_negative("attitude.kp_nm_per_rad", a.kp_nm_per_rad);
        c.non_negative("attitude.ki_nm_per_rad_s", a.ki_nm_per_rad_s);
        c.non_negative("attitude.kd_nm_s_per_rad", a.kd_nm_s_per_rad);
        c.non_negative("attitude.integral_limit_nm", a.integral_limit_nm);
        c.positive("attitude.max_torque_nm", a.max_torque_nm);
        c.positive("attitude.integral_zone_rad", a.integral_zone_rad);
        let e = &self.estimator;
        c.positive(
            "estimator.accel_noise_m_s2_per_sqrt_hz",
            e.accel_noise_m_s2_per_sqrt_hz,
        );
        c.positive(
            "estimator.gyro_rate_noise_rad_s_per_sqrt_hz",
            e.gyro_rate_noise_rad_s_per_sqrt_hz,
        );
        c.positive(
            "estimator.gyro_bias_walk_rad_s_per_sqrt_s",
            e.gyro_bias_walk_rad_s_per_sqrt_s,
        );
        c.positive("estimator.innovation_gate_sigma", e.innovation_gate_sigma);
        c.positive(
            "estimator.initial_velocity_sigma_m_s",
            e.initial_velocity_sigma_m_s,
        );
        c.positive(
            "estimator.initial_gyro_bias_sigma_rad_s",
            e.initial_gyro_bias_sigma_rad_s,
        );
        c.non_negative(
            "estimator.floor_accel_walk_m_s2_per_sqrt_s",
            e.floor_accel_walk_m_s2_per_sqrt_s,
        );
        c.non_negative(
            "estimator.initial_floor_accel_sigma_m_s2",
            e.initial_floor_accel_sigma_m_s2,
        );
        c.non_negative("estimator.floor_accel_hold_s", e.floor_accel_hold_s);
        if let Some(r) = &self.reel {
            r.check(c);
        }
        if let Some(f) = &self.formation {
            c.non_negative("formation.k_theta_n_per_rad", f.k_theta_n_per_rad);
            c.non_negative(
                "formation.k_theta_rate_n_s_per_rad",
                f.k_theta_rate_n_s_per_rad,
            );
            c.non_negative("formation.k_e_nm_per_rad", f.k_e_nm_per_rad);
            c.non_negative("formation.k_w_nm_s_per_rad", f.k_w_nm_s_per_rad);
            c.positive("formation.max_tangential_force_n", f.max_tangential_force_n);
            c.positive("formation.max_torque_nm", f.max_torque_nm);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped() -> Gains {
        let text = include_str!("../gains.toml");
        toml::from_str(text).expect("shipped gains parse")
    }

    #[test]
    fn shipped_gains_pass_and_bad_estimator_values_are_named() {
        let mut c = Checker::default();
        shipped().check(&mut c);
        assert!(c.problems.is_empty(), "{:?}", c.problems);

        let mut g = shipped();
        g.estimator.initial_velocity_sigma_m_s = 0.0;
        g.estimator.initial_gyro_bias_sigma_rad_s = f64::NAN;
        g.position.max_force_n = -1.0;
        let mut c = Checker::default();
        g.check(&mut c);
        let keys: Vec<_> = c.problems.iter().map(|p| p.key.as_str()).collect();
        assert_eq!(
            keys,
            [
                "position.max_force_n",
                "estimator.initial_velocity_sigma_m_s",
                "estimator.initial_gyro_bias_sigma_rad_s"
            ]
        );
    }

    #[test]
    fn shipped_formation_gains_are_present_and_bad_ones_are_named() {
        let g = shipped();
        let f = g.formation.clone().expect("gains.toml has [formation]");
        assert!(f.k_theta_n_per_rad > 0.0 && f.k_w_nm_s_per_rad > 0.0);

        let mut g = shipped();
        if let Some(f) = g.formation.as_mut() {
            f.k_theta_rate_n_s_per_rad = -1.0;
            f.k_e_nm_per_rad = f64::INFINITY;
            f.max_torque_nm = 0.0;
        }
        let mut c = Checker::default();
        g.check(&mut c);
        let keys: Vec<_> = c.problems.iter().map(|p| p.key.as_str()).collect();
        assert_eq!(
            keys,
            [
                "formation.k_theta_rate_n_s_per_rad",
                "formation.k_e_nm_per_rad",
                "formation.max_torque_nm"
            ]
        );

        let unknown = include_str!("../gains.toml")
            .replace("[formation]", "[formation]\nk_radial_n_per_m = 1.0");
        assert!(
            toml::from_str::<Gains>(&unknown).is_err(),
            "unknown key refused"
        );
    }
}
