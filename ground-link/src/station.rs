//! The ground station's side of the link, for tests and a real-time HIL server: a UDP socket
//! with its own clock that answers the simulators' TIMESYNC requests on a background thread
//! and sends ODOMETRY fixes stamped on that clock.
//!
//! The station's clock reads `Instant::now() - epoch + clock_offset_ns`. With the same
//! `epoch` as the on-board [`GroundLink`](crate::link::GroundLink), the true offset (remote
//! minus local) is exactly `clock_offset_ns`, which is what a test checks the estimate
//! against.
//!
//! An optional seeded delay emulates a slower network on the answers: each request waits one
//! leg's delay before the station reads its clock (the way up) and another after (the way
//! down), each `fixed + U(0, jitter)`. Both legs are drawn the same way, so the round trip's
//! midpoint stays an unbiased estimate of when the clock was read. [`GroundStation::delay_next_answer`]
//! adds a one-off extra delay on the way down of the next answer only, to make one round
//! trip fail a gate.

use crate::link::VISUAL_INERTIAL_ODOMETRY_COMPONENT;
use crate::signing::{Signer, SigningRefusals, SigningSettings};
use crate::timesync::answer;
use mavlink::dialects::common::{MavFrame, MavMessage, ODOMETRY_DATA};
use mavlink::{MavHeader, MavlinkReader, Message, write_v2_msg};
use rig_api::Timestamp;
use rig_api::planar::SplitMix64;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How long the station's thread waits in `recv_from` before it looks at the stop flag.
const STATION_RECV_WAIT: Duration = Duration::from_millis(20);

/// One network leg's delay: `fixed` plus a uniform draw in `[0, jitter)`, from a seeded
/// generator.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LegDelay {
    /// Delay every leg has.
    pub fixed: Duration,
    /// Width of the uniform random part.
    pub jitter: Duration,
    /// Seed of the generator.
    pub seed: u64,
}

/// Where the station listens and how its clock and answers behave.
#[derive(Clone, Debug, PartialEq)]
pub struct GroundStationConfig {
    /// Local UDP address to bind.
    pub bind: SocketAddr,
    /// The station's MAVLink system id (headers of its fixes and answers).
    pub system_id: u8,
    /// Its component id; the vision service sends as
    /// [`VISUAL_INERTIAL_ODOMETRY_COMPONENT`].
    pub component_id: u8,
    /// The station's clock minus the shared monotonic time since `epoch`, ns.
    pub clock_offset_ns: i64,
    /// Delay on each leg of a TIMESYNC exchange, or none.
    pub answer_delay: Option<LegDelay>,
    /// MAVLink 2 signing: everything the station sends is signed, and a received message
    /// that does not verify is dropped and counted ([`GroundStation::signing_refusals`]).
    /// `None`: unsigned.
    pub signing: Option<SigningSettings>,
    /// Period of the station's HEARTBEAT to every simulator that has sent it a TIMESYNC
    /// request (their ground-link watchdog listens for it); `None`: no heartbeat.
    pub heartbeat_interval: Option<Duration>,
}

/// The station's heartbeat period, 1 Hz as MAVLink expects.
pub const HEARTBEAT_INTERVAL: Duration = Duration::from_secs(1);

/// Simulators the station sends its heartbeat to, at most.
const MAX_HEARTBEAT_PEERS: usize = 8;

