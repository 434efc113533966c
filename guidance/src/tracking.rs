//! The geometry of the thruster law (Eq. 37) on the floor: the signed angle theta from a
//! simulator's actual position to its desired one about the structure's centre, its rate,
//! and the tangential direction the thrust acts along.
//!
//! The paper multiplies an unsigned angle by the unit vector from r' toward r^d; a signed
//! angle times the counter-clockwise tangent is the same force and stays defined at
//! theta = 0, where the feed-forward thrust still needs a direction.

/// Where a simulator is against its desired position, seen from the structure's centre.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TangentialError {
    /// theta, rad: positive when the desired position is counter-clockwise of the actual one.
    pub theta_rad: f64,
    /// theta', rad/s.
    pub theta_rate_rad_s: f64,
    /// Counter-clockwise unit tangent at the actual position (z x r'/|r'|).
    pub tangent: [f64; 2],
    /// |r'|, the actual distance from the centre, m.
    pub radius_m: f64,
}

fn cross(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}

/// theta, theta' and the tangent for a body at `position_m` moving at `velocity_m_s`, whose
/// desired state is `desired_m`, `desired_velocity_m_s`, about `centre_m`. `None` when either
/// position sits on the centre, where no angle is defined.
///
/// A body at (1, 0) that should be at (0, 1) is a quarter turn behind: theta = pi/2, and
/// the tangent points along +y. If the desired point moves at (-1, 0) (turning at 1 rad/s
/// about the centre) while the body stands still, theta grows at 1 rad/s.
///
/// ```
/// use guidance::tracking::tangential_error;
/// use std::f64::consts::FRAC_PI_2;
/// let e = tangential_error([0.0, 0.0], [1.0, 0.0], [0.0, 0.0], [0.0, 1.0], [-1.0, 0.0]).unwrap();
/// assert!((e.theta_rad - FRAC_PI_2).abs() < 1e-12);
/// assert!((e.theta_rate_rad_s - 1.0).abs() < 1e-12);
/// assert!(e.tangent[0].abs() < 1e-12 && (e.tangent[1] - 1.0).abs() < 1e-12);
/// assert_eq!(e.radius_m, 1.0);
/// assert!(tangential_error([0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 1.0], [0.0, 0.0]).is_none());
/// ```
pub fn tangential_error(
    centre_m: [f64; 2],
    position_m: [f64; 2],
    velocity_m_s: [f64; 2],
    desired_m: [f64; 2],
    desired_velocity_m_s: [f64; 2],
) -> Option<TangentialError> {
    let r = [position_m[0] - centre_m[0], position_m[1] - centre_m[1]];
    let rd = [desired_m[0] - centre_m[0], desired_m[1] - centre_m[1]];
    let (r2, rd2) = (r[0] * r[0] + r[1] * r[1], rd[0] * rd[0] + rd[1] * rd[1]);
    if !(r2 > 0.0 && rd2 > 0.0 && r2.is_finite() && rd2.is_finite()) {
        return None;
    }
    let theta_rad = cross(r, rd).atan2(r[0] * rd[0] + r[1] * rd[1]);
    // The polar angle of a vector r moving at v turns at (r x v) / |r|^2.
    let theta_rate_rad_s = cross(rd, desired_velocity_m_s) / rd2 - cross(r, velocity_m_s) / r2;
    let radius_m = r2.sqrt();
    Some(TangentialError {
        theta_rad,
        theta_rate_rad_s,
        tangent: [-r[1] / radius_m, r[0] / radius_m],
        radius_m,
    })
}
