//! MAVLink 2 ODOMETRY to each simulator over UDP.
//!
//! One message per simulator per frame in which it has a checked pose; nothing while it is
//! lost (the on-board fix timeout then trips its safe mode). Position and velocity are in the
//! floor frame (x along the long side, y along the short side, z up; `frame_id` LOCAL_FRD
//! marks "a local frame of this rig", not north-east-down); heading is the quaternion of a
//! rotation about z. `time_usec` is the mid-exposure capture time.
//!
//! [`OdometrySender::answer_timesync`] answers the simulators' TIMESYNC requests on the
//! same socket, on a thread of its own, with the clock the capture times are on, so that a
//! simulator can map `time_usec` onto its own clock.
//!
//! Signing is a seam: [`MessageEncoder`] turns a message into bytes, [`Unsigned`] plainly,
//! [`Signed`] with MAVLink 2 signing (`ground_link::signing`). With [`Signed`] the TIMESYNC
//! thread signs its answers with the same [`Signer`] (so signature timestamps stay strictly
//! increasing across both threads) and verifies every received frame before looking at it:
//! unsigned, bad-signature and replayed frames are dropped, counted
//! ([`TimesyncResponder::signing_refusals`]) and never answered.

use crate::error::VisionError;
use crate::tracker::{FrameReport, SimulatorFix};
use ground_link::signing::{Signer, SigningRefusals, SigningSettings};
use mavlink::dialects::common::{MavFrame, MavMessage, ODOMETRY_DATA};
use mavlink::{MAVLinkMessageRaw, MavHeader, MavlinkReader, Message, write_v2_msg};
use nix::poll::{PollFd, PollFlags, PollTimeout, poll};
use rig_api::Timestamp;
use std::net::{SocketAddr, UdpSocket};
use std::os::fd::AsFd;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Turns a message into wire bytes (MAVLink 2, signed or not).
pub trait MessageEncoder: Send {
    /// Append the encoded message to `out`.
    fn encode(
        &mut self,
        header: MavHeader,
        message: &MavMessage,
        out: &mut Vec<u8>,
    ) -> Result<(), VisionError>;

    /// The signer this encoder signs with, if it signs: the TIMESYNC thread then signs its
    /// answers with it too and answers only frames it verifies.
    fn signer(&self) -> Option<Arc<Signer>> {
        None
    }
}

fn write_error(e: mavlink::error::MessageWriteError) -> VisionError {
    VisionError::Io(std::io::Error::other(e.to_string()))
}

/// Plain MAVLink 2 framing, no signature.
#[derive(Debug, Default)]
pub struct Unsigned;

impl MessageEncoder for Unsigned {
    fn encode(
        &mut self,
        header: MavHeader,
        message: &MavMessage,
        out: &mut Vec<u8>,
    ) -> Result<(), VisionError> {
        write_v2_msg(out, header, message).map_err(write_error)?;
        Ok(())
    }
}

/// MAVLink 2 framing signed with a shared key (`ground_link::signing`).
#[derive(Debug, Clone)]
pub struct Signed {
    signer: Arc<Signer>,
}

impl Signed {
    /// Sign with `settings` (the key shared with the simulators and this side's link id).
    pub fn new(settings: &SigningSettings) -> Self {
        Signed::with_signer(Arc::new(Signer::new(settings)))
    }

    /// Sign with an existing signer, shared with whoever else signs for this side.
    pub fn with_signer(signer: Arc<Signer>) -> Self {
        Signed { signer }
    }
}

impl MessageEncoder for Signed {
    fn encode(
        &mut self,
        header: MavHeader,
        message: &MavMessage,
        out: &mut Vec<u8>,
    ) -> Result<(), VisionError> {
        self.signer
            .write(out, header, message)
            .map_err(write_error)?;
        Ok(())
    }

    fn signer(&self) -> Option<Arc<Signer>> {
        Some(self.signer.clone())
    }
}

