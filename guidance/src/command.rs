//! Deployment I and II: the spin command that goes with the radius command (SPEC section 5).

use crate::error::GuidanceError;
use crate::radius::RadiusProfile;
use crate::structure::BodyMass;
use std::f64::consts::PI;

/// The structure's command at one instant: radius, spin, momentum and torque.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SpinCommand {
    /// d, m.
    pub radius_m: f64,
    /// d', m/s.
    pub radius_rate_m_s: f64,
    /// d'', m/s^2.
    pub radius_accel_m_s2: f64,
    /// w, rad/s.
    pub spin_rad_s: f64,
    /// w', rad/s^2.
    pub spin_accel_rad_s2: f64,
    /// H_vs = I_vs(d) w, N m s.
    pub momentum_nms: f64,
    /// H_vs' = I_vs' w + I_vs w', the torque the thrusters give the structure, N m.
    pub torque_nm: f64,
}

impl SpinCommand {
    /// Each simulator's share of the structure torque as a tangential force, H_vs' / (3 d), N.
    ///
    /// ```
    /// use guidance::command::spin_up;
    /// use guidance::structure::BodyMass;
    /// let body = BodyMass::new(10.0, 0.5).unwrap();
    /// // Halfway through a 10 s spin-up to 1 rad/s at 1 m: I_vs = 31.5 kg m^2,
    /// // w' = (pi / 20) rad/s^2, so each body pushes 31.5 (pi / 20) / 3 N.
    /// let c = spin_up(&body, 1.0, 0.0, 1.0, 10.0, 5.0);
    /// let expected = 31.5 * std::f64::consts::PI / 20.0 / 3.0;
    /// assert!((c.tangential_force_per_body_n() - expected).abs() < 1e-12);
    /// ```
    pub fn tangential_force_per_body_n(&self) -> f64 {
        self.torque_nm / (3.0 * self.radius_m)
    }
}

/// The spin-up at a fixed radius: the spin rises from `spin_from_rad_s` to `spin_to_rad_s`
/// with a half cosine over `duration_s` from t = 0, so the torque (I_vs w') starts and ends
/// at zero. After `duration_s` it spins at `spin_to_rad_s`.
///
/// From rest to 1 rad/s over 10 s at 1 m (I_vs = 31.5 kg m^2): halfway, the spin is
/// 0.5 rad/s, its rate (1 x pi / 20) rad/s^2 at the peak of the half cosine, and the
/// momentum 31.5 x 0.5 N m s.
///
/// ```
/// use guidance::command::spin_up;
/// use guidance::structure::BodyMass;
/// use std::f64::consts::PI;
/// let body = BodyMass::new(10.0, 0.5).unwrap();
/// let c = spin_up(&body, 1.0, 0.0, 1.0, 10.0, 5.0);
/// assert!((c.spin_rad_s - 0.5).abs() < 1e-12);
/// assert!((c.spin_accel_rad_s2 - PI / 20.0).abs() < 1e-12);
/// assert!((c.momentum_nms - 15.75).abs() < 1e-12);
/// assert!((c.torque_nm - 31.5 * PI / 20.0).abs() < 1e-12);
/// let after = spin_up(&body, 1.0, 0.0, 1.0, 10.0, 11.0);
/// assert_eq!((after.spin_rad_s, after.torque_nm), (1.0, 0.0));
/// ```
pub fn spin_up(
    body: &BodyMass,
    radius_m: f64,
    spin_from_rad_s: f64,
    spin_to_rad_s: f64,
    duration_s: f64,
    t_s: f64,
) -> SpinCommand {
    let inertia = body.structure_inertia(radius_m);
    let rise = spin_to_rad_s - spin_from_rad_s;
    let (spin, spin_accel) = if duration_s > 0.0 && t_s < duration_s {
        let x = PI * t_s.max(0.0) / duration_s;
        (
            spin_from_rad_s + rise * (1.0 - x.cos()) / 2.0,
            rise * PI / (2.0 * duration_s) * x.sin(),
        )
    } else {
        (spin_to_rad_s, 0.0)
    };
    SpinCommand {
        radius_m,
        radius_rate_m_s: 0.0,
        radius_accel_m_s2: 0.0,
        spin_rad_s: spin,
        spin_accel_rad_s2: spin_accel,
        momentum_nms: inertia * spin,
        torque_nm: inertia * spin_accel,
    }
}

