//! The gyro driver: a reader thread owns the serial port, decodes messages and publishes the
//! newest sample; the control thread takes it through [`rig_api::Gyro`] without waiting on the
//! line.
//!
//! Heading: the device outputs rate, not angle. The driver integrates the Z rate into
//! `heading_rad` with the rectangle rule, `heading += rate_z * steps / sample_rate_hz`, where
//! `steps` is how far the sequence counter advanced since the previous message (1 normally,
//! more after dropped messages, 0 for a repeated counter). Using the device's own sample
//! period instead of receive times keeps OS scheduling jitter out of the heading. The heading
//! starts at 0 when the driver starts, is carried across link outages (the messages lost
//! during one are not integrated), and is wrapped to (-pi, pi].
//!
//! Health: the sample slot carries the link state. While the port is closed or failing, or
//! while the counter is frozen (the same counter in `frozen_frames` messages in a row: the
//! device's processor has stopped), [`GyroDriver::latest`] returns
//! [`SensorError::LinkDown`] with the reason. The reader thread reopens a failed port every
//! `reopen_interval`, counting attempts and successes. Nothing in the driver panics.

use crate::frame::{FrameDecoder, GyroFrame};
use crate::sequence::{SequenceEvent, SequenceMonitor};
use rig_api::planar::wrap_angle;
use rig_api::{Gyro, GyroSample, SensorError, Timestamp};
use std::io::Read;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Why the driver could not start.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DriverError {
    /// The reader thread could not be created.
    #[error("cannot start the gyro reader: {0}")]
    Start(String),
    /// The configuration is unusable.
    #[error("bad gyro configuration: {0}")]
    Config(String),
}

/// How to reach the gyro and when to call it unhealthy.
#[derive(Clone, Debug, PartialEq)]
pub struct GyroConfig {
    /// Serial device, e.g. `/dev/ttyS1`.
    pub path: PathBuf,
    /// Line rate, bit/s (8N1, no flow control).
    pub baud_rate: u32,
    /// The device's message rate, Hz (the heading integration step).
    pub sample_rate_hz: f64,
    /// How long one read waits before the thread checks for staleness and stop.
    pub read_timeout: Duration,
    /// No valid message for longer than this counts a stale period.
    pub stale_after: Duration,
    /// This many messages in a row with the same counter mark the gyro dead.
    pub frozen_frames: u32,
    /// Wait between attempts to reopen a failed port.
    pub reopen_interval: Duration,
}

impl GyroConfig {
    /// Defaults for a 100 Hz device: 20 ms reads, stale after 50 ms, dead after 5 repeated
    /// counters, reopen every 500 ms.
    pub fn new(path: impl Into<PathBuf>, baud_rate: u32) -> Self {
        Self {
            path: path.into(),
            baud_rate,
            sample_rate_hz: 100.0,
            read_timeout: Duration::from_millis(20),
            stale_after: Duration::from_millis(50),
            frozen_frames: 5,
            reopen_interval: Duration::from_millis(500),
        }
    }

    fn check(&self) -> Result<(), DriverError> {
        if !(self.sample_rate_hz.is_finite() && self.sample_rate_hz > 0.0) {
            return Err(DriverError::Config(format!(
                "sample_rate_hz must be positive, got {}",
                self.sample_rate_hz
            )));
        }
        if self.frozen_frames < 2 {
            return Err(DriverError::Config(format!(
                "frozen_frames must be at least 2, got {}",
                self.frozen_frames
            )));
        }
        if self.read_timeout.is_zero() {
            return Err(DriverError::Config("read_timeout must be non-zero".into()));
        }
        Ok(())
    }
}

