//! The ground side of the live parameters (docs/parameters.md): list, read and set a
//! simulator's parameters over the signed MAVLink parameter protocol, save them to the files
//! it was started with, and run a step test whose figures come from the telemetry.
//!
//! Every set and save is written to the station log.

use crate::station::Station;
use ground_link::OperatorCommand;
use ground_link::command::{
    PARAM_REFUSED_PREFIX, SAVE_FAILED_TAG, SAVED_TAG, StepKind, encode_command,
};
use ground_link::params::{PieceJoiner, param_id, param_name, parse_piece};
use mavlink::dialects::common::{
    MavCmd, MavMessage, MavParamType, MavResult, PARAM_REQUEST_LIST_DATA, PARAM_REQUEST_READ_DATA,
    PARAM_SET_DATA,
};
use serde::Serialize;
use serde_json::json;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// How often an unanswered request is sent again.
const RESEND: Duration = Duration::from_millis(500);

/// One parameter as a simulator reports it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ParamEntry {
    /// Its id.
    pub name: String,
    /// Its index on that simulator.
    pub index: u16,
    /// How many the simulator serves.
    pub count: u16,
    /// The value applied.
    pub value: f32,
    /// An integer parameter.
    pub integer: bool,
}

/// Why a parameter request failed.
#[derive(Debug, thiserror::Error)]
pub enum ParamError {
    /// The configuration names no such simulator.
    #[error("simulator {0} is not in the ground-station configuration")]
    UnknownSimulator(u8),
    /// No answer in time.
    #[error("simulator {simulator} did not answer {what} in {timeout_s} s")]
    NoAnswer {
        /// Which.
        simulator: u8,
        /// The request.
        what: String,
        /// The wait, s.
        timeout_s: f64,
    },
    /// The simulator refused, with its reason.
    #[error("simulator {simulator} refused {what}: {reason}")]
    Refused {
        /// Which.
        simulator: u8,
        /// The request.
        what: String,
        /// Its reason.
        reason: String,
    },
}

fn entry(m: &mavlink::dialects::common::PARAM_VALUE_DATA) -> Option<ParamEntry> {
    Some(ParamEntry {
        name: param_name(&m.param_id[..])?.to_string(),
        index: m.param_index,
        count: m.param_count,
        value: m.param_value,
        integer: m.param_type == MavParamType::MAV_PARAM_TYPE_INT32,
    })
}

fn refusal_of<'a>(message: &'a MavMessage, name: &str) -> Option<&'a str> {
    let MavMessage::STATUSTEXT(t) = message else {
        return None;
    };
    let text = t.text.to_str().ok()?;
    let rest = text.strip_prefix(PARAM_REFUSED_PREFIX)?;
    let (who, reason) = rest.split_once(": ")?;
    (who == name).then_some(reason)
}

impl Station {
    fn check_sim(&self, simulator: u8) -> Result<(), ParamError> {
        self.config()
            .simulator(simulator)
            .map(|_| ())
            .ok_or(ParamError::UnknownSimulator(simulator))
    }

