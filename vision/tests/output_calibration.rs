//! MAVLink ODOMETRY on the wire, floor registration and the offline measurement command,
//! all on rendered frames.

mod common;

use mavlink::dialects::common::MavMessage;
use std::net::UdpSocket;
use std::time::Duration;
use vision::calibration::{load_geometry, register_floor, write_floor_registration};
use vision::output::{OdometrySender, Unsigned};

#[test]
fn odometry_reaches_each_simulator_with_pose_time_and_covariance() {
    let cfg = common::config();
    let mut r = common::renderer(&cfg, 21);
    let mut t = common::tracker(&cfg);
    let views = common::three();
    let receivers: Vec<UdpSocket> = (0..3)
        .map(|_| UdpSocket::bind("127.0.0.1:0").expect("bind"))
        .collect();
    for s in &receivers {
        s.set_read_timeout(Some(Duration::from_secs(2)))
            .expect("timeout");
    }
    let targets = cfg
        .simulators
        .iter()
        .zip(&receivers)
        .map(|(s, rx)| (s.id, rx.local_addr().expect("addr")))
        .collect();
    let mut tx = OdometrySender::new(
        "127.0.0.1:0".parse().expect("addr"),
        targets,
        250,
        Box::new(Unsigned),
    )
    .expect("sender");
    let capture_time_s = 12.345_678;
    let img = common::frame(&mut r, &views, &[]);
    let report = t.process(&img, 0, capture_time_s).expect("ok");
    assert_eq!(tx.send(report).expect("send"), 3);
    for (rx, truth) in receivers.iter().zip(&views) {
        let mut buf = [0u8; 512];
        let mut next = || {
            let n = rx.recv(&mut buf).expect("datagram");
            let mut reader = mavlink::MavlinkReader::new(&buf[..n]);
            reader
                .read_any_message::<MavMessage>()
                .expect("MAVLink 2 message")
        };
        // The service's HEARTBEAT goes out first, then once a second with the fixes.
        let (header, msg) = next();
        assert_eq!(header.system_id, 250);
        assert!(matches!(msg, MavMessage::HEARTBEAT(_)), "{msg:?}");
        let (header, msg) = next();
        assert_eq!(header.system_id, 250);
        let MavMessage::ODOMETRY(o) = msg else {
            panic!("expected ODOMETRY, got {msg:?}");
        };
        assert_eq!(o.time_usec, 12_345_678);
        assert!(
            (f64::from(o.x) - truth.x_m).abs() < 2e-3 && (f64::from(o.y) - truth.y_m).abs() < 2e-3
        );
        let heading = 2.0 * f64::from(o.q[3]).atan2(f64::from(o.q[0]));
        assert!(rig_api::planar::wrap_angle(heading - truth.heading_rad).abs() < 0.005);
        assert!(
            o.pose_covariance[0] > 0.0 && o.pose_covariance[6] > 0.0 && o.pose_covariance[20] > 0.0
        );
    }

    // A lost simulator gets nothing.
    let report = t
        .process(
            &common::frame(&mut r, &views[..2], &[]),
            1,
            capture_time_s + 1.0 / 30.0,
        )
        .expect("ok");
    assert_eq!(tx.send(report).expect("send"), 2);
}

#[test]
fn floor_registration_recovers_the_camera_pose_and_round_trips_through_its_file() {
    let cfg = common::config();
    let mut r = common::renderer(&cfg, 22);
    let img = common::frame(&mut r, &[], &[]);
    // Start from a camera mount that is off by 2 cm and a degree.
    let mut guess_cfg = cfg.clone();
    guess_cfg.camera.position_m[0] += 0.02;
    guess_cfg.camera.roll_pitch_yaw_deg[2] += 1.0;
    let guess = vision::CameraGeometry::nominal(&guess_cfg.camera);
    let reg = register_floor(&cfg, &guess, &img).expect("registers");
    let truth = vision::CameraGeometry::nominal(&cfg.camera);
    let err = (reg.geometry.centre_m - truth.centre_m).norm();
    assert!(err < 0.01, "camera centre off by {:.1} mm", err * 1e3);
    assert!(reg.reprojection_rms_px < 0.5, "{}", reg.reprojection_rms_px);
    assert_eq!(reg.markers_used, cfg.floor_markers.len());

    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("floor.yml");
    write_floor_registration(&file, &reg).expect("write");
    let mut with_file = guess_cfg.clone();
    with_file.camera.floor_registration_file = Some(file.clone());
    let loaded = load_geometry(&with_file).expect("loads");
    assert!((loaded.centre_m - reg.geometry.centre_m).norm() < 1e-9);

    // A file that is not a registration is refused with its name.
    std::fs::write(&file, "%YAML:1.0\n---\ntranslation_m: 3\n").expect("write");
    let e = load_geometry(&with_file).expect_err("refused");
    assert!(e.to_string().contains("floor.yml"), "{e}");
}

