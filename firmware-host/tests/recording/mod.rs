//! Output lines for the PWM executor's real-time tests: every write recorded with its time on
//! the executor's clock, and the check that the deadman, not the pulses, closed the valves.
#![allow(dead_code)]

use firmware_host::hw::clock::MonotonicEpoch;
use firmware_host::hw::pwm::{CloseCause, OutputLines, PwmStatus};
use rig_api::{THRUSTER_COUNT, Timestamp, ValveError};
use std::sync::{Arc, Mutex};

/// One write to the lines: when, and the levels written.
pub type Entry = (Timestamp, [bool; THRUSTER_COUNT]);
pub type Log = Arc<Mutex<Vec<Entry>>>;

/// Records every write with its time; optionally refuses to open valves.
pub struct RecordingLines {
    pub epoch: MonotonicEpoch,
    pub log: Log,
    pub fail_opening: bool,
}

impl RecordingLines {
    /// Lines that record every write into `log`.
    pub fn new(epoch: MonotonicEpoch, log: Log) -> Self {
        RecordingLines {
            epoch,
            log,
            fail_opening: false,
        }
    }
}

impl OutputLines for RecordingLines {
    fn set(&mut self, levels: [bool; THRUSTER_COUNT]) -> Result<(), ValveError> {
        if self.fail_opening && levels.iter().any(|l| *l) {
            return Err(ValveError::Write("injected write failure".into()));
        }
        self.log
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push((self.epoch.now(), levels));
        Ok(())
    }
}

/// Every write so far.
pub fn entries(log: &Log) -> Vec<Entry> {
    log.lock().unwrap_or_else(|p| p.into_inner()).clone()
}

/// The first write that opens every line, and the first write after it that closes any.
pub fn open_then_closed(log: &[Entry]) -> Option<(Entry, Entry)> {
    let opened = log.iter().position(|e| e.1 == [true; THRUSTER_COUNT])?;
    let closed = log[opened..]
        .iter()
        .find(|e| e.1 != [true; THRUSTER_COUNT])?;
    Some((log[opened], *closed))
}

/// The executor's last close was its deadman, recorded between `deadman_s` and
/// `deadman_s + slack_s` after the last schedule (`sent`), and nothing opened after it.
pub fn assert_closed_by_deadman(
    status: &PwmStatus,
    log: &Log,
    sent: Timestamp,
    deadman_s: f64,
    slack_s: f64,
) {
    assert_eq!(status.last_close, Some(CloseCause::Deadman), "{status:?}");
    let at = status.last_close_at.expect("closed").secs_since(sent);
    assert!(
        (deadman_s..=deadman_s + slack_s).contains(&at),
        "deadman recorded its close {at} s after the last schedule"
    );
    assert_eq!(
        entries(log).last().map(|e| e.1),
        Some([false; THRUSTER_COUNT]),
        "nothing opened again"
    );
}
