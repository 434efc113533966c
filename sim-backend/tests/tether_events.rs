//! Releasing and absorbing masses at the reel conserve linear and angular momentum (SPEC
//! Eq. 8-10), paying out and reeling in follow the reel, and a run is bit-for-bit repeatable.

mod tether_support;

use sim_backend::tether::{BodyKinematics, TetherSet, single_tether};
use tether_support::{Body, DT_S, kinematics, model, spinning_triangle, triangle_span};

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
