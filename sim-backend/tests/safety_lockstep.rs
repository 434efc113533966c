//! The safety state machine flown in lockstep against the simulated plant (docs/safety.md):
//! a body driven toward a wall brakes and comes to rest short of it, or with a stale
//! estimate closes its valves instead; a single simulator re-armed after a cleared SafeHold
//! slews back onto its reference without saturating its thrusters.

use firmware_host::reference::ReferenceTrajectory;
use firmware_host::safety::{Command, Mode, SafeReason};
use firmware_host::{CycleTelemetry, FlightLoop, FlightSoftware};
use rig_api::planar::wrap_angle;
use rig_api::{FeedError, PoseFix, PositionFeed, Timestamp};
use sim_backend::devices::{Lockstep, SimClock, SimFeed, SimGyro, SimValves};
use sim_backend::world::SimWorld;
use std::path::Path;
use testbed_config::LoadedScenario;

/// The feed, silent from `cut_at` on (the estimate goes stale).
struct CutFeed {
    inner: SimFeed,
    clock: SimClock,
    cut_at: Option<Timestamp>,
}

impl PositionFeed for CutFeed {
    fn next_fix(&mut self) -> Result<Option<PoseFix>, FeedError> {
        let fix = self.inner.next_fix()?;
        let now = rig_api::CycleClock::now(&self.clock);
        Ok(fix.filter(|_| self.cut_at.is_none_or(|t| now < t)))
    }
}

type Loop = FlightLoop<SimClock, SimValves, SimGyro, CutFeed>;

fn station_keep() -> LoadedScenario {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/station-keep.toml");
    testbed_config::load_scenario(&path).expect("scenario loads")
}

/// One simulator on `reference`, from the scenario's initial pose, with the feed cut at
/// `cut_at`.
fn flight(
    loaded: &LoadedScenario,
    reference: ReferenceTrajectory,
    cut_at: Option<Timestamp>,
) -> (Lockstep, Loop) {
    let lockstep = Lockstep::new(SimWorld::new(loaded).expect("world builds"));
    let fsw = FlightSoftware::new(&loaded.rig, &loaded.gains, 1, reference).expect("fsw");
    let feed = CutFeed {
        inner: lockstep.feed(1),
        clock: lockstep.clock(),
        cut_at,
    };
    let l = FlightLoop::new(
        lockstep.clock(),
        lockstep.valves(1),
        lockstep.gyro(1),
        feed,
        fsw,
    );
    (lockstep, l)
}

fn truth(lockstep: &Lockstep) -> sim_backend::plant::BodyTruth {
    lockstep
        .world()
        .expect("world free")
        .plant()
        .truth(1)
        .expect("simulator 1")
}

fn contacts(lockstep: &Lockstep) -> u32 {
    lockstep
        .world()
        .expect("world free")
        .plant()
        .stats(1)
        .expect("simulator 1")
        .floor_contacts
}

/// `wall-approach`: a drive toward the +x wall at 0.2 m/s with nothing but the safety
/// monitor to stop it.
fn wall_approach() -> LoadedScenario {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/wall-approach.toml");
    testbed_config::load_scenario(&path).expect("scenario loads")
}

fn toward_the_wall(loaded: &LoadedScenario) -> ReferenceTrajectory {
    let sim = &loaded.scenario.simulators[0];
    ReferenceTrajectory::from_config(&sim.reference, &sim.initial)
}

struct WallRun {
    braking_at: Option<(f64, f64)>,
    stopped: CycleTelemetry,
    x_at_rest_m: f64,
    /// True speed when SafeHold began, m/s.
    speed_at_stop_m_s: f64,
    /// True speed 3 s later (the floor's tilt moves a free body), m/s.
    speed_later_m_s: f64,
    valve_cycles_after_stop: usize,
    contacts: u32,
}

