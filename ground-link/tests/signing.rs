//! MAVLink 2 signing between a `GroundLink` and a `GroundStation` over real UDP on the
//! loopback (ephemeral ports, one shared `epoch`), and the key file's checks.
//!
//! The link tests are timing-sensitive (real threads, real sleeps, wall-clock bounds): the
//! binary runs in nextest's `real-time` group (`binary(signing)`).

use ground_link::timesync::TimesyncConfig;
use ground_link::{
    FixFeed, GroundLink, GroundLinkConfig, GroundStation, GroundStationConfig, KeyError, LinkKey,
    ONBOARD_COMPUTER_COMPONENT, Signer, SigningRefusals, SigningSettings, StationFix,
    VISUAL_INERTIAL_ODOMETRY_COMPONENT, Verdict,
};
use mavlink::dialects::common::{MavMessage, TIMESYNC_DATA};
use mavlink::{MAVLinkMessageRaw, MavHeader, MavlinkReader, write_v2_msg};
use rig_api::{PoseFix, PositionFeed, Timestamp};
use std::net::{SocketAddr, UdpSocket};
use std::os::unix::fs::PermissionsExt;
use std::path::Path;
use std::time::{Duration, Instant};

const OFFSET_NS: i64 = 10_000_000_000;
const GROUND: u8 = 250;
const SIM: u8 = 2;
const SIM_SYSTEM: u8 = 12;
const STATION_LINK: u8 = 1;
const BOARD_LINK: u8 = 2;

fn loopback() -> SocketAddr {
    SocketAddr::from(([127, 0, 0, 1], 0))
}

fn key(fill: u8) -> LinkKey {
    let mut bytes = [0u8; 32];
    for (i, b) in bytes.iter_mut().enumerate() {
        *b = fill.wrapping_add(i as u8);
    }
    LinkKey::from_bytes(bytes)
}

fn settings(key: &LinkKey, link_id: u8) -> Option<SigningSettings> {
    Some(SigningSettings {
        key: key.clone(),
        link_id,
    })
}

fn link_config(ground_station: SocketAddr, timesync: TimesyncConfig) -> GroundLinkConfig {
    GroundLinkConfig {
        bind: loopback(),
        ground_station,
        simulator: SIM,
        system_id: SIM_SYSTEM,
        component_id: ONBOARD_COMPUTER_COMPONENT,
        ground_system_id: GROUND,
        ground_component_id: VISUAL_INERTIAL_ODOMETRY_COMPONENT,
        timesync_interval: Duration::from_millis(50),
        timesync,
        fix_queue: 16,
    }
}

/// 10 samples (0.5 s at 20 Hz).
fn quick() -> TimesyncConfig {
    TimesyncConfig {
        convergence_samples: 10,
        ..TimesyncConfig::default()
    }
}

fn station(epoch: Instant, signing: Option<SigningSettings>) -> GroundStation {
    GroundStation::start(
        GroundStationConfig {
            signing,
            ..GroundStationConfig::new(loopback(), GROUND, OFFSET_NS)
        },
        epoch,
    )
    .expect("station starts")
}

fn link(
    config: GroundLinkConfig,
    signing: Option<SigningSettings>,
    epoch: Instant,
) -> (GroundLink, FixFeed) {
    GroundLink::start_signed(config, signing, epoch).expect("link starts")
}

fn fix(capture_time: Timestamp, x_m: f64) -> StationFix {
    StationFix {
        capture_time,
        x_m,
        y_m: 1.5,
        heading_rad: 0.3,
        sigma_pos_m: 0.002,
        sigma_heading_rad: 0.01,
    }
}

