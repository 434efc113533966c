//! The on-board program as its own process: `firmware-host fly` against the gyro twin and the
//! reel's Modbus RTU twin on pseudo-terminals, a ground station that sends ODOMETRY and answers
//! TIMESYNC over UDP, and a receiver of the valve channel (`onboard_rig`).
//!
//! Real time, real processes: these tests run in nextest's real-time group.

mod common;
mod onboard_rig;

use firmware_host::hw::valve_channel::{MessageKind, ValveMessage};
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use onboard_rig::{Rig, wait_exit};
use serde_json::Value;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// A Unix time `ahead_s` from now (negative: in the past), with this process's `Instant` of
/// the same moment.
fn unix_time_ahead(ahead_s: f64) -> (f64, Instant) {
    let now = Instant::now();
    let unix_now = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .expect("after 1970")
        .as_secs_f64();
    let at = if ahead_s >= 0.0 {
        now + Duration::from_secs_f64(ahead_s)
    } else {
        now - Duration::from_secs_f64(-ahead_s)
    };
    (unix_now + ahead_s, at)
}

fn topic_messages(bytes: &[u8], topic: &str) -> Vec<(u64, Value)> {
    let (messages, _complete) = flight_log::read_messages_lenient(bytes);
    messages
        .into_iter()
        .filter(|m| m.topic == topic)
        .map(|m| {
            (
                m.log_time,
                serde_json::from_slice(&m.data).expect("JSON record"),
            )
        })
        .collect()
}

#[test]
fn fly_flies_toggles_the_heartbeat_and_stops_on_sigterm_with_valves_closed_and_a_complete_log() {
    let rig = Rig::start();
    let mut child = rig.fly();
    let active_at = rig.wait_active(&mut child);
    std::thread::sleep(Duration::from_secs(3));

    // The heartbeat toggles once per cycle: alternating levels about 60 ms apart.
    let window: Vec<ValveMessage> = rig
        .valves
        .snapshot()
        .into_iter()
        .filter(|(at, m)| *at >= active_at && m.kind == MessageKind::Heartbeat)
        .map(|(_, m)| m)
        .collect();
    let mut beats = window.clone();
    beats.sort_by_key(|m| m.seq);
    assert!(beats.len() >= 45, "{} heartbeats in 3 s", beats.len());
    for pair in beats.windows(2) {
        assert_ne!(
            pair[0].heartbeat_level, pair[1].heartbeat_level,
            "two heartbeats with the same level in a row: {pair:?}"
        );
        let gap_ms = pair[1]
            .onboard
            .saturating_since(pair[0].onboard)
            .as_secs_f64()
            * 1e3;
        assert!(
            (40.0..=80.0).contains(&gap_ms),
            "heartbeats {gap_ms:.1} ms apart (one per 60 ms cycle)"
        );
    }

    // SIGTERM: every valve closed within one cycle, as the receiver records.
    let pid = Pid::from_raw(i32::try_from(child.id()).expect("pid"));
    let sent = Instant::now();
    kill(pid, Signal::SIGTERM).expect("SIGTERM");
    let status = wait_exit(&mut child, Duration::from_secs(5));
    let closed = rig
        .valves
        .snapshot()
        .into_iter()
        .find(|(at, m)| *at >= sent && m.kind == MessageKind::AllClosed);
    let (closed_at, closed_message) = closed.unwrap_or_else(|| {
        panic!(
            "no all-closed message after SIGTERM; messages after it: {:?}\nfly's log:\n{}",
            rig.valves
                .snapshot()
                .into_iter()
                .filter(|(at, _)| *at >= sent)
                .map(|(_, m)| m)
                .collect::<Vec<_>>(),
            rig.stderr()
        )
    });
    let within_ms = closed_at.saturating_duration_since(sent).as_secs_f64() * 1e3;
    eprintln!(
        "valves closed {within_ms:.2} ms after SIGTERM; {} heartbeats in 3 s",
        beats.len()
    );
    assert!(
        within_ms <= 60.0,
        "valves closed {within_ms:.1} ms after SIGTERM (one cycle is 60 ms)"
    );
    assert_eq!(
        status.code(),
        Some(0),
        "exit status; log:\n{}",
        rig.stderr()
    );
    let after: Vec<ValveMessage> = rig
        .valves
        .snapshot()
        .into_iter()
        .filter(|(_, m)| m.seq > closed_message.seq && m.kind == MessageKind::Edge)
        .map(|(_, m)| m)
        .collect();
    assert!(
        after.iter().all(|m| m.mask == 0),
        "a valve opened after the close: {after:?}"
    );

    // The log is complete: summary and index, every cycle, no seam error, Init -> Active.
    let bytes = std::fs::read(rig.mcap()).expect("read the MCAP");
    let summary = mcap::Summary::read(&bytes)
        .expect("summary reads")
        .expect("the log has a summary");
    assert!(!summary.chunk_indexes.is_empty(), "no chunk index");
    assert!(
        summary.attachment_indexes.len() >= 4,
        "the files flown with are attached"
    );
    let cycles = topic_messages(&bytes, "/onboard/cycle");
    assert!(cycles.len() > 50, "{} cycles logged", cycles.len());
    let last = &cycles.last().expect("a cycle").1;
    for seam in ["gyro", "feed", "valve", "reel"] {
        assert_eq!(
            last["seam_errors"][seam],
            Value::from(0),
            "seam `{seam}` errors; log:\n{}",
            rig.stderr()
        );
    }
    let overruns = cycles
        .iter()
        .filter(|(_, c)| c["overrun"] == Value::Bool(true))
        .count();
    assert_eq!(overruns, 0, "cycles flagged as overruns");
    let modes: Vec<&str> = cycles
        .iter()
        .filter_map(|(_, c)| c["mode"].as_str())
        .collect();
    assert_eq!(modes.first(), Some(&"Boot"));
    assert!(modes.contains(&"Running"), "never Running");
    let stop = topic_messages(&bytes, "/onboard/stop");
    assert_eq!(stop.len(), 1, "one stop record");
    assert!(
        stop[0].1.to_string().contains("SIGTERM"),
        "the reason is logged: {}",
        stop[0].1
    );
    let edges = topic_messages(&bytes, "/onboard/valve_edge");
    assert!(!edges.is_empty(), "valve edges are logged");
    // The reel's twin heard the program and was left braked.
    assert!(rig.reel.stats().answered > 100, "the reel was flown");
    let _ = &rig.station;
}

