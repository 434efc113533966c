//! The formation deployment goes through the same run pipeline as a single simulator: its
//! faults trip the faulted simulator's safe mode, its fixes and overruns are counted, and the
//! same seed gives the same output, bit for bit.

use sim_backend::runner::run_scenario;
use sim_backend::runner::summary::Summary;
use std::path::Path;
use testbed_config::{Fault, FaultKind, LoadedScenario};

fn floor_deploy_2(duration_s: f64) -> LoadedScenario {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/floor-deploy-2.toml");
    let mut loaded = testbed_config::load_scenario(&path).expect("scenario loads");
    // The first seconds of the spin-up keep the tests quick; the plan is the full one.
    loaded.scenario.duration_s = duration_s;
    loaded
}

fn summary_without_wall_time(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json");
    let mut v: serde_json::Value = serde_json::from_str(&text).expect("valid JSON");
    let obj = v.as_object_mut().expect("summary is an object");
    assert!(obj.remove("wall_time_s").is_some());
    assert!(obj.remove("speedup").is_some());
    v
}

#[test]
fn a_fault_on_one_simulator_holds_the_whole_formation() {
    let mut loaded = floor_deploy_2(20.0);
    let faulted = loaded.scenario.simulators[1].id;
    let fault_at_s = 10.0;
    loaded.scenario.faults = vec![Fault {
        simulator: faulted,
        at_s: fault_at_s,
        kind: FaultKind::GyroLoss,
        for_s: None,
        offset_n: None,
    }];
    let timeout_s = loaded.rig.safety.gyro_timeout_ms * 1e-3;
    let dir = tempfile::tempdir().expect("tempdir");
    let out = run_scenario(&loaded, dir.path(), &mut |_| {}).expect("run");
    for sim in &out.summary.simulators {
        if sim.id == faulted {
            let reason = sim
                .safe_mode
                .as_deref()
                .expect("the gyro loss trips safe mode");
            assert!(reason.starts_with("StaleGyro"), "tripped for {reason}");
            let at = sim.safe_mode_at_s.expect("trip time");
            assert!(
                at >= fault_at_s && at <= fault_at_s + timeout_s + 0.13,
                "tripped at {at} s for a fault at {fault_at_s} s"
            );
            assert_eq!(
                sim.valve_open_in_safe_mode_s,
                Some(0.0),
                "a valve of the faulted simulator opened after its safe mode"
            );
        } else {
            // The formation reacts as one (docs/safety.md): the others hold within one cycle
            // of hearing the faulted simulator stop, valves closed, reels braked.
            let reason = sim.safe_mode.as_deref().expect("the peers hold too");
            assert!(reason.starts_with("PeerStopped"), "held for {reason}");
            let faulted_at = out
                .summary
                .simulators
                .iter()
                .find(|s| s.id == faulted)
                .and_then(|s| s.safe_mode_at_s)
                .expect("faulted simulator stopped");
            let at = sim.safe_mode_at_s.expect("hold time");
            println!(
                "simulator {} held {:.3} s after the fault's stop",
                sim.id,
                at - faulted_at
            );
            assert!(
                at > faulted_at && at <= faulted_at + 0.12 + 1e-9,
                "simulator {} held at {at} s, {faulted_at} s for the faulted one",
                sim.id
            );
            assert_eq!(sim.valve_open_in_safe_mode_s, Some(0.0));
        }
    }
    let formation = out.summary.formation.as_ref().expect("formation figures");
    println!("slack events: {}", formation.slack_events);
    assert_eq!(
        formation.slack_events, 0,
        "no line went slack after the reels braked"
    );
}

/// Holds at four phases of the flight, each of which left a line slack when the brake stopped
/// the drums at once (39, 4, 50 and 3 slack events with the one-step brake): early in the
/// spin-up (0.4 N), at 0.26 rad/s, mid-deployment (the lines paying out at about 8 mm/s) and
/// in the final hold. The reels first bring their lines to rest, then brake
/// (docs/safety.md, "The formation reacts as one").
#[test]
fn a_formation_held_at_any_phase_keeps_every_line_taut_after_the_reels_brake() {
    let mut slack = Vec::new();
    for fault_at_s in [3.0, 9.54, 45.51, 94.56] {
        // Long enough after the hold for the slowest stop (2 s at most) and what follows it.
        let mut loaded = floor_deploy_2(fault_at_s + 3.2);
        loaded.scenario.faults = vec![Fault {
            simulator: 2,
            at_s: fault_at_s,
            kind: FaultKind::GyroLoss,
            for_s: None,
            offset_n: None,
        }];
        let dir = tempfile::tempdir().expect("tempdir");
        let out = run_scenario(&loaded, dir.path(), &mut |_| {}).expect("run");
        for sim in &out.summary.simulators {
            let reason = sim.safe_mode.as_deref().unwrap_or("none");
            let want = if sim.id == 2 {
                "StaleGyro"
            } else {
                "PeerStopped"
            };
            assert!(
                reason.starts_with(want),
                "simulator {} held for {reason}",
                sim.id
            );
        }
        let count = |f: Option<&sim_backend::runner::summary::FormationFigures>| {
            f.expect("formation figures").slack_events
        };
        let own = count(out.summary.formation.as_ref());
        let other = count(out.summary.formation_comparison.as_ref());
        println!("gyro lost at {fault_at_s} s: {own} slack events ({other} for the other kind)");
        slack.push((fault_at_s, own, other));
    }
    assert!(
        slack.iter().all(|&(_, own, other)| own == 0 && other == 0),
        "slack events after the holds (fault time, own kind, other kind): {slack:?}"
    );
}

#[test]
fn a_deployment_counts_its_fixes_and_repeats_bit_for_bit() {
    let mut loaded = floor_deploy_2(12.0);
    let dirs: Vec<_> = (0..3)
        .map(|_| tempfile::tempdir().expect("tempdir"))
        .collect();
    let first: Summary = run_scenario(&loaded, dirs[0].path(), &mut |_| {})
        .expect("first run")
        .summary;
    run_scenario(&loaded, dirs[1].path(), &mut |_| {}).expect("second run");
    loaded.scenario.seed += 1;
    run_scenario(&loaded, dirs[2].path(), &mut |_| {}).expect("other seed");

    // One fix used per camera frame that reached the simulator: the camera's rate over the
    // run, less its dropouts.
    let frames = first.sim_time_s * loaded.rig.camera.rate_hz;
    for sim in &first.simulators {
        let used = sim.fixes_used as f64;
        assert!(
            used <= frames + 1.0 && used >= 0.95 * frames,
            "simulator {} used {used} fixes of {frames} frames",
            sim.id
        );
    }
    assert_eq!(first.cycles, (12.0 / loaded.rig.cycle_s()).round() as u64);
    assert_eq!(first.overruns, 0);

    let log = |i: usize| std::fs::read(dirs[i].path().join("log.mcap")).expect("log.mcap");
    assert_eq!(
        summary_without_wall_time(dirs[0].path()),
        summary_without_wall_time(dirs[1].path())
    );
    assert!(log(0) == log(1), "same seed gave different log.mcap bytes");
    assert!(log(0) != log(2), "a different seed must change the log");
}
