//! The spin-radius command (Eq. 42-43): a half-cosine rise to a constant rate, a hold, and a
//! half-cosine fall, with equal rise and fall times.

use crate::error::GuidanceError;
use std::f64::consts::PI;

/// The radius command and its derivatives at one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RadiusSample {
    /// d, m.
    pub radius_m: f64,
    /// d', m/s.
    pub rate_m_s: f64,
    /// d'', m/s^2.
    pub accel_m_s2: f64,
    /// d''', m/s^3 (jumps at the segment ends; Deployment II's spin-rate derivative needs it).
    pub jerk_m_s3: f64,
}

/// The spin-radius profile from d_s at t1 to d_e at t2.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RadiusProfile {
    start_radius_m: f64,
    end_radius_m: f64,
    t1_s: f64,
    t2_s: f64,
    /// Rise time tm1 - t1 = fall time t2 - tm2, s.
    ramp_s: f64,
    /// The constant rate a, m/s.
    peak_rate_m_s: f64,
}

impl RadiusProfile {
    /// The profile for radius `start_radius_m` -> `end_radius_m` between `t1_s` and `t2_s`,
    /// with `gamma` = (tm2 - tm1) / (t2 - t1) in [0, 1).
    ///
    /// The rise takes (1 - gamma)(t2 - t1)/2 and the constant rate is
    /// a = 2 (d_e - d_s) / ((t2 - t1)(1 + gamma)) (Eq. 43). From 1 m to 2 m over 10 s with
    /// gamma = 0.5: a rise of 2.5 s and a = 2 / 15 m/s.
    ///
    /// ```
    /// use guidance::radius::RadiusProfile;
    /// let p = RadiusProfile::new(1.0, 2.0, 0.0, 10.0, 0.5).unwrap();
    /// assert!((p.ramp_s() - 2.5).abs() < 1e-12);
    /// assert!((p.peak_rate_m_s() - 2.0 / 15.0).abs() < 1e-12);
    /// // gamma must be in [0, 1), and t2 after t1.
    /// assert!(RadiusProfile::new(1.0, 2.0, 0.0, 10.0, 1.0).is_err());
    /// assert!(RadiusProfile::new(1.0, 2.0, 5.0, 5.0, 0.5).is_err());
    /// ```
    pub fn new(
        start_radius_m: f64,
        end_radius_m: f64,
        t1_s: f64,
        t2_s: f64,
        gamma: f64,
    ) -> Result<Self, GuidanceError> {
        let bad = |name, value, reason| {
            Err(GuidanceError::BadParameter {
                name,
                value,
                reason,
            })
        };
        if !(start_radius_m.is_finite() && start_radius_m > 0.0) {
            return bad("start radius", start_radius_m, "must be positive");
        }
        if !(end_radius_m.is_finite() && end_radius_m > 0.0) {
            return bad("end radius", end_radius_m, "must be positive");
        }
        if !(t1_s.is_finite() && t2_s.is_finite() && t2_s > t1_s) {
            return bad("t2", t2_s, "must be finite and later than t1");
        }
        if !(0.0..1.0).contains(&gamma) {
            return bad("gamma", gamma, "must be in [0, 1)");
        }
        let duration = t2_s - t1_s;
        Ok(Self {
            start_radius_m,
            end_radius_m,
            t1_s,
            t2_s,
            ramp_s: (1.0 - gamma) * duration / 2.0,
            peak_rate_m_s: 2.0 * (end_radius_m - start_radius_m) / (duration * (1.0 + gamma)),
        })
    }

    /// d_s, m.
    pub fn start_radius_m(&self) -> f64 {
        self.start_radius_m
    }

    /// d_e, m.
    pub fn end_radius_m(&self) -> f64 {
        self.end_radius_m
    }

    /// Start of deployment t1, s.
    pub fn t1_s(&self) -> f64 {
        self.t1_s
    }

    /// End of deployment t2, s.
    pub fn t2_s(&self) -> f64 {
        self.t2_s
    }

    /// The constant radius rate a, m/s.
    pub fn peak_rate_m_s(&self) -> f64 {
        self.peak_rate_m_s
    }

    /// Rise (and fall) time, s.
    pub fn ramp_s(&self) -> f64 {
        self.ramp_s
    }