/// The HEARTBEAT of a position service (MAV_TYPE_ONBOARD_CONTROLLER, no autopilot, active).
pub fn station_heartbeat() -> MavMessage {
    use mavlink::dialects::common::{HEARTBEAT_DATA, MavAutopilot, MavModeFlag, MavState, MavType};
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

impl GroundStationConfig {
    /// A station on `bind` with system id `system_id`, component 197, a clock `clock_offset_ns`
    /// ahead and no added delay.
    pub fn new(bind: SocketAddr, system_id: u8, clock_offset_ns: i64) -> Self {
        GroundStationConfig {
            bind,
            system_id,
            component_id: VISUAL_INERTIAL_ODOMETRY_COMPONENT,
            clock_offset_ns,
            answer_delay: None,
            signing: None,
            heartbeat_interval: Some(HEARTBEAT_INTERVAL),
        }
    }
}

/// Why the station could not start or send.
#[derive(Debug, thiserror::Error)]
pub enum GroundStationError {
    /// Binding or setting up the socket failed.
    #[error("ground station socket: {0}")]
    Socket(std::io::Error),
    /// The answering thread could not be spawned.
    #[error("cannot spawn the ground station thread: {0}")]
    Spawn(std::io::Error),
    /// The message did not encode.
    #[error("cannot encode a MAVLink message: {0}")]
    Encode(String),
    /// The datagram could not be sent.
    #[error("cannot send to {to}: {source}")]
    Send {
        /// Destination.
        to: SocketAddr,
        /// The socket error.
        source: std::io::Error,
    },
}

/// The station's clock: monotonic time since `epoch`, plus an offset.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StationClock {
    /// The shared zero.
    pub epoch: Instant,
    /// Added to the time since `epoch`, ns.
    pub offset_ns: i64,
}

impl StationClock {
    /// The station's time now (saturating at 0).
    pub fn now(&self) -> Timestamp {
        let elapsed = Instant::now()
            .saturating_duration_since(self.epoch)
            .as_nanos();
        let t = i128::try_from(elapsed).unwrap_or(i128::MAX) + i128::from(self.offset_ns);
        Timestamp::from_nanos(t.clamp(0, i128::from(u64::MAX)) as u64)
    }
}

/// A pose to send, with its capture time on the station's clock.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StationFix {
    /// Mid-exposure capture time, station clock.
    pub capture_time: Timestamp,
    /// Floor x, m.
    pub x_m: f64,
    /// Floor y, m.
    pub y_m: f64,
    /// Heading, rad.
    pub heading_rad: f64,
    /// One-sigma position uncertainty, m.
    pub sigma_pos_m: f64,
    /// One-sigma heading uncertainty, rad.
    pub sigma_heading_rad: f64,
}

