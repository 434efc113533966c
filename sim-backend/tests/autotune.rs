//! Relay auto-tuning (docs/tuning.md "Relay auto-tuning"), from a gains file with a fifth of
//! the shipped reel and attitude gains (configs/tests/gains-fifth.toml), with no hand
//! retuning:
//!
//! - the reel's relays (speed loop, then tension loop, on the bench twin) propose gains that
//!   take the bench's 0.5 -> 2.0 N step with at most 10 % overshoot, settled within 0.5 s,
//!   and fly floor-deploy-2 in lockstep within the bounds of
//!   tests/tests/formation_deployment.rs;
//! - the attitude relay (through the flight software's attitude cycles) proposes gains with
//!   which a 30 degree heading step overshoots by at most 10 % and settles within 15 s;
//! - an excursion beyond the allowed one aborts (the reel braked, the simulator in SafeHold);
//! - the same seed gives the same output.

use reel_driver::relay::RelayLoop;
use sim_backend::autotune::config::AutotuneConfig;
use sim_backend::autotune::{
    AutotuneError, AutotuneOptions, Proposal, TunedLoop, attitude_proposal, attitude_relay,
    heading_step, proposed_gains_text, reel_bench_figures, reel_proposal, reel_relay, run_autotune,
    speed_gains,
};
use sim_backend::devices::Lockstep;
use sim_backend::runner::run_scenario_with_feeds;
use std::path::PathBuf;
use std::sync::OnceLock;
use testbed_config::{Gains, LoadedScenario};
use tuning::rules::Rule;

fn configs() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs")
}

fn config() -> AutotuneConfig {
    AutotuneConfig::load(&configs().join("autotune.toml")).expect("autotune.toml loads")
}

fn fifth() -> Gains {
    testbed_config::load_gains(&configs().join("tests/gains-fifth.toml"))
        .expect("the fixture loads")
        .0
}

fn scenario(name: &str) -> LoadedScenario {
    testbed_config::load_scenario(&configs().join("scenarios").join(name)).expect("scenario")
}

/// The reel's proposal from the fifth gains (Tyreus-Luyben), shared by the tests.
fn reel_tuned() -> &'static (Proposal, Gains) {
    static TUNED: OnceLock<(Proposal, Gains)> = OnceLock::new();
    TUNED.get_or_init(|| {
        let cfg = config();
        let bench = scenario("reel-bench.toml");
        let gains = fifth();
        let (spec, record) =
            reel_relay(&bench, &gains, &cfg.reel, RelayLoop::Speed).expect("speed relay");
        let speed = speed_gains(
            &record.identify(&spec).expect("speed loop"),
            Rule::TyreusLuyben,
        )
        .expect("speed gains");
        let (spec, record) =
            reel_relay(&bench, &gains, &cfg.reel, RelayLoop::Tension).expect("tension relay");
        let id = record.identify(&spec).expect("tension loop");
        let (_, proposal, notes) =
            reel_proposal(&bench, &gains, &cfg.reel, &id, &speed, Rule::TyreusLuyben)
                .expect("proposal");
        eprintln!("reel: {id:?}\n  {proposal:?}\n  {notes:?}");
        let tuned = proposal.apply(&gains);
        (proposal, tuned)
    })
}

/// The attitude proposal from the fifth gains (Tyreus-Luyben).
fn attitude_tuned() -> &'static (Proposal, Gains) {
    static TUNED: OnceLock<(Proposal, Gains)> = OnceLock::new();
    TUNED.get_or_init(|| {
        let cfg = config();
        let hold = scenario("station-keep.toml");
        let gains = fifth();
        let (spec, record) = attitude_relay(&hold, &gains, &cfg.attitude).expect("relay");
        let id = record.identify(&spec).expect("attitude loop");
        let (_, proposal, notes) =
            attitude_proposal(&hold.rig, &gains, &cfg.attitude, &id, Rule::TyreusLuyben)
                .expect("proposal");
        eprintln!("attitude: {id:?}\n  {proposal:?}\n  {notes:?}");
        (proposal, proposal.apply(&gains))
    })
}

