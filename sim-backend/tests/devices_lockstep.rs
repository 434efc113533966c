//! The lockstep seam backends: the clock advances the shared world, the valve bank enforces
//! its deadman and refuses malformed schedules with the valves closed, dropping it closes
//! the valves, and the gyro and feed deliver what the plant's sensors produced.

mod plant_support;

use core::time::Duration;
use plant_support::{MS, pulse, quiet, station_keep};
use rig_api::{CycleClock, Gyro, PositionFeed, Timestamp, ValveBank, ValveError};
use sim_backend::devices::Lockstep;
use sim_backend::world::SimWorld;

fn lockstep() -> Lockstep {
    Lockstep::new(SimWorld::new(&quiet(2.5, 1.5, 0.0)).expect("world builds"))
}

#[test]
fn the_clock_advances_the_world_to_each_deadline_without_overrun() {
    let rig = lockstep();
    let mut clock = rig.clock();
    for k in 1..=50_u64 {
        let deadline = Timestamp(k * 60 * MS);
        let wake = clock.sleep_until(deadline);
        assert_eq!(wake.at, deadline);
        assert!(!wake.overrun);
        assert_eq!(clock.now(), deadline);
        assert_eq!(rig.world().expect("world free").now(), deadline);
    }
    let wake = clock.sleep_until(Timestamp(60 * MS));
    assert!(wake.overrun, "a deadline in the past is reported");
    assert_eq!(
        wake.at,
        Timestamp(50 * 60 * MS),
        "and time does not go back"
    );
}

#[test]
fn deadman_closes_the_bank_when_schedules_stop_and_records_it_once() {
    let rig = lockstep();
    let mut clock = rig.clock();
    let mut valves = rig.valves(1);
    let cycle_ns = 60 * MS;
    let deadman_cycles = 2;
    // Schedules every cycle: no trip.
    for c in 0..10_u64 {
        clock.sleep_until(Timestamp(c * cycle_ns));
        valves.apply(&pulse(c, c * cycle_ns, &[2], 60)).expect("ok");
    }
    clock.sleep_until(Timestamp(10 * cycle_ns));
    assert_eq!(
        rig.world()
            .expect("world free")
            .plant()
            .stats(1)
            .expect("sim")
            .deadman_trips,
        0
    );
    // The last schedule (cycle 9) closed its valve at its end by itself.
    assert_eq!(
        rig.world().expect("world free").plant().valve_levels(1),
        Some([false; 8])
    );

    // A schedule arriving exactly at the deadline still counts as in time.
    let last = 9 * cycle_ns;
    clock.sleep_until(Timestamp(last + deadman_cycles * cycle_ns));
    assert_eq!(
        rig.world()
            .expect("world free")
            .plant()
            .stats(1)
            .expect("sim")
            .deadman_trips,
        0
    );
    // One step later it trips, once.
    clock.sleep_until(Timestamp(last + deadman_cycles * cycle_ns + MS));
    assert_eq!(
        rig.world()
            .expect("world free")
            .plant()
            .stats(1)
            .expect("sim")
            .deadman_trips,
        1
    );
    clock.sleep_until(Timestamp(last + 20 * cycle_ns));
    assert_eq!(
        rig.world()
            .expect("world free")
            .plant()
            .stats(1)
            .expect("sim")
            .deadman_trips,
        1
    );
    assert_eq!(
        rig.world().expect("world free").plant().valve_levels(1),
        Some([false; 8])
    );
    assert_eq!(
        rig.world().expect("world free").plant().thrust_levels(1),
        Some([false; 8])
    );
}

#[test]
fn a_schedule_started_ahead_closes_at_its_own_end_and_the_deadman_follows() {
    let rig = lockstep();
    let mut clock = rig.clock();
    let mut valves = rig.valves(1);
    // Starts a whole cycle ahead and runs for a cycle: the pulse ends at start + on-time
    // whatever else happens, and the deadman then records the silence.
    valves.apply(&pulse(0, 60 * MS, &[0, 1], 60)).expect("ok");
    clock.sleep_until(Timestamp(90 * MS));
    assert!(
        rig.world()
            .expect("world free")
            .plant()
            .valve_levels(1)
            .expect("sim")[0]
    );
    clock.sleep_until(Timestamp(120 * MS));
    assert!(
        !rig.world()
            .expect("world free")
            .plant()
            .valve_levels(1)
            .expect("sim")[0]
    );
    clock.sleep_until(Timestamp(200 * MS));
    let w = rig.world().expect("world free");
    assert_eq!(w.plant().stats(1).expect("sim").deadman_trips, 1);
    assert!((w.plant().stats(1).expect("sim").valve_open_s - 0.120).abs() < 1e-12);
}

