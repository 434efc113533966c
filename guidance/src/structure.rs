//! The virtual structure's mass properties and the tension that holds it (Eq. 27, 40, 53).

use crate::error::GuidanceError;

/// sqrt(3): each body's two tethers pull at 30 degrees from its radial line.
const SQRT_3: f64 = 1.732_050_807_568_877_2;

/// Mass and inertia of each of the three bodies of the structure.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BodyMass {
    /// m_vs = M, kg.
    pub mass_kg: f64,
    /// I_jvs, kg m^2 about the spin axis.
    pub inertia_kg_m2: f64,
}

impl BodyMass {
    /// I_vs(d) = sum_j (I_jvs + m_vs d^2) (Eq. 27), kg m^2.
    ///
    /// ```
    /// use guidance::structure::BodyMass;
    /// let body = BodyMass::new(10.0, 0.5).unwrap();
    /// // 3 x (0.5 + 10 x 1^2)
    /// assert!((body.structure_inertia(1.0) - 31.5).abs() < 1e-12);
    /// // 6 M d d' = 6 x 10 x 1 x 0.1
    /// assert!((body.structure_inertia_rate(1.0, 0.1) - 6.0).abs() < 1e-12);
    /// ```
    pub fn structure_inertia(&self, radius_m: f64) -> f64 {
        3.0 * (self.inertia_kg_m2 + self.mass_kg * radius_m * radius_m)
    }

    /// dI_vs/dt for a radius changing at `rate_m_s`, kg m^2/s.
    pub fn structure_inertia_rate(&self, radius_m: f64, rate_m_s: f64) -> f64 {
        6.0 * self.mass_kg * radius_m * rate_m_s
    }

    /// Equilibrium tension of each tether, f_d = M (w^2 d - d'') / sqrt(3) (Eq. 40), N.
    ///
    /// Each body's two tethers pull at 30 degrees from its radial line, so together they
    /// give sqrt(3) f_d inward. 10 kg spinning at 0.5 rad/s on a sqrt(3) m radius needs
    /// 10 x 0.25 x sqrt(3) / sqrt(3) = 2.5 N; a radius accelerating outward needs less.
    ///
    /// ```
    /// use guidance::structure::BodyMass;
    /// let body = BodyMass::new(10.0, 0.5).unwrap();
    /// let f = body.equilibrium_tension(0.5, 3f64.sqrt(), 0.0);
    /// assert!((f - 2.5).abs() < 1e-12);
    /// // 10 x (1 x 1 - 0.25) / sqrt(3)
    /// let f = body.equilibrium_tension(1.0, 1.0, 0.25);
    /// assert!((f - 7.5 / 3f64.sqrt()).abs() < 1e-12);
    /// ```
    pub fn equilibrium_tension(&self, spin_rad_s: f64, radius_m: f64, accel_m_s2: f64) -> f64 {
        self.mass_kg * (spin_rad_s * spin_rad_s * radius_m - accel_m_s2) / SQRT_3
    }

    /// The spin rate that tension `tension_n` holds at radius `radius_m` with radial
    /// acceleration `accel_m_s2`, w = sqrt((sqrt(3) f + M d'') / (M d)) (Eq. 53), rad/s.
    /// `None` when the tension cannot supply the inward force the radius command needs.
    ///
    /// It inverts Eq. 40: the 2.5 N above holds 0.5 rad/s at sqrt(3) m.
    ///
    /// ```
    /// use guidance::structure::BodyMass;
    /// let body = BodyMass::new(10.0, 0.5).unwrap();
    /// let w = body.spin_for_tension(2.5, 3f64.sqrt(), 0.0).unwrap();
    /// assert!((w - 0.5).abs() < 1e-12);
    /// // A slack tether cannot hold any spin, nor can 1 N against a 0.5 m/s^2 pull inward.
    /// assert_eq!(body.spin_for_tension(0.0, 1.0, 0.0), None);
    /// assert_eq!(body.spin_for_tension(1.0, 1.0, -0.5), None);
    /// ```
    pub fn spin_for_tension(&self, tension_n: f64, radius_m: f64, accel_m_s2: f64) -> Option<f64> {
        let square = (SQRT_3 * tension_n + self.mass_kg * accel_m_s2) / (self.mass_kg * radius_m);
        (square.is_finite() && square > 0.0).then(|| square.sqrt())
    }

    /// Checked construction.
    pub fn new(mass_kg: f64, inertia_kg_m2: f64) -> Result<Self, GuidanceError> {
        if !(mass_kg.is_finite() && mass_kg > 0.0) {
            return Err(GuidanceError::BadParameter {
                name: "body mass",
                value: mass_kg,
                reason: "must be positive",
            });
        }
        if !(inertia_kg_m2.is_finite() && inertia_kg_m2 >= 0.0) {
            return Err(GuidanceError::BadParameter {
                name: "body inertia",
                value: inertia_kg_m2,
                reason: "must not be negative",
            });
        }
        Ok(Self {
            mass_kg,
            inertia_kg_m2,
        })
    }
}
