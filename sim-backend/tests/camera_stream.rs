//! The camera stream across processes: a `CameraServer` renders frames of one simulator at
//! the station-keep scenario's initial pose and streams them to the real `vision run
//! --stream`; a UDP socket standing in for the simulator sends TIMESYNC requests and reads
//! the ODOMETRY fixes (docs/camera-stream.md).
//!
//! Real time, real processes: in nextest's real-time group. Needs the `vision` binary next to
//! this test's executable: `vision` is not a default workspace member (it builds OpenCV), so
//! build it first with `cargo build -p vision` (same profile as the test).

use mavlink::dialects::common::{MavMessage, TIMESYNC_DATA};
use mavlink::{MavHeader, MavlinkReader, write_v2_msg};
use rig_api::planar::BodyKinematics;
use sim_backend::serve::camera::{
    CameraFigures, CameraServer, CameraSettings, monotonic_ns_at, write_vision_config,
};
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

const SIMULATOR: u8 = 1;
const SYSTEM_ID: u8 = 250;
const COMPONENT_ID: u8 = 197;
/// Frames before the measured ones: the tracker acquires and its filter settles.
const WARM_UP: Duration = Duration::from_secs(1);
const MEASURED: Duration = Duration::from_secs(3);

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// `target/<profile>/vision`: the test executable is `target/<profile>/deps/<test>`.
fn vision_binary() -> PathBuf {
    let exe = std::env::current_exe().expect("the test executable's path");
    let profile_dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("the test executable is in target/<profile>/deps");
    let path = profile_dir.join("vision");
    assert!(
        path.is_file(),
        "{} is missing: build it first with `cargo build -p vision` (it is not a default \
         workspace member: it links OpenCV)",
        path.display()
    );
    path
}

/// A free UDP port on loopback for vision to bind (vision binds it a moment later).
fn free_port() -> u16 {
    let s = UdpSocket::bind("127.0.0.1:0").expect("bind a probe socket");
    s.local_addr().expect("probe address").port()
}

fn monotonic_ns() -> u64 {
    camera_sim::stream::monotonic_now_ns()
}

#[derive(Debug)]
struct Fix {
    header: MavHeader,
    time_usec: u64,
    x: f64,
    y: f64,
    heading: f64,
}

#[derive(Debug, Default)]
struct Seen {
    fixes: Vec<Fix>,
    /// (offset of the answer's clock from ours, ns; round trip, ns; header)
    timesync: Vec<(i64, u64, MavHeader)>,
}

fn drain(sim: &UdpSocket, seen: &mut Seen) {
    let mut buffer = [0u8; 1024];
    while let Ok(n) = sim.recv(&mut buffer) {
        let now = monotonic_ns();
        let mut reader = MavlinkReader::new(&buffer[..n]);
        while let Ok((header, message)) = reader.read_any_message::<MavMessage>() {
            match message {
                MavMessage::ODOMETRY(o) => seen.fixes.push(Fix {
                    header,
                    time_usec: o.time_usec,
                    x: f64::from(o.x),
                    y: f64::from(o.y),
                    heading: 2.0 * f64::from(o.q[3]).atan2(f64::from(o.q[0])),
                }),
                MavMessage::TIMESYNC(t) if t.tc1 != 0 => {
                    let sent = u64::try_from(t.ts1).unwrap_or(0);
                    let mid = (sent + now) / 2;
                    seen.timesync
                        .push((t.tc1 - mid as i64, now.saturating_sub(sent), header));
                }
                _ => {}
            }
        }
    }
}

fn send_timesync(sim: &UdpSocket, to: SocketAddr, sequence: u8) {
    let header = MavHeader {
        system_id: 1,
        component_id: 191,
        sequence,
    };
    let request = TIMESYNC_DATA {
        tc1: 0,
        ts1: i64::try_from(monotonic_ns()).expect("monotonic ns fit i64"),
    };
    let mut out = Vec::new();
    write_v2_msg(&mut out, header, &MavMessage::TIMESYNC(request)).expect("encode TIMESYNC");
    sim.send_to(&out, to).expect("send TIMESYNC");
}

