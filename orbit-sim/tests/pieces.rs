//! The pieces of the orbit plant and controllers, each against a closed form or a law.

use nalgebra::Matrix3;
use orbit_sim::control;
use orbit_sim::math::{V3, quat_angle, quat_axis_angle, rotate};
use orbit_sim::plant::{
    BodyParams, BodyState, Commands, Plant, RelativeGravity, TetherParams, element_tension,
};
use testbed_config::orbit::{Actuators, OrbitGains};

const N: f64 = 1.038e-3; // about the 800 km orbit's mean motion, rad/s

fn gravity(tilt_deg: f64) -> RelativeGravity {
    RelativeGravity {
        mean_motion_rad_s: N,
        tilt_rad: tilt_deg.to_radians(),
    }
}

fn tether() -> TetherParams {
    TetherParams {
        element_length_m: 64.0 / 15.0,
        element_mass_kg: 1.75e-3 * 64.0 / 15.0,
        stiffness_n_per_m: 9800.0 * 1.33 / (64.0 / 15.0),
        axial_stiffness_n: 9800.0 * 1.33,
        damping_n_s_per_m: 0.001,
        max_masses: 15,
        release_margin_m: 0.02,
    }
}

fn body_params() -> BodyParams {
    BodyParams {
        inertia: Matrix3::from_diagonal(&V3::new(2.083, 2.5, 3.0)),
        inertia_inv: Matrix3::from_diagonal(&V3::new(1.0 / 2.083, 1.0 / 2.5, 1.0 / 3.0)),
        out_attach_m: V3::new(-0.25, 0.25, 0.0),
        in_attach_m: V3::new(-0.25, -0.25, 0.0),
    }
}

fn still(position_m: V3) -> BodyState {
    BodyState {
        position_m,
        velocity_m_s: V3::zeros(),
        attitude: [1.0, 0.0, 0.0, 0.0],
        rate_rad_s: V3::zeros(),
        wheel_nms: V3::zeros(),
    }
}

/// Three bodies far apart, their reels empty (no line out, zero reel tension), so body 0
/// moves alone.
fn lone_plant(b0: BodyState) -> Plant {
    let far = 1.0e3;
    let mut line = tether();
    line.max_masses = 0;
    Plant::new(
        [body_params(); 3],
        [50.0; 3],
        line,
        gravity(45.0),
        [
            b0,
            still(V3::new(far, 0.0, 0.0)),
            still(V3::new(0.0, far, 0.0)),
        ],
    )
}

/// A body drifting freely under the relative gravity follows the Hill-Clohessy-Wiltshire
/// closed form (radial x, along-track y, normal z in the rotating frame).
#[test]
fn free_drift_follows_the_hcw_closed_form() {
    let g = gravity(45.0);
    let (x0, y0, z0) = (10.0, -5.0, 3.0);
    let (vx0, vy0, vz0) = (0.01, -0.02, 0.005);
    // The rotating frame at t = 0 is the inertial one; S has e1 = X, e2, e3 from the tilt.
    let (st, ct) = g.tilt_rad.sin_cos();
    let e2 = V3::new(0.0, ct, st);
    let e3 = V3::new(0.0, -st, ct);
    let to_s = |v: V3| V3::new(v.x, e2.dot(&v), e3.dot(&v));
    let r0 = V3::new(x0, y0, z0);
    // Inertial velocity = rotating velocity + n Z x r.
    let v0 = V3::new(vx0, vy0, vz0) + V3::new(0.0, 0.0, N).cross(&r0);
    let mut b = still(to_s(r0));
    b.velocity_m_s = to_s(v0);
    let mut plant = lone_plant(b);
    let cmd = Commands::default();
    let t_end = 3000.0; // half an orbit
    let dt = 0.5;
    while plant.t_s < t_end - 1e-9 {
        plant.step(dt, &cmd);
    }
    let t = plant.t_s;
    let nt = N * t;
    let (s, c) = nt.sin_cos();
    let x = (4.0 - 3.0 * c) * x0 + s / N * vx0 + 2.0 / N * (1.0 - c) * vy0;
    let y = 6.0 * (s - nt) * x0 + y0 - 2.0 / N * (1.0 - c) * vx0 + (4.0 * s - 3.0 * nt) / N * vy0;
    let z = z0 * c + vz0 / N * s;
    // Back to S: the rotating frame's axes at t.
    let radial = V3::new(c, s, 0.0);
    let along = V3::new(-s, c, 0.0);
    let normal = V3::new(0.0, 0.0, 1.0);
    let want = to_s(radial * x + along * y + normal * z);
    let got = plant.body(0).position_m;
    assert!(
        (got - want).norm() < 1e-6 * want.norm().max(1.0),
        "HCW at t = {t} s: flown {got:?}, closed form {want:?}"
    );
    assert!(
        want.norm() > 20.0,
        "the drift must be large enough to tell terms apart"
    );
}