    /// Every parameter of `simulator`, in index order: a PARAM_REQUEST_LIST, then a
    /// PARAM_REQUEST_READ for each index the burst missed, until all are in or `timeout`.
    pub fn param_list(
        &mut self,
        simulator: u8,
        timeout: Duration,
    ) -> Result<Vec<ParamEntry>, ParamError> {
        self.check_sim(simulator)?;
        let deadline = Instant::now() + timeout;
        let mut got: BTreeMap<u16, ParamEntry> = BTreeMap::new();
        let mut count: Option<u16> = None;
        let mut next_send = Instant::now();
        while Instant::now() < deadline {
            if Instant::now() >= next_send {
                next_send = Instant::now() + RESEND;
                match count {
                    None => {
                        let m = MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
                            target_system: simulator,
                            target_component: 0,
                        });
                        self.send_to_sim(simulator, &m);
                    }
                    Some(n) => {
                        for index in (0..n).filter(|i| !got.contains_key(i)) {
                            self.request_read(simulator, index as i16, "");
                        }
                    }
                }
            }
            for (id, message) in self.receive_for(Duration::from_millis(20)) {
                if let (true, MavMessage::PARAM_VALUE(v)) = (id == simulator, &message) {
                    if let Some(e) = entry(v) {
                        count = Some(e.count);
                        got.insert(e.index, e);
                    }
                }
            }
            if count.is_some_and(|n| got.len() >= usize::from(n)) {
                return Ok(got.into_values().collect());
            }
        }
        Err(ParamError::NoAnswer {
            simulator,
            what: format!(
                "the parameter list ({} of {} received)",
                got.len(),
                count.map_or("?".to_string(), |n| n.to_string())
            ),
            timeout_s: timeout.as_secs_f64(),
        })
    }

    fn request_read(&mut self, simulator: u8, index: i16, name: &str) {
        let m = MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: index,
            target_system: simulator,
            target_component: 0,
            param_id: param_id(name).into(),
        });
        self.send_to_sim(simulator, &m);
    }

    /// One parameter by name.
    pub fn param_get(
        &mut self,
        simulator: u8,
        name: &str,
        timeout: Duration,
    ) -> Result<ParamEntry, ParamError> {
        self.check_sim(simulator)?;
        let deadline = Instant::now() + timeout;
        let mut next_send = Instant::now();
        while Instant::now() < deadline {
            if Instant::now() >= next_send {
                next_send = Instant::now() + RESEND;
                self.request_read(simulator, -1, name);
            }
            for (id, message) in self.receive_for(Duration::from_millis(20)) {
                if let (true, MavMessage::PARAM_VALUE(v)) = (id == simulator, &message) {
                    if let Some(e) = entry(v).filter(|e| e.name == name) {
                        return Ok(e);
                    }
                }
            }
        }
        Err(ParamError::NoAnswer {
            simulator,
            what: format!("a read of {name} (is it one of its parameters?)"),
            timeout_s: timeout.as_secs_f64(),
        })
    }

    /// Set a parameter; `Ok` is the value the simulator applied (the PARAM_VALUE that
    /// confirms it), a refusal carries the simulator's reason. The set is sent again until
    /// answered (a set is idempotent).
    pub fn param_set(
        &mut self,
        simulator: u8,
        name: &str,
        value: f32,
        timeout: Duration,
    ) -> Result<ParamEntry, ParamError> {
        self.check_sim(simulator)?;
        self.journal_mut().record(
            "param_set",
            json!({"simulator": simulator, "name": name, "value": value}),
        );
        let deadline = Instant::now() + timeout;
        let mut next_send = Instant::now();
        let mut refused: Option<String> = None;
        while Instant::now() < deadline {
            if Instant::now() >= next_send {
                next_send = Instant::now() + RESEND * 2;
                let m = MavMessage::PARAM_SET(PARAM_SET_DATA {
                    param_value: value,
                    target_system: simulator,
                    target_component: 0,
                    param_id: param_id(name).into(),
                    param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
                });
                self.send_to_sim(simulator, &m);
            }
            for (id, message) in self.receive_for(Duration::from_millis(20)) {
                if id != simulator {
                    continue;
                }
                if let Some(reason) = refusal_of(&message, name) {
                    refused = Some(reason.to_string());
                    if reason == "unknown parameter" {
                        break;
                    }
                }
                if let MavMessage::PARAM_VALUE(v) = &message {
                    if let Some(e) = entry(v).filter(|e| e.name == name) {
                        if e.value == value {
                            self.journal_mut().record(
                                "param_applied",
                                json!({"simulator": simulator, "name": name, "value": e.value}),
                            );
                            return Ok(e);
                        }
                        if let Some(reason) = refused.take() {
                            return self.refused(simulator, name, value, reason);
                        }
                    }
                }
            }
            if refused.as_deref() == Some("unknown parameter") {
                return self.refused(simulator, name, value, "unknown parameter".into());
            }
        }
        if let Some(reason) = refused {
            return self.refused(simulator, name, value, reason);
        }
        Err(ParamError::NoAnswer {
            simulator,
            what: format!("the set of {name}"),
            timeout_s: timeout.as_secs_f64(),
        })
    }

    fn refused<T>(
        &mut self,
        simulator: u8,
        name: &str,
        value: f32,
        reason: String,
    ) -> Result<T, ParamError> {
        self.journal_mut().record(
            "param_refused",
            json!({"simulator": simulator, "name": name, "value": value, "reason": reason}),
        );
        Err(ParamError::Refused {
            simulator,
            what: format!("{name} = {value}"),
            reason,
        })
    }

    /// Save the applied parameters to the files the simulator was started with
    /// (MAV_CMD_PREFLIGHT_STORAGE); `Ok` is its report of what it wrote where.
    pub fn params_save(&mut self, simulator: u8, timeout: Duration) -> Result<String, ParamError> {
        self.check_sim(simulator)?;
        self.journal_mut()
            .record("params_save", json!({"simulator": simulator}));
        let deadline = Instant::now() + timeout;
        let mut next_send = Instant::now();
        let mut confirmation = 0u8;
        let mut saved = PieceJoiner::default();
        let mut failed = PieceJoiner::default();
        let (mut report, mut reason) = (None, None);
        let mut result: Option<MavResult> = None;
        while Instant::now() < deadline {
            if result.is_none() && Instant::now() >= next_send {
                next_send = Instant::now() + RESEND * 4;
                let mut m = encode_command(OperatorCommand::Arm, simulator, 0, confirmation);
                m.command = MavCmd::MAV_CMD_PREFLIGHT_STORAGE;
                m.param1 = 1.0;
                confirmation = confirmation.saturating_add(1);
                self.send_to_sim(simulator, &MavMessage::COMMAND_LONG(m));
            }
            for (id, message) in self.receive_for(Duration::from_millis(20)) {
                if id != simulator {
                    continue;
                }
                match &message {
                    MavMessage::COMMAND_ACK(a)
                        if a.command == MavCmd::MAV_CMD_PREFLIGHT_STORAGE =>
                    {
                        result = Some(a.result);
                    }
                    MavMessage::STATUSTEXT(t) => {
                        let Ok(text) = t.text.to_str() else { continue };
                        match parse_piece(text) {
                            Some((SAVED_TAG, k, n, body)) => {
                                report = saved.push(k, n, body).or(report);
                            }
                            Some((SAVE_FAILED_TAG, k, n, body)) => {
                                reason = failed.push(k, n, body).or(reason);
                            }
                            _ => {}
                        }
                    }
                    _ => {}
                }
            }
            match result {
                Some(MavResult::MAV_RESULT_ACCEPTED) if report.is_some() => {
                    let report = report.unwrap_or_default();
                    self.journal_mut().record(
                        "params_saved",
                        json!({"simulator": simulator, "report": report}),
                    );
                    return Ok(report);
                }
                Some(MavResult::MAV_RESULT_ACCEPTED) | None => {}
                Some(other) if reason.is_some() || other != MavResult::MAV_RESULT_FAILED => {
                    let why = reason.take().unwrap_or_else(|| format!("{other:?}"));
                    return self.refused(simulator, "save", f32::NAN, why);
                }
                Some(_) => {}
            }
        }
        Err(ParamError::NoAnswer {
            simulator,
            what: "the save".into(),
            timeout_s: timeout.as_secs_f64(),
        })
    }

    /// The files a save writes on `simulator` (`gains=<path> rig=<path>`), as its identity
    /// burst tells them, waiting up to `timeout`.
    pub fn param_files(&mut self, simulator: u8, timeout: Duration) -> Option<String> {
        let deadline = Instant::now() + timeout;
        self.greet(&[simulator]);
        while Instant::now() < deadline {
            if let Some(files) = self
                .latest(&[simulator])
                .into_iter()
                .next()
                .and_then(|s| s.files)
            {
                return Some(files);
            }
            self.pump(Duration::from_millis(100));
        }
        None
    }
}

