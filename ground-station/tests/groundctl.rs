//! `groundctl`, as a library and as the built binary, against three real `CommandLink`s on
//! the loopback with real signing; a tiny loop thread per simulator stands in for the control
//! loop. One "simulator" can be a bare socket that never answers.

use ground_link::command::read_datagram;
use ground_link::{
    CommandLink, CommandLinkConfig, CommandOutcome, ConfigIdentity, LinkKey,
    ONBOARD_COMPUTER_COMPONENT, OnboardStatus, OperatorCommand, SafetyState, Signer,
    SigningRefusals, SigningSettings, TelemetryRates,
};
use ground_station::{Answer, Station, StationConfig, ground_now};
use mavlink::dialects::common::MavMessage;
use serde_json::Value;
use std::net::{SocketAddr, UdpSocket};
use std::os::unix::fs::PermissionsExt;
use std::path::PathBuf;
use std::process::Output;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

const KEY_HEX: &str = "000102030405060708090a0b0c0d0e0f101112131415161718191a1b1c1d1e1f";
const GAINS: (u32, &str) = (0x5e6f7a8b, "gains.toml");

fn key() -> LinkKey {
    let mut bytes = [0u8; 32];
    for (i, b) in bytes.iter_mut().enumerate() {
        *b = i as u8;
    }
    LinkKey::from_bytes(bytes)
}

/// One simulator: its command link and a loop thread answering as `answer` says.
struct Sim {
    link: CommandLink,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    received: Arc<Mutex<Vec<OperatorCommand>>>,
}

impl Sim {
    fn start(id: u8, gains: (u32, &str), answer: fn(&OperatorCommand) -> CommandOutcome) -> Sim {
        let mut identity = ConfigIdentity::default();
        identity
            .add_part("rig", 0x11223344, "rig.toml")
            .expect("a valid part");
        identity
            .add_part("gains", gains.0, gains.1)
            .expect("a valid part");
        identity
            .add_calibration("gyro_b", 0.25)
            .expect("a valid value");
        let config = CommandLinkConfig {
            bind: SocketAddr::from(([127, 0, 0, 1], 0)),
            simulator: id,
            component_id: ONBOARD_COMPUTER_COMPONENT,
            ground_system_id: 255,
            telemetry_to: Vec::new(),
            peers: Vec::new(),
            rates: TelemetryRates::default(),
            identity,
        };
        let signing = SigningSettings {
            key: key(),
            link_id: id,
        };
        let (link, mut port) =
            CommandLink::start(config, Some(signing), Instant::now()).expect("the link starts");
        let stop = Arc::new(AtomicBool::new(false));
        let received = Arc::new(Mutex::new(Vec::new()));
        let thread = {
            let (stop, received) = (stop.clone(), received.clone());
            std::thread::spawn(move || {
                let mut status = OnboardStatus {
                    state: SafetyState::Standby,
                    air_left_fraction: 0.9,
                    tension_n: Some(2.5),
                    reel_length_m: Some(1.25),
                    clock_offset_ns: Some(-4_000_000),
                    valve_duty: 0.0,
                    gyro_healthy: true,
                    ..OnboardStatus::default()
                };
                while !stop.load(Ordering::Relaxed) {
                    while let Some(c) = port.next_command() {
                        received.lock().expect("not poisoned").push(c.command);
                        let outcome = answer(&c.command);
                        if outcome == CommandOutcome::Accepted {
                            match c.command {
                                OperatorCommand::Arm => status.state = SafetyState::Armed,
                                OperatorCommand::Start { run_id, .. } => status.run_id = run_id,
                                _ => {}
                            }
                        }
                        port.answer(c.token, outcome);
                    }
                    port.publish(&status);
                    std::thread::sleep(Duration::from_millis(10));
                }
            })
        };
        Sim {
            link,
            stop,
            thread: Some(thread),
            received,
        }
    }

    fn received(&self) -> Vec<OperatorCommand> {
        self.received.lock().expect("not poisoned").clone()
    }
}

impl Drop for Sim {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            t.join().expect("the sim loop does not panic");
        }
    }
}

/// Three simulators (the third perhaps a silent socket) and a station configuration.
struct Rig {
    _dir: tempfile::TempDir,
    config_path: PathBuf,
    log_path: PathBuf,
    sims: Vec<Sim>,
    silent: Option<UdpSocket>,
}

