//! Planar maths shared by the flight software, the simulator and the ground station: angle
//! wrapping, rotation, the kinematics of a point on a moving body, a square footprint's reach,
//! and the small seeded generator behind repeatable noise.
//!
//! The floor frame has x along the floor's long side, y along its short side, and angles
//! counter-clockwise from +x. Everything here is pure and allocation-free.

use core::f64::consts::{PI, TAU};

/// An angle folded into (-pi, pi]: the range the flight software and the figures use.
///
/// ```
/// use rig_api::planar::wrap_angle;
/// use std::f64::consts::PI;
/// assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12);
/// assert!((wrap_angle(-PI) - PI).abs() < 1e-12);
/// assert!((wrap_angle(0.1 - 4.0 * PI) - 0.1).abs() < 1e-12);
/// ```
pub fn wrap_angle(a: f64) -> f64 {
    let w = a.rem_euclid(TAU);
    if w > PI { w - TAU } else { w }
}

/// An angle folded into [-pi, pi): the range a vision system reports a heading in.
///
/// ```
/// use rig_api::planar::wrap_angle_from_minus_pi;
/// use std::f64::consts::PI;
/// assert!((wrap_angle_from_minus_pi(PI) + PI).abs() < 1e-12);
/// assert!((wrap_angle_from_minus_pi(2.5 * PI) - 0.5 * PI).abs() < 1e-12);
/// ```
pub fn wrap_angle_from_minus_pi(a: f64) -> f64 {
    let w = (a + PI).rem_euclid(TAU) - PI;
    // rem_euclid can round up to TAU itself for a tiny negative argument.
    if w >= PI { w - TAU } else { w }
}

/// `v` turned counter-clockwise by `angle_rad`.
///
/// ```
/// use rig_api::planar::rotate;
/// let r = rotate(std::f64::consts::FRAC_PI_2, [1.0, 0.0]);
/// assert!(r[0].abs() < 1e-12 && (r[1] - 1.0).abs() < 1e-12);
/// ```
pub fn rotate(angle_rad: f64, v: [f64; 2]) -> [f64; 2] {
    let (s, c) = angle_rad.sin_cos();
    [c * v[0] - s * v[1], s * v[0] + c * v[1]]
}

/// Half the extent, along either floor axis, of a square footprint of half-side `half_m`
/// turned by `heading_rad`: how far its corners reach from its centre in x and in y.
///
/// ```
/// use rig_api::planar::footprint_reach_m;
/// assert!((footprint_reach_m(0.3, 0.0) - 0.3).abs() < 1e-12);
/// let diagonal = footprint_reach_m(0.3, std::f64::consts::FRAC_PI_4);
/// assert!((diagonal - 0.3 * 2f64.sqrt()).abs() < 1e-12);
/// ```
pub fn footprint_reach_m(half_m: f64, heading_rad: f64) -> f64 {
    let (s, c) = heading_rad.sin_cos();
    half_m * (c.abs() + s.abs())
}

/// A rigid body's planar state: where its centre is, how it moves, and how it turns.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BodyKinematics {
    /// Centre position, floor frame, m.
    pub position_m: [f64; 2],
    /// Centre velocity, floor frame, m/s.
    pub velocity_m_s: [f64; 2],
    /// Heading, rad, counter-clockwise from the floor's x axis.
    pub heading_rad: f64,
    /// Angular rate, rad/s, counter-clockwise positive.
    pub rate_rad_s: f64,
}

impl BodyKinematics {
    /// Position and velocity, floor frame, of the point fixed at `offset_body_m` in the body
    /// frame: r = R(heading) a, p = c + r, v = c' + w z x r.
    ///
    /// ```
    /// use rig_api::planar::BodyKinematics;
    /// let body = BodyKinematics { position_m: [1.0, 2.0], rate_rad_s: 0.5, ..Default::default() };
    /// let (p, v) = body.point([0.2, 0.0]);
    /// assert_eq!(p, [1.2, 2.0]);
    /// assert!(v[0].abs() < 1e-12 && (v[1] - 0.1).abs() < 1e-12);
    /// ```
    pub fn point(&self, offset_body_m: [f64; 2]) -> ([f64; 2], [f64; 2]) {
        let r = rotate(self.heading_rad, offset_body_m);
        (
            [self.position_m[0] + r[0], self.position_m[1] + r[1]],
            [
                self.velocity_m_s[0] - self.rate_rad_s * r[1],
                self.velocity_m_s[1] + self.rate_rad_s * r[0],
            ],
        )
    }

