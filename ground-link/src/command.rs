//! The simulator's command and telemetry link: a second UDP socket, apart from the
//! ODOMETRY/TIMESYNC link, for the operator's ground station (`groundctl`, or MAVProxy and
//! pymavlink) and for the other simulators' heartbeats.
//!
//! Thread model (as in [`crate::link`]):
//!
//! - The link thread (`command-link`) owns the socket and blocks in `recv_from` for at most
//!   [`MAX_RECV_WAIT`]. It verifies every received frame with [`Signer::verify`] before it
//!   decodes it, turns COMMAND_LONG from the ground station into [`ReceivedCommand`]s, sends
//!   the COMMAND_ACKs, receives the peers' HEARTBEATs, and sends the telemetry built from the
//!   newest [`OnboardStatus`] at the [`TelemetryRates`].
//! - [`CommandPort`] is the control loop's end: it only pops and pushes bounded lock-free
//!   [`ArrayQueue`]s of `Copy` values (and bumps atomic drop counters). No socket, no lock, no
//!   allocation, never a wait.
//! - [`CommandLink::stats`] copies the counters under a mutex `CommandPort` never touches.
//!
//! Commands (COMMAND_LONG, accepted only from `ground_system_id`, addressed to this
//! simulator's system id or to 0 = broadcast, target component 0 or ours):
//!
//! | [`OperatorCommand`] | MAV_CMD | params |
//! |---|---|---|
//! | `Arm` | `COMPONENT_ARM_DISARM` | param1 = 1 |
//! | `Disarm` | `COMPONENT_ARM_DISARM` | param1 = 0 |
//! | `Start { at, run_id }` | `MISSION_START` | see [`encode_command`] |
//! | `Hold` | `DO_PAUSE_CONTINUE` | param1 = 0 |
//! | `Abort` | `DO_FLIGHTTERMINATION` | param1 = 1 |
//!
//! Anything else is answered at once by the link thread with `MAV_RESULT_UNSUPPORTED`. A retry
//! (same command and params from the same address) of a command the control loop has not
//! answered yet is not queued again; a retry of one answered less than [`RETRY_WINDOW`] ago
//! gets the same COMMAND_ACK again.
//!
//! COMMAND_ACK carries no `result_param2`: the workspace builds `mavlink` without
//! `mav2-message-extensions` (enabling it changes the message structs every crate builds).
//! The reason of a [`CommandOutcome::Denied`] is therefore sent to the command's sender as a
//! STATUSTEXT `denied <COMMAND> reason <n>` just before the COMMAND_ACK `MAV_RESULT_DENIED`
//! ([`denial_text`], [`parse_denial`]).
//!
//! Telemetry destinations: `telemetry_to`, plus the source address of every verified message
//! whose MAVLink system id is `ground_system_id`, so a ground station, MAVProxy or pymavlink
//! session gets telemetry as soon as it sends anything (signed, when signing is on), e.g. its
//! own HEARTBEAT. A learned address is dropped after [`LEARNED_TIMEOUT`] without a message
//! from it (MAVProxy and `groundctl watch` send a HEARTBEAT every second); at most
//! [`MAX_LEARNED_DESTINATIONS`] are kept, a new one replacing the longest silent. A new
//! destination gets a HEARTBEAT, SYS_STATUS and the configuration identity at once, and a
//! HEARTBEAT from the ground station is answered at once with one of ours, to it alone.
//!
//! Floor frame to NED: the floor frame is right-handed (x, y on the floor, z up, heading
//! counter-clockwise from +x). It maps to MAVLink's local NED frame as
//! (x, y, up) → (north, east, down) = (x, −y, −up): LOCAL_POSITION_NED has `x = x_m`,
//! `y = −y_m`, `z = 0`, `vx = vx`, `vy = −vy`, and ATTITUDE has `yaw = −heading` (wrapped to
//! (−π, π]), `yawspeed = −rate`, roll and pitch 0.

use crate::params::{
    ParamServer, ParamSetAnswer, ParamSetRequest, param_name, param_value, pieces,
};
use crate::signing::{Signer, SigningRefusals, SigningSettings, Verdict};
use crossbeam_queue::ArrayQueue;
use mavlink::dialects::common::{
    ATTITUDE_DATA, COMMAND_ACK_DATA, COMMAND_LONG_DATA, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA,
    MavAutopilot, MavCmd, MavMessage, MavModeFlag, MavResult, MavSeverity, MavState,
    MavSysStatusSensor, MavType, NAMED_VALUE_FLOAT_DATA, NAMED_VALUE_INT_DATA, PARAM_SET_DATA,
    STATUSTEXT_DATA, SYS_STATUS_DATA,
};
use mavlink::{MavHeader, MavlinkReader, Message, write_v2_msg};
use rig_api::Timestamp;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The longest the link thread waits in `recv_from` before it looks at its queues, the
/// telemetry schedule and the stop flag again.
pub const MAX_RECV_WAIT: Duration = Duration::from_millis(5);

/// A retry of a command answered less than this long ago gets the same COMMAND_ACK again.
pub const RETRY_WINDOW: Duration = Duration::from_secs(2);

/// A command the control loop has not answered within this long is forgotten (a later retry
/// is queued again).
pub const UNANSWERED_TIMEOUT: Duration = Duration::from_secs(10);

/// Period of the STATUSTEXT and NAMED_VALUE_INT naming the shared configuration files.
pub const IDENTITY_PERIOD: Duration = Duration::from_secs(5);

/// Most telemetry destinations learned from senders, beyond `telemetry_to`.
pub const MAX_LEARNED_DESTINATIONS: usize = 8;

/// A learned telemetry destination silent this long is dropped.
pub const LEARNED_TIMEOUT: Duration = Duration::from_secs(30);

/// Most shared configuration parts in a [`ConfigIdentity`].
pub const MAX_SHARED_PARTS: usize = 4;

/// Most calibration values in a [`ConfigIdentity`].
pub const MAX_CALIBRATION_VALUES: usize = 8;

/// Capacity of the queues of commands, answers and peer heartbeats.
const QUEUE_CAPACITY: usize = 16;

/// Capacity of the STATUSTEXT queue.
const TEXT_QUEUE_CAPACITY: usize = 16;

/// Most commands remembered for deduplication.
const MAX_PENDING: usize = 64;

/// Largest datagram read; a MAVLink 2 frame is at most 280 bytes.
const DATAGRAM_BYTES: usize = 1024;

/// `MAV_COMP_ID_MISSIONPLANNER`, the ground station's component id.
pub const MISSION_PLANNER_COMPONENT: u8 = 190;

/// A string of at most `N` bytes in a fixed array: `Copy`, no allocation. Longer text is cut at
/// the last character boundary that fits.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct FixedStr<const N: usize> {
    bytes: [u8; N],
    len: usize,
}

impl<const N: usize> FixedStr<N> {
    /// The empty string.
    pub const EMPTY: FixedStr<N> = FixedStr {
        bytes: [0; N],
        len: 0,
    };

    /// `text`, cut to at most `N` bytes.
    pub fn new(text: &str) -> FixedStr<N> {
        let mut len = text.len().min(N);
        while !text.is_char_boundary(len) {
            len -= 1;
        }
        let mut bytes = [0u8; N];
        bytes[..len].copy_from_slice(&text.as_bytes()[..len]);
        FixedStr { bytes, len }
    }

    /// The text.
    pub fn as_str(&self) -> &str {
        // Always valid: cut at a character boundary of a `&str`.
        std::str::from_utf8(&self.bytes[..self.len]).unwrap_or("")
    }

    /// The bytes, zero-padded to `N`.
    pub fn padded(&self) -> [u8; N] {
        self.bytes
    }
}

impl<const N: usize> fmt::Debug for FixedStr<N> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Debug::fmt(self.as_str(), f)
    }
}

impl<const N: usize> fmt::Display for FixedStr<N> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The simulator's safety state, as the on-board program's state machine names it. The code
/// is the low byte of HEARTBEAT's `custom_mode`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[repr(u8)]
pub enum SafetyState {
    /// Starting up.
    Boot = 0,
    /// Ready, thrusters safe.
    Standby = 1,
    /// Armed, waiting for the start.
    Armed = 2,
    /// Flying the plan.
    Running = 3,
    /// Braking to rest.
    Braking = 4,
    /// Holding at rest after a fault or a hold command.
    SafeHold = 5,
    /// Aborted: valves closed.
    Abort = 6,
}

impl SafetyState {
    /// Every state, in code order.
    pub const ALL: [SafetyState; 7] = [
        SafetyState::Boot,
        SafetyState::Standby,
        SafetyState::Armed,
        SafetyState::Running,
        SafetyState::Braking,
        SafetyState::SafeHold,
        SafetyState::Abort,
    ];

    /// The state of a wire code, `None` for an unknown one.
    pub fn from_code(code: u8) -> Option<SafetyState> {
        SafetyState::ALL.get(usize::from(code)).copied()
    }

    /// The wire code.
    pub fn code(self) -> u8 {
        self as u8
    }

    /// Its name, for operators and logs.
    pub fn name(self) -> &'static str {
        match self {
            SafetyState::Boot => "boot",
            SafetyState::Standby => "standby",
            SafetyState::Armed => "armed",
            SafetyState::Running => "running",
            SafetyState::Braking => "braking",
            SafetyState::SafeHold => "safe-hold",
            SafetyState::Abort => "abort",
        }
    }

    /// HEARTBEAT's `system_status` for this state.
    pub fn mav_state(self) -> MavState {
        match self {
            SafetyState::Boot => MavState::MAV_STATE_BOOT,
            SafetyState::Standby | SafetyState::Armed => MavState::MAV_STATE_STANDBY,
            SafetyState::Running => MavState::MAV_STATE_ACTIVE,
            SafetyState::Braking => MavState::MAV_STATE_CRITICAL,
            SafetyState::SafeHold => MavState::MAV_STATE_EMERGENCY,
            SafetyState::Abort => MavState::MAV_STATE_FLIGHT_TERMINATION,
        }
    }

    /// Whether HEARTBEAT sets `MAV_MODE_FLAG_SAFETY_ARMED` (thrusters may fire).
    pub fn armed(self) -> bool {
        matches!(
            self,
            SafetyState::Armed | SafetyState::Running | SafetyState::Braking
        )
    }
}

