//! The valve channel: the valve outputs and the heartbeat sent as datagrams over a Unix
//! socket to a simulated valve board, for real-time hardware-in-the-loop on machines without
//! a GPIO chip.
//!
//! [`ValveChannelLines`] is an [`OutputLines`] backend of the PWM executor: every line change
//! it is asked for becomes one fixed-size message stamped with the on-board time (the
//! executor's [`MonotonicEpoch`], CLOCK_MONOTONIC nanoseconds since the run's epoch).
//! [`ValveChannelHeartbeat`] is the heartbeat output the control loop toggles once per cycle.
//! [`ValveChannelReceiver`] is the receiving end. The wire format is in
//! `docs/valve-channel.md` and in [`encode`] / [`decode`].
//!
//! Sends never block: a full or absent receiver drops the message, counts it and logs once.
//! The valves of the simulated board are only as safe as its receiver's watchdog, which must
//! treat a missing heartbeat as a dead sender.

use crate::hw::clock::MonotonicEpoch;
use crate::hw::pwm::OutputLines;
use core::time::Duration;
use rig_api::{THRUSTER_COUNT, Timestamp, ValveError};
use std::io;
use std::os::unix::net::{SocketAddr, UnixDatagram};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU64, Ordering};

/// The first four bytes of every message.
pub const MAGIC: [u8; 4] = *b"VLVC";
/// The format version this code writes and reads.
pub const VERSION: u16 = 1;
/// Size of every message, bytes.
pub const MESSAGE_LEN: usize = 32;

/// Flag bit 0: the heartbeat level (heartbeat messages only).
const FLAG_HEARTBEAT_LEVEL: u8 = 0x01;

/// What a message reports.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum MessageKind {
    /// One or more lines changed at the stamped time; the mask is the state after it.
    Edge = 1,
    /// The executor closed every valve (start, deadman, close_all, write failure, exit).
    AllClosed = 2,
    /// The heartbeat output toggled; the level is in the flags, the mask is the last sent.
    Heartbeat = 3,
}

impl MessageKind {
    fn from_byte(b: u8) -> Option<Self> {
        match b {
            1 => Some(MessageKind::Edge),
            2 => Some(MessageKind::AllClosed),
            3 => Some(MessageKind::Heartbeat),
            _ => None,
        }
    }
}

/// One decoded message.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ValveMessage {
    /// The simulator that sent it.
    pub sim_id: u8,
    /// What it reports.
    pub kind: MessageKind,
    /// The sender's message counter: one more for every message it tried to send.
    pub seq: u64,
    /// When, on the on-board clock (ns since the run's epoch, CLOCK_MONOTONIC).
    pub onboard: Timestamp,
    /// Valve levels after the change, bit i = valve i open.
    pub mask: u8,
    /// The heartbeat level; false on every other kind.
    pub heartbeat_level: bool,
}

impl ValveMessage {
    /// The valve levels as one bool per valve.
    pub fn levels(&self) -> [bool; THRUSTER_COUNT] {
        mask_to_levels(self.mask)
    }

    /// Whether valve `index` is open after this message.
    pub fn is_open(&self, index: usize) -> bool {
        index < THRUSTER_COUNT && self.mask & (1 << index) != 0
    }
}

/// Why a datagram is not a valve-channel message.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// Every message is exactly [`MESSAGE_LEN`] bytes.
    #[error("datagram of {0} bytes, a message is {MESSAGE_LEN}")]
    WrongLength(usize),
    /// The first four bytes are not [`MAGIC`].
    #[error("bad magic {0:02x?}")]
    BadMagic([u8; 4]),
    /// A format version this code does not read.
    #[error("format version {0}, this receiver reads {VERSION}")]
    UnsupportedVersion(u16),
    /// A message kind outside the table.
    #[error("unknown message kind {0}")]
    UnknownKind(u8),
    /// Flag bits that are reserved, or a heartbeat level on a message that is no heartbeat.
    #[error("invalid flags {flags:#04x} for a {kind:?} message")]
    BadFlags {
        /// The kind of the message.
        kind: MessageKind,
        /// The flags byte.
        flags: u8,
    },
}

