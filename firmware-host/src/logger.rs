//! The on-board logger: a thread that writes the flight log, fed by a bounded lock-free queue.
//!
//! The control and PWM threads push cycle records, events and executed valve edges through a
//! [`LogSender`]: every push is one lock-free `ArrayQueue` push of a fixed-size record, so it
//! never blocks, never allocates and never waits for the disk; when the queue is full the
//! record is dropped and counted. The logger thread polls the queue every few milliseconds
//! (the producers never signal through a lock), writes each record as JSON on its topic, logs
//! each event with [`log_event`], polls the status sources and, at least once per flush
//! interval, ends the MCAP chunk and flushes the file, so that after `kill -9` the file reads
//! up to the last flush. [`OnboardLogger::finish`] drains the queue, writes `/onboard/stop`
//! and finishes the file with its summary and index. `docs/onboard-log.md` describes the file.

use crate::events::{FswEvent, log_event};
use crate::hw::pwm::{EdgeObserver, ExecutedEdge};
use crate::telemetry::CycleTelemetry;
use crossbeam_queue::ArrayQueue;
use flight_log::{FlightLog, LogError, Topic};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How often the logger thread looks at the queue when it found it empty.
const POLL: Duration = Duration::from_millis(2);
/// The longest allowed flush interval: after `kill -9` the log reads up to the last second.
pub const MAX_FLUSH_INTERVAL: Duration = Duration::from_secs(1);

/// A status source: polled once per flush interval on the logger thread.
pub type StatusSource = Box<dyn FnMut() -> serde_json::Value + Send>;

/// What the logger writes and how.
pub struct LoggerConfig {
    /// The MCAP file to create.
    pub path: PathBuf,
    /// Records the queue holds (cycles, events and edges together); more are dropped.
    pub queue_capacity: usize,
    /// End the chunk and flush the file at least this often; at most one second.
    pub flush_interval: Duration,
    /// Files attached verbatim: (name, bytes), e.g. the rig, gains and on-board files.
    pub attachments: Vec<(String, Vec<u8>)>,
    /// Written as the metadata record `onboard`.
    pub metadata: BTreeMap<String, String>,
    /// (name, poll): each is polled once per flush interval and written on `/status/<name>`.
    pub status_sources: Vec<(String, StatusSource)>,
}

impl std::fmt::Debug for LoggerConfig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let attachments: Vec<_> = self.attachments.iter().map(|(n, _)| n).collect();
        let sources: Vec<_> = self.status_sources.iter().map(|(n, _)| n).collect();
        f.debug_struct("LoggerConfig")
            .field("path", &self.path)
            .field("queue_capacity", &self.queue_capacity)
            .field("flush_interval", &self.flush_interval)
            .field("attachments", &attachments)
            .field("metadata", &self.metadata)
            .field("status_sources", &sources)
            .finish()
    }
}

/// Why the logger failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LoggerError {
    /// The configuration is unusable.
    #[error("logger configuration: {0}")]
    Config(&'static str),
    /// Creating or writing the flight log failed.
    #[error("flight log: {0}")]
    Log(#[from] LogError),
    /// The logger thread could not be started.
    #[error("cannot start the logger thread: {0}")]
    Spawn(std::io::Error),
    /// The logger thread panicked.
    #[error("the logger thread panicked")]
    Panicked,
}

/// One queued record.
#[derive(Debug)]
#[allow(clippy::large_enum_variant)] // fixed-size slots are the point: no boxing, no allocation
enum Record {
    Cycle(CycleTelemetry),
    Event(FswEvent),
    Edge(ExecutedEdge),
}

#[derive(Debug)]
struct Shared {
    queue: ArrayQueue<Record>,
    dropped_cycles: AtomicU64,
    dropped_events: AtomicU64,
    dropped_edges: AtomicU64,
    stop: AtomicBool,
}

impl Shared {
    fn push(&self, record: Record, dropped: &AtomicU64) {
        if self.stop.load(Ordering::Relaxed) || self.queue.push(record).is_err() {
            dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn dropped(&self) -> DropCounts {
        DropCounts {
            cycles: self.dropped_cycles.load(Ordering::Relaxed),
            events: self.dropped_events.load(Ordering::Relaxed),
            edges: self.dropped_edges.load(Ordering::Relaxed),
        }
    }
}

/// The producers' end of the queue: clone it for each thread.
#[derive(Clone, Debug)]
pub struct LogSender {
    shared: Arc<Shared>,
}

impl LogSender {
    /// Queue a cycle record (a copy: no allocation).
    pub fn cycle(&self, t: &CycleTelemetry) {
        self.shared
            .push(Record::Cycle(t.clone()), &self.shared.dropped_cycles);
    }

    /// Queue an event.
    pub fn event(&self, e: &FswEvent) {
        self.shared
            .push(Record::Event(*e), &self.shared.dropped_events);
    }

    /// Queue an executed valve edge.
    pub fn edge(&self, e: &ExecutedEdge) {
        self.shared
            .push(Record::Edge(*e), &self.shared.dropped_edges);
    }

    /// Records dropped so far because the queue was full (or the logger had finished).
    pub fn dropped(&self) -> u64 {
        self.shared.dropped().total()
    }
}

impl EdgeObserver for LogSender {
    fn on_edge(&mut self, edge: &ExecutedEdge) {
        self.edge(edge);
    }
}

/// Records dropped, by kind.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct DropCounts {
    /// Cycle records.
    pub cycles: u64,
    /// Events.
    pub events: u64,
    /// Valve edges.
    pub edges: u64,
}

impl DropCounts {
    /// All of them.
    pub fn total(&self) -> u64 {
        self.cycles
            .saturating_add(self.events)
            .saturating_add(self.edges)
    }
}

/// What the logger wrote.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct LogReport {
    /// The file.
    pub path: PathBuf,
    /// Cycle records written.
    pub cycles: u64,
    /// Events written.
    pub events: u64,
    /// Valve edges written.
    pub edges: u64,
    /// Records dropped (all kinds).
    pub dropped: u64,
    /// Records dropped, by kind.
    pub dropped_by_kind: DropCounts,
    /// Status records written.
    pub statuses: u64,
    /// Chunk ends and file flushes done while running.
    pub flushes: u64,
}

/// The `/onboard/stop` record.
#[derive(Serialize)]
struct StopRecord<'a> {
    reason: &'a str,
    cycles: u64,
    events: u64,
    edges: u64,
    dropped: u64,
    dropped_by_kind: DropCounts,
}