/// The HEARTBEAT a simulator sends: `MAV_TYPE_GENERIC` (MAVLink has no type for a floor
/// simulator), `MAV_AUTOPILOT_GENERIC`, `base_mode` = `CUSTOM_MODE_ENABLED` (+ `SAFETY_ARMED`
/// when [`SafetyState::armed`]), `system_status` = [`SafetyState::mav_state`], `custom_mode` =
/// state code | reason << 8.
pub fn heartbeat(state: SafetyState, reason: u16) -> HEARTBEAT_DATA {
    let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    if state.armed() {
        base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    HEARTBEAT_DATA {
        custom_mode: u32::from(state.code()) | (u32::from(reason) << 8),
        mavtype: MavType::MAV_TYPE_GENERIC,
        autopilot: MavAutopilot::MAV_AUTOPILOT_GENERIC,
        base_mode,
        system_status: state.mav_state(),
        mavlink_version: 3,
    }
}

/// The state and reason a HEARTBEAT from [`heartbeat`] carries; `None` for an unknown code.
pub fn heartbeat_state(heartbeat: &HEARTBEAT_DATA) -> Option<(SafetyState, u16)> {
    let state = SafetyState::from_code((heartbeat.custom_mode & 0xff) as u8)?;
    Some((state, ((heartbeat.custom_mode >> 8) & 0xffff) as u16))
}

/// A command from the operator.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum OperatorCommand {
    /// Arm: the simulator may fire once started.
    Arm,
    /// Disarm.
    Disarm,
    /// Start the run at `at`, on the ground station's clock (its CLOCK_MONOTONIC, ns), carried
    /// in whole milliseconds.
    Start {
        /// Start time on the ground station's clock.
        at: Timestamp,
        /// The run's id, chosen by the ground station.
        run_id: u32,
    },
    /// Hold: to SafeHold (valves closed, reel braked) until re-armed.
    Hold,
    /// Abort: valves closed, reel braked, latched until the program restarts.
    Abort,
    /// A step test: the reference (or the tension command) steps by `amplitude_micro`
    /// millionths of the kind's unit (rad, m, N) from the next cycle on, while Running. The
    /// on-board program bounds the amplitude by its safety limits. Sent as `MAV_CMD_USER_1`
    /// with param1 = the kind's code and param2 = the amplitude in the kind's unit.
    StepTest {
        /// What steps.
        kind: StepKind,
        /// By how much, in millionths of rad, m or N.
        amplitude_micro: i32,
    },
}

/// What a step test steps.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum StepKind {
    /// The heading reference, rad.
    Heading,
    /// The position reference along the floor's x, m.
    PositionX,
    /// The position reference along the floor's y, m.
    PositionY,
    /// The tension command, N (formation mode).
    Tension,
}

impl StepKind {
    /// Every kind.
    pub const ALL: [StepKind; 4] = [
        StepKind::Heading,
        StepKind::PositionX,
        StepKind::PositionY,
        StepKind::Tension,
    ];

    /// Its code in param1.
    pub fn code(self) -> u8 {
        match self {
            StepKind::Heading => 1,
            StepKind::PositionX => 2,
            StepKind::PositionY => 3,
            StepKind::Tension => 4,
        }
    }

    /// The kind of a code.
    pub fn from_code(code: u8) -> Option<StepKind> {
        StepKind::ALL.into_iter().find(|k| k.code() == code)
    }

    /// Its name on the command line: heading, x, y, tension.
    pub fn name(self) -> &'static str {
        match self {
            StepKind::Heading => "heading",
            StepKind::PositionX => "x",
            StepKind::PositionY => "y",
            StepKind::Tension => "tension",
        }
    }

    /// Its unit.
    pub fn unit(self) -> &'static str {
        match self {
            StepKind::Heading => "rad",
            StepKind::PositionX | StepKind::PositionY => "m",
            StepKind::Tension => "N",
        }
    }
}

impl OperatorCommand {
    /// Its name, for operators and logs.
    pub fn name(&self) -> &'static str {
        match self {
            OperatorCommand::Arm => "ARM",
            OperatorCommand::Disarm => "DISARM",
            OperatorCommand::Start { .. } => "START",
            OperatorCommand::Hold => "HOLD",
            OperatorCommand::Abort => "ABORT",
            OperatorCommand::StepTest { .. } => "STEP_TEST",
        }
    }

    /// Its MAV_CMD.
    pub fn mav_cmd(&self) -> MavCmd {
        match self {
            OperatorCommand::Arm | OperatorCommand::Disarm => MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            OperatorCommand::Start { .. } => MavCmd::MAV_CMD_MISSION_START,
            OperatorCommand::Hold => MavCmd::MAV_CMD_DO_PAUSE_CONTINUE,
            OperatorCommand::Abort => MavCmd::MAV_CMD_DO_FLIGHTTERMINATION,
            OperatorCommand::StepTest { .. } => MavCmd::MAV_CMD_USER_1,
        }
    }
}

/// f32 holds every integer below 2^24 exactly.
const F32_EXACT: u64 = 1 << 24;

/// Largest start time `Start` can carry, ms (48 bits: 24 in param1, 24 in param2).
pub const MAX_START_MS: u64 = (1 << 48) - 1;

/// The COMMAND_LONG of `command`. `Start`: `at` in whole ms (truncated, at most
/// [`MAX_START_MS`]) as param1 = low 24 bits, param2 = the bits above; `run_id` as param3 =
/// low 16 bits, param4 = high 16 bits; all as f32 integers, which f32 holds exactly.
pub fn encode_command(
    command: OperatorCommand,
    target_system: u8,
    target_component: u8,
    confirmation: u8,
) -> COMMAND_LONG_DATA {
    let mut params = [0f32; 7];
    match command {
        OperatorCommand::Arm | OperatorCommand::Abort => params[0] = 1.0,
        OperatorCommand::Disarm | OperatorCommand::Hold => params[0] = 0.0,
        OperatorCommand::Start { at, run_id } => {
            let ms = (at.as_nanos() / 1_000_000).min(MAX_START_MS);
            params[0] = (ms % F32_EXACT) as f32;
            params[1] = (ms / F32_EXACT) as f32;
            params[2] = (run_id & 0xffff) as f32;
            params[3] = (run_id >> 16) as f32;
        }
        OperatorCommand::StepTest {
            kind,
            amplitude_micro,
        } => {
            params[0] = f32::from(kind.code());
            params[1] = (f64::from(amplitude_micro) * 1e-6) as f32;
        }
    }
    COMMAND_LONG_DATA {
        param1: params[0],
        param2: params[1],
        param3: params[2],
        param4: params[3],
        param5: params[4],
        param6: params[5],
        param7: params[6],
        command: command.mav_cmd(),
        target_system,
        target_component,
        confirmation,
    }
}

/// A param that must be a whole number below `limit`.
fn whole(param: f32, limit: u64) -> Option<u64> {
    if param.is_finite() && param >= 0.0 && param.fract() == 0.0 && (param as u64) < limit {
        Some(param as u64)
    } else {
        None
    }
}

/// The operator command a COMMAND_LONG carries ([`encode_command`]'s inverse), `None` for any
/// other command or params outside the encoding.
pub fn decode_command(message: &COMMAND_LONG_DATA) -> Option<OperatorCommand> {
    match message.command {
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM if message.param1 == 1.0 => Some(OperatorCommand::Arm),
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM if message.param1 == 0.0 => {
            Some(OperatorCommand::Disarm)
        }
        MavCmd::MAV_CMD_MISSION_START => {
            let low = whole(message.param1, F32_EXACT)?;
            let high = whole(message.param2, F32_EXACT)?;
            let run_low = whole(message.param3, 1 << 16)?;
            let run_high = whole(message.param4, 1 << 16)?;
            let ms = high * F32_EXACT + low;
            Some(OperatorCommand::Start {
                at: Timestamp::from_nanos(ms.saturating_mul(1_000_000)),
                run_id: ((run_high << 16) | run_low) as u32,
            })
        }
        MavCmd::MAV_CMD_DO_PAUSE_CONTINUE if message.param1 == 0.0 => Some(OperatorCommand::Hold),
        MavCmd::MAV_CMD_DO_FLIGHTTERMINATION if message.param1 == 1.0 => {
            Some(OperatorCommand::Abort)
        }
        MavCmd::MAV_CMD_USER_1 => {
            let kind = StepKind::from_code(whole(message.param1, 256)? as u8)?;
            let micro = f64::from(message.param2) * 1e6;
            if !micro.is_finite() || micro.abs() > f64::from(i32::MAX) {
                return None;
            }
            Some(OperatorCommand::StepTest {
                kind,
                amplitude_micro: micro.round() as i32,
            })
        }
        _ => None,
    }
}

/// The STATUSTEXT tag of the pieces naming the files a save writes ([`crate::params::pieces`]).
pub const FILES_TAG: &str = "files";
/// The tag of the pieces of a save's report.
pub const SAVED_TAG: &str = "saved";
/// The tag of the pieces of a failed save's reason.
pub const SAVE_FAILED_TAG: &str = "save failed";
/// A refused PARAM_SET's STATUSTEXT starts with this, then `<name>: <reason>` (short, to fit
/// 50 bytes with a 16-character name).
pub const PARAM_REFUSED_PREFIX: &str = "refused ";

