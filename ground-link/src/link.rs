//! The on-board end of the ground station's position stream: a receiver thread that owns the
//! UDP socket and the TIMESYNC estimator, and a lock-free queue of fixes that the control
//! loop drains through [`FixFeed`].
//!
//! Thread model:
//!
//! - The link thread (`ground-link`) blocks in `recv_from` with a short timeout, sends a
//!   TIMESYNC request to the ground station every `timesync_interval`, feeds the replies to
//!   a [`TimesyncEstimator`], answers the ground station's own TIMESYNC requests with the
//!   on-board clock, and turns each accepted ODOMETRY message into a [`PoseFix`] whose
//!   capture time is on the on-board clock. It pushes the fix into a bounded
//!   [`ArrayQueue`]. It alone writes the counters and the estimator's health, into a mutex
//!   it holds only to copy them.
//! - [`FixFeed`] (the control loop's side) only pops that queue: no socket, no lock, no
//!   allocation, never a wait.
//! - [`GroundLink::stats`] and [`GroundLink::timesync`] lock the mutex for a copy; they are
//!   for a telemetry thread, not the control loop.

use crate::receiver::pose_fix;
use crate::signing::{Signer, SigningSettings, Verdict};
use crate::timesync::{
    InvalidTimesyncConfig, ReplyOutcome, TimesyncConfig, TimesyncEstimator, TimesyncEvent,
    TimesyncHealth, TimesyncRejections, request_message,
};
use crossbeam_queue::ArrayQueue;
use mavlink::dialects::common::MavMessage;
use mavlink::{MavHeader, MavlinkReader, Message, write_v2_msg};
use rig_api::{FeedError, PoseFix, PositionFeed, Timestamp};
use serde::{Deserialize, Serialize};
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// MAVLink component id of the ground station's position service
/// (`MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY`).
pub const VISUAL_INERTIAL_ODOMETRY_COMPONENT: u8 = 197;

/// MAVLink component id of an on-board computer (`MAV_COMP_ID_ONBOARD_COMPUTER`), a fitting
/// `component_id` for the simulator's own TIMESYNC requests.
pub const ONBOARD_COMPUTER_COMPONENT: u8 = 191;

/// The longest the link thread waits in `recv_from` before it looks at the stop flag and the
/// request schedule again.
pub const MAX_RECV_WAIT: Duration = Duration::from_millis(10);

/// Largest datagram read; a MAVLink 2 frame is at most 280 bytes.
const DATAGRAM_BYTES: usize = 1024;

/// Where the link listens, whom it believes, and how it keeps time.
#[derive(Clone, Debug)]
pub struct GroundLinkConfig {
    /// Local UDP address to bind.
    pub bind: SocketAddr,
    /// The ground station: TIMESYNC requests go there, and only datagrams from this source
    /// address are read (any other sender's are counted and dropped unread).
    pub ground_station: SocketAddr,
    /// This simulator's id, written into every `PoseFix`.
    pub simulator: u8,
    /// This simulator's own MAVLink system id, in the header of its TIMESYNC messages.
    pub system_id: u8,
    /// Its own MAVLink component id.
    pub component_id: u8,
    /// ODOMETRY is accepted only from this MAVLink system id ...
    pub ground_system_id: u8,
    /// ... and this component id (the ground station's vision service sends as
    /// [`VISUAL_INERTIAL_ODOMETRY_COMPONENT`]).
    pub ground_component_id: u8,
    /// Period of the TIMESYNC requests, e.g. 100 ms.
    pub timesync_interval: Duration,
    /// The estimator's gates and gains.
    pub timesync: TimesyncConfig,
    /// Capacity of the queue of fixes between the link thread and [`FixFeed`].
    pub fix_queue: usize,
}

