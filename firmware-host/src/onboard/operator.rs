//! The operator's side of a flight, on the control thread: commands from `groundctl` applied
//! between cycles and answered, the other simulators' heartbeats handed to the safety
//! monitor, the ground station's heartbeat watched, and the state, pose, reel and air
//! published for telemetry, with every state change as a STATUSTEXT (docs/safety.md).
//!
//! Nothing here allocates, locks or waits: the command link's port is lock-free queues, the
//! ground link's clock map is atomics, and STATUSTEXT is formatted into a stack buffer.

use super::config::OnboardConfig;
use super::identity::Identity;
use super::params::ParamStore;
use crate::events::{EventKind, FswEvent};
use crate::fsw::FlightSoftware;
use crate::fsw::StepAxis;
use crate::hw::clock::START_AT_MAX_AHEAD;
use crate::safety::{Command, Mode};
use core::fmt::Write as _;
use ground_link::command::StepKind;
use ground_link::command::{
    CommandLink, CommandLinkConfig, CommandOutcome, CommandPort, ConfigIdentity, OnboardStatus,
    OperatorCommand, SafetyState, Severity, TelemetryRates,
};
use ground_link::params::{ParamSetAnswer, ParamSetRefused};
use ground_link::signing::SigningSettings;
use ground_link::{ClockMap, ONBOARD_COMPUTER_COMPONENT};
use rig_api::THRUSTER_COUNT;
use std::time::Instant;

/// A start time that cannot be put on the on-board clock yet (TIMESYNC has not converged):
/// the denial's reason code.
pub const REFUSED_UNSYNCED: u16 = 106;
/// A start time more than [`START_AT_MAX_AHEAD`] ahead: the denial's reason code.
pub const REFUSED_TOO_FAR_AHEAD: u16 = 107;