#[test]
fn after_kill_9_the_flight_log_reads_up_to_the_last_second() {
    let rig = Rig::start();
    let mut child = rig.fly();
    rig.wait_active(&mut child);
    std::thread::sleep(Duration::from_millis(2500));
    kill(
        Pid::from_raw(i32::try_from(child.id()).expect("pid")),
        Signal::SIGKILL,
    )
    .expect("SIGKILL");
    let status = wait_exit(&mut child, Duration::from_secs(5));
    assert_eq!(status.code(), None, "killed by a signal");
    // The newest message the program sent before it died: its on-board time is the kill's.
    std::thread::sleep(Duration::from_millis(50));
    let newest_onboard = rig
        .valves
        .snapshot()
        .iter()
        .map(|(_, m)| m.onboard)
        .max()
        .expect("messages");

    let bytes = std::fs::read(rig.mcap()).expect("read the MCAP");
    let (messages, complete) = flight_log::read_messages_lenient(&bytes);
    assert!(!complete, "a killed run has no summary");
    let last_cycle_ns = messages
        .iter()
        .filter(|m| m.topic == "/onboard/cycle")
        .map(|m| m.log_time)
        .max()
        .expect("cycles before the kill are readable");
    let behind_s = newest_onboard.as_nanos().saturating_sub(last_cycle_ns) as f64 * 1e-9;
    eprintln!("after kill -9 the log reads to {behind_s:.3} s before the newest on-board message");
    assert!(
        behind_s <= 1.0,
        "the readable log ends {behind_s:.2} s before the kill"
    );
}

#[test]
fn check_onboard_opens_every_device_of_the_rig_without_opening_a_valve() {
    let rig = Rig::start();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_firmware-host"))
        .args(["check-onboard", "--wait-ms", "5000"])
        .arg(&rig.onboard)
        .output()
        .expect("run check-onboard");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(0),
        "check-onboard failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for device in ["valves", "files", "log dir", "gyro", "reel", "ground link"] {
        assert!(
            stdout
                .lines()
                .any(|l| l.trim_start().starts_with("ok") && l.contains(device)),
            "`{device}` not reported ok:\n{stdout}"
        );
    }
    let opened: Vec<ValveMessage> = rig
        .valves
        .snapshot()
        .into_iter()
        .map(|(_, m)| m)
        .filter(|m| m.mask != 0)
        .collect();
    assert!(opened.is_empty(), "a valve opened: {opened:?}");
    assert!(
        rig.valves
            .snapshot()
            .iter()
            .any(|(_, m)| m.kind == MessageKind::AllClosed),
        "the valve lines were not driven closed"
    );
}