/// The times of the paper's Fig. 11, s.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MomentumSchedule {
    /// Torque during deployment starts ramping up.
    pub t_sd_s: f64,
    /// Deployment starts.
    pub t1_s: f64,
    /// Deployment ends.
    pub t2_s: f64,
    /// Torque during deployment has ramped down.
    pub t_ed_s: f64,
    /// Torque after deployment starts ramping up.
    pub t_sa_s: f64,
    /// ... is fully up.
    pub t3_s: f64,
    /// ... starts ramping down.
    pub t4_s: f64,
    /// ... has ramped down.
    pub t_ea_s: f64,
}

/// Deployment I: the angular-momentum profile (Eq. 44-52).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MomentumProfile {
    radius: RadiusProfile,
    body: BodyMass,
    times: MomentumSchedule,
    start_momentum_nms: f64,
    momentum_change_nms: f64,
    during_force_n: f64,
    after_force_n: f64,
}

/// Integral over [0, x] of the half-cosine rise (1 - cos(pi s / len)) / 2.
fn rise_integral(x: f64, len: f64) -> f64 {
    (x - len / PI * (PI * x / len).sin()) / 2.0
}

/// Integral over [0, x] of the half-cosine fall (1 + cos(pi s / len)) / 2.
fn fall_integral(x: f64, len: f64) -> f64 {
    (x + len / PI * (PI * x / len).sin()) / 2.0
}

fn rise(x: f64, len: f64) -> f64 {
    (1.0 - (PI * x / len).cos()) / 2.0
}

fn fall(x: f64, len: f64) -> f64 {
    (1.0 + (PI * x / len).cos()) / 2.0
}

impl MomentumProfile {
    /// The profile that takes the structure from spin `start_spin_rad_s` at the start radius
    /// to `end_spin_rad_s` at the end radius, giving share `x` of the momentum change
    /// during deployment and the rest after it.
    pub fn new(
        radius: RadiusProfile,
        body: BodyMass,
        times: MomentumSchedule,
        start_spin_rad_s: f64,
        end_spin_rad_s: f64,
        x: f64,
    ) -> Result<Self, GuidanceError> {
        let t = times;
        let ordered = t.t_sd_s < t.t1_s
            && t.t2_s < t.t_ed_s
            && t.t_ed_s <= t.t_sa_s
            && t.t_sa_s < t.t3_s
            && t.t3_s <= t.t4_s
            && t.t4_s < t.t_ea_s;
        if !ordered || t.t1_s != radius.t1_s() || t.t2_s != radius.t2_s() {
            return Err(GuidanceError::BadParameter {
                name: "Deployment I schedule",
                value: t.t1_s,
                reason: "times must be ordered t_sd < t1 < t2 < t_ed <= t_sa < t3 <= t4 < t_ea and match the radius profile",
            });
        }
        let (d_s, d_e) = (radius.start_radius_m(), radius.end_radius_m());
        let start_momentum_nms = body.structure_inertia(d_s) * start_spin_rad_s;
        let momentum_change_nms = body.structure_inertia(d_e) * end_spin_rad_s - start_momentum_nms;
        // Each force times the integral of its torque shape gives its share (Eq. 45-46, 52).
        let during_shape = d_s * (t.t1_s - t.t_sd_s) / 2.0
            + radius.integral_from_t1(t.t2_s)
            + d_e * (t.t_ed_s - t.t2_s) / 2.0;
        let after_shape =
            d_e * ((t.t3_s - t.t_sa_s) / 2.0 + (t.t4_s - t.t3_s) + (t.t_ea_s - t.t4_s) / 2.0);
        Ok(Self {
            radius,
            body,
            times,
            start_momentum_nms,
            momentum_change_nms,
            during_force_n: x * momentum_change_nms / during_shape,
            after_force_n: (1.0 - x) * momentum_change_nms / after_shape,
        })
    }

    /// H_all, the momentum change the deployment needs, N m s.
    pub fn momentum_change_nms(&self) -> f64 {
        self.momentum_change_nms
    }

    /// F1, the total structure thrust during deployment (Eq. 50), N.
    pub fn during_force_n(&self) -> f64 {
        self.during_force_n
    }

    /// F2, the total structure thrust after deployment (Eq. 51), N.
    pub fn after_force_n(&self) -> f64 {
        self.after_force_n
    }