    /// The body `tau_s` seconds on, coasting at its present velocity and rate.
    pub fn coasted(&self, tau_s: f64) -> BodyKinematics {
        BodyKinematics {
            position_m: [
                self.position_m[0] + self.velocity_m_s[0] * tau_s,
                self.position_m[1] + self.velocity_m_s[1] * tau_s,
            ],
            heading_rad: self.heading_rad + self.rate_rad_s * tau_s,
            ..*self
        }
    }

    /// Whether every number is finite.
    pub fn is_finite(&self) -> bool {
        self.position_m.iter().all(|v| v.is_finite())
            && self.velocity_m_s.iter().all(|v| v.is_finite())
            && self.heading_rad.is_finite()
            && self.rate_rad_s.is_finite()
    }
}

/// SplitMix64 (Steele, Lea and Flood): a tiny, fast, seeded generator. It expands one seed
/// into well-mixed state words, and draws repeatable noise where statistical quality beyond
/// that is not needed.
///
/// ```
/// use rig_api::planar::SplitMix64;
/// // The reference generator's first output for seed 1234567.
/// assert_eq!(SplitMix64::new(1_234_567).next_u64(), 6_457_827_717_110_365_317);
/// ```
#[derive(Clone, Debug)]
pub struct SplitMix64 {
    state: u64,
    spare_gaussian: Option<f64>,
}

impl SplitMix64 {
    /// A generator started from `seed`.
    pub fn new(seed: u64) -> Self {
        SplitMix64 {
            state: seed,
            spare_gaussian: None,
        }
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in the open interval (0, 1): never 0, so its logarithm is finite.
    pub fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    /// Uniform in [lo, hi).
    pub fn uniform_in(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Standard normal (Box-Muller, both values of a pair used).
    pub fn gaussian(&mut self) -> f64 {
        if let Some(z) = self.spare_gaussian.take() {
            return z;
        }
        let r = (-2.0 * self.uniform().ln()).sqrt();
        let a = TAU * self.uniform();
        self.spare_gaussian = Some(r * a.sin());
        r * a.cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::f64::consts::FRAC_PI_2;

    #[test]
    fn both_wraps_agree_inside_and_differ_only_at_the_cut() {
        for k in -2000..=2000 {
            let a = f64::from(k) * 0.01;
            let upper = wrap_angle(a);
            let lower = wrap_angle_from_minus_pi(a);
            assert!(upper > -PI && upper <= PI, "{a} -> {upper}");
            assert!((-PI..PI).contains(&lower), "{a} -> {lower}");
            assert!((wrap_angle(upper - a)).abs() < 1e-9);
            if upper < PI - 1e-9 {
                assert!((upper - lower).abs() < 1e-9, "{a}: {upper} vs {lower}");
            }
        }
        assert!((wrap_angle(-PI) - PI).abs() < 1e-12);
        assert!((wrap_angle_from_minus_pi(PI) + PI).abs() < 1e-12);
        assert!(wrap_angle_from_minus_pi(-1e-18) < PI);
    }

    #[test]
    fn splitmix_matches_reference_values() {
        let mut sm = SplitMix64::new(1_234_567);
        assert_eq!(sm.next_u64(), 6_457_827_717_110_365_317);
        assert_eq!(sm.next_u64(), 3_203_168_211_198_807_973);
    }

    #[test]
    fn gaussian_has_unit_spread() {
        let mut sm = SplitMix64::new(7);
        let n = 20_000;
        let (mut sum, mut sq) = (0.0, 0.0);
        for _ in 0..n {
            let z = sm.gaussian();
            sum += z;
            sq += z * z;
        }
        let mean = sum / f64::from(n);
        let var = sq / f64::from(n) - mean * mean;
        assert!(mean.abs() < 0.03, "mean {mean}");
        assert!((var - 1.0).abs() < 0.05, "variance {var}");
    }

    #[test]
    fn a_spinning_point_moves_tangentially() {
        let body = BodyKinematics {
            position_m: [0.0, 0.0],
            velocity_m_s: [0.1, 0.0],
            heading_rad: FRAC_PI_2,
            rate_rad_s: 2.0,
        };
        let (p, v) = body.point([0.5, 0.0]);
        assert!(p[0].abs() < 1e-12 && (p[1] - 0.5).abs() < 1e-12);
        assert!((v[0] - (0.1 - 1.0)).abs() < 1e-12 && v[1].abs() < 1e-12);
        let later = body.coasted(0.5);
        assert_eq!(later.position_m, [0.05, 0.0]);
        assert!((later.heading_rad - (FRAC_PI_2 + 1.0)).abs() < 1e-12);
    }
}
