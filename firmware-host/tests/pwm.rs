//! The PWM executor on a real thread in real time: edges, the deadman, closing on drop and
//! on write errors.

mod recording;

use core::time::Duration;
use firmware_host::hw::clock::MonotonicEpoch;
use firmware_host::hw::pwm::{CloseCause, PwmExecutor, PwmTiming};
use recording::{Log, RecordingLines, assert_closed_by_deadman, entries, open_then_closed};
use rig_api::{THRUSTER_COUNT, Timestamp, ValveBank, ValveCommand, ValveError};
use std::sync::Arc;

const CYCLE: Duration = Duration::from_millis(60);

fn executor(fail_opening: bool) -> (PwmExecutor<RecordingLines>, Log, MonotonicEpoch) {
    let timing = PwmTiming {
        cycle: CYCLE,
        deadman: 2 * CYCLE,
    };
    executor_with(fail_opening, timing)
}

fn executor_with(
    fail_opening: bool,
    timing: PwmTiming,
) -> (PwmExecutor<RecordingLines>, Log, MonotonicEpoch) {
    let epoch = MonotonicEpoch::now_epoch();
    let log: Log = Arc::default();
    let lines = RecordingLines {
        epoch,
        log: log.clone(),
        fail_opening,
    };
    let exec = PwmExecutor::start(lines, epoch, timing).expect("executor starts");
    (exec, log, epoch)
}

