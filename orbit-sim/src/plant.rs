//! The plant: three rigid spacecraft and three lumped-mass tethers in 3-D, about a circular
//! orbit (paper section II; SPEC section 7).
//!
//! Coordinates are the structure frame S: inertially fixed, origin on the reference orbit
//! (the formation's centre of mass), e3 along the spin axis. Relative gravity is the
//! Hill-Clohessy-Wiltshire linearisation written in this non-rotating frame,
//! a = n^2 (3 (u . r) u - r) with u the orbit's radial direction: the formation spans 40 m
//! against a 7178 km orbit radius, so the terms dropped are r/R ~ 6e-6 of it.
//!
//! The state is one flat vector so the fixed-step RK4 needs no allocation: per body
//! position, velocity, attitude quaternion (body to S, w x y z), body rate (body frame) and
//! wheel momentum (body frame); then the tether masses (position, velocity), tether 0's
//! first. A tether's masses run from the far body's tie point (index 0) to the one nearest
//! the reel. Mass releases and absorptions change the layout between steps.

use crate::math::{V3, quat_derivative, rotate, rotate_back};
use nalgebra::Matrix3;

/// Doubles per body in the state vector.
pub const BODY_LEN: usize = 16;
/// Doubles per tether mass.
pub const MASS_LEN: usize = 6;

/// Tension of one element (Eq. 6-7): a spring-damper that acts only while stretched.
///
/// `stretch_m` is the element's length minus its natural length, `stretch_rate_m_s` its
/// rate. Slack (stretch <= 0) carries nothing, and a stretched element whose dashpot would
/// push does not push either.
pub fn element_tension(
    stretch_m: f64,
    stretch_rate_m_s: f64,
    stiffness_n_per_m: f64,
    damping_n_s_per_m: f64,
) -> f64 {
    if stretch_m > 0.0 {
        (stiffness_n_per_m * stretch_m + damping_n_s_per_m * stretch_rate_m_s).max(0.0)
    } else {
        0.0
    }
}

/// The relative gravity of the circular orbit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RelativeGravity {
    /// Mean motion n, rad/s.
    pub mean_motion_rad_s: f64,
    /// Spin axis tilt from the orbit normal, rad.
    pub tilt_rad: f64,
}

impl RelativeGravity {
    /// The orbit's radial unit vector in S at `t_s`. The inertial frame has X radial and Y
    /// along-track at t = 0, Z the orbit normal; S has e1 = X, e3 = (0, -sin a, cos a),
    /// e2 = e3 x e1 = (0, cos a, sin a).
    pub fn radial(&self, t_s: f64) -> V3 {
        let (s, c) = (self.mean_motion_rad_s * t_s).sin_cos();
        let (st, ct) = self.tilt_rad.sin_cos();
        V3::new(c, ct * s, -st * s)
    }

    /// The orbit normal in S.
    pub fn normal(&self) -> V3 {
        let (st, ct) = self.tilt_rad.sin_cos();
        V3::new(0.0, st, ct)
    }

    /// Gravity less the reference orbit's, at `r` from it: n^2 (3 (u . r) u - r), m/s^2.
    pub fn accel(&self, radial: &V3, r: &V3) -> V3 {
        let n2 = self.mean_motion_rad_s * self.mean_motion_rad_s;
        (radial * (3.0 * radial.dot(r)) - r) * n2
    }
}

/// What stays fixed about one spacecraft.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BodyParams {
    /// Inertia, body frame, kg m^2.
    pub inertia: Matrix3<f64>,
    /// Its inverse.
    pub inertia_inv: Matrix3<f64>,
    /// Reel exit of the tether this body pays out, body frame, m.
    pub out_attach_m: V3,
    /// Tie point of the tether arriving from the previous body, body frame, m.
    pub in_attach_m: V3,
}

/// The tether line.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TetherParams {
    /// Natural length of one element dL, m.
    pub element_length_m: f64,
    /// Mass of one element, kg.
    pub element_mass_kg: f64,
    /// E A / dL, N/m.
    pub stiffness_n_per_m: f64,
    /// E A, N.
    pub axial_stiffness_n: f64,
    /// C_t, N s/m.
    pub damping_n_s_per_m: f64,
    /// Most masses out of one reel.
    pub max_masses: usize,
    /// Release margin, m: a mass leaves once the reel segment is this much longer than a
    /// stretched element, and the nearest is taken back within half of it of the exit.
    pub release_margin_m: f64,
}

