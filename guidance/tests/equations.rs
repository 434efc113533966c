//! The guidance equations checked against their own definitions: derivatives against finite
//! differences, integrals against quadrature, and the boundary values the profiles promise.

use guidance::command::{MomentumProfile, MomentumSchedule, TensionProfile, spin_up};
use guidance::desired::FormationGeometry;
use guidance::radius::RadiusProfile;
use guidance::structure::BodyMass;
use guidance::virtual_structure::{StructureGains, StructureTarget, VirtualStructure};

const BODY: BodyMass = BodyMass {
    mass_kg: 42.0,
    inertia_kg_m2: 2.3,
};

fn radius() -> RadiusProfile {
    RadiusProfile::new(0.6, 1.1, 20.0, 140.0, 0.5).expect("valid profile")
}

fn schedule() -> MomentumSchedule {
    MomentumSchedule {
        t_sd_s: 15.0,
        t1_s: 20.0,
        t2_s: 140.0,
        t_ed_s: 160.0,
        t_sa_s: 165.0,
        t3_s: 175.0,
        t4_s: 185.0,
        t_ea_s: 195.0,
    }
}

fn momentum(x: f64) -> MomentumProfile {
    MomentumProfile::new(radius(), BODY, schedule(), 0.6, 0.25, x).expect("valid Deployment I")
}

/// Central difference of `f` at `t`.
fn diff(f: impl Fn(f64) -> f64, t: f64) -> f64 {
    let h = 1e-4;
    (f(t + h) - f(t - h)) / (2.0 * h)
}

#[test]
fn radius_profile_meets_its_ends_and_its_derivatives_agree() {
    let r = radius();
    assert_eq!(r.sample(0.0).radius_m, 0.6);
    assert_eq!(r.sample(20.0).radius_m, 0.6);
    assert!((r.sample(140.0 - 1e-9).radius_m - 1.1).abs() < 1e-9);
    assert_eq!(r.sample(200.0).radius_m, 1.1);
    // a = 2 (d_e - d_s) / ((t2 - t1)(1 + gamma)) = 1.0 / 180; ramps (1 - gamma) 120 / 2 = 30 s.
    assert!((r.peak_rate_m_s() - 1.0 / 180.0).abs() < 1e-15);
    assert!((r.ramp_s() - 30.0).abs() < 1e-12);
    // Sample off the segment ends, where the jerk jumps.
    for t in [21.0, 35.0, 49.9, 70.0, 111.0, 125.0, 139.0] {
        let s = r.sample(t);
        let e =
            |g: f64, w: f64, what: &str| assert!((g - w).abs() < 1e-6, "{what} at {t}: {g} vs {w}");
        e(s.rate_m_s, diff(|x| r.sample(x).radius_m, t), "d'");
        e(s.accel_m_s2, diff(|x| r.sample(x).rate_m_s, t), "d''");
        e(s.jerk_m_s3, diff(|x| r.sample(x).accel_m_s2, t), "d'''");
        // The integral against a fine trapezoid rule.
        let n = 20_000;
        let h = (t - 20.0) / n as f64;
        let trap: f64 = (0..n)
            .map(|i| {
                let (a, b) = (20.0 + i as f64 * h, 20.0 + (i + 1) as f64 * h);
                (r.sample(a).radius_m + r.sample(b).radius_m) * h / 2.0
            })
            .sum();
        e(r.integral_from_t1(t), trap, "integral of d");
    }
    // Rate and acceleration are continuous at the joins.
    for t in [20.0, 50.0, 110.0, 140.0] {
        let (a, b) = (r.sample(t - 1e-9), r.sample(t + 1e-9));
        assert!((a.rate_m_s - b.rate_m_s).abs() < 1e-9, "d' jumps at {t}");
        assert!(
            (a.accel_m_s2 - b.accel_m_s2).abs() < 1e-9,
            "d'' jumps at {t}"
        );
    }
}

#[test]
fn radius_profile_refuses_bad_parameters() {
    assert!(RadiusProfile::new(0.6, 1.1, 20.0, 20.0, 0.5).is_err());
    assert!(RadiusProfile::new(0.6, 1.1, 20.0, 140.0, 1.0).is_err());
    assert!(RadiusProfile::new(-0.6, 1.1, 20.0, 140.0, 0.5).is_err());
    assert!(RadiusProfile::new(0.6, f64::NAN, 20.0, 140.0, 0.5).is_err());
}

