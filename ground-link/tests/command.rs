//! The command link over real UDP on the loopback, with real signing: a stand-in ground
//! station (a socket and a `Signer`) against `CommandLink`s, and a tiny test loop thread in
//! place of the control loop.
//!
//! Timing-sensitive (real threads, rates counted over wall-clock time): the binary runs in
//! nextest's `real-time` group.

use ground_link::command::{parse_denial, read_datagram};
use ground_link::{
    CommandLink, CommandLinkConfig, CommandOutcome, CommandPort, ConfigIdentity, LinkKey,
    ONBOARD_COMPUTER_COMPONENT, OnboardStatus, OperatorCommand, SafetyState, Signer,
    SigningRefusals, SigningSettings, TelemetryRates, encode_command, heartbeat_state,
};
use mavlink::dialects::common::{COMMAND_LONG_DATA, MavCmd, MavMessage, MavResult, MavState};
use mavlink::{MavHeader, write_v2_msg};
use rig_api::Timestamp;
use std::collections::HashMap;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

const GROUND: u8 = 255;
const GROUND_COMPONENT: u8 = 190;
const STATION_LINK: u8 = 7;
const BOARD_LINK: u8 = 1;

fn loopback() -> SocketAddr {
    SocketAddr::from(([127, 0, 0, 1], 0))
}

fn key(fill: u8) -> LinkKey {
    let mut bytes = [0u8; 32];
    for (i, b) in bytes.iter_mut().enumerate() {
        *b = fill.wrapping_mul(31).wrapping_add(i as u8);
    }
    LinkKey::from_bytes(bytes)
}

fn signing(key: &LinkKey, link_id: u8) -> Option<SigningSettings> {
    Some(SigningSettings {
        key: key.clone(),
        link_id,
    })
}

fn identity() -> ConfigIdentity {
    let mut identity = ConfigIdentity::default();
    identity
        .add_part("rig", 0x11223344, "rig.toml")
        .expect("a valid part");
    identity
        .add_part("gains", 0x5e6f7a8b, "gains.toml")
        .expect("a valid part");
    identity
        .add_calibration("gyro_b", 0.25)
        .expect("a valid calibration value");
    identity
}

fn config(simulator: u8, telemetry_to: Vec<SocketAddr>) -> CommandLinkConfig {
    CommandLinkConfig {
        bind: loopback(),
        simulator,
        component_id: ONBOARD_COMPUTER_COMPONENT,
        ground_system_id: GROUND,
        telemetry_to,
        peers: Vec::new(),
        rates: TelemetryRates::default(),
        identity: identity(),
    }
}

/// The ground station's side: a socket and its signer.
struct Station {
    socket: UdpSocket,
    signer: Signer,
    sequence: u8,
    system_id: u8,
}

impl Station {
    fn new(key: &LinkKey) -> Station {
        let socket = UdpSocket::bind(loopback()).expect("bind the station");
        socket
            .set_read_timeout(Some(Duration::from_millis(20)))
            .expect("set the read timeout");
        Station {
            socket,
            signer: Signer::new(&signing(key, STATION_LINK).expect("signing on")),
            sequence: 0,
            system_id: GROUND,
        }
    }

    fn addr(&self) -> SocketAddr {
        self.socket.local_addr().expect("bound")
    }

    fn header(&mut self) -> MavHeader {
        self.sequence = self.sequence.wrapping_add(1);
        MavHeader {
            system_id: u32::from(self.system_id),
            component_id: GROUND_COMPONENT,
            sequence: self.sequence,
        }
    }

    /// A signed datagram of `message`.
    fn signed(&mut self, message: &MavMessage) -> Vec<u8> {
        let header = self.header();
        let mut out = Vec::new();
        self.signer
            .write(&mut out, header, message)
            .expect("encode");
        out
    }

    fn send(&mut self, to: SocketAddr, message: &MavMessage) {
        let datagram = self.signed(message);
        self.socket.send_to(&datagram, to).expect("send");
    }

