//! MAVLink 2 signing of vision's ODOMETRY and TIMESYNC answers against the simulators' end
//! (`ground_link::GroundLink`), over real UDP on the loopback with fabricated fixes (no
//! frames, no OpenCV work).
//!
//! Timing-sensitive (real threads, wall-clock bounds): the binary runs in nextest's
//! `real-time` group (`package(vision) & binary(signing)`).

use camera_sim::stream::monotonic_now_ns;
use ground_link::signing::{LinkKey, SigningRefusals, SigningSettings};
use ground_link::timesync::TimesyncConfig;
use ground_link::{
    FixFeed, GroundLink, GroundLinkConfig, ONBOARD_COMPUTER_COMPONENT,
    VISUAL_INERTIAL_ODOMETRY_COMPONENT,
};
use mavlink::dialects::common::{MavMessage, TIMESYNC_DATA};
use mavlink::{MavHeader, write_v2_msg};
use rig_api::PositionFeed;
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};
use vision::kalman::FilterState;
use vision::output::{MessageEncoder, OdometrySender, Signed, TimesyncResponder, Unsigned};
use vision::pose::PlanarPose;
use vision::{FixStatus, FrameReport, SimulatorFix};

const GROUND: u8 = 250;
const SIM: u8 = 2;
const SIM_SYSTEM: u8 = 12;
const VISION_LINK: u8 = 1;
const BOARD_LINK: u8 = 12;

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

fn settings(key: &LinkKey, link_id: u8) -> SigningSettings {
    SigningSettings {
        key: key.clone(),
        link_id,
    }
}

