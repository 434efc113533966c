//! Releasing and absorbing masses at the reel conserve linear and angular momentum (SPEC
//! Eq. 8-10), paying out and reeling in follow the reel, and a run is bit-for-bit repeatable.

mod tether_support;

use sim_backend::tether::{BodyKinematics, TetherSet, single_tether};
use tether_support::{
    Body, DT_S, kinematics, model, point_model, spinning_triangle, triangle_span,
};

/// Linear and angular momentum (about the floor origin) of two bodies, the masses in the air
/// and `on_reel` masses riding on the reel at the reel exit.
fn momentum(
    far: &Body,
    reel: &Body,
    line: &sim_backend::tether::Tether,
    on_reel: f64,
    exit: ([f64; 2], [f64; 2]),
) -> ([f64; 2], f64) {
    let (p_line, h_line) = line.momentum();
    let m = line.mass_kg() * on_reel;
    let (x, v) = exit;
    let p = [
        far.momentum()[0] + reel.momentum()[0] + p_line[0] + m * v[0],
        far.momentum()[1] + reel.momentum()[1] + p_line[1] + m * v[1],
    ];
    let h =
        far.angular_momentum() + reel.angular_momentum() + h_line + m * (x[0] * v[1] - x[1] * v[0]);
    (p, h)
}

#[test]
fn releases_and_absorbs_conserve_linear_and_angular_momentum() {
    let m = model();
    // Two bodies drifting and turning, the line between them taut and swinging.
    let mut far = Body::new(
        42.0,
        2.3,
        BodyKinematics {
            position_m: [1.0, 1.0],
            velocity_m_s: [0.05, -0.02],
            heading_rad: 0.3,
            rate_rad_s: 0.4,
        },
    );
    let mut reel = Body::new(
        42.0,
        2.3,
        BodyKinematics {
            position_m: [2.6, 1.4],
            velocity_m_s: [-0.03, 0.11],
            heading_rad: 2.9,
            rate_rad_s: -0.25,
        },
    );
    let mut line = single_tether(&m, &far.state, &reel.state, 1.2).expect("builds");
    // Let the masses pick up a motion of their own first.
    for _ in 0..300 {
        let [on_far, on_reel] = line
            .step(DT_S, &far.state, &reel.state, 0.0)
            .expect("steps");
        far.advance(&on_far, DT_S);
        reel.advance(&on_reel, DT_S);
    }
    for (change_m, releasing) in [(0.35, true), (-0.3, false), (0.005, false)] {
        let before_masses = line.tether().readout().masses;
        let exit = reel.point(m.out_attach_m);
        let length = line.tether().deployed_length_m() + change_m;
        // Count the masses that will change hands as riding on the reel on the side where
        // they are not in the air.
        let (p0, h0) = if releasing {
            let expected = (change_m / m.element_length_m).round();
            momentum(&far, &reel, line.tether(), expected, exit)
        } else {
            momentum(&far, &reel, line.tether(), 0.0, exit)
        };
        let kick = line
            .set_deployed_length(length, &far.state, &reel.state)
            .expect("sets");
        reel.kick(&kick);
        let after_masses = line.tether().readout().masses;
        let moved = after_masses as f64 - before_masses as f64;
        let (p1, h1) = if releasing {
            assert!(moved > 0.0, "paying out 0.35 m released no mass");
            assert_eq!(moved, (change_m / m.element_length_m).round());
            momentum(&far, &reel, line.tether(), 0.0, exit)
        } else {
            momentum(&far, &reel, line.tether(), -moved, exit)
        };
        if change_m.abs() < m.element_length_m * 0.5 {
            assert_eq!(moved, 0.0, "a small change inside the band moves no mass");
        } else if !releasing {
            assert!(moved < 0.0, "reeling in 0.3 m absorbed no mass");
        }
        // What the reel body is kicked by is of the order of a mass's momentum: tiny, but
        // it must balance exactly.
        let scale = 42.0 * 0.1;
        for axis in 0..2 {
            assert!(
                (p1[axis] - p0[axis]).abs() < 1e-12 * scale,
                "linear momentum {axis} changed by {} N s",
                p1[axis] - p0[axis]
            );
        }
        assert!(
            (h1 - h0).abs() < 1e-12 * scale * 3.0,
            "angular momentum changed by {} N m s",
            h1 - h0
        );
        assert!((line.tether().deployed_length_m() - length).abs() < 1e-9);
    }
}

