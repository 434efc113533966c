//! The unmodified `fly` binary in its own process, commanded over its signed command link by
//! groundctl's library (docs/safety.md): it waits in Standby with every valve closed, arms,
//! starts at a ground-station time, holds, re-arms and aborts, reports each state change
//! and run id, and drops unsigned, wrong-key and replayed COMMAND_LONGs without a change of
//! state. Timing-sensitive (real clocks, real sockets).

mod common;
mod onboard_rig;

use ground_link::command::{OperatorCommand, encode_command};
use ground_link::signing::{LinkKey, Signer, SigningSettings};
use ground_station::{Answer, Station, StationConfig, ground_now};
use mavlink::MavHeader;
use mavlink::dialects::common::MavMessage;
use onboard_rig::{Rig, wait_exit};
use rig_api::Timestamp;
use serde_json::Value;
use std::net::UdpSocket;
use std::os::unix::fs::PermissionsExt;
use std::path::Path;
use std::time::{Duration, Instant};

const KEY: [u8; 32] = [0x5a; 32];
const STATION_SYSTEM: u8 = 255;
const STATION_COMPONENT: u8 = 190;

fn settings(key: [u8; 32], link_id: u8) -> SigningSettings {
    SigningSettings {
        key: LinkKey::from_bytes(key),
        link_id,
    }
}

fn free_udp() -> std::net::SocketAddr {
    UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .expect("a free port")
}

fn write_key(dir: &Path) -> std::path::PathBuf {
    let path = dir.join("link.key");
    let hex: String = KEY.iter().map(|b| format!("{b:02x}")).collect();
    std::fs::write(&path, format!("{hex}\n")).expect("write the key");
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).expect("chmod");
    path
}

/// The rig with a signed station, `fly` set to wait for the operator on a command link.
fn operator_rig() -> (Rig, std::net::SocketAddr, std::path::PathBuf) {
    // The position service's clock is the ground station's CLOCK_MONOTONIC, as vision's is:
    // `start --at` is given on it.
    let rig = Rig::start_with(
        Some(settings(KEY, 0)),
        ground_now().as_nanos() as i64 - 1_000_000,
    );
    let key = write_key(rig.dir.path());
    let command = free_udp();
    let text = std::fs::read_to_string(&rig.onboard).expect("read the on-board file");
    let text = text.replace("start = \"at-epoch\"", "start = \"operator\"");
    let text = format!(
        "{text}[ground_link.signing]\nkey_file = \"{}\"\nlink_id = 1\n\
         [command_link]\nbind = \"{command}\"\n",
        key.display()
    );
    std::fs::write(&rig.onboard, text).expect("write the on-board file");
    (rig, command, key)
}

fn station(rig: &Rig, command: std::net::SocketAddr, key: &Path) -> Station {
    let text = format!(
        "bind = \"127.0.0.1:0\"\nsystem_id = {STATION_SYSTEM}\ncomponent_id = {STATION_COMPONENT}\n\
         key_file = \"{}\"\nlink_id = 2\nack_timeout_ms = 300\nretries = 5\n\
         status_timeout_ms = 1500\nlog_file = \"{}\"\n\
         [[simulators]]\nid = 1\naddress = \"{command}\"\n",
        key.display(),
        rig.dir.path().join("groundctl.jsonl").display()
    );
    let path = rig.dir.path().join("ground-station.toml");
    std::fs::write(&path, text).expect("write the station file");
    Station::connect(StationConfig::load(&path).expect("station file")).expect("station")
}

fn state(station: &mut Station) -> Option<String> {
    station
        .status(&[1], Duration::from_millis(1500))
        .into_iter()
        .next()
        .and_then(|s| s.state)
}

fn wait_state(station: &mut Station, want: &str, within: Duration) -> bool {
    let until = Instant::now() + within;
    while Instant::now() < until {
        if state(station).as_deref() == Some(want) {
            return true;
        }
    }
    eprintln!(
        "last status: {:?}",
        station.status(&[1], Duration::from_millis(1500))
    );
    false
}

fn accepted(results: &[ground_station::CommandResult]) -> bool {
    results.iter().all(|r| r.answer == Answer::Accepted)
}

fn topic(bytes: &[u8], topic: &str) -> Vec<Value> {
    let (messages, _) = flight_log::read_messages_lenient(bytes);
    messages
        .into_iter()
        .filter(|m| m.topic == topic)
        .filter_map(|m| serde_json::from_slice(&m.data).ok())
        .collect()
}

/// A COMMAND_LONG as raw bytes: signed with `signer`, or unsigned.
fn command_bytes(signer: Option<&Signer>, command: OperatorCommand) -> Vec<u8> {
    let mut out = Vec::new();
    let header = MavHeader {
        system_id: u32::from(STATION_SYSTEM),
        component_id: STATION_COMPONENT,
        sequence: 0,
    };
    let message = MavMessage::COMMAND_LONG(encode_command(command, 1, 0, 0));
    ground_link::command::encode_message(&mut out, signer, header, &message).expect("encodes");
    out
}

/// The `fly` process, killed if the test fails before it stops it.
struct Flying(std::process::Child);

