//! The vocabulary every stage of a control cycle shares: which controller owns the cycle, the
//! state estimate it starts from, and the wrench it asks for. These types depend on nothing
//! else in the crate, so the estimator, controllers, formation laws, allocation, safety
//! monitor and telemetry can all use them without using each other.

use serde::Serialize;

/// Cycle kinds that take turns on the thrusters (position, attitude): each controller's
/// demand acts during one cycle in this many.
pub const CYCLES_PER_KIND: f64 = 2.0;

/// Which controller owns a cycle: the rig has no reaction wheels, so position and attitude
/// take turns on the same thrusters.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum CycleKind {
    /// Even cycle numbers: force in the plane.
    Position,
    /// Odd cycle numbers: torque about the vertical.
    Attitude,
}

impl CycleKind {
    /// The kind of cycle `cycle` (cycle k runs at t = k T).
    pub fn of_cycle(cycle: u64) -> Self {
        if cycle % 2 == 0 {
            CycleKind::Position
        } else {
            CycleKind::Attitude
        }
    }

    /// 0 for position, 1 for attitude: an index into per-kind state.
    pub fn index(self) -> usize {
        match self {
            CycleKind::Position => 0,
            CycleKind::Attitude => 1,
        }
    }
}

/// A planar wrench in the body frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Wrench {
    /// Force along body x, N.
    pub fx_n: f64,
    /// Force along body y, N.
    pub fy_n: f64,
    /// Torque about the vertical, counter-clockwise positive, N m.
    pub torque_nm: f64,
}

impl Wrench {
    /// A position cycle's demand: a body-frame force, no torque.
    pub fn force(fx_n: f64, fy_n: f64) -> Self {
        Wrench {
            fx_n,
            fy_n,
            torque_nm: 0.0,
        }
    }

    /// An attitude cycle's demand: a torque, no force.
    pub fn torque(torque_nm: f64) -> Self {
        Wrench {
            fx_n: 0.0,
            fy_n: 0.0,
            torque_nm,
        }
    }

    /// Whether every component is finite.
    pub fn is_finite(&self) -> bool {
        self.fx_n.is_finite() && self.fy_n.is_finite() && self.torque_nm.is_finite()
    }
}

/// The on-board state estimate at the cycle time.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Estimate {
    /// Position x in the floor frame, m.
    pub x_m: f64,
    /// Position y in the floor frame, m.
    pub y_m: f64,
    /// Velocity x in the floor frame, m/s.
    pub vx_m_s: f64,
    /// Velocity y in the floor frame, m/s.
    pub vy_m_s: f64,
    /// Heading, rad, counter-clockwise from the floor's x axis, wrapped to (-pi, pi].
    pub heading_rad: f64,
    /// Bias-corrected angular rate, rad/s.
    pub rate_rad_s: f64,
    /// Estimated gyro bias, rad/s.
    pub gyro_bias_rad_s: f64,
    /// Estimated acceleration besides thrust and tether pull, floor frame (the floor's slope
    /// times g), m/s^2.
    pub floor_accel_m_s2: [f64; 2],
    /// One-sigma position uncertainty (the larger axis), m.
    pub pos_sigma_m: f64,
}

impl Estimate {
    /// Whether every number is finite.
    pub fn is_finite(&self) -> bool {
        [
            self.x_m,
            self.y_m,
            self.vx_m_s,
            self.vy_m_s,
            self.heading_rad,
            self.rate_rad_s,
            self.gyro_bias_rad_s,
            self.floor_accel_m_s2[0],
            self.floor_accel_m_s2[1],
            self.pos_sigma_m,
        ]
        .iter()
        .all(|v| v.is_finite())
    }
}
