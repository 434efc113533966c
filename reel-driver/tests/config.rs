//! The reel's configuration: bad values are refused with their key; calibration written into
//! the shipped rig file keeps its comments and still loads.

use reel_driver::calibration::{Gauge, write_calibration};
use std::path::{Path, PathBuf};
use testbed_config::reel::GaugeCalibration;

fn shipped(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../configs")
        .join(name)
}

fn rig_with(from: &str, to: &str) -> String {
    let text = std::fs::read_to_string(shipped("rig.toml")).expect("rig.toml");
    assert!(text.contains(from), "`{from}` not in rig.toml");
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("rig.toml");
    std::fs::write(&path, text.replacen(from, to, 1)).expect("write");
    match testbed_config::load_rig(&path) {
        Ok(_) => String::new(),
        Err(e) => e.to_string(),
    }
}

#[test]
fn shipped_reel_sections_load() {
    let (rig, _) = testbed_config::load_rig(&shipped("rig.toml")).expect("rig");
    assert!(rig.reel.is_some());
    let (gains, _) = testbed_config::load_gains(&shipped("gains.toml")).expect("gains");
    assert!(gains.reel.is_some());
    let bench =
        testbed_config::load_scenario(&shipped("scenarios/reel-bench.toml")).expect("bench");
    assert!(bench.scenario.reel_bench.is_some());
}

#[test]
fn bad_reel_values_name_their_key() {
    let e = rig_with("tension_min_n = 0.3", "tension_min_n = 0.0");
    assert!(e.contains("reel.limits.tension_min_n"), "{e}");
    let e = rig_with("inner_tension_min_n = 0.2", "inner_tension_min_n = -1.0");
    assert!(e.contains("reel.limits.inner_tension_min_n"), "{e}");
    let e = rig_with("response_timeout_ms = 8", "response_timeout_ms = 50");
    assert!(e.contains("reel.link.response_timeout_ms"), "{e}");
    // The reel controller's link watchdog (the valves' one reads `= 100.0`).
    let e = rig_with("watchdog_timeout_ms = 100 ", "watchdog_timeout_ms = 5 ");
    assert!(e.contains("reel.link.watchdog_timeout_ms"), "{e}");
    let e = rig_with("slack_tension_n = 0.15", "slack_tension_n = 0.5");
    assert!(e.contains("reel.limits.slack_tension_n"), "{e}");
}

#[test]
fn calibration_written_into_the_shipped_rig_file_keeps_comments_and_loads() {
    let original = std::fs::read_to_string(shipped("rig.toml")).expect("rig.toml");
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("rig.toml");
    std::fs::write(&path, &original).expect("copy");
    let cal = GaugeCalibration {
        offset_counts: 2013.25,
        scale_counts_per_n: 1994.5,
    };
    write_calibration(&path, Gauge::B, &cal).expect("write");
    let written = std::fs::read_to_string(&path).expect("read back");
    // Every comment line survives.
    for line in original.lines().filter(|l| l.trim_start().starts_with('#')) {
        assert!(written.contains(line), "lost comment: {line}");
    }
    let (rig, _) = testbed_config::load_rig(&path).expect("still valid");
    let reel = rig.reel.expect("reel");
    assert_eq!(reel.gauge_b, cal);
    let (shipped_rig, _) = testbed_config::load_rig(&shipped("rig.toml")).expect("rig");
    let shipped_reel = shipped_rig.reel.expect("reel");
    assert_eq!(reel.gauge_a, shipped_reel.gauge_a);
    assert_eq!(reel.gauge_c, shipped_reel.gauge_c);
}