#[test]
fn malformed_schedules_are_refused_with_the_valves_closed() {
    let rig = lockstep();
    let mut clock = rig.clock();
    let mut valves = rig.valves(1);
    clock.sleep_until(Timestamp(120 * MS));
    valves.apply(&pulse(2, 120 * MS, &[5], 60)).expect("ok");
    clock.sleep_until(Timestamp(130 * MS));
    assert!(
        rig.world()
            .expect("world free")
            .plant()
            .valve_levels(1)
            .expect("sim")[5]
    );

    let mut too_long = pulse(3, 130 * MS, &[5], 0);
    too_long.on_time[5] = Duration::from_millis(61);
    assert!(matches!(
        valves.apply(&too_long),
        Err(ValveError::InvalidSchedule(_))
    ));
    assert_eq!(
        rig.world().expect("world free").plant().valve_levels(1),
        Some([false; 8]),
        "closed on refusal"
    );

    let past = pulse(4, 100 * MS, &[5], 10);
    assert!(matches!(
        valves.apply(&past),
        Err(ValveError::InvalidSchedule(_))
    ));
    let far = pulse(5, 400 * MS, &[5], 10);
    assert!(matches!(
        valves.apply(&far),
        Err(ValveError::InvalidSchedule(_))
    ));
    assert_eq!(
        rig.world()
            .expect("world free")
            .plant()
            .stats(1)
            .expect("sim")
            .rejected_schedules,
        3
    );
    assert_eq!(
        rig.world().expect("world free").plant().valve_levels(1),
        Some([false; 8])
    );

    let mut nobody = rig.valves(9);
    assert!(matches!(
        nobody.apply(&pulse(0, 130 * MS, &[0], 10)),
        Err(ValveError::Device(_))
    ));
}

#[test]
fn dropping_or_closing_the_bank_closes_every_valve() {
    let rig = lockstep();
    let mut clock = rig.clock();
    {
        let mut valves = rig.valves(1);
        valves.apply(&pulse(0, 0, &[0, 1, 2], 60)).expect("ok");
        clock.sleep_until(Timestamp(10 * MS));
        assert!(
            rig.world()
                .expect("world free")
                .plant()
                .valve_levels(1)
                .expect("sim")[0]
        );
    }
    assert_eq!(
        rig.world().expect("world free").plant().valve_levels(1),
        Some([false; 8]),
        "closed on drop"
    );

    let mut valves = rig.valves(1);
    clock.sleep_until(Timestamp(60 * MS));
    valves.apply(&pulse(1, 60 * MS, &[4], 60)).expect("ok");
    clock.sleep_until(Timestamp(70 * MS));
    valves.close_all("operator abort").expect("ok");
    assert_eq!(
        rig.world().expect("world free").plant().valve_levels(1),
        Some([false; 8])
    );
    // Closing disarms the deadman: a bank closed on purpose is not a deadman trip.
    clock.sleep_until(Timestamp(1000 * MS));
    assert_eq!(
        rig.world()
            .expect("world free")
            .plant()
            .stats(1)
            .expect("sim")
            .deadman_trips,
        0
    );
}

#[test]
fn gyro_and_feed_deliver_the_plant_sensors_through_the_seams() {
    let l = station_keep();
    let latency_ns = (l.rig.camera.latency_ms * 1e6).round() as u64;
    let rig = Lockstep::new(SimWorld::new(&l).expect("world builds"));
    let mut clock = rig.clock();
    let mut gyro = rig.gyro(1);
    let mut feed = rig.feed(1);
    let mut valves = rig.valves(1);
    let mut fixes = 0;
    let mut last_counter = 0;
    for c in 1..=500_u64 {
        let now = Timestamp(c * 60 * MS);
        clock.sleep_until(now);
        let g = gyro
            .latest()
            .expect("gyro up")
            .expect("a sample every cycle");
        assert_eq!(g.time, now, "100 Hz samples land on the 60 ms deadlines");
        assert_eq!(
            g.counter,
            last_counter + 6,
            "six samples per cycle, newest only"
        );
        last_counter = g.counter;
        assert!(gyro.latest().expect("gyro up").is_none());
        while let Some(fix) = feed.next_fix().expect("feed up") {
            assert_eq!(fix.simulator, 1);
            assert!(fix.capture_time.as_nanos() + latency_ns <= now.as_nanos());
            assert!(now.as_nanos() - fix.capture_time.as_nanos() < latency_ns + 60 * MS);
            fixes += 1;
        }
        valves.apply(&pulse(c, now.as_nanos(), &[], 0)).expect("ok");
    }
    // 30 s at 30 Hz with 1 % dropouts, less the frames still in flight.
    assert!((850..=900).contains(&fixes), "{fixes} fixes");
}
