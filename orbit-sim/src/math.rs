//! Vectors and quaternions. A quaternion is [w, x, y, z] and maps body to structure frame.

/// A 3-vector.
pub type V3 = nalgebra::Vector3<f64>;

/// Hamilton product a b.
pub fn quat_mul(a: &[f64; 4], b: &[f64; 4]) -> [f64; 4] {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

/// The conjugate (the inverse of a unit quaternion).
pub fn quat_conj(q: &[f64; 4]) -> [f64; 4] {
    [q[0], -q[1], -q[2], -q[3]]
}

/// q' = q (0, w) / 2 for a body rate `w` in the body frame.
pub fn quat_derivative(q: &[f64; 4], w: &V3) -> [f64; 4] {
    let p = quat_mul(q, &[0.0, w.x, w.y, w.z]);
    [0.5 * p[0], 0.5 * p[1], 0.5 * p[2], 0.5 * p[3]]
}

/// The rotation by `angle_rad` about unit `axis`.
pub fn quat_axis_angle(axis: &V3, angle_rad: f64) -> [f64; 4] {
    let (s, c) = (angle_rad / 2.0).sin_cos();
    [c, axis.x * s, axis.y * s, axis.z * s]
}

/// q v q* (body to structure frame for the attitude quaternion).
pub fn rotate(q: &[f64; 4], v: &V3) -> V3 {
    let u = V3::new(q[1], q[2], q[3]);
    let w = q[0];
    let t = u.cross(v) * 2.0;
    v + t * w + u.cross(&t)
}

/// q* v q (structure to body frame).
pub fn rotate_back(q: &[f64; 4], v: &V3) -> V3 {
    rotate(&quat_conj(q), v)
}

/// The angle of a rotation, rad, in [0, pi].
pub fn quat_angle(q: &[f64; 4]) -> f64 {
    let n = (q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    2.0 * n.atan2(q[0].abs())
}