/// The actuator commands held over one control cycle.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Commands {
    /// Thrust of each spacecraft, S frame, N.
    pub thrust_n: [V3; 3],
    /// Wheel torque on each spacecraft (the wheels take its opposite), body frame, N m.
    pub wheel_torque_nm: [V3; 3],
    /// Reel tension of each tether, N (>= 0).
    pub tension_n: [f64; 3],
}

/// One body's state, unpacked.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BodyState {
    /// Position, S, m.
    pub position_m: V3,
    /// Velocity, S, m/s.
    pub velocity_m_s: V3,
    /// Attitude, body to S, [w, x, y, z].
    pub attitude: [f64; 4],
    /// Rate, body frame, rad/s.
    pub rate_rad_s: V3,
    /// Wheel momentum, body frame, N m s.
    pub wheel_nms: V3,
}

/// Tether events so far.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct EventCounts {
    /// Masses released from the reels.
    pub released: u32,
    /// Masses taken back.
    pub absorbed: u32,
}

/// The whole system.
#[derive(Clone, Debug)]
pub struct Plant {
    /// Spacecraft constants.
    pub bodies: [BodyParams; 3],
    /// Each spacecraft's mass (less the line it has paid out), kg.
    pub mass_kg: [f64; 3],
    /// The line.
    pub tether: TetherParams,
    /// Relative gravity.
    pub gravity: RelativeGravity,
    /// Masses out of each reel.
    pub masses: [usize; 3],
    /// The state vector.
    pub y: Vec<f64>,
    /// Time, s.
    pub t_s: f64,
    /// Events so far.
    pub events: EventCounts,
    k: [Vec<f64>; 4],
    tmp: Vec<f64>,
}

fn v3(y: &[f64], i: usize) -> V3 {
    V3::new(y[i], y[i + 1], y[i + 2])
}

fn put(y: &mut [f64], i: usize, v: &V3) {
    y[i] = v.x;
    y[i + 1] = v.y;
    y[i + 2] = v.z;
}

/// Where tether points are, for the force pass.
struct Attach {
    point: V3,
    velocity: V3,
}