/// The ODOMETRY message for one simulator's fix, or `None` if the fix has no pose.
pub fn odometry(fix: &SimulatorFix, capture_time_s: f64) -> Option<ODOMETRY_DATA> {
    let state = fix.filtered?;
    if !(capture_time_s.is_finite() && capture_time_s >= 0.0) {
        return None;
    }
    let h = state.pose.heading_rad;
    let mut pose_covariance = [0.0f32; 21];
    // Upper triangle of the 6 x 6 (x, y, z, roll, pitch, yaw) matrix, row by row: the
    // diagonal sits at 0, 6, 11, 15, 18, 20. z, roll and pitch are fixed by the floor.
    pose_covariance[0] = state.position_variance_m2[0] as f32;
    pose_covariance[6] = state.position_variance_m2[1] as f32;
    pose_covariance[20] = state.heading_variance_rad2 as f32;
    let mut velocity_covariance = [0.0f32; 21];
    velocity_covariance[0] = state.velocity_variance_m2_s2[0] as f32;
    velocity_covariance[6] = state.velocity_variance_m2_s2[1] as f32;
    Some(ODOMETRY_DATA {
        time_usec: (capture_time_s * 1e6).round() as u64,
        x: state.pose.x_m as f32,
        y: state.pose.y_m as f32,
        z: 0.0,
        q: [(h / 2.0).cos() as f32, 0.0, 0.0, (h / 2.0).sin() as f32],
        vx: state.velocity_m_s[0] as f32,
        vy: state.velocity_m_s[1] as f32,
        vz: 0.0,
        rollspeed: 0.0,
        pitchspeed: 0.0,
        yawspeed: state.yaw_rate_rad_s as f32,
        pose_covariance,
        velocity_covariance,
        frame_id: MavFrame::MAV_FRAME_LOCAL_FRD,
        child_frame_id: MavFrame::MAV_FRAME_LOCAL_FRD,
    })
}

/// Sends each simulator its fixes.
pub struct OdometrySender {
    socket: UdpSocket,
    targets: Vec<(u8, SocketAddr)>,
    encoder: Box<dyn MessageEncoder>,
    system_id: u8,
    component_id: u8,
    sequence: u8,
    buffer: Vec<u8>,
    /// When the last HEARTBEAT went out (1 Hz, with the fixes).
    last_heartbeat: Option<Instant>,
}

impl std::fmt::Debug for OdometrySender {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OdometrySender")
            .field("targets", &self.targets)
            .finish_non_exhaustive()
    }
}

/// MAVLink component id of a visual odometry source, the default.
pub const COMPONENT_VISUAL_INERTIAL_ODOMETRY: u8 = ground_link::VISUAL_INERTIAL_ODOMETRY_COMPONENT;

/// How long the TIMESYNC thread waits for a datagram before it looks at its stop flag, ms.
const TIMESYNC_POLL_MS: u8 = 50;

/// How often the TIMESYNC thread logs new signing refusals (at debug).
const REFUSAL_LOG_INTERVAL: Duration = Duration::from_secs(10);

impl OdometrySender {
    /// Bind `local` and send to `targets` (simulator id, address), as MAVLink system
    /// `system_id`.
    pub fn new(
        local: SocketAddr,
        targets: Vec<(u8, SocketAddr)>,
        system_id: u8,
        encoder: Box<dyn MessageEncoder>,
    ) -> Result<Self, VisionError> {
        let socket = UdpSocket::bind(local)?;
        socket.set_nonblocking(true)?;
        Ok(OdometrySender {
            socket,
            targets,
            encoder,
            system_id,
            component_id: COMPONENT_VISUAL_INERTIAL_ODOMETRY,
            sequence: 0,
            buffer: Vec::with_capacity(512),
            last_heartbeat: None,
        })
    }

    /// Send as MAVLink component `component_id` instead of
    /// [`COMPONENT_VISUAL_INERTIAL_ODOMETRY`].
    pub fn with_component_id(mut self, component_id: u8) -> Self {
        self.component_id = component_id;
        self
    }

    /// The bound address.
    pub fn local_addr(&self) -> Result<SocketAddr, VisionError> {
        Ok(self.socket.local_addr()?)
    }

