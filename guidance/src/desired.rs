//! Each simulator's desired motion, tether length and rate from the structure (Eq. 36).

use crate::structure::BodyMass;
use crate::virtual_structure::StructureState;
use rig_api::planar::BodyKinematics;
use std::f64::consts::TAU;

/// Where the bodies sit on the structure and where the tethers attach to them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FormationGeometry {
    /// Radius of the unscaled structure, m.
    pub r0_m: f64,
    /// The structure's centre q_vs, m (held fixed).
    pub centre_m: [f64; 2],
    /// Heading of each body's x axis from its outward radial line, rad.
    pub body_heading_offset_rad: f64,
    /// Where tether j leaves body j, body frame, m.
    pub tether_out_attach_m: [f64; 2],
    /// Where tether j-1 arrives on body j, body frame, m.
    pub tether_in_attach_m: [f64; 2],
}

/// One simulator's desired state and tether command at one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DesiredMotion {
    /// q_j^d, m.
    pub position_m: [f64; 2],
    /// q_j^d', m/s.
    pub velocity_m_s: [f64; 2],
    /// psi_j^d, rad (continuous, not wrapped).
    pub heading_rad: f64,
    /// w_j^d = w_vs, rad/s.
    pub rate_rad_s: f64,
    /// L_j^d of the tether this body pays out (to slot j+1), m.
    pub tether_length_m: f64,
    /// L_j^d', m/s.
    pub tether_rate_m_s: f64,
}

impl FormationGeometry {
    /// Body centre, velocity and heading of slot `slot` (0, 1 or 2).
    fn body(&self, s: &StructureState, slot: usize) -> ([f64; 2], [f64; 2], f64) {
        let angle = s.phase_rad + TAU * slot as f64 / 3.0;
        let (sin, cos) = angle.sin_cos();
        let radius = s.scale * self.r0_m;
        let rate = s.scale_rate * self.r0_m;
        let w = s.spin_rad_s;
        (
            [
                self.centre_m[0] + radius * cos,
                self.centre_m[1] + radius * sin,
            ],
            // w z x (R lambda r_j0) + R lambda' r_j0
            [
                -w * radius * sin + rate * cos,
                w * radius * cos + rate * sin,
            ],
            angle + self.body_heading_offset_rad,
        )
    }

    /// The desired motion of slot `slot` (0, 1 or 2; slot 0 is the paper's j = 1).
    ///
    /// A unit structure spinning at 0.5 rad/s, tethers tied at the body centres: slot 0 sits
    /// at (1, 0) moving at (0, 0.5), and its tether runs to slot 1 at 120 degrees, a chord of
    /// sqrt(3) m that a rigid spin neither stretches nor shortens.
    ///
    /// ```
    /// use guidance::desired::FormationGeometry;
    /// use guidance::virtual_structure::StructureState;
    /// let geometry = FormationGeometry {
    ///     r0_m: 1.0,
    ///     centre_m: [0.0, 0.0],
    ///     body_heading_offset_rad: 0.0,
    ///     tether_out_attach_m: [0.0, 0.0],
    ///     tether_in_attach_m: [0.0, 0.0],
    /// };
    /// let state = StructureState {
    ///     reference_phase_rad: 0.0,
    ///     phase_rad: 0.0,
    ///     spin_rad_s: 0.5,
    ///     scale: 1.0,
    ///     scale_rate: 0.0,
    /// };
    /// let d = geometry.desired(&state, 0);
    /// assert_eq!(d.position_m, [1.0, 0.0]);
    /// assert!(d.velocity_m_s[0].abs() < 1e-12 && (d.velocity_m_s[1] - 0.5).abs() < 1e-12);
    /// assert!((d.tether_length_m - 3f64.sqrt()).abs() < 1e-12);
    /// assert!(d.tether_rate_m_s.abs() < 1e-12);
    /// assert_eq!((d.heading_rad, d.rate_rad_s), (0.0, 0.5));
    /// ```
    pub fn desired(&self, s: &StructureState, slot: usize) -> DesiredMotion {
        let slot = slot % 3;
        let next = (slot + 1) % 3;
        let (pos, vel, heading) = self.body(s, slot);
        let (pos_k, vel_k, heading_k) = self.body(s, next);
        let w = s.spin_rad_s;
        let body = |position_m, velocity_m_s, heading_rad| BodyKinematics {
            position_m,
            velocity_m_s,
            heading_rad,
            rate_rad_s: w,
        };
        let (a, va) = body(pos, vel, heading).point(self.tether_out_attach_m);
        let (b, vb) = body(pos_k, vel_k, heading_k).point(self.tether_in_attach_m);
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let length = dx.hypot(dy);
        let rate = if length > 0.0 {
            (dx * (vb[0] - va[0]) + dy * (vb[1] - va[1])) / length
        } else {
            0.0
        };
        DesiredMotion {
            position_m: pos,
            velocity_m_s: vel,
            heading_rad: heading,
            rate_rad_s: w,
            tether_length_m: length,
            tether_rate_m_s: rate,
        }
    }

    /// The tension command that holds the structure in state `s` with scale acceleration
    /// `scale_accel` (Eq. 40), N.
    ///
    /// ```
    /// use guidance::desired::FormationGeometry;
    /// use guidance::structure::BodyMass;
    /// use guidance::virtual_structure::StructureState;
    /// let geometry = FormationGeometry {
    ///     r0_m: 2.0,
    ///     centre_m: [0.0, 0.0],
    ///     body_heading_offset_rad: 0.0,
    ///     tether_out_attach_m: [0.0, 0.0],
    ///     tether_in_attach_m: [0.0, 0.0],
    /// };
    /// let state = StructureState {
    ///     reference_phase_rad: 0.0,
    ///     phase_rad: 0.0,
    ///     spin_rad_s: 0.5,
    ///     scale: 0.5 * 3f64.sqrt(),
    ///     scale_rate: 0.0,
    /// };
    /// // Radius 0.5 sqrt(3) x 2 = sqrt(3) m: the 2.5 N of `BodyMass::equilibrium_tension`.
    /// let body = BodyMass::new(10.0, 0.5).unwrap();
    /// assert!((geometry.tension(&body, &state, 0.0) - 2.5).abs() < 1e-12);
    /// ```
    pub fn tension(&self, body: &BodyMass, s: &StructureState, scale_accel: f64) -> f64 {
        body.equilibrium_tension(s.spin_rad_s, s.scale * self.r0_m, scale_accel * self.r0_m)
    }
}
