//! Shared set-up for the tether tests: the rig's tether model and planar rigid bodies that
//! the tests integrate themselves.
#![allow(dead_code)]

use sim_backend::tether::{BodyKinematics, BodyLoad};
use std::path::PathBuf;
use testbed_config::tether::TetherModel;

/// The plant's step, s.
pub const DT_S: f64 = 1e-3;

/// Element length of these tests' lines, m: 15 masses on 1 m of line, the paper's
/// discretisation. The rig's own (configs/rig.toml) is finer, for the floor's 0.27 m lines;
/// the formation tests fly that one.
pub const ELEMENT_LENGTH_M: f64 = 0.065;

/// The rig's tether model as loaded from configs/rig.toml, with 15 masses a metre.
pub fn model() -> TetherModel {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs/rig.toml");
    let (rig, _) = testbed_config::load_rig(&path).expect("rig.toml loads");
    let mut m = rig.tether.expect("rig.toml has a [tether] table");
    m.element_length_m = ELEMENT_LENGTH_M;
    m
}

/// The rig's model with both attachments at the body centres (point bodies).
pub fn point_model() -> TetherModel {
    let mut m = model();
    m.out_attach_m = [0.0, 0.0];
    m.in_attach_m = [0.0, 0.0];
    m
}

/// A body at rest at (x, y), heading 0.
pub fn at_rest(x: f64, y: f64) -> BodyKinematics {
    BodyKinematics {
        position_m: [x, y],
        ..BodyKinematics::default()
    }
}

/// A planar rigid body the test integrates at the plant's step.
#[derive(Clone, Copy, Debug)]
pub struct Body {
    pub mass_kg: f64,
    pub inertia_kg_m2: f64,
    pub state: BodyKinematics,
}

impl Body {
    pub fn new(mass_kg: f64, inertia_kg_m2: f64, state: BodyKinematics) -> Self {
        Self {
            mass_kg,
            inertia_kg_m2,
            state,
        }
    }

    /// One step under a tether load (events included) held constant over the step, as the
    /// plant applies its external wrench (exact for a constant force).
    pub fn advance(&mut self, load: &BodyLoad, dt_s: f64) {
        let (f, tau) = load.wrench_over(dt_s);
        let a = [f[0] / self.mass_kg, f[1] / self.mass_kg];
        let alpha = tau / self.inertia_kg_m2;
        let s = &mut self.state;
        for ((x, v), a) in s.position_m.iter_mut().zip(&mut s.velocity_m_s).zip(a) {
            *x += *v * dt_s + 0.5 * a * dt_s * dt_s;
            *v += a * dt_s;
        }
        s.heading_rad += s.rate_rad_s * dt_s + 0.5 * alpha * dt_s * dt_s;
        s.rate_rad_s += alpha * dt_s;
    }

    /// Apply an impulse at the centre and an angular impulse, at once.
    pub fn kick(&mut self, load: &BodyLoad) {
        let s = &mut self.state;
        s.velocity_m_s[0] += load.impulse_n_s[0] / self.mass_kg;
        s.velocity_m_s[1] += load.impulse_n_s[1] / self.mass_kg;
        s.rate_rad_s += load.angular_impulse_nms / self.inertia_kg_m2;
    }

    /// Linear momentum, N s.
    pub fn momentum(&self) -> [f64; 2] {
        let v = self.state.velocity_m_s;
        [self.mass_kg * v[0], self.mass_kg * v[1]]
    }

    /// Angular momentum about the floor origin, N m s.
    pub fn angular_momentum(&self) -> f64 {
        let p = self.state.position_m;
        let m = self.momentum();
        p[0] * m[1] - p[1] * m[0] + self.inertia_kg_m2 * self.state.rate_rad_s
    }

    /// Kinetic energy, J.
    pub fn kinetic_energy(&self) -> f64 {
        let v = self.state.velocity_m_s;
        0.5 * self.mass_kg * (v[0] * v[0] + v[1] * v[1])
            + 0.5 * self.inertia_kg_m2 * self.state.rate_rad_s * self.state.rate_rad_s
    }

    /// A body point (body frame) in the floor frame, and its velocity.
    pub fn point(&self, a: [f64; 2]) -> ([f64; 2], [f64; 2]) {
        let s = &self.state;
        let (sn, c) = s.heading_rad.sin_cos();
        let r = [c * a[0] - sn * a[1], sn * a[0] + c * a[1]];
        (
            [s.position_m[0] + r[0], s.position_m[1] + r[1]],
            [
                s.velocity_m_s[0] - s.rate_rad_s * r[1],
                s.velocity_m_s[1] + s.rate_rad_s * r[0],
            ],
        )
    }
}

/// The three bodies of a formation of radius `d_m` about `centre`, spinning rigidly at `w`,
/// each body's x axis along its outward radial line.
pub fn spinning_triangle(
    centre: [f64; 2],
    d_m: f64,
    w: f64,
    mass_kg: f64,
    inertia: f64,
) -> [Body; 3] {
    std::array::from_fn(|j| {
        let angle = std::f64::consts::TAU * j as f64 / 3.0;
        let (s, c) = angle.sin_cos();
        Body::new(
            mass_kg,
            inertia,
            BodyKinematics {
                position_m: [centre[0] + d_m * c, centre[1] + d_m * s],
                velocity_m_s: [-w * d_m * s, w * d_m * c],
                heading_rad: angle,
                rate_rad_s: w,
            },
        )
    })
}

pub fn kinematics(bodies: &[Body; 3]) -> [BodyKinematics; 3] {
    std::array::from_fn(|j| bodies[j].state)
}

/// Distance from body 0's reel exit to body 1's tie point (every tether's span in a
/// symmetric triangle), m.
pub fn triangle_span(model: &testbed_config::tether::TetherModel, bodies: &[Body; 3]) -> f64 {
    let (a, _) = bodies[0].point(model.out_attach_m);
    let (b, _) = bodies[1].point(model.in_attach_m);
    (b[0] - a[0]).hypot(b[1] - a[1])
}