fn drive_into_the_wall(loaded: &LoadedScenario, cut_at_s: Option<f64>) -> WallRun {
    let (lockstep, mut l) = flight(
        loaded,
        toward_the_wall(loaded),
        cut_at_s.map(Timestamp::from_secs_f64),
    );
    let mut braking_at = None;
    let mut stopped: Option<CycleTelemetry> = None;
    let mut valve_cycles_after_stop = 0;
    let mut speed_at_stop = f64::NAN;
    for _ in 0..(60.0 / 0.06) as usize {
        let t = l.step().clone();
        if t.mode == Mode::Braking && braking_at.is_none() {
            let v = truth(&lockstep).kinematics();
            braking_at = Some((t.time_s, v.velocity_m_s[0].hypot(v.velocity_m_s[1])));
        }
        if let Some(s) = &stopped {
            if t.valves.on_time.iter().any(|d| !d.is_zero()) {
                valve_cycles_after_stop += 1;
            }
            if t.time_s > s.time_s + 3.0 {
                break;
            }
        } else if t.mode.is_stopped() {
            let v = truth(&lockstep).kinematics().velocity_m_s;
            speed_at_stop = v[0].hypot(v[1]);
            stopped = Some(t);
        }
    }
    let stopped = stopped.expect("the run stopped");
    let body = truth(&lockstep).kinematics();
    WallRun {
        braking_at,
        stopped,
        x_at_rest_m: body.position_m[0],
        speed_at_stop_m_s: speed_at_stop,
        speed_later_m_s: body.velocity_m_s[0].hypot(body.velocity_m_s[1]),
        valve_cycles_after_stop,
        contacts: contacts(&lockstep),
    }
}

#[test]
fn a_body_driven_toward_a_wall_brakes_and_rests_short_of_it() {
    let loaded = wall_approach();
    let run = drive_into_the_wall(&loaded, None);
    let (t_brake, v_brake) = run.braking_at.expect("braking began");
    println!(
        "braking at {t_brake:.2} s at {v_brake:.3} m/s; SafeHold at {:.2} s at {:.4} m/s; 3 s \
         later x = {:.3} m, {:.4} m/s",
        run.stopped.time_s, run.speed_at_stop_m_s, run.x_at_rest_m, run.speed_later_m_s
    );
    assert!(
        (0.19..0.21).contains(&v_brake),
        "driven at about 0.2 m/s: {v_brake}"
    );
    assert_eq!(run.stopped.mode, Mode::SafeHold);
    assert_eq!(run.stopped.safe_reason, Some(SafeReason::NearFloorEdge));
    let wall_x = loaded.rig.floor.length_x_m - loaded.rig.body.half_size_m;
    assert!(
        run.x_at_rest_m < wall_x - 0.05,
        "rests short of the wall: x = {} m, body touches at {} m",
        run.x_at_rest_m,
        wall_x
    );
    assert!(
        run.speed_at_stop_m_s < 0.01,
        "at rest when the valves close"
    );
    assert_eq!(run.contacts, 0, "no floor contact");
    assert_eq!(run.valve_cycles_after_stop, 0, "valves closed in SafeHold");
}

#[test]
fn a_body_without_a_fresh_fix_closes_its_valves_instead_of_braking() {
    let mut loaded = wall_approach();
    let healthy = drive_into_the_wall(&loaded, None);
    let (t_brake, _) = healthy.braking_at.expect("braking began");
    // Fixes stop 0.2 s before the contact is predicted; with the fix timeout stretched, the
    // newest fix is then older than safety.brake_fix_age_ms but not yet stale, so the
    // braking check itself must refuse to brake on it.
    loaded.rig.safety.fix_timeout_ms = 1000.0;
    let run = drive_into_the_wall(&loaded, Some(t_brake - 0.2));
    println!(
        "stopped at {:.2} s ({:?}) instead of braking at {t_brake:.2} s",
        run.stopped.time_s, run.stopped.safe_reason
    );
    assert!(run.braking_at.is_none(), "no braking on a stale estimate");
    assert_eq!(run.stopped.mode, Mode::SafeHold);
    assert_eq!(run.stopped.safe_reason, Some(SafeReason::NearFloorEdge));
    assert!(
        run.stopped.time_s < t_brake - 0.2 + 1.0,
        "stopped at the predicted contact, before the fix timeout"
    );
    assert_eq!(run.valve_cycles_after_stop, 0, "valves closed");
}

