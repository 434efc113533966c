//! Camera in the loop: rendered frames through the tracker into the flight software.

use camera_hil::{CameraFeed, HilCamera, HilError, HilSettings, read_truths, run_hil};
use rig_api::planar::{BodyKinematics, wrap_angle};
use rig_api::{CycleClock, PoseFix, PositionFeed, Timestamp};
use sim_backend::devices::Lockstep;
use sim_backend::world::SimWorld;
use std::cell::RefCell;
use std::path::PathBuf;
use std::rc::Rc;
use testbed_config::{LoadedScenario, VisionConfig};

/// The shipped vision configuration.
fn vision_config() -> VisionConfig {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs/vision.toml");
    testbed_config::load_vision(&path)
        .expect("vision.toml loads")
        .0
}

/// Simulator `id`'s true state on `lockstep` now.
fn truth(lockstep: &Lockstep, id: u8) -> BodyKinematics {
    let mut truths = Vec::new();
    read_truths(lockstep, &mut truths);
    truths
        .into_iter()
        .find(|&(i, _)| i == id)
        .map(|(_, t)| t)
        .unwrap_or_else(|| panic!("simulator {id} is in the world"))
}

fn station_keep() -> LoadedScenario {
    let path =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/station-keep.toml");
    testbed_config::load_scenario(&path).expect("station-keep loads")
}

/// Every fix simulator 1's feed gives while the plant runs `seconds` with its valves shut,
/// with the simulated time each arrived at, and the world's truth at the end.
fn fixes_at_rest(seconds: f64) -> (Vec<(Timestamp, PoseFix)>, BodyKinematics) {
    let loaded = station_keep();
    let lockstep = Lockstep::new(SimWorld::new(&loaded).expect("world builds"));
    let camera = HilCamera::new(
        &lockstep,
        &vision_config(),
        loaded.rig.camera.latency_ms,
        loaded.scenario.seed,
        &HilSettings::default(),
    )
    .expect("camera builds");
    let mut feed = CameraFeed::new(Rc::new(RefCell::new(camera)), lockstep.clock(), 1);
    let mut clock = lockstep.clock();
    let cycle_ns = u64::from(loaded.rig.timing.control_cycle_ms) * 1_000_000;
    let mut got = Vec::new();
    let mut t = 0u64;
    while (t as f64) * 1e-9 < seconds {
        t += cycle_ns;
        clock.sleep_until(Timestamp(t));
        while let Some(fix) = feed.next_fix().expect("feed never fails") {
            got.push((clock.now(), fix));
        }
    }
    (got, truth(&lockstep, 1))
}

#[test]
fn fixes_arrive_a_latency_after_capture_on_the_frame_grid_at_the_true_pose() {
    let loaded = station_keep();
    let vision = vision_config();
    let (fixes, truth) = fixes_at_rest(1.5);
    let period_s = 1.0 / vision.camera.frame_rate_hz;
    let latency_s = loaded.rig.camera.latency_ms * 1e-3;
    // Every frame captured up to 1.5 s less the latency has arrived, none lost.
    let expected = ((1.5 - latency_s) / period_s).floor() as usize;
    assert!(
        fixes.len() >= expected,
        "{} fixes, expected {expected}",
        fixes.len()
    );
    let mut last_capture = None;
    for (k, (arrived, fix)) in fixes.iter().enumerate() {
        let capture_s = fix.capture_time.as_secs_f64();
        assert!(
            (capture_s - k as f64 * period_s).abs() < 1e-6,
            "fix {k} captured at {capture_s} s, not on the frame grid"
        );
        assert!(
            arrived.as_secs_f64() >= capture_s + latency_s - 1e-6,
            "fix {k} delivered before its latency"
        );
        assert!(last_capture < Some(fix.capture_time), "oldest first");
        last_capture = Some(fix.capture_time);
        assert!(fix.sigma_pos_m > 0.0 && fix.sigma_pos_m < 0.003);
        assert!(fix.sigma_heading_rad > 0.0 && fix.sigma_heading_rad < 0.01);
    }
    // With the valves shut the simulator only creeps on the floor's slope: the late fixes
    // sit on the true pose to the tracker's accuracy.
    let (_, last) = fixes.last().expect("fixes");
    let err = (last.x_m - truth.position_m[0]).hypot(last.y_m - truth.position_m[1]);
    assert!(err < 0.002, "last fix {err} m from the truth");
    let heading_err = wrap_angle(last.heading_rad - truth.heading_rad);
    assert!(
        heading_err.abs() < 0.005,
        "heading off by {heading_err} rad"
    );
}

