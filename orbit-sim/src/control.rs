//! The paper's controllers (section III.B.3) on the structure the guidance steps: thrusters
//! for the spin (tangential, Eq. 37, with the structure's torque fed forward) and the
//! out-of-plane motion, wheels for attitude (Eq. 38), reel tension (Eq. 39).

use crate::math::{V3, quat_axis_angle, quat_conj, quat_mul, rotate_back};
use guidance::desired::DesiredMotion;
use guidance::tracking::tangential_error;
use testbed_config::orbit::{Actuators, OrbitGains};

/// What a spacecraft's controller sees of it (position and velocity carry the sensor noise).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Measured {
    /// Position, structure frame, m.
    pub position_m: V3,
    /// Velocity, structure frame, m/s.
    pub velocity_m_s: V3,
    /// Attitude, body to structure frame.
    pub attitude: [f64; 4],
    /// Body rate, body frame, rad/s.
    pub rate_rad_s: V3,
    /// Wheel momentum, body frame, N m s.
    pub wheel_nms: V3,
}

/// The structure's part of one spacecraft's command.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StructureInput {
    /// The structure's torque (Eq. 34 with the command fed forward), N m.
    pub torque_nm: f64,
    /// Each body's own inertia about the spin axis, I_jvs, kg m^2.
    pub body_inertia_kg_m2: f64,
    /// Its spin acceleration, rad/s^2.
    pub spin_accel_rad_s2: f64,
    /// Its radius d = lambda r0, m.
    pub radius_m: f64,
}

/// Thrust, S frame, N (Eq. 37): the tangential loop plus the share of the structure's torque,
/// and the out-of-plane loop, each axis within the thrusters' limit. Returns the vector and
/// its signed component along the spin.
///
/// The structure's torque H_vs' includes the bodies' own spin change 3 I_jvs w'; the wheels
/// give that (`wheel_torque` feeds I w' forward), so each body's thrusters feed forward
/// only the rest, (H_vs' - 3 I_jvs w') / (3 d) = M (d w' + 2 d' w).
pub fn thrust(
    gains: &OrbitGains,
    limits: &Actuators,
    m: &Measured,
    desired: &DesiredMotion,
    vs: &StructureInput,
) -> (V3, f64) {
    let p = [m.position_m.x, m.position_m.y];
    let v = [m.velocity_m_s.x, m.velocity_m_s.y];
    let feed_forward =
        (vs.torque_nm - 3.0 * vs.body_inertia_kg_m2 * vs.spin_accel_rad_s2) / (3.0 * vs.radius_m);
    let (tangent, along) =
        match tangential_error([0.0, 0.0], p, v, desired.position_m, desired.velocity_m_s) {
            Some(e) => (
                V3::new(e.tangent[0], e.tangent[1], 0.0),
                feed_forward
                    + vs.radius_m
                        * (gains.tangential_stiffness_n_per_m * e.theta_rad
                            + gains.tangential_damping_n_s_per_m * e.theta_rate_rad_s),
            ),
            None => (V3::zeros(), 0.0),
        };
    let normal = -gains.out_of_plane_stiffness_n_per_m * m.position_m.z
        - gains.out_of_plane_damping_n_s_per_m * m.velocity_m_s.z;
    let lim = limits.thrust_max_per_axis_n;
    let f = (tangent * along + V3::new(0.0, 0.0, normal)).map(|c| c.clamp(-lim, lim));
    (f, f.dot(&tangent))
}

/// The desired attitude of a body with heading `heading_rad` about the spin axis.
pub fn desired_attitude(heading_rad: f64) -> [f64; 4] {
    quat_axis_angle(&V3::z(), heading_rad)
}

/// Attitude error: the rotation from the desired attitude to the actual, as the vector
/// part of twice the error quaternion (body frame), and the error quaternion.
pub fn attitude_error(attitude: &[f64; 4], desired: &[f64; 4]) -> (V3, [f64; 4]) {
    let mut qe = quat_mul(&quat_conj(desired), attitude);
    if qe[0] < 0.0 {
        qe = [-qe[0], -qe[1], -qe[2], -qe[3]];
    }
    (V3::new(qe[1], qe[2], qe[3]) * 2.0, qe)
}

/// Wheel torque on the body, body frame, N m (Eq. 38 with the gyroscopic terms and the
/// commanded spin acceleration fed forward), within the wheels' torque and momentum.
#[allow(clippy::too_many_arguments)]
pub fn wheel_torque(
    gains: &OrbitGains,
    limits: &Actuators,
    inertia: &nalgebra::Matrix3<f64>,
    m: &Measured,
    heading_rad: f64,
    spin_rad_s: f64,
    spin_accel_rad_s2: f64,
) -> V3 {
    let (e, qe) = attitude_error(&m.attitude, &desired_attitude(heading_rad));
    // The desired rate and acceleration about the spin axis, seen in the body frame.
    let axis = rotate_back(&qe, &V3::z());
    let w_d = axis * spin_rad_s;
    let wn = gains.attitude_natural_frequency_rad_s;
    let k_e = inertia * (wn * wn);
    let k_w = inertia * (2.0 * gains.attitude_damping_ratio * wn);
    let w = m.rate_rad_s;
    let tau = -(k_e * e) - k_w * (w - w_d)
        + w.cross(&(inertia * w + m.wheel_nms))
        + inertia * (axis * spin_accel_rad_s2);
    let lim = limits.wheel_torque_max_nm;
    let hmax = limits.wheel_momentum_max_nms;
    let mut out = tau.map(|c| c.clamp(-lim, lim));
    for i in 0..3 {
        // The wheel takes -tau: refuse what would load a saturated wheel further.
        let h = m.wheel_nms[i];
        if (h >= hmax && out[i] < 0.0) || (h <= -hmax && out[i] > 0.0) {
            out[i] = 0.0;
        }
    }
    out
}

/// Eq. 39: f = f_d + K_L (L - L_d) + K_L' (L' - L_d'), never below zero.
pub fn tension(
    gains: &OrbitGains,
    equilibrium_n: f64,
    length_m: f64,
    rate_m_s: f64,
    desired: &DesiredMotion,
) -> f64 {
    (equilibrium_n
        + gains.tether_length_gain_n_per_m * (length_m - desired.tether_length_m)
        + gains.tether_rate_gain_n_s_per_m * (rate_m_s - desired.tether_rate_m_s))
        .max(0.0)
}