#[test]
fn a_re_armed_simulator_slews_back_from_where_it_is_without_saturating() {
    let loaded = station_keep();
    let target = loaded.scenario.simulators[0]
        .reference
        .final_pose()
        .expect("a hold");
    let reference = ReferenceTrajectory::from_config(
        &loaded.scenario.simulators[0].reference,
        &loaded.scenario.simulators[0].initial,
    );
    let (lockstep, mut l) = flight(&loaded, reference, None);
    while l.step().time_s < 20.0 {}
    assert_eq!(l.flight_software().mode(), Mode::Running);
    assert_eq!(l.flight_software_mut().command(Command::Hold), Ok(()));
    // Held, the body is pushed 2 cm and turned 3 degrees off, and left drifting at 1 cm/s.
    let turn_rad_s = 3f64.to_radians() / 2.0;
    {
        let mut world = lockstep.world_mut().expect("world free");
        assert!(world.plant_mut().set_body_motion(1, 0.01, 0.0, turn_rad_s));
    }
    while l.step().time_s < 22.0 {}
    {
        let mut world = lockstep.world_mut().expect("world free");
        let v = world.plant().truth(1).expect("sim").kinematics();
        assert!(
            world
                .plant_mut()
                .set_body_motion(1, 0.01, v.velocity_m_s[1], 0.0)
        );
    }
    assert_eq!(l.flight_software().mode(), Mode::SafeHold);
    let off = truth(&lockstep).kinematics();
    let off_m = (off.position_m[0] - target.x_m).hypot(off.position_m[1] - target.y_m);
    let off_rad = wrap_angle(off.heading_rad - target.heading_deg.to_radians()).abs();
    println!(
        "re-armed {:.1} mm and {:.2} deg off, drifting {:.1} mm/s",
        off_m * 1e3,
        off_rad.to_degrees(),
        off.velocity_m_s[0].hypot(off.velocity_m_s[1]) * 1e3
    );
    assert!((0.015..0.03).contains(&off_m), "about 2 cm off: {off_m}");
    assert!(
        (2.5..3.5).contains(&off_rad.to_degrees()),
        "about 3 degrees off"
    );

    let fsw = l.flight_software_mut();
    // The hold kept what the first run integrated; the re-arm starts from nothing.
    let (position_i, attitude_i) = fsw.control_integrals();
    println!("integrals held: {position_i:?} N, {attitude_i:e} N m");
    assert!(
        position_i.iter().any(|v| v.abs() > 1e-4) || attitude_i.abs() > 1e-6,
        "the first run left an integral to forget"
    );
    assert_eq!(fsw.command(Command::Arm), Ok(()));
    assert_eq!(
        fsw.control_integrals(),
        ([0.0; 2], 0.0),
        "re-armed from zero"
    );
    let now = Timestamp::from_secs_f64(22.0);
    assert_eq!(fsw.command(Command::Start { at: now, run_id: 2 }), Ok(()));
    let mut running_from = None;
    let mut saturated_early = 0;
    let mut back_at = None;
    loop {
        let t = l.step().clone();
        assert!(!t.mode.is_stopped(), "stopped again: {:?}", t.safe_reason);
        if t.mode != Mode::Running {
            continue;
        }
        if running_from.is_none() {
            // The re-armed run starts from where the body is, not from the old reference.
            let dx = t.reference.x_m - t.estimate.x_m;
            let dy = t.reference.y_m - t.estimate.y_m;
            let dh = wrap_angle(t.reference.heading_rad - t.estimate.heading_rad);
            assert!(
                dx.hypot(dy) < 0.002 && dh.abs() < 0.1f64.to_radians(),
                "the first reference is the pose the re-arm found: {:?} vs {:?}",
                t.reference,
                t.estimate
            );
        }
        let start = *running_from.get_or_insert(t.cycle);
        if t.cycle < start + 5 && t.saturated {
            saturated_early += 1;
        }
        let body = truth(&lockstep).kinematics();
        let pos = (body.position_m[0] - target.x_m).hypot(body.position_m[1] - target.y_m);
        let heading = wrap_angle(body.heading_rad - target.heading_deg.to_radians()).abs();
        let inside = pos < 0.005 && heading < 0.5f64.to_radians();
        match (inside, back_at) {
            (true, None) => back_at = Some(t.time_s),
            (false, Some(_)) => back_at = None,
            _ => {}
        }
        if t.time_s > 22.0 + 20.0 {
            break;
        }
    }
    let back_at = back_at.expect("back on the reference and staying there");
    println!(
        "back within 5 mm and 0.5 deg {:.1} s after the re-arm",
        back_at - 22.0
    );
    assert_eq!(saturated_early, 0, "no saturation over the first 5 cycles");
    assert!(
        back_at - 22.0 <= 15.0,
        "back within 15 s: {}",
        back_at - 22.0
    );
    assert_eq!(l.flight_software().run_id(), 2);
}