#[test]
fn the_reel_proposal_takes_the_bench_step_within_10_pct_and_half_a_second() {
    let (proposal, tuned) = reel_tuned();
    let dir = tempfile::tempdir().expect("temp dir");
    let f = reel_bench_figures(&scenario("reel-bench.toml"), tuned, dir.path()).expect("bench");
    eprintln!("bench with the proposal {proposal:?}: {f:?}");
    assert!(f.step_overshoot_pct <= 10.0, "{f:?}");
    assert!(f.step_settle_s <= 0.5, "{f:?}");
    // The stiff-line bound holds: kp / drum radius at most the configured loop gain.
    let rig = scenario("reel-bench.toml").rig.reel.expect("reel");
    let Proposal::Reel { kp_nm_per_n, .. } = *proposal else {
        panic!("a reel proposal");
    };
    assert!(kp_nm_per_n / rig.drum_radius_m <= config().reel.loop_gain_limit + 1e-9);
    // And the fifth gains alone do not: the tuning is what makes the difference.
    let slow =
        reel_bench_figures(&scenario("reel-bench.toml"), &fifth(), dir.path()).expect("bench");
    assert!(slow.step_settle_s > 0.5, "{slow:?}");
}

#[test]
fn the_reel_proposal_flies_floor_deploy_2_within_its_bounds() {
    let (_, tuned) = reel_tuned();
    let mut loaded = scenario("floor-deploy-2.toml");
    loaded.gains = tuned.clone();
    let dir = tempfile::tempdir().expect("temp dir");
    let mut feeds =
        |id: u8, lockstep: &Lockstep| -> Result<Box<dyn rig_api::PositionFeed>, String> {
            Ok(Box::new(lockstep.feed(id)))
        };
    let out = run_scenario_with_feeds(&loaded, dir.path(), &mut |_| {}, &mut feeds)
        .expect("the deployment runs");
    for s in &out.summary.simulators {
        assert_eq!(s.safe_mode, None, "simulator {} went safe", s.id);
        assert_eq!(s.floor_contacts, 0, "simulator {} touched an edge", s.id);
    }
    let two = out.summary.formation.expect("formation figures");
    eprintln!("floor-deploy-2 with the reel proposal: {two:?}");
    // The bounds of tests/tests/formation_deployment.rs.
    assert!(two.tension_err_rms_n <= 0.1, "{two:?}");
    assert!(two.theta_err_rms_rad <= 0.0175, "{two:?}");
    assert!(two.pos_err_rms_m <= 0.02, "{two:?}");
    assert_eq!(two.slack_events, 0, "{two:?}");
    assert!(two.min_floor_margin_m >= 0.2, "{two:?}");
    assert!((two.final_radius_m - 0.8).abs() < 0.01, "{two:?}");
    assert!(two.max_radius_m < 0.83, "{two:?}");
    assert_eq!(two.unconverged_tether_steps, 0, "{two:?}");
}

#[test]
fn the_attitude_proposal_takes_a_30_degree_step_within_10_pct_and_15_s() {
    let (proposal, tuned) = attitude_tuned();
    let (f, _) =
        heading_step(&scenario("station-keep.toml"), tuned, 30.0, 40.0).expect("heading step");
    eprintln!("30 deg step with {proposal:?}: {f:?}");
    assert!(f.overshoot_pct <= 10.0, "{f:?}");
    let settle = f.settling_time_s.expect("settles within the run");
    assert!(settle <= 15.0, "{f:?}");
}

#[test]
fn an_excursion_beyond_its_bound_aborts_the_experiment_into_the_safe_state() {
    let mut cfg = config();
    cfg.reel.max_excursion_n = 0.02;
    match reel_relay(
        &scenario("reel-bench.toml"),
        &fifth(),
        &cfg.reel,
        RelayLoop::Tension,
    ) {
        Err(AutotuneError::Aborted(why)) => assert!(why.contains("safe state"), "{why}"),
        other => panic!("expected an abort, got {other:?}"),
    }
    let mut cfg = config();
    cfg.attitude.max_excursion_deg = 0.2;
    match attitude_relay(&scenario("station-keep.toml"), &fifth(), &cfg.attitude) {
        Err(AutotuneError::Aborted(why)) => assert!(why.contains("TuningExcursion"), "{why}"),
        other => panic!("expected an abort, got {other:?}"),
    }
}