/// A snapshot of the driver's counters.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct GyroStats {
    /// Valid messages decoded.
    pub frames: u64,
    /// Messages with a matching header and a wrong CRC.
    pub crc_errors: u64,
    /// Bytes that were not part of a valid message.
    pub bytes_discarded: u64,
    /// Counter jumps of more than one (modulo 128).
    pub sequence_gaps: u64,
    /// Messages lost in those jumps.
    pub missed_frames: u64,
    /// Valid messages whose Z gyro was flagged invalid (not published).
    pub z_invalid: u64,
    /// Times no valid message arrived for longer than `stale_after`.
    pub stale_periods: u64,
    /// Times the counter froze (gyro declared dead).
    pub frozen_events: u64,
    /// Times the link went down (open failed, port error or hang-up).
    pub link_downs: u64,
    /// Times the port was opened, the first open included.
    pub opens: u64,
    /// Attempts to reopen the port after the link went down.
    pub reopen_attempts: u64,
    /// Reopen attempts that succeeded.
    pub reopens: u64,
    /// Whether the link is down now.
    pub link_down: bool,
    /// Whether the gyro is declared dead (frozen counter) now.
    pub dead: bool,
    /// Whether no valid message has arrived for longer than `stale_after` now.
    pub stale: bool,
}

#[derive(Debug, Default)]
struct Counters {
    frames: AtomicU64,
    crc_errors: AtomicU64,
    bytes_discarded: AtomicU64,
    sequence_gaps: AtomicU64,
    missed_frames: AtomicU64,
    z_invalid: AtomicU64,
    stale_periods: AtomicU64,
    frozen_events: AtomicU64,
    link_downs: AtomicU64,
    opens: AtomicU64,
    reopen_attempts: AtomicU64,
    reopens: AtomicU64,
    link_down: AtomicBool,
    dead: AtomicBool,
    stale: AtomicBool,
}

fn bump(c: &AtomicU64) {
    c.fetch_add(1, Ordering::Relaxed);
}

/// Link state as `latest` reports it.
#[derive(Clone, Debug, PartialEq)]
enum Health {
    /// Healthy (or not yet heard from).
    Up,
    /// Port closed or failing.
    LinkDown(String),
    /// Frozen counter.
    Dead(String),
}

#[derive(Debug)]
struct Slot {
    newest: Option<GyroSample>,
    health: Health,
}

#[derive(Debug)]
struct Shared {
    slot: Mutex<Slot>,
    counters: Counters,
    stop: AtomicBool,
}

impl Shared {
    fn slot(&self) -> MutexGuard<'_, Slot> {
        // Nothing panics while holding the lock; if something ever did, the data is still
        // plain values and usable.
        self.slot.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn stats(&self) -> GyroStats {
        let c = &self.counters;
        let l = |a: &AtomicU64| a.load(Ordering::Relaxed);
        let b = |a: &AtomicBool| a.load(Ordering::Relaxed);
        GyroStats {
            frames: l(&c.frames),
            crc_errors: l(&c.crc_errors),
            bytes_discarded: l(&c.bytes_discarded),
            sequence_gaps: l(&c.sequence_gaps),
            missed_frames: l(&c.missed_frames),
            z_invalid: l(&c.z_invalid),
            stale_periods: l(&c.stale_periods),
            frozen_events: l(&c.frozen_events),
            link_downs: l(&c.link_downs),
            opens: l(&c.opens),
            reopen_attempts: l(&c.reopen_attempts),
            reopens: l(&c.reopens),
            link_down: b(&c.link_down),
            dead: b(&c.dead),
            stale: b(&c.stale),
        }
    }

    fn set_health(&self, health: Health) {
        let c = &self.counters;
        c.link_down
            .store(matches!(health, Health::LinkDown(_)), Ordering::Relaxed);
        c.dead
            .store(matches!(health, Health::Dead(_)), Ordering::Relaxed);
        self.slot().health = health;
    }
}

/// Reads a running driver's counters from another thread.
#[derive(Clone, Debug)]
pub struct GyroMonitor {
    shared: Arc<Shared>,
}

impl GyroMonitor {
    /// The counters now.
    pub fn stats(&self) -> GyroStats {
        self.shared.stats()
    }
}