#[test]
fn sigint_ends_the_flight_as_sigterm_does() {
    let rig = Rig::start();
    let mut child = rig.fly();
    rig.wait_active(&mut child);
    std::thread::sleep(Duration::from_millis(500));
    let sent = Instant::now();
    kill(
        Pid::from_raw(i32::try_from(child.id()).expect("pid")),
        Signal::SIGINT,
    )
    .expect("SIGINT");
    let status = wait_exit(&mut child, Duration::from_secs(5));
    assert_eq!(status.code(), Some(0), "log:\n{}", rig.stderr());
    assert!(
        rig.valves
            .snapshot()
            .iter()
            .any(|(at, m)| *at >= sent && m.kind == MessageKind::AllClosed),
        "no all-closed message after SIGINT"
    );
    let bytes = std::fs::read(rig.mcap()).expect("read the MCAP");
    let stop = topic_messages(&bytes, "/onboard/stop");
    assert!(
        stop.first()
            .is_some_and(|(_, r)| r.to_string().contains("SIGINT")),
        "{stop:?}"
    );
    assert!(
        mcap::Summary::read(&bytes).ok().flatten().is_some(),
        "no summary"
    );
}

#[test]
fn start_at_starts_the_flight_at_that_instant_with_the_first_cycle_one_cycle_after_it() {
    let rig = Rig::start();
    let (start_unix_s, start) = unix_time_ahead(1.5);
    let mut child = rig.fly_with(&["--start-at", &format!("{start_unix_s:.6}")]);
    // The valves are requested low at once, long before the start.
    let (low_at, _) = rig
        .valves
        .wait_for(Duration::from_secs(1), |m| m.kind == MessageKind::AllClosed)
        .unwrap_or_else(|| panic!("valves not requested low at once; log:\n{}", rig.stderr()));
    assert!(
        low_at < start,
        "the valves were driven low only at the start"
    );
    rig.wait_active(&mut child);

    // The first cycle's heartbeat comes after its deadline, one cycle after the start.
    let (first_beat_at, first_beat) = rig
        .valves
        .snapshot()
        .into_iter()
        .filter(|(_, m)| m.kind == MessageKind::Heartbeat)
        .min_by_key(|(_, m)| m.seq)
        .expect("heartbeats");
    let after_start_s = first_beat_at
        .checked_duration_since(start)
        .map(|d| d.as_secs_f64())
        .unwrap_or_else(|| -start.duration_since(first_beat_at).as_secs_f64());
    eprintln!(
        "first heartbeat {:.1} ms after the start instant, stamped {:.1} ms",
        after_start_s * 1e3,
        first_beat.onboard.as_secs_f64() * 1e3
    );
    // Both clocks are CLOCK_MONOTONIC; 1 ms covers the wall-clock read beside each.
    assert!(
        after_start_s >= 0.059,
        "the first heartbeat came {:.1} ms after the start instant (a cycle is 60 ms)",
        after_start_s * 1e3
    );
    assert!(first_beat.onboard.as_secs_f64() >= 0.06);

    kill(
        Pid::from_raw(i32::try_from(child.id()).expect("pid")),
        Signal::SIGTERM,
    )
    .expect("SIGTERM");
    let status = wait_exit(&mut child, Duration::from_secs(5));
    assert_eq!(status.code(), Some(0), "log:\n{}", rig.stderr());
    assert!(
        rig.stderr()
            .contains("the flight starts at the given instant"),
        "the start is logged:\n{}",
        rig.stderr()
    );

    let bytes = std::fs::read(rig.mcap()).expect("read the MCAP");
    let cycles = topic_messages(&bytes, "/onboard/cycle");
    let (stamp, first) = cycles.first().expect("cycles");
    assert_eq!(first["cycle"], Value::from(1), "first record: {first}");
    let time_s = first["time_s"].as_f64().expect("time_s");
    assert!((time_s - 0.06).abs() < 1e-9, "first cycle at {time_s} s");
    assert!(
        stamp.abs_diff(60_000_000) <= 1,
        "stamped {stamp} ns, not the cycle time"
    );
    for (_, c) in &cycles {
        let late = c["wake_late_us"]
            .as_f64()
            .expect("wake_late_us in every record");
        assert!(late.is_finite() && late >= 0.0, "wake_late_us {late}");
    }
}

