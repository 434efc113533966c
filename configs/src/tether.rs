//! The tethers between the simulators, as the simulated plant models them (SPEC section 7):
//! lumped point masses joined by spring-dampers that act only in tension.
//!
//! Tether j leaves simulator j at its reel exit (`out_attach_m`) and is tied to simulator
//! k = j+1 (mod 3) at `in_attach_m`, the same body-frame points on every simulator.

use crate::validate::Checker;
use serde::{Deserialize, Serialize};

/// The tether line and its lumped-mass discretisation (rig.toml `[tether]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TetherModel {
    /// Mass per unit length of the line, kg/m.
    pub linear_density_kg_per_m: f64,
    /// Effective Young's modulus of the line, N/mm^2.
    pub youngs_modulus_n_per_mm2: f64,
    /// Load-bearing cross-section of the line, mm^2.
    pub cross_section_mm2: f64,
    /// Axial damping: tension per unit strain rate, N s. An element of rest length dL has
    /// the dashpot c = this / dL, so the line's damping does not depend on the element count.
    pub axial_damping_n_s: f64,
    /// Rest length of one element between two lumped masses, dL, m.
    pub element_length_m: f64,
    /// Masses set aside for each tether; paying out past them lengthens the reel-side element
    /// instead of releasing more.
    pub max_masses_per_tether: u32,
    /// The reel-side element is absorbed (its mass taken back into the reel) when its rest
    /// length falls below this fraction of dL.
    pub absorb_below_fraction: f64,
    /// A new mass is released when the reel-side element's rest length exceeds this fraction
    /// of dL; more than 1 + `absorb_below_fraction`, so the two events cannot chatter.
    pub release_above_fraction: f64,
    /// Longest step of the tether integrator, ms; a plant step is split into steps no longer.
    pub integration_step_ms: f64,
    /// Where tether j leaves simulator j (the reel exit), body frame, m.
    pub out_attach_m: [f64; 2],
    /// Where tether j-1 is tied to simulator j, body frame, m.
    pub in_attach_m: [f64; 2],
}

impl TetherModel {
    /// Axial stiffness E A, N.
    pub fn axial_stiffness_n(&self) -> f64 {
        self.youngs_modulus_n_per_mm2 * self.cross_section_mm2
    }

    /// Mass of one lumped element, kg.
    pub fn element_mass_kg(&self) -> f64 {
        self.linear_density_kg_per_m * self.element_length_m
    }

    pub(crate) fn check(&self, c: &mut Checker) {
        c.positive(
            "tether.linear_density_kg_per_m",
            self.linear_density_kg_per_m,
        );
        c.positive(
            "tether.youngs_modulus_n_per_mm2",
            self.youngs_modulus_n_per_mm2,
        );
        c.positive("tether.cross_section_mm2", self.cross_section_mm2);
        c.non_negative("tether.axial_damping_n_s", self.axial_damping_n_s);
        c.in_range("tether.element_length_m", self.element_length_m, 1e-3, 10.0);
        if self.max_masses_per_tether == 0 || self.max_masses_per_tether > 10_000 {
            c.fail(
                "tether.max_masses_per_tether",
                format!(
                    "must be between 1 and 10000, got {}",
                    self.max_masses_per_tether
                ),
            );
        }
        c.in_range(
            "tether.absorb_below_fraction",
            self.absorb_below_fraction,
            0.05,
            0.9,
        );
        c.in_range(
            "tether.release_above_fraction",
            self.release_above_fraction,
            1.0,
            3.0,
        );
        if self.release_above_fraction <= 1.0 + self.absorb_below_fraction {
            c.fail(
                "tether.release_above_fraction",
                format!(
                    "must exceed 1 + absorb_below_fraction ({}), or a release would be \
                     absorbed at once",
                    1.0 + self.absorb_below_fraction
                ),
            );
        }
        c.in_range(
            "tether.integration_step_ms",
            self.integration_step_ms,
            1e-3,
            1.0,
        );
        for (name, point) in [
            ("tether.out_attach_m", self.out_attach_m),
            ("tether.in_attach_m", self.in_attach_m),
        ] {
            for (axis, v) in point.iter().enumerate() {
                c.in_range(&format!("{name}[{axis}]"), *v, -2.0, 2.0);
            }
        }
    }
}