    /// H_vs and H_vs' at `t_s` (Eq. 52 and its integral), N m s and N m.
    pub fn momentum(&self, t_s: f64) -> (f64, f64) {
        let t = &self.times;
        let (f1, f2) = (self.during_force_n, self.after_force_n);
        let (d_s, d_e) = (self.radius.start_radius_m(), self.radius.end_radius_m());
        let mut h = self.start_momentum_nms;
        if t_s < t.t_sd_s {
            return (h, 0.0);
        }
        let len = t.t1_s - t.t_sd_s;
        if t_s < t.t1_s {
            let x = t_s - t.t_sd_s;
            return (
                h + f1 * d_s * rise_integral(x, len),
                f1 * d_s * rise(x, len),
            );
        }
        h += f1 * d_s * len / 2.0;
        if t_s < t.t2_s {
            let d = self.radius.sample(t_s).radius_m;
            return (h + f1 * self.radius.integral_from_t1(t_s), f1 * d);
        }
        h += f1 * self.radius.integral_from_t1(t.t2_s);
        let len = t.t_ed_s - t.t2_s;
        if t_s < t.t_ed_s {
            let x = t_s - t.t2_s;
            return (
                h + f1 * d_e * fall_integral(x, len),
                f1 * d_e * fall(x, len),
            );
        }
        h += f1 * d_e * len / 2.0;
        if t_s < t.t_sa_s {
            return (h, 0.0);
        }
        let len = t.t3_s - t.t_sa_s;
        if t_s < t.t3_s {
            let x = t_s - t.t_sa_s;
            return (
                h + f2 * d_e * rise_integral(x, len),
                f2 * d_e * rise(x, len),
            );
        }
        h += f2 * d_e * len / 2.0;
        if t_s < t.t4_s {
            return (h + f2 * d_e * (t_s - t.t3_s), f2 * d_e);
        }
        h += f2 * d_e * (t.t4_s - t.t3_s);
        let len = t.t_ea_s - t.t4_s;
        if t_s < t.t_ea_s {
            let x = t_s - t.t4_s;
            return (
                h + f2 * d_e * fall_integral(x, len),
                f2 * d_e * fall(x, len),
            );
        }
        (h + f2 * d_e * len / 2.0, 0.0)
    }

    /// The command at `t_s`: w = H_vs / I_vs(d), w' = (H_vs' - I_vs' w) / I_vs (Eq. 47-49).
    pub fn sample(&self, t_s: f64) -> SpinCommand {
        let r = self.radius.sample(t_s);
        let (momentum_nms, torque_nm) = self.momentum(t_s);
        let inertia = self.body.structure_inertia(r.radius_m);
        let spin = momentum_nms / inertia;
        let inertia_rate = self.body.structure_inertia_rate(r.radius_m, r.rate_m_s);
        SpinCommand {
            radius_m: r.radius_m,
            radius_rate_m_s: r.rate_m_s,
            radius_accel_m_s2: r.accel_m_s2,
            spin_rad_s: spin,
            spin_accel_rad_s2: (torque_nm - inertia_rate * spin) / inertia,
            momentum_nms,
            torque_nm,
        }
    }
}

/// Deployment II: the tension profile (Eq. 53-54).
///
/// The tension moves from T_s to T_e along a half cosine while the radius follows its
/// profile, and the spin is whatever that tension holds (Eq. 53). A 10 kg body from 1 m at
/// 1 rad/s to 2 m at 0.5 rad/s, over 10 s with gamma = 0.5: T_s = 10 / sqrt(3) N,
/// T_e = 5 / sqrt(3) N; at t = 5 s the tension is their mean, 7.5 / sqrt(3) N, falling at
/// (T_e - T_s)(pi / 10) / 2, and the radius is 1.5 m with no acceleration, so
/// w = sqrt(sqrt(3) f / (M d)) = sqrt(7.5 / 15) rad/s.
///
/// ```
/// use guidance::command::TensionProfile;
/// use guidance::radius::RadiusProfile;
/// use guidance::structure::BodyMass;
/// use std::f64::consts::PI;
/// let s3 = 3f64.sqrt();
/// let radius = RadiusProfile::new(1.0, 2.0, 0.0, 10.0, 0.5).unwrap();
/// let p = TensionProfile::new(radius, BodyMass::new(10.0, 0.5).unwrap(), 1.0, 0.5);
/// assert!((p.start_tension_n() - 10.0 / s3).abs() < 1e-12);
/// assert!((p.end_tension_n() - 5.0 / s3).abs() < 1e-12);
/// let (f, f_rate) = p.tension(5.0);
/// assert!((f - 7.5 / s3).abs() < 1e-12);
/// assert!((f_rate + 5.0 / s3 * PI / 20.0).abs() < 1e-12);
/// let c = p.sample(5.0).unwrap();
/// assert!((c.radius_m - 1.5).abs() < 1e-12);
/// assert!((c.spin_rad_s - 0.5f64.sqrt()).abs() < 1e-12);
/// // Before and after, the end tensions hold the end spins.
/// assert!((p.sample(0.0).unwrap().spin_rad_s - 1.0).abs() < 1e-12);
/// assert!((p.sample(10.0).unwrap().spin_rad_s - 0.5).abs() < 1e-12);
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TensionProfile {
    radius: RadiusProfile,
    body: BodyMass,
    start_tension_n: f64,
    end_tension_n: f64,
}