    /// Answer TIMESYNC requests (`tc1 == 0`) arriving on this sender's socket with
    /// `tc1 = clock_ns()` and `ts1` echoed, from this sender's system and component ids, on
    /// a thread of its own until the returned [`TimesyncResponder`] is dropped. `clock_ns`
    /// must be the clock the capture times are on.
    ///
    /// With a signing encoder ([`Signed`]) the answers are signed with the encoder's signer
    /// and only frames that verify are answered; the others are counted
    /// ([`TimesyncResponder::signing_refusals`]).
    pub fn answer_timesync(&self, clock_ns: fn() -> u64) -> Result<TimesyncResponder, VisionError> {
        // A second handle on the same non-blocking socket: the thread polls it for reading.
        let socket = self.socket.try_clone()?;
        let stop = Arc::new(AtomicBool::new(false));
        let answered = Arc::new(AtomicU64::new(0));
        let refusals = Arc::new(Mutex::new(SigningRefusals::default()));
        let answerer = Answerer {
            socket,
            ids: (self.system_id, self.component_id),
            clock_ns,
            signer: self.encoder.signer(),
            answered: answered.clone(),
            refusals: refusals.clone(),
        };
        let thread = {
            let stop = stop.clone();
            std::thread::Builder::new()
                .name("timesync".into())
                .spawn(move || answerer.run(&stop))?
        };
        Ok(TimesyncResponder {
            stop,
            answered,
            refusals,
            thread: Some(thread),
        })
    }

    /// Send every fix with a pose in `report`; returns how many were sent. A full socket
    /// buffer drops the message (a newer one follows next frame) and is logged.
    pub fn send(&mut self, report: &FrameReport) -> Result<usize, VisionError> {
        self.heartbeat_if_due()?;
        let mut sent = 0;
        for fix in &report.fixes {
            let Some(data) = odometry(fix, report.capture_time_s) else {
                continue;
            };
            let Some((_, target)) = self.targets.iter().find(|(id, _)| *id == fix.simulator) else {
                continue;
            };
            let header = MavHeader {
                system_id: u32::from(self.system_id),
                component_id: self.component_id,
                sequence: self.sequence,
            };
            self.sequence = self.sequence.wrapping_add(1);
            self.buffer.clear();
            self.encoder
                .encode(header, &MavMessage::ODOMETRY(data), &mut self.buffer)?;
            match self.socket.send_to(&self.buffer, target) {
                Ok(_) => sent += 1,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    tracing::warn!(simulator = fix.simulator, "send buffer full, fix dropped");
                }
                Err(e) => return Err(e.into()),
            }
        }
        Ok(sent)
    }
}

impl OdometrySender {
    /// Send the service's HEARTBEAT to every simulator once a second, with the fixes: the
    /// simulators' ground-link watch (`safety.ground_heartbeat_timeout_ms`) listens for it.
    fn heartbeat_if_due(&mut self) -> Result<(), VisionError> {
        let now = Instant::now();
        if self
            .last_heartbeat
            .is_some_and(|t| now.duration_since(t) < ground_link::station::HEARTBEAT_INTERVAL)
        {
            return Ok(());
        }
        self.last_heartbeat = Some(now);
        let header = MavHeader {
            system_id: u32::from(self.system_id),
            component_id: self.component_id,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        self.buffer.clear();
        self.encoder.encode(
            header,
            &ground_link::station::station_heartbeat(),
            &mut self.buffer,
        )?;
        for (_, target) in &self.targets {
            if let Err(e) = self.socket.send_to(&self.buffer, target) {
                tracing::debug!(%target, error = %e, "HEARTBEAT not sent");
            }
        }
        Ok(())
    }
}

/// The thread answering TIMESYNC on an [`OdometrySender`]'s socket. Dropping it stops the
/// thread.
#[derive(Debug)]
pub struct TimesyncResponder {
    stop: Arc<AtomicBool>,
    answered: Arc<AtomicU64>,
    refusals: Arc<Mutex<SigningRefusals>>,
    thread: Option<JoinHandle<()>>,
}

impl TimesyncResponder {
    /// Requests answered so far.
    pub fn answered(&self) -> u64 {
        self.answered.load(Ordering::Relaxed)
    }

