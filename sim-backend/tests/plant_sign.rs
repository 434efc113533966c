//! The sign test: each thruster fired alone must push and turn the body the way the rig's
//! configured geometry says. The expected signs are computed here from the configuration's
//! raw position and direction, independently of the plant's own bookkeeping, so a thruster
//! whose direction or position is flipped anywhere in the chain fails.

mod plant_support;

use plant_support::{MS, pulse, quiet};
use sim_backend::plant::Plant;

/// Expected floor-frame force direction and torque sign of thruster `i` at `heading_rad`.
fn expected(l: &testbed_config::LoadedScenario, i: usize, heading_rad: f64) -> ([f64; 2], f64) {
    let th = &l.rig.thrusters[i];
    let [dx, dy] = th.direction;
    let n = dx.hypot(dy);
    let (dx, dy) = (dx / n, dy / n);
    let (s, c) = heading_rad.sin_cos();
    let floor = [c * dx - s * dy, s * dx + c * dy];
    // z component of r x F in the body frame (the same in the floor frame).
    let [px, py] = th.position_m;
    (floor, px * dy - py * dx)
}

fn sign_check(heading_deg: f64) {
    let l = quiet(2.5, 1.5, heading_deg);
    let cycle_ms = u64::from(l.rig.timing.control_cycle_ms);
    let heading_rad = heading_deg.to_radians();
    for i in 0..l.rig.thrusters.len() {
        let th = &l.rig.thrusters[i];
        let mut world = Plant::new(&l).expect("world builds");
        world
            .apply_valves(1, &pulse(0, 0, &[i], cycle_ms))
            .expect("schedule accepted");
        // Mid-pulse, after the open delay: the instantaneous force and torque.
        world.advance_to(rig_api::Timestamp(30 * MS));
        let t = world.truth(1).expect("simulator 1");
        let (dir, lever) = expected(&l, i, heading_rad);
        let force = [t.force_x_n, t.force_y_n];
        for axis in 0..2 {
            let want = dir[axis] * th.thrust_n;
            assert!(
                (force[axis] - want).abs() < 1e-3 * th.thrust_n,
                "{} at {heading_deg} deg: force[{axis}] = {} N, geometry says {want} N",
                th.name,
                force[axis]
            );
        }
        let want_torque = lever * th.thrust_n;
        assert!(
            want_torque.abs() > 0.1,
            "{} has no lever arm in the rig file; the test needs one",
            th.name
        );
        assert_eq!(
            t.torque_nm.signum(),
            want_torque.signum(),
            "{} at {heading_deg} deg: torque {} N m has the wrong sign (r x F = {want_torque})",
            th.name,
            t.torque_nm
        );
        assert!((t.torque_nm - want_torque).abs() < 1e-9);

        // After the pulse: the velocity and spin it left behind point the same way.
        world.advance_to(rig_api::Timestamp(2 * cycle_ms * MS));
        let t = world.truth(1).expect("simulator 1");
        let v = [t.vx_m_s, t.vy_m_s];
        let speed = v[0].hypot(v[1]);
        let along = (v[0] * dir[0] + v[1] * dir[1]) / speed;
        assert!(
            along > 0.999_99,
            "{} at {heading_deg} deg: velocity {v:?} is not along the thrust {dir:?}",
            th.name
        );
        assert_eq!(t.rate_rad_s.signum(), want_torque.signum(), "{}", th.name);
        // Displacement follows velocity.
        let moved = [t.x_m - 2.5, t.y_m - 1.5];
        assert!(moved[0] * dir[0] + moved[1] * dir[1] > 0.0, "{}", th.name);
    }
}

#[test]
fn each_thruster_alone_pushes_and_turns_as_configured_at_heading_zero() {
    sign_check(0.0);
}

#[test]
fn each_thruster_alone_pushes_and_turns_as_configured_at_other_headings() {
    for heading_deg in [37.0, 90.0, -150.0] {
        sign_check(heading_deg);
    }
}

#[test]
fn opposed_pairs_give_pure_forces_and_pure_torques() {
    let l = quiet(2.5, 1.5, 0.0);
    // Pairs from the rig's own description: force pairs share a direction, torque pairs
    // share a torque sign and cancel their forces.
    let n = l.rig.thrusters.len();
    let mut force_pairs = 0;
    let mut torque_pairs = 0;
    for a in 0..n {
        for b in a + 1..n {
            let (da, la) = expected(&l, a, 0.0);
            let (db, lb) = expected(&l, b, 0.0);
            let same_dir = (da[0] - db[0]).abs() < 1e-12 && (da[1] - db[1]).abs() < 1e-12;
            let opposite = (da[0] + db[0]).abs() < 1e-12 && (da[1] + db[1]).abs() < 1e-12;
            let force_pair = same_dir && (la + lb).abs() < 1e-12;
            let torque_pair = opposite && (la - lb).abs() < 1e-12;
            if !force_pair && !torque_pair {
                continue;
            }
            let mut world = Plant::new(&l).expect("world builds");
            world
                .apply_valves(1, &pulse(0, 0, &[a, b], 60))
                .expect("ok");
            world.advance_to(rig_api::Timestamp(30 * MS));
            let t = world.truth(1).expect("simulator 1");
            if same_dir {
                force_pairs += 1;
                assert!(t.torque_nm.abs() < 1e-12, "pair {a},{b} leaks torque");
                assert!(t.force_x_n.hypot(t.force_y_n) > 4.0);
            } else {
                torque_pairs += 1;
                assert!(
                    t.force_x_n.hypot(t.force_y_n) < 1e-12,
                    "pair {a},{b} leaks force"
                );
                assert!((t.torque_nm - 2.0 * la * l.rig.thrusters[a].thrust_n).abs() < 1e-12);
            }
        }
    }
    assert_eq!(force_pairs, 4, "the rig gives +-x and +-y pure forces");
    assert_eq!(torque_pairs, 4, "the rig gives pure torques");
}