#[test]
fn too_few_floor_markers_is_an_error_not_a_pose() {
    let cfg = common::config();
    let mut r = common::renderer(&cfg, 23);
    // Cover all but two floor markers.
    let covers: Vec<_> = cfg.floor_markers[2..]
        .iter()
        .map(|m| camera_sim::Occluder {
            centre_m: m.position_m,
            radius_m: 0.25,
            height_m: 0.05,
        })
        .collect();
    let img = common::frame(&mut r, &[], &covers);
    let geo = vision::CameraGeometry::nominal(&cfg.camera);
    assert!(register_floor(&cfg, &geo, &img).is_err());
}

#[test]
fn measure_command_writes_one_row_per_frame_and_simulator() {
    let cfg = common::config();
    let mut r = common::renderer(&cfg, 24);
    let dir = tempfile::tempdir().expect("tempdir");
    let frames = dir.path().join("frames");
    std::fs::create_dir(&frames).expect("mkdir");
    let views = common::three();
    for k in 0..3 {
        let img = common::frame(&mut r, &views, &[]);
        let name = frames.join(format!("{k:04}.png"));
        opencv::imgcodecs::imwrite_def(&name, &img).expect("png");
    }
    std::fs::write(frames.join("0003.png"), b"not an image").expect("write");
    let out = dir.path().join("poses.csv");
    let config = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/vision.toml");
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_vision"))
        .arg("--config")
        .arg(&config)
        .arg("measure")
        .arg("--frames")
        .arg(&frames)
        .arg("--out")
        .arg(&out)
        .status()
        .expect("runs");
    assert!(status.success());
    let csv = std::fs::read_to_string(&out).expect("csv");
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(
        lines[0],
        "frame,simulator,x_m,y_m,heading_rad,vx_m_s,vy_m_s,status"
    );
    assert_eq!(lines.len(), 1 + 4 * 3);
    let first: Vec<&str> = lines[1].split(',').collect();
    assert_eq!(first[0..2], ["0", "1"]);
    let x: f64 = first[2].parse().expect("x");
    assert!((x - views[0].x_m).abs() < 2e-3);
    assert_eq!(first[7], "acquired");
    assert!(lines[4].ends_with(",tracked"));
    // The undecodable last frame: no pose, status says so.
    assert!(lines[10].starts_with("3,1,,,,,,"), "{}", lines[10]);
}

#[test]
fn receiver_turns_odometry_into_pose_fixes_and_refuses_garbage() {
    use rig_api::PositionFeed;
    let cfg = common::config();
    let mut r = common::renderer(&cfg, 25);
    let mut t = common::tracker(&cfg);
    let views = common::three();
    let mut rx = ground_link::OdometryReceiver::bind("127.0.0.1:0".parse().expect("addr"), 1, 250)
        .expect("bind");
    let target = rx.local_addr().expect("addr");
    let mut tx = OdometrySender::new(
        "127.0.0.1:0".parse().expect("addr"),
        vec![(1, target)],
        250,
        Box::new(Unsigned),
    )
    .expect("sender");
    let img = common::frame(&mut r, &views, &[]);
    tx.send(t.process(&img, 0, 3.5).expect("ok")).expect("send");
    let mut fix = None;
    for _ in 0..200 {
        fix = rx.next_fix().expect("feed");
        if fix.is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let fix = fix.expect("a fix arrived");
    assert_eq!(fix.simulator, 1);
    assert_eq!(fix.capture_time.as_nanos(), 3_500_000_000);
    assert!((fix.x_m - views[0].x_m).abs() < 2e-3 && (fix.y_m - views[0].y_m).abs() < 2e-3);
    assert!(fix.sigma_pos_m > 0.0 && fix.sigma_pos_m < 0.01);
    assert!(rx.next_fix().expect("feed").is_none());

    let junk = UdpSocket::bind("127.0.0.1:0").expect("bind");
    junk.send_to(b"\xfd\x01\x00\x00\x00garbage", target)
        .expect("send");
    std::thread::sleep(Duration::from_millis(20));
    assert!(rx.next_fix().is_err());
    assert!(rx.next_fix().expect("feed").is_none());
}
