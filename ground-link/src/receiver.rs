//! The receiving end of the ODOMETRY stream, as a `rig_api::PositionFeed`: what a simulator
//! (or a HIL run with the camera in the loop) reads its fixes from. The stream is unsigned
//! so far (MAVLink 2 signing is the next step for a shared network).

use mavlink::MavlinkReader;
use mavlink::dialects::common::MavMessage;
use rig_api::{FeedError, PoseFix, PositionFeed, Timestamp};
use std::net::{SocketAddr, UdpSocket};

/// Non-blocking UDP receiver of one simulator's ODOMETRY messages, read on the caller's
/// thread, capture times left on the ground station's clock. The on-board program uses
/// [`GroundLink`](crate::link::GroundLink) instead: socket on its own thread, TIMESYNC, and
/// capture times on the on-board clock.
#[derive(Debug)]
pub struct OdometryReceiver {
    socket: UdpSocket,
    simulator: u8,
    /// Only this sender is believed (the ground station).
    source_system: u32,
    buffer: Vec<u8>,
}

impl OdometryReceiver {
    /// Listen on `local` for fixes meant for `simulator`, from MAVLink system `source_system`.
    pub fn bind(local: SocketAddr, simulator: u8, source_system: u8) -> std::io::Result<Self> {
        let socket = UdpSocket::bind(local)?;
        socket.set_nonblocking(true)?;
        Ok(OdometryReceiver {
            socket,
            simulator,
            source_system: u32::from(source_system),
            buffer: vec![0; 512],
        })
    }

    /// The bound address.
    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.socket.local_addr()
    }
}

/// A fix from an ODOMETRY message, or why it is refused.
pub fn pose_fix(
    simulator: u8,
    m: &mavlink::dialects::common::ODOMETRY_DATA,
) -> Result<PoseFix, FeedError> {
    let heading = 2.0 * f64::from(m.q[3]).atan2(f64::from(m.q[0]));
    let var_pos = f64::from(m.pose_covariance[0]).max(f64::from(m.pose_covariance[6]));
    let var_heading = f64::from(m.pose_covariance[20]);
    let values = [
        f64::from(m.x),
        f64::from(m.y),
        heading,
        var_pos,
        var_heading,
    ];
    if values.iter().any(|v| !v.is_finite()) || var_pos < 0.0 || var_heading < 0.0 {
        return Err(FeedError::Rejected(
            "non-finite or negative odometry field".into(),
        ));
    }
    Ok(PoseFix {
        simulator,
        capture_time: Timestamp::from_nanos(m.time_usec.saturating_mul(1000)),
        x_m: f64::from(m.x),
        y_m: f64::from(m.y),
        heading_rad: heading,
        sigma_pos_m: var_pos.sqrt(),
        sigma_heading_rad: var_heading.sqrt(),
    })
}

impl PositionFeed for OdometryReceiver {
    fn next_fix(&mut self) -> Result<Option<PoseFix>, FeedError> {
        loop {
            let n = match self.socket.recv(&mut self.buffer) {
                Ok(n) => n,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return Ok(None),
                Err(e) => return Err(FeedError::LinkDown(e.to_string())),
            };
            let mut reader = MavlinkReader::new(&self.buffer[..n]);
            match reader.read_any_message::<MavMessage>() {
                Ok((header, MavMessage::ODOMETRY(m))) if header.system_id == self.source_system => {
                    return pose_fix(self.simulator, &m).map(Some);
                }
                Ok((header, _)) => {
                    tracing::debug!(
                        system = header.system_id,
                        "ignoring a message that is not our odometry"
                    );
                }
                Err(e) => return Err(FeedError::Rejected(e.to_string())),
            }
        }
    }
}