/// Why the command link could not start.
#[derive(Debug, thiserror::Error)]
pub enum OperatorError {
    /// The configuration identity does not fit the link's table.
    #[error("configuration identity: {0}")]
    Identity(#[from] ground_link::command::IdentityError),
    /// The link itself.
    #[error(transparent)]
    Link(#[from] ground_link::command::CommandLinkError),
}

/// The command link and what the control thread needs of the ground link.
#[derive(Debug)]
pub(crate) struct OperatorLink {
    link: CommandLink,
    port: CommandPort,
    clock: ClockMap,
    watch_ground_heartbeat: bool,
    /// `PARAMS` index of each served parameter index.
    param_table: Vec<usize>,
}

/// The shared parts and calibrations in the command link's fixed-size form.
fn config_identity(identity: &Identity) -> Result<ConfigIdentity, OperatorError> {
    let mut out = ConfigIdentity::default();
    for part in &identity.shared {
        out.add_part(part.name, part.hash, &part.file)?;
    }
    for (name, value) in &identity.calibration {
        // The table holds what fits; the shared parts are what the arm check needs.
        if out.add_calibration(name, *value).is_err() {
            break;
        }
    }
    Ok(out)
}

impl OperatorLink {
    /// Start the command link of the on-board file's `[command_link]`, if it has one.
    pub(crate) fn start(
        onboard: &OnboardConfig,
        identity: &Identity,
        signing: Option<SigningSettings>,
        clock: ClockMap,
        instant: Instant,
        params: ParamStore,
    ) -> Result<Option<OperatorLink>, OperatorError> {
        let Some(c) = &onboard.command_link else {
            return Ok(None);
        };
        let config = CommandLinkConfig {
            bind: c.bind,
            simulator: onboard.simulator,
            component_id: ONBOARD_COMPUTER_COMPONENT,
            ground_system_id: onboard.ground_link.ground_system_id,
            telemetry_to: c.telemetry_to.clone(),
            peers: c.peers.iter().map(|p| (p.id, p.address)).collect(),
            rates: TelemetryRates::default(),
            identity: config_identity(identity)?,
        };
        let param_table = params.table_indices();
        let (link, mut port) =
            CommandLink::start_with_params(config, signing, instant, Some(Box::new(params)))?;
        tracing::info!(bind = %link.local_addr(), "command link up");
        // The build flown, once at start (e.g. `firmware-host 0.1.0 (abc1234)`).
        port.status_text(Severity::Info, &format!("firmware-host {}", crate::VERSION));
        Ok(Some(OperatorLink {
            link,
            port,
            clock,
            watch_ground_heartbeat: c.watch_ground_heartbeat,
            param_table,
        }))
    }

    /// The peers to watch and the ground heartbeat, set once before the first cycle.
    pub(crate) fn prepare(&self, onboard: &OnboardConfig, fsw: &mut FlightSoftware) {
        if let Some(c) = &onboard.command_link {
            if fsw.is_formation() && !c.peers.is_empty() {
                let mut ids = [0u8; 8];
                let n = c.peers.len().min(ids.len());
                for (slot, p) in ids.iter_mut().zip(&c.peers) {
                    *slot = p.id;
                }
                fsw.watch_peers(&ids[..n]);
            }
            if c.watch_ground_heartbeat {
                fsw.watch_ground_heartbeat();
            }
        }
    }

    /// Before a cycle: the ground station's heartbeat, the peers' states, then the operator's
    /// commands, each answered.
    pub(crate) fn before_cycle(&mut self, fsw: &mut FlightSoftware) {
        if self.watch_ground_heartbeat {
            if let Some(t) = self.clock.last_heartbeat() {
                fsw.on_ground_heartbeat(t);
            }
        }
        while let Some(peer) = self.port.next_peer() {
            fsw.on_peer(peer.simulator, peer.state.code(), peer.received);
        }
        while let Some(received) = self.port.next_command() {
            let outcome = self.apply(fsw, received.command);
            // The state the command left is published before its ACK goes out, so a ground
            // station that asks right after the ACK is told the new state.
            self.after_cycle(fsw);
            self.port.answer(received.token, outcome);
        }
        // Parameter sets, checked by the link thread already: applied here, between two
        // cycles, so a loop sees a change from its next cycle on.
        while let Some(set) = self.port.next_param_set() {
            let result = match self.param_table.get(usize::from(set.index)) {
                Some(&index) => fsw
                    .set_param(index, set.value)
                    .map(|applied| applied.new)
                    .map_err(|r| ParamSetRefused {
                        code: r.code(),
                        reason: r.describe(),
                    }),
                None => Err(ParamSetRefused {
                    code: 1,
                    reason: "unknown parameter",
                }),
            };
            self.port.answer_param(ParamSetAnswer {
                token: set.token,
                result,
            });
        }
    }

    fn apply(&self, fsw: &mut FlightSoftware, command: OperatorCommand) -> CommandOutcome {
        let command = match command {
            OperatorCommand::Arm => Command::Arm,
            OperatorCommand::Disarm => Command::Disarm,
            OperatorCommand::Hold => Command::Hold,
            OperatorCommand::Abort => Command::Abort,
            OperatorCommand::StepTest {
                kind,
                amplitude_micro,
            } => {
                let axis = match kind {
                    StepKind::Heading => StepAxis::Heading,
                    StepKind::PositionX => StepAxis::X,
                    StepKind::PositionY => StepAxis::Y,
                    StepKind::Tension => StepAxis::Tension,
                };
                return match fsw.step_test(axis, f64::from(amplitude_micro) * 1e-6) {
                    Ok(()) => CommandOutcome::Accepted,
                    Err(refusal) => CommandOutcome::Denied {
                        reason: refusal.code(),
                    },
                };
            }
            OperatorCommand::Start { at, run_id } => match self.clock.to_onboard(at) {
                // Further ahead than `fly --start-at` takes: more likely clocks that disagree
                // than a plan.
                Some(at)
                    if at.secs_since(rig_api::Timestamp::from_secs_f64(fsw.telemetry().time_s))
                        > START_AT_MAX_AHEAD.as_secs_f64() =>
                {
                    return CommandOutcome::Denied {
                        reason: REFUSED_TOO_FAR_AHEAD,
                    };
                }
                Some(at) => Command::Start { at, run_id },
                None => {
                    return CommandOutcome::Denied {
                        reason: REFUSED_UNSYNCED,
                    };
                }
            },
        };
        match fsw.command(command) {
            Ok(()) => CommandOutcome::Accepted,
            Err(refusal) => CommandOutcome::Denied {
                reason: refusal.code(),
            },
        }
    }

    /// After a cycle: publish the status for telemetry.
    pub(crate) fn after_cycle(&mut self, fsw: &FlightSoftware) {
        let t = fsw.telemetry();
        let cycle_s = fsw.cycle_period().as_secs_f64();
        let open_s: f64 = t.valves.on_time.iter().map(|d| d.as_secs_f64()).sum();
        let status = OnboardStatus {
            time: rig_api::Timestamp::from_secs_f64(t.time_s),
            // The state now, which a command may have changed since the cycle's record.
            state: SafetyState::from_code(fsw.mode().code()).unwrap_or(SafetyState::Abort),
            reason: fsw.safe_reason().map_or(0, |r| r.code()),
            run_id: fsw.run_id(),
            x_m: t.estimate.x_m,
            y_m: t.estimate.y_m,
            heading_rad: t.estimate.heading_rad,
            vx_m_s: t.estimate.vx_m_s,
            vy_m_s: t.estimate.vy_m_s,
            rate_rad_s: t.estimate.rate_rad_s,
            air_left_fraction: t.air_left_fraction,
            tension_n: t.reel_state.map(|r| r.outer_tension_n),
            reel_length_m: t.reel_state.map(|r| r.length_m),
            valve_duty: if cycle_s > 0.0 {
                open_s / (cycle_s * THRUSTER_COUNT as f64)
            } else {
                0.0
            },
            clock_offset_ns: self.clock.offset_ns(),
            ground_link_refused: self.clock.refused(),
            fix_age_s: t.fix_age_s,
            gyro_healthy: !matches!(t.safe_reason, Some(crate::SafeReason::StaleGyro))
                && t.mode != Mode::Boot,
            reference: [t.reference.x_m, t.reference.y_m, t.reference.heading_rad],
            tension_cmd_n: t
                .reel_setpoint
                .filter(|s| s.mode == rig_api::ReelMode::Tension)
                .map(|s| s.tension_n),
            thrust_n: t.delivered.fx_n.hypot(t.delivered.fy_n),
        };
        self.port.publish(&status);
    }

    /// An event of the cycle: a state change goes out as a STATUSTEXT with its reason.
    pub(crate) fn on_event(&mut self, event: &FswEvent) {
        let EventKind::ModeChanged { from, to, reason } = event.kind else {
            return;
        };
        let mut text = TextBuffer::default();
        let _ = match reason {
            Some(r) => write!(text, "{from:?}->{to:?}: {r:?}"),
            None => write!(text, "{from:?}->{to:?}"),
        };
        let severity = match (to, reason) {
            (
                _,
                Some(
                    crate::SafeReason::OperatorHold
                    | crate::SafeReason::OperatorAbort
                    | crate::SafeReason::Shutdown,
                ),
            ) => Severity::Notice,
            (Mode::Abort, _) => Severity::Critical,
            (Mode::Braking | Mode::SafeHold, _) => Severity::Error,
            _ => Severity::Info,
        };
        self.port.status_text(severity, text.as_str());
    }

    /// Stop the link thread.
    pub(crate) fn stop(self) {
        self.link.stop();
    }
}

/// A STATUSTEXT's 50 bytes, written without allocating; longer text is cut.
struct TextBuffer {
    bytes: [u8; 50],
    len: usize,
}

impl Default for TextBuffer {
    fn default() -> Self {
        TextBuffer {
            bytes: [0; 50],
            len: 0,
        }
    }
}

impl TextBuffer {
    fn as_str(&self) -> &str {
        core::str::from_utf8(&self.bytes[..self.len]).unwrap_or("")
    }
}

impl core::fmt::Write for TextBuffer {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        for c in s.chars() {
            let mut buf = [0u8; 4];
            let encoded = c.encode_utf8(&mut buf);
            if self.len + encoded.len() > self.bytes.len() {
                return Ok(());
            }
            self.bytes[self.len..self.len + encoded.len()].copy_from_slice(encoded.as_bytes());
            self.len += encoded.len();
        }
        Ok(())
    }
}
