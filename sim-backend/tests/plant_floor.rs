//! Floor edges: the footprint stops at the wall, and each touch is counted once.

mod plant_support;

use plant_support::{MS, equal_delays, pulse, quiet};
use rig_api::Timestamp;
use sim_backend::plant::Plant;

/// Fire a pure-force pair every cycle for `cycles` cycles starting at the world's now.
fn push(world: &mut Plant, valves: &[usize], cycles: u64) {
    let start = world.now().as_nanos();
    for c in 0..cycles {
        let t = start + c * 60 * MS;
        world.advance_to(Timestamp(t));
        world.apply_valves(1, &pulse(c, t, valves, 60)).expect("ok");
    }
    world.advance_to(Timestamp(start + cycles * 60 * MS));
}

#[test]
fn a_touch_stops_the_body_at_the_wall_and_counts_once() {
    let mut l = quiet(0.45, 1.5, 0.0);
    equal_delays(&mut l);
    let half = l.rig.body.half_size_m;
    let mut world = Plant::new(&l).expect("world builds");
    // T3 and T4 push along -x. 0.15 m at 0.106 m/s^2 takes about 1.7 s; keep pushing for 4 s.
    push(&mut world, &[2, 3], 67);
    let t = world.truth(1).expect("sim");
    assert_eq!(t.x_m, half, "footprint rests against x = 0");
    assert_eq!(t.vx_m_s, 0.0, "inelastic: no velocity into the wall");
    assert!(t.in_contact);
    assert_eq!(
        world.stats(1).expect("sim").floor_contacts,
        1,
        "one touch, however long"
    );

    // Push away, drift clear, come back: a second touch.
    push(&mut world, &[0, 1], 10);
    world.advance_to(Timestamp(world.now().as_nanos() + 1000 * MS));
    assert!(!world.truth(1).expect("sim").in_contact);
    push(&mut world, &[2, 3], 60);
    assert_eq!(world.stats(1).expect("sim").floor_contacts, 2);
}

#[test]
fn a_rotated_footprint_reaches_further() {
    let mut l = quiet(2.5, 2.2, 45.0);
    equal_delays(&mut l);
    let reach = l.rig.body.half_size_m * std::f64::consts::SQRT_2;
    let width = l.rig.floor.width_y_m;
    let mut world = Plant::new(&l).expect("world builds");
    // At 45 degrees, +y in the floor is between body +x and body +y: fire T1+T2 (+x body) and
    // T5+T6 (+y body).
    push(&mut world, &[0, 1, 4, 5], 40);
    let t = world.truth(1).expect("sim");
    assert!(
        (t.y_m - (width - reach)).abs() < 1e-9,
        "corner touches y = width: {}",
        t.y_m
    );
    assert_eq!(t.vy_m_s, 0.0);
    assert_eq!(world.stats(1).expect("sim").floor_contacts, 1);
}

#[test]
fn tilt_holding_a_body_against_the_wall_is_one_contact() {
    let mut l = quiet(4.6, 1.5, 0.0);
    l.rig.plant.floor_tilt_mrad = [20.0, 0.0];
    let mut world = Plant::new(&l).expect("world builds");
    world.advance_to(Timestamp::from_secs_f64(30.0));
    let t = world.truth(1).expect("sim");
    assert_eq!(t.x_m, l.rig.floor.length_x_m - l.rig.body.half_size_m);
    assert_eq!(world.stats(1).expect("sim").floor_contacts, 1);
}
