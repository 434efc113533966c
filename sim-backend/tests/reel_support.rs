//! Shared set-up for the reel tests: the reel bench's rig, gains and twin as the repository
//! configures them.
#![allow(dead_code)]

use sim_backend::reel::{OuterLoad, ReelTwin, load::SpringAnchor};
use std::path::Path;
use testbed_config::reel::{ReelBench, ReelGains, ReelRig};

/// The reel bench's reel, gains and bench, and a twin on its spring anchor seeded with `seed`.
pub fn bench_twin(seed: u64) -> (ReelRig, ReelGains, ReelBench, ReelTwin) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/reel-bench.toml");
    let loaded = testbed_config::load_scenario(&path).expect("reel-bench.toml loads");
    let rig = loaded.rig.reel.clone().expect("rig has a reel");
    let gains = loaded.gains.reel.clone().expect("gains have a reel");
    let bench = loaded.scenario.reel_bench.clone().expect("bench");
    let twin: ReelTwin = ReelTwin::new(
        &rig,
        bench.initial_length_m,
        gains.inner.setpoint_n,
        Box::new(SpringAnchor::from_bench(&bench)) as Box<dyn OuterLoad>,
        seed,
    );
    (rig, gains, bench, twin)
}