    fn command(&mut self, to: SocketAddr, command: OperatorCommand, confirmation: u8) {
        let m = encode_command(command, 0, 0, confirmation);
        self.send(to, &MavMessage::COMMAND_LONG(m));
    }

    /// Messages received until `deadline`, or until `done` says so.
    fn receive(
        &mut self,
        within: Duration,
        mut done: impl FnMut(&MavHeader, &MavMessage) -> bool,
    ) -> Vec<(MavHeader, MavMessage)> {
        let deadline = Instant::now() + within;
        let mut got = Vec::new();
        let mut buffer = [0u8; 1024];
        let mut refusals = SigningRefusals::default();
        while Instant::now() < deadline {
            let Ok((n, _)) = self.socket.recv_from(&mut buffer) else {
                continue;
            };
            let mut finished = false;
            read_datagram(&buffer[..n], Some(&self.signer), &mut refusals, |h, m| {
                finished |= done(&h, &m);
                got.push((h, m));
            });
            if finished {
                break;
            }
        }
        assert_eq!(
            refusals,
            SigningRefusals::default(),
            "telemetry must be signed"
        );
        got
    }

    /// The next COMMAND_ACK, and the messages before it.
    fn ack(&mut self, within: Duration) -> (Option<MavResult>, Vec<(MavHeader, MavMessage)>) {
        let got = self.receive(within, |_, m| matches!(m, MavMessage::COMMAND_ACK(_)));
        let result = got.iter().find_map(|(_, m)| match m {
            MavMessage::COMMAND_ACK(a) => Some(a.result),
            _ => None,
        });
        (result, got)
    }
}

/// Stands in for the control loop: answers each command as `answer` says, publishes a status
/// every 10 ms, and records what it received.
struct TestLoop {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    received: Arc<Mutex<Vec<OperatorCommand>>>,
    status: Arc<Mutex<OnboardStatus>>,
}

impl TestLoop {
    fn start(
        mut port: CommandPort,
        answer: impl Fn(&OperatorCommand) -> CommandOutcome + Send + 'static,
    ) -> TestLoop {
        let stop = Arc::new(AtomicBool::new(false));
        let received = Arc::new(Mutex::new(Vec::new()));
        let status = Arc::new(Mutex::new(OnboardStatus {
            state: SafetyState::Standby,
            air_left_fraction: 0.8,
            valve_duty: 0.1,
            tension_n: Some(1.5),
            reel_length_m: Some(2.0),
            clock_offset_ns: Some(3_000_000),
            gyro_healthy: true,
            fix_age_s: Some(0.05),
            ..OnboardStatus::default()
        }));
        let thread = {
            let (stop, received, status) = (stop.clone(), received.clone(), status.clone());
            std::thread::spawn(move || {
                while !stop.load(Ordering::Relaxed) {
                    while let Some(command) = port.next_command() {
                        received.lock().expect("not poisoned").push(command.command);
                        port.answer(command.token, answer(&command.command));
                    }
                    let snapshot = *status.lock().expect("not poisoned");
                    port.publish(&snapshot);
                    std::thread::sleep(Duration::from_millis(10));
                }
            })
        };
        TestLoop {
            stop,
            thread: Some(thread),
            received,
            status,
        }
    }

    fn received(&self) -> Vec<OperatorCommand> {
        self.received.lock().expect("not poisoned").clone()
    }
}

impl Drop for TestLoop {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            t.join().expect("the test loop does not panic");
        }
    }
}