/// Poll `cond` every 2 ms for up to `timeout`.
fn wait_until(timeout: Duration, mut cond: impl FnMut() -> bool) -> bool {
    let until = Instant::now() + timeout;
    loop {
        if cond() {
            return true;
        }
        if Instant::now() >= until {
            return false;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn drain(feed: &mut FixFeed) -> Vec<PoseFix> {
    let mut out = Vec::new();
    while let Some(f) = feed.next_fix().expect("the feed never fails") {
        out.push(f);
    }
    out
}

/// Timing-sensitive. Both sides signed with one key (each its own link id): TIMESYNC
/// converges on the station's clock 10 s ahead, fixes arrive, nothing is refused on either
/// side.
#[test]
fn signed_station_and_link_with_one_key_sync_and_deliver_fixes() {
    let epoch = Instant::now();
    let shared = key(7);
    let station = station(epoch, settings(&shared, STATION_LINK));
    let (link, mut feed) = link(
        link_config(station.local_addr(), quick()),
        settings(&shared, BOARD_LINK),
        epoch,
    );
    assert!(
        wait_until(Duration::from_secs(5), || link.timesync().converged),
        "not converged: {:?}",
        link.stats()
    );
    let offset = link.timesync().offset_ns.expect("an offset");
    assert!((offset - OFFSET_NS).abs() < 5_000_000, "offset {offset} ns");
    for i in 0..5 {
        station
            .send_fix(link.local_addr(), &fix(station.now(), f64::from(i)))
            .expect("send");
    }
    let mut fixes = Vec::new();
    assert!(wait_until(Duration::from_secs(1), || {
        fixes.extend(drain(&mut feed));
        fixes.len() >= 5
    }));
    for (i, f) in fixes.iter().enumerate() {
        assert!((f.x_m - i as f64).abs() < 1e-6, "fix {i} out of order");
    }
    let stats = link.stats();
    assert_eq!(stats.fixes_queued, 5);
    assert!(stats.timesync_replies_accepted >= 10, "{stats:?}");
    assert_eq!(
        (
            stats.refused_unsigned,
            stats.refused_bad_signature,
            stats.refused_replay
        ),
        (0, 0, 0),
        "{stats:?}"
    );
    // The station verified every request the link sent, so they were signed with the key.
    assert!(station.answered() >= 10);
    assert_eq!(station.signing_refusals(), SigningRefusals::default());
    link.stop();
    station.stop();
}

/// Timing-sensitive. A station signing with another key: the link refuses its fixes and
/// its TIMESYNC requests as bad signatures (none answered, none queued), and the station
/// refuses the link's requests the same way, so TIMESYNC never converges.
#[test]
fn a_station_with_another_key_gets_nothing_through() {
    let epoch = Instant::now();
    let impostor = station(epoch, settings(&key(99), STATION_LINK));
    let (link, mut feed) = link(
        link_config(impostor.local_addr(), quick()),
        settings(&key(7), BOARD_LINK),
        epoch,
    );
    let to = link.local_addr();
    for i in 0..5 {
        impostor
            .send_fix(to, &fix(impostor.now(), f64::from(i)))
            .expect("send");
        let request = TIMESYNC_DATA {
            tc1: 0,
            ts1: 1_000 + i64::from(i),
        };
        impostor
            .send_message_as(
                to,
                GROUND,
                VISUAL_INERTIAL_ODOMETRY_COMPONENT,
                &MavMessage::TIMESYNC(request),
            )
            .expect("send");
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(wait_until(Duration::from_secs(1), || {
        link.stats().refused_bad_signature >= 10
    }));
    // Long enough for 10 round trips had they been answered.
    std::thread::sleep(Duration::from_millis(600));
    let stats = link.stats();
    eprintln!("{stats:?}\nstation: {:?}", impostor.signing_refusals());
    assert_eq!(stats.refused_bad_signature, 10, "{stats:?}");
    assert_eq!(stats.refused_unsigned + stats.refused_replay, 0);
    assert_eq!(stats.fixes_queued + stats.dropped_unsynced, 0, "{stats:?}");
    assert_eq!(stats.timesync_requests_answered, 0);
    assert_eq!(stats.timesync_replies_accepted, 0);
    assert!(!link.timesync().converged);
    assert!(drain(&mut feed).is_empty());
    let refused = impostor.signing_refusals();
    assert!(refused.bad_signature >= 10, "{refused:?}");
    assert_eq!(impostor.answered(), 0);
    link.stop();
    impostor.stop();
}

/// Timing-sensitive. An unsigned station answers the link's requests, but the link drops
/// every answer and fix as unsigned before the estimator sees it: TIMESYNC never converges
/// and no fix is queued.
#[test]
fn an_unsigned_station_gets_nothing_through() {
    let epoch = Instant::now();
    let unsigned = station(epoch, None);
    let (link, mut feed) = link(
        link_config(unsigned.local_addr(), quick()),
        settings(&key(7), BOARD_LINK),
        epoch,
    );
    std::thread::sleep(Duration::from_millis(800));
    for i in 0..5 {
        unsigned
            .send_fix(link.local_addr(), &fix(unsigned.now(), f64::from(i)))
            .expect("send");
    }
    assert!(wait_until(Duration::from_secs(1), || {
        link.stats().refused_unsigned >= unsigned.answered() + 5
    }));
    let stats = link.stats();
    eprintln!("{stats:?}; station answered {}", unsigned.answered());
    assert!(unsigned.answered() >= 10, "the station answered");
    assert_eq!(stats.refused_bad_signature + stats.refused_replay, 0);
    assert_eq!(stats.timesync_replies_accepted, 0);
    assert_eq!(
        stats.timesync_replies_rejected,
        Default::default(),
        "no answer reached the estimator"
    );
    assert_eq!(stats.fixes_queued + stats.dropped_unsynced, 0, "{stats:?}");
    assert!(!link.timesync().converged);
    assert!(drain(&mut feed).is_empty());
    link.stop();
    unsigned.stop();
}

/// Timing-sensitive. A signed ODOMETRY datagram captured off the wire by a bare socket, sent
/// to the link twice from the station's address: the first copy becomes a fix, the second
/// is refused as a replay. (One TIMESYNC sample converges and the next request is 10 s away,
/// so no newer answer on the same stream gets in between.)
#[test]
fn a_replayed_signed_odometry_datagram_is_refused() {
    let epoch = Instant::now();
    let shared = key(7);
    let station = station(epoch, settings(&shared, STATION_LINK));
    let config = GroundLinkConfig {
        timesync_interval: Duration::from_secs(10),
        ..link_config(
            station.local_addr(),
            TimesyncConfig {
                convergence_samples: 1,
                ..TimesyncConfig::default()
            },
        )
    };
    let (link, mut feed) = link(config, settings(&shared, BOARD_LINK), epoch);
    assert!(wait_until(Duration::from_secs(2), || link
        .timesync()
        .converged));

    let wire = UdpSocket::bind(loopback()).expect("bind");
    wire.set_read_timeout(Some(Duration::from_secs(1)))
        .expect("timeout");
    station
        .send_fix(wire.local_addr().expect("addr"), &fix(station.now(), 4.0))
        .expect("send");
    let mut buffer = [0u8; 1024];
    let (n, _) = wire.recv_from(&mut buffer).expect("the fix on the wire");
    let captured = &buffer[..n];
    // MAVLink 2, the signed flag, and a 13-byte signature whose link id is the station's.
    assert_eq!(captured[0], 0xFD);
    assert_eq!(captured[2] & 0x01, 0x01, "not signed");
    assert_eq!(captured[n - 13], STATION_LINK);

    let to = link.local_addr();
    station.send_datagram(to, captured).expect("first copy");
    assert!(wait_until(Duration::from_secs(1), || {
        link.stats().fixes_queued == 1
    }));
    station.send_datagram(to, captured).expect("replayed copy");
    assert!(wait_until(Duration::from_secs(1), || {
        link.stats().refused_replay == 1
    }));
    let stats = link.stats();
    assert_eq!(stats.fixes_queued, 1, "{stats:?}");
    assert_eq!(stats.refused_unsigned + stats.refused_bad_signature, 0);
    let fixes = drain(&mut feed);
    assert_eq!(fixes.len(), 1);
    assert!((fixes[0].x_m - 4.0).abs() < 1e-6);
    link.stop();
    station.stop();
}

fn raw(bytes: &[u8]) -> MAVLinkMessageRaw {
    MavlinkReader::new(bytes)
        .read_any_raw_message::<MavMessage>()
        .expect("one frame")
}

/// Signed frames carry our link id and strictly increasing timestamps in 10 µs since
/// 2015-01-01 UTC (near the wall clock); a signer with the same key accepts each once, one
/// with another key refuses them, and an unsigned frame is told apart.
#[test]
fn signer_timestamps_increase_and_verdicts_tell_the_reasons_apart() {
    let signer = Signer::new(&SigningSettings {
        key: key(7),
        link_id: 42,
    });
    let header = MavHeader {
        system_id: u32::from(GROUND),
        component_id: VISUAL_INERTIAL_ODOMETRY_COMPONENT,
        sequence: 0,
    };
    let message = MavMessage::TIMESYNC(TIMESYNC_DATA { tc1: 0, ts1: 5 });
    let frames: Vec<Vec<u8>> = (0..50)
        .map(|_| {
            let mut out = Vec::new();
            signer.write(&mut out, header, &message).expect("encodes");
            out
        })
        .collect();
    let since_2015 = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .expect("after 1970")
        .as_micros()
        - 1_420_070_400_000_000;
    let now_10us = (since_2015 / 10) as u64;
    let mut last = 0;
    for frame in &frames {
        let MAVLinkMessageRaw::V2(raw) = raw(frame) else {
            panic!("MAVLink 2")
        };
        assert_eq!(raw.signature_link_id(), 42);
        let ts = raw.signature_timestamp();
        assert!(ts > last, "timestamp {ts} after {last}");
        assert!(ts.abs_diff(now_10us) < 100_000, "{ts} vs now {now_10us}");
        last = ts;
    }
    let receiver = Signer::new(&SigningSettings {
        key: key(7),
        link_id: 3,
    });
    let stranger = Signer::new(&SigningSettings {
        key: key(8),
        link_id: 3,
    });
    for frame in &frames {
        assert_eq!(receiver.verify(&raw(frame)), Verdict::Accepted);
        assert_eq!(stranger.verify(&raw(frame)), Verdict::BadSignature);
    }
    assert_eq!(receiver.verify(&raw(&frames[49])), Verdict::Replay);
    assert_eq!(receiver.verify(&raw(&frames[10])), Verdict::Replay);
    let mut unsigned = Vec::new();
    write_v2_msg(&mut unsigned, header, &message).expect("encodes");
    assert_eq!(receiver.verify(&raw(&unsigned)), Verdict::Unsigned);
}

fn key_file(dir: &Path, name: &str, text: &str, mode: u32) -> std::path::PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).expect("write the key file");
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(mode)).expect("chmod");
    path
}

const HEX_KEY: &str = "000102030405060708090a0b0c0d0e0f101112131415161718191a1b1c1d1e1f";

#[test]
fn a_key_file_readable_by_others_is_refused_naming_its_mode() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = key_file(dir.path(), "sim.key", &format!("{HEX_KEY}\n"), 0o644);
    let err = LinkKey::load(&path).expect_err("0644 is refused");
    assert!(
        matches!(err, KeyError::Permissions { mode: 0o644, .. }),
        "{err:?}"
    );
    let message = err.to_string();
    assert!(message.contains("0644"), "{message}");
    assert!(message.contains(&path.display().to_string()), "{message}");
    for mode in [0o640, 0o604, 0o620, 0o602] {
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(mode)).expect("chmod");
        assert!(
            matches!(LinkKey::load(&path), Err(KeyError::Permissions { .. })),
            "mode {mode:o} accepted"
        );
    }
}