/// An element pulls only while stretched; slack, or pushing through its dashpot, it gives
/// nothing.
#[test]
fn an_element_acts_only_in_tension() {
    let k = 3055.0;
    let c = 0.001;
    assert_eq!(element_tension(-0.01, 0.0, k, c), 0.0);
    assert_eq!(element_tension(-0.01, 5.0, k, c), 0.0);
    assert_eq!(element_tension(0.0, 1.0, k, c), 0.0);
    assert!((element_tension(1e-3, 0.0, k, c) - 3.055).abs() < 1e-12);
    assert!((element_tension(1e-3, 2.0, k, c) - 3.057).abs() < 1e-12);
    // Stretched but closing fast: the dashpot would push; the line goes slack instead.
    assert_eq!(element_tension(1e-6, -100.0, k, c), 0.0);
}

fn spinning_pair() -> Plant {
    let mut b0 = still(V3::new(1.0, 0.2, -0.1));
    b0.velocity_m_s = V3::new(0.01, 0.2, 0.003);
    b0.rate_rad_s = V3::new(0.01, -0.02, 0.2);
    b0.attitude = quat_axis_angle(&V3::new(0.0, 0.6, 0.8), 0.7);
    b0.wheel_nms = V3::new(0.0, 0.1, -0.2);
    let mut b1 = still(V3::new(-0.5, 0.87, 0.0));
    b1.velocity_m_s = V3::new(-0.17, -0.1, 0.0);
    let b2 = still(V3::new(-0.5, -0.87, 0.0));
    Plant::new(
        [body_params(); 3],
        [50.0; 3],
        tether(),
        gravity(45.0),
        [b0, b1, b2],
    )
}

/// Releasing a mass from a reel and taking it back keep the system's linear and angular
/// momentum (Eq. 8-9), while the body's own velocity and spin change.
#[test]
fn release_and_retrieval_keep_momentum() {
    let mut plant = spinning_pair();
    let (p0, h0) = (plant.linear_momentum(), plant.angular_momentum());
    let before = plant.body(0);
    let ((reel, v_reel), _) = plant.tether_ends(0);
    let at = reel + V3::new(-0.3, 0.4, 0.1);
    let v = v_reel + V3::new(0.5, -0.2, 0.3);
    plant.release(0, at, v);
    assert_eq!(plant.masses, [1, 0, 0]);
    let (p1, h1) = (plant.linear_momentum(), plant.angular_momentum());
    assert!(
        (p1 - p0).norm() < 1e-12,
        "release: linear momentum {p0:?} -> {p1:?}"
    );
    assert!(
        (h1 - h0).norm() < 1e-12,
        "release: angular momentum {h0:?} -> {h1:?}"
    );
    let after = plant.body(0);
    assert!((after.velocity_m_s - before.velocity_m_s).norm() > 1e-5);
    assert!((after.rate_rad_s - before.rate_rad_s).norm() > 1e-5);
    plant.absorb(0);
    assert_eq!(plant.masses, [0, 0, 0]);
    let (p2, h2) = (plant.linear_momentum(), plant.angular_momentum());
    assert!(
        (p2 - p0).norm() < 1e-12,
        "retrieval: linear momentum {p0:?} -> {p2:?}"
    );
    assert!(
        (h2 - h0).norm() < 1e-12,
        "retrieval: angular momentum {h0:?} -> {h2:?}"
    );
}

/// A tethered pair that pays out line: the reel releases masses as the bodies part, and the
/// momentum stays what it was (the reel tension is internal; gravity is off).
#[test]
fn paying_out_releases_masses_and_keeps_momentum() {
    let mut plant = spinning_pair();
    plant.gravity.mean_motion_rad_s = 0.0;
    // Body 1 recedes from body 0 at 1 m/s, so tether 0 pays out.
    let o = orbit_sim::plant::BODY_LEN + 3;
    plant.y[o] = -1.0;
    plant.y[o + 1] = 1.5;
    let (p0, h0) = (plant.linear_momentum(), plant.angular_momentum());
    let cmd = Commands {
        tension_n: [0.5, 0.0, 0.0],
        ..Default::default()
    };
    for _ in 0..20_000 {
        plant.step(1e-3, &cmd);
    }
    assert!(plant.masses[0] >= 3, "masses out: {:?}", plant.masses);
    let (p1, h1) = (plant.linear_momentum(), plant.angular_momentum());
    assert!(
        (p1 - p0).norm() < 1e-9 * p0.norm().max(1.0),
        "{p0:?} -> {p1:?}"
    );
    assert!(
        (h1 - h0).norm() < 1e-9 * h0.norm().max(1.0),
        "{h0:?} -> {h1:?}"
    );
}

/// Integrating a torque-free spin about a principal axis keeps the quaternion's norm and
/// turns the body by rate x time.
#[test]
fn quaternion_integration_keeps_norm_and_angle() {
    let mut b0 = still(V3::new(1.0e3, 1.0e3, 0.0));
    b0.rate_rad_s = V3::new(0.0, 0.0, 0.3);
    let mut plant = lone_plant(b0);
    plant.gravity.mean_motion_rad_s = 0.0;
    let cmd = Commands::default();
    for _ in 0..10_000 {
        plant.step(1e-3, &cmd);
    }
    let q = plant.body(0).attitude;
    let norm = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    assert!((norm - 1.0).abs() < 1e-12, "norm {norm}");
    // 0.3 rad/s for 10 s = 3 rad about z.
    let x = rotate(&q, &V3::x());
    assert!(
        (x.y.atan2(x.x) - 3.0).abs() < 1e-9,
        "turned {}",
        x.y.atan2(x.x)
    );
    assert!((quat_angle(&q) - 3.0).abs() < 1e-9);
}