/// The names of the on-board program's stop reasons, by code (HEARTBEAT custom mode bits
/// 8..24, denial STATUSTEXT): code k is `REASON_NAMES[k - 1]`, 0 is none. The program's
/// `SafeReason` is checked against this table by a test of its own.
pub const REASON_NAMES: [&str; 18] = [
    "StaleFix",
    "StaleGyro",
    "NearFloorEdge",
    "NonFinite",
    "ValveFault",
    "Shutdown",
    "ReelLost",
    "ReelFault",
    "TensionOutOfLimits",
    "LoopStalled",
    "OverrunStreak",
    "GroundLinkLost",
    "AirLow",
    "OperatorHold",
    "OperatorAbort",
    "PeerStopped",
    "BrakingTimeout",
    "TuningExcursion",
];

/// The denial reasons past the stop reasons: an arm or start refused in a state.
const REFUSAL_NAMES: [(u16, &str); 10] = [
    (101, "NotReady"),
    (102, "Aborted"),
    (103, "WrongState"),
    (104, "OtherRun"),
    (105, "PeersNotReady"),
    (106, "Unsynced"),
    (107, "TooFarAhead"),
    (108, "StepNotRunning"),
    (109, "StepTooLarge"),
    (110, "StepNotInThisMode"),
];

/// The name of a reason code: a stop reason, a refusal, or `None` for 0 and unknown codes.
pub fn reason_name(code: u16) -> Option<&'static str> {
    match code {
        0 => None,
        1..=18 => REASON_NAMES.get(usize::from(code) - 1).copied(),
        _ => REFUSAL_NAMES
            .iter()
            .find(|(c, _)| *c == code)
            .map(|(_, n)| *n),
    }
}

/// The STATUSTEXT sent just before a `MAV_RESULT_DENIED` COMMAND_ACK.
pub fn denial_text(command: MavCmd, reason: u16) -> FixedStr<50> {
    let mut text = FixedStr::<50>::EMPTY;
    let name = format_args!("denied {} reason {reason}", command_short_name(command));
    let mut writer = FixedWriter(&mut text);
    let _ = fmt::write(&mut writer, name);
    text
}

/// The command name and reason of a [`denial_text`].
pub fn parse_denial(text: &str) -> Option<(&str, u16)> {
    let rest = text.strip_prefix("denied ")?;
    let (name, reason) = rest.split_once(" reason ")?;
    Some((name, reason.trim().parse().ok()?))
}

/// `MAV_CMD_COMPONENT_ARM_DISARM` without the `MAV_CMD_` prefix, for [`denial_text`].
fn command_short_name(command: MavCmd) -> &'static str {
    match command {
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => "COMPONENT_ARM_DISARM",
        MavCmd::MAV_CMD_MISSION_START => "MISSION_START",
        MavCmd::MAV_CMD_DO_PAUSE_CONTINUE => "DO_PAUSE_CONTINUE",
        MavCmd::MAV_CMD_DO_FLIGHTTERMINATION => "DO_FLIGHTTERMINATION",
        _ => "COMMAND",
    }
}

/// `fmt::Write` into a [`FixedStr`], dropping what does not fit.
struct FixedWriter<'a, const N: usize>(&'a mut FixedStr<N>);

impl<const N: usize> fmt::Write for FixedWriter<'_, N> {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        let target = &mut *self.0;
        let mut len = s.len().min(N - target.len);
        while !s.is_char_boundary(len) {
            len -= 1;
        }
        target.bytes[target.len..target.len + len].copy_from_slice(&s.as_bytes()[..len]);
        target.len += len;
        Ok(())
    }
}

/// The `cfg` STATUSTEXT naming shared part `index` (0-based) of `count`:
/// `cfg <index+1>/<count> <name> <hash, 8 hex digits> <file>` (the file cut to fit 50 bytes).
pub fn identity_text(index: usize, count: usize, part: &PartHash) -> FixedStr<50> {
    let mut text = FixedStr::<50>::EMPTY;
    let _ = fmt::write(
        &mut FixedWriter(&mut text),
        format_args!(
            "cfg {}/{count} {} {:08x} {}",
            index + 1,
            part.name,
            part.hash,
            part.file
        ),
    );
    text
}

/// A parsed [`identity_text`]: (index 1-based, count, name, hash, file).
pub fn parse_identity_text(text: &str) -> Option<(usize, usize, &str, u32, &str)> {
    let rest = text.strip_prefix("cfg ")?;
    let mut words = rest.splitn(4, ' ');
    let (index, count) = words.next()?.split_once('/')?;
    let name = words.next()?;
    let hash = u32::from_str_radix(words.next()?, 16).ok()?;
    let file = words.next()?;
    Some((index.parse().ok()?, count.parse().ok()?, name, hash, file))
}

/// One shared configuration part the simulators must agree on: its short name (at most 8
/// bytes, e.g. `rig`, `gains`, `plan`; sent as NAMED_VALUE_INT `h_<name>`), the hash the
/// on-board program computed of it, and its file's base name (at most 24 bytes).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PartHash {
    /// Short name.
    pub name: FixedStr<8>,
    /// Hash of the part, as the on-board program computes it.
    pub hash: u32,
    /// The file's base name.
    pub file: FixedStr<24>,
}

/// One calibration value reported (NAMED_VALUE_FLOAT `c_<name>`), name at most 8 bytes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CalibrationValue {
    /// Short name.
    pub name: FixedStr<8>,
    /// The value, in the unit the on-board program documents for it.
    pub value: f32,
}

/// What configuration the simulator flies, reported to the ground station: fixed-size and
/// `Copy`. The on-board program computes the hashes; the link only carries them.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ConfigIdentity {
    /// The shared parts, in order; `None` slots unused.
    pub shared: [Option<PartHash>; MAX_SHARED_PARTS],
    /// The calibration values; `None` slots unused.
    pub calibration: [Option<CalibrationValue>; MAX_CALIBRATION_VALUES],
}

/// Why a part or value could not be added to a [`ConfigIdentity`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum IdentityError {
    /// All slots are taken.
    #[error("no room for {0:?}: all slots of the configuration identity are taken")]
    Full(String),
    /// The name is empty, longer than 8 bytes, or has a character outside `[A-Za-z0-9_-]`.
    #[error("name {0:?} must be 1 to 8 characters of A-Z, a-z, 0-9, _ or -")]
    BadName(String),
    /// The file name is empty, longer than 24 bytes, or has whitespace.
    #[error("file name {0:?} must be 1 to 24 bytes without whitespace")]
    BadFile(String),
}

fn check_name(name: &str) -> Result<FixedStr<8>, IdentityError> {
    if name.is_empty()
        || name.len() > 8
        || !name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
    {
        return Err(IdentityError::BadName(name.to_string()));
    }
    Ok(FixedStr::new(name))
}

impl ConfigIdentity {
    /// Add a shared part (setup time, not on the control loop).
    pub fn add_part(&mut self, name: &str, hash: u32, file: &str) -> Result<(), IdentityError> {
        let name_fixed = check_name(name)?;
        if file.is_empty() || file.len() > 24 || file.chars().any(char::is_whitespace) {
            return Err(IdentityError::BadFile(file.to_string()));
        }
        let slot = self
            .shared
            .iter_mut()
            .find(|s| s.is_none())
            .ok_or_else(|| IdentityError::Full(name.to_string()))?;
        *slot = Some(PartHash {
            name: name_fixed,
            hash,
            file: FixedStr::new(file),
        });
        Ok(())
    }

    /// Add a calibration value.
    pub fn add_calibration(&mut self, name: &str, value: f32) -> Result<(), IdentityError> {
        let name_fixed = check_name(name)?;
        let slot = self
            .calibration
            .iter_mut()
            .find(|s| s.is_none())
            .ok_or_else(|| IdentityError::Full(name.to_string()))?;
        *slot = Some(CalibrationValue {
            name: name_fixed,
            value,
        });
        Ok(())
    }

    /// The shared parts set.
    pub fn parts(&self) -> impl Iterator<Item = &PartHash> {
        self.shared.iter().flatten()
    }
}

/// Telemetry rates, Hz; each must be finite and positive.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TelemetryRates {
    /// HEARTBEAT (to the ground station and the peers); default 1 Hz.
    pub heartbeat_hz: f64,
    /// ATTITUDE; default 10 Hz.
    pub attitude_hz: f64,
    /// LOCAL_POSITION_NED; default 10 Hz.
    pub position_hz: f64,
    /// SYS_STATUS; default 1 Hz.
    pub sys_status_hz: f64,
    /// The NAMED_VALUE_FLOAT/INT values; default 5 Hz.
    pub values_hz: f64,
}

impl Default for TelemetryRates {
    fn default() -> Self {
        TelemetryRates {
            heartbeat_hz: 1.0,
            attitude_hz: 10.0,
            position_hz: 10.0,
            sys_status_hz: 1.0,
            values_hz: 5.0,
        }
    }
}

impl TelemetryRates {
    fn periods(&self) -> Result<[Duration; 5], CommandLinkError> {
        let mut out = [Duration::ZERO; 5];
        let rates = [
            self.heartbeat_hz,
            self.attitude_hz,
            self.position_hz,
            self.sys_status_hz,
            self.values_hz,
        ];
        for (period, hz) in out.iter_mut().zip(rates) {
            if !(hz.is_finite() && hz > 0.0 && hz <= 1000.0) {
                return Err(CommandLinkError::Config(
                    "telemetry rates must be positive and at most 1000 Hz",
                ));
            }
            *period = Duration::from_secs_f64(1.0 / hz);
        }
        Ok(out)
    }
}

