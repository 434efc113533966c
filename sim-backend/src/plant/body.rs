//! The planar rigid body on its air bearings and its RK4 integrator.

/// Gravity at the Earth's surface, m/s^2 (standard value, for the floor-tilt acceleration).
pub const STANDARD_GRAVITY_M_S2: f64 = 9.80665;

/// Position, heading and their rates of one body, in the floor frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct BodyState {
    pub x_m: f64,
    pub y_m: f64,
    /// Unwrapped: keeps counting past +-pi so rates and integrals stay continuous.
    pub heading_rad: f64,
    pub vx_m_s: f64,
    pub vy_m_s: f64,
    pub rate_rad_s: f64,
}

/// Constant parameters of the equations of motion, pre-divided so a derivative costs no
/// divisions.
#[derive(Clone, Copy, Debug)]
pub(crate) struct BodyParams {
    pub mass_kg: f64,
    pub inv_mass_per_kg: f64,
    pub inv_inertia_per_kg_m2: f64,
    /// Linear drag / mass, 1/s.
    pub linear_drag_per_s: f64,
    /// Angular drag / inertia, 1/s.
    pub angular_drag_per_s: f64,
    pub linear_drag_n_per_m_s: f64,
    pub angular_drag_nm_per_rad_s: f64,
    /// Acceleration from the floor tilt, floor frame, m/s^2.
    pub tilt_accel_m_s2: [f64; 2],
}

/// The thrusters' resultant in the body frame, constant between valve events.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct BodyWrench {
    pub force_body_n: [f64; 2],
    pub torque_nm: f64,
}

/// A force and torque applied from outside (a tether, a push), floor frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ExternalWrench {
    /// Force, floor frame, N.
    pub force_n: [f64; 2],
    /// Torque about the body centre, N m.
    pub torque_nm: f64,
}

impl BodyWrench {
    pub(crate) fn is_zero(&self) -> bool {
        self.force_body_n == [0.0, 0.0] && self.torque_nm == 0.0
    }
}

type Derivative = [f64; 6];

impl BodyParams {
    /// Time derivative of the state under a body-fixed thrust wrench, given the sine and
    /// cosine of the state's heading (only used while thrusting).
    #[inline]
    fn derivative(
        &self,
        s: &BodyState,
        wrench: &BodyWrench,
        rotation: Option<(f64, f64)>,
        constant_accel: &[f64; 3],
    ) -> Derivative {
        let (mut ax, mut ay) = (
            constant_accel[0] - self.linear_drag_per_s * s.vx_m_s,
            constant_accel[1] - self.linear_drag_per_s * s.vy_m_s,
        );
        let mut alpha = constant_accel[2] - self.angular_drag_per_s * s.rate_rad_s;
        if let Some((sin, cos)) = rotation {
            // Thrusters are fixed to the body: rotate their force into the floor frame.
            let [fx, fy] = wrench.force_body_n;
            ax += (cos * fx - sin * fy) * self.inv_mass_per_kg;
            ay += (sin * fx + cos * fy) * self.inv_mass_per_kg;
            alpha += wrench.torque_nm * self.inv_inertia_per_kg_m2;
        }
        [s.vx_m_s, s.vy_m_s, s.rate_rad_s, ax, ay, alpha]
    }

    /// One classical fourth-order Runge-Kutta step of `h_s` seconds.
    pub fn rk4_step(
        &self,
        s: &BodyState,
        wrench: &BodyWrench,
        external: &ExternalWrench,
        h_s: f64,
    ) -> BodyState {
        // Tilt and the external wrench do not change within a step.
        let constant_accel = [
            self.tilt_accel_m_s2[0] + external.force_n[0] * self.inv_mass_per_kg,
            self.tilt_accel_m_s2[1] + external.force_n[1] * self.inv_mass_per_kg,
            external.torque_nm * self.inv_inertia_per_kg_m2,
        ];
        // While thrusting, every stage needs the heading's sine and cosine. One sin_cos per
        // step plus a short series for each stage's small heading offset is exact to
        // rounding and keeps the 1 ms step cheap.
        let base = (!wrench.is_zero()).then(|| s.heading_rad.sin_cos());
        let rotation = |stage: &BodyState| {
            base.map(|(sin0, cos0)| {
                let (sin_d, cos_d) = small_angle_sin_cos(stage.heading_rad - s.heading_rad);
                (sin0 * cos_d + cos0 * sin_d, cos0 * cos_d - sin0 * sin_d)
            })
        };
        let k1 = self.derivative(s, wrench, base, &constant_accel);
        let s2 = offset(s, &k1, 0.5 * h_s);
        let k2 = self.derivative(&s2, wrench, rotation(&s2), &constant_accel);
        let s3 = offset(s, &k2, 0.5 * h_s);
        let k3 = self.derivative(&s3, wrench, rotation(&s3), &constant_accel);
        let s4 = offset(s, &k3, h_s);
        let k4 = self.derivative(&s4, wrench, rotation(&s4), &constant_accel);
        let mut d = [0.0; 6];
        for i in 0..6 {
            d[i] = (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]) * (h_s / 6.0);
        }
        offset(s, &d, 1.0)
    }

    /// The true net force (floor frame, N) and torque (N m) acting now.
    pub fn net_wrench(
        &self,
        s: &BodyState,
        wrench: &BodyWrench,
        external: &ExternalWrench,
    ) -> ([f64; 2], f64) {
        let (sin, cos) = s.heading_rad.sin_cos();
        let [fx, fy] = wrench.force_body_n;
        let force = [
            cos * fx - sin * fy + external.force_n[0] + self.mass_kg * self.tilt_accel_m_s2[0]
                - self.linear_drag_n_per_m_s * s.vx_m_s,
            sin * fx + cos * fy + external.force_n[1] + self.mass_kg * self.tilt_accel_m_s2[1]
                - self.linear_drag_n_per_m_s * s.vy_m_s,
        ];
        let torque =
            wrench.torque_nm + external.torque_nm - self.angular_drag_nm_per_rad_s * s.rate_rad_s;
        (force, torque)
    }
}

/// sin and cos of an angle, by series when it is small enough for the series to be exact to
/// rounding (|a| < 0.01 rad: the first omitted term is below 1e-18).
#[inline]
fn small_angle_sin_cos(a: f64) -> (f64, f64) {
    if a.abs() < 0.01 {
        let a2 = a * a;
        (
            a * (1.0 - a2 / 6.0 * (1.0 - a2 / 20.0)),
            1.0 - a2 / 2.0 * (1.0 - a2 / 12.0),
        )
    } else {
        a.sin_cos()
    }
}

#[inline]
fn offset(s: &BodyState, d: &Derivative, scale: f64) -> BodyState {
    BodyState {
        x_m: s.x_m + scale * d[0],
        y_m: s.y_m + scale * d[1],
        heading_rad: s.heading_rad + scale * d[2],
        vx_m_s: s.vx_m_s + scale * d[3],
        vy_m_s: s.vy_m_s + scale * d[4],
        rate_rad_s: s.rate_rad_s + scale * d[5],
    }
}