fn gains() -> OrbitGains {
    OrbitGains {
        tangential_stiffness_n_per_m: 5.0,
        tangential_damping_n_s_per_m: 30.0,
        out_of_plane_stiffness_n_per_m: 5.0,
        out_of_plane_damping_n_s_per_m: 30.0,
        attitude_natural_frequency_rad_s: 2.0,
        attitude_damping_ratio: 0.9,
        tether_length_gain_n_per_m: 5.0,
        tether_rate_gain_n_s_per_m: 12.0,
    }
}

/// A body turned short of its desired heading gets a positive wheel torque about z, the
/// wheel takes the opposite momentum, and the body turns to the heading.
#[test]
fn wheel_torque_turns_the_body_toward_its_heading() {
    let limits = Actuators {
        thrust_max_per_axis_n: 1.0,
        wheel_torque_max_nm: 0.1,
        wheel_momentum_max_nms: 2.0,
    };
    let b0 = still(V3::new(1.0e3, 1.0e3, 0.0));
    let mut plant = lone_plant(b0);
    plant.gravity.mean_motion_rad_s = 0.0;
    let inertia = plant.bodies[0].inertia;
    let heading = 0.05;
    let mut first = None;
    for _ in 0..1000 {
        let b = plant.body(0);
        let m = control::Measured {
            position_m: b.position_m,
            velocity_m_s: b.velocity_m_s,
            attitude: b.attitude,
            rate_rad_s: b.rate_rad_s,
            wheel_nms: b.wheel_nms,
        };
        let tau = control::wheel_torque(&gains(), &limits, &inertia, &m, heading, 0.0, 0.0);
        first.get_or_insert(tau);
        let mut cmd = Commands::default();
        cmd.wheel_torque_nm[0] = tau;
        for _ in 0..10 {
            plant.step(1e-3, &cmd);
        }
    }
    let tau0 = first.unwrap_or_default();
    assert!(
        tau0.z > 0.0,
        "the first torque {tau0:?} must turn the body toward +z"
    );
    let b = plant.body(0);
    let x = rotate(&b.attitude, &V3::x());
    assert!(
        (x.y.atan2(x.x) - heading).abs() < 1e-4,
        "heading {}",
        x.y.atan2(x.x)
    );
    // Body and wheel together keep zero momentum: the wheel turned the other way.
    let spin = inertia * b.rate_rad_s;
    assert!(
        (spin + b.wheel_nms).norm() < 1e-9,
        "body {spin:?}, wheel {:?}",
        b.wheel_nms
    );
}

/// Eq. 37 on a body exactly on its desired point: the thrust is the feed-forward along the
/// spin (the structure's torque less the bodies' own spin change, over 3 d) plus the
/// out-of-plane loop; off the plane it pushes back.
#[test]
fn thrust_feeds_the_torque_forward_and_holds_the_plane() {
    let limits = Actuators {
        thrust_max_per_axis_n: 1.0,
        wheel_torque_max_nm: 0.1,
        wheel_momentum_max_nms: 2.0,
    };
    let d = 2.0;
    let w = 0.1;
    let desired = guidance::desired::DesiredMotion {
        position_m: [d, 0.0],
        velocity_m_s: [0.0, w * d],
        heading_rad: 0.0,
        rate_rad_s: w,
        tether_length_m: 3f64.sqrt() * d,
        tether_rate_m_s: 0.0,
    };
    let vs = control::StructureInput {
        torque_nm: 1.2,
        body_inertia_kg_m2: 2.0,
        spin_accel_rad_s2: 0.01,
        radius_m: d,
    };
    let mut m = control::Measured {
        position_m: V3::new(d, 0.0, 0.1),
        velocity_m_s: V3::new(0.0, w * d, -0.01),
        attitude: [1.0, 0.0, 0.0, 0.0],
        rate_rad_s: V3::new(0.0, 0.0, w),
        wheel_nms: V3::zeros(),
    };
    let (f, along) = control::thrust(&gains(), &limits, &m, &desired, &vs);
    let ff = (1.2 - 3.0 * 2.0 * 0.01) / (3.0 * d);
    assert!(
        (along - ff).abs() < 1e-12,
        "along {along}, feed-forward {ff}"
    );
    assert!((f.y - ff).abs() < 1e-12 && f.x.abs() < 1e-12);
    // -K_r z - K_r' z' = -5 x 0.1 + 30 x 0.01.
    assert!((f.z - (-0.5 + 0.3)).abs() < 1e-12, "out of plane {}", f.z);
    m.position_m.z = 0.0;
    m.velocity_m_s.z = 0.0;
    let (f, _) = control::thrust(&gains(), &limits, &m, &desired, &vs);
    assert_eq!(f.z, 0.0);
}
