//! The unit's stop path on a flying program: the package's `firmware-host@.service`, run by
//! the stand-in service manager (`scripts/unit-runner.sh`, which reads the unit's
//! ExecStartPre, ExecStart, KillSignal and TimeoutStopSec), starts `fly` against the process
//! tests' simulated rig; once a valve has opened, the unit's stop (SIGTERM) closes every valve
//! within the unit's stop timeout, and the program exits by itself (no SIGKILL needed).
//!
//! The unit is the repository's with its two program paths pointed at this build's binary
//! and the on-board file at the test rig's, and `User=`/`Group=` taken out, so the test runs
//! without the service user. Real time, real processes: nextest's real-time group.

mod common;
mod onboard_rig;

use firmware_host::hw::valve_channel::MessageKind;
use onboard_rig::Rig;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

#[test]
fn the_units_stop_closes_every_valve_of_a_flying_program_within_its_stop_timeout() {
    let rig = Rig::start();
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let unit = std::fs::read_to_string(repo.join("packaging/debian/firmware-host@.service"))
        .expect("the unit");
    let timeout_s: f64 = unit
        .lines()
        .find_map(|l| l.strip_prefix("TimeoutStopSec="))
        .and_then(|v| v.trim_end_matches('s').parse().ok())
        .expect("TimeoutStopSec");
    let unit = unit
        .lines()
        .filter(|l| !l.starts_with("User=") && !l.starts_with("Group="))
        .collect::<Vec<_>>()
        .join("\n")
        .replace(
            "/usr/bin/firmware-host",
            env!("CARGO_BIN_EXE_firmware-host"),
        )
        .replace(
            "/etc/firmware-host/onboard/%i.toml",
            &rig.onboard.display().to_string(),
        );
    let units = tempfile::tempdir().expect("tempdir");
    std::fs::write(units.path().join("firmware-host@.service"), unit).expect("write the unit");
    let runner = |action: &str| {
        Command::new(repo.join("scripts/unit-runner.sh"))
            .args([action, "firmware-host@stoptest"])
            .env("UNIT_DIR", units.path())
            .env("UNIT_RUNNER_STATE", units.path())
            .output()
            .expect("unit-runner")
    };

    let started = runner("restart");
    assert!(
        started.status.success(),
        "the unit did not start: {}{}",
        String::from_utf8_lossy(&started.stdout),
        String::from_utf8_lossy(&started.stderr)
    );
    let opened = rig.valves.wait_for(Duration::from_secs(15), |m| {
        m.kind == MessageKind::Edge && m.mask != 0
    });
    if opened.is_none() {
        let _ = runner("stop");
        panic!("no valve opened within 15 s");
    }

    let sent = Instant::now();
    let stopped = runner("stop");
    let stop_s = sent.elapsed().as_secs_f64();
    let stderr = String::from_utf8_lossy(&stopped.stderr).to_string();
    assert!(stopped.status.success(), "{stderr}");
    assert!(
        !stderr.contains("SIGKILL"),
        "the program did not stop by itself within {timeout_s} s: {stderr}"
    );
    let closed = rig
        .valves
        .snapshot()
        .into_iter()
        .find(|(at, m)| *at >= sent && m.kind == MessageKind::AllClosed)
        .expect("an all-closed message after the stop");
    let closed_s = closed.0.saturating_duration_since(sent).as_secs_f64();
    let reopened = rig
        .valves
        .snapshot()
        .into_iter()
        .any(|(_, m)| m.seq > closed.1.seq && m.kind == MessageKind::Edge && m.mask != 0);
    assert!(!reopened, "a valve opened after the close");
    assert!(
        closed_s < timeout_s && stop_s < timeout_s,
        "valves closed {closed_s:.3} s, program gone {stop_s:.3} s after the stop; \
         TimeoutStopSec {timeout_s} s"
    );
    // The flight log's metadata carries the build.
    let bytes = std::fs::read(rig.mcap()).expect("the flight log");
    let onboard = mcap::read::LinearReader::new(&bytes)
        .expect("an MCAP")
        .filter_map(Result::ok)
        .find_map(|r| match r {
            mcap::records::Record::Metadata(m) if m.name == "onboard" => Some(m.metadata),
            _ => None,
        })
        .expect("the onboard metadata");
    assert_eq!(
        onboard.get("git").map(String::as_str),
        Some(firmware_host::GIT_HASH)
    );
    assert_eq!(
        onboard.get("version").map(String::as_str),
        Some(env!("CARGO_PKG_VERSION"))
    );
    println!(
        "the unit's stop: valves closed {:.1} ms after SIGTERM, the program exited {stop_s:.2} s \
         after it (TimeoutStopSec {timeout_s} s)",
        closed_s * 1e3
    );
}