/// Why the link did not start.
#[derive(Debug, thiserror::Error)]
pub enum GroundLinkError {
    /// The local address could not be bound.
    #[error("cannot bind the ground link to {addr}: {source}")]
    Bind {
        /// The address asked for.
        addr: SocketAddr,
        /// The socket error.
        source: std::io::Error,
    },
    /// The socket could not be set up (read timeout).
    #[error("cannot set up the ground link's socket: {0}")]
    Socket(std::io::Error),
    /// The link thread could not be spawned.
    #[error("cannot spawn the ground link thread: {0}")]
    Spawn(std::io::Error),
    /// The TIMESYNC estimator's configuration is invalid.
    #[error(transparent)]
    Timesync(#[from] InvalidTimesyncConfig),
    /// Another field of the configuration is invalid.
    #[error("invalid ground link configuration: {0}")]
    Config(&'static str),
}

/// What the link thread has seen and done since the start. Every datagram is counted in
/// `datagrams` and then in exactly one of the other datagram-level counters below, or gives
/// one or more messages, each counted in exactly one of the message-level counters.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct GroundLinkStats {
    /// Datagrams received, from anyone.
    pub datagrams: u64,
    /// Datagrams from a source address other than the ground station's; not read.
    pub refused_source_address: u64,
    /// Datagrams from the ground station with no MAVLink message in them (framing or
    /// checksum).
    pub refused_parse: u64,
    /// With signing on: messages not signed, dropped before any other check.
    pub refused_unsigned: u64,
    /// With signing on: messages signed with another key (or altered), dropped.
    pub refused_bad_signature: u64,
    /// With signing on: messages signed with our key but not newer than the last accepted
    /// one of their (link id, system id, component id) stream, dropped.
    pub refused_replay: u64,
    /// ODOMETRY from the ground station's address but another MAVLink system id.
    pub refused_system: u64,
    /// ODOMETRY from the right system id but another component id.
    pub refused_component: u64,
    /// ODOMETRY whose position, heading or variances are non-finite or negative.
    pub refused_non_finite: u64,
    /// Good ODOMETRY dropped because the clock offset is not known yet (the estimator has
    /// not converged since its last (re)start): its capture time cannot be put on the
    /// on-board clock.
    pub dropped_unsynced: u64,
    /// Good ODOMETRY captured before the on-board epoch (a flight waiting for its start).
    pub dropped_before_epoch: u64,
    /// Good ODOMETRY dropped because the queue was full (the control loop is not draining).
    pub dropped_queue_full: u64,
    /// Fixes pushed into the queue.
    pub fixes_queued: u64,
    /// HEARTBEATs from the ground station's system id (its liveness, `ClockMap::last_heartbeat`).
    pub heartbeats: u64,
    /// Other messages from the ground station, ignored.
    pub ignored_messages: u64,
    /// TIMESYNC requests sent to the ground station.
    pub timesync_requests_sent: u64,
    /// TIMESYNC requests that could not be sent (socket error).
    pub timesync_send_errors: u64,
    /// TIMESYNC replies fused by the estimator (including a filter restart on a clock jump).
    pub timesync_replies_accepted: u64,
    /// TIMESYNC replies refused by the estimator, by reason.
    pub timesync_replies_rejected: TimesyncRejections,
    /// The ground station's own TIMESYNC requests answered with the on-board clock.
    pub timesync_requests_answered: u64,
    /// Socket errors from `recv_from` other than the timeout.
    pub recv_errors: u64,
}

/// The link's view of the ground station's clock and heartbeat, published lock-free for the
/// control thread: it maps a ground-station time (a `start --at`) onto the on-board clock and
/// tells when the ground station was last heard. Cheap to clone; reading never blocks.
#[derive(Clone, Debug)]
pub struct ClockMap {
    shared: Arc<ClockShared>,
}

#[derive(Debug, Default)]
struct ClockShared {
    /// Ground-station time minus link time, ns; valid while `converged`.
    offset_ns: AtomicI64,
    converged: AtomicBool,
    /// The on-board epoch on the link's clock, ns.
    epoch_shift_ns: AtomicU64,
    /// Receive time (on-board clock, ns + 1; 0: never) of the newest HEARTBEAT from the
    /// ground station's system.
    heartbeat_ns_plus_one: AtomicU64,
    /// Datagrams and messages refused so far (every `refused_*` counter).
    refused: AtomicU64,
}

impl ClockMap {
    /// A ground-station time on the on-board clock (ns since the epoch), once the offset has
    /// converged; `None` before, or for a time before the epoch.
    pub fn to_onboard(&self, ground: Timestamp) -> Option<Timestamp> {
        if !self.shared.converged.load(Ordering::Acquire) {
            return None;
        }
        let offset = self.shared.offset_ns.load(Ordering::Acquire);
        let shift = self.shared.epoch_shift_ns.load(Ordering::Relaxed);
        let local = i128::from(ground.as_nanos()) - i128::from(offset) - i128::from(shift);
        u64::try_from(local).ok().map(Timestamp::from_nanos)
    }