    /// The command at time `t_s` (Eq. 42): d_s before t1, d_e after t2.
    ///
    /// With the profile above: at the middle of the rise (t = 1.25 s) the rate is a/2 and the
    /// acceleration (a/2)(pi/2.5); in the hold at t = 5 s the radius is
    /// 1 + a (2.5/2 + 2.5) = 1.5 m, moving at a.
    ///
    /// ```
    /// use guidance::radius::RadiusProfile;
    /// use std::f64::consts::PI;
    /// let p = RadiusProfile::new(1.0, 2.0, 0.0, 10.0, 0.5).unwrap();
    /// let a = 2.0 / 15.0;
    /// let rise = p.sample(1.25);
    /// assert!((rise.rate_m_s - a / 2.0).abs() < 1e-12);
    /// assert!((rise.accel_m_s2 - a / 2.0 * PI / 2.5).abs() < 1e-12);
    /// let hold = p.sample(5.0);
    /// assert!((hold.radius_m - 1.5).abs() < 1e-12);
    /// assert!((hold.rate_m_s - a).abs() < 1e-12 && hold.accel_m_s2 == 0.0);
    /// assert_eq!(p.sample(-1.0).radius_m, 1.0);
    /// assert_eq!(p.sample(12.0).radius_m, 2.0);
    /// assert_eq!(p.sample(12.0).rate_m_s, 0.0);
    /// ```
    pub fn sample(&self, t_s: f64) -> RadiusSample {
        let (a, tau) = (self.peak_rate_m_s, self.ramp_s);
        let hold = (self.t2_s - self.t1_s) - 2.0 * tau;
        let still = |radius_m| RadiusSample {
            radius_m,
            rate_m_s: 0.0,
            accel_m_s2: 0.0,
            jerk_m_s3: 0.0,
        };
        if t_s <= self.t1_s {
            return still(self.start_radius_m);
        }
        if t_s >= self.t2_s {
            return still(self.end_radius_m);
        }
        let u = t_s - self.t1_s;
        let w = PI / tau;
        if u <= tau {
            let (s, c) = (w * u).sin_cos();
            return RadiusSample {
                radius_m: self.start_radius_m + a / 2.0 * (u - s / w),
                rate_m_s: a / 2.0 * (1.0 - c),
                accel_m_s2: a / 2.0 * w * s,
                jerk_m_s3: a / 2.0 * w * w * c,
            };
        }
        let radius_at_hold = self.start_radius_m + a * tau / 2.0;
        if u <= tau + hold {
            return RadiusSample {
                radius_m: radius_at_hold + a * (u - tau),
                rate_m_s: a,
                accel_m_s2: 0.0,
                jerk_m_s3: 0.0,
            };
        }
        let v = u - tau - hold;
        let (s, c) = (w * v).sin_cos();
        RadiusSample {
            radius_m: radius_at_hold + a * hold + a / 2.0 * (v + s / w),
            rate_m_s: a / 2.0 * (1.0 + c),
            accel_m_s2: -a / 2.0 * w * s,
            jerk_m_s3: -a / 2.0 * w * w * c,
        }
    }

    /// The integral of d from t1 to `t_s`, m s (negative before t1). Deployment I's torque is
    /// F1 d(t), so its momentum needs this in closed form.
    ///
    /// The rise and fall mirror each other about the middle, so over the whole deployment
    /// the mean radius is (d_s + d_e)/2: 1.5 m x 10 s = 15 m s here.
    ///
    /// ```
    /// use guidance::radius::RadiusProfile;
    /// let p = RadiusProfile::new(1.0, 2.0, 0.0, 10.0, 0.5).unwrap();
    /// assert!((p.integral_from_t1(10.0) - 15.0).abs() < 1e-12);
    /// assert!((p.integral_from_t1(12.0) - 19.0).abs() < 1e-12);
    /// assert!((p.integral_from_t1(-2.0) + 2.0).abs() < 1e-12);
    /// ```
    pub fn integral_from_t1(&self, t_s: f64) -> f64 {
        let (a, tau) = (self.peak_rate_m_s, self.ramp_s);
        let hold = (self.t2_s - self.t1_s) - 2.0 * tau;
        let w = PI / tau;
        let d_s = self.start_radius_m;
        if t_s <= self.t1_s {
            return d_s * (t_s - self.t1_s);
        }
        let u = (t_s - self.t1_s).min(self.t2_s - self.t1_s);
        // Rise: d = d_s + a/2 (x - sin(w x)/w); its integral over [0, x].
        let rise = |x: f64| d_s * x + a / 2.0 * (x * x / 2.0 + ((w * x).cos() - 1.0) / (w * w));
        let mut total = rise(u.min(tau));
        if u > tau {
            let radius_at_hold = d_s + a * tau / 2.0;
            let x = (u - tau).min(hold);
            total += radius_at_hold * x + a * x * x / 2.0;
        }
        if u > tau + hold {
            let radius_at_fall = d_s + a * tau / 2.0 + a * hold;
            let x = u - tau - hold;
            total += radius_at_fall * x + a / 2.0 * (x * x / 2.0 + (1.0 - (w * x).cos()) / (w * w));
        }
        if t_s > self.t2_s {
            total += self.end_radius_m * (t_s - self.t2_s);
        }
        total
    }
}