#[test]
fn a_0600_key_file_of_64_hex_digits_is_accepted() {
    let dir = tempfile::tempdir().expect("temp dir");
    let expected: [u8; 32] = std::array::from_fn(|i| i as u8);
    let with_newline = key_file(dir.path(), "a.key", &format!("{HEX_KEY}\n"), 0o600);
    let key = LinkKey::load(&with_newline).expect("0600 is accepted");
    assert_eq!(key.as_bytes(), &expected);
    let upper = key_file(dir.path(), "b.key", &HEX_KEY.to_uppercase(), 0o400);
    assert_eq!(LinkKey::load(&upper).expect("no newline, upper case"), key);
    assert!(
        !format!("{key:?}").contains("0102"),
        "Debug shows the secret"
    );
}

#[test]
fn a_key_file_of_the_wrong_length_or_not_hex_is_refused() {
    let dir = tempfile::tempdir().expect("temp dir");
    let short = key_file(dir.path(), "short.key", &HEX_KEY[..62], 0o600);
    let err = LinkKey::load(&short).expect_err("31 bytes refused");
    assert!(matches!(err, KeyError::Length { found: 62, .. }), "{err:?}");
    assert!(err.to_string().contains("short.key"), "{err}");
    let long = key_file(dir.path(), "long.key", &format!("{HEX_KEY}00\n"), 0o600);
    assert!(matches!(
        LinkKey::load(&long),
        Err(KeyError::Length { found: 66, .. })
    ));
    let two_newlines = key_file(dir.path(), "nl.key", &format!("{HEX_KEY}\n\n"), 0o600);
    assert!(matches!(
        LinkKey::load(&two_newlines),
        Err(KeyError::Length { .. })
    ));
    let not_hex = format!("{}zz", &HEX_KEY[..62]);
    let bad = key_file(dir.path(), "bad.key", &not_hex, 0o600);
    assert!(matches!(
        LinkKey::load(&bad),
        Err(KeyError::NotHex { offset: 62, .. })
    ));
    assert!(matches!(
        LinkKey::load(dir.path().join("missing.key")),
        Err(KeyError::Read { .. })
    ));
}