/// The levels as a mask, bit i = valve i open.
pub fn levels_to_mask(levels: [bool; THRUSTER_COUNT]) -> u8 {
    levels
        .iter()
        .enumerate()
        .fold(0u8, |m, (i, open)| if *open { m | (1 << i) } else { m })
}

/// The mask as levels.
pub fn mask_to_levels(mask: u8) -> [bool; THRUSTER_COUNT] {
    core::array::from_fn(|i| mask & (1 << i) != 0)
}

/// The message's bytes (little-endian, reserved bytes zero).
pub fn encode(message: &ValveMessage) -> [u8; MESSAGE_LEN] {
    let mut b = [0u8; MESSAGE_LEN];
    b[0..4].copy_from_slice(&MAGIC);
    b[4..6].copy_from_slice(&VERSION.to_le_bytes());
    b[6] = message.sim_id;
    b[7] = message.kind as u8;
    b[8..16].copy_from_slice(&message.seq.to_le_bytes());
    b[16..24].copy_from_slice(&message.onboard.as_nanos().to_le_bytes());
    b[24] = message.mask;
    b[25] = if message.kind == MessageKind::Heartbeat && message.heartbeat_level {
        FLAG_HEARTBEAT_LEVEL
    } else {
        0
    };
    b
}

/// Read a message; the reserved bytes 26..32 are ignored.
pub fn decode(bytes: &[u8]) -> Result<ValveMessage, DecodeError> {
    let b: &[u8; MESSAGE_LEN] = bytes
        .try_into()
        .map_err(|_| DecodeError::WrongLength(bytes.len()))?;
    let magic = [b[0], b[1], b[2], b[3]];
    if magic != MAGIC {
        return Err(DecodeError::BadMagic(magic));
    }
    let version = u16::from_le_bytes([b[4], b[5]]);
    if version != VERSION {
        return Err(DecodeError::UnsupportedVersion(version));
    }
    let kind = MessageKind::from_byte(b[7]).ok_or(DecodeError::UnknownKind(b[7]))?;
    let flags = b[25];
    let allowed = if kind == MessageKind::Heartbeat {
        FLAG_HEARTBEAT_LEVEL
    } else {
        0
    };
    if flags & !allowed != 0 {
        return Err(DecodeError::BadFlags { kind, flags });
    }
    let u64_at = |at: usize| {
        let mut w = [0u8; 8];
        w.copy_from_slice(&b[at..at + 8]);
        u64::from_le_bytes(w)
    };
    Ok(ValveMessage {
        sim_id: b[6],
        kind,
        seq: u64_at(8),
        onboard: Timestamp(u64_at(16)),
        mask: b[24],
        heartbeat_level: flags & FLAG_HEARTBEAT_LEVEL != 0,
    })
}

/// Counters of one sender.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct ChannelStats {
    /// Messages handed to the kernel.
    pub sent: u64,
    /// Messages dropped because the receiver's queue was full.
    pub dropped_full: u64,
    /// Messages dropped because nothing is bound at the path (or it refused them).
    pub dropped_unreachable: u64,
    /// Messages dropped for any other send error.
    pub dropped_other: u64,
}

impl ChannelStats {
    /// Every message dropped, whatever the reason.
    pub fn dropped(&self) -> u64 {
        self.dropped_full + self.dropped_unreachable + self.dropped_other
    }
}

/// One drop reason's counter and its log-once latch.
#[derive(Debug, Default)]
struct DropCounter {
    count: AtomicU64,
    logged: AtomicBool,
}

#[derive(Debug)]
struct Sender {
    socket: UnixDatagram,
    to: SocketAddr,
    path: PathBuf,
    sim_id: u8,
    epoch: MonotonicEpoch,
    next_seq: AtomicU64,
    mask: AtomicU8,
    sent: AtomicU64,
    full: DropCounter,
    unreachable: DropCounter,
    other: DropCounter,
}