fn accept(_: &OperatorCommand) -> CommandOutcome {
    CommandOutcome::Accepted
}

fn rig(second_gains: (u32, &str), silent_third: bool) -> Rig {
    let mut sims = vec![
        Sim::start(1, GAINS, accept),
        Sim::start(2, second_gains, accept),
    ];
    let mut addresses: Vec<SocketAddr> = sims.iter().map(|s| s.link.local_addr()).collect();
    let silent = if silent_third {
        let socket = UdpSocket::bind("127.0.0.1:0").expect("bind the silent simulator");
        socket
            .set_read_timeout(Some(Duration::from_millis(50)))
            .expect("set the read timeout");
        addresses.push(socket.local_addr().expect("bound"));
        Some(socket)
    } else {
        sims.push(Sim::start(3, GAINS, |c| match c {
            OperatorCommand::Abort => CommandOutcome::Denied { reason: 7 },
            _ => CommandOutcome::Accepted,
        }));
        addresses.push(sims[2].link.local_addr());
        None
    };
    // Let each loop publish its first status (before it a link reports Boot).
    std::thread::sleep(Duration::from_millis(50));
    let dir = tempfile::tempdir().expect("a temporary directory");
    let key_path = dir.path().join("link.key");
    std::fs::write(&key_path, format!("{KEY_HEX}\n")).expect("write the key");
    std::fs::set_permissions(&key_path, std::fs::Permissions::from_mode(0o600))
        .expect("chmod the key");
    let mut text = String::from(
        "bind = \"127.0.0.1:0\"\nsystem_id = 255\ncomponent_id = 190\nkey_file = \"link.key\"\n\
         link_id = 9\nack_timeout_ms = 100\nretries = 3\nstatus_timeout_ms = 1500\n\
         log_file = \"log/groundctl.jsonl\"\n",
    );
    for (i, address) in addresses.iter().enumerate() {
        text.push_str(&format!(
            "[[simulators]]\nid = {}\naddress = \"{address}\"\n",
            i + 1
        ));
    }
    let config_path = dir.path().join("ground-station.toml");
    std::fs::write(&config_path, text).expect("write the configuration");
    Rig {
        log_path: dir.path().join("log/groundctl.jsonl"),
        _dir: dir,
        config_path,
        sims,
        silent,
    }
}

impl Rig {
    fn station(&self) -> Station {
        let config = StationConfig::load(&self.config_path).expect("the configuration loads");
        Station::connect(config).expect("the station starts")
    }

    fn groundctl(&self, args: &[&str]) -> Output {
        std::process::Command::new(env!("CARGO_BIN_EXE_groundctl"))
            .arg("--config")
            .arg(&self.config_path)
            .args(args)
            .output()
            .expect("groundctl runs")
    }
}

fn json(output: &Output) -> Value {
    serde_json::from_slice(&output.stdout).unwrap_or_else(|e| {
        panic!(
            "not JSON ({e}): {}\nstderr: {}",
            String::from_utf8_lossy(&output.stdout),
            String::from_utf8_lossy(&output.stderr)
        )
    })
}

#[test]
fn status_reports_every_simulator() {
    let rig = rig(GAINS, false);
    let mut station = rig.station();
    let started = Instant::now();
    let statuses = station.status(&[1, 2, 3], Duration::from_millis(1500));
    assert!(
        started.elapsed() < Duration::from_millis(1200),
        "waited for nothing"
    );
    assert_eq!(statuses.len(), 3);
    for s in &statuses {
        assert!(s.complete(), "{s:?}");
        assert_eq!(s.state.as_deref(), Some("standby"));
        assert_eq!(s.reason, Some(0));
        assert_eq!(s.clock_offset_ms, Some(-4.0));
        assert_eq!(s.tension_n, Some(2.5));
        assert_eq!(s.reel_length_m, Some(1.25));
        assert_eq!(s.air_left_percent, Some(90.0));
        assert_eq!(s.calibration.get("gyro_b"), Some(&0.25));
        let files: Vec<(&str, u32, &str)> = s
            .shared
            .iter()
            .map(|p| (p.name.as_str(), p.hash, p.file.as_str()))
            .collect();
        assert_eq!(
            files,
            [("rig", 0x11223344, "rig.toml"), ("gains", GAINS.0, GAINS.1)]
        );
    }
    // Asked again on the same socket: the links know the station already, and answer its
    // greeting at once.
    let started = Instant::now();
    let again = station.status(&[1, 2, 3], Duration::from_millis(1500));
    assert!(again.iter().all(|s| s.complete()), "{again:?}");
    assert!(
        started.elapsed() < Duration::from_millis(600),
        "{:?}",
        started.elapsed()
    );
    // The binary, as JSON.
    let output = rig.groundctl(&["--json", "status"]);
    assert_eq!(output.status.code(), Some(0), "{output:?}");
    let value = json(&output);
    let sims = value["simulators"].as_array().expect("an array");
    assert_eq!(sims.len(), 3);
    assert_eq!(sims[1]["simulator"], 2);
    assert_eq!(sims[1]["state"], "standby");
    assert_eq!(sims[1]["shared"][1]["file"], "gains.toml");
    // Text, one simulator.
    let output = rig.groundctl(&["--sim", "2", "status"]);
    assert_eq!(output.status.code(), Some(0), "{output:?}");
    let text = String::from_utf8_lossy(&output.stdout);
    assert!(text.contains("sim 2") && !text.contains("sim 1"), "{text}");
    assert!(text.contains("gains gains.toml (5e6f7a8b)"), "{text}");
}

