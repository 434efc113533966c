//! The on-board logger thread: records pushed from other threads land on their topics, the
//! finished file has its summary and index, the counts match; a full queue drops and counts
//! rather than blocking; a file that is never finished reads up to the last flush.

use firmware_host::hw::pwm::{EdgeObserver, ExecutedEdge};
use firmware_host::{
    CycleTelemetry, EventKind, EventLevel, FlightSoftware, FswEvent, LogSender, LoggerConfig,
    OnboardLogger, ReferenceTrajectory,
};
use rig_api::Timestamp;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

mod common;

/// A real cycle record and event, from a flight software that ran one cycle.
fn samples() -> (CycleTelemetry, FswEvent) {
    let mut fsw = FlightSoftware::new(
        &common::rig(),
        &common::gains(),
        1,
        ReferenceTrajectory::hold(2.5, 1.5, 0.0),
    )
    .expect("builds");
    let t = fsw.run_cycle(3, Timestamp(180_000_000), false).clone();
    fsw.record_event(
        EventKind::Message {
            level: EventLevel::Info,
        },
        "sample",
    );
    let mut event = None;
    fsw.drain_events(|e| event = Some(*e));
    (t, event.expect("one event"))
}

fn edge(k: u64) -> ExecutedEdge {
    ExecutedEdge {
        at: Timestamp(k * 1_000_000 + 150_000),
        scheduled: Timestamp(k * 1_000_000),
        lateness_ns: 150_000,
        valve: (k % 8) as u8,
        open: k % 2 == 0,
        cycle: k / 60,
        forced_by: None,
    }
}

fn config(path: &Path, queue_capacity: usize) -> LoggerConfig {
    let mut polls = 0u64;
    LoggerConfig {
        path: path.to_path_buf(),
        queue_capacity,
        flush_interval: Duration::from_millis(50),
        attachments: vec![
            ("rig.toml".into(), b"[floor]\n".to_vec()),
            ("onboard.toml".into(), b"simulator = 1\n".to_vec()),
        ],
        metadata: BTreeMap::from([("simulator".into(), "1".into())]),
        status_sources: vec![(
            "pwm".into(),
            Box::new(move || {
                polls += 1;
                serde_json::json!({ "polls": polls })
            }),
        )],
    }
}

fn topic_counts(bytes: &[u8]) -> BTreeMap<String, usize> {
    let mut counts = BTreeMap::new();
    for m in mcap::MessageStream::new(bytes).expect("stream") {
        let m = m.expect("a finished file streams cleanly");
        *counts.entry(m.channel.topic.clone()).or_insert(0) += 1;
    }
    counts
}

#[test]
fn records_from_other_threads_are_all_written_and_the_file_is_finished() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("onboard.mcap");
    let (logger, sender) = OnboardLogger::start(config(&path, 4096)).expect("starts");
    let (cycle, event) = samples();
    let control = {
        let sender = sender.clone();
        std::thread::spawn(move || {
            for k in 0..500u64 {
                let mut t = cycle.clone();
                t.cycle = k;
                t.time_s = k as f64 * 0.06;
                sender.cycle(&t);
                if k % 10 == 0 {
                    sender.event(&FswEvent { cycle: k, ..event });
                }
                if k % 100 == 0 {
                    std::thread::sleep(Duration::from_millis(20));
                }
            }
        })
    };
    let pwm = {
        let mut observer: Box<dyn EdgeObserver> = Box::new(sender.clone());
        std::thread::spawn(move || {
            for k in 0..800u64 {
                observer.on_edge(&edge(k));
            }
        })
    };
    control.join().expect("control thread");
    pwm.join().expect("pwm thread");
    let report = logger.finish("end of test").expect("finishes");
    assert_eq!(report.dropped, 0, "{report:?}");
    assert_eq!((report.cycles, report.events, report.edges), (500, 50, 800));
    assert!(report.statuses >= 1, "status polled: {report:?}");
    assert_eq!(sender.dropped(), 0);

    let bytes = std::fs::read(&path).expect("read");
    let summary = mcap::Summary::read(&bytes)
        .expect("summary reads")
        .expect("the finished file has a summary");
    assert!(!summary.chunk_indexes.is_empty(), "the file is indexed");
    assert_eq!(summary.attachment_indexes.len(), 2);
    let stats = summary.stats.expect("statistics");
    let counts = topic_counts(&bytes);
    assert_eq!(counts["/onboard/cycle"], 500);
    assert_eq!(counts["/onboard/event"], 50);
    assert_eq!(counts["/onboard/valve_edge"], 800);
    assert_eq!(counts["/onboard/stop"], 1);
    assert_eq!(counts["/status/pwm"] as u64, report.statuses);
    assert_eq!(
        stats.message_count,
        counts.values().sum::<usize>() as u64,
        "{counts:?}"
    );

    // The stop record says why and what was dropped; an edge carries its lateness.
    let mut stop = None;
    let mut first_edge = None;
    for m in mcap::MessageStream::new(&bytes).expect("stream") {
        let m = m.expect("message");
        let v: serde_json::Value = serde_json::from_slice(&m.data).expect("json");
        match m.channel.topic.as_str() {
            "/onboard/stop" => stop = Some(v),
            "/onboard/valve_edge" if first_edge.is_none() => first_edge = Some(v),
            _ => {}
        }
    }
    let stop = stop.expect("stop record");
    assert_eq!(stop["reason"], "end of test");
    assert_eq!(stop["dropped"], 0);
    assert_eq!(stop["cycles"], 500);
    assert_eq!(first_edge.expect("edge")["lateness_ns"], 150_000);
}