/// The gyro on its serial port. Dropping it stops and joins the reader thread.
#[derive(Debug)]
pub struct GyroDriver {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

impl GyroDriver {
    /// Start the reader thread on `config.path`. Receive times are nanoseconds since `epoch`.
    /// A port that cannot be opened yet is not an error: the link reports down and the thread
    /// keeps trying every `reopen_interval`.
    pub fn start(config: GyroConfig, epoch: Instant) -> Result<Self, DriverError> {
        config.check()?;
        let shared = Arc::new(Shared {
            slot: Mutex::new(Slot {
                newest: None,
                health: Health::Up,
            }),
            counters: Counters::default(),
            stop: AtomicBool::new(false),
        });
        let reader = Reader {
            config,
            epoch,
            shared: Arc::clone(&shared),
            decoder: FrameDecoder::new(),
            sequence: SequenceMonitor::new(),
            heading_rad: 0.0,
            last_valid: Instant::now(),
        };
        let thread = std::thread::Builder::new()
            .name("gyro-reader".into())
            .spawn(move || reader.run())
            .map_err(|e| DriverError::Start(e.to_string()))?;
        Ok(Self {
            shared,
            thread: Some(thread),
        })
    }

    /// The counters now.
    pub fn stats(&self) -> GyroStats {
        self.shared.stats()
    }

    /// A handle that reads the counters from another thread (the flight log's status
    /// poller) while the driver itself is the control loop's gyro seam.
    pub fn monitor(&self) -> GyroMonitor {
        GyroMonitor {
            shared: Arc::clone(&self.shared),
        }
    }

    /// Stop the reader thread and wait for it (at most about one read timeout or reopen step).
    pub fn stop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take()
            && t.join().is_err()
        {
            tracing::error!("gyro reader thread panicked");
        }
    }
}

impl Drop for GyroDriver {
    fn drop(&mut self) {
        self.stop();
    }
}

impl Gyro for GyroDriver {
    fn latest(&mut self) -> Result<Option<GyroSample>, SensorError> {
        let mut slot = self.shared.slot();
        match &slot.health {
            Health::Up => Ok(slot.newest.take()),
            Health::LinkDown(reason) => Err(SensorError::LinkDown(reason.clone())),
            Health::Dead(reason) => Err(SensorError::LinkDown(reason.clone())),
        }
    }
}

/// Longest single sleep while waiting to reopen, so `stop` is seen promptly.
const SLEEP_STEP: Duration = Duration::from_millis(10);

struct Reader {
    config: GyroConfig,
    epoch: Instant,
    shared: Arc<Shared>,
    decoder: FrameDecoder,
    sequence: SequenceMonitor,
    heading_rad: f64,
    last_valid: Instant,
}

impl Reader {
    fn stopping(&self) -> bool {
        self.shared.stop.load(Ordering::Relaxed)
    }

    fn run(mut self) {
        let mut reopening = false;
        while !self.stopping() {
            if reopening {
                bump(&self.shared.counters.reopen_attempts);
            }
            let port = serialport::new(self.config.path.to_string_lossy(), self.config.baud_rate)
                .data_bits(serialport::DataBits::Eight)
                .parity(serialport::Parity::None)
                .stop_bits(serialport::StopBits::One)
                .flow_control(serialport::FlowControl::None)
                .timeout(self.config.read_timeout)
                .open();
            match port {
                Ok(port) => {
                    if reopening {
                        bump(&self.shared.counters.reopens);
                        tracing::info!(path = %self.config.path.display(), "gyro port reopened");
                    }
                    bump(&self.shared.counters.opens);
                    self.shared.set_health(Health::Up);
                    let reason = self.read_until_failure(port);
                    if self.stopping() {
                        break;
                    }
                    self.link_down(reason);
                }
                Err(e) => {
                    if !reopening {
                        self.link_down(format!("cannot open {}: {e}", self.config.path.display()));
                    } else {
                        self.shared.set_health(Health::LinkDown(format!(
                            "cannot reopen {}: {e}",
                            self.config.path.display()
                        )));
                    }
                }
            }
            reopening = true;
            self.sleep(self.config.reopen_interval);
        }
    }

    fn link_down(&self, reason: String) {
        tracing::warn!(path = %self.config.path.display(), %reason, "gyro link down");
        bump(&self.shared.counters.link_downs);
        self.shared.set_health(Health::LinkDown(reason));
    }