fn wait_exit(child: &mut Child, timeout: Duration) -> Option<ExitStatus> {
    let until = Instant::now() + timeout;
    while Instant::now() < until {
        if let Some(status) = child.try_wait().expect("try_wait") {
            return Some(status);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = child.kill();
    None
}

#[test]
fn vision_tracks_the_streamed_frames_at_the_frame_rate_and_answers_timesync() {
    let vision_bin = vision_binary();
    let dir = tempfile::tempdir().expect("temp dir");
    let (vision, _) =
        testbed_config::load_vision(&repo().join("configs/vision.toml")).expect("vision.toml");
    let scenario =
        testbed_config::load_scenario(&repo().join("configs/scenarios/station-keep.toml"))
            .expect("station-keep scenario");
    let initial = scenario.scenario.simulators[0].initial;
    let truth = BodyKinematics {
        position_m: [initial.x_m, initial.y_m],
        heading_rad: initial.heading_deg.to_radians(),
        ..Default::default()
    };

    let sim = UdpSocket::bind("127.0.0.1:0").expect("the simulator's socket");
    sim.set_nonblocking(true).expect("non-blocking");
    let config = write_vision_config(
        dir.path(),
        &vision,
        &[(SIMULATOR, sim.local_addr().expect("address"))],
    )
    .expect("write the run's vision config");
    let socket = dir.path().join("camera.sock");
    let mut camera = CameraServer::bind(&socket, &vision, &[SIMULATOR], &CameraSettings::default())
        .expect("camera server");
    let vision_addr: SocketAddr = format!("127.0.0.1:{}", free_port())
        .parse()
        .expect("address");
    let log = dir.path().join("vision.log");
    let mut child = Command::new(&vision_bin)
        .arg("--config")
        .arg(&config)
        .arg("run")
        .arg("--stream")
        .arg(&socket)
        .arg("--bind")
        .arg(vision_addr.to_string())
        .args(["--system-id", &SYSTEM_ID.to_string()])
        .args(["--component-id", &COMPONENT_ID.to_string()])
        .env("RUST_LOG", "info")
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).expect("vision log"))
        .spawn()
        .expect("start vision");
    let vision_log = || std::fs::read_to_string(&log).unwrap_or_default();

    let until = Instant::now() + Duration::from_secs(20);
    while !camera.client_connected() {
        if let Some(status) = child.try_wait().expect("try_wait") {
            panic!(
                "vision exited ({status}) before connecting:\n{}",
                vision_log()
            );
        }
        assert!(
            Instant::now() < until,
            "vision did not connect:\n{}",
            vision_log()
        );
        std::thread::sleep(Duration::from_millis(10));
    }

    // Serve's loop, in small: 1 ms steps of plant time on an Instant epoch.
    let epoch = Instant::now();
    let epoch_mono = monotonic_ns_at(epoch);
    let mut captures: Vec<(u64, u64)> = Vec::new();
    let mut seen = Seen::default();
    let mut next_timesync = Duration::ZERO;
    let mut sequence = 0u8;
    let end = WARM_UP + MEASURED;
    let mut step = Duration::ZERO;
    while step < end {
        step += Duration::from_millis(1);
        let deadline = epoch + step;
        if let Some(wait) = deadline.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        let plant_ns = u64::try_from(epoch.elapsed().as_nanos()).expect("ns fit u64");
        if let Some((index, capture_plant_ns)) = camera.frame_due(plant_ns) {
            let capture_mono = epoch_mono + capture_plant_ns;
            camera.capture(index, capture_mono, &[(SIMULATOR, truth)]);
            captures.push((index, capture_mono));
        }
        if step >= next_timesync {
            send_timesync(&sim, vision_addr, sequence);
            sequence = sequence.wrapping_add(1);
            next_timesync += Duration::from_millis(100);
        }
        drain(&sim, &mut seen);
    }
    // The last frames' fixes, then the end of the stream.
    let tail = Instant::now() + Duration::from_millis(300);
    while Instant::now() < tail {
        drain(&sim, &mut seen);
        std::thread::sleep(Duration::from_millis(5));
    }
    let figures: CameraFigures = camera.finish();
    let status = wait_exit(&mut child, Duration::from_secs(10));
    drain(&sim, &mut seen);
    eprintln!("camera: {figures:#?}");
    let log_text = vision_log();
    assert!(
        status.is_some_and(|s| s.success()),
        "vision did not end cleanly at the end of the stream ({status:?}):\n{log_text}"
    );

    // TIMESYNC: answered from vision's ids on our clock (CLOCK_MONOTONIC).
    assert!(
        seen.timesync.len() >= 30,
        "{} of 40 TIMESYNC requests answered:\n{log_text}",
        seen.timesync.len()
    );
    let worst_offset = seen.timesync.iter().map(|t| t.0.abs()).max().unwrap_or(0);
    let worst_rtt = seen.timesync.iter().map(|t| t.1).max().unwrap_or(0);
    eprintln!(
        "timesync: {} answers, largest |offset| {:.3} ms, largest round trip {:.3} ms",
        seen.timesync.len(),
        worst_offset as f64 * 1e-6,
        worst_rtt as f64 * 1e-6
    );
    // The answer with the shortest round trip pins the clock tightest (loopback: well under
    // a millisecond).
    let (best_offset, best_rtt, _) = *seen.timesync.iter().min_by_key(|t| t.1).expect("answers");
    eprintln!(
        "timesync: shortest round trip {:.3} ms, its clock {:.3} ms off ours",
        best_rtt as f64 * 1e-6,
        best_offset as f64 * 1e-6
    );
    assert!(
        best_offset.unsigned_abs() <= best_rtt / 2 + 200_000,
        "TIMESYNC clock {best_offset} ns off ours on the shortest round trip ({best_rtt} ns)"
    );
    for (offset, rtt, header) in &seen.timesync {
        assert_eq!(
            (header.system_id, header.component_id),
            (u32::from(SYSTEM_ID), COMPONENT_ID)
        );
        // Within half the round trip, plus scheduling slack.
        assert!(
            offset.unsigned_abs() <= rtt / 2 + 1_000_000,
            "TIMESYNC clock {offset} ns off ours (round trip {rtt} ns)"
        );
    }

    // Fixes: vision's ids, capture times on the frames' grid, poses on the truth.
    let measured_from = epoch_mono + u64::try_from(WARM_UP.as_nanos()).expect("ns");
    let measured: Vec<&(u64, u64)> = captures
        .iter()
        .filter(|(_, t)| *t >= measured_from)
        .collect();
    let mut worst_time_ns = 0u64;
    let mut worst_pos_m = 0.0f64;
    let mut worst_heading = 0.0f64;
    let mut measured_fixes = 0usize;
    for fix in &seen.fixes {
        assert_eq!(
            (fix.header.system_id, fix.header.component_id),
            (u32::from(SYSTEM_ID), COMPONENT_ID)
        );
        let t_ns = fix.time_usec * 1000;
        let nearest = captures
            .iter()
            .map(|(_, c)| c.abs_diff(t_ns))
            .min()
            .unwrap_or(u64::MAX);
        worst_time_ns = worst_time_ns.max(nearest);
        let err = (fix.x - truth.position_m[0]).hypot(fix.y - truth.position_m[1]);
        worst_pos_m = worst_pos_m.max(err);
        worst_heading = worst_heading.max((fix.heading - truth.heading_rad).abs());
        if t_ns + 1_000_000 >= measured_from {
            measured_fixes += 1;
        }
    }
    let rate = measured_fixes as f64 / measured.len().max(1) as f64;
    let of_sent = seen.fixes.len() as f64 / figures.frames_sent.max(1) as f64;
    eprintln!(
        "fixes: {} in all, {measured_fixes} for {} frames captured in the measured {} s \
         ({:.0} %), {:.0} % of the {} frames sent; largest position error {:.3} mm, heading \
         error {:.4} deg, capture time error {:.3} ms",
        seen.fixes.len(),
        measured.len(),
        MEASURED.as_secs(),
        rate * 100.0,
        of_sent * 100.0,
        figures.frames_sent,
        worst_pos_m * 1e3,
        worst_heading.to_degrees(),
        worst_time_ns as f64 * 1e-6
    );
    assert!(
        of_sent >= 0.8,
        "{} fixes for {} frames sent:\n{log_text}",
        seen.fixes.len(),
        figures.frames_sent
    );
    assert!(
        rate >= 0.8,
        "{measured_fixes} fixes for {} frames captured at {} Hz in the measured window \
         (camera {figures:?}):\n{log_text}",
        measured.len(),
        figures.frame_rate_hz
    );
    assert!(
        worst_pos_m <= 0.005,
        "a fix is {:.2} mm from the truth",
        worst_pos_m * 1e3
    );
    assert!(
        worst_time_ns <= 1_000_000,
        "a fix's time_usec is {:.3} ms from every capture time given",
        worst_time_ns as f64 * 1e-6
    );
    assert_eq!(figures.client_errors, 0, "{figures:?}");
}