impl TensionProfile {
    /// The profile whose tension moves from the equilibrium at (start spin, start radius)
    /// to the one at (end spin, end radius).
    pub fn new(
        radius: RadiusProfile,
        body: BodyMass,
        start_spin_rad_s: f64,
        end_spin_rad_s: f64,
    ) -> Self {
        Self {
            radius,
            body,
            start_tension_n: body.equilibrium_tension(
                start_spin_rad_s,
                radius.start_radius_m(),
                0.0,
            ),
            end_tension_n: body.equilibrium_tension(end_spin_rad_s, radius.end_radius_m(), 0.0),
        }
    }

    /// T_s = M w_s^2 d_s / sqrt(3), N.
    pub fn start_tension_n(&self) -> f64 {
        self.start_tension_n
    }

    /// T_e = M w_e^2 d_e / sqrt(3), N.
    pub fn end_tension_n(&self) -> f64 {
        self.end_tension_n
    }

    /// The tension command of Eq. 54 and its time derivative at `t_s`, N and N/s.
    pub fn tension(&self, t_s: f64) -> (f64, f64) {
        let (t1, t2) = (self.radius.t1_s(), self.radius.t2_s());
        let (ts, te) = (self.start_tension_n, self.end_tension_n);
        if t_s <= t1 {
            return (ts, 0.0);
        }
        if t_s >= t2 {
            return (te, 0.0);
        }
        let w = PI / (t2 - t1);
        let (s, c) = (w * (t_s - t1)).sin_cos();
        (
            (ts + te) / 2.0 - (te - ts) * c / 2.0,
            (te - ts) * w * s / 2.0,
        )
    }

    /// The command at `t_s`: w from Eq. 53, and w' by differentiating it.
    pub fn sample(&self, t_s: f64) -> Result<SpinCommand, GuidanceError> {
        let r = self.radius.sample(t_s);
        let (f, f_rate) = self.tension(t_s);
        let m = self.body.mass_kg;
        let spin = self
            .body
            .spin_for_tension(f, r.radius_m, r.accel_m_s2)
            .ok_or(GuidanceError::NoSpinForTension { t_s })?;
        // w^2 = N / D with N = sqrt(3) f + M d'' and D = M d.
        let sqrt3 = 3.0_f64.sqrt();
        let num = sqrt3 * f + m * r.accel_m_s2;
        let num_rate = sqrt3 * f_rate + m * r.jerk_m_s3;
        let den = m * r.radius_m;
        let den_rate = m * r.rate_m_s;
        let spin_accel = (num_rate * den - num * den_rate) / (den * den) / (2.0 * spin);
        let inertia = self.body.structure_inertia(r.radius_m);
        let inertia_rate = self.body.structure_inertia_rate(r.radius_m, r.rate_m_s);
        Ok(SpinCommand {
            radius_m: r.radius_m,
            radius_rate_m_s: r.rate_m_s,
            radius_accel_m_s2: r.accel_m_s2,
            spin_rad_s: spin,
            spin_accel_rad_s2: spin_accel,
            momentum_nms: inertia * spin,
            torque_nm: inertia_rate * spin + inertia * spin_accel,
        })
    }
}

/// Either deployment's command generator.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DeploymentCommand {
    /// Deployment I.
    Momentum(MomentumProfile),
    /// Deployment II.
    Tension(TensionProfile),
}

impl DeploymentCommand {
    /// The command at `t_s`.
    pub fn sample(&self, t_s: f64) -> Result<SpinCommand, GuidanceError> {
        match self {
            DeploymentCommand::Momentum(p) => Ok(p.sample(t_s)),
            DeploymentCommand::Tension(p) => p.sample(t_s),
        }
    }
}