impl Sender {
    /// Stamp, number and send one message. Lock-free: the control thread (heartbeat) and the
    /// PWM thread (edges) never wait for each other. When both send at the same instant two
    /// messages may leave in swapped sequence order; the sequence numbers stay unique.
    fn send(&self, kind: MessageKind, mask: Option<u8>, heartbeat_level: bool) {
        let mask = match mask {
            Some(m) => {
                self.mask.store(m, Ordering::Relaxed);
                m
            }
            None => self.mask.load(Ordering::Relaxed),
        };
        let message = ValveMessage {
            sim_id: self.sim_id,
            kind,
            seq: self.next_seq.fetch_add(1, Ordering::Relaxed),
            onboard: self.epoch.now(),
            mask,
            heartbeat_level,
        };
        match self.socket.send_to_addr(&encode(&message), &self.to) {
            Ok(_) => {
                self.sent.fetch_add(1, Ordering::Relaxed);
            }
            Err(e) => {
                let (counter, what) = match e.kind() {
                    io::ErrorKind::WouldBlock => (&self.full, "the receiver's queue is full"),
                    io::ErrorKind::NotFound | io::ErrorKind::ConnectionRefused => {
                        (&self.unreachable, "no receiver at the path")
                    }
                    _ => (&self.other, "send failed"),
                };
                counter.count.fetch_add(1, Ordering::Relaxed);
                // Logged once per reason, and only the first time: a dead receiver must not
                // turn the PWM thread into a log writer.
                if !counter.logged.swap(true, Ordering::Relaxed) {
                    tracing::warn!(
                        path = %self.path.display(),
                        error = %e,
                        "valve channel: {what}; dropping messages (logged once)"
                    );
                }
            }
        }
    }

    fn stats(&self) -> ChannelStats {
        ChannelStats {
            sent: self.sent.load(Ordering::Relaxed),
            dropped_full: self.full.count.load(Ordering::Relaxed),
            dropped_unreachable: self.unreachable.count.load(Ordering::Relaxed),
            dropped_other: self.other.count.load(Ordering::Relaxed),
        }
    }
}

/// The sending end of a valve channel: one simulator's messages to one receiver path.
///
/// Cheap to clone; the [`ValveChannelLines`] and [`ValveChannelHeartbeat`] made from it share
/// one sequence counter, one record of the valve mask and one set of counters.
#[derive(Clone, Debug)]
pub struct ValveChannel {
    sender: Arc<Sender>,
}

impl ValveChannel {
    /// A non-blocking datagram socket that sends to `path`, stamping with `epoch` (pass the
    /// PWM executor's epoch). The socket stays unconnected and addresses `path` on every
    /// send, so the receiver may start later or restart; nothing needs to be bound at `path`
    /// yet.
    pub fn new(path: &Path, sim_id: u8, epoch: MonotonicEpoch) -> Result<Self, ValveError> {
        let device = |e: io::Error| ValveError::Device(format!("{}: {e}", path.display()));
        let to = SocketAddr::from_pathname(path).map_err(device)?;
        let socket = UnixDatagram::unbound().map_err(device)?;
        socket.set_nonblocking(true).map_err(device)?;
        Ok(ValveChannel {
            sender: Arc::new(Sender {
                socket,
                to,
                path: path.to_path_buf(),
                sim_id,
                epoch,
                next_seq: AtomicU64::new(0),
                mask: AtomicU8::new(0),
                sent: AtomicU64::new(0),
                full: DropCounter::default(),
                unreachable: DropCounter::default(),
                other: DropCounter::default(),
            }),
        })
    }

    /// The valve outputs, to hand to `PwmExecutor::start`.
    pub fn lines(&self) -> ValveChannelLines {
        ValveChannelLines {
            sender: Arc::clone(&self.sender),
        }
    }

