//! The tuner on this terminal against the in-memory simulator, to try the screen and the
//! keys without a rig: `cargo run -p ground-station --example tune_fake`.

use ground_station::tune::fake::FakeLink;
use ground_station::tune::{TuneOptions, run};
use std::process::ExitCode;

fn main() -> ExitCode {
    match run(FakeLink::new(), &TuneOptions::default()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("tune: {e}");
            ExitCode::FAILURE
        }
    }
}