    fn sleep(&self, total: Duration) {
        let until = Instant::now() + total;
        while !self.stopping() {
            let now = Instant::now();
            if now >= until {
                break;
            }
            std::thread::sleep((until - now).min(SLEEP_STEP));
        }
    }

    /// Read and decode until the port fails; returns why.
    fn read_until_failure(&mut self, mut port: Box<dyn serialport::SerialPort>) -> String {
        self.decoder.reset();
        self.sequence.reset();
        self.last_valid = Instant::now();
        self.shared.counters.stale.store(false, Ordering::Relaxed);
        let mut buf = [0u8; 256];
        while !self.stopping() {
            match port.read(&mut buf) {
                Ok(0) => return "port closed (end of file)".into(),
                Ok(n) => self.take_bytes(&buf[..n]),
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => {
                    return format!("port hung up: {e}");
                }
                Err(e) => return format!("port error: {e}"),
            }
            self.check_stale();
        }
        "stopped".into()
    }

    fn check_stale(&self) {
        let c = &self.shared.counters;
        if self.last_valid.elapsed() > self.config.stale_after && !c.stale.load(Ordering::Relaxed) {
            c.stale.store(true, Ordering::Relaxed);
            bump(&c.stale_periods);
            tracing::warn!(after = ?self.config.stale_after, "gyro stale: no valid message");
        }
    }

    fn take_bytes(&mut self, bytes: &[u8]) {
        let now = Instant::now();
        let time = Timestamp::from_nanos(
            u64::try_from(now.saturating_duration_since(self.epoch).as_nanos()).unwrap_or(u64::MAX),
        );
        let before = self.decoder.counters();
        let mut decoder = std::mem::take(&mut self.decoder);
        decoder.push(bytes, |frame| self.take_frame(frame, time));
        self.decoder = decoder;
        let after = self.decoder.counters();
        let c = &self.shared.counters;
        c.crc_errors
            .fetch_add(after.crc_errors - before.crc_errors, Ordering::Relaxed);
        c.bytes_discarded.fetch_add(
            after.bytes_discarded - before.bytes_discarded,
            Ordering::Relaxed,
        );
    }

    fn take_frame(&mut self, frame: GyroFrame, time: Timestamp) {
        let c = &self.shared.counters;
        bump(&c.frames);
        self.last_valid = Instant::now();
        c.stale.store(false, Ordering::Relaxed);
        let event = self.sequence.observe(frame.sequence);
        match event {
            SequenceEvent::Gap { missed } => {
                bump(&c.sequence_gaps);
                c.missed_frames
                    .fetch_add(u64::from(missed), Ordering::Relaxed);
            }
            SequenceEvent::Repeat { repeats } => {
                if repeats == self.config.frozen_frames {
                    bump(&c.frozen_events);
                    let reason = format!(
                        "gyro dead: sequence counter frozen at {} for {repeats} messages",
                        frame.sequence
                    );
                    tracing::error!(%reason);
                    self.shared.set_health(Health::Dead(reason));
                }
                // A repeated counter is never a fresh sample: the loop's gyro timeout then
                // runs from the last message that moved the counter.
                return;
            }
            SequenceEvent::First | SequenceEvent::Next => {}
        }
        if !matches!(event, SequenceEvent::Repeat { .. }) && c.dead.load(Ordering::Relaxed) {
            tracing::info!("gyro sequence counter moving again");
            self.shared.set_health(Health::Up);
        }
        if !frame.z_valid() {
            bump(&c.z_invalid);
            return;
        }
        let rate = f64::from(frame.rate_rad_s[2]);
        let dt = f64::from(event.steps()) / self.config.sample_rate_hz;
        self.heading_rad = wrap_angle(self.heading_rad + rate * dt);
        let sample = GyroSample {
            time,
            counter: u32::from(frame.sequence),
            rate_rad_s: rate,
            heading_rad: self.heading_rad,
        };
        self.shared.slot().newest = Some(sample);
    }
}