impl Plant {
    /// A plant with the bodies in `bodies` and no line out of any reel.
    pub fn new(
        params: [BodyParams; 3],
        mass_kg: [f64; 3],
        tether: TetherParams,
        gravity: RelativeGravity,
        bodies: [BodyState; 3],
    ) -> Self {
        let mut y = vec![0.0; 3 * BODY_LEN];
        for (j, b) in bodies.iter().enumerate() {
            let o = j * BODY_LEN;
            put(&mut y, o, &b.position_m);
            put(&mut y, o + 3, &b.velocity_m_s);
            y[o + 6..o + 10].copy_from_slice(&b.attitude);
            put(&mut y, o + 10, &b.rate_rad_s);
            put(&mut y, o + 13, &b.wheel_nms);
        }
        let n = y.len();
        Self {
            bodies: params,
            mass_kg,
            tether,
            gravity,
            masses: [0; 3],
            y,
            t_s: 0.0,
            events: EventCounts::default(),
            k: [vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]],
            tmp: vec![0.0; n],
        }
    }

    /// Body `j`'s state.
    pub fn body(&self, j: usize) -> BodyState {
        let o = j * BODY_LEN;
        let y = &self.y;
        BodyState {
            position_m: v3(y, o),
            velocity_m_s: v3(y, o + 3),
            attitude: [y[o + 6], y[o + 7], y[o + 8], y[o + 9]],
            rate_rad_s: v3(y, o + 10),
            wheel_nms: v3(y, o + 13),
        }
    }

    /// Index in `y` of tether `j`'s mass `i`.
    pub fn mass_index(&self, j: usize, i: usize) -> usize {
        3 * BODY_LEN + MASS_LEN * (self.masses[..j].iter().sum::<usize>() + i)
    }

    /// Position and velocity of tether `j`'s mass `i`.
    pub fn mass(&self, j: usize, i: usize) -> (V3, V3) {
        let o = self.mass_index(j, i);
        (v3(&self.y, o), v3(&self.y, o + 3))
    }

    fn attach(y: &[f64], j: usize, local: &V3) -> Attach {
        let o = j * BODY_LEN;
        let q = [y[o + 6], y[o + 7], y[o + 8], y[o + 9]];
        let w = v3(y, o + 10);
        let arm = rotate(&q, local);
        Attach {
            point: v3(y, o) + arm,
            velocity: v3(y, o + 3) + rotate(&q, &w.cross(local)),
        }
    }

    /// Reel exit of tether `j` (on body j) and tie point (on body j+1), with velocities.
    pub fn tether_ends(&self, j: usize) -> ((V3, V3), (V3, V3)) {
        let k = (j + 1) % 3;
        let p = Self::attach(&self.y, j, &self.bodies[j].out_attach_m);
        let a = Self::attach(&self.y, k, &self.bodies[k].in_attach_m);
        ((p.point, p.velocity), (a.point, a.velocity))
    }

    /// The point nearest the reel on tether `j` (its last mass, or the tie point when no mass
    /// is out), with velocity.
    pub fn nearest(&self, j: usize) -> (V3, V3) {
        if self.masses[j] == 0 {
            self.tether_ends(j).1
        } else {
            self.mass(j, self.masses[j] - 1)
        }
    }

    /// Tension of tether `j`'s element next to the far body, N (the tie point's load; the
    /// reel tension itself is commanded).
    pub fn far_tension_n(&self, j: usize, reel_tension_n: f64) -> f64 {
        if self.masses[j] == 0 {
            return reel_tension_n;
        }
        let (_, (a, va)) = self.tether_ends(j);
        let (x, v) = self.mass(j, 0);
        let d = x - a;
        let l = d.norm();
        let e = d / l;
        let t = &self.tether;
        element_tension(
            l - t.element_length_m,
            e.dot(&(v - va)),
            t.stiffness_n_per_m,
            t.damping_n_s_per_m,
        )
    }

    /// Total linear momentum, N s.
    pub fn linear_momentum(&self) -> V3 {
        let mut p = V3::zeros();
        for j in 0..3 {
            p += self.body(j).velocity_m_s * self.mass_kg[j];
            for i in 0..self.masses[j] {
                p += self.mass(j, i).1 * self.tether.element_mass_kg;
            }
        }
        p
    }

    /// Total angular momentum about the origin, including spins and wheels, N m s.
    pub fn angular_momentum(&self) -> V3 {
        let mut h = V3::zeros();
        for j in 0..3 {
            let b = self.body(j);
            h += b.position_m.cross(&(b.velocity_m_s * self.mass_kg[j]));
            let spin = self.bodies[j].inertia * b.rate_rad_s + b.wheel_nms;
            h += rotate(&b.attitude, &spin);
            for i in 0..self.masses[j] {
                let (x, v) = self.mass(j, i);
                h += x.cross(&(v * self.tether.element_mass_kg));
            }
        }
        h
    }

    /// dy/dt at `t_s` for state `y` under `cmd`.
    fn derivative(&self, t_s: f64, y: &[f64], dy: &mut [f64], cmd: &Commands) {
        let u = self.gravity.radial(t_s);
        let tp = &self.tether;
        let mut force = [V3::zeros(); 3];
        let mut torque = [V3::zeros(); 3]; // S frame, about each body's centre
        let n_mass_base = 3 * BODY_LEN;
        let mut base = n_mass_base;
        for j in 0..3 {
            let k = (j + 1) % 3;
            let n = self.masses[j];
            let reel = Self::attach(y, j, &self.bodies[j].out_attach_m);
            let tie = Self::attach(y, k, &self.bodies[k].in_attach_m);
            // Mass accelerations start from gravity.
            for i in 0..n {
                let o = base + MASS_LEN * i;
                let x = v3(y, o);
                put(dy, o, &v3(y, o + 3));
                put(dy, o + 3, &self.gravity.accel(&u, &x));
            }
            let inv_m = 1.0 / tp.element_mass_kg;
            // Elements from the tie point outward to the nearest mass.
            let mut prev_x = tie.point;
            let mut prev_v = tie.velocity;
            for i in 0..n {
                let o = base + MASS_LEN * i;
                let x = v3(y, o);
                let v = v3(y, o + 3);
                let d = x - prev_x;
                let l = d.norm();
                if l > 0.0 {
                    let e = d / l;
                    let t = element_tension(
                        l - tp.element_length_m,
                        e.dot(&(v - prev_v)),
                        tp.stiffness_n_per_m,
                        tp.damping_n_s_per_m,
                    );
                    if t > 0.0 {
                        let f = e * t; // pulls prev toward x, x toward prev
                        if i == 0 {
                            force[k] += f;
                            torque[k] += (prev_x - v3(y, k * BODY_LEN)).cross(&f);
                        } else {
                            let po = base + MASS_LEN * (i - 1) + 3;
                            let a = v3(dy, po) + f * inv_m;
                            put(dy, po, &a);
                        }
                        let a = v3(dy, o + 3) - f * inv_m;
                        put(dy, o + 3, &a);
                    }
                }
                prev_x = x;
                prev_v = v;
            }
            // The reel pulls the nearest point toward its exit with the commanded tension.
            let d = reel.point - prev_x;
            let l = d.norm();
            let tension = cmd.tension_n[j];
            if l > 1e-9 && tension > 0.0 {
                let f = d * (tension / l);
                force[j] -= f;
                torque[j] += (reel.point - v3(y, j * BODY_LEN)).cross(&(-f));
                if n == 0 {
                    force[k] += f;
                    torque[k] += (tie.point - v3(y, k * BODY_LEN)).cross(&f);
                } else {
                    let o = base + MASS_LEN * (n - 1) + 3;
                    let a = v3(dy, o) + f * inv_m;
                    put(dy, o, &a);
                }
            }
            base += MASS_LEN * n;
        }
        let n2 = self.gravity.mean_motion_rad_s * self.gravity.mean_motion_rad_s;
        for j in 0..3 {
            let o = j * BODY_LEN;
            let p = &self.bodies[j];
            let x = v3(y, o);
            let v = v3(y, o + 3);
            let q = [y[o + 6], y[o + 7], y[o + 8], y[o + 9]];
            let w = v3(y, o + 10);
            let h = v3(y, o + 13);
            put(dy, o, &v);
            let a = (force[j] + cmd.thrust_n[j]) / self.mass_kg[j] + self.gravity.accel(&u, &x);
            put(dy, o + 3, &a);
            let qd = quat_derivative(&q, &w);
            dy[o + 6..o + 10].copy_from_slice(&qd);
            let ub = rotate_back(&q, &u);
            let gg = ub.cross(&(p.inertia * ub)) * (3.0 * n2);
            let tw = cmd.wheel_torque_nm[j];
            let ext = rotate_back(&q, &torque[j]) + gg;
            let wd = p.inertia_inv * (ext + tw - w.cross(&(p.inertia * w + h)));
            put(dy, o + 10, &wd);
            put(dy, o + 13, &(-tw));
        }
    }

    /// Advance by `dt_s` with classical RK4 under `cmd` held, then renormalise the
    /// quaternions and apply tether releases and absorptions.
    pub fn step(&mut self, dt_s: f64, cmd: &Commands) {
        let t = self.t_s;
        let n = self.y.len();
        let mut k = std::mem::take(&mut self.k);
        let mut tmp = std::mem::take(&mut self.tmp);
        for buf in k.iter_mut().chain(std::iter::once(&mut tmp)) {
            buf.resize(n, 0.0);
        }
        self.derivative(t, &self.y, &mut k[0], cmd);
        for i in 0..n {
            tmp[i] = self.y[i] + 0.5 * dt_s * k[0][i];
        }
        self.derivative(t + 0.5 * dt_s, &tmp, &mut k[1], cmd);
        for i in 0..n {
            tmp[i] = self.y[i] + 0.5 * dt_s * k[1][i];
        }
        self.derivative(t + 0.5 * dt_s, &tmp, &mut k[2], cmd);
        for i in 0..n {
            tmp[i] = self.y[i] + dt_s * k[2][i];
        }
        self.derivative(t + dt_s, &tmp, &mut k[3], cmd);
        let h = dt_s / 6.0;
        let [k0, k1, k2, k3] = &k;
        for ((((y, a), b), c), d) in self.y.iter_mut().zip(k0).zip(k1).zip(k2).zip(k3) {
            *y += h * (a + 2.0 * b + 2.0 * c + d);
        }
        self.k = k;
        self.tmp = tmp;
        self.t_s = t + dt_s;
        for j in 0..3 {
            let o = j * BODY_LEN + 6;
            let q = &mut self.y[o..o + 4];
            let norm = q.iter().map(|c| c * c).sum::<f64>().sqrt();
            for c in q.iter_mut() {
                *c /= norm;
            }
        }
        for j in 0..3 {
            self.tether_events(j, cmd.tension_n[j]);
        }
    }

    /// Release a mass from reel `j` once the segment at the reel is longer than a stretched
    /// element by the margin, or take the nearest one back once it comes within half the
    /// margin of the exit (Eq. 8-10), keeping linear and angular momentum. The capture
    /// distance is wide enough that a mass the reel pulls in cannot pass the exit within one
    /// step, and after a capture the reel segment (a stretched element plus less than half
    /// the margin) is short of the release length, so the two cannot chatter.
    pub fn tether_events(&mut self, j: usize, tension_n: f64) {
        let tp = self.tether;
        let ((p, vp), _) = self.tether_ends(j);
        let (x, vx) = self.nearest(j);
        let d = p - x;
        let l = d.norm();
        let stretched = tp.element_length_m * (1.0 + tension_n.max(0.0) / tp.axial_stiffness_n);
        // Line leaves the spool only while it is needed to span the reel exit to the tie
        // point: with the line out already longer than that chord the line is slack, and a
        // slack line is not pulled off the spool however far its nearest mass drifts.
        let (_, (tie, _)) = self.tether_ends(j);
        let needed = (self.masses[j] as f64) * tp.element_length_m < (tie - p).norm();
        if needed && l >= stretched + tp.release_margin_m && self.masses[j] < tp.max_masses {
            let e = d / l;
            // The new mass sits a stretched element from the last one, so that element
            // carries the reel tension at once; it moves with the reel exit plus the rate
            // the line leaves the reel along e (Eq. 8).
            let at = x + e * stretched;
            let v = vp + e * (vx - vp).dot(&e);
            self.release(j, at, v);
        } else if self.masses[j] > 0 && l < 0.5 * tp.release_margin_m {
            self.absorb(j);
        }
    }

    /// Put a mass of line out of reel `j` at `at` moving at `v`; the body gives up its mass
    /// and the momentum that goes with it.
    pub fn release(&mut self, j: usize, at: V3, v: V3) {
        let m = self.tether.element_mass_kg;
        let b = self.body(j);
        let big = self.mass_kg[j];
        let vb = (b.velocity_m_s * big - v * m) / (big - m);
        // The spin gives up the moment of the released mass about the body's centre:
        // H' = H + r_b x M v_b - r_b x (M - m) v_b' - at x m v = H - (at - r_b) x m v.
        let dh = (at - b.position_m).cross(&(v * m));
        let dh_body = rotate_back(&b.attitude, &dh);
        let w = b.rate_rad_s - self.bodies[j].inertia_inv * dh_body;
        self.mass_kg[j] = big - m;
        let o = j * BODY_LEN;
        put(&mut self.y, o + 3, &vb);
        put(&mut self.y, o + 10, &w);
        let idx = self.mass_index(j, self.masses[j]);
        let row = [at.x, at.y, at.z, v.x, v.y, v.z];
        self.y.splice(idx..idx, row);
        self.masses[j] += 1;
        self.events.released += 1;
    }

    /// Take reel `j`'s nearest mass back into the body (a perfectly inelastic catch).
    pub fn absorb(&mut self, j: usize) {
        let m = self.tether.element_mass_kg;
        let i = self.masses[j] - 1;
        let (x, v) = self.mass(j, i);
        let b = self.body(j);
        let big = self.mass_kg[j];
        let vb = (b.velocity_m_s * big + v * m) / (big + m);
        // H' = H + r_b x M v_b + x x m v - r_b x (M + m) v_b' = H + (x - r_b) x m v.
        let dh = (x - b.position_m).cross(&(v * m));
        let dh_body = rotate_back(&b.attitude, &dh);
        let w = b.rate_rad_s + self.bodies[j].inertia_inv * dh_body;
        self.mass_kg[j] = big + m;
        let o = j * BODY_LEN;
        put(&mut self.y, o + 3, &vb);
        put(&mut self.y, o + 10, &w);
        let idx = self.mass_index(j, i);
        self.y.drain(idx..idx + MASS_LEN);
        self.masses[j] -= 1;
        self.events.absorbed += 1;
    }
}
