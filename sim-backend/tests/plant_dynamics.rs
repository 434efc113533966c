//! Momentum and energy sanity: a free body keeps its velocity, the floor tilt gives the
//! expected drift, drag decays velocity and spin with the configured time constants.

mod plant_support;

use plant_support::{MS, equal_delays, pulse, quiet};
use rig_api::Timestamp;
use sim_backend::plant::{Plant, STANDARD_GRAVITY_M_S2};

/// Push along +x with the T1/T2 pair (a pure force) for one cycle, and wait for the thrust
/// to end.
fn kicked(world: &mut Plant) -> Timestamp {
    world
        .apply_valves(1, &pulse(0, 0, &[0, 1], 60))
        .expect("ok");
    let end = Timestamp(100 * MS);
    world.advance_to(end);
    end
}

#[test]
fn with_no_forces_the_body_keeps_its_velocity_and_energy() {
    let mut l = quiet(1.0, 1.5, 0.0);
    equal_delays(&mut l);
    let mut world = Plant::new(&l).expect("world builds");
    let t0 = kicked(&mut world);
    let a = world.truth(1).expect("sim");
    assert!(a.vx_m_s > 0.0 && a.vy_m_s == 0.0 && a.rate_rad_s == 0.0);
    let t1 = Timestamp(t0.as_nanos() + 20_000 * MS);
    world.advance_to(t1);
    let b = world.truth(1).expect("sim");
    assert_eq!(b.vx_m_s, a.vx_m_s, "velocity unchanged");
    assert_eq!(b.rate_rad_s, 0.0);
    let dt = t1.secs_since(t0);
    assert!((b.x_m - a.x_m - a.vx_m_s * dt).abs() < 1e-9);
    assert_eq!(b.force_x_n, 0.0);
}

#[test]
fn floor_tilt_gives_constant_acceleration_down_the_slope() {
    let mut l = quiet(2.5, 1.5, 0.0);
    l.rig.plant.floor_tilt_mrad = [0.15, -0.10];
    let mut world = Plant::new(&l).expect("world builds");
    let t = 10.0;
    world.advance_to(Timestamp::from_secs_f64(t));
    let s = world.truth(1).expect("sim");
    for (axis, got, v) in [(0, s.x_m - 2.5, s.vx_m_s), (1, s.y_m - 1.5, s.vy_m_s)] {
        let a = STANDARD_GRAVITY_M_S2 * l.rig.plant.floor_tilt_mrad[axis] * 1e-3;
        assert!((got - 0.5 * a * t * t).abs() < 1e-12, "axis {axis}: {got}");
        assert!((v - a * t).abs() < 1e-12, "axis {axis}: {v}");
    }
    let m = l.rig.body.mass_kg;
    let a_x = STANDARD_GRAVITY_M_S2 * 0.15e-3;
    assert!((s.force_x_n - m * a_x).abs() < 1e-12);
}

#[test]
fn linear_drag_decays_velocity_with_time_constant_mass_over_drag() {
    let mut l = quiet(1.0, 1.5, 0.0);
    l.rig.plant.linear_drag_n_per_m_s = 0.05;
    equal_delays(&mut l);
    let mut world = Plant::new(&l).expect("world builds");
    let t0 = kicked(&mut world);
    let v0 = world.truth(1).expect("sim").vx_m_s;
    let coast_s = 200.0;
    world.advance_to(Timestamp(t0.as_nanos() + (coast_s * 1e9) as u64));
    let v = world.truth(1).expect("sim").vx_m_s;
    let tau = l.rig.body.mass_kg / l.rig.plant.linear_drag_n_per_m_s;
    let want = v0 * (-coast_s / tau).exp();
    assert!(
        (v - want).abs() < 1e-9 * v0,
        "v {v} vs {want} (tau {tau} s)"
    );
    // The loss is large enough that a wrong time constant would show.
    assert!(v < 0.9 * v0);
}

#[test]
fn angular_drag_decays_spin_with_time_constant_inertia_over_drag() {
    let mut l = quiet(2.5, 1.5, 0.0);
    l.rig.plant.angular_drag_nm_per_rad_s = 0.01;
    equal_delays(&mut l);
    let mut world = Plant::new(&l).expect("world builds");
    // T1 and T4 together: a pure torque.
    world
        .apply_valves(1, &pulse(0, 0, &[0, 3], 60))
        .expect("ok");
    world.advance_to(Timestamp(100 * MS));
    let w0 = world.truth(1).expect("sim").rate_rad_s;
    assert!(w0 != 0.0);
    world.advance_to(Timestamp(100 * MS + 100_000 * MS));
    let w = world.truth(1).expect("sim").rate_rad_s;
    let tau = l.rig.body.inertia_kg_m2 / l.rig.plant.angular_drag_nm_per_rad_s;
    let want = w0 * (-100.0 / tau).exp();
    assert!((w - want).abs() < 1e-9 * w0.abs(), "w {w} vs {want}");
    let s = world.truth(1).expect("sim");
    assert!(
        (s.x_m - 2.5).abs() < 1e-12 && (s.y_m - 1.5).abs() < 1e-12,
        "no translation"
    );
}

#[test]
fn an_external_wrench_accelerates_the_body_as_newton_says() {
    let l = quiet(2.5, 1.5, 30.0);
    let mut world = Plant::new(&l).expect("world builds");
    assert!(world.set_external_wrench(1, 0.42, -0.21, 0.023));
    assert!(!world.set_external_wrench(1, f64::NAN, 0.0, 0.0));
    assert!(!world.set_external_wrench(7, 1.0, 0.0, 0.0));
    let t = 2.0;
    world.advance_to(Timestamp::from_secs_f64(t));
    let s = world.truth(1).expect("sim");
    let (m, i) = (l.rig.body.mass_kg, l.rig.body.inertia_kg_m2);
    assert!((s.vx_m_s - 0.42 / m * t).abs() < 1e-12);
    assert!((s.vy_m_s + 0.21 / m * t).abs() < 1e-12);
    assert!((s.rate_rad_s - 0.023 / i * t).abs() < 1e-12);
    assert!((s.x_m - 2.5 - 0.5 * 0.42 / m * t * t).abs() < 1e-12);
    assert_eq!(
        (s.force_x_n, s.force_y_n, s.torque_nm),
        (0.42, -0.21, 0.023)
    );
    // Removing it leaves the body coasting.
    assert!(world.set_external_wrench(1, 0.0, 0.0, 0.0));
    let v = world.truth(1).expect("sim").vx_m_s;
    world.advance_to(Timestamp::from_secs_f64(3.0));
    assert_eq!(world.truth(1).expect("sim").vx_m_s, v);
}
