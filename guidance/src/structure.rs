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
    pub fn structure_inertia(&self, radius_m: f64) -> f64 {
        3.0 * (self.inertia_kg_m2 + self.mass_kg * radius_m * radius_m)
    }

    /// dI_vs/dt for a radius changing at `rate_m_s`, kg m^2/s.
    pub fn structure_inertia_rate(&self, radius_m: f64, rate_m_s: f64) -> f64 {
        6.0 * self.mass_kg * radius_m * rate_m_s
    }

    /// Equilibrium tension of each tether, f_d = M (w^2 d - d'') / sqrt(3) (Eq. 40), N.
    pub fn equilibrium_tension(&self, spin_rad_s: f64, radius_m: f64, accel_m_s2: f64) -> f64 {
        self.mass_kg * (spin_rad_s * spin_rad_s * radius_m - accel_m_s2) / SQRT_3
    }

    /// The spin rate that tension `tension_n` holds at radius `radius_m` with radial
    /// acceleration `accel_m_s2`, w = sqrt((sqrt(3) f + M d'') / (M d)) (Eq. 53), rad/s.
    /// `None` when the tension cannot supply the inward force the radius command needs.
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