/// Where the command link listens, whom it believes, and where its telemetry goes.
#[derive(Clone, Debug)]
pub struct CommandLinkConfig {
    /// Local UDP address to bind (the simulator's command socket).
    pub bind: SocketAddr,
    /// This simulator's id, also its MAVLink system id (1 to 254).
    pub simulator: u8,
    /// Its MAVLink component id (e.g. [`crate::ONBOARD_COMPUTER_COMPONENT`]).
    pub component_id: u8,
    /// COMMAND_LONG is accepted only from this MAVLink system id (255 for the ground station).
    pub ground_system_id: u8,
    /// The operator station(s) telemetry goes to; may be empty (senders are learned).
    pub telemetry_to: Vec<SocketAddr>,
    /// The other simulators: (system id, command socket). HEARTBEATs go to each; HEARTBEATs
    /// from these system ids are queued as [`PeerHeartbeat`]s.
    pub peers: Vec<(u8, SocketAddr)>,
    /// Telemetry rates.
    pub rates: TelemetryRates,
    /// The configuration flown, reported to the ground station.
    pub identity: ConfigIdentity,
}

/// Why the command link did not start.
#[derive(Debug, thiserror::Error)]
pub enum CommandLinkError {
    /// The local address could not be bound.
    #[error("cannot bind the command link to {addr}: {source}")]
    Bind {
        /// The address asked for.
        addr: SocketAddr,
        /// The socket error.
        source: std::io::Error,
    },
    /// The socket could not be set up.
    #[error("cannot set up the command link's socket: {0}")]
    Socket(std::io::Error),
    /// The link thread could not be spawned.
    #[error("cannot spawn the command link thread: {0}")]
    Spawn(std::io::Error),
    /// A field of the configuration is invalid.
    #[error("invalid command link configuration: {0}")]
    Config(&'static str),
}

/// A command queued for the control loop.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ReceivedCommand {
    /// Opaque; give it back to [`CommandPort::answer`].
    pub token: u64,
    /// The command.
    pub command: OperatorCommand,
    /// When the link thread received it, on the on-board clock (ns since the epoch; 0 before
    /// it).
    pub received: Timestamp,
}

/// The control loop's answer to a command.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum CommandOutcome {
    /// Done or will be done: `MAV_RESULT_ACCEPTED`.
    Accepted,
    /// Refused in this state: `MAV_RESULT_DENIED`, the reason sent as a STATUSTEXT
    /// ([`denial_text`]).
    Denied {
        /// The on-board program's reason code.
        reason: u16,
    },
    /// Not now, try again: `MAV_RESULT_TEMPORARILY_REJECTED`.
    TemporarilyRejected,
}

impl CommandOutcome {
    fn result(self) -> MavResult {
        match self {
            CommandOutcome::Accepted => MavResult::MAV_RESULT_ACCEPTED,
            CommandOutcome::Denied { .. } => MavResult::MAV_RESULT_DENIED,
            CommandOutcome::TemporarilyRejected => MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
        }
    }
}

/// A peer simulator's HEARTBEAT.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PeerHeartbeat {
    /// The peer's simulator (system) id.
    pub simulator: u8,
    /// Its safety state.
    pub state: SafetyState,
    /// Its reason code.
    pub reason: u16,
    /// When it was received, on the on-board clock.
    pub received: Timestamp,
}

/// STATUSTEXT severity.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Severity {
    /// `MAV_SEVERITY_EMERGENCY`.
    Emergency,
    /// `MAV_SEVERITY_ALERT`.
    Alert,
    /// `MAV_SEVERITY_CRITICAL`.
    Critical,
    /// `MAV_SEVERITY_ERROR`.
    Error,
    /// `MAV_SEVERITY_WARNING`.
    Warning,
    /// `MAV_SEVERITY_NOTICE`.
    Notice,
    /// `MAV_SEVERITY_INFO`.
    Info,
    /// `MAV_SEVERITY_DEBUG`.
    Debug,
}

impl Severity {
    fn mav(self) -> MavSeverity {
        match self {
            Severity::Emergency => MavSeverity::MAV_SEVERITY_EMERGENCY,
            Severity::Alert => MavSeverity::MAV_SEVERITY_ALERT,
            Severity::Critical => MavSeverity::MAV_SEVERITY_CRITICAL,
            Severity::Error => MavSeverity::MAV_SEVERITY_ERROR,
            Severity::Warning => MavSeverity::MAV_SEVERITY_WARNING,
            Severity::Notice => MavSeverity::MAV_SEVERITY_NOTICE,
            Severity::Info => MavSeverity::MAV_SEVERITY_INFO,
            Severity::Debug => MavSeverity::MAV_SEVERITY_DEBUG,
        }
    }
}

/// What the control loop publishes for telemetry; the newest published wins.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OnboardStatus {
    /// On-board time of this snapshot (ns since the epoch); `time_boot_ms` of the messages.
    pub time: Timestamp,
    /// Safety state.
    pub state: SafetyState,
    /// Reason code of the state (0 = none).
    pub reason: u16,
    /// The run being flown (0 = none).
    pub run_id: u32,
    /// Floor position x, m.
    pub x_m: f64,
    /// Floor position y, m.
    pub y_m: f64,
    /// Heading, rad, counter-clockwise from floor +x.
    pub heading_rad: f64,
    /// Floor velocity x, m/s.
    pub vx_m_s: f64,
    /// Floor velocity y, m/s.
    pub vy_m_s: f64,
    /// Yaw rate, rad/s, counter-clockwise positive.
    pub rate_rad_s: f64,
    /// Air left in the tank, fraction 0..1 (SYS_STATUS `battery_remaining` in %).
    pub air_left_fraction: f64,
    /// Tether tension, N, if measured.
    pub tension_n: Option<f64>,
    /// Tether reel paid-out length, m, if known.
    pub reel_length_m: Option<f64>,
    /// Valve duty over the last cycle, 0..1.
    pub valve_duty: f64,
    /// Ground-station clock offset (ground − on-board), ns, if converged.
    pub clock_offset_ns: Option<i64>,
    /// Messages refused by the ODOMETRY/TIMESYNC link so far.
    pub ground_link_refused: u64,
    /// Age of the newest position fix, s, if any.
    pub fix_age_s: Option<f64>,
    /// Whether the gyro reads healthy.
    pub gyro_healthy: bool,
    /// The reference the controllers fly towards: floor x, y (m) and heading (rad); the
    /// tuner's errors are reference minus estimate.
    pub reference: [f64; 3],
    /// The reel's tension set-point, N, where it has a reel in Tension mode.
    pub tension_cmd_n: Option<f64>,
    /// The force the valves deliver this cycle, N (magnitude in the floor plane).
    pub thrust_n: f64,
}

impl Default for OnboardStatus {
    fn default() -> Self {
        OnboardStatus {
            time: Timestamp::ZERO,
            state: SafetyState::Boot,
            reason: 0,
            run_id: 0,
            x_m: 0.0,
            y_m: 0.0,
            heading_rad: 0.0,
            vx_m_s: 0.0,
            vy_m_s: 0.0,
            rate_rad_s: 0.0,
            air_left_fraction: 0.0,
            tension_n: None,
            reel_length_m: None,
            valve_duty: 0.0,
            clock_offset_ns: None,
            ground_link_refused: 0,
            fix_age_s: None,
            gyro_healthy: false,
            reference: [0.0; 3],
            tension_cmd_n: None,
            thrust_n: 0.0,
        }
    }
}

/// A fix older than this is not counted as a healthy vision position in SYS_STATUS.
const VISION_HEALTHY_AGE_S: f64 = 1.0;

/// What the link thread has seen and done since the start.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct CommandLinkStats {
    /// Datagrams received, from anyone.
    pub datagrams: u64,
    /// Datagrams with no MAVLink message in them.
    pub refused_parse: u64,
    /// With signing on: messages not signed, dropped before decoding.
    pub refused_unsigned: u64,
    /// With signing on: messages signed with another key (or altered), dropped.
    pub refused_bad_signature: u64,
    /// With signing on: replayed or stale messages, dropped.
    pub refused_replay: u64,
    /// COMMAND_LONG from a system id other than `ground_system_id`.
    pub refused_system: u64,
    /// COMMAND_LONG addressed to another system or component.
    pub not_for_us: u64,
    /// Commands queued for the control loop.
    pub commands_queued: u64,
    /// HEARTBEATs sent at once because the published state changed.
    pub state_change_heartbeats: u64,
    /// Retries of a command already queued or answered, not queued again.
    pub commands_duplicate: u64,
    /// COMMAND_LONGs that are no operator command, answered `MAV_RESULT_UNSUPPORTED`.
    pub commands_unsupported: u64,
    /// Commands answered `MAV_RESULT_TEMPORARILY_REJECTED` because the queue (or the retry
    /// memory) was full.
    pub commands_queue_full: u64,
    /// Answers given for an unknown or forgotten token.
    pub answers_unknown: u64,
    /// Answers dropped because their queue was full.
    pub answers_dropped: u64,
    /// COMMAND_ACKs sent (including the repeats for retries).
    pub acks_sent: u64,
    /// Of those, repeats for retries of an answered command.
    pub acks_repeated: u64,
    /// Peer HEARTBEATs queued.
    pub peer_heartbeats: u64,
    /// Peer HEARTBEATs that pushed out the oldest queued one (the control loop not draining).
    pub peer_heartbeats_overwritten: u64,
    /// Peer HEARTBEATs with an unknown state code.
    pub peer_bad_state: u64,
    /// Other verified messages, ignored.
    pub ignored_messages: u64,
    /// Telemetry datagrams sent (one per message per destination).
    pub telemetry_sent: u64,
    /// STATUSTEXTs from the control loop sent.
    pub statustext_sent: u64,
    /// STATUSTEXTs dropped because their queue was full.
    pub statustext_dropped: u64,
    /// Telemetry destinations learned from senders.
    pub destinations_learned: u64,
    /// Learned destinations dropped: silent for [`LEARNED_TIMEOUT`], or replaced by a new
    /// one when [`MAX_LEARNED_DESTINATIONS`] were kept.
    pub destinations_dropped: u64,
    /// Failed sends.
    pub send_errors: u64,
    /// Socket errors from `recv_from` other than the timeout.
    pub recv_errors: u64,
    /// PARAM_VALUEs sent (lists, reads and the answers to sets).
    pub param_values_sent: u64,
    /// PARAM_SETs queued for the control loop.
    pub param_sets_queued: u64,
    /// PARAM_SETs refused (unknown name, out of range, or by the control loop).
    pub param_sets_refused: u64,
    /// Saves that wrote the files.
    pub param_saves: u64,
}