#[test]
fn a_full_queue_drops_and_counts_without_blocking() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("tiny.mcap");
    let (logger, sender) = OnboardLogger::start(config(&path, 4)).expect("starts");
    let (cycle, event) = samples();
    // Far faster than a 2 ms poll drains four slots.
    let started = Instant::now();
    for _ in 0..2000 {
        sender.cycle(&cycle);
        sender.event(&event);
        sender.edge(&edge(1));
    }
    let pushing = started.elapsed();
    assert!(
        pushing < Duration::from_millis(500),
        "6000 pushes took {pushing:?}"
    );
    let dropped = sender.dropped();
    assert!(dropped > 0, "a four-slot queue overflowed");
    let report = logger.finish("overfilled").expect("finishes");
    assert_eq!(
        report.cycles + report.events + report.edges + report.dropped,
        6000,
        "every record written or counted: {report:?}"
    );
    assert_eq!(report.dropped, dropped);
    assert_eq!(
        report.dropped_by_kind.cycles + report.cycles,
        2000,
        "{report:?}"
    );
    let bytes = std::fs::read(&path).expect("read");
    let (messages, complete) = flight_log::read_messages_lenient(&bytes);
    assert!(complete);
    let stop = messages
        .iter()
        .find(|m| m.topic == "/onboard/stop")
        .expect("stop");
    let v: serde_json::Value = serde_json::from_slice(&stop.data).expect("json");
    assert_eq!(v["dropped"], dropped);
}

#[test]
fn an_unfinished_log_reads_up_to_the_last_flush() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("crashed.mcap");
    let (logger, sender): (OnboardLogger, LogSender) =
        OnboardLogger::start(config(&path, 1024)).expect("starts");
    let (cycle, _) = samples();
    for k in 0..100u64 {
        let mut t = cycle.clone();
        t.cycle = k;
        t.time_s = k as f64 * 0.06;
        sender.cycle(&t);
    }
    // Two flush intervals: the records are on disk now.
    std::thread::sleep(Duration::from_millis(150));
    // Read the bytes before anything finishes the file, as after `kill -9`.
    let bytes = std::fs::read(&path).expect("read");
    let (messages, complete) = flight_log::read_messages_lenient(&bytes);
    assert!(!complete, "no footer yet");
    let cycles = messages
        .iter()
        .filter(|m| m.topic == "/onboard/cycle")
        .count();
    assert_eq!(cycles, 100);
    assert!(messages.iter().any(|m| m.topic == "/status/pwm"));
    drop(logger);
}

#[test]
fn a_flush_interval_over_a_second_is_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut c = config(&dir.path().join("x.mcap"), 16);
    c.flush_interval = Duration::from_secs(2);
    assert!(OnboardLogger::start(c).is_err());
    let mut c = config(&dir.path().join("y.mcap"), 0);
    c.flush_interval = Duration::from_millis(100);
    assert!(OnboardLogger::start(c).is_err());
}
