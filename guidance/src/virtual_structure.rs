//! The virtual structure's dynamics (Eq. 32, 34, 35), planar, as a stepping function.
//!
//! The attitude loop is Eq. 34 plus the commanded torque H_vs' fed forward, and the scale
//! loop is Eq. 35 plus the commanded lambda'' fed forward: from a state on the command the
//! structure then follows it exactly, and the feedback only acts on a disturbance. The gains
//! are scaled by the structure's inertia, K_e = I_vs w_n^2 and K_w = 2 zeta w_n I_vs, so
//! one set keeps the same response while I_vs grows by orders of magnitude.

use crate::command::SpinCommand;
use crate::structure::BodyMass;

/// Gains of the two loops, as natural frequency (rad/s) and damping ratio.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StructureGains {
    /// Spin-attitude loop natural frequency, rad/s.
    pub attitude_natural_frequency_rad_s: f64,
    /// Spin-attitude loop damping ratio.
    pub attitude_damping_ratio: f64,
    /// Scale loop natural frequency, rad/s.
    pub scale_natural_frequency_rad_s: f64,
    /// Scale loop damping ratio.
    pub scale_damping_ratio: f64,
}

/// What the structure is driven toward at one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StructureTarget {
    /// w_d, rad/s.
    pub spin_rad_s: f64,
    /// Commanded torque H_vs', fed forward, N m.
    pub torque_nm: f64,
    /// lambda_d.
    pub scale: f64,
    /// lambda_d', 1/s.
    pub scale_rate: f64,
    /// lambda_d'', fed forward, 1/s^2.
    pub scale_accel: f64,
}

impl StructureTarget {
    /// The target for a deployment command, with unscaled radius `r0_m`.
    pub fn from_command(cmd: &SpinCommand, r0_m: f64) -> Self {
        Self {
            spin_rad_s: cmd.spin_rad_s,
            torque_nm: cmd.torque_nm,
            scale: cmd.radius_m / r0_m,
            scale_rate: cmd.radius_rate_m_s / r0_m,
            scale_accel: cmd.radius_accel_m_s2 / r0_m,
        }
    }
}

/// The structure's state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StructureState {
    /// Integral of the commanded spin: the attitude the structure should have, rad.
    pub reference_phase_rad: f64,
    /// phi_vs, rad.
    pub phase_rad: f64,
    /// w_vs, rad/s.
    pub spin_rad_s: f64,
    /// lambda.
    pub scale: f64,
    /// lambda', 1/s.
    pub scale_rate: f64,
}

/// Rates of the state and the torque the attitude loop applies.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StructureRates {
    /// t_vs of Eq. 34 plus the feed-forward, N m.
    pub torque_nm: f64,
    /// w_vs', rad/s^2.
    pub spin_accel_rad_s2: f64,
    /// lambda'', 1/s^2.
    pub scale_accel: f64,
}

/// The virtual structure: three bodies on a circle of radius lambda r0.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VirtualStructure {
    /// Mass properties of each body.
    pub body: BodyMass,
    /// Radius of the unscaled structure, m.
    pub r0_m: f64,
    /// Loop gains.
    pub gains: StructureGains,
}

impl VirtualStructure {
    /// The state that sits exactly on `target` with attitude `phase_rad`.
    pub fn state_on(target: &StructureTarget, phase_rad: f64) -> StructureState {
        StructureState {
            reference_phase_rad: phase_rad,
            phase_rad,
            spin_rad_s: target.spin_rad_s,
            scale: target.scale,
            scale_rate: target.scale_rate,
        }
    }

    /// The loops' output and the state's accelerations (Eq. 32 planar: I w' + I' w = t_vs).
    pub fn rates(&self, state: &StructureState, target: &StructureTarget) -> StructureRates {
        let g = &self.gains;
        let radius = state.scale * self.r0_m;
        let inertia = self.body.structure_inertia(radius);
        let inertia_rate = self
            .body
            .structure_inertia_rate(radius, state.scale_rate * self.r0_m);
        let wn = g.attitude_natural_frequency_rad_s;
        let attitude_error = state.phase_rad - state.reference_phase_rad;
        let torque_nm = target.torque_nm
            - inertia * wn * wn * attitude_error
            - 2.0
                * g.attitude_damping_ratio
                * wn
                * inertia
                * (state.spin_rad_s - target.spin_rad_s);
        let wl = g.scale_natural_frequency_rad_s;
        let scale_accel = target.scale_accel
            - wl * wl * (state.scale - target.scale)
            - 2.0 * g.scale_damping_ratio * wl * (state.scale_rate - target.scale_rate);
        StructureRates {
            torque_nm,
            spin_accel_rad_s2: (torque_nm - inertia_rate * state.spin_rad_s) / inertia,
            scale_accel,
        }
    }

    fn derivative(&self, s: &StructureState, target: &StructureTarget) -> StructureState {
        let r = self.rates(s, target);
        StructureState {
            reference_phase_rad: target.spin_rad_s,
            phase_rad: s.spin_rad_s,
            spin_rad_s: r.spin_accel_rad_s2,
            scale: s.scale_rate,
            scale_rate: r.scale_accel,
        }
    }

    /// Advance `state` from `t_s` by `dt_s` (classical Runge-Kutta), with `target(t)` the
    /// command at time t. No allocation; `target` is called three times.
    pub fn step<E>(
        &self,
        state: &StructureState,
        t_s: f64,
        dt_s: f64,
        mut target: impl FnMut(f64) -> Result<StructureTarget, E>,
    ) -> Result<StructureState, E> {
        let add = |s: &StructureState, k: &StructureState, h: f64| StructureState {
            reference_phase_rad: s.reference_phase_rad + h * k.reference_phase_rad,
            phase_rad: s.phase_rad + h * k.phase_rad,
            spin_rad_s: s.spin_rad_s + h * k.spin_rad_s,
            scale: s.scale + h * k.scale,
            scale_rate: s.scale_rate + h * k.scale_rate,
        };
        let start = target(t_s)?;
        let middle = target(t_s + dt_s / 2.0)?;
        let end = target(t_s + dt_s)?;
        let k1 = self.derivative(state, &start);
        let k2 = self.derivative(&add(state, &k1, dt_s / 2.0), &middle);
        let k3 = self.derivative(&add(state, &k2, dt_s / 2.0), &middle);
        let k4 = self.derivative(&add(state, &k3, dt_s), &end);
        let h = dt_s / 6.0;
        Ok(StructureState {
            reference_phase_rad: state.reference_phase_rad
                + h * (k1.reference_phase_rad
                    + 2.0 * k2.reference_phase_rad
                    + 2.0 * k3.reference_phase_rad
                    + k4.reference_phase_rad),
            phase_rad: state.phase_rad
                + h * (k1.phase_rad + 2.0 * k2.phase_rad + 2.0 * k3.phase_rad + k4.phase_rad),
            spin_rad_s: state.spin_rad_s
                + h * (k1.spin_rad_s + 2.0 * k2.spin_rad_s + 2.0 * k3.spin_rad_s + k4.spin_rad_s),
            scale: state.scale + h * (k1.scale + 2.0 * k2.scale + 2.0 * k3.scale + k4.scale),
            scale_rate: state.scale_rate
                + h * (k1.scale_rate + 2.0 * k2.scale_rate + 2.0 * k3.scale_rate + k4.scale_rate),
        })
    }
}