    /// The ground-station clock minus the on-board clock, ns, once converged.
    pub fn offset_ns(&self) -> Option<i64> {
        if !self.shared.converged.load(Ordering::Acquire) {
            return None;
        }
        let offset = self.shared.offset_ns.load(Ordering::Acquire);
        let shift = self.shared.epoch_shift_ns.load(Ordering::Relaxed);
        Some(offset.saturating_add(i64::try_from(shift).unwrap_or(i64::MAX)))
    }

    /// Datagrams and messages the link refused so far (the sum of its `refused_*`
    /// counters), for telemetry.
    pub fn refused(&self) -> u64 {
        self.shared.refused.load(Ordering::Relaxed)
    }

    /// When the newest ground-station HEARTBEAT arrived, on-board clock.
    pub fn last_heartbeat(&self) -> Option<Timestamp> {
        match self.shared.heartbeat_ns_plus_one.load(Ordering::Acquire) {
            0 => None,
            n => Some(Timestamp::from_nanos(n - 1)),
        }
    }
}

/// What the link thread publishes for the readers of `stats()` and `timesync()`.
#[derive(Clone, Copy, Debug, Default)]
struct Published {
    stats: GroundLinkStats,
    health: TimesyncHealth,
}

/// The running link: its thread, and the counters it publishes. Dropping it stops the thread.
#[derive(Debug)]
pub struct GroundLink {
    stop: Arc<AtomicBool>,
    published: Arc<Mutex<Published>>,
    thread: Option<JoinHandle<()>>,
    local_addr: SocketAddr,
    clock_map: ClockMap,
}

/// The control loop's end of the link: pops fixes the link thread has queued. `Send`, so it
/// can be moved to the control thread; `next_fix` is lock-free, allocation-free and never
/// blocks.
#[derive(Debug)]
pub struct FixFeed {
    queue: Arc<ArrayQueue<PoseFix>>,
}

impl FixFeed {
    /// Fixes waiting in the queue.
    pub fn len(&self) -> usize {
        self.queue.len()
    }

    /// No fix is waiting.
    pub fn is_empty(&self) -> bool {
        self.queue.is_empty()
    }

    /// The queue's capacity (`fix_queue`).
    pub fn capacity(&self) -> usize {
        self.queue.capacity()
    }
}

impl PositionFeed for FixFeed {
    /// The oldest queued fix, or `None` at once when the queue is empty. Never an error:
    /// refused and dropped messages are counted in [`GroundLink::stats`].
    fn next_fix(&mut self) -> Result<Option<PoseFix>, FeedError> {
        Ok(self.queue.pop())
    }
}

impl GroundLink {
    /// Bind the socket and start the link thread. `epoch` is the on-board clock's zero: the
    /// fixes' capture times come out on that clock, as `Timestamp`s in ns since `epoch`.
    ///
    /// `epoch` may lie ahead (a flight given a start instant): TIMESYNC then runs on the
    /// link's own clock from now, so it has converged when the flight starts, and fixes
    /// captured before the epoch are dropped (`dropped_before_epoch`).
    pub fn start(
        config: GroundLinkConfig,
        epoch: Instant,
    ) -> Result<(GroundLink, FixFeed), GroundLinkError> {
        GroundLink::start_signed(config, None, epoch)
    }

