//! A floor experiment from rest (configs/scenarios/floor-spinup.toml, 110 s): three tethered
//! simulators at rest with the lines laid out spin up to 0.35 rad/s, then deploy as
//! floor-deploy-2 does. On seeds 1-5: no line goes slack, the true tension never falls below
//! the reel's minimum, no simulator goes safe, and the deployment meets floor-deploy-2's
//! bounds (tests/tests/formation_deployment.rs).

use sim_backend::runner::summarise_scenario;
use std::path::PathBuf;
use testbed_config::LoadedScenario;

fn scenario_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/floor-spinup.toml")
}

fn load() -> LoadedScenario {
    testbed_config::load_scenario(&scenario_path()).expect("floor-spinup loads")
}

#[test]
fn the_scenario_starts_at_rest_and_spins_up_to_floor_deploy_2s_start() {
    let loaded = load();
    let d = loaded.scenario.deployment.as_ref().expect("a deployment");
    assert_eq!(d.spin_up_from_rad_s, 0.0, "at rest");
    assert_eq!(d.spin_start_rad_s, 0.35);
    assert_eq!(d.lambda_start * d.r0_m, 0.55);
    let reel_min_n = loaded.rig.reel.as_ref().expect("reel").limits.tension_min_n;
    let plan = guidance::plan::plan(&loaded, None).expect("plans");
    let first = &plan.simulators[0].samples[0];
    assert_eq!(first.rate_rad_s, 0.0);
    assert_eq!(first.velocity_m_s, [0.0, 0.0]);
    // The command is held above the reel's minimum, and the push balances it.
    assert!(first.tension_n > reel_min_n, "{first:?}");
    assert!(
        (first.ff_radial_n - 3f64.sqrt() * first.tension_n).abs() < 1e-12,
        "{first:?}"
    );
    // By the deployment's start the spin holds the tension alone: no push.
    let at_sd = plan.simulators[0]
        .samples
        .iter()
        .find(|s| s.t_s >= d.schedule.t_sd_s)
        .expect("a sample at t_sd");
    assert!((at_sd.rate_rad_s - 0.35).abs() < 1e-3, "{at_sd:?}");
    assert_eq!(at_sd.ff_radial_n, 0.0, "{at_sd:?}");
}

#[test]
fn without_a_held_tension_command_a_start_from_rest_is_refused_at_arming() {
    let mut loaded = load();
    if let Some(d) = loaded.scenario.deployment.as_mut() {
        d.min_tension_command_n = None;
    }
    let err = summarise_scenario(&loaded, false, true)
        .expect_err("a zero tension command at rest is refused")
        .to_string();
    assert!(err.contains("outside the reel's"), "{err}");
}

#[test]
fn floor_spinup_spins_up_from_rest_and_deploys_without_slack_on_seeds_1_to_5() {
    let mut loaded = load();
    let reel_min_n = loaded.rig.reel.as_ref().expect("reel").limits.tension_min_n;
    for seed in 1..=5 {
        loaded.scenario.seed = seed;
        let summary = summarise_scenario(&loaded, false, true).expect("the run flies");
        for s in &summary.simulators {
            assert_eq!(
                s.safe_mode, None,
                "seed {seed}: simulator {} went safe",
                s.id
            );
            assert_eq!(s.floor_contacts, 0, "seed {seed}: simulator {}", s.id);
        }
        let f = summary.formation.expect("formation figures");
        eprintln!(
            "seed {seed}: slack {}, min tension {:?} N, pos {:.4} m, theta {:.4} rad, \
             tension err {:.4} N, air {:.4}",
            f.slack_events,
            f.min_tension_n,
            f.pos_err_rms_m,
            f.theta_err_rms_rad,
            f.tension_err_rms_n,
            f.air_used_fraction
        );
        assert_eq!(f.slack_events, 0, "seed {seed}: {f:?}");
        assert_eq!(f.reel_slack_events, 0, "seed {seed}: {f:?}");
        let min_tension_n = f.min_tension_n.expect("the lines' tension was measured");
        assert!(min_tension_n >= reel_min_n, "seed {seed}: {f:?}");
        // floor-deploy-2's bounds.
        assert!(f.tension_err_rms_n <= 0.1, "seed {seed}: {f:?}");
        assert!(f.theta_err_rms_rad <= 0.0175, "seed {seed}: {f:?}");
        assert!(f.pos_err_rms_m <= 0.02, "seed {seed}: {f:?}");
        assert!(f.min_floor_margin_m >= 0.2, "seed {seed}: {f:?}");
        assert!(f.air_used_fraction < 1.0, "seed {seed}: {f:?}");
        assert!((f.final_radius_m - 0.8).abs() < 0.01, "seed {seed}: {f:?}");
        assert!(f.max_radius_m < 0.83, "seed {seed}: {f:?}");
        assert_eq!(f.unconverged_tether_steps, 0, "seed {seed}: {f:?}");
        assert!(f.tether_elements_min >= 15, "seed {seed}: {f:?}");
    }
}