#[test]
fn arm_is_refused_when_the_gains_differ() {
    let rig = rig((0x1a2b3c4d, "gains-tuned.toml"), false);
    let output = rig.groundctl(&["arm"]);
    assert_eq!(output.status.code(), Some(5), "{output:?}");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains(
            "simulator 2 flies gains file gains-tuned.toml (hash 1a2b3c4d), \
             simulators 1 and 3 gains.toml (hash 5e6f7a8b)"
        ),
        "{stderr}"
    );
    for sim in &rig.sims {
        assert_eq!(sim.received(), [], "nothing was sent");
    }
    let log = std::fs::read_to_string(&rig.log_path).expect("the station log");
    assert!(log.contains("arm_refused"), "{log}");
}

#[test]
fn arm_is_sent_when_all_agree() {
    let rig = rig(GAINS, false);
    let mut station = rig.station();
    let results = station.arm(&[1, 2, 3]).expect("not refused");
    assert!(
        results.iter().all(|r| r.answer == Answer::Accepted),
        "{results:?}"
    );
    for sim in &rig.sims {
        assert_eq!(sim.received(), [OperatorCommand::Arm]);
    }
}

#[test]
fn start_at_gives_all_three_one_ground_time_and_run_id() {
    let rig = rig(GAINS, false);
    let before = ground_now();
    let output = rig.groundctl(&["--json", "start", "--at", "+3s"]);
    let after = ground_now();
    assert_eq!(output.status.code(), Some(0), "{output:?}");
    let value = json(&output);
    let run_id = value["run_id"].as_u64().expect("a run id") as u32;
    let at_ns = value["at_ns"].as_u64().expect("a start time");
    assert!(
        at_ns >= before.as_nanos() + 3_000_000_000,
        "{at_ns} {before:?}"
    );
    assert!(
        at_ns <= after.as_nanos() + 3_000_000_000,
        "{at_ns} {after:?}"
    );
    let expected = OperatorCommand::Start {
        // Carried in whole milliseconds.
        at: rig_api::Timestamp::from_nanos(at_ns / 1_000_000 * 1_000_000),
        run_id,
    };
    for sim in &rig.sims {
        assert_eq!(sim.received(), [expected]);
    }
    let results = value["results"].as_array().expect("results");
    assert!(results.iter().all(|r| r["answer"] == "accepted"), "{value}");
    let log = std::fs::read_to_string(&rig.log_path).expect("the station log");
    let lines: Vec<Value> = log
        .lines()
        .map(|l| serde_json::from_str(l).expect("one JSON object a line"))
        .collect();
    assert!(
        lines
            .iter()
            .any(|l| l["event"] == "start" && l["run_id"] == run_id)
    );
    assert_eq!(
        lines
            .iter()
            .filter(|l| l["event"] == "answer" && l["run_id"] == run_id)
            .count(),
        3
    );
    // The next start gets another run id.
    let mut station = rig.station();
    let (next, _) = station.start_at(&[1], ground_now());
    assert_ne!(next, run_id);
}