/// The ODOMETRY message for one fix, as the vision service sends it: `time_usec` is the
/// capture time in µs, heading as a yaw quaternion, variances on the pose covariance's x, y
/// and yaw diagonal (the inverse of [`pose_fix`](crate::receiver::pose_fix)).
pub fn odometry(fix: &StationFix) -> ODOMETRY_DATA {
    let var_pos = (fix.sigma_pos_m * fix.sigma_pos_m) as f32;
    let mut pose_covariance = [0.0f32; 21];
    pose_covariance[0] = var_pos;
    pose_covariance[6] = var_pos;
    pose_covariance[20] = (fix.sigma_heading_rad * fix.sigma_heading_rad) as f32;
    let half = fix.heading_rad / 2.0;
    ODOMETRY_DATA {
        time_usec: fix.capture_time.as_nanos() / 1000,
        x: fix.x_m as f32,
        y: fix.y_m as f32,
        z: 0.0,
        q: [half.cos() as f32, 0.0, 0.0, half.sin() as f32],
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

/// A ground station on a real UDP socket. Dropping it stops its thread.
#[derive(Debug)]
pub struct GroundStation {
    socket: Arc<UdpSocket>,
    local_addr: SocketAddr,
    config: GroundStationConfig,
    clock: StationClock,
    stop: Arc<AtomicBool>,
    answered: Arc<AtomicU64>,
    extra_delay_ns: Arc<AtomicU64>,
    sequence: AtomicU8,
    /// Shared with the answering thread, so the signatures' timestamps stay monotonic
    /// across both.
    signer: Option<Arc<Signer>>,
    refusals: Arc<Mutex<SigningRefusals>>,
    thread: Option<JoinHandle<()>>,
}

impl GroundStation {
    /// Bind and start answering TIMESYNC requests. `epoch` is the zero of the monotonic time
    /// the station's clock is offset from.
    pub fn start(
        config: GroundStationConfig,
        epoch: Instant,
    ) -> Result<GroundStation, GroundStationError> {
        let socket = UdpSocket::bind(config.bind).map_err(GroundStationError::Socket)?;
        let local_addr = socket.local_addr().map_err(GroundStationError::Socket)?;
        socket
            .set_read_timeout(Some(STATION_RECV_WAIT))
            .map_err(GroundStationError::Socket)?;
        let socket = Arc::new(socket);
        let clock = StationClock {
            epoch,
            offset_ns: config.clock_offset_ns,
        };
        let stop = Arc::new(AtomicBool::new(false));
        let answered = Arc::new(AtomicU64::new(0));
        let extra_delay_ns = Arc::new(AtomicU64::new(0));
        let signer = config.signing.as_ref().map(|s| Arc::new(Signer::new(s)));
        let refusals = Arc::new(Mutex::new(SigningRefusals::default()));
        let responder = Responder {
            socket: socket.clone(),
            config: config.clone(),
            signer: signer.clone(),
            refusals: refusals.clone(),
            clock,
            rng: config.answer_delay.map(|d| (d, SplitMix64::new(d.seed))),
            stop: stop.clone(),
            answered: answered.clone(),
            extra_delay_ns: extra_delay_ns.clone(),
        };
        let thread = std::thread::Builder::new()
            .name("ground-station".into())
            .spawn(move || responder.run())
            .map_err(GroundStationError::Spawn)?;
        Ok(GroundStation {
            socket,
            local_addr,
            config,
            clock,
            stop,
            answered,
            extra_delay_ns,
            sequence: AtomicU8::new(0),
            signer,
            refusals,
            thread: Some(thread),
        })
    }

    /// The bound address.
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// The station's clock.
    pub fn clock(&self) -> StationClock {
        self.clock
    }

    /// The station's time now.
    pub fn now(&self) -> Timestamp {
        self.clock.now()
    }

    /// TIMESYNC requests answered so far.
    pub fn answered(&self) -> u64 {
        self.answered.load(Ordering::Relaxed)
    }

    /// Received messages dropped because they did not verify (all zero without signing).
    pub fn signing_refusals(&self) -> SigningRefusals {
        *self.refusals.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Hold the next answer back by `extra` more on its way down (once).
    pub fn delay_next_answer(&self, extra: Duration) {
        let ns = u64::try_from(extra.as_nanos()).unwrap_or(u64::MAX);
        self.extra_delay_ns.store(ns, Ordering::Relaxed);
    }

    /// Send one fix as ODOMETRY to `to`, with the configured system and component ids.
    pub fn send_fix(&self, to: SocketAddr, fix: &StationFix) -> Result<(), GroundStationError> {
        self.send_fix_as(to, self.config.system_id, self.config.component_id, fix)
    }

    /// Send one fix as ODOMETRY to `to`, with these ids in the header.
    pub fn send_fix_as(
        &self,
        to: SocketAddr,
        system_id: u8,
        component_id: u8,
        fix: &StationFix,
    ) -> Result<(), GroundStationError> {
        self.send_message_as(
            to,
            system_id,
            component_id,
            &MavMessage::ODOMETRY(odometry(fix)),
        )
    }

    /// Send any message to `to` with these ids in the header.
    pub fn send_message_as(
        &self,
        to: SocketAddr,
        system_id: u8,
        component_id: u8,
        message: &MavMessage,
    ) -> Result<(), GroundStationError> {
        let header = MavHeader {
            system_id: u32::from(system_id),
            component_id,
            sequence: self.sequence.fetch_add(1, Ordering::Relaxed),
        };
        let mut out = Vec::with_capacity(300);
        write_message(&mut out, self.signer.as_deref(), header, message)
            .map_err(|e| GroundStationError::Encode(e.to_string()))?;
        self.send_datagram(to, &out)
    }

    /// Send raw bytes from the station's socket (a malformed datagram, in tests).
    pub fn send_datagram(&self, to: SocketAddr, bytes: &[u8]) -> Result<(), GroundStationError> {
        self.socket
            .send_to(bytes, to)
            .map(|_| ())
            .map_err(|source| GroundStationError::Send { to, source })
    }

    /// Stop answering and join the thread.
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            if thread.join().is_err() {
                tracing::error!("the ground station thread panicked");
            }
        }
    }
}

impl Drop for GroundStation {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// The answering thread.
struct Responder {
    socket: Arc<UdpSocket>,
    config: GroundStationConfig,
    clock: StationClock,
    rng: Option<(LegDelay, SplitMix64)>,
    stop: Arc<AtomicBool>,
    answered: Arc<AtomicU64>,
    extra_delay_ns: Arc<AtomicU64>,
    signer: Option<Arc<Signer>>,
    refusals: Arc<Mutex<SigningRefusals>>,
}

/// One frame, signed if the station signs.
fn write_message(
    out: &mut Vec<u8>,
    signer: Option<&Signer>,
    header: MavHeader,
    message: &MavMessage,
) -> Result<usize, mavlink::error::MessageWriteError> {
    match signer {
        Some(signer) => signer.write(out, header, message),
        None => write_v2_msg(out, header, message),
    }
}

impl Responder {
    /// Whether a received frame may be looked at: always without signing; else it must
    /// verify, and a refusal is counted.
    fn verified(&self, frame: &mavlink::MAVLinkMessageRaw) -> bool {
        let Some(signer) = &self.signer else {
            return true;
        };
        self.refusals
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .count(signer.verify(frame))
    }

    fn leg(&mut self) -> Duration {
        match &mut self.rng {
            Some((delay, rng)) => {
                let jitter = rng.uniform_in(0.0, delay.jitter.as_secs_f64());
                delay.fixed + Duration::from_secs_f64(jitter)
            }
            None => Duration::ZERO,
        }
    }

    fn send_heartbeats(&self, peers: &[SocketAddr], out: &mut Vec<u8>, sequence: &mut u8) {
        let header = MavHeader {
            system_id: u32::from(self.config.system_id),
            component_id: self.config.component_id,
            sequence: *sequence,
        };
        *sequence = sequence.wrapping_add(1);
        out.clear();
        if write_message(out, self.signer.as_deref(), header, &station_heartbeat()).is_err() {
            return;
        }
        for peer in peers {
            if let Err(e) = self.socket.send_to(out, peer) {
                tracing::debug!(%peer, error = %e, "cannot send the station's HEARTBEAT");
            }
        }
    }

    fn run(mut self) {
        let mut buffer = [0u8; 1024];
        let mut out = Vec::with_capacity(300);
        let mut sequence = 0u8;
        let mut peers: Vec<SocketAddr> = Vec::with_capacity(MAX_HEARTBEAT_PEERS);
        let mut next_heartbeat = Instant::now();
        while !self.stop.load(Ordering::Relaxed) {
            if let Some(interval) = self.config.heartbeat_interval {
                if Instant::now() >= next_heartbeat {
                    self.send_heartbeats(&peers, &mut out, &mut sequence);
                    next_heartbeat = Instant::now() + interval;
                }
            }
            let Ok((n, from)) = self.socket.recv_from(&mut buffer) else {
                continue;
            };
            let mut reader = MavlinkReader::new(&buffer[..n]);
            while let Ok(frame) = reader.read_any_raw_message::<MavMessage>() {
                if !self.verified(&frame) {
                    continue;
                }
                let Ok(message) =
                    MavMessage::parse(frame.version(), frame.message_id(), frame.payload())
                else {
                    break;
                };
                let MavMessage::TIMESYNC(request) = message else {
                    continue;
                };
                if request.tc1 != 0 {
                    continue;
                }
                if !peers.contains(&from) && peers.len() < MAX_HEARTBEAT_PEERS {
                    peers.push(from);
                }
                let up = self.leg();
                sleep_nonzero(up);
                let Some(reply) = answer(&request, self.clock.now()) else {
                    continue;
                };
                let extra = Duration::from_nanos(self.extra_delay_ns.swap(0, Ordering::Relaxed));
                let down = self.leg() + extra;
                sleep_nonzero(down);
                let header = MavHeader {
                    system_id: u32::from(self.config.system_id),
                    component_id: self.config.component_id,
                    sequence,
                };
                sequence = sequence.wrapping_add(1);
                out.clear();
                let reply = MavMessage::TIMESYNC(reply);
                if write_message(&mut out, self.signer.as_deref(), header, &reply).is_err() {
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

fn sleep_nonzero(d: Duration) {
    if !d.is_zero() {
        std::thread::sleep(d);
    }
}