fn wait_for(within: Duration, mut condition: impl FnMut() -> bool) -> bool {
    let deadline = Instant::now() + within;
    while Instant::now() < deadline {
        if condition() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    condition()
}

#[test]
fn commands_round_trip_with_their_ack() {
    let key = key(1);
    let mut station = Station::new(&key);
    let (link, port) =
        CommandLink::start(config(2, vec![]), signing(&key, BOARD_LINK), Instant::now())
            .expect("the link starts");
    let test_loop = TestLoop::start(port, |command| match command {
        OperatorCommand::Hold => CommandOutcome::Denied { reason: 42 },
        OperatorCommand::Abort => CommandOutcome::TemporarilyRejected,
        _ => CommandOutcome::Accepted,
    });
    let to = link.local_addr();
    let start = OperatorCommand::Start {
        at: Timestamp::from_nanos(987_654_321_000_000),
        run_id: 0x0102_0304,
    };
    let expected = [
        (OperatorCommand::Arm, MavResult::MAV_RESULT_ACCEPTED),
        (OperatorCommand::Disarm, MavResult::MAV_RESULT_ACCEPTED),
        (start, MavResult::MAV_RESULT_ACCEPTED),
        (OperatorCommand::Hold, MavResult::MAV_RESULT_DENIED),
        (
            OperatorCommand::Abort,
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
        ),
    ];
    for (command, result) in expected {
        station.command(to, command, 0);
        let (got, before) = station.ack(Duration::from_secs(1));
        assert_eq!(got, Some(result), "{command:?}");
        if command == OperatorCommand::Hold {
            let reason = before.iter().find_map(|(_, m)| match m {
                MavMessage::STATUSTEXT(t) => parse_denial(t.text.to_str().ok()?)
                    .map(|(name, reason)| (name.to_string(), reason)),
                _ => None,
            });
            assert_eq!(reason, Some(("DO_PAUSE_CONTINUE".to_string(), 42)));
        }
    }
    assert_eq!(
        test_loop.received(),
        expected.map(|(c, _)| c).to_vec(),
        "each command reached the loop once, Start's time and run id exactly"
    );
    // The counters are published just after the sends they count.
    assert!(wait_for(Duration::from_millis(200), || link
        .stats()
        .acks_sent
        == 5));
    let stats = link.stats();
    assert_eq!(stats.commands_queued, 5);
    assert_eq!(stats.acks_sent, 5);
    assert_eq!(stats.refused_signing(), 0);
}

#[test]
fn unsupported_misaddressed_and_foreign_system_commands_are_not_queued() {
    let key = key(2);
    let mut station = Station::new(&key);
    let (link, mut port) =
        CommandLink::start(config(2, vec![]), signing(&key, BOARD_LINK), Instant::now())
            .expect("the link starts");
    let mut land = encode_command(OperatorCommand::Arm, 2, 0, 0);
    land.command = MavCmd::MAV_CMD_NAV_LAND;
    station.send(link.local_addr(), &MavMessage::COMMAND_LONG(land));
    let (result, _) = station.ack(Duration::from_secs(1));
    assert_eq!(result, Some(MavResult::MAV_RESULT_UNSUPPORTED));
    // Addressed to another simulator: ignored.
    station.send(
        link.local_addr(),
        &MavMessage::COMMAND_LONG(encode_command(OperatorCommand::Arm, 3, 0, 0)),
    );
    assert!(wait_for(Duration::from_secs(1), || link.stats().not_for_us == 1));
    // From another MAVLink system id (a peer, say), signed with the right key: refused.
    let mut other = Station::new(&key);
    other.system_id = 3;
    other.command(link.local_addr(), OperatorCommand::Arm, 0);
    assert!(wait_for(Duration::from_secs(1), || link
        .stats()
        .refused_system
        == 1));
    assert_eq!(port.next_command(), None);
    assert_eq!(link.stats().commands_unsupported, 1);
    assert_eq!(link.stats().commands_queued, 0);
}

#[test]
fn telemetry_arrives_at_the_configured_rates() {
    let key = key(3);
    let mut station = Station::new(&key);
    let (link, port) = CommandLink::start(
        config(2, vec![station.addr()]),
        signing(&key, BOARD_LINK),
        Instant::now(),
    )
    .expect("the link starts");
    let _test_loop = TestLoop::start(port, |_| CommandOutcome::Accepted);
    // Let the first status arrive, then count over 1.5 s.
    std::thread::sleep(Duration::from_millis(100));
    let _ = station.receive(Duration::from_millis(1), |_, _| false);
    let window = Duration::from_millis(1500);
    let got = station.receive(window, |_, _| false);
    let mut counts: HashMap<String, usize> = HashMap::new();
    for (header, message) in &got {
        assert_eq!(header.system_id, 2);
        let name = match message {
            MavMessage::NAMED_VALUE_FLOAT(v) => v.name.to_str().expect("UTF-8").to_string(),
            MavMessage::NAMED_VALUE_INT(v) => v.name.to_str().expect("UTF-8").to_string(),
            m => mavlink::Message::message_name(m).to_string(),
        };
        *counts.entry(name).or_default() += 1;
    }
    let count = |name: &str| counts.get(name).copied().unwrap_or(0);
    // Expected count over 1.5 s, ±1 plus 20 % slack for a loaded machine.
    for (name, hz) in [
        ("HEARTBEAT", 1.0),
        ("ATTITUDE", 10.0),
        ("LOCAL_POSITION_NED", 10.0),
        ("SYS_STATUS", 1.0),
        ("duty", 5.0),
        ("tension", 5.0),
        ("reel_len", 5.0),
        ("offset_ms", 5.0),
        ("run_id", 5.0),
        ("c_gyro_b", 5.0),
    ] {
        let expected: f64 = hz * window.as_secs_f64();
        let n = count(name) as f64;
        assert!(
            (n - expected).abs() <= 1.0 + 0.2 * expected,
            "{name}: {n} in 1.5 s, expected about {expected} ({counts:?})"
        );
    }
    // Shared-config hashes and file names every 5 s: none in this window after the first burst.
    assert!(count("h_gains") <= 1, "{counts:?}");
    let values: HashMap<String, f32> = got
        .iter()
        .filter_map(|(_, m)| match m {
            MavMessage::NAMED_VALUE_FLOAT(v) => Some((v.name.to_str().ok()?.to_string(), v.value)),
            _ => None,
        })
        .collect();
    assert_eq!(values["tension"], 1.5);
    assert_eq!(values["offset_ms"], 3.0);
    assert_eq!(values["c_gyro_b"], 0.25);
    let sys = got.iter().find_map(|(_, m)| match m {
        MavMessage::SYS_STATUS(s) => Some(s.battery_remaining),
        _ => None,
    });
    assert_eq!(sys, Some(80));
    drop(link);
}

#[test]
fn a_new_listener_is_told_the_configuration_at_once() {
    let key = key(4);
    let mut station = Station::new(&key);
    let (link, _port) =
        CommandLink::start(config(2, vec![]), signing(&key, BOARD_LINK), Instant::now())
            .expect("the link starts");
    std::thread::sleep(Duration::from_millis(50));
    // Any signed message from the ground station's system id makes its address a destination.
    station.send(
        link.local_addr(),
        &MavMessage::HEARTBEAT(ground_link::heartbeat(SafetyState::Standby, 0)),
    );
    let mut texts = Vec::new();
    station.receive(Duration::from_millis(500), |_, m| {
        if let MavMessage::STATUSTEXT(t) = m {
            texts.push(t.text.to_str().expect("UTF-8").to_string());
        }
        texts.len() == 2
    });
    assert_eq!(
        texts,
        [
            "cfg 1/2 rig 11223344 rig.toml",
            "cfg 2/2 gains 5e6f7a8b gains.toml"
        ]
    );
    assert!(wait_for(Duration::from_millis(200), || {
        link.stats().destinations_learned == 1
    }));
}

#[test]
fn heartbeat_round_trips_each_safety_state() {
    let key = key(5);
    let mut station = Station::new(&key);
    let mut config = config(2, vec![station.addr()]);
    config.rates.heartbeat_hz = 50.0;
    let (_link, port) = CommandLink::start(config, signing(&key, BOARD_LINK), Instant::now())
        .expect("the link starts");
    let test_loop = TestLoop::start(port, |_| CommandOutcome::Accepted);
    for (i, state) in SafetyState::ALL.into_iter().enumerate() {
        let reason = 1000 + i as u16;
        {
            let mut status = test_loop.status.lock().expect("not poisoned");
            status.state = state;
            status.reason = reason;
        }
        let mut seen = None;
        station.receive(Duration::from_secs(1), |_, m| {
            if let MavMessage::HEARTBEAT(h) = m {
                if heartbeat_state(h) == Some((state, reason)) {
                    seen = Some(h.system_status);
                    return true;
                }
            }
            false
        });
        assert_eq!(seen, Some(state.mav_state()), "{state:?}");
    }
    assert_eq!(
        SafetyState::Abort.mav_state(),
        MavState::MAV_STATE_FLIGHT_TERMINATION
    );
}

#[test]
fn peer_heartbeats_are_queued_for_the_control_loop() {
    let key = key(6);
    let epoch = Instant::now();
    let mut b_config = config(2, vec![]);
    // B's peer 1's address is not known yet (A is not bound); B only needs its id.
    b_config.peers = vec![(1, SocketAddr::from(([127, 0, 0, 1], 9)))];
    let (b, mut b_port) =
        CommandLink::start(b_config, signing(&key, 2), epoch).expect("the link starts");
    let mut a_config = config(1, vec![]);
    a_config.peers = vec![(2, b.local_addr())];
    a_config.rates.heartbeat_hz = 20.0;
    let (_a, mut a_port) =
        CommandLink::start(a_config, signing(&key, 1), epoch).expect("the link starts");
    a_port.publish(&OnboardStatus {
        state: SafetyState::Running,
        reason: 5,
        ..OnboardStatus::default()
    });
    let mut beat = None;
    assert!(wait_for(Duration::from_secs(1), || {
        while let Some(b) = b_port.next_peer() {
            if b.state == SafetyState::Running {
                beat = Some(b);
            }
        }
        beat.is_some()
    }));
    let beat = beat.expect("a heartbeat");
    assert_eq!((beat.simulator, beat.reason), (1, 5));
    assert!(beat.received > Timestamp::ZERO);
    assert!(wait_for(Duration::from_millis(200), || b
        .stats()
        .peer_heartbeats
        >= 1));
}

/// Timing-sensitive. At the 1 Hz heartbeat a peer would learn of a stop up to a second late:
/// a change of the published state goes out at once.
#[test]
fn a_change_of_state_reaches_the_peers_at_once() {
    let key = key(16);
    let epoch = Instant::now();
    let mut b_config = config(2, vec![]);
    b_config.peers = vec![(1, SocketAddr::from(([127, 0, 0, 1], 9)))];
    let (b, mut b_port) =
        CommandLink::start(b_config, signing(&key, 2), epoch).expect("the link starts");
    let mut a_config = config(1, vec![]);
    a_config.peers = vec![(2, b.local_addr())];
    let (a, mut a_port) =
        CommandLink::start(a_config, signing(&key, 1), epoch).expect("the link starts");
    let running = OnboardStatus {
        state: SafetyState::Running,
        ..OnboardStatus::default()
    };
    a_port.publish(&running);
    assert!(wait_for(Duration::from_secs(2), || {
        let mut seen = false;
        while let Some(p) = b_port.next_peer() {
            seen |= p.state == SafetyState::Running;
        }
        seen
    }));
    // Well inside the heartbeat period, the state changes.
    std::thread::sleep(Duration::from_millis(100));
    let changed = Instant::now();
    a_port.publish(&OnboardStatus {
        state: SafetyState::SafeHold,
        ..running
    });
    let mut held = None;
    assert!(wait_for(Duration::from_millis(500), || {
        while let Some(p) = b_port.next_peer() {
            if p.state == SafetyState::SafeHold {
                held = Some(changed.elapsed());
            }
        }
        held.is_some()
    }));
    let after = held.expect("told");
    eprintln!(
        "the peer heard of the hold {:.1} ms after it",
        after.as_secs_f64() * 1e3
    );
    assert!(after < Duration::from_millis(60), "{after:?}");
    assert!(a.stats().state_change_heartbeats >= 1);
}

#[test]
fn unsigned_foreign_and_replayed_commands_are_dropped_and_counted() {
    let key = key(7);
    let mut station = Station::new(&key);
    let mut intruder = Station::new(&self::key(8));
    let (link, mut port) =
        CommandLink::start(config(2, vec![]), signing(&key, BOARD_LINK), Instant::now())
            .expect("the link starts");
    let to = link.local_addr();
    let start = OperatorCommand::Start {
        at: Timestamp::from_nanos(5_000_000_000),
        run_id: 9,
    };
    let commands = [OperatorCommand::Arm, start, OperatorCommand::Abort];
    for command in commands {
        let message = MavMessage::COMMAND_LONG(encode_command(command, 2, 0, 0));
        // Unsigned.
        let mut unsigned = Vec::new();
        let header = station.header();
        write_v2_msg(&mut unsigned, header, &message).expect("encode");
        station.socket.send_to(&unsigned, to).expect("send");
        // Signed with another key.
        intruder.send(to, &message);
    }
    assert!(wait_for(Duration::from_secs(1), || {
        let s = link.stats();
        s.refused_unsigned == 3 && s.refused_bad_signature == 3
    }));
    assert_eq!(
        port.next_command(),
        None,
        "nothing refused reaches the loop"
    );
    // Genuine ones, each then replayed byte for byte.
    for command in commands {
        let datagram = station.signed(&MavMessage::COMMAND_LONG(encode_command(command, 2, 0, 0)));
        station.socket.send_to(&datagram, to).expect("send");
        let mut got = None;
        assert!(wait_for(Duration::from_secs(1), || {
            got = port.next_command();
            got.is_some()
        }));
        let got = got.expect("a command");
        assert_eq!(got.command, command);
        port.answer(got.token, CommandOutcome::Accepted);
        // Beyond the retry memory's reach too: the replay is refused by its signature's
        // timestamp, before decoding.
        station.socket.send_to(&datagram, to).expect("send");
    }
    assert!(wait_for(Duration::from_secs(1), || link
        .stats()
        .refused_replay
        == 3));
    std::thread::sleep(Duration::from_millis(50));
    assert_eq!(port.next_command(), None, "no replay reaches the loop");
    let stats = link.stats();
    assert_eq!(stats.commands_queued, 3);
    assert_eq!(stats.commands_duplicate, 0);
    assert_eq!(
        (
            stats.refused_unsigned,
            stats.refused_bad_signature,
            stats.refused_replay
        ),
        (3, 3, 3)
    );
}

#[test]
fn a_retry_is_not_queued_twice_and_gets_the_same_ack() {
    let key = key(9);
    let mut station = Station::new(&key);
    let (link, mut port) =
        CommandLink::start(config(2, vec![]), signing(&key, BOARD_LINK), Instant::now())
            .expect("the link starts");
    let to = link.local_addr();
    station.command(to, OperatorCommand::Arm, 0);
    station.command(to, OperatorCommand::Arm, 1);
    assert!(wait_for(Duration::from_secs(1), || {
        link.stats().commands_duplicate == 1
    }));
    let first = port.next_command().expect("a command queued");
    assert_eq!(port.next_command(), None, "the retry was not queued");
    port.answer(first.token, CommandOutcome::Denied { reason: 3 });
    let (result, _) = station.ack(Duration::from_secs(1));
    assert_eq!(result, Some(MavResult::MAV_RESULT_DENIED));
    // A retry after the answer (its ACK lost) gets the same answer, not a second command.
    station.command(to, OperatorCommand::Arm, 2);
    let (result, before) = station.ack(Duration::from_secs(1));
    assert_eq!(result, Some(MavResult::MAV_RESULT_DENIED));
    assert!(
        before
            .iter()
            .any(|(_, m)| matches!(m, MavMessage::STATUSTEXT(t)
        if parse_denial(t.text.to_str().expect("UTF-8")) == Some(("COMPONENT_ARM_DISARM", 3))))
    );
    assert_eq!(port.next_command(), None);
    assert!(wait_for(Duration::from_millis(200), || link
        .stats()
        .acks_sent
        == 2));
    let stats = link.stats();
    assert_eq!(
        (
            stats.commands_queued,
            stats.commands_duplicate,
            stats.acks_sent,
            stats.acks_repeated
        ),
        (1, 2, 2, 1)
    );
    // Another command is not a retry.
    let other: COMMAND_LONG_DATA = encode_command(OperatorCommand::Disarm, 2, 0, 0);
    station.send(to, &MavMessage::COMMAND_LONG(other));
    assert!(wait_for(Duration::from_secs(1), || port
        .next_command()
        .is_some()));
}

#[test]
fn status_texts_reach_the_station_and_overflow_is_counted() {
    let key = key(10);
    let mut station = Station::new(&key);
    let (link, mut port) = CommandLink::start(
        config(2, vec![station.addr()]),
        signing(&key, BOARD_LINK),
        Instant::now(),
    )
    .expect("the link starts");
    port.status_text(ground_link::Severity::Warning, "valve 3 stuck open");
    let mut texts = Vec::new();
    station.receive(Duration::from_secs(1), |_, m| {
        if let MavMessage::STATUSTEXT(t) = m {
            if !t.text.to_str().expect("UTF-8").starts_with("cfg ") {
                texts.push((t.severity, t.text.to_str().expect("UTF-8").to_string()));
            }
        }
        !texts.is_empty()
    });
    assert_eq!(
        texts,
        [(
            mavlink::dialects::common::MavSeverity::MAV_SEVERITY_WARNING,
            "valve 3 stuck open".to_string()
        )]
    );
    // More than the queue holds at once: what does not fit is dropped and counted, never
    // waited for. Longer than 50 bytes: cut.
    let long = "x".repeat(80);
    for _ in 0..40 {
        port.status_text(ground_link::Severity::Info, &long);
    }
    assert!(wait_for(Duration::from_secs(1), || {
        let s = link.stats();
        s.statustext_sent + s.statustext_dropped == 41
    }));
    let stats = link.stats();
    assert!(stats.statustext_dropped > 0, "{stats:?}");
    let got = station.receive(Duration::from_millis(200), |_, _| false);
    assert!(
        got.iter()
            .any(|(_, m)| matches!(m, MavMessage::STATUSTEXT(t)
        if t.text.to_str().expect("UTF-8") == &long[..50]))
    );
}

#[test]
fn bad_configurations_are_refused() {
    let epoch = Instant::now();
    let mut zero_rate = config(2, vec![]);
    zero_rate.rates.attitude_hz = 0.0;
    let mut nan_rate = config(2, vec![]);
    nan_rate.rates.values_hz = f64::NAN;
    let mut peer_is_self = config(2, vec![]);
    peer_is_self.peers = vec![(2, SocketAddr::from(([127, 0, 0, 1], 9)))];
    let mut ground_is_self = config(2, vec![]);
    ground_is_self.ground_system_id = 2;
    for bad in [
        zero_rate,
        nan_rate,
        peer_is_self,
        ground_is_self,
        config(0, vec![]),
    ] {
        assert!(matches!(
            CommandLink::start(bad, None, epoch),
            Err(ground_link::CommandLinkError::Config(_))
        ));
    }
    assert_eq!(
        TelemetryRates::default(),
        TelemetryRates {
            heartbeat_hz: 1.0,
            attitude_hz: 10.0,
            position_hz: 10.0,
            sys_status_hz: 1.0,
            values_hz: 5.0
        }
    );
    fn is_send<T: Send>() {}
    is_send::<CommandPort>();
}
