//! The ground station's end of the simulators' command links: one signed UDP socket, the
//! telemetry each simulator sends, and commands with their COMMAND_ACKs.

use crate::config::StationConfig;
use crate::journal::Journal;
use ground_link::command::{encode_message, parse_denial, parse_identity_text, read_datagram};
use ground_link::{
    KeyError, LinkKey, OperatorCommand, Signer, SigningRefusals, SigningSettings, encode_command,
    heartbeat_state,
};
use mavlink::MavHeader;
use mavlink::dialects::common::{
    HEARTBEAT_DATA, MavAutopilot, MavMessage, MavModeFlag, MavResult, MavState, MavType,
};
use rig_api::Timestamp;
use serde::Serialize;
use serde_json::json;
use std::collections::BTreeMap;
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// The longest one receive waits.
const RECV_WAIT: Duration = Duration::from_millis(10);

/// Why the station could not start.
#[derive(Debug, thiserror::Error)]
pub enum StationError {
    /// The signing key file was refused.
    #[error(transparent)]
    Key(#[from] KeyError),
    /// The socket could not be bound or set up.
    #[error("cannot bind the ground station to {addr}: {source}")]
    Bind {
        /// The address.
        addr: SocketAddr,
        /// The socket error.
        source: std::io::Error,
    },
    /// The log file could not be opened.
    #[error("cannot open the station log {path}: {source}")]
    Log {
        /// The log file.
        path: std::path::PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
}

/// A shared configuration part a simulator reported.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct SharedPart {
    /// Short name (`rig`, `gains`, `plan`, ...).
    pub name: String,
    /// The on-board program's hash of it.
    pub hash: u32,
    /// The file's base name.
    pub file: String,
}

/// What one simulator's telemetry said.
#[derive(Clone, Debug, Default, Serialize)]
pub struct SimStatus {
    /// Simulator id.
    pub simulator: u8,
    /// Its command socket.
    pub address: Option<SocketAddr>,
    /// A HEARTBEAT was received.
    pub heard: bool,
    /// Safety state name.
    pub state: Option<String>,
    /// Safety state code.
    pub state_code: Option<u8>,
    /// Reason code of the state (0 = none).
    pub reason: Option<u16>,
    /// The reason's name (`TensionOutOfLimits`), from ground-link's table.
    pub reason_name: Option<String>,
    /// Thrusters armed (HEARTBEAT's `SAFETY_ARMED`).
    pub armed: Option<bool>,
    /// Seconds since the last HEARTBEAT.
    pub heartbeat_age_s: Option<f64>,
    /// Ground − on-board clock offset, ms.
    pub clock_offset_ms: Option<f64>,
    /// Age of the newest position fix on board, s.
    pub fix_age_s: Option<f64>,
    /// Tether tension, N.
    pub tension_n: Option<f64>,
    /// Reel paid-out length, m.
    pub reel_length_m: Option<f64>,
    /// Air left, % (SYS_STATUS `battery_remaining`, else the `air_left` value).
    pub air_left_percent: Option<f64>,
    /// Valve duty, 0..1.
    pub valve_duty: Option<f64>,
    /// The run flown (0 = none).
    pub run_id: Option<u32>,
    /// Messages the ODOMETRY/TIMESYNC link refused.
    pub ground_link_refused: Option<u32>,
    /// Messages the command link refused (signing).
    pub command_link_refused: Option<u32>,
    /// Floor position x, m (from LOCAL_POSITION_NED).
    pub x_m: Option<f64>,
    /// Floor position y, m.
    pub y_m: Option<f64>,
    /// Heading, rad (from ATTITUDE).
    pub heading_rad: Option<f64>,
    /// The reference x, y (m) and heading (rad) the simulator flies towards.
    pub reference: [Option<f64>; 3],
    /// The reel's tension set-point, N.
    pub tension_cmd_n: Option<f64>,
    /// The force its valves deliver, N.
    pub thrust_n: Option<f64>,
    /// The shared configuration parts reported, in order.
    pub shared: Vec<SharedPart>,
    /// How many parts the simulator said it has.
    pub shared_expected: Option<usize>,
    /// Calibration values (`c_<name>`).
    pub calibration: BTreeMap<String, f64>,
    /// The last STATUSTEXT other than the configuration lines.
    pub last_text: Option<String>,
    #[serde(skip)]
    last_heartbeat: Option<Instant>,
    /// The files a save writes on the simulator (`gains=<path> rig=<path>`), once told.
    pub files: Option<String>,
    #[serde(skip)]
    files_joiner: ground_link::params::PieceJoiner,
    #[serde(skip)]
    values_seen: bool,
}

impl SimStatus {
    fn new(simulator: u8, address: Option<SocketAddr>) -> SimStatus {
        SimStatus {
            simulator,
            address,
            ..SimStatus::default()
        }
    }