/// Counts of what the thread wrote.
#[derive(Clone, Copy, Debug, Default)]
struct Written {
    cycles: u64,
    events: u64,
    edges: u64,
    statuses: u64,
    flushes: u64,
    /// The newest run time seen, ns: the stamp of status and stop records.
    latest_ns: u64,
}

struct Topics {
    cycle: Topic,
    event: Topic,
    edge: Topic,
    stop: Topic,
    status: Vec<Topic>,
}

/// The logger thread's state, handed back to `finish`.
struct Writer {
    log: FlightLog,
    topics: Topics,
    written: Written,
}

/// The running logger; owns the thread.
pub struct OnboardLogger {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<Result<Writer, LoggerError>>>,
    path: PathBuf,
}

impl std::fmt::Debug for OnboardLogger {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnboardLogger")
            .field("path", &self.path)
            .field("queued", &self.shared.queue.len())
            .field("dropped", &self.shared.dropped())
            .finish_non_exhaustive()
    }
}

const OBJECT: &str = r#"{"type":"object"}"#;

impl OnboardLogger {
    /// Create the file (attachments and metadata first), register the topics and start the
    /// thread.
    pub fn start(config: LoggerConfig) -> Result<(OnboardLogger, LogSender), LoggerError> {
        if config.queue_capacity == 0 {
            return Err(LoggerError::Config("queue_capacity must be at least 1"));
        }
        if config.flush_interval.is_zero() || config.flush_interval > MAX_FLUSH_INTERVAL {
            return Err(LoggerError::Config(
                "flush_interval must be more than 0 and at most 1 s",
            ));
        }
        let mut log = FlightLog::create(&config.path)?;
        for (name, data) in &config.attachments {
            log.attach(name, media_type(name), data)?;
        }
        if !config.metadata.is_empty() {
            log.metadata("onboard", config.metadata.clone())?;
        }
        let mut status = Vec::with_capacity(config.status_sources.len());
        for (name, _) in &config.status_sources {
            status.push(log.topic(&format!("/status/{name}"), name, OBJECT)?);
        }
        let topics = Topics {
            cycle: log.topic("/onboard/cycle", "CycleTelemetry", OBJECT)?,
            event: log.topic("/onboard/event", "FswEvent", OBJECT)?,
            edge: log.topic("/onboard/valve_edge", "ExecutedEdge", OBJECT)?,
            stop: log.topic("/onboard/stop", "Stop", OBJECT)?,
            status,
        };
        let shared = Arc::new(Shared {
            queue: ArrayQueue::new(config.queue_capacity),
            dropped_cycles: AtomicU64::new(0),
            dropped_events: AtomicU64::new(0),
            dropped_edges: AtomicU64::new(0),
            stop: AtomicBool::new(false),
        });
        let worker = Arc::clone(&shared);
        let writer = Writer {
            log,
            topics,
            written: Written::default(),
        };
        let sources = config.status_sources;
        let interval = config.flush_interval;
        let thread = std::thread::Builder::new()
            .name("onboard-log".into())
            .spawn(move || {
                // Compressing and writing is no real-time work: when started from the
                // SCHED_FIFO control thread, leave its priority so it cannot hold a cycle up.
                if let Err(e) = crate::hw::realtime::set_thread_normal() {
                    tracing::warn!(%e, "the flight logger could not leave SCHED_FIFO");
                }
                run(writer, &worker, sources, interval)
            })
            .map_err(LoggerError::Spawn)?;
        let logger = OnboardLogger {
            shared: Arc::clone(&shared),
            thread: Some(thread),
            path: config.path,
        };
        Ok((logger, LogSender { shared }))
    }