/// A tracked fix for simulator `SIM` captured now on vision's clock.
fn report(frame_index: u64, x_m: f64) -> FrameReport {
    let state = FilterState {
        pose: PlanarPose {
            x_m,
            y_m: 1.5,
            heading_rad: 0.3,
        },
        velocity_m_s: [0.0, 0.0],
        yaw_rate_rad_s: 0.0,
        position_variance_m2: [4e-6, 4e-6],
        velocity_variance_m2_s2: [1e-4, 1e-4],
        heading_variance_rad2: 1e-4,
    };
    FrameReport {
        frame_index,
        capture_time_s: monotonic_now_ns() as f64 * 1e-9,
        fixes: vec![SimulatorFix {
            simulator: SIM,
            status: FixStatus::Tracked,
            measured: None,
            filtered: Some(state),
            markers_used: 4,
        }],
        ..FrameReport::default()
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

/// Vision (sending to simulator `SIM`, answering TIMESYNC on CLOCK_MONOTONIC) and a
/// simulator's link to it. Each must know the other's address when it starts, so vision's
/// port is reserved first (bound and released) and vision binds it after the link started.
fn pair(
    encoder: Box<dyn MessageEncoder>,
    link_signing: Option<SigningSettings>,
    epoch: Instant,
) -> (OdometrySender, TimesyncResponder, GroundLink, FixFeed) {
    let vision_addr = UdpSocket::bind(loopback())
        .and_then(|s| s.local_addr())
        .expect("a free port");
    let config = GroundLinkConfig {
        bind: loopback(),
        ground_station: vision_addr,
        simulator: SIM,
        system_id: SIM_SYSTEM,
        component_id: ONBOARD_COMPUTER_COMPONENT,
        ground_system_id: GROUND,
        ground_component_id: VISUAL_INERTIAL_ODOMETRY_COMPONENT,
        timesync_interval: Duration::from_millis(50),
        timesync: TimesyncConfig {
            convergence_samples: 10,
            ..TimesyncConfig::default()
        },
        fix_queue: 16,
    };
    let (link, feed) = GroundLink::start_signed(config, link_signing, epoch).expect("link starts");
    let sender = OdometrySender::new(vision_addr, vec![(SIM, link.local_addr())], GROUND, encoder)
        .expect("sender");
    let responder = sender
        .answer_timesync(monotonic_now_ns)
        .expect("TIMESYNC thread");
    (sender, responder, link, feed)
}

/// Send a fix every 10 ms until the feed has one, for up to `timeout`.
fn first_fix(
    sender: &mut OdometrySender,
    feed: &mut FixFeed,
    timeout: Duration,
) -> Option<rig_api::PoseFix> {
    let until = Instant::now() + timeout;
    let mut frame = 0;
    while Instant::now() < until {
        sender.send(&report(frame, 2.25)).expect("send");
        frame += 1;
        std::thread::sleep(Duration::from_millis(10));
        if let Some(fix) = feed.next_fix().expect("the feed never fails") {
            return Some(fix);
        }
    }
    None
}

/// Timing-sensitive. Vision and the link signed with one key (each its own link id): the
/// link's TIMESYNC converges on vision's signed answers, its ODOMETRY arrives, nothing is
/// refused on either side.
#[test]
fn signed_vision_and_link_with_one_key_sync_and_deliver_fixes() {
    let epoch = Instant::now();
    let shared = key(7);
    let (mut sender, responder, link, mut feed) = pair(
        Box::new(Signed::new(&settings(&shared, VISION_LINK))),
        Some(settings(&shared, BOARD_LINK)),
        epoch,
    );
    assert!(
        wait_until(Duration::from_secs(5), || link.timesync().converged),
        "not converged: {:?}",
        link.stats()
    );
    let fix = first_fix(&mut sender, &mut feed, Duration::from_secs(2)).expect("a fix arrived");
    assert_eq!(fix.simulator, SIM);
    assert!((fix.x_m - 2.25).abs() < 1e-6 && (fix.y_m - 1.5).abs() < 1e-6);
    assert!(responder.answered() >= 10);
    assert_eq!(responder.signing_refusals(), SigningRefusals::default());
    let stats = link.stats();
    assert_eq!(
        (
            stats.refused_unsigned,
            stats.refused_bad_signature,
            stats.refused_replay
        ),
        (0, 0, 0),
        "{stats:?}"
    );
}

/// Timing-sensitive. A link with another key gets nothing: vision's ODOMETRY is refused as
/// bad signatures on the link, and vision refuses the link's TIMESYNC requests the same way
/// and answers none of them.
#[test]
fn a_link_with_another_key_is_neither_answered_nor_fed() {
    let epoch = Instant::now();
    let (mut sender, responder, link, mut feed) = pair(
        Box::new(Signed::new(&settings(&key(7), VISION_LINK))),
        Some(settings(&key(99), BOARD_LINK)),
        epoch,
    );
    assert!(first_fix(&mut sender, &mut feed, Duration::from_secs(1)).is_none());
    assert!(
        wait_until(Duration::from_secs(2), || responder
            .signing_refusals()
            .bad_signature
            >= 5),
        "{:?}",
        responder.signing_refusals()
    );
    assert_eq!(responder.answered(), 0);
    assert_eq!(responder.signing_refusals().unsigned, 0);
    let stats = link.stats();
    assert!(stats.refused_bad_signature >= 50, "{stats:?}");
    assert_eq!(stats.fixes_queued, 0, "{stats:?}");
    assert_eq!(stats.timesync_replies_accepted, 0, "{stats:?}");
    assert!(!link.timesync().converged);
}

fn timesync_request(ts1: i64) -> Vec<u8> {
    let mut out = Vec::new();
    let header = MavHeader {
        system_id: u32::from(SIM_SYSTEM),
        component_id: ONBOARD_COMPUTER_COMPONENT,
        sequence: 0,
    };
    let request = MavMessage::TIMESYNC(TIMESYNC_DATA { tc1: 0, ts1 });
    write_v2_msg(&mut out, header, &request).expect("encodes");
    out
}

/// Timing-sensitive. An unsigned TIMESYNC request: an unsigned vision answers it, a signing
/// one counts it as unsigned and does not.
#[test]
fn an_unsigned_timesync_request_is_answered_only_by_an_unsigned_vision() {
    let client = UdpSocket::bind(loopback()).expect("bind");
    client
        .set_read_timeout(Some(Duration::from_millis(300)))
        .expect("timeout");
    let mut buf = [0u8; 512];
    for (encoder, answers) in [
        (Box::new(Unsigned) as Box<dyn MessageEncoder>, true),
        (
            Box::new(Signed::new(&settings(&key(7), VISION_LINK))) as _,
            false,
        ),
    ] {
        let sender = OdometrySender::new(loopback(), vec![], GROUND, encoder).expect("sender");
        let responder = sender
            .answer_timesync(monotonic_now_ns)
            .expect("TIMESYNC thread");
        let to = sender.local_addr().expect("addr");
        client.send_to(&timesync_request(1234), to).expect("send");
        let reply = client.recv_from(&mut buf);
        if answers {
            let (n, from) = reply.expect("an answer");
            assert_eq!(from, to);
            let mut reader = mavlink::MavlinkReader::new(&buf[..n]);
            let (_, message) = reader
                .read_any_message::<MavMessage>()
                .expect("a MAVLink 2 message");
            let MavMessage::TIMESYNC(answer) = message else {
                panic!("expected TIMESYNC, got {message:?}");
            };
            assert_eq!(answer.ts1, 1234);
            // Counted just after the answer is sent.
            assert!(wait_until(Duration::from_secs(1), || responder.answered() == 1));
        } else {
            assert!(
                reply.is_err(),
                "a signing vision answered an unsigned request"
            );
            assert_eq!(responder.answered(), 0);
            assert_eq!(
                responder.signing_refusals(),
                SigningRefusals {
                    unsigned: 1,
                    ..SigningRefusals::default()
                }
            );
        }
    }
}

fn vision_run(args: &[&std::ffi::OsStr]) -> std::process::Output {
    let config = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/vision.toml");
    std::process::Command::new(env!("CARGO_BIN_EXE_vision"))
        .arg("--config")
        .arg(&config)
        .arg("run")
        .args(args)
        .output()
        .expect("runs")
}

/// A key file group or others may read stops `vision run` before anything is opened, with
/// the key file's own error; `--link-id` needs `--key-file`.
#[test]
fn vision_run_refuses_a_readable_key_file_and_a_link_id_without_one() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().expect("tempdir");
    let key_file = dir.path().join("sim.key");
    std::fs::write(&key_file, format!("{}\n", "ab".repeat(32))).expect("write");
    std::fs::set_permissions(&key_file, std::fs::Permissions::from_mode(0o644)).expect("chmod");
    let frames = dir.path().join("frames");
    std::fs::create_dir(&frames).expect("mkdir");
    let out = vision_run(&[
        "--frames".as_ref(),
        frames.as_os_str(),
        "--key-file".as_ref(),
        key_file.as_os_str(),
    ]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("sim.key") && stderr.contains("0644") && stderr.contains("chmod 600"),
        "{stderr}"
    );

    let out = vision_run(&[
        "--frames".as_ref(),
        frames.as_os_str(),
        "--link-id".as_ref(),
        "3".as_ref(),
    ]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("--key-file"), "{stderr}");
}

/// Timing-sensitive. A signed request is answered once: the same frame sent again is a
/// replay, counted and not answered.
#[test]
fn a_replayed_signed_request_is_not_answered_twice() {
    let shared = key(7);
    let sender = OdometrySender::new(
        loopback(),
        vec![],
        GROUND,
        Box::new(Signed::new(&settings(&shared, VISION_LINK))),
    )
    .expect("sender");
    let responder = sender
        .answer_timesync(monotonic_now_ns)
        .expect("TIMESYNC thread");
    let to = sender.local_addr().expect("addr");
    let client = UdpSocket::bind(loopback()).expect("bind");
    client
        .set_read_timeout(Some(Duration::from_millis(300)))
        .expect("timeout");
    let mut frame = Vec::new();
    ground_link::Signer::new(&settings(&shared, BOARD_LINK))
        .write(
            &mut frame,
            MavHeader {
                system_id: u32::from(SIM_SYSTEM),
                component_id: ONBOARD_COMPUTER_COMPONENT,
                sequence: 0,
            },
            &MavMessage::TIMESYNC(TIMESYNC_DATA { tc1: 0, ts1: 77 }),
        )
        .expect("signs");
    let mut buf = [0u8; 512];
    client.send_to(&frame, to).expect("send");
    let (n, _) = client.recv_from(&mut buf).expect("an answer");
    let mut reader = mavlink::MavlinkReader::new(&buf[..n]);
    let (_, message) = reader
        .read_any_message::<MavMessage>()
        .expect("a MAVLink 2 message");
    assert!(matches!(
        message,
        MavMessage::TIMESYNC(TIMESYNC_DATA { ts1: 77, .. })
    ));

    client.send_to(&frame, to).expect("send");
    assert!(client.recv_from(&mut buf).is_err(), "a replay was answered");
    assert_eq!(responder.answered(), 1);
    assert_eq!(
        responder.signing_refusals(),
        SigningRefusals {
            replay: 1,
            ..SigningRefusals::default()
        }
    );
}