impl CommandLinkStats {
    /// Messages refused by signing verification, all reasons.
    pub fn refused_signing(&self) -> u64 {
        self.refused_unsigned + self.refused_bad_signature + self.refused_replay
    }
}

/// Decode the MAVLink frames of one datagram, each verified first when `signer` is given:
/// refused ones are counted in `refusals` and never decoded. Calls `on_message` for each
/// accepted message; returns the number of frames found (0: not MAVLink). Shared by the
/// command link and the ground station.
pub fn read_datagram(
    datagram: &[u8],
    signer: Option<&Signer>,
    refusals: &mut SigningRefusals,
    mut on_message: impl FnMut(MavHeader, MavMessage),
) -> usize {
    let mut reader = MavlinkReader::new(datagram);
    let mut frames = 0;
    while let Ok(frame) = reader.read_any_raw_message::<MavMessage>() {
        frames += 1;
        if let Some(signer) = signer {
            let verdict = signer.verify(&frame);
            if !refusals.count(verdict) {
                tracing::debug!(?verdict, "dropping a message that failed verification");
                continue;
            }
            debug_assert_eq!(verdict, Verdict::Accepted);
        }
        let Ok(message) = MavMessage::parse(frame.version(), frame.message_id(), frame.payload())
        else {
            break;
        };
        let header = MavHeader {
            system_id: frame.system_id(),
            component_id: frame.component_id(),
            sequence: frame.sequence(),
        };
        on_message(header, message);
    }
    frames
}

/// Encode `message` (signed when `signer` is given) into `out`, cleared first.
pub fn encode_message(
    out: &mut Vec<u8>,
    signer: Option<&Signer>,
    header: MavHeader,
    message: &MavMessage,
) -> std::io::Result<()> {
    out.clear();
    match signer {
        Some(signer) => signer.write(out, header, message),
        None => write_v2_msg(out, header, message),
    }
    .map(|_| ())
    .map_err(|e| std::io::Error::other(e.to_string()))
}

/// An answer on its way from the control loop to the link thread.
#[derive(Clone, Copy, Debug)]
struct Answer {
    token: u64,
    outcome: CommandOutcome,
}

/// The queues between the link thread and the control loop.
#[derive(Debug)]
struct Shared {
    commands: ArrayQueue<ReceivedCommand>,
    answers: ArrayQueue<Answer>,
    status: ArrayQueue<OnboardStatus>,
    texts: ArrayQueue<(Severity, FixedStr<50>)>,
    peers: ArrayQueue<PeerHeartbeat>,
    param_sets: ArrayQueue<ParamSetRequest>,
    param_answers: ArrayQueue<ParamSetAnswer>,
    answers_dropped: AtomicU64,
    texts_dropped: AtomicU64,
}

/// The running command link. Dropping it stops the thread.
#[derive(Debug)]
pub struct CommandLink {
    stop: Arc<AtomicBool>,
    published: Arc<Mutex<CommandLinkStats>>,
    thread: Option<JoinHandle<()>>,
    local_addr: SocketAddr,
}

/// The control loop's end of the command link. `Send`; every method is lock-free,
/// allocation-free and never blocks.
#[derive(Debug)]
pub struct CommandPort {
    shared: Arc<Shared>,
}

impl CommandPort {
    /// The oldest queued command, or `None` at once.
    pub fn next_command(&mut self) -> Option<ReceivedCommand> {
        self.shared.commands.pop()
    }