    /// The MCAP file being written.
    pub fn path(&self) -> &std::path::Path {
        &self.path
    }

    /// Records dropped so far.
    pub fn dropped(&self) -> u64 {
        self.shared.dropped().total()
    }

    /// Stop taking records, drain the queue, write `/onboard/stop` with `reason` and the drop
    /// counts, and finish the file (summary and index). Records pushed afterwards are counted
    /// as dropped.
    pub fn finish(mut self, reason: &str) -> Result<LogReport, LoggerError> {
        self.shared.stop.store(true, Ordering::SeqCst);
        let thread = self.thread.take().ok_or(LoggerError::Panicked)?;
        let mut writer = thread.join().map_err(|_| LoggerError::Panicked)??;
        // The thread drained everything queued before the stop flag; pushes racing with the
        // flag may still have landed.
        while let Some(record) = self.shared.queue.pop() {
            writer.write(record)?;
        }
        let dropped = self.shared.dropped();
        let w = writer.written;
        writer.log.write(
            writer.topics.stop,
            w.latest_ns,
            &StopRecord {
                reason,
                cycles: w.cycles,
                events: w.events,
                edges: w.edges,
                dropped: dropped.total(),
                dropped_by_kind: dropped,
            },
        )?;
        writer.log.finish()?;
        Ok(LogReport {
            path: self.path.clone(),
            cycles: w.cycles,
            events: w.events,
            edges: w.edges,
            dropped: dropped.total(),
            dropped_by_kind: dropped,
            statuses: w.statuses,
            flushes: w.flushes,
        })
    }
}

impl Drop for OnboardLogger {
    fn drop(&mut self) {
        // Not finished: stop the thread; the file keeps what was flushed, as after a crash.
        self.shared.stop.store(true, Ordering::SeqCst);
        if let Some(thread) = self.thread.take() {
            if thread.join().is_err() {
                tracing::error!("the logger thread panicked");
            }
        }
    }
}

fn media_type(name: &str) -> &'static str {
    match name.rsplit_once('.').map(|(_, ext)| ext) {
        Some("toml") => "application/toml",
        Some("json") => "application/json",
        Some("csv") => "text/csv",
        Some("txt") | Some("log") => "text/plain",
        _ => "application/octet-stream",
    }
}

impl Writer {
    fn write(&mut self, record: Record) -> Result<(), LoggerError> {
        let w = &mut self.written;
        match record {
            Record::Cycle(t) => {
                let ns = secs_to_ns(t.time_s);
                w.latest_ns = w.latest_ns.max(ns);
                self.log.write(self.topics.cycle, ns, &t)?;
                w.cycles += 1;
            }
            Record::Event(e) => {
                log_event(&e);
                let ns = e.time.as_nanos();
                w.latest_ns = w.latest_ns.max(ns);
                self.log.write(self.topics.event, ns, &e)?;
                w.events += 1;
            }
            Record::Edge(e) => {
                let ns = e.at.as_nanos();
                w.latest_ns = w.latest_ns.max(ns);
                self.log.write(self.topics.edge, ns, &e)?;
                w.edges += 1;
            }
        }
        Ok(())
    }
}

fn secs_to_ns(t_s: f64) -> u64 {
    if t_s.is_finite() && t_s > 0.0 {
        (t_s * 1e9).round() as u64
    } else {
        0
    }
}

fn run(
    mut writer: Writer,
    shared: &Shared,
    mut sources: Vec<(String, StatusSource)>,
    interval: Duration,
) -> Result<Writer, LoggerError> {
    let mut next_flush = Instant::now() + interval;
    loop {
        // Read the flag before draining: whatever was pushed before it was set is written.
        let stopping = shared.stop.load(Ordering::SeqCst);
        let mut popped = 0usize;
        while let Some(record) = shared.queue.pop() {
            writer.write(record)?;
            popped += 1;
            if Instant::now() >= next_flush {
                break;
            }
        }
        if Instant::now() >= next_flush {
            for ((_, poll), topic) in sources.iter_mut().zip(&writer.topics.status) {
                let value = poll();
                writer.log.write(*topic, writer.written.latest_ns, &value)?;
                writer.written.statuses += 1;
            }
            writer.log.flush()?;
            writer.written.flushes += 1;
            next_flush = Instant::now() + interval;
        }
        if stopping && shared.queue.is_empty() {
            return Ok(writer);
        }
        if popped == 0 {
            std::thread::sleep(POLL);
        }
    }
}