/// One file of a `files` report: `gains=/etc/firmware-host/gains.toml rig=...` -> the path
/// after `gains=`.
pub fn file_of(files: &str, kind: &str) -> Option<String> {
    files
        .split(' ')
        .find_map(|part| part.strip_prefix(kind)?.strip_prefix('='))
        .map(str::to_string)
}

/// A step test's samples and figures.
#[derive(Clone, Debug, Serialize)]
pub struct StepReport {
    /// The simulator.
    pub simulator: u8,
    /// What stepped.
    pub kind: StepKind,
    /// By how much, rad or m.
    pub amplitude: f64,
    /// The measured value before the step (mean over the last second).
    pub from: f64,
    /// Where the step should take it.
    pub to: f64,
    /// The figures, measured from the telemetry.
    pub figures: Option<tuning::step::StepFigures>,
    /// Air used during the test, fraction of a full tank.
    pub air_used_fraction: Option<f64>,
    /// Telemetry samples used: seconds since the step, value.
    pub samples: Vec<(f64, f64)>,
}

/// The value a step test watches, from one telemetry message.
fn watched(kind: StepKind, message: &MavMessage) -> Option<f64> {
    match (kind, message) {
        (StepKind::Heading, MavMessage::ATTITUDE(a)) => Some(-f64::from(a.yaw)),
        (StepKind::PositionX, MavMessage::LOCAL_POSITION_NED(p)) => Some(f64::from(p.x)),
        (StepKind::PositionY, MavMessage::LOCAL_POSITION_NED(p)) => Some(-f64::from(p.y)),
        (StepKind::Tension, MavMessage::NAMED_VALUE_FLOAT(v))
            if v.name.to_str().ok() == Some("tension") =>
        {
            Some(f64::from(v.value))
        }
        _ => None,
    }
}