#[test]
fn tension_and_spin_of_eq_40_and_53_are_inverse() {
    for (w, d, dd) in [(0.6, 0.6, 0.0), (0.3, 1.0, 0.002), (0.25, 1.1, -0.001)] {
        let f = BODY.equilibrium_tension(w, d, dd);
        let back = BODY.spin_for_tension(f, d, dd).expect("real spin");
        assert!((back - w).abs() < 1e-12);
    }
    // No tension can hold a radius that decelerates faster than w^2 d allows.
    assert_eq!(BODY.spin_for_tension(0.0, 1.0, -0.01), None);
    // I_vs = 3 (I + M d^2).
    assert!((BODY.structure_inertia(1.0) - 3.0 * (2.3 + 42.0)).abs() < 1e-12);
}

#[test]
fn deployment_one_momentum_integrates_its_torque_and_lands_on_the_end_spin() {
    let i_vs = |d: f64| 3.0 * (2.3 + 42.0 * d * d);
    let h_s = i_vs(0.6) * 0.6;
    let h_e = i_vs(1.1) * 0.25;
    for x in [0.0, 0.5, 1.0, 1.6] {
        let p = momentum(x);
        assert!((p.momentum_change_nms() - (h_e - h_s)).abs() < 1e-12);
        // Before t_sd and after t_ea the momentum is the start's and the end's.
        assert!((p.momentum(0.0).0 - h_s).abs() < 1e-12);
        assert!((p.momentum(300.0).0 - h_e).abs() < 1e-9, "X = {x}");
        // Between the two torque phases the share X has been given.
        assert!(
            (p.momentum(162.0).0 - (h_s + x * (h_e - h_s))).abs() < 1e-9,
            "X = {x}"
        );
        for t in [17.0, 60.0, 139.0, 150.0, 170.0, 180.0, 190.0] {
            let (_, torque) = p.momentum(t);
            let fd = diff(|s| p.momentum(s).0, t);
            assert!(
                (torque - fd).abs() < 1e-6,
                "X = {x}, t = {t}: {torque} vs {fd}"
            );
            // w = H / I_vs and w' from Eq. 48.
            let c = p.sample(t);
            assert!((c.spin_accel_rad_s2 - diff(|s| p.sample(s).spin_rad_s, t)).abs() < 1e-7);
        }
    }
    // X > 1 gives too much during deployment and takes it back after: reverse thrust.
    assert!(momentum(1.6).after_force_n() < 0.0);
    // X = 0: no torque during deployment, so the spin falls as the inertia grows.
    assert_eq!(momentum(0.0).during_force_n(), 0.0);
    assert!(momentum(0.0).sample(140.0).spin_rad_s < 0.6 * i_vs(0.6) / i_vs(1.1) + 1e-12);
}

#[test]
fn deployment_two_follows_eq_54_and_its_torque_is_the_momentum_rate() {
    let p = TensionProfile::new(radius(), BODY, 0.6, 0.25);
    let t_s = 42.0 * 0.36 * 0.6 / 3.0_f64.sqrt();
    let t_e = 42.0 * 0.0625 * 1.1 / 3.0_f64.sqrt();
    assert!((p.start_tension_n() - t_s).abs() < 1e-12);
    assert!((p.end_tension_n() - t_e).abs() < 1e-12);
    assert!((p.tension(80.0).0 - (t_s + t_e) / 2.0).abs() < 1e-12);
    let start = p.sample(0.0).expect("spin");
    assert!((start.spin_rad_s - 0.6).abs() < 1e-12);
    let end = p.sample(200.0).expect("spin");
    assert!((end.spin_rad_s - 0.25).abs() < 1e-12);
    for t in [25.0, 49.0, 80.0, 115.0, 139.0] {
        let c = p.sample(t).expect("spin");
        let fd = diff(|s| p.sample(s).expect("spin").momentum_nms, t);
        assert!(
            (c.torque_nm - fd).abs() < 1e-6,
            "t = {t}: {} vs {fd}",
            c.torque_nm
        );
        // Eq. 40 on the command gives back the tension command.
        let f = BODY.equilibrium_tension(c.spin_rad_s, c.radius_m, c.radius_accel_m_s2);
        assert!((f - p.tension(t).0).abs() < 1e-12);
    }
}