    /// Answer a command; the link thread sends the COMMAND_ACK to its sender. If the answer
    /// queue is full the answer is dropped and counted (the sender's retry is then queued
    /// again once the command is forgotten, after [`UNANSWERED_TIMEOUT`]).
    pub fn answer(&mut self, token: u64, outcome: CommandOutcome) {
        if self.shared.answers.push(Answer { token, outcome }).is_err() {
            self.shared.answers_dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Publish a status snapshot for telemetry; it replaces any not yet taken.
    pub fn publish(&mut self, status: &OnboardStatus) {
        let _ = self.shared.status.force_push(*status);
    }

    /// Queue a STATUSTEXT (cut to 50 bytes) for the telemetry destinations; dropped and
    /// counted if the queue is full.
    pub fn status_text(&mut self, severity: Severity, text: &str) {
        if self
            .shared
            .texts
            .push((severity, FixedStr::new(text)))
            .is_err()
        {
            self.shared.texts_dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// The oldest queued peer HEARTBEAT, or `None` at once.
    pub fn next_peer(&mut self) -> Option<PeerHeartbeat> {
        self.shared.peers.pop()
    }

    /// The oldest parameter set that passed the link's check, or `None` at once.
    pub fn next_param_set(&mut self) -> Option<ParamSetRequest> {
        self.shared.param_sets.pop()
    }

    /// Answer a parameter set; the link thread confirms it with a PARAM_VALUE (dropped and
    /// counted if the queue is full, as for commands).
    pub fn answer_param(&mut self, answer: ParamSetAnswer) {
        if self.shared.param_answers.push(answer).is_err() {
            self.shared.answers_dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

impl CommandLink {
    /// Validate `config`, bind the socket and start the link thread. `epoch` is the on-board
    /// clock's zero. With `Some(signing)` everything sent is signed and everything received
    /// must be signed with that key (and not replayed), or it is dropped and counted before it
    /// is decoded.
    pub fn start(
        config: CommandLinkConfig,
        signing: Option<SigningSettings>,
        epoch: Instant,
    ) -> Result<(CommandLink, CommandPort), CommandLinkError> {
        Self::start_with_params(config, signing, epoch, None)
    }

    /// [`CommandLink::start`], serving `params` over the parameter protocol
    /// ([`crate::params`]); without it PARAM_* messages are ignored and a save is unsupported.
    pub fn start_with_params(
        config: CommandLinkConfig,
        signing: Option<SigningSettings>,
        epoch: Instant,
        params: Option<Box<dyn ParamServer>>,
    ) -> Result<(CommandLink, CommandPort), CommandLinkError> {
        let periods = config.rates.periods()?;
        if config.simulator == 0 || config.simulator == 255 {
            return Err(CommandLinkError::Config("simulator must be 1 to 254"));
        }
        if config.ground_system_id == config.simulator {
            return Err(CommandLinkError::Config(
                "ground_system_id must differ from the simulator's id",
            ));
        }
        if config
            .peers
            .iter()
            .any(|&(id, _)| id == config.simulator || id == config.ground_system_id)
        {
            return Err(CommandLinkError::Config(
                "a peer has the simulator's or the ground station's system id",
            ));
        }
        let socket = UdpSocket::bind(config.bind).map_err(|source| CommandLinkError::Bind {
            addr: config.bind,
            source,
        })?;
        let local_addr = socket.local_addr().map_err(CommandLinkError::Socket)?;
        socket
            .set_read_timeout(Some(MAX_RECV_WAIT))
            .map_err(CommandLinkError::Socket)?;
        let shared = Arc::new(Shared {
            commands: ArrayQueue::new(QUEUE_CAPACITY),
            answers: ArrayQueue::new(QUEUE_CAPACITY),
            status: ArrayQueue::new(1),
            texts: ArrayQueue::new(TEXT_QUEUE_CAPACITY),
            peers: ArrayQueue::new(QUEUE_CAPACITY),
            param_sets: ArrayQueue::new(QUEUE_CAPACITY),
            param_answers: ArrayQueue::new(QUEUE_CAPACITY),
            answers_dropped: AtomicU64::new(0),
            texts_dropped: AtomicU64::new(0),
        });
        let stop = Arc::new(AtomicBool::new(false));
        let published = Arc::new(Mutex::new(CommandLinkStats::default()));
        let now = Instant::now();
        let mut worker = Worker {
            socket,
            config,
            periods,
            epoch,
            signer: signing.as_ref().map(Signer::new),
            shared: shared.clone(),
            published: published.clone(),
            stats: CommandLinkStats::default(),
            refusals: SigningRefusals::default(),
            out: Vec::with_capacity(DATAGRAM_BYTES),
            sequence: 0,
            pending: Vec::with_capacity(MAX_PENDING),
            next_token: 1,
            learned: Vec::with_capacity(MAX_LEARNED_DESTINATIONS),
            status: None,
            due: [now; 5],
            next_identity: now,
            params,
            param_pending: Vec::with_capacity(MAX_PENDING),
        };
        let stop_thread = stop.clone();
        let thread = std::thread::Builder::new()
            .name("command-link".into())
            .spawn(move || worker.run(&stop_thread))
            .map_err(CommandLinkError::Spawn)?;
        Ok((
            CommandLink {
                stop,
                published,
                thread: Some(thread),
                local_addr,
            },
            CommandPort { shared },
        ))
    }

    /// The bound address.
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// A copy of the counters (for a telemetry thread, not the control loop).
    pub fn stats(&self) -> CommandLinkStats {
        *self
            .published
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
    }

    /// Stop the thread and wait for it (about [`MAX_RECV_WAIT`]).
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            if thread.join().is_err() {
                tracing::error!("the command link thread panicked");
            }
        }
    }
}

impl Drop for CommandLink {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// A command remembered for deduplication and its ACK.
#[derive(Clone, Copy, Debug)]
struct Pending {
    token: u64,
    from: SocketAddr,
    command: MavCmd,
    params: [u32; 7],
    since: Instant,
    answered: Option<(CommandOutcome, Instant)>,
}

/// Indices into `Worker::due`/`periods`.
const HEARTBEAT: usize = 0;
const ATTITUDE: usize = 1;
const POSITION: usize = 2;
const SYS_STATUS: usize = 3;
const VALUES: usize = 4;

/// The link thread's state.
struct Worker {
    socket: UdpSocket,
    config: CommandLinkConfig,
    periods: [Duration; 5],
    epoch: Instant,
    signer: Option<Signer>,
    shared: Arc<Shared>,
    published: Arc<Mutex<CommandLinkStats>>,
    stats: CommandLinkStats,
    refusals: SigningRefusals,
    out: Vec<u8>,
    sequence: u8,
    pending: Vec<Pending>,
    next_token: u64,
    /// Senders learned as destinations, with when each was last heard.
    learned: Vec<(SocketAddr, Instant)>,
    /// The newest published status; `None` until the first.
    status: Option<OnboardStatus>,
    due: [Instant; 5],
    next_identity: Instant,
    /// The parameters served, if any.
    params: Option<Box<dyn ParamServer>>,
    /// Sets queued for the control loop: token, index, who asked.
    param_pending: Vec<(u64, u16, SocketAddr)>,
}

fn params_of(m: &COMMAND_LONG_DATA) -> [u32; 7] {
    [
        m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7,
    ]
    .map(f32::to_bits)
}

fn ms(t: Timestamp) -> u32 {
    (t.as_nanos() / 1_000_000) as u32
}

fn wrap_pi(a: f64) -> f64 {
    let w = a.rem_euclid(std::f64::consts::TAU);
    if w > std::f64::consts::PI {
        w - std::f64::consts::TAU
    } else {
        w
    }
}

impl Worker {
    fn onboard_now(&self) -> Timestamp {
        let elapsed = Instant::now().saturating_duration_since(self.epoch);
        Timestamp::from_nanos(u64::try_from(elapsed.as_nanos()).unwrap_or(u64::MAX))
    }

    fn run(&mut self, stop: &AtomicBool) {
        let mut buffer = [0u8; DATAGRAM_BYTES];
        while !stop.load(Ordering::Relaxed) {
            while let Some(answer) = self.shared.answers.pop() {
                self.on_answer(answer);
            }
            while let Some(answer) = self.shared.param_answers.pop() {
                self.on_param_answer(answer);
            }
            if let Some(status) = self.shared.status.pop() {
                // A change of state is told at once, to the peers above all: a formation
                // reacts to a stopped simulator within a cycle, not within a heartbeat period.
                if self.status.is_some_and(|old| old.state != status.state) {
                    self.due[HEARTBEAT] = Instant::now();
                    self.stats.state_change_heartbeats += 1;
                }
                self.status = Some(status);
            }
            while let Some((severity, text)) = self.shared.texts.pop() {
                let message = statustext(severity.mav(), &text);
                if self.send_telemetry(&message, false) {
                    self.stats.statustext_sent += 1;
                }
            }
            self.send_due_telemetry();
            self.forget_old();
            self.publish();
            match self.socket.recv_from(&mut buffer) {
                Ok((n, from)) => self.on_datagram(&buffer[..n], from),
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) => {}
                Err(e) => {
                    self.stats.recv_errors += 1;
                    tracing::warn!(error = %e, "command link receive error");
                    std::thread::sleep(MAX_RECV_WAIT);
                }
            }
        }
        self.publish();
    }

    fn publish(&mut self) {
        self.stats.refused_unsigned = self.refusals.unsigned;
        self.stats.refused_bad_signature = self.refusals.bad_signature;
        self.stats.refused_replay = self.refusals.replay;
        self.stats.answers_dropped = self.shared.answers_dropped.load(Ordering::Relaxed);
        self.stats.statustext_dropped = self.shared.texts_dropped.load(Ordering::Relaxed);
        *self
            .published
            .lock()
            .unwrap_or_else(PoisonError::into_inner) = self.stats;
    }

    fn encode(&mut self, message: &MavMessage) -> bool {
        let header = MavHeader {
            system_id: u32::from(self.config.simulator),
            component_id: self.config.component_id,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        if let Err(e) = encode_message(&mut self.out, self.signer.as_ref(), header, message) {
            self.stats.send_errors += 1;
            tracing::debug!(error = %e, "cannot encode a command link message");
            return false;
        }
        true
    }

    fn send_one(&mut self, message: &MavMessage, to: SocketAddr) -> bool {
        if !self.encode(message) {
            return false;
        }
        match self.socket.send_to(&self.out, to) {
            Ok(_) => true,
            Err(e) => {
                self.stats.send_errors += 1;
                tracing::debug!(error = %e, %to, "cannot send on the command link");
                false
            }
        }
    }

    /// Send to every telemetry destination (and the peers too if `peers`); `true` if it went
    /// to at least one.
    fn send_telemetry(&mut self, message: &MavMessage, peers: bool) -> bool {
        if !self.encode(message) {
            return false;
        }
        let mut sent = false;
        let peer_addrs = self.config.peers.iter().map(|&(_, a)| a);
        let targets = self
            .config
            .telemetry_to
            .iter()
            .copied()
            .chain(self.learned.iter().map(|&(a, _)| a))
            .chain(peer_addrs.filter(|_| peers));
        for to in targets {
            match self.socket.send_to(&self.out, to) {
                Ok(_) => {
                    self.stats.telemetry_sent += 1;
                    sent = true;
                }
                Err(e) => {
                    self.stats.send_errors += 1;
                    tracing::debug!(error = %e, %to, "cannot send telemetry");
                }
            }
        }
        sent
    }

    fn send_due_telemetry(&mut self) {
        let now = Instant::now();
        for kind in 0..self.due.len() {
            if now < self.due[kind] {
                continue;
            }
            self.due[kind] += self.periods[kind];
            if self.due[kind] <= now {
                // Fell behind: resume from now, no burst.
                self.due[kind] = now + self.periods[kind];
            }
            // Until the first status only HEARTBEATs go out, as Boot.
            let status = match (kind, self.status) {
                (_, Some(status)) => status,
                (HEARTBEAT, None) => OnboardStatus::default(),
                _ => continue,
            };
            match kind {
                HEARTBEAT => {
                    let m = MavMessage::HEARTBEAT(heartbeat(status.state, status.reason));
                    self.send_telemetry(&m, true);
                }
                ATTITUDE => {
                    self.send_telemetry(&attitude(&status), false);
                }
                POSITION => {
                    self.send_telemetry(&position(&status), false);
                }
                SYS_STATUS => {
                    let m = sys_status(&status, self.stats.refused_signing());
                    self.send_telemetry(&m, false);
                }
                VALUES => self.send_values(&status),
                _ => {}
            }
        }
        if now >= self.next_identity {
            self.next_identity = now + IDENTITY_PERIOD;
            self.send_identity();
        }
    }

    fn send_values(&mut self, status: &OnboardStatus) {
        let t = ms(status.time);
        let calibration = self.config.identity.calibration;
        for value in calibration.iter().flatten() {
            let mut name = FixedStr::<10>::EMPTY;
            let _ = fmt::write(
                &mut FixedWriter(&mut name),
                format_args!("c_{}", value.name),
            );
            self.send_telemetry(&named_float(t, name, value.value), false);
        }
        let floats = [
            ("tension", status.tension_n),
            ("reel_len", status.reel_length_m),
            (
                "offset_ms",
                status.clock_offset_ns.map(|ns| ns as f64 * 1e-6),
            ),
            ("fix_age", status.fix_age_s),
            ("air_left", Some(status.air_left_fraction)),
            ("ref_x", Some(status.reference[0])),
            ("ref_y", Some(status.reference[1])),
            ("ref_hdg", Some(status.reference[2])),
            ("tens_cmd", status.tension_cmd_n),
            ("thrust", Some(status.thrust_n)),
        ];
        for (name, value) in floats {
            if let Some(value) = value {
                self.send_telemetry(&named_float(t, FixedStr::new(name), value as f32), false);
            }
        }
        let ints = [
            ("run_id", status.run_id as i32),
            (
                "gl_refused",
                status.ground_link_refused.min(i32::MAX as u64) as i32,
            ),
            (
                "cl_refused",
                self.stats.refused_signing().min(i32::MAX as u64) as i32,
            ),
        ];
        for (name, value) in ints {
            self.send_telemetry(&named_int(t, FixedStr::new(name), value), false);
        }
        // Last of the burst: a ground station that has seen "duty" has seen the rest.
        self.send_telemetry(
            &named_float(t, FixedStr::new("duty"), status.valve_duty as f32),
            false,
        );
    }

    fn send_identity(&mut self) {
        let identity = self.config.identity;
        let count = identity.parts().count();
        let t = self.status.map(|s| ms(s.time)).unwrap_or(0);
        for (index, part) in identity.parts().enumerate() {
            let mut name = FixedStr::<10>::EMPTY;
            let _ = fmt::write(&mut FixedWriter(&mut name), format_args!("h_{}", part.name));
            self.send_telemetry(&named_int(t, name, part.hash as i32), false);
            let text = identity_text(index, count, part);
            self.send_telemetry(&statustext(MavSeverity::MAV_SEVERITY_INFO, &text), false);
        }
        // The files a save writes, so a station knows where this program's gains live.
        if let Some(files) = self.params.as_ref().map(|p| p.files()) {
            for piece in pieces(FILES_TAG, &files) {
                self.send_telemetry(
                    &statustext(MavSeverity::MAV_SEVERITY_INFO, &FixedStr::new(&piece)),
                    false,
                );
            }
        }
    }

    /// Forget answered commands past the retry window, unanswered ones past their timeout, and
    /// learned destinations silent too long.
    fn forget_old(&mut self) {
        let now = Instant::now();
        let before = self.learned.len();
        self.learned
            .retain(|&(_, heard)| now.saturating_duration_since(heard) < LEARNED_TIMEOUT);
        self.stats.destinations_dropped += (before - self.learned.len()) as u64;
        self.pending.retain(|p| match p.answered {
            Some((_, at)) => now.saturating_duration_since(at) < RETRY_WINDOW,
            None => now.saturating_duration_since(p.since) < UNANSWERED_TIMEOUT,
        });
    }

    fn send_ack(&mut self, to: SocketAddr, command: MavCmd, outcome: CommandOutcome) {
        if let CommandOutcome::Denied { reason } = outcome {
            let text = denial_text(command, reason);
            self.send_one(&statustext(MavSeverity::MAV_SEVERITY_WARNING, &text), to);
        }
        self.send_result(to, command, outcome.result());
    }

    fn send_result(&mut self, to: SocketAddr, command: MavCmd, result: MavResult) {
        let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA { command, result });
        if self.send_one(&ack, to) {
            self.stats.acks_sent += 1;
        }
    }

    fn on_answer(&mut self, answer: Answer) {
        let Some(index) = self
            .pending
            .iter()
            .position(|p| p.token == answer.token && p.answered.is_none())
        else {
            self.stats.answers_unknown += 1;
            return;
        };
        self.pending[index].answered = Some((answer.outcome, Instant::now()));
        let Pending { from, command, .. } = self.pending[index];
        self.send_ack(from, command, answer.outcome);
    }

    fn on_datagram(&mut self, datagram: &[u8], from: SocketAddr) {
        self.stats.datagrams += 1;
        let mut messages = Vec::new();
        let signer = self.signer.as_ref();
        let frames = read_datagram(datagram, signer, &mut self.refusals, |header, message| {
            messages.push((header, message));
        });
        if frames == 0 {
            self.stats.refused_parse += 1;
        }
        for (header, message) in messages {
            self.on_message(header, message, from);
        }
    }

    fn learn(&mut self, from: SocketAddr) {
        let now = Instant::now();
        if let Some(known) = self.learned.iter_mut().find(|(a, _)| *a == from) {
            known.1 = now;
            return;
        }
        if self.config.telemetry_to.contains(&from) {
            return;
        }
        if self.learned.len() >= MAX_LEARNED_DESTINATIONS {
            if let Some(oldest) = (0..self.learned.len()).min_by_key(|&i| self.learned[i].1) {
                self.learned.swap_remove(oldest);
                self.stats.destinations_dropped += 1;
            }
        }
        self.learned.push((from, now));
        self.stats.destinations_learned += 1;
        // A new listener is told the state and the configuration at once, not in up to 5 s.
        self.next_identity = now;
        self.due[HEARTBEAT] = now;
        self.due[SYS_STATUS] = now;
    }

    fn on_message(&mut self, header: MavHeader, message: MavMessage, from: SocketAddr) {
        let from_ground = header.system_id == u32::from(self.config.ground_system_id);
        if from_ground {
            self.learn(from);
        }
        match message {
            MavMessage::COMMAND_LONG(m) => {
                if !from_ground {
                    self.stats.refused_system += 1;
                    return;
                }
                let system_ok = m.target_system == 0 || m.target_system == self.config.simulator;
                let component_ok =
                    m.target_component == 0 || m.target_component == self.config.component_id;
                if !(system_ok && component_ok) {
                    self.stats.not_for_us += 1;
                    return;
                }
                self.on_command(&m, from);
            }
            MavMessage::PARAM_REQUEST_LIST(m) if from_ground => {
                if self.for_us(m.target_system, m.target_component) {
                    self.send_param_list(from);
                }
            }
            MavMessage::PARAM_REQUEST_READ(m) if from_ground => {
                if self.for_us(m.target_system, m.target_component) {
                    let index = match u16::try_from(m.param_index) {
                        Ok(i) => Some(i),
                        // -1: by name.
                        Err(_) => param_name(&m.param_id[..])
                            .and_then(|n| self.params.as_ref().and_then(|p| p.index_of(n))),
                    };
                    if let Some(index) = index {
                        self.send_param(index, Some(from));
                    }
                }
            }
            MavMessage::PARAM_SET(m) if from_ground => {
                if self.for_us(m.target_system, m.target_component) {
                    self.on_param_set(&m, from);
                }
            }
            MavMessage::HEARTBEAT(_) if from_ground => {
                // Answered at once, to the sender alone: a station asking for the state need
                // not wait for the next scheduled HEARTBEAT.
                let status = self.status.unwrap_or_default();
                let reply = MavMessage::HEARTBEAT(heartbeat(status.state, status.reason));
                if self.send_one(&reply, from) {
                    self.stats.telemetry_sent += 1;
                }
            }
            MavMessage::HEARTBEAT(h) => {
                let peer = self
                    .config
                    .peers
                    .iter()
                    .find(|&&(id, _)| u32::from(id) == header.system_id)
                    .map(|&(id, _)| id);
                let Some(simulator) = peer else {
                    self.stats.ignored_messages += 1;
                    return;
                };
                let Some((state, reason)) = heartbeat_state(&h) else {
                    self.stats.peer_bad_state += 1;
                    return;
                };
                let beat = PeerHeartbeat {
                    simulator,
                    state,
                    reason,
                    received: self.onboard_now(),
                };
                // The newest heartbeats matter: a full queue loses its oldest.
                if self.shared.peers.force_push(beat).is_some() {
                    self.stats.peer_heartbeats_overwritten += 1;
                }
                self.stats.peer_heartbeats += 1;
            }
            _ => self.stats.ignored_messages += 1,
        }
    }

    fn for_us(&mut self, system: u8, component: u8) -> bool {
        let ok = (system == 0 || system == self.config.simulator)
            && (component == 0 || component == self.config.component_id);
        if !ok {
            self.stats.not_for_us += 1;
        }
        ok
    }

    /// Every parameter, to the asker (a list is a burst of PARAM_VALUEs, index order).
    fn send_param_list(&mut self, to: SocketAddr) {
        let count = self.params.as_ref().map_or(0, |p| p.count());
        for index in 0..count {
            self.send_param(index, Some(to));
        }
    }

    /// One PARAM_VALUE, to `to` or to every telemetry destination.
    fn send_param(&mut self, index: u16, to: Option<SocketAddr>) {
        let Some(message) = self.params.as_deref().and_then(|p| param_value(p, index)) else {
            return;
        };
        let sent = match to {
            Some(to) => self.send_one(&message, to),
            None => self.send_telemetry(&message, false),
        };
        if sent {
            self.stats.param_values_sent += 1;
        }
    }

    fn refuse_param(&mut self, name: &str, reason: &str, to: SocketAddr) {
        self.stats.param_sets_refused += 1;
        let text = FixedStr::<50>::new(&format!("{PARAM_REFUSED_PREFIX}{name}: {reason}"));
        self.send_one(&statustext(MavSeverity::MAV_SEVERITY_WARNING, &text), to);
    }

    fn on_param_set(&mut self, m: &PARAM_SET_DATA, from: SocketAddr) {
        let Some(name) = param_name(&m.param_id[..]).map(str::to_string) else {
            self.refuse_param("?", "the id is not text", from);
            return;
        };
        let Some(server) = self.params.as_mut() else {
            self.refuse_param(&name, "this program serves no parameters", from);
            return;
        };
        let Some(index) = server.index_of(&name) else {
            self.refuse_param(&name, "unknown parameter", from);
            return;
        };
        let value = match server.check(index, m.param_value) {
            Ok(value) => value,
            Err(reason) => {
                self.refuse_param(&name, &reason, from);
                // The value unchanged, as the protocol answers a set it did not take.
                self.send_param(index, Some(from));
                return;
            }
        };
        if self.param_pending.len() >= MAX_PENDING {
            self.refuse_param(&name, "busy, try again", from);
            return;
        }
        let token = self.next_token;
        self.next_token += 1;
        let request = ParamSetRequest {
            token,
            index,
            value,
        };
        if self.shared.param_sets.push(request).is_err() {
            self.refuse_param(&name, "busy, try again", from);
            return;
        }
        self.stats.param_sets_queued += 1;
        self.param_pending.push((token, index, from));
    }

    fn on_param_answer(&mut self, answer: ParamSetAnswer) {
        let Some(at) = self.param_pending.iter().position(|p| p.0 == answer.token) else {
            self.stats.answers_unknown += 1;
            return;
        };
        let (_, index, from) = self.param_pending.swap_remove(at);
        match answer.result {
            Ok(value) => {
                if let Some(p) = self.params.as_mut() {
                    p.applied(index, value);
                }
                // To every listener, so a second station sees the change too.
                self.send_param(index, None);
                if !self.config.telemetry_to.contains(&from)
                    && !self.learned.iter().any(|(a, _)| *a == from)
                {
                    self.send_param(index, Some(from));
                }
            }
            Err(refused) => {
                let name = self
                    .params
                    .as_ref()
                    .and_then(|p| p.name(index))
                    .unwrap_or("?")
                    .to_string();
                self.refuse_param(&name, refused.reason, from);
                self.send_param(index, Some(from));
            }
        }
    }

    /// MAV_CMD_PREFLIGHT_STORAGE: param1 = 1 writes the applied parameters to their files.
    fn on_storage(&mut self, m: &COMMAND_LONG_DATA, from: SocketAddr) {
        let Some(server) = self.params.as_mut() else {
            self.send_result(from, m.command, MavResult::MAV_RESULT_UNSUPPORTED);
            return;
        };
        if m.param1 != 1.0 {
            // Reading back from storage would change every loop at once: restart instead.
            self.send_result(from, m.command, MavResult::MAV_RESULT_UNSUPPORTED);
            return;
        }
        match server.save() {
            Ok(saved) => {
                self.stats.param_saves += 1;
                for piece in pieces(SAVED_TAG, &saved) {
                    self.send_one(
                        &statustext(MavSeverity::MAV_SEVERITY_INFO, &FixedStr::new(&piece)),
                        from,
                    );
                }
                self.send_result(from, m.command, MavResult::MAV_RESULT_ACCEPTED);
            }
            Err(reason) => {
                for piece in pieces(SAVE_FAILED_TAG, &reason) {
                    self.send_one(
                        &statustext(MavSeverity::MAV_SEVERITY_ERROR, &FixedStr::new(&piece)),
                        from,
                    );
                }
                self.send_result(from, m.command, MavResult::MAV_RESULT_FAILED);
            }
        }
    }

    fn on_command(&mut self, m: &COMMAND_LONG_DATA, from: SocketAddr) {
        if m.command == MavCmd::MAV_CMD_PREFLIGHT_STORAGE {
            // On the link thread: a save writes files, which the control loop must not.
            self.on_storage(m, from);
            return;
        }
        let params = params_of(m);
        let same = |p: &Pending| p.from == from && p.command == m.command && p.params == params;
        if m.confirmation == 0 {
            // A first transmission is a new command, even if an equal one was answered a
            // moment ago (arm, hold, arm again): only a retry (confirmation > 0) is the same.
            self.pending.retain(|p| !(same(p) && p.answered.is_some()));
        }
        let known = self.pending.iter().find(|p| same(p)).copied();
        if let Some(pending) = known {
            self.stats.commands_duplicate += 1;
            if let Some((outcome, _)) = pending.answered {
                self.stats.acks_repeated += 1;
                self.send_ack(from, pending.command, outcome);
            }
            return;
        }
        let Some(command) = decode_command(m) else {
            self.stats.commands_unsupported += 1;
            self.send_result(from, m.command, MavResult::MAV_RESULT_UNSUPPORTED);
            return;
        };
        if self.pending.len() >= MAX_PENDING {
            self.stats.commands_queue_full += 1;
            self.send_result(from, m.command, MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
            return;
        }
        let token = self.next_token;
        self.next_token += 1;
        let received = ReceivedCommand {
            token,
            command,
            received: self.onboard_now(),
        };
        if self.shared.commands.push(received).is_err() {
            self.stats.commands_queue_full += 1;
            self.send_result(from, m.command, MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
            return;
        }
        self.stats.commands_queued += 1;
        self.pending.push(Pending {
            token,
            from,
            command: m.command,
            params,
            since: Instant::now(),
            answered: None,
        });
    }
}

fn statustext(severity: MavSeverity, text: &FixedStr<50>) -> MavMessage {
    MavMessage::STATUSTEXT(STATUSTEXT_DATA {
        severity,
        text: text.padded().into(),
    })
}

fn named_float(time_boot_ms: u32, name: FixedStr<10>, value: f32) -> MavMessage {
    MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
        time_boot_ms,
        value,
        name: name.padded().into(),
    })
}

fn named_int(time_boot_ms: u32, name: FixedStr<10>, value: i32) -> MavMessage {
    MavMessage::NAMED_VALUE_INT(NAMED_VALUE_INT_DATA {
        time_boot_ms,
        value,
        name: name.padded().into(),
    })
}

/// ATTITUDE of a status (floor frame to NED, see the module docs).
pub fn attitude(status: &OnboardStatus) -> MavMessage {
    MavMessage::ATTITUDE(ATTITUDE_DATA {
        time_boot_ms: ms(status.time),
        roll: 0.0,
        pitch: 0.0,
        yaw: wrap_pi(-status.heading_rad) as f32,
        rollspeed: 0.0,
        pitchspeed: 0.0,
        yawspeed: (-status.rate_rad_s) as f32,
    })
}

/// LOCAL_POSITION_NED of a status (floor frame to NED, see the module docs).
pub fn position(status: &OnboardStatus) -> MavMessage {
    MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        time_boot_ms: ms(status.time),
        x: status.x_m as f32,
        y: (-status.y_m) as f32,
        z: 0.0,
        vx: status.vx_m_s as f32,
        vy: (-status.vy_m_s) as f32,
        vz: 0.0,
    })
}

/// SYS_STATUS of a status: gyro and vision position present and enabled, healthy when the
/// gyro reads healthy / the newest fix is under 1 s old; `battery_remaining` = air left in %,
/// voltage and current unknown; `errors_comm` = messages the command link refused.
pub fn sys_status(status: &OnboardStatus, refused: u64) -> MavMessage {
    let sensors = MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_GYRO
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_VISION_POSITION;
    let mut health = MavSysStatusSensor::empty();
    if status.gyro_healthy {
        health |= MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_GYRO;
    }
    if status.fix_age_s.is_some_and(|a| a < VISION_HEALTHY_AGE_S) {
        health |= MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_VISION_POSITION;
    }
    let air = status.air_left_fraction;
    let battery_remaining = if air.is_finite() {
        (air * 100.0).round().clamp(0.0, 100.0) as i8
    } else {
        -1
    };
    MavMessage::SYS_STATUS(SYS_STATUS_DATA {
        onboard_control_sensors_present: sensors,
        onboard_control_sensors_enabled: sensors,
        onboard_control_sensors_health: health,
        load: 0,
        voltage_battery: u16::MAX,
        current_battery: -1,
        drop_rate_comm: 0,
        errors_comm: refused.min(u64::from(u16::MAX)) as u16,
        errors_count1: 0,
        errors_count2: 0,
        errors_count3: 0,
        errors_count4: 0,
        battery_remaining,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn start_round_trips_through_f32_params() {
        for (ms, run_id) in [
            (0u64, 0u32),
            (1, 1),
            (F32_EXACT - 1, 0xffff),
            (F32_EXACT, 0x1_0000),
            (123_456_789_012, 0xdead_beef),
            (u64::MAX / 1_000_000, u32::MAX),
        ] {
            let command = OperatorCommand::Start {
                at: Timestamp::from_nanos(ms * 1_000_000),
                run_id,
            };
            let wire = encode_command(command, 2, 0, 0);
            assert_eq!(decode_command(&wire), Some(command), "ms {ms} run {run_id}");
        }
        // Sub-millisecond parts are dropped, not rounded up.
        let wire = encode_command(
            OperatorCommand::Start {
                at: Timestamp::from_nanos(5_999_999),
                run_id: 7,
            },
            1,
            0,
            0,
        );
        assert_eq!(
            decode_command(&wire),
            Some(OperatorCommand::Start {
                at: Timestamp::from_nanos(5_000_000),
                run_id: 7
            })
        );
    }

    #[test]
    fn other_commands_round_trip_and_junk_is_refused() {
        for command in [
            OperatorCommand::Arm,
            OperatorCommand::Disarm,
            OperatorCommand::Hold,
            OperatorCommand::Abort,
        ] {
            assert_eq!(
                decode_command(&encode_command(command, 1, 0, 3)),
                Some(command)
            );
        }
        let mut wire = encode_command(OperatorCommand::Arm, 1, 0, 0);
        wire.param1 = 2.0;
        assert_eq!(decode_command(&wire), None);
        let mut wire = encode_command(
            OperatorCommand::Start {
                at: Timestamp::ZERO,
                run_id: 1,
            },
            1,
            0,
            0,
        );
        wire.param1 = 0.5;
        assert_eq!(decode_command(&wire), None);
        wire.param1 = f32::NAN;
        assert_eq!(decode_command(&wire), None);
        wire.command = MavCmd::MAV_CMD_NAV_LAND;
        assert_eq!(decode_command(&wire), None);
    }

    #[test]
    fn heartbeat_round_trips_every_state() {
        for state in SafetyState::ALL {
            assert_eq!(SafetyState::from_code(state.code()), Some(state));
            let h = heartbeat(state, 0xbeef);
            assert_eq!(heartbeat_state(&h), Some((state, 0xbeef)));
            assert_eq!(h.system_status, state.mav_state());
            assert_eq!(
                h.base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
                state.armed()
            );
        }
        assert_eq!(SafetyState::from_code(7), None);
    }

    #[test]
    fn texts_round_trip() {
        let text = denial_text(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 513);
        assert_eq!(
            parse_denial(text.as_str()),
            Some(("COMPONENT_ARM_DISARM", 513))
        );
        let part = PartHash {
            name: FixedStr::new("gains"),
            hash: 0x1a2b3c4d,
            file: FixedStr::new("gains-tuned.toml"),
        };
        let text = identity_text(1, 3, &part);
        assert_eq!(text.as_str(), "cfg 2/3 gains 1a2b3c4d gains-tuned.toml");
        assert_eq!(
            parse_identity_text(text.as_str()),
            Some((2, 3, "gains", 0x1a2b3c4d, "gains-tuned.toml"))
        );
        assert_eq!(FixedStr::<2>::new("aé").as_str(), "a");
    }

    #[test]
    fn floor_to_ned() {
        let status = OnboardStatus {
            x_m: 1.0,
            y_m: 2.0,
            vy_m_s: 0.5,
            heading_rad: 0.25,
            rate_rad_s: 0.1,
            ..OnboardStatus::default()
        };
        let MavMessage::LOCAL_POSITION_NED(p) = position(&status) else {
            panic!("not a position");
        };
        assert_eq!((p.x, p.y, p.vy), (1.0, -2.0, -0.5));
        let MavMessage::ATTITUDE(a) = attitude(&status) else {
            panic!("not an attitude");
        };
        assert_eq!((a.yaw, a.yawspeed), (-0.25, -0.1));
    }
}