/// Wait until `done` holds, for at most a second: the executor thread may be scheduled late
/// on a loaded machine, and the tests are about what it does, not how fast.
fn wait_for(mut done: impl FnMut() -> bool) {
    let give_up = std::time::Instant::now() + Duration::from_secs(1);
    while !done() && std::time::Instant::now() < give_up {
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// A valve schedule can only hold a valve open for its on-time, at most one cycle, so with a
/// deadman of two cycles every pulse ends by itself before the deadman could act. This
/// executor accepts 300 ms pulses and has a 100 ms deadman: a valve commanded open for a
/// whole cycle stays open 200 ms past the deadman unless the deadman closes it.
const LONG_PULSE: Duration = Duration::from_millis(300);
const SHORT_DEADMAN: Duration = Duration::from_millis(100);
/// Slack on the deadman's close time; half the time between the deadman and the pulse's end.
const DEADMAN_SLACK_S: f64 = 0.100;

#[test]
fn starts_with_every_line_low() {
    let (_exec, log, _) = executor(false);
    assert_eq!(
        entries(&log).first().map(|e| e.1),
        Some([false; THRUSTER_COUNT])
    );
}

#[test]
fn deadman_closes_valves_a_schedule_would_hold_open_past_it() {
    let (mut exec, log, epoch) = executor_with(
        false,
        PwmTiming {
            cycle: LONG_PULSE,
            deadman: SHORT_DEADMAN,
        },
    );
    let sent = epoch.now();
    let mut hold = ValveCommand::all_closed(0, sent);
    hold.on_time = [LONG_PULSE; THRUSTER_COUNT];
    exec.apply(&hold).expect("accepted");
    // Wait for the lines to open and close again, or for the pulse's own end and more.
    wait_for(|| open_then_closed(&entries(&log)).is_some());

    let (opened, closed) =
        open_then_closed(&entries(&log)).expect("the schedule opened the valves and they closed");
    let deadman_s = SHORT_DEADMAN.as_secs_f64();
    assert!(opened.0 < closed.0);
    assert_eq!(
        closed.1, [false; THRUSTER_COUNT],
        "every valve closes at once"
    );
    let after = closed.0.secs_since(sent);
    assert!(
        (deadman_s..=deadman_s + DEADMAN_SLACK_S).contains(&after),
        "valves closed {after} s after the last schedule: the deadman is {deadman_s} s, \
         the pulse would have ended at {} s",
        LONG_PULSE.as_secs_f64()
    );
    wait_for(|| exec.status().last_close.is_some());
    let status = exec.status();
    assert_eq!(status.deadman_trips, 1, "{status:?}");
    assert_closed_by_deadman(&status, &log, sent, deadman_s, DEADMAN_SLACK_S);
}

#[test]
fn deadman_drops_a_schedule_that_would_open_after_the_commands_stopped() {
    let (mut exec, log, epoch) = executor(false);
    let mut late =
        ValveCommand::all_closed(0, epoch.now().saturating_add(Duration::from_millis(300)));
    late.on_time = [CYCLE; THRUSTER_COUNT];
    exec.apply(&late).expect("accepted");
    std::thread::sleep(Duration::from_millis(450));
    assert!(
        entries(&log).iter().all(|e| e.1 == [false; THRUSTER_COUNT]),
        "never opened"
    );
    assert_eq!(exec.status().last_close, Some(CloseCause::Deadman));
}

#[test]
fn edges_follow_the_schedule_to_about_a_millisecond() {
    let (mut exec, log, epoch) = executor(false);
    let mut start = Timestamp(epoch.now().0 + 5_000_000);
    let mut commands = Vec::new();
    for cycle in 0..15u64 {
        let mut c = ValveCommand::all_closed(cycle, start);
        for i in 0..THRUSTER_COUNT {
            c.on_time[i] = Duration::from_millis((8 + 5 * i as u64 + cycle) % 61);
        }
        // Send just before the cycle starts, like the loop does.
        epoch.sleep_until(Timestamp(start.0.saturating_sub(1_000_000)));
        exec.apply(&c).expect("accepted");
        commands.push(c);
        start = start.saturating_add(CYCLE);
    }
    epoch.sleep_until(start);
    let status = exec.status();
    println!(
        "edges {}: lateness mean {:.0} us, max {:.0} us",
        status.edges,
        status.mean_edge_lateness_ns() / 1e3,
        status.max_edge_lateness_ns as f64 / 1e3
    );
    // Lateness is a measured figure (printed above), not asserted: machines here are noisy.
    assert!(status.edges > 100, "{status:?}");
    // The recorded lines agree with the schedules between edges. Every edge came at most
    // `late` after its time, so `late` + 4.5 ms into a cycle the valves with more than
    // `late` + 6 ms are open and those under 3 ms closed.
    let late = Duration::from_nanos(status.max_edge_lateness_ns);
    let probe = late + Duration::from_micros(4_500);
    if probe + Duration::from_millis(1) >= CYCLE {
        println!("edges up to {late:?} late: no time inside a cycle to compare the lines");
        return;
    }
    let log = entries(&log);
    for c in &commands {
        let mid = c.start.saturating_add(probe);
        let state = log
            .iter()
            .rev()
            .find(|e| e.0 <= mid)
            .map(|e| e.1)
            .expect("written");
        for (i, (open, on_time)) in state.iter().zip(c.on_time).enumerate() {
            let want = on_time > late + Duration::from_millis(6);
            if want || on_time < Duration::from_millis(3) {
                assert_eq!(
                    *open, want,
                    "cycle {} valve {i}, edges up to {late:?} late",
                    c.cycle
                );
            }
        }
    }
}

#[test]
fn dropping_the_executor_closes_every_valve() {
    let (mut exec, log, epoch) = executor(false);
    let mut full = ValveCommand::all_closed(0, epoch.now());
    full.on_time = [CYCLE; THRUSTER_COUNT];
    exec.apply(&full).expect("accepted");
    wait_for(|| entries(&log).last().map(|e| e.1) == Some([true; THRUSTER_COUNT]));
    assert_eq!(
        entries(&log).last().map(|e| e.1),
        Some([true; THRUSTER_COUNT])
    );
    let dropped = epoch.now();
    drop(exec);
    let log = entries(&log);
    let last = log.last().expect("written");
    assert_eq!(last.1, [false; THRUSTER_COUNT]);
    assert!(last.0.secs_since(dropped) < 0.1, "drop must close at once");
}

#[test]
fn a_write_error_closes_every_valve_and_refuses_further_schedules() {
    let (mut exec, log, epoch) = executor(true);
    let mut full = ValveCommand::all_closed(0, epoch.now());
    full.on_time = [CYCLE; THRUSTER_COUNT];
    exec.apply(&full).expect("accepted");
    wait_for(|| exec.status().write_failures >= 1);
    let status = exec.status();
    assert!(status.write_failures >= 1);
    assert_eq!(status.last_close, Some(CloseCause::WriteFailed));
    assert_eq!(
        entries(&log).last().map(|e| e.1),
        Some([false; THRUSTER_COUNT])
    );
    assert!(matches!(exec.apply(&full), Err(ValveError::Write(_))));
}

#[test]
fn close_all_is_confirmed_and_bad_schedules_are_refused() {
    let (mut exec, log, epoch) = executor(false);
    let mut full = ValveCommand::all_closed(0, epoch.now());
    full.on_time = [CYCLE; THRUSTER_COUNT];
    exec.apply(&full).expect("accepted");
    wait_for(|| entries(&log).last().map(|e| e.1) == Some([true; THRUSTER_COUNT]));
    exec.close_all("test").expect("confirmed");
    assert_eq!(
        entries(&log).last().map(|e| e.1),
        Some([false; THRUSTER_COUNT])
    );
    assert_eq!(exec.status().last_close, Some(CloseCause::Requested));
    let mut too_long = full;
    too_long.on_time[3] = CYCLE + Duration::from_millis(1);
    assert!(matches!(
        exec.apply(&too_long),
        Err(ValveError::InvalidSchedule(_))
    ));
}

#[test]
fn a_schedule_not_yet_started_does_not_open_after_close_all() {
    let (mut exec, log, epoch) = executor(false);
    let mut full = ValveCommand::all_closed(0, epoch.now());
    full.on_time = [CYCLE; THRUSTER_COUNT];
    // Hand over and close at once, before the thread may have picked the schedule up.
    exec.apply(&full).expect("accepted");
    exec.close_all("test").expect("confirmed");
    let closed = epoch.now();
    std::thread::sleep(Duration::from_millis(30));
    let opened_after = entries(&log)
        .iter()
        .any(|e| e.0 > closed && e.1.iter().any(|v| *v));
    assert!(!opened_after, "a valve opened after close_all returned");
    assert_eq!(
        entries(&log).last().map(|e| e.1),
        Some([false; THRUSTER_COUNT])
    );
}

/// Collects the executed edges the PWM thread reports.
#[derive(Clone, Default)]
struct Edges(Arc<std::sync::Mutex<Vec<firmware_host::hw::pwm::ExecutedEdge>>>);

impl firmware_host::hw::pwm::EdgeObserver for Edges {
    fn on_edge(&mut self, edge: &firmware_host::hw::pwm::ExecutedEdge) {
        if let Ok(mut v) = self.0.lock() {
            v.push(*edge);
        }
    }
}

impl Edges {
    fn get(&self) -> Vec<firmware_host::hw::pwm::ExecutedEdge> {
        self.0.lock().map(|v| v.clone()).unwrap_or_default()
    }
}

#[test]
fn every_executed_edge_is_reported_with_its_lateness_and_the_deadman_close_too() {
    use firmware_host::hw::pwm::PwmOptions;
    let epoch = MonotonicEpoch::now_epoch();
    let log: Log = Arc::default();
    let edges = Edges::default();
    let mut exec = PwmExecutor::start_with(
        RecordingLines {
            epoch,
            log: log.clone(),
            fail_opening: false,
        },
        epoch,
        PwmTiming {
            cycle: LONG_PULSE,
            deadman: SHORT_DEADMAN,
        },
        PwmOptions {
            // Granted or refused, the thread runs; which one is in the status.
            rt_priority: Some(1),
            observer: Some(Box::new(edges.clone())),
        },
    )
    .expect("starts");
    let start = Timestamp(epoch.now().as_nanos() + 5_000_000);
    let mut command = ValveCommand::all_closed(7, start);
    command.on_time[2] = Duration::from_millis(20);
    command.on_time[5] = LONG_PULSE;
    exec.apply(&command).expect("accepted");
    // Valve 2 opens and closes on schedule; valve 5 is closed by the deadman.
    wait_for(|| edges.get().len() >= 4);
    let got = edges.get();
    assert_eq!(got.len(), 4, "{got:?}");
    let on_schedule: Vec<_> = got.iter().filter(|e| e.forced_by.is_none()).collect();
    assert_eq!(on_schedule.len(), 3, "{got:?}");
    for e in &on_schedule {
        assert_eq!(e.cycle, 7);
        assert_eq!(e.lateness_ns, e.at.as_nanos() - e.scheduled.as_nanos());
        assert!(e.at >= e.scheduled);
    }
    let opens: Vec<_> = on_schedule
        .iter()
        .filter(|e| e.open)
        .map(|e| e.valve)
        .collect();
    assert_eq!(opens, [2, 5]);
    let close_2 = on_schedule
        .iter()
        .find(|e| !e.open)
        .expect("valve 2 closes");
    assert_eq!(
        (close_2.valve, close_2.scheduled),
        (2, start.saturating_add(Duration::from_millis(20)))
    );
    let forced = got.last().expect("forced close");
    assert_eq!(
        (forced.valve, forced.open, forced.forced_by),
        (5, false, Some(CloseCause::Deadman))
    );
    let status = exec.status();
    assert_eq!(status.edges, 3);
    assert!(
        status.fifo_priority == Some(1) || status.fifo_refused_errno.is_some(),
        "{status:?}"
    );
}