    /// The heartbeat output, for the control loop; its level starts low, so the first
    /// toggle sends a high heartbeat.
    pub fn heartbeat(&self) -> ValveChannelHeartbeat {
        ValveChannelHeartbeat {
            sender: Arc::clone(&self.sender),
            level: false,
        }
    }

    /// Counters so far.
    pub fn stats(&self) -> ChannelStats {
        self.sender.stats()
    }

    /// The receiver path.
    pub fn path(&self) -> &Path {
        &self.sender.path
    }
}

/// The valve outputs of the PWM executor as valve-channel messages: an `edge` message for
/// every change, an `all-closed` message whenever the executor closes everything.
///
/// Never fails: a message the receiver cannot take is dropped and counted (see
/// [`ValveChannel::stats`]), so the executor keeps running and its deadman keeps working.
#[derive(Debug)]
pub struct ValveChannelLines {
    sender: Arc<Sender>,
}

impl OutputLines for ValveChannelLines {
    fn set(&mut self, levels: [bool; THRUSTER_COUNT]) -> Result<(), ValveError> {
        self.sender
            .send(MessageKind::Edge, Some(levels_to_mask(levels)), false);
        Ok(())
    }

    fn close_all(&mut self) -> Result<(), ValveError> {
        self.sender.send(MessageKind::AllClosed, Some(0), false);
        Ok(())
    }
}

pub use crate::hw::heartbeat::HeartbeatOutput;

/// The heartbeat as `heartbeat` messages with an alternating level, carrying the valve mask
/// last sent. Never fails; drops are counted with the valve messages.
#[derive(Debug)]
pub struct ValveChannelHeartbeat {
    sender: Arc<Sender>,
    level: bool,
}

impl HeartbeatOutput for ValveChannelHeartbeat {
    fn toggle(&mut self) -> Result<bool, ValveError> {
        self.level = !self.level;
        self.sender.send(MessageKind::Heartbeat, None, self.level);
        Ok(self.level)
    }
}

/// The receiving end: a datagram socket bound at a path.
#[derive(Debug)]
pub struct ValveChannelReceiver {
    socket: UnixDatagram,
    path: PathBuf,
    received: u64,
    malformed: u64,
    last_error: Option<DecodeError>,
}

impl ValveChannelReceiver {
    /// Bind at `path`. Fails if the path exists (remove a stale socket first).
    pub fn bind(path: &Path) -> io::Result<Self> {
        Ok(ValveChannelReceiver {
            socket: UnixDatagram::bind(path)?,
            path: path.to_path_buf(),
            received: 0,
            malformed: 0,
            last_error: None,
        })
    }

    /// The next well-formed message, waiting at most `timeout` (`None` when none came).
    /// Malformed datagrams are counted and skipped.
    pub fn recv(&mut self, timeout: Duration) -> io::Result<Option<ValveMessage>> {
        let give_up = std::time::Instant::now() + timeout;
        // Larger than a message, so an oversized datagram shows as one.
        let mut buf = [0u8; 4 * MESSAGE_LEN];
        loop {
            let left = give_up.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            self.socket.set_read_timeout(Some(left))?;
            match self.socket.recv(&mut buf) {
                Ok(n) => match decode(&buf[..n]) {
                    Ok(m) => {
                        self.received += 1;
                        return Ok(Some(m));
                    }
                    Err(e) => {
                        self.malformed += 1;
                        self.last_error = Some(e);
                    }
                },
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                    ) =>
                {
                    return Ok(None);
                }
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e),
            }
        }
    }

    /// Well-formed messages received.
    pub fn received(&self) -> u64 {
        self.received
    }

    /// Datagrams that were not valve-channel messages.
    pub fn malformed(&self) -> u64 {
        self.malformed
    }

    /// Why the latest malformed datagram was refused.
    pub fn last_error(&self) -> Option<&DecodeError> {
        self.last_error.as_ref()
    }

    /// The bound path.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for ValveChannelReceiver {
    fn drop(&mut self) {
        // The socket file outlives the socket; remove it so the path can be bound again.
        let _ = std::fs::remove_file(&self.path);
    }
}
