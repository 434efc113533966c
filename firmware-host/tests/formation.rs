//! Formation mode as flown by `FlightSoftware` and `FlightLoop`: the arm check on the profile
//! file, the Eq. 37 / 38 demands on their cycles, the Eq. 39 reel set-point and the reel's
//! mode through Init, Active, Safe and shutdown.

mod common;

use common::{Clock, Now};

use common::{CENTRE_M, RADIUS_M, SPIN_RAD_S, slot_one};
use firmware_host::control::body_to_floor;
use firmware_host::formation::MissingFormationConfig;
use firmware_host::{CycleKind, FlightError, FlightLoop, FlightSoftware, Mode, SafeReason};
use guidance::profile::ProfileError;
use rig_api::{
    FeedError, Gyro, GyroSample, PoseFix, PositionFeed, Reel, ReelError, ReelMode, ReelSetpoint,
    ReelState, SensorError, Timestamp, ValveBank, ValveCommand, ValveError,
};
use std::cell::Cell;
use std::rc::Rc;
use std::sync::{Arc, Mutex};

const CYCLE_NS: u64 = 60_000_000;

/// The shipped rig with valves that open and close alike: the bodies here move as the test
/// says, not as the valves' delays would give.
fn lossless_rig() -> testbed_config::Rig {
    let mut rig = common::rig();
    for t in &mut rig.thrusters {
        t.close_delay_ms = t.open_delay_ms;
    }
    rig
}

fn software(ff_n: f64) -> FlightSoftware {
    FlightSoftware::formation(
        &lossless_rig(),
        &common::gains(),
        1,
        common::circle(30.0, ff_n),
    )
    .expect("formation software arms")
}

/// Hand the software a gyro sample and a fix at `now` for a body at polar angle `angle` about
/// the test centre, at `radius`, with heading `heading` and the slot's spin.
fn sense(fsw: &mut FlightSoftware, now: Timestamp, angle: f64, radius: f64, heading: f64) {
    let (s, c) = angle.sin_cos();
    fsw.on_gyro(GyroSample {
        time: now,
        counter: 0,
        rate_rad_s: SPIN_RAD_S,
        heading_rad: heading,
    });
    fsw.on_fix(PoseFix {
        simulator: 1,
        capture_time: now,
        x_m: CENTRE_M[0] + radius * c,
        y_m: CENTRE_M[1] + radius * s,
        heading_rad: heading,
        sigma_pos_m: 0.001,
        sigma_heading_rad: 0.005,
    });
}

fn reel_state(now: Timestamp, length_m: f64, tension_n: f64) -> ReelState {
    ReelState {
        time: now,
        outer_tension_n: tension_n,
        inner_tension_n: 0.5,
        length_m,
        rate_m_s: 0.0,
        faults: 0,
    }
}

fn ccw_tangent(angle: f64) -> [f64; 2] {
    [-angle.sin(), angle.cos()]
}

#[test]
fn a_simulator_lagging_its_slot_is_pushed_ccw_along_the_tangent_only() {
    let mut fsw = software(0.0);
    let cycle = 100; // even: a position cycle, at t = 6 s
    let now = Timestamp(cycle * CYCLE_NS);
    let (slot_angle, _, _) = slot_one(now.as_secs_f64());
    let angle = slot_angle - 0.05;
    sense(&mut fsw, now, angle, RADIUS_M, slot_angle);
    let t = fsw.run_cycle(cycle, now, false).clone();
    assert_eq!((t.kind, t.mode), (CycleKind::Position, Mode::Running));
    let f = t.formation.expect("formation telemetry");
    assert!(f.angle_defined);
    assert!((f.theta_rad - 0.05).abs() < 1e-6, "{f:?}");
    // The demand is in the body frame; back in the floor frame it is along the CCW tangent.
    let floor = body_to_floor([t.demand.fx_n, t.demand.fy_n], t.estimate.heading_rad);
    let tangent = ccw_tangent(angle);
    let along = floor[0] * tangent[0] + floor[1] * tangent[1];
    let radial = floor[0] * angle.cos() + floor[1] * angle.sin();
    assert!(along > 0.0, "CCW push, got {along} N along the CCW tangent");
    assert!(
        radial.abs() < 1e-9 * along.abs(),
        "no radial thrust: {radial}"
    );
    assert_eq!(t.demand.torque_nm, 0.0);
    assert!(
        t.valves.on_time.iter().any(|d| !d.is_zero()),
        "the valves fire"
    );
}