#[test]
fn camera_in_the_loop_repeats_bit_for_bit() {
    let bits = |v: &[(Timestamp, PoseFix)]| -> Vec<[u64; 7]> {
        v.iter()
            .map(|(t, f)| {
                [
                    t.0,
                    f.capture_time.0,
                    f.x_m.to_bits(),
                    f.y_m.to_bits(),
                    f.heading_rad.to_bits(),
                    f.sigma_pos_m.to_bits(),
                    f.sigma_heading_rad.to_bits(),
                ]
            })
            .collect()
    };
    let (a, _) = fixes_at_rest(0.6);
    let (b, _) = fixes_at_rest(0.6);
    assert!(!a.is_empty());
    assert_eq!(bits(&a), bits(&b));
}

#[test]
fn a_simulator_without_markers_in_the_vision_config_is_refused() {
    let loaded = station_keep();
    let lockstep = Lockstep::new(SimWorld::new(&loaded).expect("world builds"));
    let mut vision = vision_config();
    vision.simulators.retain(|s| s.id != 1);
    let err = HilCamera::new(&lockstep, &vision, 50.0, 1, &HilSettings::default())
        .expect_err("simulator 1 cannot be tracked");
    assert!(matches!(err, HilError::NoMarkers(1)), "{err}");
    let err = HilCamera::new(
        &lockstep,
        &vision_config(),
        f64::NAN,
        1,
        &HilSettings::default(),
    )
    .expect_err("latency must be a number");
    assert!(matches!(err, HilError::BadSetting(_)), "{err}");
}

/// The workspace issue's station-keep figures with rendered frames -> tracker -> flight
/// software. The full 120 s takes minutes of rendering (`camera-hil`, README); the suite flies
/// the first 32 s, measuring the 12 s after the scenario's 20 s settling time.
#[test]
fn station_keep_holds_its_figures_with_the_camera_in_the_loop() {
    opencv::core::set_num_threads(1).expect("opencv threads");
    let mut loaded = station_keep();
    loaded.scenario.duration_s = 32.0;
    let out = tempfile::tempdir().expect("temp dir");
    let output = run_hil(
        &loaded,
        &vision_config(),
        &HilSettings::default(),
        out.path(),
        &mut |_| {},
    )
    .expect("run completes");
    let sim = &output.run.summary.simulators[0];
    eprintln!(
        "camera in the loop, 32 s: pos rms {:.5} m, max {:.5} m, heading rms {:.5} rad; {} frames",
        sim.pos_err_rms_m, sim.pos_err_max_m, sim.heading_err_rms_rad, output.camera.frames
    );
    assert!(sim.pos_err_rms_m <= 0.005, "{}", sim.pos_err_rms_m);
    assert!(sim.pos_err_max_m <= 0.015, "{}", sim.pos_err_max_m);
    assert!(
        sim.heading_err_rms_rad <= 0.005,
        "{}",
        sim.heading_err_rms_rad
    );
    assert_eq!(sim.floor_contacts, 0);
    assert!(sim.safe_mode.is_none(), "{:?}", sim.safe_mode);
    // The flight software flew on the tracker's fixes, not on anything else.
    let c = &output.camera;
    assert_eq!(c.frames_failed, 0);
    assert_eq!(c.per_simulator.len(), 1);
    let (id, queued, missed) = c.per_simulator[0];
    assert_eq!(id, 1);
    assert_eq!(missed, 0, "every frame gave simulator 1 a pose");
    assert_eq!(queued, c.frames);
    // All but those still in flight at the end, and any the estimator's gate refused.
    assert!(
        sim.fixes_used as f64 >= 0.95 * queued as f64,
        "{} used of {queued}",
        sim.fixes_used
    );
    assert!(out.path().join("summary.json").is_file());
    assert!(out.path().join("log.mcap").is_file());
}

