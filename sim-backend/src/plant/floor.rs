//! The floor's edges: where the body's square footprint touches them.

use super::body::BodyState;

/// Which floor edge a body touched.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Wall {
    /// x = 0.
    XMin,
    /// x = floor length.
    XMax,
    /// y = 0.
    YMin,
    /// y = floor width.
    YMax,
}

/// The floor rectangle and the body footprint.
#[derive(Clone, Copy, Debug)]
pub(crate) struct FloorBounds {
    pub length_x_m: f64,
    pub width_y_m: f64,
    pub half_size_m: f64,
}

impl FloorBounds {
    /// Keep the body on the floor. A footprint past an edge is put back against it and loses
    /// its velocity into the wall and its spin (an inelastic stop: the simulators carry no
    /// bumpers worth modelling). Returns the first wall touched, if any.
    pub fn resolve(&self, s: &mut BodyState) -> Option<Wall> {
        // The footprint never reaches further than the half diagonal: skip the trigonometry
        // when the body is that far inside.
        let reach = self.half_size_m * std::f64::consts::SQRT_2;
        if s.x_m > reach
            && s.x_m < self.length_x_m - reach
            && s.y_m > reach
            && s.y_m < self.width_y_m - reach
        {
            return None;
        }
        let (sin, cos) = s.heading_rad.sin_cos();
        // Half extent of a square of half side h rotated by the heading, on either axis.
        let extent = self.half_size_m * (cos.abs() + sin.abs());
        let mut touched = None;
        if s.x_m <= extent {
            s.x_m = extent;
            s.vx_m_s = s.vx_m_s.max(0.0);
            touched = touched.or(Some(Wall::XMin));
        } else if s.x_m >= self.length_x_m - extent {
            s.x_m = self.length_x_m - extent;
            s.vx_m_s = s.vx_m_s.min(0.0);
            touched = touched.or(Some(Wall::XMax));
        }
        if s.y_m <= extent {
            s.y_m = extent;
            s.vy_m_s = s.vy_m_s.max(0.0);
            touched = touched.or(Some(Wall::YMin));
        } else if s.y_m >= self.width_y_m - extent {
            s.y_m = self.width_y_m - extent;
            s.vy_m_s = s.vy_m_s.min(0.0);
            touched = touched.or(Some(Wall::YMax));
        }
        if touched.is_some() {
            s.rate_rad_s = 0.0;
        }
        touched
    }
}