#[test]
fn the_spin_up_rises_smoothly_between_its_spins_and_its_torque_is_the_momentum_rate() {
    let (d, from, to, duration) = (0.55, 0.17, 0.35, 20.0);
    let at = |t: f64| spin_up(&BODY, d, from, to, duration, t);
    assert!((at(0.0).spin_rad_s - from).abs() < 1e-12);
    assert!((at(duration).spin_rad_s - to).abs() < 1e-12);
    assert!((at(duration + 5.0).spin_rad_s - to).abs() < 1e-12);
    // The torque starts and ends at zero, peaks at half time with (to - from) pi I / (2 T).
    assert!(at(0.0).torque_nm.abs() < 1e-12);
    assert!(at(duration - 1e-9).torque_nm.abs() < 1e-9);
    assert!(at(duration).torque_nm.abs() < 1e-12);
    let inertia = BODY.structure_inertia(d);
    let peak = (to - from) * std::f64::consts::PI * inertia / (2.0 * duration);
    assert!((at(duration / 2.0).torque_nm - peak).abs() < 1e-12);
    for t in [1.0, 7.5, 10.0, 13.0, 19.0] {
        let c = at(t);
        assert_eq!(
            (c.radius_m, c.radius_rate_m_s, c.radius_accel_m_s2),
            (d, 0.0, 0.0)
        );
        let fd = diff(|s| at(s).momentum_nms, t);
        assert!(
            (c.torque_nm - fd).abs() < 1e-6,
            "t = {t}: {} vs {fd}",
            c.torque_nm
        );
        assert!((c.spin_accel_rad_s2 - diff(|s| at(s).spin_rad_s, t)).abs() < 1e-8);
    }
}

fn structure() -> VirtualStructure {
    VirtualStructure {
        body: BODY,
        r0_m: 0.6,
        gains: StructureGains {
            attitude_natural_frequency_rad_s: 0.5,
            attitude_damping_ratio: 1.0,
            scale_natural_frequency_rad_s: 0.5,
            scale_damping_ratio: 1.0,
        },
    }
}

#[test]
fn structure_on_its_command_stays_on_it_and_recovers_from_a_disturbance() {
    let p = momentum(1.0);
    let vs = structure();
    let target = |t: f64| -> Result<StructureTarget, ()> {
        Ok(StructureTarget::from_command(&p.sample(t), 0.6))
    };
    let mut on = VirtualStructure::state_on(&target(0.0).expect("target"), 0.0);
    let mut off = on;
    off.phase_rad += 0.2;
    off.spin_rad_s -= 0.05;
    off.scale += 0.1;
    let initial_scale_error = 0.1;
    let dt = 0.01;
    for k in 0..30_000 {
        let t = k as f64 * dt;
        on = vs.step(&on, t, dt, target).expect("step");
        off = vs.step(&off, t, dt, target).expect("step");
        if k % 1000 == 999 {
            // On the command all the way, not just once it has settled.
            let c = target(t + dt).expect("target");
            assert!((on.spin_rad_s - c.spin_rad_s).abs() < 1e-9, "spin at {t} s");
            assert!((on.scale - c.scale).abs() < 1e-9, "scale at {t} s");
        }
    }
    let end = target(300.0).expect("target");
    assert!(
        (on.spin_rad_s - end.spin_rad_s).abs() < 1e-9,
        "{} vs {}",
        on.spin_rad_s,
        end.spin_rad_s
    );
    assert!((on.scale - end.scale).abs() < 1e-9);
    assert!((on.phase_rad - on.reference_phase_rad).abs() < 1e-8);
    // The disturbed copy converges back (critically damped at 0.5 rad/s).
    assert!((off.scale - end.scale).abs() < initial_scale_error * 1e-6);
    assert!((off.phase_rad - off.reference_phase_rad).abs() < 1e-6);
    assert!((off.spin_rad_s - end.spin_rad_s).abs() < 1e-6);
}