    /// Received frames dropped unanswered because they did not verify (all zero without
    /// signing).
    pub fn signing_refusals(&self) -> SigningRefusals {
        *self.refusals.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

impl Drop for TimesyncResponder {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            if thread.join().is_err() {
                tracing::error!("the TIMESYNC thread panicked");
            }
        }
    }
}

/// The TIMESYNC thread's state.
struct Answerer {
    socket: UdpSocket,
    ids: (u8, u8),
    clock_ns: fn() -> u64,
    /// The sender's signer, shared so the signature timestamps stay monotonic.
    signer: Option<Arc<Signer>>,
    answered: Arc<AtomicU64>,
    refusals: Arc<Mutex<SigningRefusals>>,
}

impl Answerer {
    /// Whether a received frame may be looked at: always without signing; else it must
    /// verify, and a refusal is counted.
    fn verified(&self, frame: &MAVLinkMessageRaw) -> bool {
        let Some(signer) = &self.signer else {
            return true;
        };
        self.refusals
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .count(signer.verify(frame))
    }

    fn encode(&self, header: MavHeader, message: &MavMessage, out: &mut Vec<u8>) -> bool {
        match &self.signer {
            Some(signer) => signer.write(out, header, message).is_ok(),
            None => write_v2_msg(out, header, message).is_ok(),
        }
    }

    fn log_refusals(&self, logged: &mut SigningRefusals) {
        let now = *self.refusals.lock().unwrap_or_else(PoisonError::into_inner);
        if now != *logged {
            tracing::debug!(
                unsigned = now.unsigned,
                bad_signature = now.bad_signature,
                replay = now.replay,
                "TIMESYNC frames refused by signature check"
            );
            *logged = now;
        }
    }

    fn run(self, stop: &AtomicBool) {
        let (system_id, component_id) = self.ids;
        let mut buffer = [0u8; 1024];
        let mut out = Vec::with_capacity(64);
        let mut sequence = 0u8;
        let mut logged = SigningRefusals::default();
        let mut next_log = Instant::now() + REFUSAL_LOG_INTERVAL;
        while !stop.load(Ordering::Relaxed) {
            if self.signer.is_some() && Instant::now() >= next_log {
                self.log_refusals(&mut logged);
                next_log += REFUSAL_LOG_INTERVAL;
            }
            let mut fds = [PollFd::new(self.socket.as_fd(), PollFlags::POLLIN)];
            match poll(&mut fds, PollTimeout::from(TIMESYNC_POLL_MS)) {
                Ok(n) if n > 0 => {}
                _ => continue,
            }
            // Drain every datagram waiting; WouldBlock ends the round.
            while let Ok((n, from)) = self.socket.recv_from(&mut buffer) {
                let mut reader = MavlinkReader::new(&buffer[..n]);
                while let Ok(frame) = reader.read_any_raw_message::<MavMessage>() {
                    // Verified before it is even decoded: a forged request is never answered.
                    if !self.verified(&frame) {
                        continue;
                    }
                    let Ok(MavMessage::TIMESYNC(request)) =
                        MavMessage::parse(frame.version(), frame.message_id(), frame.payload())
                    else {
                        continue;
                    };
                    let Some(reply) =
                        ground_link::answer(&request, Timestamp::from_nanos((self.clock_ns)()))
                    else {
                        continue;
                    };
                    let header = MavHeader {
                        system_id: u32::from(system_id),
                        component_id,
                        sequence,
                    };
                    sequence = sequence.wrapping_add(1);
                    out.clear();
                    if !self.encode(header, &MavMessage::TIMESYNC(reply), &mut out) {
                        continue;
                    }
                    match self.socket.send_to(&out, from) {
                        Ok(_) => {
                            self.answered.fetch_add(1, Ordering::Relaxed);
                        }
                        Err(e) => tracing::debug!(%from, error = %e, "cannot answer TIMESYNC"),
                    }
                }
            }
        }
    }
}