#[test]
fn a_silent_simulator_gives_exit_4_after_the_retries() {
    let rig = rig(GAINS, true);
    let started = Instant::now();
    let output = rig.groundctl(&["--json", "hold"]);
    let elapsed = started.elapsed();
    assert_eq!(output.status.code(), Some(4), "{output:?}");
    // 1 + 3 sends, 100 ms apart.
    assert!(elapsed >= Duration::from_millis(400), "{elapsed:?}");
    assert!(elapsed < Duration::from_secs(3), "{elapsed:?}");
    let value = json(&output);
    let results = value["results"].as_array().expect("results");
    assert_eq!(results[0]["answer"], "accepted");
    assert_eq!(results[0]["attempts"], 1);
    assert_eq!(results[2]["answer"], "no_answer");
    assert_eq!(results[2]["attempts"], 4);
    assert_eq!(value["exit_code"], 4);
    // What the silent one received: the same COMMAND_LONG with confirmation 0, 1, 2, 3.
    let silent = rig.silent.as_ref().expect("a silent simulator");
    let signer = Signer::new(&SigningSettings {
        key: key(),
        link_id: 200,
    });
    let mut confirmations = Vec::new();
    let mut refusals = SigningRefusals::default();
    let mut buffer = [0u8; 1024];
    while let Ok(n) = silent.recv(&mut buffer) {
        read_datagram(&buffer[..n], Some(&signer), &mut refusals, |_, m| {
            if let MavMessage::COMMAND_LONG(c) = m {
                confirmations.push((c.target_system, c.confirmation));
            }
        });
    }
    assert_eq!(confirmations, [(3, 0), (3, 1), (3, 2), (3, 3)]);
    assert_eq!(refusals, SigningRefusals::default());
    // The two live simulators were held once each, retries or not.
    for sim in &rig.sims {
        assert_eq!(sim.received(), [OperatorCommand::Hold]);
    }
}

#[test]
fn a_denial_gives_exit_3_with_its_reason() {
    let rig = rig(GAINS, false);
    let output = rig.groundctl(&["--json", "abort"]);
    assert_eq!(output.status.code(), Some(3), "{output:?}");
    let value = json(&output);
    assert_eq!(value["results"][2]["answer"], "denied");
    assert_eq!(value["results"][2]["reason"], 7);
    assert_eq!(value["results"][0]["answer"], "accepted");
}

#[test]
fn config_and_key_errors_give_exit_2() {
    let rig = rig(GAINS, true);
    let key_path = rig.config_path.with_file_name("link.key");
    std::fs::set_permissions(&key_path, std::fs::Permissions::from_mode(0o644))
        .expect("chmod the key");
    let output = rig.groundctl(&["status"]);
    assert_eq!(output.status.code(), Some(2), "{output:?}");
    assert!(String::from_utf8_lossy(&output.stderr).contains("chmod 600"));
    let output = rig.groundctl(&["--sim", "9", "status"]);
    assert_eq!(output.status.code(), Some(2), "{output:?}");
    std::fs::write(&rig.config_path, "bind = 3\n").expect("spoil the configuration");
    let output = rig.groundctl(&["status"]);
    assert_eq!(output.status.code(), Some(2), "{output:?}");
}

#[test]
fn watch_once_prints_one_line_per_simulator() {
    let rig = rig(GAINS, false);
    let output = rig.groundctl(&["watch", "--count", "3"]);
    assert_eq!(output.status.code(), Some(0), "{output:?}");
    let text = String::from_utf8_lossy(&output.stdout);
    assert_eq!(text.lines().count(), 9, "{text}");
    assert!(text.contains("sim 3: standby"), "{text}");
    let output = rig.groundctl(&["--json", "watch", "--once"]);
    assert_eq!(output.status.code(), Some(0), "{output:?}");
    assert_eq!(
        json(&output)["simulators"].as_array().map(Vec::len),
        Some(3)
    );
}

#[test]
fn a_foreign_key_gets_no_status_and_says_why() {
    let rig = rig(GAINS, false);
    let key_path = rig.config_path.with_file_name("link.key");
    std::fs::write(&key_path, format!("{}\n", "ab".repeat(32))).expect("write another key");
    let output = rig.groundctl(&["--sim", "1", "status"]);
    assert_eq!(output.status.code(), Some(4), "{output:?}");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("no telemetry from simulator 1 within 1500 ms"),
        "{stderr}"
    );
    // And the simulator refused the station's greeting.
    assert!(rig.sims[0].link.stats().refused_bad_signature >= 1);
}