    /// Heard, with its whole configuration identity and a full burst of values.
    pub fn complete(&self) -> bool {
        self.heard
            && self.values_seen
            && self.shared_expected.is_some_and(|n| self.shared.len() == n)
    }

    /// The part with this name.
    pub fn part(&self, name: &str) -> Option<&SharedPart> {
        self.shared.iter().find(|p| p.name == name)
    }
}

/// How a simulator answered a command.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(tag = "answer", rename_all = "snake_case")]
pub enum Answer {
    /// `MAV_RESULT_ACCEPTED`.
    Accepted,
    /// `MAV_RESULT_DENIED`, with the reason its STATUSTEXT gave.
    Denied {
        /// The on-board reason code, if the STATUSTEXT arrived.
        reason: Option<u16>,
    },
    /// `MAV_RESULT_TEMPORARILY_REJECTED`.
    TemporarilyRejected,
    /// `MAV_RESULT_UNSUPPORTED`.
    Unsupported,
    /// Another result code.
    Failed {
        /// The MAV_RESULT value.
        result: u8,
    },
    /// No COMMAND_ACK after every retry.
    NoAnswer,
}

impl Answer {
    fn of(result: MavResult, reason: Option<u16>) -> Answer {
        match result {
            MavResult::MAV_RESULT_ACCEPTED => Answer::Accepted,
            MavResult::MAV_RESULT_DENIED => Answer::Denied { reason },
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED => Answer::TemporarilyRejected,
            MavResult::MAV_RESULT_UNSUPPORTED => Answer::Unsupported,
            other => Answer::Failed {
                result: other as u8,
            },
        }
    }

    /// For operators.
    pub fn describe(&self) -> String {
        match self {
            Answer::Accepted => "accepted".into(),
            Answer::Denied { reason: Some(r) } => match ground_link::command::reason_name(*r) {
                Some(name) => format!("denied ({name}, reason {r})"),
                None => format!("denied (reason {r})"),
            },
            Answer::Denied { reason: None } => "denied".into(),
            Answer::TemporarilyRejected => "temporarily rejected".into(),
            Answer::Unsupported => "unsupported".into(),
            Answer::Failed { result } => format!("failed (MAV_RESULT {result})"),
            Answer::NoAnswer => "no answer".into(),
        }
    }
}

/// One simulator's answer to one command.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CommandResult {
    /// Simulator id.
    pub simulator: u8,
    /// The command's name.
    pub command: &'static str,
    /// Its answer.
    #[serde(flatten)]
    pub answer: Answer,
    /// Sends (1 + retries used).
    pub attempts: u8,
    /// From the first send to the answer (or giving up), ms.
    pub elapsed_ms: f64,
}

/// Shared configuration that differs between simulators.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{message}")]
pub struct IdentityMismatch {
    /// The part that differs.
    pub part: String,
    /// Which simulators fly which file and hash.
    pub message: String,
}

/// Why `arm` was not sent.
#[derive(Clone, Debug, thiserror::Error)]
pub enum ArmRefused {
    /// These simulators did not report their status and configuration in time.
    #[error("no complete status from simulator(s) {}: not arming", list(.0))]
    NoStatus(Vec<u8>),
    /// The shared configuration differs.
    #[error("shared configuration differs, not arming: {0}")]
    Mismatch(IdentityMismatch),
}