impl Drop for Flying {
    fn drop(&mut self) {
        if matches!(self.0.try_wait(), Ok(None)) {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

#[test]
fn the_operator_arms_starts_holds_re_arms_and_aborts_a_real_flight() {
    let (rig, command, key) = operator_rig();
    let mut flying = Flying(rig.fly());
    let mut station = station(&rig, command, &key);
    assert!(
        wait_state(&mut station, "standby", Duration::from_secs(10)),
        "never in Standby; fly's log:\n{}",
        rig.stderr()
    );
    std::thread::sleep(Duration::from_secs(1));
    assert!(
        rig.valves.snapshot().iter().all(|(_, m)| m.mask == 0),
        "a valve opened before the operator started the run"
    );

    // Forged commands: unsigned, another key, and a replay of an old signed one.
    let forger = UdpSocket::bind("127.0.0.1:0").expect("bind");
    let mine = Signer::new(&settings(KEY, 7));
    let old_abort = command_bytes(Some(&mine), OperatorCommand::Abort);
    let old_arm = command_bytes(Some(&mine), OperatorCommand::Arm);
    // A newer message of the same stream makes the two above stale.
    forger
        .send_to(
            &command_bytes(Some(&mine), OperatorCommand::Disarm),
            command,
        )
        .expect("send");
    let other = Signer::new(&settings([0x11; 32], 7));
    let at = Timestamp::from_nanos(ground_now().as_nanos() + 1_000_000_000);
    for bytes in [
        command_bytes(None, OperatorCommand::Arm),
        command_bytes(None, OperatorCommand::Start { at, run_id: 9 }),
        command_bytes(None, OperatorCommand::Abort),
        command_bytes(Some(&other), OperatorCommand::Arm),
        command_bytes(Some(&other), OperatorCommand::Start { at, run_id: 9 }),
        command_bytes(Some(&other), OperatorCommand::Abort),
        old_arm,
        old_abort,
    ] {
        forger.send_to(&bytes, command).expect("send");
    }
    std::thread::sleep(Duration::from_millis(300));
    let s = station.status(&[1], Duration::from_millis(1500)).remove(0);
    assert_eq!(
        s.state.as_deref(),
        Some("standby"),
        "a forged command acted"
    );
    let refused = s.command_link_refused.unwrap_or(0);
    assert!(
        refused >= 8,
        "forged commands counted on the link: {refused}"
    );

    // Arm, start at a ground-station time two seconds ahead.
    assert!(accepted(&station.arm(&[1]).expect("arm check")));
    assert_eq!(state(&mut station).as_deref(), Some("armed"));
    let at = Timestamp::from_nanos(ground_now().as_nanos() + 2_000_000_000);
    let (run_id, results) = station.start_at(&[1], at);
    assert!(accepted(&results), "{results:?}");
    assert!(wait_state(&mut station, "running", Duration::from_secs(5)));
    let opened = rig.valves.wait_for(Duration::from_secs(5), |m| m.mask != 0);
    assert!(opened.is_some(), "no valve opened while running");

    // Hold: valves closed; re-arm and start again; abort latches.
    assert!(accepted(&station.command(&[1], OperatorCommand::Hold)));
    assert_eq!(state(&mut station).as_deref(), Some("safe-hold"));
    assert!(accepted(&station.arm(&[1]).expect("arm check")));
    let at = Timestamp::from_nanos(ground_now().as_nanos() + 500_000_000);
    let (second_run, results) = station.start_at(&[1], at);
    assert!(accepted(&results));
    assert!(wait_state(&mut station, "running", Duration::from_secs(5)));
    assert!(accepted(&station.command(&[1], OperatorCommand::Abort)));
    assert_eq!(state(&mut station).as_deref(), Some("abort"));
    let again = station.command(&[1], OperatorCommand::Arm);
    assert!(
        matches!(again[0].answer, Answer::Denied { .. }),
        "re-arm after abort: {again:?}"
    );

    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(flying.0.id() as i32),
        nix::sys::signal::Signal::SIGTERM,
    )
    .expect("SIGTERM");
    let status = wait_exit(&mut flying.0, Duration::from_secs(10));
    assert_eq!(status.code(), Some(0), "exit; log:\n{}", rig.stderr());

    // The flight log tells the story: the run ids, and each state once the operator asked.
    let bytes = std::fs::read(rig.mcap()).expect("read the MCAP");
    let cycles = topic(&bytes, "/onboard/cycle");
    let runs: Vec<u64> = cycles
        .iter()
        .filter(|c| c["mode"] == "Running")
        .filter_map(|c| c["run_id"].as_u64())
        .collect();
    assert!(
        runs.contains(&u64::from(run_id)),
        "run id {run_id} in the log"
    );
    assert!(runs.contains(&u64::from(second_run)));
    let modes: Vec<&str> = cycles.iter().filter_map(|c| c["mode"].as_str()).collect();
    for m in ["Boot", "Standby", "Armed", "Running", "SafeHold", "Abort"] {
        assert!(modes.contains(&m), "never {m}");
    }
    let first_running = modes.iter().position(|m| *m == "Running");
    let first_armed = modes.iter().position(|m| *m == "Armed");
    assert!(first_armed < first_running);
}