#[test]
fn desired_velocity_and_tether_rate_are_the_derivatives_of_position_and_length() {
    let geometry = FormationGeometry {
        r0_m: 0.6,
        centre_m: [2.5, 1.5],
        body_heading_offset_rad: 0.3,
        tether_out_attach_m: [0.1, 0.2],
        tether_in_attach_m: [0.1, -0.2],
    };
    let p = momentum(1.0);
    let vs = structure();
    let target = |t: f64| -> Result<StructureTarget, ()> {
        Ok(StructureTarget::from_command(&p.sample(t), 0.6))
    };
    let mut state = VirtualStructure::state_on(&target(0.0).expect("target"), 0.4);
    let dt = 0.001;
    let mut t = 0.0;
    while t < 60.0 {
        state = vs.step(&state, t, dt, target).expect("step");
        t += dt;
    }
    let next = vs.step(&state, t, dt, target).expect("step");
    let prev_state = state;
    for slot in 0..3 {
        let (a, b) = (
            geometry.desired(&prev_state, slot),
            geometry.desired(&next, slot),
        );
        let mid_vx = (a.velocity_m_s[0] + b.velocity_m_s[0]) / 2.0;
        let mid_vy = (a.velocity_m_s[1] + b.velocity_m_s[1]) / 2.0;
        assert!(((b.position_m[0] - a.position_m[0]) / dt - mid_vx).abs() < 1e-6);
        assert!(((b.position_m[1] - a.position_m[1]) / dt - mid_vy).abs() < 1e-6);
        let mid_rate = (a.tether_rate_m_s + b.tether_rate_m_s) / 2.0;
        assert!(((b.tether_length_m - a.tether_length_m) / dt - mid_rate).abs() < 1e-6);
        assert!(
            ((b.heading_rad - a.heading_rad) / dt - (a.rate_rad_s + b.rate_rad_s) / 2.0).abs()
                < 1e-6
        );
        // Bodies 120 degrees apart about the centre, at d = lambda r0.
        let d = prev_state.scale * 0.6;
        let r = (a.position_m[0] - 2.5).hypot(a.position_m[1] - 1.5);
        assert!((r - d).abs() < 1e-12);
    }
    // With point attachments the tether is the triangle's side, sqrt(3) d.
    let point = FormationGeometry {
        tether_out_attach_m: [0.0, 0.0],
        tether_in_attach_m: [0.0, 0.0],
        ..geometry
    };
    let m = point.desired(&state, 2);
    assert!((m.tether_length_m - 3.0_f64.sqrt() * state.scale * 0.6).abs() < 1e-12);
}

#[test]
fn theta_of_eq_37_is_signed_and_its_rate_is_its_derivative() {
    use guidance::tracking::tangential_error;
    let centre = [2.5, 1.5];
    // Actual on +x at 1 m, desired 0.1 rad counter-clockwise of it at 1.2 m.
    let desired = [2.5 + 1.2 * 0.1_f64.cos(), 1.5 + 1.2 * 0.1_f64.sin()];
    let e = tangential_error(centre, [3.5, 1.5], [0.0, 0.0], desired, [0.0, 0.0]).expect("defined");
    assert!((e.theta_rad - 0.1).abs() < 1e-12);
    assert!((e.tangent[0]).abs() < 1e-12 && (e.tangent[1] - 1.0).abs() < 1e-12);
    assert!((e.radius_m - 1.0).abs() < 1e-12);
    // Desired clockwise of actual: negative.
    let below = [2.5 + 0.1_f64.cos(), 1.5 - 0.1_f64.sin()];
    let e = tangential_error(centre, [3.5, 1.5], [0.0, 0.0], below, [0.0, 0.0]).expect("defined");
    assert!((e.theta_rad + 0.1).abs() < 1e-12);
    // theta' against a finite difference, with both points moving.
    let state = |t: f64| {
        let a = [
            2.5 + (1.0 + 0.1 * t) * (0.3 * t).cos(),
            1.5 + (1.0 + 0.1 * t) * (0.3 * t).sin(),
        ];
        let d = [
            2.5 + 0.9 * (0.35 * t + 0.05).cos(),
            1.5 + 0.9 * (0.35 * t + 0.05).sin(),
        ];
        (a, d)
    };
    let vel = |f: &dyn Fn(f64) -> [f64; 2], t: f64| {
        let h = 1e-6;
        let (p, m) = (f(t + h), f(t - h));
        [(p[0] - m[0]) / (2.0 * h), (p[1] - m[1]) / (2.0 * h)]
    };
    let t = 2.0;
    let (a, d) = state(t);
    let va = vel(&|s| state(s).0, t);
    let vd = vel(&|s| state(s).1, t);
    let e = tangential_error(centre, a, va, d, vd).expect("defined");
    let theta = |s: f64| {
        let (a, d) = state(s);
        tangential_error(centre, a, [0.0; 2], d, [0.0; 2])
            .expect("defined")
            .theta_rad
    };
    assert!((e.theta_rate_rad_s - diff(theta, t)).abs() < 1e-6);
    assert!((e.theta_rate_rad_s - 0.05).abs() < 1e-6);
    // No angle at the centre.
    assert!(tangential_error(centre, centre, [0.0; 2], desired, [0.0; 2]).is_none());
}
