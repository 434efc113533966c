//! A lockstep scenario with the same seed gives the same output, bit for bit.

use sim_backend::runner::run_scenario;
use std::path::Path;

fn summary_without_wall_time(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json");
    let mut v: serde_json::Value = serde_json::from_str(&text).expect("valid JSON");
    let obj = v.as_object_mut().expect("summary is an object");
    assert!(
        obj.remove("wall_time_s").is_some(),
        "wall_time_s is part of the contract"
    );
    obj.remove("speedup");
    v
}

#[test]
fn same_seed_same_bytes_other_seed_other_log() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/slew.toml");
    let mut loaded = testbed_config::load_scenario(&path).expect("scenario loads");
    // A shorter run keeps the test quick; determinism does not depend on length.
    loaded.scenario.duration_s = 30.0;
    loaded.scenario.settle_s = 10.0;

    let dirs: Vec<_> = (0..3)
        .map(|_| tempfile::tempdir().expect("tempdir"))
        .collect();
    run_scenario(&loaded, dirs[0].path(), &mut |_| {}).expect("first run");
    run_scenario(&loaded, dirs[1].path(), &mut |_| {}).expect("second run");
    loaded.scenario.seed += 1;
    run_scenario(&loaded, dirs[2].path(), &mut |_| {}).expect("other seed");

    let log = |i: usize| std::fs::read(dirs[i].path().join("log.mcap")).expect("log.mcap");
    assert_eq!(
        summary_without_wall_time(dirs[0].path()),
        summary_without_wall_time(dirs[1].path())
    );
    assert!(log(0) == log(1), "same seed gave different log.mcap bytes");
    assert!(
        log(0) != log(2),
        "a different seed must change the noise, and so the log"
    );
}
