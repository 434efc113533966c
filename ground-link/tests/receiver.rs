//! The receiver against real UDP datagrams on the loopback: a well-formed ODOMETRY message
//! from the believed ground station becomes a fix; other senders' messages, garbage and
//! non-finite fields are refused or ignored, and nothing blocks.

use ground_link::OdometryReceiver;
use mavlink::dialects::common::{MavFrame, MavMessage, ODOMETRY_DATA};
use mavlink::{MavHeader, write_v2_msg};
use rig_api::PositionFeed;
use std::net::UdpSocket;
use std::time::Duration;

const GROUND_STATION: u8 = 250;

fn odometry(x: f32, y: f32, heading: f64, var_pos: f32) -> ODOMETRY_DATA {
    let mut pose_covariance = [0.0f32; 21];
    pose_covariance[0] = var_pos;
    pose_covariance[6] = var_pos;
    pose_covariance[20] = 1e-6;
    ODOMETRY_DATA {
        time_usec: 2_500_000,
        x,
        y,
        z: 0.0,
        q: [
            (heading / 2.0).cos() as f32,
            0.0,
            0.0,
            (heading / 2.0).sin() as f32,
        ],
        vx: 0.0,
        vy: 0.0,
        vz: 0.0,
        rollspeed: 0.0,
        pitchspeed: 0.0,
        yawspeed: 0.0,
        pose_covariance,
        velocity_covariance: [0.0; 21],
        frame_id: MavFrame::MAV_FRAME_LOCAL_FRD,
        child_frame_id: MavFrame::MAV_FRAME_LOCAL_FRD,
    }
}

fn datagram(system: u8, message: ODOMETRY_DATA) -> Vec<u8> {
    let mut out = Vec::new();
    let header = MavHeader {
        system_id: u32::from(system),
        component_id: 1,
        sequence: 0,
    };
    write_v2_msg(&mut out, header, &MavMessage::ODOMETRY(message)).expect("encodes");
    out
}

/// Poll the non-blocking receiver until something other than "nothing yet" comes.
fn wait(rx: &mut OdometryReceiver) -> Result<Option<rig_api::PoseFix>, rig_api::FeedError> {
    for _ in 0..200 {
        match rx.next_fix() {
            Ok(None) => std::thread::sleep(Duration::from_millis(2)),
            other => return other,
        }
    }
    Ok(None)
}

#[test]
fn odometry_from_the_ground_station_becomes_a_fix_and_the_rest_is_refused() {
    let mut rx = OdometryReceiver::bind("127.0.0.1:0".parse().expect("addr"), 2, GROUND_STATION)
        .expect("bind");
    let target = rx.local_addr().expect("addr");
    let tx = UdpSocket::bind("127.0.0.1:0").expect("bind");
    // Nothing sent yet: no fix, and no waiting.
    assert!(rx.next_fix().expect("feed").is_none());

    tx.send_to(
        &datagram(GROUND_STATION, odometry(1.25, 2.5, 0.7, 4e-6)),
        target,
    )
    .expect("send");
    let fix = wait(&mut rx).expect("feed").expect("a fix");
    assert_eq!(fix.simulator, 2);
    assert_eq!(fix.capture_time.as_nanos(), 2_500_000_000);
    assert!((fix.x_m - 1.25).abs() < 1e-6 && (fix.y_m - 2.5).abs() < 1e-6);
    assert!((fix.heading_rad - 0.7).abs() < 1e-6);
    assert!((fix.sigma_pos_m - 2e-3).abs() < 1e-6);

    // Another system's message is ignored; garbage and a non-finite field are refused.
    tx.send_to(&datagram(7, odometry(9.0, 9.0, 0.0, 4e-6)), target)
        .expect("send");
    std::thread::sleep(Duration::from_millis(20));
    assert!(rx.next_fix().expect("ignored").is_none());
    tx.send_to(b"\xfd\x01\x00\x00\x00garbage", target)
        .expect("send");
    assert!(wait(&mut rx).is_err());
    tx.send_to(
        &datagram(GROUND_STATION, odometry(f32::NAN, 0.0, 0.0, 4e-6)),
        target,
    )
    .expect("send");
    assert!(wait(&mut rx).is_err());
    tx.send_to(
        &datagram(GROUND_STATION, odometry(1.0, 1.0, 0.0, -1.0)),
        target,
    )
    .expect("send");
    assert!(wait(&mut rx).is_err());
    assert!(rx.next_fix().expect("feed").is_none());
}