#[test]
fn a_start_at_in_the_past_is_refused_naming_the_flag() {
    let rig = Rig::start();
    let (past, _) = unix_time_ahead(-10.0);
    let mut child = rig.fly_with(&["--start-at", &format!("{past:.3}")]);
    let status = wait_exit(&mut child, Duration::from_secs(10));
    let log = rig.stderr();
    assert_eq!(status.code(), Some(1), "exit status; log:\n{log}");
    assert!(
        log.lines()
            .any(|l| l.starts_with("error:") && l.contains("--start-at")),
        "the error names the flag:\n{log}"
    );
    let (ahead, _) = unix_time_ahead(7200.0);
    let mut child = rig.fly_with(&["--start-at", &format!("{ahead:.3}")]);
    let status = wait_exit(&mut child, Duration::from_secs(10));
    assert_eq!(
        status.code(),
        Some(1),
        "two hours ahead; log:\n{}",
        rig.stderr()
    );
    assert!(
        rig.valves.snapshot().iter().all(|(_, m)| m.mask == 0),
        "a valve opened"
    );
}

#[test]
fn sigterm_while_waiting_for_the_start_ends_the_run_with_the_valves_closed_and_the_log_finished() {
    let rig = Rig::start();
    let (start_unix_s, _) = unix_time_ahead(30.0);
    let mut child = rig.fly_with(&["--start-at", &format!("{start_unix_s:.6}")]);
    rig.valves
        .wait_for(Duration::from_secs(5), |m| m.kind == MessageKind::AllClosed)
        .unwrap_or_else(|| panic!("valves not requested low; log:\n{}", rig.stderr()));
    // Past start-up, into the wait.
    let started = Instant::now();
    while !rig.stderr().contains("flying") {
        assert!(
            started.elapsed() < Duration::from_secs(10),
            "never reached the loop; log:\n{}",
            rig.stderr()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(300));
    let sent = Instant::now();
    kill(
        Pid::from_raw(i32::try_from(child.id()).expect("pid")),
        Signal::SIGTERM,
    )
    .expect("SIGTERM");
    let status = wait_exit(&mut child, Duration::from_secs(5));
    let took_s = sent.elapsed().as_secs_f64();
    assert_eq!(status.code(), Some(0), "log:\n{}", rig.stderr());
    assert!(took_s < 3.0, "exit {took_s:.2} s after SIGTERM");
    assert!(
        rig.valves
            .snapshot()
            .iter()
            .any(|(at, m)| *at >= sent && m.kind == MessageKind::AllClosed),
        "no all-closed message after SIGTERM"
    );
    assert!(
        rig.valves.snapshot().iter().all(|(_, m)| m.mask == 0),
        "a valve opened"
    );
    let bytes = std::fs::read(rig.mcap()).expect("read the MCAP");
    assert!(
        mcap::Summary::read(&bytes).ok().flatten().is_some(),
        "no summary"
    );
    assert!(
        topic_messages(&bytes, "/onboard/cycle").is_empty(),
        "a cycle ran before the start"
    );
    let stop = topic_messages(&bytes, "/onboard/stop");
    assert!(
        stop.first()
            .is_some_and(|(_, r)| r.to_string().contains("SIGTERM")),
        "{stop:?}"
    );
}

#[test]
fn a_signing_key_readable_by_others_is_refused_at_start_with_the_valves_low() {
    use std::os::unix::fs::PermissionsExt;
    let rig = Rig::start();
    let key = rig.onboard.with_file_name("link.key");
    std::fs::write(&key, format!("{}\n", "ab".repeat(32))).expect("write the key");
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o644)).expect("chmod");
    let mut text = std::fs::read_to_string(&rig.onboard).expect("read the on-board file");
    text.push_str(&format!(
        "[ground_link.signing]\nkey_file = \"{}\"\nlink_id = 1\n",
        key.display()
    ));
    std::fs::write(&rig.onboard, text).expect("write the on-board file");
    let mut child = rig.fly();
    let status = wait_exit(&mut child, Duration::from_secs(10));
    let log = rig.stderr();
    assert_eq!(status.code(), Some(1), "exit status; log:\n{log}");
    assert!(
        log.lines()
            .any(|l| l.starts_with("error:") && l.contains("0644") && l.contains("link.key")),
        "the error names the key file and its mode:\n{log}"
    );
    assert!(
        rig.valves.snapshot().iter().all(|(_, m)| m.mask == 0),
        "a valve opened"
    );
}
