//! `sim-backend compare` on real-time HIL flights of floor-deploy-2 (docs/compare.md): with
//! the plant the scenario describes, every difference between the flight's on-board view and
//! its lockstep simulation lies within the spread of the lockstep runs at seeds 21-24; with
//! the served thrusts 10 % weak (`hil --plant-thrust-scale 0.9`, which the scenario, the
//! rig file and the flight software do not know), the thrust and position figures are
//! outside it.
//!
//! Real time, three `fly` processes and serve on two cores: the real-time nextest group,
//! with every test thread (.config/nextest.toml). Needs `firmware-host` built next to this
//! test's executable (`cargo build --profile test -p firmware-host -p sim-backend`).

mod rt_common;
use rt_common::{PRIORITIES, firmware, repo};
use serde_json::Value;
use std::path::Path;
use std::process::{Command, Stdio};

/// The shortened flight: the spin-up (0-20 s), the hold at the start spin and the first
/// 10 s of the deployment, as the HIL test of floor-deploy-2 flies it.
const SHORT_S: f64 = 35.0;

/// Fly floor-deploy-2 in real time for SHORT_S with `extra` hil flags into `out`.
fn fly_hil(out: &Path, extra: &[&str]) -> Value {
    let status = Command::new(env!("CARGO_BIN_EXE_sim-backend"))
        .args(["--log", "warn", "hil"])
        .arg(repo().join("configs/scenarios/floor-deploy-2.toml"))
        .arg("--out")
        .arg(out)
        .arg("--firmware")
        .arg(firmware())
        .args(["--duration-s", &SHORT_S.to_string()])
        .args(PRIORITIES)
        .args(extra)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(out.join("hil.log")).expect("hil log"))
        .status()
        .expect("run sim-backend hil");
    let log = std::fs::read_to_string(out.join("hil.log")).unwrap_or_default();
    assert!(status.success(), "hil failed ({status}):\n{log}");
    let text = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
    let s: Value = serde_json::from_str(&text).expect("summary.json is JSON");
    // How the real-time run went, for reading a comparison that failed.
    let rt = &s["realtime"];
    eprintln!(
        "hil {extra:?}: {} late plant steps (max {} ms), {} late valve edges, formation {}",
        rt["late_steps"],
        rt["max_step_lateness_ms"],
        rt["links"]["valve_edges_late"],
        s["formation"]
    );
    s
}

/// `sim-backend compare <run dir>` (the scenario found from the logs), its compare.json.
fn compare(run: &Path) -> Value {
    let out = run.join("compare");
    let output = Command::new(env!("CARGO_BIN_EXE_sim-backend"))
        .args(["compare", "--quiet", "--spread-seeds", "21-24", "--out"])
        .arg(&out)
        .arg(run)
        .output()
        .expect("run sim-backend compare");
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "compare failed: {}\n{stdout}",
        String::from_utf8_lossy(&output.stderr)
    );
    eprintln!("{stdout}");
    for f in [
        "compare.md",
        "compare.csv",
        "summary.json",
        "compare_trajectory.png",
        "compare_theta.png",
        "compare_tension.png",
        "compare_thrust.png",
    ] {
        assert!(out.join(f).is_file(), "compare wrote no {f}");
    }
    let text = std::fs::read_to_string(out.join("compare.json")).expect("compare.json");
    serde_json::from_str(&text).expect("compare.json is JSON")
}

fn row<'a>(c: &'a Value, quantity: &str) -> &'a Value {
    c["rows"]
        .as_array()
        .and_then(|rows| rows.iter().find(|r| r["quantity"] == quantity))
        .unwrap_or_else(|| panic!("no row `{quantity}` in {c}"))
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

#[test]
fn floor_deploy_2_in_real_time_with_the_scenario_s_plant_lies_within_the_seeds_spread() {
    let dir = tempfile::tempdir().expect("tempdir");
    let s = fly_hil(dir.path(), &[]);
    assert!(
        s["realtime"]["plant_thrust_scale"].is_null(),
        "{}",
        s["realtime"]
    );
    let c = compare(dir.path());
    assert_eq!(c["simulation_seed"], 21);
    let summary: Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("compare/summary.json")).expect("summary"),
    )
    .expect("summary is JSON");
    assert_eq!(
        summary["seed"], 21,
        "the simulation flies the scenario's seed"
    );
    assert!(
        summary["formation"]["pos_err_rms_m"].as_f64().is_some(),
        "the simulation's summary.json has the formation's figures: {summary}"
    );
    for r in c["rows"].as_array().expect("rows") {
        let samples = r["experiment"]["samples"].as_u64().unwrap_or(0);
        assert!(samples > 1000, "compared on {samples} samples: {r}");
        // Within the spread, with a quarter's margin: a single flight against the largest
        // of six pairs of seeds, and a real-time run has small biases of its own (its late
        // valve edges). Measured: RMS at most 0.81 (net impulse 0.58 to 1.00 over three
        // flights), max at most 0.99 (1.03 on a 110 s flight).
        assert!(f(&r["rms_ratio"]) <= 1.25, "RMS outside the spread: {r}");
        assert!(f(&r["max_ratio"]) <= 1.25, "max outside the spread: {r}");
    }
}

#[test]
fn floor_deploy_2_in_real_time_with_thrusts_10_percent_weak_is_outside_the_seeds_spread() {
    let dir = tempfile::tempdir().expect("tempdir");
    let s = fly_hil(dir.path(), &["--plant-thrust-scale", "0.9"]);
    assert_eq!(f(&s["realtime"]["plant_thrust_scale"]), 0.9);
    let c = compare(dir.path());
    // The thrust the programs commanded: more than the simulation's throughout, well
    // outside what another seed makes of it (three flights measured 8.8 to 10.7 times the
    // seeds' spread of the mean; the scenario's plant 3.0 and 3.9), and the momentum they
    // meant to give (net impulse) apart by more than any two seeds' (RMS 2.3 to 2.9 times
    // the spread's; the scenario's plant 0.58 and 0.67).
    let thrust = row(&c, "thrust");
    assert!(
        f(&thrust["experiment"]["mean"]) > 0.0,
        "weak thrusters need more: {thrust}"
    );
    assert!(f(&thrust["mean_ratio"]) >= 5.0, "thrust: {thrust}");
    let net = row(&c, "net_impulse");
    assert!(f(&net["rms_ratio"]) >= 1.8, "net impulse: {net}");
    assert!(net["max_outside"] == true, "net impulse: {net}");
    // Position: the bodies lag their profile more than in the simulation, on average more
    // than between seeds (3.4 to 5.3 times measured; the scenario's plant 0.64 and 0.96).
    // The distance between the experiment's and the simulation's estimates is not
    // asserted: the loops make up for the weak thrusters, and it stays near the seeds'
    // spread (RMS 0.89 to 1.10 of it; docs/compare.md).
    let err = row(&c, "position_error");
    assert!(
        f(&err["experiment"]["mean"]) > 0.0,
        "weak thrusters track worse: {err}"
    );
    assert!(f(&err["mean_ratio"]) >= 2.0, "position error: {err}");
}
