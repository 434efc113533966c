//! How fast the plant integrates: 120 s of one simulator at 1 ms steps with valves switching
//! every cycle, the load of the station-keep scenario. Prints the median of several runs.
//!
//! `cargo bench -p sim-backend --bench plant`

use rig_api::{THRUSTER_COUNT, Timestamp, ValveCommand};
use sim_backend::plant::Plant;
use std::path::Path;
use std::time::{Duration, Instant};

const MS: u64 = 1_000_000;

fn main() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/station-keep.toml");
    let loaded = match testbed_config::load_scenario(&path) {
        Ok(l) => l,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    };
    let mut times = Vec::new();
    for _ in 0..7 {
        let Ok(mut world) = Plant::new(&loaded) else {
            eprintln!("the plant did not build");
            std::process::exit(1);
        };
        let began = Instant::now();
        for cycle in 0..2000_u64 {
            let t = cycle * 60 * MS;
            world.advance_to(Timestamp(t));
            let mut cmd = ValveCommand::all_closed(cycle, Timestamp(t));
            for v in [(cycle % 8) as usize, ((cycle + 3) % 8) as usize] {
                cmd.on_time[v % THRUSTER_COUNT] = Duration::from_millis(10 + cycle % 40);
            }
            let _ = world.apply_valves(1, &cmd);
            let _ = world.take_gyro(1);
            while world.take_fix(1).is_some() {}
        }
        world.advance_to(Timestamp(120_000 * MS));
        times.push(began.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    println!(
        "plant, 120 s of one simulator at 1 ms: median {:.2} ms over {} runs ({:.0}x real time)",
        median * 1e3,
        times.len(),
        120.0 / median
    );
}