#[test]
fn the_same_seed_gives_the_same_output() {
    let cfg = config();
    let bench = scenario("reel-bench.toml");
    let a = reel_relay(&bench, &fifth(), &cfg.reel, RelayLoop::Tension).expect("relay");
    let b = reel_relay(&bench, &fifth(), &cfg.reel, RelayLoop::Tension).expect("relay");
    assert_eq!(a.1.error, b.1.error);
    let hold = scenario("station-keep.toml");
    let a = attitude_relay(&hold, &fifth(), &cfg.attitude).expect("relay");
    let b = attitude_relay(&hold, &fifth(), &cfg.attitude).expect("relay");
    assert_eq!(a.1.error, b.1.error);
    assert_eq!(a.1.identify(&a.0).ok(), b.1.identify(&b.0).ok());
}

#[test]
fn the_command_writes_a_proposal_that_keeps_the_files_comments_and_layout() {
    let dir = tempfile::tempdir().expect("temp dir");
    let input = configs().join("tests/gains-fifth.toml");
    let out = run_autotune(&AutotuneOptions {
        tuned_loop: TunedLoop::Attitude,
        gains: input.clone(),
        config: configs().join("autotune.toml"),
        rule: Rule::TyreusLuyben,
        out_dir: dir.path().to_path_buf(),
        seed: None,
        check: false,
    })
    .expect("autotune runs");
    let before = std::fs::read_to_string(&input).expect("input");
    let after = std::fs::read_to_string(&out.proposed_gains).expect("proposal");
    let (b, a): (Vec<&str>, Vec<&str>) = (before.lines().collect(), after.lines().collect());
    assert_eq!(b.len(), a.len());
    let changed: Vec<(&str, &str)> = b
        .iter()
        .zip(&a)
        .filter(|(x, y)| x != y)
        .map(|(x, y)| (*x, *y))
        .collect();
    assert_eq!(changed.len(), 3, "{changed:?}");
    for (old, new) in changed {
        let key = old.split('=').next().unwrap_or_default().trim();
        assert!(
            ["kp_nm_per_rad", "ki_nm_per_rad_s", "kd_nm_s_per_rad"].contains(&key),
            "{old} -> {new}"
        );
        // The trailing comment stays.
        assert_eq!(
            old.split('#').nth(1),
            new.split('#').nth(1),
            "{old} -> {new}"
        );
    }
    let json: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("autotune.json")).expect("json"),
    )
    .expect("json parses");
    assert_eq!(json["rule"], "tl");
    assert!(
        json["identified"]["ultimate_gain"]
            .as_f64()
            .is_some_and(|k| k > 0.0)
    );
    assert!(dir.path().join("relay_attitude.png").is_file());
}

#[test]
fn the_reel_proposal_changes_only_its_keys_and_keeps_the_comment_lines_above_them() {
    let (proposal, _) = reel_tuned();
    let input = configs().join("tests/gains-fifth.toml");
    let before = std::fs::read_to_string(&input).expect("input");
    let after = proposed_gains_text(&before, proposal, &input).expect("proposal");
    let (b, a): (Vec<&str>, Vec<&str>) = (before.lines().collect(), after.lines().collect());
    assert_eq!(b.len(), a.len(), "{after}");
    let keys = [
        "kp_nm_per_n",
        "ki_nm_per_n_s",
        "kd_nm_s_per_n",
        "drum_damping_nm_s_per_m",
        "kp_nm_s_per_m",
        "ki_nm_per_m",
    ];
    for (old, new) in b.iter().zip(&a).filter(|(x, y)| x != y) {
        let key = old.split('=').next().unwrap_or_default().trim();
        assert!(keys.contains(&key), "{old} -> {new}");
        assert_eq!(
            old.split('#').nth(1),
            new.split('#').nth(1),
            "{old} -> {new}"
        );
    }
    // [reel.inner] has the same key names as [reel.tension]: it is left alone.
    let inner = |text: &str| {
        let start = text.find("[reel.inner]").expect("inner table");
        text[start..start + 120].to_string()
    };
    assert_eq!(inner(&before), inner(&after));
}