/// The events as the plant meets them, inside `step()`: a slack line between two bodies
/// drifting together reels in and then pays out. A slack line exerts no force, so over each
/// step the bodies and the masses in the air change their momentum only by the masses that
/// leave or join the reel, each riding at the reel exit's velocity there. (Turning bodies
/// whip the slack line taut now and then, and the integrator's end pull is not exactly the
/// pull its end mass felt in such a step; this keeps to the events.)
#[test]
fn paying_out_and_reeling_in_through_step_conserves_momentum() {
    let m = point_model();
    let mut far = Body::new(
        42.0,
        2.3,
        BodyKinematics {
            position_m: [1.0, 1.0],
            velocity_m_s: [0.05, -0.02],
            heading_rad: 0.3,
            rate_rad_s: 0.0,
        },
    );
    let mut reel = Body::new(
        42.0,
        2.3,
        BodyKinematics {
            position_m: [1.1, 1.05],
            velocity_m_s: [0.05, -0.02],
            heading_rad: 2.9,
            rate_rad_s: 0.0,
        },
    );
    // 3 m of line bunched between bodies 0.11 m apart: its masses sit 2.4 mm apart, so the
    // reel element stays slack through every absorb as well.
    let mut line = single_tether(&m, &far.state, &reel.state, 3.0).expect("builds");
    let element_mass = line.tether().mass_kg();
    // The bodies and the masses in the air; what rides on the reel is accounted per step.
    let total = |far: &Body, reel: &Body, line: &sim_backend::tether::Tether| {
        momentum(far, reel, line, 0.0, ([0.0; 2], [0.0; 2]))
    };
    let (mut released, mut absorbed) = (0u64, 0u64);
    let (mut worst_p, mut worst_h): (f64, f64) = (0.0, 0.0);
    let (mut linearised, mut pulling, mut event_steps) = (0u64, 0u64, 0u64);
    for i in 0..1400u32 {
        // In at 0.3 m/s for 0.7 s, then out at the same rate. (The other order would have
        // the reel snatch back the masses it has just let fly, snapping the line taut.)
        let rate = if i < 700 { -0.3 } else { 0.3 };
        let before = line.tether().readout();
        let (p0, h0) = total(&far, &reel, line.tether());
        // The tether carries the bodies on at their rates to the end of the step, where it
        // hands masses over at the reel exit.
        let (exit, exit_v) = reel.state.coasted(DT_S).point(m.out_attach_m);
        let [on_far, on_reel] = line
            .step(DT_S, &far.state, &reel.state, rate)
            .expect("steps");
        let pulled = [&on_far, &on_reel]
            .iter()
            .any(|l| l.force_n != [0.0, 0.0] || l.torque_nm != 0.0);
        far.advance(&on_far, DT_S);
        reel.advance(&on_reel, DT_S);
        let after = line.tether().readout();
        let (p1, h1) = total(&far, &reel, line.tether());
        if after.unconverged_steps != before.unconverged_steps {
            linearised += 1;
            continue;
        }
        // An element that snaps taut and slack again within the step exchanges momentum
        // with a body through the integrator's end pull, which is not exact (see below).
        let all_slack = |r: &sim_backend::tether::TetherReadout| r.slack_elements == r.masses + 1;
        if pulled || !(all_slack(&before) && all_slack(&after)) {
            pulling += 1;
            continue;
        }
        let handed =
            (after.releases - before.releases) as f64 - (after.absorbs - before.absorbs) as f64;
        released += after.releases - before.releases;
        absorbed += after.absorbs - before.absorbs;
        let dm = element_mass * handed;
        if after.releases + after.absorbs != before.releases + before.absorbs {
            event_steps += 1;
        }
        for axis in 0..2 {
            worst_p = worst_p.max((p1[axis] - p0[axis] - dm * exit_v[axis]).abs());
        }
        let h_exit = dm * (exit[0] * exit_v[1] - exit[1] * exit_v[0]);
        worst_h = worst_h.max((h1 - h0 - h_exit).abs());
    }
    // Steps whose Newton iteration did not converge (a slack element snapping taut within
    // the step) are taken linearised, and those do not hand the bodies what the end masses
    // felt (docs/tether-model.md); they are left out above, and must stay rare. The floor
    // deployments have none.
    assert!(
        linearised + pulling < 700,
        "{linearised} of 1400 steps taken linearised, {pulling} pulled on a body"
    );
    assert!(
        event_steps >= 4,
        "only {event_steps} slack steps handed masses over"
    );
    assert!(
        released >= 2 && absorbed >= 2,
        "{released} released, {absorbed} absorbed"
    );
    // One mass carries about 1e-5 N s at these speeds; a handed-over mass whose momentum
    // went unaccounted would show at that size.
    assert!(
        worst_p < 1e-12,
        "linear momentum off by {worst_p} N s in a step"
    );
    // The bodies take their event impulses spread over the step, so their lever arm moves
    // by v dt within it: 1e-4 m x 1e-5 N s.
    assert!(
        worst_h < 1e-8,
        "angular momentum off by {worst_h} N m s in a step"
    );
}