#[test]
fn the_feed_forward_alone_pushes_a_simulator_on_its_slot() {
    // On the slot, moving with it: only the (doubled) feed-forward remains. The first fix
    // starts the velocity estimate at rest, so give the filter time to learn the motion.
    let mut fsw = software(0.11);
    let mut last = None;
    for cycle in 0..400u64 {
        let now = Timestamp(cycle * CYCLE_NS);
        let (angle, _, _) = slot_one(now.as_secs_f64());
        sense(&mut fsw, now, angle, RADIUS_M, angle);
        // A fresh reel measurement keeps the reel timeout from tripping Safe.
        fsw.on_reel_state(reel_state(now, 3f64.sqrt() * RADIUS_M, 0.8));
        let t = fsw.run_cycle(cycle, now, false);
        if t.kind == CycleKind::Position {
            last = Some((t.clone(), angle));
        }
    }
    let (t, angle) = last.expect("flew position cycles");
    let f = t.formation.expect("formation telemetry");
    // The constant-velocity filter lags a circle by a little.
    assert!(
        f.theta_rad.abs() < 1e-4 && f.theta_rate_rad_s.abs() < 1e-3,
        "{f:?}"
    );
    assert_eq!(f.ff_tangential_n, 0.11);
    let floor = body_to_floor([t.demand.fx_n, t.demand.fy_n], t.estimate.heading_rad);
    let tangent = ccw_tangent(angle);
    let along = floor[0] * tangent[0] + floor[1] * tangent[1];
    let fb = 80.0 * f.theta_rate_rad_s + 30.0 * f.theta_rad;
    // The floor-acceleration state's feed-forward: whatever of the circle's pull the lines'
    // modelled 0.8 N did not account for, cancelled along the tangent too.
    let ff =
        firmware_host::formation::floor_feed_forward_n(&t.estimate, common::rig().body.mass_kg);
    let ff_along = ff[0] * tangent[0] + ff[1] * tangent[1];
    assert!((along - (0.22 + fb + ff_along)).abs() < 1e-6, "{along} N");
    assert!(
        (along - ff_along - 0.22).abs() < 0.1,
        "{along} N less the floor's {ff_along} N, about twice 0.11 N"
    );
}

#[test]
fn attitude_cycles_turn_towards_the_profile_heading() {
    let mut fsw = software(0.0);
    let cycle = 101; // odd: an attitude cycle
    let now = Timestamp(cycle * CYCLE_NS);
    let (angle, _, _) = slot_one(now.as_secs_f64());
    // 0.05 rad clockwise of the profile's heading.
    sense(&mut fsw, now, angle, RADIUS_M, angle - 0.05);
    let t = fsw.run_cycle(cycle, now, false).clone();
    assert_eq!((t.kind, t.mode), (CycleKind::Attitude, Mode::Running));
    let f = t.formation.expect("formation telemetry");
    assert!((f.heading_error_rad + 0.05).abs() < 1e-3, "{f:?}");
    assert!(t.demand.torque_nm > 0.0, "CCW torque: {:?}", t.demand);
    assert_eq!((t.demand.fx_n, t.demand.fy_n), (0.0, 0.0));
    assert!((t.reference.heading_rad - angle).abs() < 1e-9);
}