/// A client that reads nothing, then goes away: the frames are dropped and counted, the
/// client's loss is counted, and `capture` never waits on either (no vision needed).
#[test]
fn a_stalled_then_vanished_client_is_counted_and_never_holds_the_caller() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (vision, _) =
        testbed_config::load_vision(&repo().join("configs/vision.toml")).expect("vision.toml");
    let socket = dir.path().join("camera.sock");
    let mut camera = CameraServer::bind(&socket, &vision, &[SIMULATOR], &CameraSettings::default())
        .expect("camera server");
    let client = std::os::unix::net::UnixStream::connect(&socket).expect("connect");
    let until = Instant::now() + Duration::from_secs(5);
    while !camera.client_connected() {
        assert!(Instant::now() < until, "the client was not accepted");
        std::thread::sleep(Duration::from_millis(5));
    }
    let truth = [(
        SIMULATOR,
        BodyKinematics {
            position_m: [2.5, 1.5],
            ..Default::default()
        },
    )];
    let mut slowest = Duration::ZERO;
    let mut capture = |camera: &mut CameraServer, index: u64| {
        let started = Instant::now();
        camera.capture(index, monotonic_ns(), &truth);
        slowest = slowest.max(started.elapsed());
        std::thread::sleep(Duration::from_millis(33));
    };
    // A frame is about 1.2 MB, far more than the socket buffers: the first never completes.
    for index in 0..20 {
        capture(&mut camera, index);
    }
    drop(client);
    for index in 20..40 {
        capture(&mut camera, index);
    }
    let figures = camera.finish();
    eprintln!("camera: {figures:#?}\nslowest capture call: {slowest:?}");
    assert_eq!(figures.frames_captured, 40);
    assert_eq!(figures.frames_sent, 0, "{figures:?}");
    assert!(
        figures.dropped_client_behind + figures.dropped_render_behind >= 15,
        "{figures:?}"
    );
    assert_eq!(figures.client_errors, 1, "{figures:?}");
    assert!(figures.dropped_no_client >= 15, "{figures:?}");
    assert!(!figures.client_connected);
    assert!(
        slowest < Duration::from_millis(5),
        "capture held the caller for {slowest:?}"
    );
    assert!(!socket.exists(), "finish removes the socket");
}
