//! Valve delays and gas accounting: thrust starts exactly the open delay after the commanded
//! open edge, stops exactly the close delay after the close edge, and the delivered impulse,
//! velocity change and gas mass follow.

mod plant_support;

use plant_support::{MS, pulse, quiet, station_keep};
use rig_api::Timestamp;
use sim_backend::plant::{Plant, STANDARD_GRAVITY_M_S2};

fn ms_to_ns(ms: f64) -> u64 {
    (ms * 1e6).round() as u64
}

#[test]
fn thrust_starts_and_stops_at_the_delayed_edges() {
    let l = quiet(2.5, 1.5, 0.0);
    let valve = 1;
    let th = &l.rig.thrusters[valve];
    let (od, cd) = (ms_to_ns(th.open_delay_ms), ms_to_ns(th.close_delay_ms));
    let start = 60 * MS;
    let on = 20 * MS;
    let mut world = Plant::new(&l).expect("world builds");
    world.advance_to(Timestamp(start));
    world
        .apply_valves(1, &pulse(1, start, &[valve], 20))
        .expect("accepted");
    assert!(
        world.valve_levels(1).expect("sim")[valve],
        "commanded open at once"
    );

    world.advance_to(Timestamp(start + od - 1));
    assert!(!world.thrust_levels(1).expect("sim")[valve]);
    assert_eq!(
        world.truth(1).expect("sim").vx_m_s,
        0.0,
        "no thrust before the open delay"
    );
    world.advance_to(Timestamp(start + od));
    assert!(world.thrust_levels(1).expect("sim")[valve]);
    assert_eq!(
        world.truth(1).expect("sim").vx_m_s,
        0.0,
        "thrust begins exactly now"
    );
    world.advance_to(Timestamp(start + od + MS));
    let v = world.truth(1).expect("sim").vx_m_s;
    let expected = th.thrust_n / l.rig.body.mass_kg * 1e-3;
    assert!(
        (v - expected).abs() < 1e-12,
        "1 ms of thrust gives {v}, expected {expected}"
    );

    world.advance_to(Timestamp(start + on));
    assert!(
        !world.valve_levels(1).expect("sim")[valve],
        "command closes on time"
    );
    assert!(
        world.thrust_levels(1).expect("sim")[valve],
        "thrust tails off"
    );
    world.advance_to(Timestamp(start + on + cd - 1));
    assert!(world.thrust_levels(1).expect("sim")[valve]);
    world.advance_to(Timestamp(start + on + cd));
    assert!(!world.thrust_levels(1).expect("sim")[valve]);
}

#[test]
fn pulse_impulse_velocity_and_gas_match_the_delayed_on_time() {
    let l = quiet(2.5, 1.5, 0.0);
    for valve in 0..l.rig.thrusters.len() {
        for on_ms in [8_u64, 13, 37, 60] {
            let th = &l.rig.thrusters[valve];
            let mut world = Plant::new(&l).expect("world builds");
            world
                .apply_valves(1, &pulse(0, 0, &[valve], on_ms))
                .expect("accepted");
            world.advance_to(Timestamp(200 * MS));
            let stats = *world.stats(1).expect("sim");
            let thrust_s = (on_ms as f64 + th.close_delay_ms - th.open_delay_ms) * 1e-3;
            let impulse = th.thrust_n * thrust_s;
            assert!(
                (stats.impulse_n_s - impulse).abs() < 1e-12,
                "{}: {on_ms} ms pulse gave {} N s, expected {impulse}",
                th.name,
                stats.impulse_n_s
            );
            assert!((stats.valve_open_s - on_ms as f64 * 1e-3).abs() < 1e-12);
            let g = stats.impulse_n_s / (l.rig.air.specific_impulse_s * STANDARD_GRAVITY_M_S2);
            assert!((stats.gas_kg - g).abs() < 1e-15);
            let t = world.truth(1).expect("sim");
            let dv = t.vx_m_s.hypot(t.vy_m_s);
            let want = impulse / l.rig.body.mass_kg;
            // A lone thruster also turns the body a fraction of a milliradian during the
            // pulse, so the speed falls short of impulse / mass by about the cosine of that.
            assert!(
                (dv - want).abs() < 1e-6 * want,
                "{}: dv {dv} vs {want}",
                th.name
            );
        }
    }
}

#[test]
fn with_equal_delays_the_impulse_is_thrust_times_on_time() {
    let mut l = quiet(2.5, 1.5, 0.0);
    for th in &mut l.rig.thrusters {
        th.open_delay_ms = 5.0;
        th.close_delay_ms = 5.0;
    }
    let mut world = Plant::new(&l).expect("world builds");
    world
        .apply_valves(1, &pulse(0, 0, &[4], 17))
        .expect("accepted");
    world.advance_to(Timestamp(100 * MS));
    let impulse = world.stats(1).expect("sim").impulse_n_s;
    assert!((impulse - l.rig.thrusters[4].thrust_n * 0.017).abs() < 1e-12);
}

#[test]
fn true_thrust_scale_changes_the_plant_not_the_command() {
    let l = station_keep();
    let scale = l.scenario.simulators[0]
        .true_thrust_scale
        .clone()
        .expect("station-keep sets true thrust scales");
    let mut world = Plant::new(&l).expect("world builds");
    world
        .apply_valves(1, &pulse(0, 0, &[6], 40))
        .expect("accepted");
    world.advance_to(Timestamp(120 * MS));
    let th = &l.rig.thrusters[6];
    let want = th.thrust_n * scale[6] * (40.0 + th.close_delay_ms - th.open_delay_ms) * 1e-3;
    let got = world.stats(1).expect("sim").impulse_n_s;
    assert!((got - want).abs() < 1e-12, "{got} vs {want}");
}

#[test]
fn consecutive_full_cycles_keep_the_valve_open_without_a_gap() {
    let l = quiet(2.5, 1.5, 0.0);
    let th = &l.rig.thrusters[0];
    let mut world = Plant::new(&l).expect("world builds");
    for cycle in 0..5_u64 {
        let start = cycle * 60 * MS;
        world.advance_to(Timestamp(start));
        world
            .apply_valves(1, &pulse(cycle, start, &[0], 60))
            .expect("ok");
    }
    world.advance_to(Timestamp(400 * MS));
    let thrust_s = 0.300 + (th.close_delay_ms - th.open_delay_ms) * 1e-3;
    let got = world.stats(1).expect("sim").impulse_n_s;
    assert!((got - th.thrust_n * thrust_s).abs() < 1e-12, "{got}");
    assert!((world.stats(1).expect("sim").valve_open_s - 0.300).abs() < 1e-12);
}
