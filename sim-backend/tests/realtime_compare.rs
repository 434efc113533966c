//! `sim-backend compare` on real-time HIL flights of floor-deploy-2 (docs/compare.md): with
//! the plant the scenario describes, every difference between the flight's on-board view and
//! its lockstep simulation lies within the spread of the lockstep runs at seeds 21-24; with
//! the served thrusts 10 % weak (`hil --plant-thrust-scale 0.9`, which the scenario, the
//! rig file and the flight software do not know), the thrust and impulse figures are
//! outside it (position is not: the floor-slope estimate's feed-forward and the loops make
//! up for the weak thrusters; docs/compare.md).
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
        "compare_floor_accel.png",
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
        // The held window is the first 10 s of Running (about 500 cycles of three bodies).
        let least = if r["quantity"] == "position_held" {
            300
        } else {
            1000
        };
        assert!(samples > least, "compared on {samples} samples: {r}");
        // Within the spread, with a margin: a single flight against the largest of six
        // pairs of seeds, and a real-time run has small biases of its own (its late valve
        // edges). Measured with the floor-slope estimate over three flights (the hold
        // aligned to the flight's release): the largest RMS ratio 1.04, 1.13 and 1.05 (the
        // held window's position, the impulse, the net impulse), the largest max ratio 1.28,
        // 0.98 and 1.07 (the tension: one sample, and 1.35 seen before).
        assert!(f(&r["rms_ratio"]) <= 1.3, "RMS outside the spread: {r}");
        assert!(f(&r["max_ratio"]) <= 1.5, "max outside the spread: {r}");
    }
    // The simulation releases its floor acceleration when the flight did (within a cycle
    // of 0.06 s; without the alignment it released 0.42-0.48 s earlier).
    for t in c["timing"].as_array().expect("timing") {
        let (e, s) = (
            f(&t["experiment_floor_released_s"]),
            f(&t["simulation_floor_released_s"]),
        );
        assert!(
            (e - s).abs() <= 0.061,
            "floor acceleration released apart: {t}"
        );
    }
}

#[test]
fn floor_deploy_2_in_real_time_with_thrusts_10_percent_weak_is_outside_the_seeds_spread() {
    let dir = tempfile::tempdir().expect("tempdir");
    let s = fly_hil(dir.path(), &["--plant-thrust-scale", "0.9"]);
    assert_eq!(f(&s["realtime"]["plant_thrust_scale"]), 0.9);
    let c = compare(dir.path());
    // The thrust the programs commanded: more than the simulation's throughout, well
    // outside what another seed makes of it (three flights with the floor-slope estimate
    // measured 6.5, 8.0 and 7.8 times the seeds' spread of the mean; the scenario's plant
    // 0.1, 0.4 and 1.5), the impulse (RMS 1.6, 1.8 and 2.3 times the spread's; the
    // scenario's plant 0.8, 1.1 and 0.7) and the momentum they meant to give (net
    // impulse: RMS 1.9, 1.8 and 1.7, max 1.5, 1.6 and 1.4 times; the scenario's plant RMS
    // 0.9, 0.6 and 1.05, max at most 0.84).
    let thrust = row(&c, "thrust");
    assert!(
        f(&thrust["experiment"]["mean"]) > 0.0,
        "weak thrusters need more: {thrust}"
    );
    assert!(f(&thrust["mean_ratio"]) >= 4.5, "thrust: {thrust}");
    let impulse = row(&c, "impulse");
    assert!(f(&impulse["rms_ratio"]) >= 1.3, "impulse: {impulse}");
    let net = row(&c, "net_impulse");
    assert!(f(&net["rms_ratio"]) >= 1.4, "net impulse: {net}");
    assert!(net["max_outside"] == true, "net impulse: {net}");
    // Position is not asserted: with the floor-slope estimate the loops and the
    // feed-forward make up for the weak thrusters. The tracking error's mean is within the
    // spread (0.77, 0.48, 0.97 of it), so is the estimates' distance (RMS 0.85, 0.96,
    // 0.94), and the distance while the floor acceleration is still held is only a little
    // above it (RMS 1.26, 1.14, 1.22; the scenario's plant 1.04, 1.00, 0.74), too close to
    // tell the two apart (docs/compare.md). The floor-acceleration estimate does not show
    // it either (RMS 0.61, 0.80, 0.60): the weak thrusters' lost force turns with the
    // body, and only a tenth of the tilt's feed-forward is steady in the floor frame.
}