    /// [`GroundLink::start`] with MAVLink 2 signing: with `Some(settings)` every message the
    /// link sends is signed with `settings.key` and `settings.link_id`, and every message it
    /// receives must carry a valid signature with that key and a timestamp newer than its
    /// stream's last, or it is dropped and counted (`refused_unsigned`,
    /// `refused_bad_signature`, `refused_replay`) before any other check. `None` is
    /// [`GroundLink::start`].
    pub fn start_signed(
        config: GroundLinkConfig,
        signing: Option<SigningSettings>,
        epoch: Instant,
    ) -> Result<(GroundLink, FixFeed), GroundLinkError> {
        if config.fix_queue == 0 {
            return Err(GroundLinkError::Config("fix_queue must be at least 1"));
        }
        if config.timesync_interval.is_zero() {
            return Err(GroundLinkError::Config(
                "timesync_interval must be positive",
            ));
        }
        let estimator = TimesyncEstimator::new(config.timesync)?;
        let socket = UdpSocket::bind(config.bind).map_err(|source| GroundLinkError::Bind {
            addr: config.bind,
            source,
        })?;
        let local_addr = socket.local_addr().map_err(GroundLinkError::Socket)?;
        socket
            .set_read_timeout(Some(MAX_RECV_WAIT))
            .map_err(GroundLinkError::Socket)?;

        let queue = Arc::new(ArrayQueue::new(config.fix_queue));
        let stop = Arc::new(AtomicBool::new(false));
        let published = Arc::new(Mutex::new(Published {
            stats: GroundLinkStats::default(),
            health: estimator.health(),
        }));
        let clock_origin = epoch.min(Instant::now());
        let clock_map = ClockMap {
            shared: Arc::new(ClockShared::default()),
        };
        let mut worker = Worker {
            clock_map: clock_map.clone(),
            socket,
            config,
            clock_origin,
            epoch_shift_ns: u64::try_from(epoch.saturating_duration_since(clock_origin).as_nanos())
                .unwrap_or(u64::MAX),
            estimator,
            queue: queue.clone(),
            published: published.clone(),
            stats: GroundLinkStats::default(),
            out: Vec::with_capacity(DATAGRAM_BYTES),
            sequence: 0,
            signer: signing.as_ref().map(Signer::new),
        };
        let stop_thread = stop.clone();
        let thread = std::thread::Builder::new()
            .name("ground-link".into())
            .spawn(move || worker.run(&stop_thread))
            .map_err(GroundLinkError::Spawn)?;
        Ok((
            GroundLink {
                stop,
                published,
                thread: Some(thread),
                local_addr,
                clock_map,
            },
            FixFeed { queue },
        ))
    }

    /// The bound address (with the port the system chose for port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// The lock-free view of the ground station's clock and heartbeat, for the control
    /// thread.
    pub fn clock_map(&self) -> ClockMap {
        self.clock_map.clone()
    }

    /// A copy of the counters.
    pub fn stats(&self) -> GroundLinkStats {
        self.published
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .stats
    }

    /// The clock offset's health, for telemetry.
    pub fn timesync(&self) -> TimesyncHealth {
        self.published
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .health
    }

    /// Stop the thread and wait for it (at most about [`MAX_RECV_WAIT`]).
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            if thread.join().is_err() {
                tracing::error!("the ground link thread panicked");
            }
        }
    }
}

impl Drop for GroundLink {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// The link thread's state.
struct Worker {
    socket: UdpSocket,
    config: GroundLinkConfig,
    /// Zero of the link's clock (TIMESYNC's local side): the on-board epoch, or the link's
    /// start if the epoch is still ahead.
    clock_origin: Instant,
    /// The on-board epoch on the link's clock, ns (0 unless the epoch was ahead at start).
    epoch_shift_ns: u64,
    estimator: TimesyncEstimator,
    queue: Arc<ArrayQueue<PoseFix>>,
    published: Arc<Mutex<Published>>,
    stats: GroundLinkStats,
    /// Encoding buffer for outgoing messages, reused.
    out: Vec<u8>,
    sequence: u8,
    /// Signs what the link sends and verifies what it receives; `None`: unsigned.
    signer: Option<Signer>,
    clock_map: ClockMap,
}

impl Worker {
    fn local_now(&self) -> Timestamp {
        let elapsed = Instant::now().saturating_duration_since(self.clock_origin);
        Timestamp::from_nanos(u64::try_from(elapsed.as_nanos()).unwrap_or(u64::MAX))
    }

