//! Serve's set-up without running it: the watchdog timeout's validation in `rig.toml`, and
//! the on-board file serve writes for `firmware-host fly`.

use firmware_host::onboard::OnboardConfig;
use sim_backend::serve::{Serve, ServeOptions};
use std::path::{Path, PathBuf};

fn configs() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs")
}

fn rig_with_watchdog(value: &str) -> Result<testbed_config::Rig, testbed_config::ConfigError> {
    let text = std::fs::read_to_string(configs().join("rig.toml")).expect("shipped rig");
    let from = "watchdog_timeout_ms = 100.0";
    assert!(text.contains(from), "`{from}` not in rig.toml");
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("rig.toml");
    std::fs::write(
        &path,
        text.replacen(from, &format!("watchdog_timeout_ms = {value}"), 1),
    )
    .expect("write");
    testbed_config::load_rig(&path).map(|(rig, _)| rig)
}

#[test]
fn the_watchdog_timeout_is_positive_and_at_most_120_ms() {
    for good in ["100.0", "120.0", "0.5"] {
        let rig = rig_with_watchdog(good).unwrap_or_else(|e| panic!("{good}: {e}"));
        assert!(rig.valves.watchdog_timeout_ms > 0.0);
    }
    for bad in ["0.0", "-5.0", "120.5", "nan"] {
        let err = rig_with_watchdog(bad).expect_err(bad);
        let problems = err.problems();
        assert!(
            problems
                .iter()
                .any(|p| p.key == "valves.watchdog_timeout_ms"),
            "{bad}: {problems:?}"
        );
    }
}

#[test]
fn serve_writes_an_onboard_file_fly_loads_with_the_scenario_hold() {
    let loaded = testbed_config::load_scenario(&configs().join("scenarios/station-keep.toml"))
        .expect("station-keep loads");
    let dir = tempfile::tempdir().expect("tempdir");
    let serve = Serve::prepare(
        &loaded,
        ServeOptions {
            dir: dir.path().to_path_buf(),
            duration_s: Some(1.0),
            control_priority: 0,
            pwm_priority: 0,
            reel_priority: None,
            plant_priority: 0,
            vision: None,
            plant_thrust_scale: None,
            signed: false,
            operator: false,
            start_at: None,
        },
    )
    .expect("serve sets up");
    let sims = serve.simulators();
    assert_eq!(sims.len(), 1);
    let onboard = OnboardConfig::load(&sims[0].onboard_file).expect("the on-board file loads");
    assert_eq!(onboard.simulator, 1);
    assert!(onboard.profile.is_none());
    let reference = onboard.reference.expect("a [reference]");
    assert_eq!(reference.initial, loaded.scenario.simulators[0].initial);
    assert_eq!(reference.motion, loaded.scenario.simulators[0].reference);
    assert!(onboard.heartbeat.channel);
    assert!(
        onboard
            .valves
            .channel
            .expect("valve channel")
            .socket
            .exists()
    );
    assert!(onboard.gyro.port.exists(), "the gyro pty");
    assert_eq!(onboard.log_dir, sims[0].log_dir);
    assert_eq!(onboard.realtime.control_priority, 0);
}

fn options(dir: &Path) -> ServeOptions {
    ServeOptions {
        dir: dir.to_path_buf(),
        duration_s: None,
        control_priority: 0,
        pwm_priority: 0,
        reel_priority: None,
        plant_priority: 0,
        vision: None,
        plant_thrust_scale: None,
        signed: false,
        operator: false,
        start_at: None,
    }
}

#[test]
fn serve_writes_each_formation_program_its_profile_and_its_reels_port() {
    let loaded = testbed_config::load_scenario(&configs().join("scenarios/floor-deploy-2.toml"))
        .expect("floor-deploy-2 loads");
    let dir = tempfile::tempdir().expect("tempdir");
    let serve = Serve::prepare(&loaded, options(dir.path())).expect("serve sets up");
    let sims = serve.simulators();
    assert_eq!(sims.len(), 3);
    let mut ports = Vec::new();
    for sim in sims {
        let onboard = OnboardConfig::load(&sim.onboard_file).expect("the on-board file loads");
        assert!(onboard.reference.is_none(), "a formation flies its profile");
        let profile = onboard.profile.expect("a profile");
        let text = std::fs::read_to_string(&profile).expect("the profile is written");
        let parsed = guidance::profile::parse_profile(&text).expect("the profile parses");
        assert_eq!(parsed.header.simulator_id, sim.id);
        let port = onboard.reel.expect("a reel port").port;
        assert!(port.exists(), "the served reel's pty {}", port.display());
        ports.push(port);
    }
    ports.sort();
    ports.dedup();
    assert_eq!(ports.len(), 3, "each simulator its own reel");
}