#[test]
fn a_simulator_pushed_out_of_its_search_region_gets_no_false_fix_and_is_found_again() {
    let loaded = station_keep();
    let lockstep = Lockstep::new(SimWorld::new(&loaded).expect("world builds"));
    let camera = HilCamera::new(
        &lockstep,
        &vision_config(),
        loaded.rig.camera.latency_ms,
        loaded.scenario.seed,
        &HilSettings::default(),
    )
    .expect("camera builds");
    let camera = Rc::new(RefCell::new(camera));
    let mut feed = CameraFeed::new(Rc::clone(&camera), lockstep.clock(), 1);
    let mut clock = lockstep.clock();
    let cycle_ns = u64::from(loaded.rig.timing.control_cycle_ms) * 1_000_000;
    // (cycle end, truth then): what the renderer draws for every capture in that cycle.
    let mut truths = Vec::new();
    let mut fixes = Vec::new();
    let jump_cycle = 10;
    for k in 1..=40u64 {
        // One cycle at 8 m/s carries the simulator about 0.5 m, far out of its 50 mm search
        // region, as if pushed while the camera was not looking.
        let moving = k == jump_cycle;
        assert!(
            lockstep
                .world_mut()
                .expect("world free")
                .plant_mut()
                .set_body_motion(1, if moving { 8.0 } else { 0.0 }, 0.0, 0.0)
        );
        clock.sleep_until(Timestamp(k * cycle_ns));
        truths.push((k * cycle_ns, truth(&lockstep, 1)));
        while let Some(fix) = feed.next_fix().expect("feed never fails") {
            fixes.push(fix);
        }
    }
    let jumped_at_ns = (jump_cycle - 1) * cycle_ns;
    let before = fixes
        .iter()
        .filter(|f| f.capture_time.0 <= jumped_at_ns)
        .count();
    let after: Vec<&PoseFix> = fixes
        .iter()
        .filter(|f| f.capture_time.0 > jumped_at_ns)
        .collect();
    assert!(before > 10, "{before} fixes before the jump");
    assert!(!after.is_empty(), "found again at its new place");
    // Every fix is where the simulator was drawn, never at its old place or in between.
    for fix in &fixes {
        let (end_ns, truth) = truths
            .iter()
            .find(|(end, _)| *end >= fix.capture_time.0)
            .expect("a cycle holds every capture");
        let back_s = (end_ns - fix.capture_time.0) as f64 * 1e-9;
        let drawn = truth.coasted(-back_s);
        let err = (fix.x_m - drawn.position_m[0]).hypot(fix.y_m - drawn.position_m[1]);
        assert!(
            err < 0.002,
            "fix captured at {:?} is {err} m from the drawn pose",
            fix.capture_time
        );
    }
    // The frame that caught it mid-jump gave no fix; the tracker's full-frame search then
    // found it at its new place.
    let first_after = after[0].capture_time.0;
    let period_ns = 1e9 / vision_config().camera.frame_rate_hz;
    let skipped = ((first_after - jumped_at_ns) as f64 / period_ns).floor();
    assert!(skipped >= 1.0, "no frame without a fix across the jump");
    let stats = camera.borrow().stats();
    assert!(stats.per_simulator[0].2 >= 1, "{stats:?}");
    let last = fixes.last().expect("fixes");
    let (_, end) = truths.last().expect("truths");
    assert!(
        (last.x_m - end.position_m[0]).abs() < 0.002
            && end.position_m[0] - truths[0].1.position_m[0] > 0.3,
        "tracking the new place"
    );
}

/// A formation deployment with the camera in the loop: all three simulators fly on the
/// tracker's fixes from rendered frames, and `summary.json` says so. The suite flies the
/// first 20 s (the spin-up); the full flight is a documented command (camera-hil README).
#[test]
fn a_formation_deployment_flies_on_rendered_frames_for_all_three_simulators() {
    opencv::core::set_num_threads(1).expect("opencv threads");
    let path =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/floor-deploy-2.toml");
    let mut loaded = testbed_config::load_scenario(&path).expect("scenario loads");
    loaded.scenario.duration_s = 20.0;
    let out = tempfile::tempdir().expect("temp dir");
    let output = run_hil(
        &loaded,
        &vision_config(),
        &HilSettings::default(),
        out.path(),
        &mut |_| {},
    )
    .expect("run completes");
    let text = std::fs::read_to_string(out.path().join("summary.json")).expect("summary.json");
    let summary: serde_json::Value = serde_json::from_str(&text).expect("JSON");
    let camera = &summary["camera"];
    assert_eq!(camera["frames_failed"], 0);
    let per_sim = camera["simulators"].as_array().expect("per simulator");
    assert_eq!(
        per_sim.len(),
        3,
        "every simulator of the formation is tracked"
    );
    for sim in &output.run.summary.simulators {
        let entry = per_sim
            .iter()
            .find(|e| e["id"] == sim.id)
            .expect("camera figures for every simulator");
        let delivered = entry["fixes_delivered"].as_u64().expect("count");
        assert!(delivered > 500, "simulator {}: {delivered} fixes", sim.id);
        let used = sim.fixes_used as f64;
        assert!(
            (used - delivered as f64).abs() <= 0.05 * delivered as f64,
            "simulator {}: {used} fixes used of {delivered} delivered",
            sim.id
        );
        assert!(sim.safe_mode.is_none(), "{:?}", sim.safe_mode);
    }
    let f = output
        .run
        .summary
        .formation
        .as_ref()
        .expect("formation figures");
    // Within the lockstep run's bounds (tests/tests/formation_deployment.rs).
    assert!(f.theta_err_rms_rad <= 0.0175, "{f:?}");
    assert!(f.tension_err_rms_n <= 0.1, "{f:?}");
    assert_eq!(f.slack_events, 0, "{f:?}");
    assert!(f.min_floor_margin_m >= 0.2, "{f:?}");
    assert!(
        output.run.summary.formation_comparison.is_none(),
        "the comparison flight is the statistical model's"
    );
}