    fn run(&mut self, stop: &AtomicBool) {
        let mut buffer = [0u8; DATAGRAM_BYTES];
        let mut next_request = Instant::now();
        let mut timeout = MAX_RECV_WAIT;
        while !stop.load(Ordering::Relaxed) {
            let now = Instant::now();
            if now >= next_request {
                self.send_request();
                next_request += self.config.timesync_interval;
                if next_request <= now {
                    // Fell behind (a stall): resume the schedule from now, no burst.
                    next_request = now + self.config.timesync_interval;
                }
                self.publish();
            }
            // Wake for the next request on time; never a zero timeout (refused by the OS).
            let wait = next_request
                .saturating_duration_since(Instant::now())
                .clamp(Duration::from_micros(100), MAX_RECV_WAIT);
            if wait != timeout {
                if let Err(e) = self.socket.set_read_timeout(Some(wait)) {
                    tracing::warn!(error = %e, "cannot set the ground link's read timeout");
                }
                timeout = wait;
            }
            match self.socket.recv_from(&mut buffer) {
                Ok((n, from)) => {
                    let received = self.local_now();
                    self.on_datagram(&buffer[..n], from, received);
                    self.publish();
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) => {}
                Err(e) => {
                    self.stats.recv_errors += 1;
                    self.publish();
                    tracing::warn!(error = %e, "ground link receive error");
                    // Do not spin on a persistent error.
                    std::thread::sleep(wait);
                }
            }
        }
    }

    fn publish(&self) {
        let shared = &self.clock_map.shared;
        let st = &self.stats;
        shared.refused.store(
            st.refused_source_address
                + st.refused_parse
                + st.refused_unsigned
                + st.refused_bad_signature
                + st.refused_replay
                + st.refused_system
                + st.refused_component
                + st.refused_non_finite,
            Ordering::Relaxed,
        );
        shared
            .epoch_shift_ns
            .store(self.epoch_shift_ns, Ordering::Relaxed);
        match self
            .estimator
            .offset_ns()
            .filter(|_| self.estimator.converged())
        {
            Some(offset) => {
                shared.offset_ns.store(offset, Ordering::Release);
                shared.converged.store(true, Ordering::Release);
            }
            None => shared.converged.store(false, Ordering::Release),
        }
        let mut published = self
            .published
            .lock()
            .unwrap_or_else(PoisonError::into_inner);
        published.stats = self.stats;
        published.health = self.estimator.health();
    }

