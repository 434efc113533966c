//! Determinism: the same seed gives bit-identical sample streams; a different seed does not;
//! adding a simulator leaves the others' streams alone.

mod plant_support;

use plant_support::{MS, pulse, station_keep};
use rig_api::Timestamp;
use sim_backend::plant::Plant;

/// Run 20 s with a fixed valve pattern and record every sample and the final truth as bits.
fn record(l: &testbed_config::LoadedScenario, simulator: u8) -> Vec<u64> {
    let mut world = Plant::new(l).expect("world builds");
    let mut out = Vec::new();
    for cycle in 0..333_u64 {
        let t = cycle * 60 * MS;
        world.advance_to(Timestamp(t));
        for id in world.simulator_ids().collect::<Vec<_>>() {
            let valves = [(cycle % 8) as usize, ((cycle * 3 + 1) % 8) as usize];
            let on = 8 + (cycle * 7) % 50;
            world
                .apply_valves(id, &pulse(cycle, t, &valves, on))
                .expect("ok");
        }
        if let Some(g) = world.take_gyro(simulator) {
            out.extend([g.time.as_nanos(), u64::from(g.counter)]);
            out.extend([g.rate_rad_s.to_bits(), g.heading_rad.to_bits()]);
        }
        while let Some(f) = world.take_fix(simulator) {
            out.push(f.capture_time.as_nanos());
            out.extend([f.x_m, f.y_m, f.heading_rad].map(f64::to_bits));
        }
    }
    let t = world.truth(simulator).expect("sim");
    out.extend(
        [
            t.x_m,
            t.y_m,
            t.heading_rad,
            t.vx_m_s,
            t.vy_m_s,
            t.rate_rad_s,
        ]
        .map(f64::to_bits),
    );
    let s = world.stats(simulator).expect("sim");
    out.extend([s.impulse_n_s, s.valve_open_s, s.gas_kg].map(f64::to_bits));
    out
}

#[test]
fn same_seed_gives_bit_identical_streams() {
    let l = station_keep();
    let a = record(&l, 1);
    let b = record(&l, 1);
    assert!(a.len() > 1000);
    assert_eq!(a, b);
}

#[test]
fn another_seed_gives_other_noise() {
    let l = station_keep();
    let mut other = l.clone();
    other.scenario.seed = l.scenario.seed + 1;
    assert_ne!(record(&l, 1), record(&other, 1));
}

#[test]
fn adding_a_simulator_does_not_shift_the_first_ones_streams() {
    let l = station_keep();
    let mut two = l.clone();
    let mut second = two.scenario.simulators[0].clone();
    second.id = 2;
    second.initial.y_m = 0.6;
    two.scenario.simulators.push(second);
    assert_eq!(record(&l, 1), record(&two, 1));
    assert_ne!(record(&two, 1), record(&two, 2));
}