#[test]
fn serve_refuses_a_reel_bench_and_a_start_instant_gone_by() {
    let bench = testbed_config::load_scenario(&configs().join("scenarios/reel-bench.toml"))
        .expect("reel-bench loads");
    let dir = tempfile::tempdir().expect("tempdir");
    let err = Serve::prepare(&bench, options(dir.path())).expect_err("a bench is refused");
    assert!(err.to_string().contains("reel bench"), "{err}");

    let keep = testbed_config::load_scenario(&configs().join("scenarios/station-keep.toml"))
        .expect("station-keep loads");
    let mut late = options(dir.path());
    late.start_at = Some(std::time::SystemTime::now() - std::time::Duration::from_secs(5));
    let serve = Serve::prepare(&keep, late).expect("serve sets up");
    let stop = std::sync::atomic::AtomicBool::new(false);
    let err = serve
        .run(&stop)
        .expect_err("a start instant gone by is refused");
    assert!(err.to_string().contains("passed"), "{err}");
}

#[test]
fn a_signed_run_writes_a_private_key_every_onboard_file_names() {
    use std::os::unix::fs::PermissionsExt;
    let loaded = testbed_config::load_scenario(&configs().join("scenarios/floor-deploy-2.toml"))
        .expect("floor-deploy-2 loads");
    let dir = tempfile::tempdir().expect("tempdir");
    let mut signed = options(dir.path());
    signed.signed = true;
    let serve = Serve::prepare(&loaded, signed).expect("serve sets up");
    let key = dir.path().join("link.key");
    let mode = std::fs::metadata(&key)
        .expect("link.key")
        .permissions()
        .mode()
        & 0o777;
    assert_eq!(mode, 0o600, "the key is readable by others");
    ground_link::signing::LinkKey::load(&key).expect("the key loads");
    let mut link_ids = Vec::new();
    for sim in serve.simulators() {
        let onboard = OnboardConfig::load(&sim.onboard_file).expect("the on-board file loads");
        let signing = onboard.ground_link.signing.expect("signed");
        assert_eq!(signing.key_file, key);
        link_ids.push(signing.link_id);
    }
    link_ids.sort_unstable();
    link_ids.dedup();
    assert_eq!(link_ids.len(), 3, "each program its own signing link id");
}

#[test]
fn a_plant_thrust_scale_changes_the_served_plant_only() {
    let loaded = testbed_config::load_scenario(&configs().join("scenarios/floor-deploy-2.toml"))
        .expect("floor-deploy-2 loads");
    for bad in [0.0, -0.9, f64::NAN, f64::INFINITY, 2.5] {
        let err = sim_backend::serve::with_plant_thrust_scale(&loaded, bad).expect_err("refused");
        assert!(err.to_string().contains("plant deviation"), "{bad}: {err}");
    }
    let weak = sim_backend::serve::with_plant_thrust_scale(&loaded, 0.9).expect("0.9 is usable");
    for sim in &weak.scenario.simulators {
        assert_eq!(
            sim.true_thrust_scale,
            Some(vec![0.9; 8]),
            "simulator {}",
            sim.id
        );
    }
    assert_eq!(weak.rig, loaded.rig, "the rig itself is not changed");
    assert_eq!(weak.sources, loaded.sources, "nor the files as read");

    // What the programs are given is the same with and without it.
    let plain = tempfile::tempdir().expect("tempdir");
    let deviated = tempfile::tempdir().expect("tempdir");
    let _a = Serve::prepare(&loaded, options(plain.path())).expect("serve sets up");
    let _b = Serve::prepare(
        &loaded,
        ServeOptions {
            plant_thrust_scale: Some(0.9),
            ..options(deviated.path())
        },
    )
    .expect("serve sets up with the deviation");
    for id in 1..=3 {
        let read = |d: &Path, f: String| std::fs::read_to_string(d.join(f)).expect("written");
        let profile = format!("profile-sim{id}.csv");
        assert_eq!(
            read(plain.path(), profile.clone()),
            read(deviated.path(), profile),
            "simulator {id}'s profile"
        );
        let onboard = |d: &Path| {
            let path = d.join(format!("onboard-sim{id}.toml"));
            OnboardConfig::load(&path).expect("loads")
        };
        let (a, b) = (onboard(plain.path()), onboard(deviated.path()));
        assert_eq!(a.rig, b.rig, "simulator {id}'s rig file");
        assert_eq!(a.gains, b.gains, "simulator {id}'s gains file");
        assert_eq!(
            a.rig.canonicalize().ok(),
            configs().join("rig.toml").canonicalize().ok(),
            "simulator {id} flies the shipped rig file"
        );
    }
    // A factor on top of the scenario's own: each product is bounded too.
    let strong = sim_backend::serve::with_plant_thrust_scale(&loaded, 2.0).expect("2.0");
    assert!(sim_backend::serve::with_plant_thrust_scale(&strong, 1.5).is_err());
}
