//! Forged packets against the unmodified `fly` binary in its own process, waiting for the
//! operator in Standby with a signed position station and a signed command link: unsigned,
//! wrong-key and replayed ODOMETRY, TIMESYNC (requests, and replies crafted to put the ground
//! clock seconds off) and COMMAND_LONG (arm, start, abort), sent to both of its sockets. None
//! changes the state, the clock offset or the estimate, and each is counted on the link it
//! reached. PARAM_SET is not covered: the links have no parameters yet.
//!
//! The position link reads only datagrams from the ground station's address, so a relay
//! takes that address, as an attacker on the path (or one spoofing the source) would: it
//! forwards both ways, captures genuine signed datagrams to replay, sees the on-board
//! TIMESYNC requests so that a forged reply answers a real one, and sends the forgeries from
//! the station's address. The same forgeries from a bare socket are counted as from an
//! unknown address. A replay is always of a genuine datagram captured from the wire, and only
//! sent to a link that has heard its signing stream (to any other it is a new stream).
//!
//! The command link's refusals are told only as one total (`cl_refused`), so each kind goes in
//! a round of its own with the total read between rounds; the position link's are in the
//! flight log by kind (`/status/ground_link`).
//!
//! A forged fix 1 m off that got through would be refused by the estimator's innovation gate
//! rather than move the estimate, so a refused fix counts as a leak too; a forged clock that
//! got through moves the estimate, through the fixes' capture times. Timing-sensitive (real
//! clocks, real sockets).

mod common;
mod onboard_rig;

use ground_link::command::{OperatorCommand, encode_command, encode_message, read_datagram};
use ground_link::receiver::pose_fix;
use ground_link::signing::{LinkKey, Signer, SigningRefusals, SigningSettings};
use ground_link::station::{StationFix, odometry};
use ground_station::{SimStatus, Station, StationConfig, ground_now};
use mavlink::MavHeader;
use mavlink::dialects::common::{MavCmd, MavMessage, TIMESYNC_DATA};
use onboard_rig::{Rig, wait_exit};
use rig_api::Timestamp;
use serde_json::Value;
use std::net::{SocketAddr, UdpSocket};
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

const KEY: [u8; 32] = [0x5a; 32];
const OTHER_KEY: [u8; 32] = [0x11; 32];
/// groundctl's MAVLink ids and signing link id.
const STATION_SYSTEM: u8 = 255;
const STATION_COMPONENT: u8 = 190;
const STATION_LINK: u8 = 2;
/// The position station's (the rig's `GroundStation`): system 255 too.
const POSITION_COMPONENT: u8 = 197;
const POSITION_LINK: u8 = 0;
/// How far a forged TIMESYNC reply puts the ground clock from its true offset.
const FORGED_CLOCK_STEP_NS: i64 = 3_000_000_000;
/// How far a forged ODOMETRY puts the simulator from where it is.
const FORGED_DISPLACEMENT_M: f64 = 1.0;
/// Forged replies of each kind, one per on-board request: more than the estimator's
/// `jump_samples` (5), so leaked ones would restart it on the forged clock.
const FORGED_REPLIES: u32 = 6;
/// The offset may wander this much in the normal jitter of the round trips.
const OFFSET_TOLERANCE_NS: i64 = 1_000_000;
/// The estimate's distance from the genuine fixes may grow this much.
const ESTIMATE_TOLERANCE_M: f64 = 0.003;

fn settings(key: [u8; 32], link_id: u8) -> SigningSettings {
    SigningSettings {
        key: LinkKey::from_bytes(key),
        link_id,
    }
}

fn free_udp() -> SocketAddr {
    UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .expect("a free port")
}

fn write_key(dir: &Path) -> PathBuf {
    let path = dir.join("link.key");
    let hex: String = KEY.iter().map(|b| format!("{b:02x}")).collect();
    std::fs::write(&path, format!("{hex}\n")).expect("write the key");
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).expect("chmod");
    path
}

/// Every message of a datagram, unverified.
fn decode(datagram: &[u8]) -> Vec<MavMessage> {
    let mut out = Vec::new();
    read_datagram(datagram, None, &mut SigningRefusals::default(), |_, m| {
        out.push(m)
    });
    out
}

