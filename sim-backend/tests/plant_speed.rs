//! The plant must leave room for the flight software in a 1000x-real-time lockstep run: the
//! 120 s station-keep, 120 000 steps of 1 ms with valves switching every cycle.

mod plant_support;

use plant_support::{MS, pulse, station_keep};
use rig_api::Timestamp;
use sim_backend::plant::SimWorld;
use std::time::Instant;

#[test]
fn two_minutes_of_plant_run_far_faster_than_real_time() {
    let l = station_keep();
    let mut world = SimWorld::new(&l).expect("world builds");
    let began = Instant::now();
    for cycle in 0..2000_u64 {
        let t = cycle * 60 * MS;
        world.advance_to(Timestamp(t));
        let valves = [(cycle % 8) as usize, ((cycle + 3) % 8) as usize];
        world
            .apply_valves(1, &pulse(cycle, t, &valves, 10 + cycle % 40))
            .expect("ok");
        let _ = world.take_gyro(1);
        while world.take_fix(1).is_some() {}
    }
    world.advance_to(Timestamp(120_000 * MS));
    let took = began.elapsed();
    println!("120 s of plant in {took:?}");
    // Well under the 120 ms a 1000x run allows for everything; generous for a shared machine.
    assert!(took.as_secs_f64() < 0.1, "120 s of plant took {took:?}");
    assert_eq!(world.now(), Timestamp(120_000 * MS));
}