fn list(ids: &[u8]) -> String {
    match ids {
        [] => String::new(),
        [one] => one.to_string(),
        [init @ .., last] => format!(
            "{} and {last}",
            init.iter()
                .map(u8::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// A part's (hash, file), `None` when a simulator lacks it.
type PartKey<'a> = Option<(u32, &'a str)>;

/// Every shared part must have one hash and one file name on all simulators.
pub fn check_identity(statuses: &[SimStatus]) -> Result<(), IdentityMismatch> {
    let mut names: Vec<&str> = Vec::new();
    for part in statuses.iter().flat_map(|s| &s.shared) {
        if !names.contains(&part.name.as_str()) {
            names.push(&part.name);
        }
    }
    for name in names {
        // (hash, file) -> simulators; `None`: the part is missing.
        let mut groups: Vec<(PartKey, Vec<u8>)> = Vec::new();
        for status in statuses {
            let key = status.part(name).map(|p| (p.hash, p.file.as_str()));
            match groups.iter_mut().find(|(k, _)| *k == key) {
                Some((_, sims)) => sims.push(status.simulator),
                None => groups.push((key, vec![status.simulator])),
            }
        }
        if groups.len() <= 1 {
            continue;
        }
        // The odd ones out first.
        groups.sort_by_key(|(_, sims)| (sims.len(), sims[0]));
        let described: Vec<String> = groups
            .iter()
            .enumerate()
            .map(|(i, (key, sims))| {
                let who = if sims.len() == 1 {
                    format!("simulator {}", sims[0])
                } else {
                    format!("simulators {}", list(sims))
                };
                match key {
                    Some((hash, file)) if i == 0 => {
                        format!("{who} flies {name} file {file} (hash {hash:08x})")
                    }
                    Some((hash, file)) => format!("{who} {file} (hash {hash:08x})"),
                    None => format!("{who} reports no {name} file"),
                }
            })
            .collect();
        return Err(IdentityMismatch {
            part: name.to_string(),
            message: described.join(", "),
        });
    }
    Ok(())
}

/// Parse `start --at`: `+5s`, `+1.5s`, `+500ms` (from `now`), or absolute seconds on the ground
/// clock (`12345.678`).
pub fn parse_at(text: &str, now: Timestamp) -> Result<Timestamp, String> {
    let bad = || {
        format!(
            "--at {text:?}: give +<seconds>s, +<milliseconds>ms or absolute ground-clock seconds"
        )
    };
    let number = |s: &str| -> Result<f64, String> {
        s.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite() && *v >= 0.0)
            .ok_or_else(bad)
    };
    if let Some(rel) = text.strip_prefix('+') {
        let seconds = if let Some(ms) = rel.strip_suffix("ms") {
            number(ms)? / 1000.0
        } else if let Some(s) = rel.strip_suffix('s') {
            number(s)?
        } else {
            return Err(bad());
        };
        Ok(now.saturating_add(Duration::from_secs_f64(seconds)))
    } else {
        Ok(Timestamp::from_secs_f64(number(text)?))
    }
}

/// A command waiting for one simulator's answer.
struct Outstanding {
    simulator: u8,
    address: SocketAddr,
    attempts: u8,
    deadline: Instant,
    denial_reason: Option<u16>,
    result: Option<(Answer, Instant)>,
}

/// The ground station: a signed socket to the simulators' command links.
#[derive(Debug)]
pub struct Station {
    socket: UdpSocket,
    signer: Signer,
    config: StationConfig,
    journal: Journal,
    sequence: u8,
    last_run_id: u32,
    refusals: SigningRefusals,
    telemetry: BTreeMap<u8, SimStatus>,
}

impl Station {
    /// Load the key, open the log and bind the socket.
    pub fn connect(config: StationConfig) -> Result<Station, StationError> {
        let key = LinkKey::load(&config.key_file)?;
        let signer = Signer::new(&SigningSettings {
            key,
            link_id: config.link_id,
        });
        let journal = Journal::open(&config.log_file).map_err(|source| StationError::Log {
            path: config.log_file.clone(),
            source,
        })?;
        let bind_error = |source| StationError::Bind {
            addr: config.bind,
            source,
        };
        let socket = UdpSocket::bind(config.bind).map_err(bind_error)?;
        socket
            .set_read_timeout(Some(RECV_WAIT))
            .map_err(bind_error)?;
        let last_run_id = last_run_id(&config.log_file);
        Ok(Station {
            socket,
            signer,
            config,
            journal,
            sequence: 0,
            last_run_id,
            refusals: SigningRefusals::default(),
            telemetry: BTreeMap::new(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &StationConfig {
        &self.config
    }

    /// The bound address.
    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.socket.local_addr().ok()
    }

    /// Received messages refused by signing verification so far.
    pub fn refusals(&self) -> SigningRefusals {
        self.refusals
    }

    fn address(&self, simulator: u8) -> Option<SocketAddr> {
        self.config.simulator(simulator).map(|s| s.address)
    }

    pub(crate) fn send_to_sim(&mut self, simulator: u8, message: &MavMessage) -> bool {
        match self.address(simulator) {
            Some(to) => {
                self.send(to, message);
                true
            }
            None => false,
        }
    }

    pub(crate) fn receive_for(&mut self, wait: Duration) -> Vec<(u8, MavMessage)> {
        self.receive(wait)
    }

    pub(crate) fn journal_mut(&mut self) -> &mut Journal {
        &mut self.journal
    }

    fn send(&mut self, to: SocketAddr, message: &MavMessage) {
        self.sequence = self.sequence.wrapping_add(1);
        let header = MavHeader {
            system_id: u32::from(self.config.system_id),
            component_id: self.config.component_id,
            sequence: self.sequence,
        };
        let mut out = Vec::with_capacity(300);
        let sent = encode_message(&mut out, Some(&self.signer), header, message)
            .and_then(|()| self.socket.send_to(&out, to));
        if let Err(e) = sent {
            tracing::warn!(error = %e, %to, "cannot send to a simulator");
        }
    }

    /// Send the station's HEARTBEAT to `targets`: a command link then sends its telemetry
    /// here.
    pub fn greet(&mut self, targets: &[u8]) {
        let beat = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_GCS,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        });
        for &id in targets {
            if let Some(to) = self.address(id) {
                self.send(to, &beat);
            }
        }
    }

    /// Receive for at most `wait`; telemetry goes into the per-simulator status, and every
    /// (simulator, message) received is returned.
    fn receive(&mut self, wait: Duration) -> Vec<(u8, MavMessage)> {
        let wait = wait.clamp(Duration::from_micros(100), RECV_WAIT);
        if self.socket.set_read_timeout(Some(wait)).is_err() {
            return Vec::new();
        }
        let mut buffer = [0u8; 1024];
        let Ok((n, _)) = self.socket.recv_from(&mut buffer) else {
            return Vec::new();
        };
        let mut got = Vec::new();
        read_datagram(
            &buffer[..n],
            Some(&self.signer),
            &mut self.refusals,
            |header, message| {
                if let Ok(id) = u8::try_from(header.system_id) {
                    if self.config.simulator(id).is_some() {
                        got.push((id, message));
                    }
                }
            },
        );
        for (id, message) in &got {
            let address = self.address(*id);
            let status = self
                .telemetry
                .entry(*id)
                .or_insert_with(|| SimStatus::new(*id, address));
            absorb(status, message);
        }
        got
    }

    /// Fold in what queued in the socket since the last call: it is older than the call about
    /// to be made, so a status or an answer is built from messages sent after it began.
    fn drain_queued(&mut self) {
        for _ in 0..10_000 {
            if self.receive(Duration::from_micros(100)).is_empty() {
                break;
            }
        }
    }

    /// Receive and fold telemetry in for `duration`.
    pub fn pump(&mut self, duration: Duration) {
        let deadline = Instant::now() + duration;
        while let Some(left) = deadline.checked_duration_since(Instant::now()) {
            if left.is_zero() {
                break;
            }
            self.receive(left);
        }
    }

    /// Receive for `duration` as [`Station::pump`] does, handing each message received to
    /// `f` with its simulator's id after it is folded into the status (a recorder of the
    /// run's STATUSTEXTs and changes of state).
    pub fn pump_each(&mut self, duration: Duration, mut f: impl FnMut(u8, &MavMessage)) {
        let deadline = Instant::now() + duration;
        while let Some(left) = deadline.checked_duration_since(Instant::now()) {
            if left.is_zero() {
                break;
            }
            for (id, message) in self.receive(left) {
                f(id, &message);
            }
        }
    }

    /// The latest telemetry of `targets` (fresh entries for those not heard), ages updated.
    pub fn latest(&self, targets: &[u8]) -> Vec<SimStatus> {
        targets
            .iter()
            .map(|&id| {
                let mut status = self
                    .telemetry
                    .get(&id)
                    .cloned()
                    .unwrap_or_else(|| SimStatus::new(id, self.address(id)));
                status.heartbeat_age_s = status.last_heartbeat.map(|t| t.elapsed().as_secs_f64());
                status
            })
            .collect()
    }

    /// Each target's status: greets them, then waits until each has sent its state, its whole
    /// configuration identity and a burst of values, or `timeout`.
    pub fn status(&mut self, targets: &[u8], timeout: Duration) -> Vec<SimStatus> {
        self.drain_queued();
        for &id in targets {
            // A link sends the configuration lines only every 5 s to a station it knows
            // already: keep the ones received before, reset everything else.
            let mut fresh = SimStatus::new(id, self.address(id));
            if let Some(old) = self.telemetry.remove(&id) {
                fresh.shared = old.shared;
                fresh.shared_expected = old.shared_expected;
            }
            self.telemetry.insert(id, fresh);
        }
        self.greet(targets);
        let deadline = Instant::now() + timeout;
        loop {
            let done = targets
                .iter()
                .all(|id| self.telemetry.get(id).is_some_and(SimStatus::complete));
            let Some(left) = deadline.checked_duration_since(Instant::now()) else {
                break;
            };
            if done || left.is_zero() {
                break;
            }
            self.receive(left);
        }
        self.latest(targets)
    }

    /// Send `command` to each target and wait for each COMMAND_ACK: after `ack_timeout_ms`
    /// without one, send again with `confirmation` one higher, up to `retries` times; then it
    /// is [`Answer::NoAnswer`]. Every send and answer goes to the station log.
    pub fn command(&mut self, targets: &[u8], command: OperatorCommand) -> Vec<CommandResult> {
        self.command_with_run(targets, command, None)
    }

    fn command_with_run(
        &mut self,
        targets: &[u8],
        command: OperatorCommand,
        run_id: Option<u32>,
    ) -> Vec<CommandResult> {
        // An ACK still queued from an earlier command must not answer this one.
        self.drain_queued();
        let started = Instant::now();
        let mut outstanding: Vec<Outstanding> = targets
            .iter()
            .filter_map(|&id| {
                Some(Outstanding {
                    simulator: id,
                    address: self.address(id)?,
                    attempts: 0,
                    deadline: started,
                    denial_reason: None,
                    result: None,
                })
            })
            .collect();
        let max_attempts = self.config.retries.saturating_add(1);
        loop {
            let now = Instant::now();
            for o in outstanding.iter_mut().filter(|o| o.result.is_none()) {
                if now < o.deadline {
                    continue;
                }
                if o.attempts >= max_attempts {
                    o.result = Some((Answer::NoAnswer, now));
                    self.journal.record(
                        "no_answer",
                        json!({"sim": o.simulator, "command": command.name(),
                               "attempts": o.attempts, "run_id": run_id}),
                    );
                    continue;
                }
                let message =
                    MavMessage::COMMAND_LONG(encode_command(command, o.simulator, 0, o.attempts));
                o.attempts += 1;
                o.deadline = now + self.config.ack_timeout();
                let to = o.address;
                let attempt = o.attempts;
                let simulator = o.simulator;
                self.send(to, &message);
                self.journal.record(
                    "sent",
                    json!({"sim": simulator, "command": command.name(), "attempt": attempt,
                           "run_id": run_id, "at_ns": start_ns(&command)}),
                );
            }
            if outstanding.iter().all(|o| o.result.is_some()) {
                break;
            }
            let next = outstanding
                .iter()
                .filter(|o| o.result.is_none())
                .map(|o| o.deadline)
                .min()
                .unwrap_or(now);
            for (id, message) in self.receive(next.saturating_duration_since(Instant::now())) {
                let Some(o) = outstanding
                    .iter_mut()
                    .find(|o| o.simulator == id && o.result.is_none())
                else {
                    continue;
                };
                match message {
                    MavMessage::STATUSTEXT(t) => {
                        if let Some((_, reason)) = t.text.to_str().ok().and_then(parse_denial) {
                            o.denial_reason = Some(reason);
                        }
                    }
                    MavMessage::COMMAND_ACK(ack) if ack.command == command.mav_cmd() => {
                        let answer = Answer::of(ack.result, o.denial_reason);
                        o.result = Some((answer, Instant::now()));
                        self.journal.record(
                            "answer",
                            json!({"sim": id, "command": command.name(), "run_id": run_id,
                                   "attempts": o.attempts, "result": answer}),
                        );
                    }
                    _ => {}
                }
            }
        }
        outstanding
            .iter()
            .map(|o| {
                let (answer, at) = o.result.unwrap_or((Answer::NoAnswer, started));
                CommandResult {
                    simulator: o.simulator,
                    command: command.name(),
                    answer,
                    attempts: o.attempts,
                    elapsed_ms: at.saturating_duration_since(started).as_secs_f64() * 1e3,
                }
            })
            .collect()
    }

    /// A run id not used before by this station: the Unix time in seconds, or one more than
    /// the last one in the station log if that is not newer (two starts in one second, or a
    /// clock set back).
    fn fresh_run_id(&mut self) -> u32 {
        let unix_s = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_secs() as u32)
            .unwrap_or(0);
        self.last_run_id = unix_s.max(self.last_run_id.wrapping_add(1)).max(1);
        self.last_run_id
    }

    /// Start a run at `at` (ground clock) on every target, with one fresh run id.
    pub fn start_at(&mut self, targets: &[u8], at: Timestamp) -> (u32, Vec<CommandResult>) {
        let run_id = self.fresh_run_id();
        self.journal.record(
            "start",
            json!({"run_id": run_id, "at_ns": at.as_nanos(), "sims": targets}),
        );
        let results =
            self.command_with_run(targets, OperatorCommand::Start { at, run_id }, Some(run_id));
        (run_id, results)
    }

    /// Arm, but only if every target reported its status within `status_timeout_ms` and all
    /// of them fly the same shared configuration.
    pub fn arm(
        &mut self,
        targets: &[u8],
    ) -> Result<Vec<CommandResult>, (ArmRefused, Vec<SimStatus>)> {
        let statuses = self.status(targets, self.config.status_timeout());
        let silent: Vec<u8> = statuses
            .iter()
            .filter(|s| !s.complete())
            .map(|s| s.simulator)
            .collect();
        let refused = if !silent.is_empty() {
            Some(ArmRefused::NoStatus(silent))
        } else {
            check_identity(&statuses).err().map(ArmRefused::Mismatch)
        };
        if let Some(refused) = refused {
            self.journal.record(
                "arm_refused",
                json!({"sims": targets, "why": refused.to_string()}),
            );
            return Err((refused, statuses));
        }
        Ok(self.command(targets, OperatorCommand::Arm))
    }
}

/// The highest run id of a `start` event in the station log (0 if none or no log).
fn last_run_id(log: &std::path::Path) -> u32 {
    let Ok(text) = std::fs::read_to_string(log) else {
        return 0;
    };
    text.lines()
        .filter_map(|line| serde_json::from_str::<serde_json::Value>(line).ok())
        .filter(|event| event["event"] == "start")
        .filter_map(|event| event["run_id"].as_u64())
        .filter_map(|id| u32::try_from(id).ok())
        .max()
        .unwrap_or(0)
}

fn start_ns(command: &OperatorCommand) -> Option<u64> {
    match command {
        OperatorCommand::Start { at, .. } => Some(at.as_nanos()),
        _ => None,
    }
}

/// Fold one telemetry message into a simulator's status.
fn absorb(status: &mut SimStatus, message: &MavMessage) {
    match message {
        MavMessage::HEARTBEAT(h) => {
            status.heard = true;
            status.last_heartbeat = Some(Instant::now());
            status.armed = Some(
                h.base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
            );
            match heartbeat_state(h) {
                Some((state, reason)) => {
                    status.state = Some(state.name().to_string());
                    status.state_code = Some(state.code());
                    status.reason = Some(reason);
                    status.reason_name =
                        ground_link::command::reason_name(reason).map(str::to_string);
                }
                None => {
                    status.state = Some(format!("unknown ({})", h.custom_mode & 0xff));
                    status.state_code = None;
                    status.reason = None;
                    status.reason_name = None;
                }
            }
        }
        MavMessage::SYS_STATUS(s) if s.battery_remaining >= 0 => {
            status.air_left_percent = Some(f64::from(s.battery_remaining));
        }
        MavMessage::LOCAL_POSITION_NED(p) => {
            // NED back to the floor frame: (x, y) = (north, −east).
            status.x_m = Some(f64::from(p.x));
            status.y_m = Some(-f64::from(p.y));
        }
        MavMessage::ATTITUDE(a) => status.heading_rad = Some(-f64::from(a.yaw)),
        MavMessage::NAMED_VALUE_FLOAT(v) => {
            let Ok(name) = v.name.to_str() else { return };
            let value = f64::from(v.value);
            match name {
                "tension" => status.tension_n = Some(value),
                "reel_len" => status.reel_length_m = Some(value),
                "offset_ms" => status.clock_offset_ms = Some(value),
                "fix_age" => status.fix_age_s = Some(value),
                "ref_x" => status.reference[0] = Some(value),
                "ref_y" => status.reference[1] = Some(value),
                "ref_hdg" => status.reference[2] = Some(value),
                "tens_cmd" => status.tension_cmd_n = Some(value),
                "thrust" => status.thrust_n = Some(value),
                "air_left" => {
                    if status.air_left_percent.is_none() {
                        status.air_left_percent = Some((value * 100.0).round());
                    }
                }
                "duty" => {
                    status.valve_duty = Some(value);
                    status.values_seen = true;
                }
                _ => {
                    if let Some(c) = name.strip_prefix("c_") {
                        status.calibration.insert(c.to_string(), value);
                    }
                }
            }
        }
        MavMessage::NAMED_VALUE_INT(v) => {
            let Ok(name) = v.name.to_str() else { return };
            match name {
                "run_id" => status.run_id = Some(v.value as u32),
                "gl_refused" => status.ground_link_refused = Some(v.value as u32),
                "cl_refused" => status.command_link_refused = Some(v.value as u32),
                _ => {}
            }
        }
        MavMessage::STATUSTEXT(t) => {
            let Ok(text) = t.text.to_str() else { return };
            if let Some((_, count, name, hash, file)) = parse_identity_text(text) {
                status.shared_expected = Some(count);
                let part = SharedPart {
                    name: name.to_string(),
                    hash,
                    file: file.to_string(),
                };
                match status.shared.iter_mut().find(|p| p.name == part.name) {
                    Some(known) => *known = part,
                    None => status.shared.push(part),
                }
            } else if let Some((ground_link::command::FILES_TAG, k, n, body)) =
                ground_link::params::parse_piece(text)
            {
                if let Some(files) = status.files_joiner.push(k, n, body) {
                    status.files = Some(files);
                }
            } else {
                status.last_text = Some(text.to_string());
            }
        }
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sim(id: u8, gains: (u32, &str)) -> SimStatus {
        let mut s = SimStatus::new(id, None);
        s.shared = vec![
            SharedPart {
                name: "rig".into(),
                hash: 1,
                file: "rig.toml".into(),
            },
            SharedPart {
                name: "gains".into(),
                hash: gains.0,
                file: gains.1.into(),
            },
        ];
        s
    }

    #[test]
    fn a_differing_part_names_the_files() {
        let same = [
            sim(1, (0x5e6f7a8b, "gains.toml")),
            sim(2, (0x5e6f7a8b, "gains.toml")),
        ];
        assert_eq!(check_identity(&same), Ok(()));
        let differ = [
            sim(1, (0x5e6f7a8b, "gains.toml")),
            sim(2, (0x1a2b3c4d, "gains-tuned.toml")),
            sim(3, (0x5e6f7a8b, "gains.toml")),
        ];
        let e = check_identity(&differ).expect_err("gains differ");
        assert_eq!(e.part, "gains");
        assert_eq!(
            e.message,
            "simulator 2 flies gains file gains-tuned.toml (hash 1a2b3c4d), \
             simulators 1 and 3 gains.toml (hash 5e6f7a8b)"
        );
        let mut missing = sim(3, (0x5e6f7a8b, "gains.toml"));
        missing.shared.truncate(1);
        let e = check_identity(&[same[0].clone(), same[1].clone(), missing])
            .expect_err("gains missing on 3");
        assert!(
            e.message.contains("simulator 3 reports no gains file"),
            "{e}"
        );
    }

    #[test]
    fn start_times_parse() {
        let now = Timestamp::from_nanos(10_000_000_000);
        assert_eq!(
            parse_at("+5s", now),
            Ok(Timestamp::from_nanos(15_000_000_000))
        );
        assert_eq!(
            parse_at("+500ms", now),
            Ok(Timestamp::from_nanos(10_500_000_000))
        );
        assert_eq!(
            parse_at("+1.5s", now),
            Ok(Timestamp::from_nanos(11_500_000_000))
        );
        assert_eq!(
            parse_at("42.25", now),
            Ok(Timestamp::from_nanos(42_250_000_000))
        );
        for bad in ["+5", "5s", "-3", "+-1s", "soon", "+nans"] {
            assert!(parse_at(bad, now).is_err(), "{bad}");
        }
    }
}