/// One frame: signed with `signer`, or unsigned.
fn frame(signer: Option<&Signer>, component: u8, message: &MavMessage) -> Vec<u8> {
    let header = MavHeader {
        system_id: u32::from(STATION_SYSTEM),
        component_id: component,
        sequence: 0,
    };
    let mut out = Vec::new();
    encode_message(&mut out, signer, header, message).expect("encodes");
    out
}

fn command_message(command: OperatorCommand) -> MavMessage {
    MavMessage::COMMAND_LONG(encode_command(command, 1, 0, 0))
}

/// A reply to the request sent at `ts1` that says the ground clock is `offset_ns` plus
/// [`FORGED_CLOCK_STEP_NS`] ahead.
fn forged_reply(ts1: i64, offset_ns: i64) -> MavMessage {
    MavMessage::TIMESYNC(TIMESYNC_DATA {
        tc1: ts1 + offset_ns + FORGED_CLOCK_STEP_NS,
        ts1,
    })
}

/// An ODOMETRY captured `now` that puts the simulator [`FORGED_DISPLACEMENT_M`] from `at`
/// and half a radian off its heading.
fn far_fix(now: Timestamp, at: Point) -> StationFix {
    StationFix {
        capture_time: now,
        x_m: at.x_m + FORGED_DISPLACEMENT_M,
        y_m: at.y_m,
        heading_rad: at.heading_rad + 0.5,
        sigma_pos_m: 0.001,
        sigma_heading_rad: 0.005,
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Forgery {
    Unsigned,
    WrongKey,
}

/// A genuine fix: capture time (station clock, ns) and pose.
#[derive(Clone, Copy, Debug)]
struct Point {
    t_ns: u64,
    x_m: f64,
    y_m: f64,
    heading_rad: f64,
}

/// What the relay saw and is to do.
#[derive(Debug, Default)]
struct Seen {
    /// Every genuine fix, in arrival order.
    track: Vec<Point>,
    /// The newest genuine ODOMETRY and TIMESYNC reply, byte for byte.
    fix: Option<Vec<u8>>,
    reply: Option<Vec<u8>>,
    /// `tc1 - ts1` of the newest genuine reply: the offset, within half a round trip.
    offset_ns: Option<i64>,
    /// `ts1` of the newest on-board request.
    request_ts1: Option<i64>,
    /// TIMESYNC answers from on board: it answers only the requests it accepted.
    answers_from_fly: u64,
    /// Forged replies still to send, one per on-board request.
    forging: Option<(Forgery, u32)>,
    forged_replies: u64,
}

/// Sits at the ground station's address as `fly` knows it, between it and the station.
struct Relay {
    socket: Arc<UdpSocket>,
    fly: SocketAddr,
    seen: Arc<Mutex<Seen>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Relay {
    fn start(at: SocketAddr, station: SocketAddr, fly: SocketAddr) -> Relay {
        let socket = Arc::new(UdpSocket::bind(at).expect("bind the relay"));
        socket
            .set_read_timeout(Some(Duration::from_millis(5)))
            .expect("read timeout");
        let seen = Arc::new(Mutex::new(Seen::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let (s, sn, st) = (Arc::clone(&socket), Arc::clone(&seen), Arc::clone(&stop));
        let thread = std::thread::spawn(move || relay(&s, station, fly, &sn, &st));
        Relay {
            socket,
            fly,
            seen,
            stop,
            thread: Some(thread),
        }
    }

    /// Send to `fly` from the station's address.
    fn inject(&self, bytes: &[u8]) {
        self.socket.send_to(bytes, self.fly).expect("inject");
    }

    fn seen<R>(&self, f: impl FnOnce(&mut Seen) -> R) -> R {
        f(&mut self.seen.lock().expect("lock"))
    }
}

impl Drop for Relay {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn relay(
    socket: &UdpSocket,
    station: SocketAddr,
    fly: SocketAddr,
    seen: &Mutex<Seen>,
    stop: &AtomicBool,
) {
    let wrong = Signer::new(&settings(OTHER_KEY, POSITION_LINK));
    let mut buffer = [0u8; 1024];
    while !stop.load(Ordering::Relaxed) {
        let Ok((n, from)) = socket.recv_from(&mut buffer) else {
            continue;
        };
        let datagram = &buffer[..n];
        let mut seen = seen.lock().expect("lock");
        if from == fly {
            for message in decode(datagram) {
                let MavMessage::TIMESYNC(t) = message else {
                    continue;
                };
                if t.tc1 != 0 {
                    seen.answers_from_fly += 1;
                    continue;
                }
                seen.request_ts1 = Some(t.ts1);
                if let (Some((kind, left)), Some(offset)) = (seen.forging, seen.offset_ns) {
                    let signer = (kind == Forgery::WrongKey).then_some(&wrong);
                    let bytes = frame(signer, POSITION_COMPONENT, &forged_reply(t.ts1, offset));
                    // Before the request goes on: the forgery arrives ahead of the answer.
                    let _ = socket.send_to(&bytes, fly);
                    seen.forged_replies += 1;
                    seen.forging = (left > 1).then_some((kind, left - 1));
                }
            }
            let _ = socket.send_to(datagram, station);
        } else if from == station {
            for message in decode(datagram) {
                match message {
                    MavMessage::ODOMETRY(o) => {
                        if let Ok(f) = pose_fix(1, &o) {
                            seen.track.push(Point {
                                t_ns: f.capture_time.as_nanos(),
                                x_m: f.x_m,
                                y_m: f.y_m,
                                heading_rad: f.heading_rad,
                            });
                        }
                        seen.fix = Some(datagram.to_vec());
                    }
                    MavMessage::TIMESYNC(t) if t.tc1 != 0 => {
                        seen.offset_ns = Some(t.tc1 - t.ts1);
                        seen.reply = Some(datagram.to_vec());
                    }
                    _ => {}
                }
            }
            let _ = socket.send_to(datagram, fly);
        }
    }
}

/// The next datagram on `socket` with a message `want` takes, byte for byte.
fn capture(socket: &UdpSocket, want: impl Fn(&MavMessage) -> bool) -> Vec<u8> {
    let until = Instant::now() + Duration::from_secs(3);
    let mut buffer = [0u8; 1024];
    while Instant::now() < until {
        if let Ok((n, _)) = socket.recv_from(&mut buffer) {
            if decode(&buffer[..n]).iter().any(&want) {
                return buffer[..n].to_vec();
            }
        }
    }
    panic!("nothing to capture arrived");
}

fn is_command(cmd: MavCmd) -> impl Fn(&MavMessage) -> bool {
    move |m| matches!(m, MavMessage::COMMAND_LONG(c) if c.command == cmd)
}

/// The rig with its position station behind a relay, and `fly` set to wait for the operator
/// on a signed command link: (rig, relay, fly's position socket, its command socket, key).
fn relayed_rig() -> (Rig, Relay, SocketAddr, SocketAddr, PathBuf) {
    let rig = Rig::start_with(
        Some(settings(KEY, POSITION_LINK)),
        ground_now().as_nanos() as i64 - 1_000_000,
    );
    let key = write_key(rig.dir.path());
    let text = std::fs::read_to_string(&rig.onboard).expect("read the on-board file");
    // The station sends its fixes to the address the rig gave fly: the relay takes it.
    let given = text
        .lines()
        .find_map(|l| l.strip_prefix("bind = \""))
        .and_then(|v| v.strip_suffix('"'))
        .expect("the ground link's bind")
        .to_string();
    let station = rig.station.local_addr();
    let (ground, command) = (free_udp(), free_udp());
    let relay = Relay::start(given.parse().expect("an address"), station, ground);
    let text = text
        .replace(
            &format!("bind = \"{given}\""),
            &format!("bind = \"{ground}\""),
        )
        .replace(
            &format!("ground_station = \"{station}\""),
            &format!("ground_station = \"{given}\""),
        )
        .replace("start = \"at-epoch\"", "start = \"operator\"");
    let text = format!(
        "{text}[ground_link.signing]\nkey_file = \"{}\"\nlink_id = 1\n\
         [command_link]\nbind = \"{command}\"\n",
        key.display()
    );
    std::fs::write(&rig.onboard, text).expect("write the on-board file");
    (rig, relay, ground, command, key)
}

/// groundctl's station with simulator 1 at `address`.
fn groundctl(rig: &Rig, name: &str, address: SocketAddr, key: &Path, patient: bool) -> Station {
    let (ack, retries, status) = if patient { (300, 5, 1500) } else { (1, 0, 1) };
    let text = format!(
        "bind = \"127.0.0.1:0\"\nsystem_id = {STATION_SYSTEM}\ncomponent_id = {STATION_COMPONENT}\n\
         key_file = \"{}\"\nlink_id = {STATION_LINK}\nack_timeout_ms = {ack}\nretries = {retries}\n\
         status_timeout_ms = {status}\nlog_file = \"{}\"\n\
         [[simulators]]\nid = 1\naddress = \"{address}\"\n",
        key.display(),
        rig.dir.path().join(format!("{name}.jsonl")).display()
    );
    let path = rig.dir.path().join(format!("{name}.toml"));
    std::fs::write(&path, text).expect("write the station file");
    Station::connect(StationConfig::load(&path).expect("station file")).expect("station")
}

fn status(station: &mut Station) -> SimStatus {
    station.status(&[1], Duration::from_millis(1500)).remove(0)
}

/// Messages of one topic: (log time, record).
fn topic(bytes: &[u8], topic: &str) -> Vec<(u64, Value)> {
    let (messages, _) = flight_log::read_messages_lenient(bytes);
    messages
        .into_iter()
        .filter(|m| m.topic == topic)
        .filter_map(|m| Some((m.log_time, serde_json::from_slice(&m.data).ok()?)))
        .collect()
}

fn counter(status: &Value, path: &[&str]) -> u64 {
    path.iter()
        .fold(status, |v, k| &v[*k])
        .as_u64()
        .unwrap_or_else(|| panic!("no {path:?} in {status}"))
}

fn offset_ns(status: &Value) -> i64 {
    status["timesync"]["offset_ns"]
        .as_i64()
        .unwrap_or_else(|| panic!("no offset in {status}"))
}

/// The genuine pose at station time `t_ns`, between two fixes at most 0.2 s apart.
fn truth(track: &[Point], t_ns: i128) -> Option<(f64, f64)> {
    let i = track.partition_point(|p| i128::from(p.t_ns) < t_ns);
    let (a, b) = (track.get(i.checked_sub(1)?)?, track.get(i)?);
    let span = (b.t_ns - a.t_ns) as f64;
    if span <= 0.0 || span > 2e8 {
        return None;
    }
    let w = (t_ns - i128::from(a.t_ns)) as f64 / span;
    Some((a.x_m + w * (b.x_m - a.x_m), a.y_m + w * (b.y_m - a.y_m)))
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
fn forged_odometry_timesync_and_commands_change_nothing_and_are_counted() {
    let started = Instant::now();
    let (rig, relay, ground, command, key) = relayed_rig();
    let mut flying = Flying(rig.fly());
    let mut station = groundctl(&rig, "groundctl", command, &key, true);
    let until = Instant::now() + Duration::from_secs(10);
    while status(&mut station).state.as_deref() != Some("standby") {
        assert!(
            Instant::now() < until,
            "never in Standby; fly's log:\n{}",
            rig.stderr()
        );
    }
    // Settled: the offset converged long ago (a fix needs it), the relay has seen replies.
    std::thread::sleep(Duration::from_secs(2));
    let bytes = std::fs::read(rig.mcap()).expect("read the MCAP");
    let (t0, before) = topic(&bytes, "/status/ground_link")
        .pop()
        .expect("a /status/ground_link record");
    assert_eq!(before["timesync"]["converged"], true, "{before}");
    let offset_before = offset_ns(&before);
    let s = status(&mut station);
    assert_eq!(s.state.as_deref(), Some("standby"));
    let mut refused_before = s.command_link_refused.expect("cl_refused");
    eprintln!(
        "before: state {:?}, offset {offset_before} ns, pose ({:?}, {:?}), \
         command link refused {refused_before}, position link {before}",
        s.state, s.x_m, s.y_m
    );

    let forger = UdpSocket::bind("127.0.0.1:0").expect("bind");
    let wire = UdpSocket::bind("127.0.0.1:0").expect("bind");
    wire.set_read_timeout(Some(Duration::from_millis(20)))
        .expect("read timeout");
    let wrong_position = Signer::new(&settings(OTHER_KEY, POSITION_LINK));
    let wrong_command = Signer::new(&settings(OTHER_KEY, STATION_LINK));
    // Arm, start two seconds ahead, abort.
    let commands = || {
        [
            OperatorCommand::Arm,
            OperatorCommand::Start {
                at: Timestamp::from_nanos(ground_now().as_nanos() + 2_000_000_000),
                run_id: 9,
            },
            OperatorCommand::Abort,
        ]
    };
    let mut failures: Vec<String> = Vec::new();
    let mut check = |ok: bool, what: String| {
        if !ok {
            failures.push(what);
        }
    };
    // Forged datagrams that reached the position link from the station's address, by kind
    // (unsigned, wrong key, replay), and from an unknown address.
    let mut position_sent = [0u64; 3];
    let mut unknown_sent = 0u64;

    for (k, kind) in [Forgery::Unsigned, Forgery::WrongKey]
        .into_iter()
        .enumerate()
    {
        let position = (kind == Forgery::WrongKey).then_some(&wrong_position);
        let operator = (kind == Forgery::WrongKey).then_some(&wrong_command);
        let (offset, ts1, at) = relay.seen(|s| {
            (
                s.offset_ns.expect("a genuine reply"),
                s.request_ts1.expect("an on-board request"),
                *s.track.last().expect("a genuine fix"),
            )
        });
        let far = odometry(&far_fix(rig.station.now(), at));
        let mut frames = vec![
            frame(position, POSITION_COMPONENT, &MavMessage::ODOMETRY(far)),
            frame(
                position,
                POSITION_COMPONENT,
                &MavMessage::TIMESYNC(TIMESYNC_DATA { tc1: 0, ts1: 1 }),
            ),
            frame(position, POSITION_COMPONENT, &forged_reply(ts1, offset)),
        ];
        for c in commands() {
            frames.push(frame(operator, STATION_COMPONENT, &command_message(c)));
        }
        let forged_before = relay.seen(|s| {
            s.forging = Some((kind, FORGED_REPLIES));
            s.forged_replies
        });
        for bytes in &frames {
            relay.inject(bytes);
            forger.send_to(bytes, ground).expect("send");
            forger.send_to(bytes, command).expect("send");
        }
        let until = Instant::now() + Duration::from_secs(3);
        while relay.seen(|s| s.forging.is_some()) && Instant::now() < until {
            std::thread::sleep(Duration::from_millis(10));
        }
        let replies = relay.seen(|s| s.forged_replies) - forged_before;
        check(
            replies == u64::from(FORGED_REPLIES),
            format!("{kind:?}: only {replies} forged replies went out"),
        );
        position_sent[k] += frames.len() as u64 + replies;
        unknown_sent += frames.len() as u64;
        std::thread::sleep(Duration::from_millis(300));
        let s = status(&mut station);
        let refused = s.command_link_refused.unwrap_or(0);
        eprintln!(
            "{kind:?}: state {:?}, command link refused {refused}, pose ({:?}, {:?})",
            s.state, s.x_m, s.y_m
        );
        check(
            s.state.as_deref() == Some("standby"),
            format!("{kind:?}: the state is {:?}", s.state),
        );
        check(
            refused >= refused_before + frames.len() as u32,
            format!(
                "{kind:?}: the command link counted {} of {} forged",
                refused.saturating_sub(refused_before),
                frames.len()
            ),
        );
        refused_before = refused;
    }

    // Replays, captured from the wire: what the position station signed for another
    // address, what groundctl signed for another address, and the newest genuine fix and
    // reply fly was sent (the relay's copies).
    let (offset, ts1, at) = relay.seen(|s| {
        (
            s.offset_ns.expect("a reply"),
            s.request_ts1.expect("a request"),
            *s.track.last().expect("a fix"),
        )
    });
    let wire_at = wire.local_addr().expect("address");
    rig.station
        .send_fix(wire_at, &far_fix(rig.station.now(), at))
        .expect("send");
    let far = capture(&wire, |m| matches!(m, MavMessage::ODOMETRY(_)));
    let timesync = |message: &MavMessage| {
        rig.station
            .send_message_as(wire_at, STATION_SYSTEM, POSITION_COMPONENT, message)
            .expect("send");
        capture(&wire, |m| matches!(m, MavMessage::TIMESYNC(_)))
    };
    let request = timesync(&MavMessage::TIMESYNC(TIMESYNC_DATA { tc1: 0, ts1: 1 }));
    let reply = timesync(&forged_reply(ts1, offset));
    let mut capturing = groundctl(&rig, "capture", wire_at, &key, false);
    let mut captured_commands = Vec::new();
    for c in commands() {
        let _ = match c {
            OperatorCommand::Start { at, .. } => capturing.start_at(&[1], at).1,
            c => capturing.command(&[1], c),
        };
        captured_commands.push(capture(&wire, is_command(c.mav_cmd())));
    }
    // The real station greets fly: its stream moves past the captured commands. The
    // position station's fixes do the same for its captures meanwhile.
    let s = status(&mut station);
    refused_before = s.command_link_refused.unwrap_or(0);
    std::thread::sleep(Duration::from_millis(200));
    let (fix, genuine_reply) = relay.seen(|s| {
        (
            s.fix.clone().expect("a fix"),
            s.reply.clone().expect("a reply"),
        )
    });
    let replays = [fix, genuine_reply, far, request, reply];
    for bytes in &replays {
        relay.inject(bytes);
        forger.send_to(bytes, ground).expect("send");
    }
    for bytes in &captured_commands {
        forger.send_to(bytes, command).expect("send");
    }
    position_sent[2] += replays.len() as u64;
    unknown_sent += replays.len() as u64;
    std::thread::sleep(Duration::from_millis(300));
    let s = status(&mut station);
    let refused = s.command_link_refused.unwrap_or(0);
    eprintln!(
        "Replay: state {:?}, command link refused {refused}, pose ({:?}, {:?})",
        s.state, s.x_m, s.y_m
    );
    check(
        s.state.as_deref() == Some("standby"),
        format!("Replay: the state is {:?}", s.state),
    );
    check(
        refused >= refused_before + captured_commands.len() as u32,
        format!(
            "Replay: the command link counted {} of {} replayed",
            refused.saturating_sub(refused_before),
            captured_commands.len()
        ),
    );
    let forged_end = Instant::now();

    // Two flushes of the log past the last forgery, then a clean stop.
    std::thread::sleep(Duration::from_millis(1200));
    check(
        rig.valves.snapshot().iter().all(|(_, m)| m.mask == 0),
        "a valve opened".into(),
    );
    // The stop, on the on-board clock: it ends the window (the stop itself is a change of
    // state).
    let t_end = u64::try_from(i128::from(rig.station.now().as_nanos()) - i128::from(offset_before))
        .expect("a stop after the epoch");
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(flying.0.id() as i32),
        nix::sys::signal::Signal::SIGTERM,
    )
    .expect("SIGTERM");
    let exit = wait_exit(&mut flying.0, Duration::from_secs(10));
    assert_eq!(exit.code(), Some(0), "exit; log:\n{}", rig.stderr());

    let bytes = std::fs::read(rig.mcap()).expect("read the MCAP");
    let statuses: Vec<(u64, Value)> = topic(&bytes, "/status/ground_link")
        .into_iter()
        .filter(|(t, _)| *t > t0)
        .collect();
    let (_, after) = statuses
        .last()
        .cloned()
        .expect("a status after the forgeries");
    check(
        statuses.len() >= 4,
        format!("only {} status records after the start", statuses.len()),
    );

    // The position link: each forgery counted by kind, nothing reached the estimator.
    let delta = |path: &[&str]| counter(&after, path) - counter(&before, path);
    for (name, sent) in [
        ("refused_unsigned", position_sent[0]),
        ("refused_bad_signature", position_sent[1]),
        ("refused_replay", position_sent[2]),
        ("refused_source_address", unknown_sent),
    ] {
        let counted = delta(&["link", name]);
        eprintln!("position link {name}: +{counted} for {sent} forged");
        check(
            counted >= sent,
            format!("position link {name}: +{counted} for {sent} forged"),
        );
    }
    for path in [
        &["link", "timesync_requests_answered"][..],
        &["link", "timesync_replies_rejected", "no_request"],
        &["link", "timesync_replies_rejected", "deviant"],
        &["timesync", "resets"],
    ] {
        check(
            delta(path) == 0,
            format!("{path:?} moved by {}", delta(path)),
        );
    }
    let answers = relay.seen(|s| s.answers_from_fly);
    check(
        answers == 0,
        format!("fly answered {answers} TIMESYNC requests"),
    );

    // The clock offset: where it was, within the jitter, on every record since.
    let offset_after = offset_ns(&after);
    let worst = statuses
        .iter()
        .map(|(_, s)| (offset_ns(s) - offset_before).abs())
        .max()
        .unwrap_or(0);
    eprintln!(
        "offset before {offset_before} ns, after {offset_after} ns (change {} ns), \
         largest change {worst} ns",
        offset_after - offset_before
    );
    check(
        worst < OFFSET_TOLERANCE_NS
            && statuses
                .iter()
                .all(|(_, s)| s["timesync"]["converged"] == true),
        format!("the offset moved by up to {worst} ns or lost convergence"),
    );

    // The state: Standby on every cycle since the first, no change after it.
    let cycles: Vec<(u64, Value)> = topic(&bytes, "/onboard/cycle")
        .into_iter()
        .filter(|(t, _)| *t <= t_end)
        .collect();
    let first_standby = cycles
        .iter()
        .position(|(_, c)| c["mode"] == "Standby")
        .expect("a Standby cycle");
    let other = cycles[first_standby..]
        .iter()
        .find(|(_, c)| c["mode"] != "Standby");
    if let Some((_, c)) = other {
        check(
            false,
            format!("left Standby at {} s: {}", c["time_s"], c["mode"]),
        );
    }
    let events: Vec<(u64, Value)> = topic(&bytes, "/onboard/event")
        .into_iter()
        .filter(|(t, _)| *t <= t_end)
        .collect();
    let changes: Vec<&Value> = events
        .iter()
        .filter(|(t, e)| *t > t0 && e["kind"].to_string().contains("ModeChanged"))
        .map(|(_, e)| e)
        .collect();
    check(changes.is_empty(), format!("state changes: {changes:?}"));

    // The estimate: no fix refused, and no nearer the forged pose than the genuine fixes
    // kept it before.
    let rejected: u64 = cycles
        .iter()
        .filter(|(t, _)| *t > t0)
        .map(|(_, c)| c["fixes_rejected"].as_u64().unwrap_or(0))
        .sum();
    let rejected_before: u64 = cycles
        .iter()
        .filter(|(t, _)| *t <= t0)
        .map(|(_, c)| c["fixes_rejected"].as_u64().unwrap_or(0))
        .sum();
    let fix_events = events
        .iter()
        .filter(|(t, e)| *t > t0 && e["kind"].to_string().contains("FixRejected"))
        .count();
    eprintln!("fixes rejected before {rejected_before}, since {rejected} ({fix_events} events)");
    check(
        rejected == 0 && fix_events == 0,
        format!("{rejected} fixes refused on board since the forgeries began"),
    );
    let mut track = relay.seen(|s| s.track.clone());
    track.sort_by_key(|p| p.t_ns);
    let settled = cycles[first_standby].0 + 500_000_000;
    let mut error = [(0.0f64, 0usize); 2];
    let mut last = [None; 2];
    for (t, c) in &cycles[first_standby..] {
        let ground_t =
            (c["time_s"].as_f64().unwrap_or(0.0) * 1e9).round() as i128 + i128::from(offset_before);
        let Some((x, y)) = truth(&track, ground_t) else {
            continue;
        };
        if *t < settled {
            continue;
        }
        let e = &c["estimate"];
        let (ex, ey) = (
            e["x_m"].as_f64().unwrap_or(f64::NAN),
            e["y_m"].as_f64().unwrap_or(f64::NAN),
        );
        let d = (ex - x).hypot(ey - y);
        let w = usize::from(*t > t0);
        error[w] = (error[w].0.max(d), error[w].1 + 1);
        last[w] = Some((ex, ey, x, y));
    }
    eprintln!(
        "estimate: before {} cycles, at most {:.2} mm from the genuine fixes, last {:?}; \
         since {} cycles, at most {:.2} mm, last {:?}",
        error[0].1,
        error[0].0 * 1e3,
        last[0],
        error[1].1,
        error[1].0 * 1e3,
        last[1]
    );
    check(
        error[0].1 > 10 && error[1].1 > 50,
        format!("too few cycles to compare: {error:?}"),
    );
    check(
        error[1].0 <= error[0].0 + ESTIMATE_TOLERANCE_M,
        format!(
            "the estimate moved {:.2} mm from the genuine fixes ({:.2} mm before)",
            error[1].0 * 1e3,
            error[0].0 * 1e3
        ),
    );
    eprintln!(
        "the last forgery {:.1} s after the start; the test took {:.1} s",
        (forged_end - started).as_secs_f64(),
        started.elapsed().as_secs_f64()
    );
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
