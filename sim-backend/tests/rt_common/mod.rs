//! What the real-time HIL tests share: the repository, the built programs next to the test
//! executable, and the priorities of a run on two shared cores.

#![allow(dead_code)]

use std::path::{Path, PathBuf};

/// The repository's root.
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// `target/<profile>/<program>`, next to this test's `deps` directory.
pub fn built(program: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("the test executable's path");
    let path = exe
        .parent()
        .and_then(Path::parent)
        .expect("the test executable is in target/<profile>/deps")
        .join(program);
    assert!(
        path.is_file(),
        "{} is missing: cargo build --profile test -p firmware-host -p ground-station",
        path.display()
    );
    path
}

/// The on-board program.
pub fn firmware() -> PathBuf {
    built("firmware-host")
}

/// Two shared cores: each program's PWM and control threads above the reel loops, the plant
/// below them (docs/realtime-hil.md).
pub const PRIORITIES: [&str; 6] = [
    "--pwm-priority",
    "70",
    "--control-priority",
    "60",
    "--plant-priority",
    "30",
];