/// Unwrap a heading onto the branch nearest `near`.
fn unwrap_near(angle: f64, near: f64) -> f64 {
    let tau = std::f64::consts::TAU;
    angle + tau * ((near - angle) / tau).round()
}

impl Station {
    /// A step test on a running simulator: a second of telemetry before, the step command,
    /// then `duration` of telemetry, and the figures of the response (rise time, overshoot,
    /// settling into `band_pct` of the step, steady-state error) and the air used.
    pub fn step_test(
        &mut self,
        simulator: u8,
        kind: StepKind,
        amplitude: f64,
        duration: Duration,
        band_pct: f64,
    ) -> Result<StepReport, ParamError> {
        self.check_sim(simulator)?;
        self.greet(&[simulator]);
        let mut before = Vec::new();
        let mut air_before = None;
        let start = Instant::now();
        self.pump_each(Duration::from_secs(1), |id, m| {
            if id != simulator {
                return;
            }
            if let Some(v) = watched(kind, m) {
                before.push((start.elapsed().as_secs_f64(), v));
            }
            if let MavMessage::NAMED_VALUE_FLOAT(v) = m {
                if v.name.to_str().ok() == Some("air_left") {
                    air_before = Some(f64::from(v.value));
                }
            }
        });
        if before.is_empty() {
            return Err(ParamError::NoAnswer {
                simulator,
                what: format!("telemetry for a {} step", kind.name()),
                timeout_s: 1.0,
            });
        }
        let mut from = before.iter().map(|s| s.1).sum::<f64>() / before.len() as f64;
        if kind == StepKind::Heading {
            let first = before[0].1;
            from =
                before.iter().map(|s| unwrap_near(s.1, first)).sum::<f64>() / before.len() as f64;
        }
        let command = OperatorCommand::StepTest {
            kind,
            amplitude_micro: (amplitude * 1e6).round() as i32,
        };
        let results = self.command(&[simulator], command);
        let answer = results.into_iter().next();
        match answer.as_ref().map(|r| &r.answer) {
            Some(crate::station::Answer::Accepted) => {}
            Some(other) => {
                return Err(ParamError::Refused {
                    simulator,
                    what: format!("a {} step of {amplitude}", kind.name()),
                    reason: other.describe(),
                });
            }
            None => {
                return Err(ParamError::NoAnswer {
                    simulator,
                    what: "the step command".into(),
                    timeout_s: 0.0,
                });
            }
        }
        let step_at = Instant::now();
        let mut samples = vec![(0.0, from)];
        let mut air_after = None;
        let mut last = from;
        self.pump_each(duration, |id, m| {
            if id != simulator {
                return;
            }
            if let Some(mut v) = watched(kind, m) {
                if kind == StepKind::Heading {
                    v = unwrap_near(v, last);
                }
                last = v;
                samples.push((step_at.elapsed().as_secs_f64(), v));
            }
            if let MavMessage::NAMED_VALUE_FLOAT(v) = m {
                if v.name.to_str().ok() == Some("air_left") {
                    air_after = Some(f64::from(v.value));
                }
            }
        });
        let to = from + amplitude;
        let figures = tuning::step::step_figures(&samples, 0.0, from, to, band_pct);
        let report = StepReport {
            simulator,
            kind,
            amplitude,
            from,
            to,
            figures,
            air_used_fraction: air_before.zip(air_after).map(|(b, a)| b - a),
            samples,
        };
        self.journal_mut().record(
            "step_test",
            json!({"simulator": simulator, "kind": kind.name(), "amplitude": amplitude,
                   "figures": report.figures}),
        );
        Ok(report)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_files_report_names_each_file() {
        let files = "gains=/etc/firmware-host/gains.toml rig=/etc/firmware-host/rig.toml";
        assert_eq!(
            file_of(files, "gains").as_deref(),
            Some("/etc/firmware-host/gains.toml")
        );
        assert_eq!(
            file_of(files, "rig").as_deref(),
            Some("/etc/firmware-host/rig.toml")
        );
        assert_eq!(file_of(files, "profile"), None);
    }

    #[test]
    fn a_heading_is_unwrapped_onto_the_nearest_branch() {
        let near = 3.1;
        let wrapped = -3.1;
        assert!((unwrap_near(wrapped, near) - (std::f64::consts::TAU - 3.1)).abs() < 1e-12);
    }
}