#[test]
fn the_reel_set_point_follows_equation_39_clamped_and_rate_limited() {
    let mut fsw = software(0.0);
    let f_d = common::test_tension_n();
    let l_d = 3f64.sqrt() * RADIUS_M;
    // Before the first fix: Init holds the tether's length.
    let t = fsw.run_cycle(0, Timestamp(0), false);
    assert_eq!(t.mode, Mode::Boot);
    assert_eq!(t.reel_setpoint.map(|s| s.mode), Some(ReelMode::LengthHold));

    // Active, tether 5 mm long: f_d + K_L 0.005 (K_L from gains.toml), starting from the
    // measured tension so the first set-point is not rate-limited (a step below the rate
    // limit's 0.3 N a cycle, so a clipped one would show).
    let k_l = common::gains().reel.expect("reel gains").outer.k_l_n_per_m;
    assert!(k_l * 0.005 < 0.3, "K_L {k_l} N/m: pick a shorter excess");
    let now = Timestamp(CYCLE_NS);
    let (angle, _, _) = slot_one(now.as_secs_f64());
    sense(&mut fsw, now, angle, RADIUS_M, angle);
    fsw.on_reel_state(reel_state(now, l_d + 0.005, f_d));
    let t = fsw.run_cycle(1, now, false).clone();
    assert_eq!(t.mode, Mode::Running);
    let sp = t.reel_setpoint.expect("set-point");
    assert_eq!(sp.mode, ReelMode::Tension);
    assert!((sp.tension_n - (f_d + k_l * 0.005)).abs() < 1e-9, "{sp:?}");
    assert_eq!(t.reel_state.map(|r| r.length_m), Some(l_d + 0.005));
    assert_eq!(t.reel_state_age_s, Some(0.0));
    let f = t.formation.expect("formation telemetry");
    assert_eq!((f.desired_tension_n, f.desired_length_m), (f_d, l_d));

    // 2 m too long asks for far more than T_max: rises 5 N/s x 60 ms = 0.3 N per cycle, then stops
    // at T_max = 4 N.
    let mut previous = sp.tension_n;
    let mut reached_max = false;
    for cycle in 2..30u64 {
        let now = Timestamp(cycle * CYCLE_NS);
        let (angle, _, _) = slot_one(now.as_secs_f64());
        sense(&mut fsw, now, angle, RADIUS_M, angle);
        fsw.on_reel_state(reel_state(now, l_d + 2.0, f_d));
        let sp = fsw.run_cycle(cycle, now, false).reel_setpoint.expect("sp");
        let want = (previous + 0.3).min(4.0);
        assert!((sp.tension_n - want).abs() < 1e-9, "cycle {cycle}: {sp:?}");
        reached_max |= sp.tension_n == 4.0;
        previous = sp.tension_n;
    }
    assert!(reached_max, "the clamp at T_max was reached");

    // A non-finite reel reading aborts, and Abort brakes the reel.
    let now = Timestamp(30 * CYCLE_NS);
    sense(&mut fsw, now, angle, RADIUS_M, angle);
    fsw.on_reel_state(reel_state(now, f64::NAN, f_d));
    let t = fsw.run_cycle(30, now, false);
    assert_eq!(
        t.mode,
        Mode::Abort,
        "a non-finite number latches until restart"
    );
    assert_eq!(t.safe_reason, Some(SafeReason::NonFinite));
    assert_eq!(t.reel_setpoint.map(|s| s.mode), Some(ReelMode::Brake));
    assert!(t.valves.on_time.iter().all(|d| d.is_zero()));
}

fn write_profile_file(dir: &std::path::Path, text: &str) -> std::path::PathBuf {
    let path = dir.join("profile-sim1.csv");
    std::fs::write(&path, text).expect("write profile");
    path
}

fn arm(path: &std::path::Path, id: u8) -> Result<FlightSoftware, FlightError> {
    FlightSoftware::formation_from_file(&common::rig(), &common::gains(), id, path)
}