    fn send(&mut self, message: &MavMessage) -> std::io::Result<()> {
        let header = MavHeader {
            system_id: u32::from(self.config.system_id),
            component_id: self.config.component_id,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        self.out.clear();
        match &self.signer {
            Some(signer) => signer.write(&mut self.out, header, message),
            None => write_v2_msg(&mut self.out, header, message),
        }
        .map_err(|e| std::io::Error::other(e.to_string()))?;
        self.socket
            .send_to(&self.out, self.config.ground_station)
            .map(|_| ())
    }

    fn send_request(&mut self) {
        let now = self.local_now();
        let message = request_message(&mut self.estimator, now);
        match self.send(&message) {
            Ok(()) => self.stats.timesync_requests_sent += 1,
            Err(e) => {
                self.stats.timesync_send_errors += 1;
                tracing::debug!(error = %e, "cannot send a TIMESYNC request");
            }
        }
    }

    fn on_datagram(&mut self, datagram: &[u8], from: SocketAddr, received: Timestamp) {
        self.stats.datagrams += 1;
        if from != self.config.ground_station {
            self.stats.refused_source_address += 1;
            tracing::debug!(%from, "ignoring a datagram from another address");
            return;
        }
        let mut reader = MavlinkReader::new(datagram);
        let mut messages = 0u32;
        while let Ok(frame) = reader.read_any_raw_message::<MavMessage>() {
            // Verified before it is even decoded, so a forged message reaches neither the
            // estimator nor the queue.
            if let Some(signer) = &self.signer {
                let verdict = signer.verify(&frame);
                let counter = match verdict {
                    Verdict::Accepted => None,
                    Verdict::Unsigned => Some(&mut self.stats.refused_unsigned),
                    Verdict::BadSignature => Some(&mut self.stats.refused_bad_signature),
                    Verdict::Replay => Some(&mut self.stats.refused_replay),
                };
                if let Some(counter) = counter {
                    *counter += 1;
                    messages += 1;
                    tracing::debug!(?verdict, "dropping a message that failed verification");
                    continue;
                }
            }
            // Like `read_any_message`: the datagram's first undecodable message ends it.
            let Ok(message) =
                MavMessage::parse(frame.version(), frame.message_id(), frame.payload())
            else {
                break;
            };
            messages += 1;
            let header = MavHeader {
                system_id: frame.system_id(),
                component_id: frame.component_id(),
                sequence: frame.sequence(),
            };
            self.on_message(header, message, received);
        }
        if messages == 0 {
            self.stats.refused_parse += 1;
        }
    }

    fn on_message(&mut self, header: MavHeader, message: MavMessage, received: Timestamp) {
        match message {
            MavMessage::ODOMETRY(m) => {
                if header.system_id != u32::from(self.config.ground_system_id) {
                    self.stats.refused_system += 1;
                    return;
                }
                if header.component_id != self.config.ground_component_id {
                    self.stats.refused_component += 1;
                    return;
                }
                let Ok(mut fix) = pose_fix(self.config.simulator, &m) else {
                    self.stats.refused_non_finite += 1;
                    return;
                };
                let local = if self.estimator.converged() {
                    self.estimator.to_local(fix.capture_time)
                } else {
                    None
                };
                let Some(local) = local else {
                    self.stats.dropped_unsynced += 1;
                    return;
                };
                let Some(onboard) = local.as_nanos().checked_sub(self.epoch_shift_ns) else {
                    self.stats.dropped_before_epoch += 1;
                    return;
                };
                fix.capture_time = Timestamp::from_nanos(onboard);
                match self.queue.push(fix) {
                    Ok(()) => self.stats.fixes_queued += 1,
                    Err(_) => self.stats.dropped_queue_full += 1,
                }
            }
            MavMessage::TIMESYNC(t) => match self.estimator.handle(&t, received) {
                TimesyncEvent::Answer(reply) => match self.send(&MavMessage::TIMESYNC(reply)) {
                    Ok(()) => self.stats.timesync_requests_answered += 1,
                    Err(e) => {
                        self.stats.timesync_send_errors += 1;
                        tracing::debug!(error = %e, "cannot answer a TIMESYNC request");
                    }
                },
                TimesyncEvent::Reply(outcome) => {
                    if matches!(
                        outcome,
                        ReplyOutcome::Accepted { .. } | ReplyOutcome::Reset { .. }
                    ) {
                        self.stats.timesync_replies_accepted += 1;
                    }
                    self.stats.timesync_replies_rejected = self.estimator.rejections();
                }
            },
            MavMessage::HEARTBEAT(_)
                if header.system_id == u32::from(self.config.ground_system_id) =>
            {
                self.stats.heartbeats += 1;
                if let Some(onboard) = received.as_nanos().checked_sub(self.epoch_shift_ns) {
                    self.clock_map
                        .shared
                        .heartbeat_ns_plus_one
                        .store(onboard.saturating_add(1), Ordering::Release);
                }
            }
            _ => self.stats.ignored_messages += 1,
        }
    }
}