/// A spinning triangle paying out and reeling in on a sinusoid: every load and read-out.
fn spin_and_pay_out(seconds: f64) -> (Vec<u64>, [u64; 3], [usize; 3]) {
    let m = model();
    let mut bodies = spinning_triangle([2.5, 1.5], 0.7, 0.35, 42.0, 2.3);
    // About 1.7 N, the equilibrium tension at this spin.
    let length = triangle_span(&m, &bodies) / (1.0 + 1.7 / m.axial_stiffness_n());
    let mut set = TetherSet::new(&m, &kinematics(&bodies), [length; 3]).expect("builds");
    let mut bits = Vec::new();
    let steps = (seconds / DT_S).round() as usize;
    for i in 0..steps {
        let t = i as f64 * DT_S;
        // Out 0.32 m by 2 pi s, back in by 4 pi s.
        let rate = 0.08 * (0.5 * t).sin();
        let loads = set
            .step(DT_S, &kinematics(&bodies), [rate, rate * 0.9, rate * 1.1])
            .expect("steps");
        for (b, l) in bodies.iter_mut().zip(&loads) {
            b.advance(l, DT_S);
            bits.extend([
                l.force_n[0].to_bits(),
                l.force_n[1].to_bits(),
                l.torque_nm.to_bits(),
                l.impulse_n_s[0].to_bits(),
                l.angular_impulse_nms.to_bits(),
            ]);
        }
    }
    let events = std::array::from_fn(|j| {
        let r = set.readout(j).expect("tether");
        r.releases + r.absorbs
    });
    let masses = std::array::from_fn(|j| set.readout(j).expect("tether").masses);
    (bits, events, masses)
}

#[test]
fn paying_out_and_reeling_in_while_spinning_is_repeatable_bit_for_bit() {
    let (a, events, masses) = spin_and_pay_out(12.0);
    let (b, _, _) = spin_and_pay_out(12.0);
    assert!(a == b, "two runs differ");
    // The sinusoid pays out about 0.3 m (four masses) and takes most of it back.
    for j in 0..3 {
        assert!(events[j] >= 6, "tether {j}: only {} events", events[j]);
        assert!(masses[j] > 0);
    }
}

#[test]
fn the_deployed_length_follows_the_reel() {
    let m = model();
    let bodies = spinning_triangle([2.5, 1.5], 0.7, 0.0, 42.0, 2.3);
    let mut set = TetherSet::new(&m, &kinematics(&bodies), [0.6; 3]).expect("builds");
    let start: [f64; 3] =
        std::array::from_fn(|j| set.readout(j).expect("tether").deployed_length_m);
    let rates = [0.1, -0.05, 0.0];
    for _ in 0..2000 {
        set.step(DT_S, &kinematics(&bodies), rates).expect("steps");
    }
    for j in 0..3 {
        let r = set.readout(j).expect("tether");
        let expected = start[j] + rates[j] * 2.0;
        assert!(
            (r.deployed_length_m - expected).abs() < 1e-9,
            "tether {j}: {} m, reel paid out to {expected} m",
            r.deployed_length_m
        );
        let per_mass = m.element_length_m;
        let rest = r.deployed_length_m - r.masses as f64 * per_mass;
        assert!(
            rest >= m.absorb_below_fraction * per_mass
                && rest <= m.release_above_fraction * per_mass,
            "tether {j}: reel element {rest} m outside its band"
        );
        assert_eq!(r.rate_m_s, rates[j]);
    }
    assert!(set.readout(3).is_none());
    assert!(
        set.set_deployed_length(3, 1.0, &kinematics(&bodies))
            .is_err()
    );
}