/// The text with data row `row` (0-based) changed by `edit`.
fn edit_row(text: &str, row: usize, edit: impl Fn(&str) -> String) -> String {
    let header_lines = text.lines().take_while(|l| l.starts_with('#')).count() + 1;
    text.lines()
        .enumerate()
        .map(|(i, l)| {
            if i == header_lines + row {
                edit(l)
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n")
}

#[test]
fn a_good_profile_file_arms_and_each_kind_of_bad_file_is_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let good = common::circle_profile(10.0, 0.0);
    let fsw = arm(&write_profile_file(dir.path(), &good), 1).expect("good file arms");
    assert!(fsw.is_formation());
    assert_eq!(fsw.profile().map(|p| p.samples.len()), Some(168));

    // Time not increasing: row 5 carries row 4's time.
    let bad = edit_row(&good, 5, |l| {
        let rest = l.split_once(',').map_or("", |(_, r)| r);
        format!("0.24,{rest}")
    });
    let err = arm(&write_profile_file(dir.path(), &bad), 1).expect_err("refused");
    assert!(
        matches!(&err, FlightError::Profile(ProfileError::Row { reason, .. }) if reason.contains("does not increase")),
        "{err}"
    );

    // A value that is not finite.
    let bad = edit_row(&good, 7, |l| {
        let mut f: Vec<String> = l.split(',').map(str::to_string).collect();
        f[11] = "inf".into();
        f.join(",")
    });
    let err = arm(&write_profile_file(dir.path(), &bad), 1).expect_err("refused");
    assert!(
        matches!(&err, FlightError::Profile(ProfileError::Row { reason, .. }) if reason.contains("not finite")),
        "{err}"
    );
    assert!(
        err.to_string().contains("formation profile refused"),
        "{err}"
    );

    // Another simulator's file.
    let err = arm(&write_profile_file(dir.path(), &good), 2).expect_err("refused");
    assert!(
        matches!(
            err,
            FlightError::Profile(ProfileError::WrongSimulator {
                expected: 2,
                found: 1
            })
        ),
        "{err}"
    );

    // Planned for a heavier body than this rig's.
    let bad = good.replace("# rig.body_mass_kg = 42", "# rig.body_mass_kg = 50");
    assert_ne!(bad, good);
    let err = arm(&write_profile_file(dir.path(), &bad), 1).expect_err("refused");
    assert!(
        matches!(&err, FlightError::Profile(ProfileError::RigMismatch(why)) if why.contains("body_mass_kg")),
        "{err}"
    );

    // A tension command above the reel's T_max.
    let bad = edit_row(&good, 3, |l| {
        let mut f: Vec<String> = l.split(',').map(str::to_string).collect();
        f[11] = "9.5".into();
        f.join(",")
    });
    let err = arm(&write_profile_file(dir.path(), &bad), 1).expect_err("refused");
    assert!(
        matches!(&err, FlightError::Profile(ProfileError::RigMismatch(why)) if why.contains("tension")),
        "{err}"
    );

    // No file at all.
    let err = arm(&dir.path().join("missing.csv"), 1).expect_err("refused");
    assert!(
        matches!(err, FlightError::Profile(ProfileError::Read { .. })),
        "{err}"
    );

    // Gains without a [formation] table, and a rig without a reel.
    let mut gains = common::gains();
    gains.formation = None;
    let err = FlightSoftware::formation(&common::rig(), &gains, 1, common::circle(5.0, 0.0))
        .expect_err("refused");
    assert!(
        matches!(
            err,
            FlightError::FormationConfig(MissingFormationConfig::FormationGains)
        ),
        "{err}"
    );
    let mut rig = common::rig();
    rig.reel = None;
    let err = FlightSoftware::formation(&rig, &common::gains(), 1, common::circle(5.0, 0.0))
        .expect_err("refused");
    assert!(
        matches!(
            err,
            FlightError::FormationConfig(MissingFormationConfig::Reel)
        ),
        "{err}"
    );
}

// ---- the loop with a reel ----

#[derive(Default)]
struct Valves {
    closes: Vec<String>,
    last: Option<ValveCommand>,
}
impl ValveBank for Valves {
    fn apply(&mut self, command: &ValveCommand) -> Result<(), ValveError> {
        self.last = Some(*command);
        Ok(())
    }
    fn close_all(&mut self, reason: &str) -> Result<(), ValveError> {
        self.closes.push(reason.to_string());
        Ok(())
    }
}

struct Imu(Now);
impl Gyro for Imu {
    fn latest(&mut self) -> Result<Option<GyroSample>, SensorError> {
        let (angle, _, _) = slot_one(self.0.get().as_secs_f64());
        Ok(Some(GyroSample {
            time: self.0.get(),
            counter: 0,
            rate_rad_s: SPIN_RAD_S,
            heading_rad: angle,
        }))
    }
}

struct Camera(Now, bool);
impl PositionFeed for Camera {
    fn next_fix(&mut self) -> Result<Option<PoseFix>, FeedError> {
        // One fix per cycle, on the slot.
        if std::mem::replace(&mut self.1, true) {
            return Ok(None);
        }
        let now = self.0.get();
        let (angle, p, _) = slot_one(now.as_secs_f64());
        Ok(Some(PoseFix {
            simulator: 1,
            capture_time: now,
            x_m: p[0],
            y_m: p[1],
            heading_rad: angle,
            sigma_pos_m: 0.001,
            sigma_heading_rad: 0.005,
        }))
    }
}

struct RecordingReel {
    now: Now,
    sent: Vec<ReelSetpoint>,
    fail_commands: bool,
}
impl Reel for RecordingReel {
    fn command(&mut self, setpoint: &ReelSetpoint) -> Result<(), ReelError> {
        self.sent.push(*setpoint);
        if self.fail_commands {
            return Err(ReelError::LinkDown("test".into()));
        }
        Ok(())
    }
    fn state(&mut self) -> Result<Option<ReelState>, ReelError> {
        Ok(Some(reel_state(
            self.now.get(),
            3f64.sqrt() * RADIUS_M,
            common::test_tension_n(),
        )))
    }
}

#[test]
fn the_loop_sends_a_set_point_every_cycle_and_brakes_the_reel_at_shutdown() {
    let now: Now = Rc::new(Cell::new(Timestamp(0)));
    let reel = RecordingReel {
        now: now.clone(),
        sent: Vec::new(),
        fail_commands: false,
    };
    let mut l = FlightLoop::with_reel(
        Clock(now.clone()),
        Valves::default(),
        Imu(now.clone()),
        Camera(now.clone(), false),
        reel,
        software(0.0),
    );
    for k in 0..20 {
        l.feed_mut().1 = false;
        let t = l.step();
        assert_eq!(t.cycle, k + 1);
    }
    assert_eq!(l.flight_software().mode(), Mode::Running);
    let sent = &l.reel().sent;
    assert_eq!(sent.len(), 20, "one set-point per cycle");
    assert!(sent.iter().all(|s| s.mode == ReelMode::Tension));
    // On the slot at the desired length: the set-point is f_d.
    let f_d = common::test_tension_n();
    assert!(sent.iter().all(|s| (s.tension_n - f_d).abs() < 1e-9));

    l.shutdown("end of run");
    assert_eq!(
        l.reel().sent.last().map(|s| s.mode),
        Some(ReelMode::Brake),
        "the reel is braked at shutdown"
    );
    assert_eq!(
        l.valves().closes.last().map(String::as_str),
        Some("end of run")
    );
    let t = l.flight_software().telemetry();
    assert_eq!(t.safe_reason, Some(SafeReason::Shutdown));

    // A reel that refuses commands is counted, and the valves keep flying.
    let mut l = FlightLoop::with_reel(
        Clock(now.clone()),
        Valves::default(),
        Imu(now.clone()),
        Camera(now.clone(), false),
        RecordingReel {
            now: now.clone(),
            sent: Vec::new(),
            fail_commands: true,
        },
        software(0.0),
    );
    for _ in 0..5 {
        l.feed_mut().1 = false;
        l.step();
    }
    let t = l.flight_software().telemetry();
    assert_eq!(t.seam_errors.reel, 5);
    assert_eq!(t.mode, Mode::Running);
}

/// Records the level of every event.
struct Levels(Arc<Mutex<Vec<tracing::Level>>>);

impl tracing::Subscriber for Levels {
    fn enabled(&self, _: &tracing::Metadata<'_>) -> bool {
        true
    }
    fn new_span(&self, _: &tracing::span::Attributes<'_>) -> tracing::span::Id {
        tracing::span::Id::from_u64(1)
    }
    fn record(&self, _: &tracing::span::Id, _: &tracing::span::Record<'_>) {}
    fn record_follows_from(&self, _: &tracing::span::Id, _: &tracing::span::Id) {}
    fn event(&self, event: &tracing::Event<'_>) {
        if let Ok(mut levels) = self.0.lock() {
            levels.push(*event.metadata().level());
        }
    }
    fn enter(&self, _: &tracing::span::Id) {}
    fn exit(&self, _: &tracing::span::Id) {}
}

#[test]
fn a_requested_shutdown_logs_no_error_and_a_fault_does() {
    let levels = Arc::new(Mutex::new(Vec::new()));
    tracing::subscriber::with_default(Levels(levels.clone()), || {
        let mut fsw = software(0.0);
        fsw.trip(SafeReason::Shutdown, "end of run");
        // The trip is an event; whoever drains the ring logs it.
        fsw.drain_events(firmware_host::log_event);
    });
    let seen = levels.lock().expect("levels").clone();
    assert!(!seen.is_empty(), "the shutdown is logged");
    assert!(!seen.contains(&tracing::Level::ERROR), "{seen:?}");
    assert!(seen.contains(&tracing::Level::INFO), "{seen:?}");

    let levels = Arc::new(Mutex::new(Vec::new()));
    tracing::subscriber::with_default(Levels(levels.clone()), || {
        let mut fsw = software(0.0);
        fsw.trip(SafeReason::StaleFix, "test");
        fsw.drain_events(firmware_host::log_event);
    });
    assert!(
        levels
            .lock()
            .expect("levels")
            .contains(&tracing::Level::ERROR)
    );
}

#[test]
fn single_simulator_loops_send_no_reel_set_points() {
    // The old four-seam constructor still builds a loop (with the NoReel seam) and sends no
    // reel set-points outside formation mode.
    let now: Now = Rc::new(Cell::new(Timestamp(0)));
    let fsw = FlightSoftware::new(
        &common::rig(),
        &common::gains(),
        1,
        firmware_host::ReferenceTrajectory::hold(2.5, 1.5, 0.0),
    )
    .expect("builds");
    let mut l = FlightLoop::new(
        Clock(now.clone()),
        Valves::default(),
        Imu(now.clone()),
        Camera(now.clone(), false),
        fsw,
    );
    for _ in 0..4 {
        l.feed_mut().1 = false;
        assert!(l.step().reel_setpoint.is_none());
    }
    assert!(l.flight_software().telemetry().formation.is_none());
}

#[test]
fn check_profile_accepts_a_good_file_and_names_why_a_bad_one_is_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let configs = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    let run = |file: &std::path::Path, id: &str| {
        std::process::Command::new(env!("CARGO_BIN_EXE_firmware-host"))
            .arg("check-profile")
            .arg(file)
            .args(["--simulator", id])
            .arg("--rig")
            .arg(configs.join("rig.toml"))
            .arg("--gains")
            .arg(configs.join("gains.toml"))
            .env("RUST_BACKTRACE", "0")
            .output()
            .expect("runs")
    };
    let good = write_profile_file(dir.path(), &common::circle_profile(10.0, 0.0));
    let out = run(&good, "1");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}");
    assert!(
        stdout.contains("profile accepted for simulator 1"),
        "{stdout}"
    );
    assert!(stdout.contains("168 samples at 60 ms"), "{stdout}");

    let out = run(&good, "3");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("profile is for simulator 1, this is simulator 3"),
        "{stderr}"
    );
}

#[test]
fn formation_cycles_repeat_bit_for_bit() {
    let run = || {
        let mut fsw = software(0.05);
        let mut log = String::new();
        for cycle in 0..300u64 {
            let now = Timestamp(cycle * CYCLE_NS);
            let (angle, _, _) = slot_one(now.as_secs_f64());
            let wobble = 0.02 * (0.3 * now.as_secs_f64()).sin();
            sense(
                &mut fsw,
                now,
                angle - wobble,
                RADIUS_M + wobble,
                angle + wobble,
            );
            fsw.on_reel_state(reel_state(now, 3f64.sqrt() * RADIUS_M + wobble, 0.8));
            let t = fsw.run_cycle(cycle, now, false);
            log.push_str(&serde_json::to_string(t).expect("serialises"));
            log.push('\n');
        }
        log
    };
    let (a, b) = (run(), run());
    assert!(a.contains("\"reel_setpoint\":{\"mode\":\"Tension\""));
    assert_eq!(a, b);
}
