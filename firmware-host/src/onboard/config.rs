//! The on-board PC's own file (`configs/onboard/sim<N>.toml`): what differs from one
//! simulator's PC to the next. Parsed as strictly as the rig files: unknown keys are
//! errors, values are checked, every problem is reported with its key.
//!
//! Every setting has one home: the reel's baud rate and slave id stay in `rig.toml
//! [reel.link]`, the gyro's message rate in `rig.toml [gyro]`; this file says only which
//! port, socket, address or line each device is on. Relative paths are relative to the
//! directory of this file.

pub use crate::hw::gpio::{HeartbeatLine, ValveOutputs};
use serde::{Deserialize, Serialize};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use testbed_config::{ConfigError, Problem};

/// The whole file.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct OnboardConfig {
    /// The simulator this PC flies (its id in `rig.toml [[simulators]]`).
    pub simulator: u8,
    /// The rig file.
    pub rig: PathBuf,
    /// The gains file.
    pub gains: PathBuf,
    /// This simulator's formation profile (`profile-sim<N>.csv` from the planner); give
    /// either this or `[reference]`.
    #[serde(default)]
    pub profile: Option<PathBuf>,
    /// A hold or slew to fly instead of a profile (a single simulator without a tether, as
    /// in the `station-keep` and `slew` scenarios).
    #[serde(default)]
    pub reference: Option<OnboardReference>,
    /// Where each run's flight log (`flight-<start>.mcap`) goes.
    pub log_dir: PathBuf,
    /// The valve outputs.
    pub valves: ValveBackend,
    /// The watchdog heartbeat output.
    pub heartbeat: HeartbeatBackend,
    /// The fibre-optic gyro's serial line.
    pub gyro: GyroPort,
    /// The reel controller's RS-485 line; absent on a simulator without a reel.
    #[serde(default)]
    pub reel: Option<ReelPort>,
    /// The MAVLink link to the ground station.
    pub ground_link: GroundLinkSettings,
    /// The operator's command and telemetry link (`groundctl`), and the formation's
    /// heartbeats; absent: no operator commands, telemetry or peer watch.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub command_link: Option<CommandLinkSettings>,
    /// How the flight starts: `"operator"` (the default: only `groundctl arm` and `start`,
    /// which needs `[command_link]`) or `"at-epoch"` (armed and started by itself at the
    /// program's start, or at `fly --start-at`).
    #[serde(default)]
    pub start: StartMode,
    /// Real-time scheduling and memory.
    pub realtime: RealtimeConfig,
}

/// How a flight starts (`start` in the on-board file).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum StartMode {
    /// Only the operator arms and starts.
    #[default]
    Operator,
    /// Armed and started at the on-board epoch once the sensors are live.
    AtEpoch,
}

/// The command link: a UDP socket of its own for the operator's ground station and the other
/// simulators (ground-link `command`; docs/safety.md).
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct CommandLinkSettings {
    /// Local UDP address commands arrive on.
    pub bind: SocketAddr,
    /// Where telemetry goes (the operator's station); anyone who sends a signed message is
    /// added.
    #[serde(default)]
    pub telemetry_to: Vec<SocketAddr>,
    /// The other simulators of the formation: their HEARTBEATs are watched and ours go to
    /// them.
    #[serde(default)]
    pub peers: Vec<PeerAddress>,
    /// Watch the ground station's HEARTBEAT on the ground link while running
    /// (`safety.ground_heartbeat_timeout_ms`).
    #[serde(default = "yes")]
    pub watch_ground_heartbeat: bool,
}

fn yes() -> bool {
    true
}

/// Another simulator's command socket.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct PeerAddress {
    /// Its simulator id (its MAVLink system id).
    pub id: u8,
    /// Its command socket.
    pub address: SocketAddr,
}

/// A pose to hold or a slew, in the scenario files' form.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct OnboardReference {
    /// Where the simulator starts (a slew starts from here).
    pub initial: testbed_config::Pose,
    /// The motion: `{ kind = "hold", target = {..} }` or a slew.
    pub motion: testbed_config::Reference,
}

/// Which backend drives the valves: exactly one of the two.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ValveBackend {
    /// The PC's digital outputs through the GPIO character device (the rig).
    #[serde(default)]
    pub gpio: Option<ValveOutputs>,
    /// The valve channel to a simulated valve board (real-time HIL; docs/valve-channel.md).
    #[serde(default)]
    pub channel: Option<ValveChannelSocket>,
}

/// The valve channel's receiver socket.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ValveChannelSocket {
    /// The Unix datagram socket the simulated valve board listens on.
    pub socket: PathBuf,
}

/// Which output carries the heartbeat: exactly one of the two.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct HeartbeatBackend {
    /// A GPIO line feeding the valve-power watchdog (the rig).
    #[serde(default)]
    pub gpio: Option<HeartbeatLine>,
    /// Heartbeat messages on the valve channel (`channel = true`; needs `[valves.channel]`).
    #[serde(default)]
    pub channel: bool,
}

/// The gyro's serial port.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct GyroPort {
    /// Serial device, e.g. /dev/ttyS1.
    pub port: PathBuf,
    /// Line rate, bit/s (8N1).
    pub baud_rate_bit_s: u32,
}

/// The reel's serial port (baud rate and slave id are in `rig.toml [reel.link]`).
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ReelPort {
    /// Serial device of the RS-485 adapter, e.g. /dev/ttyUSB0.
    pub port: PathBuf,
}

/// The MAVLink link to the ground station.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct GroundLinkSettings {
    /// Local UDP address fixes arrive on.
    pub bind: SocketAddr,
    /// The ground station's address: TIMESYNC requests go there, and fixes are believed
    /// only from there.
    pub ground_station: SocketAddr,
    /// This simulator's MAVLink system id.
    pub system_id: u8,
    /// This simulator's MAVLink component id.
    pub component_id: u8,
    /// The ground station's (position service's) MAVLink system id.
    pub ground_system_id: u8,
    /// The position service's MAVLink component id (197: visual-inertial odometry).
    pub ground_component_id: u8,
    /// Period of the TIMESYNC requests, ms.
    pub timesync_interval_ms: u32,
    /// Fixes buffered between two control cycles.
    pub fix_queue: usize,
    /// MAVLink 2 message signing: with it, everything sent is signed and anything received
    /// that is unsigned, signed with another key or replayed is dropped and counted.
    /// Without it the link is unsigned.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub signing: Option<LinkSigning>,
}

/// The ground link's signing key and link id.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct LinkSigning {
    /// The key file: 64 hex digits, the 32-byte secret shared with the ground station; it
    /// must be readable by its owner only (mode 0600 or 0400), or `fly` refuses to start.
    pub key_file: PathBuf,
    /// This simulator's signing link id (the `link_id` byte of its signatures).
    pub link_id: u8,
}

/// Real-time settings; each is applied where the system permits it and reported otherwise.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RealtimeConfig {
    /// SCHED_FIFO priority of the control thread, 1..=99; 0 keeps the normal scheduler.
    pub control_priority: u8,
    /// SCHED_FIFO priority of the PWM thread, 1..=99, above the control thread's; 0 keeps the
    /// normal scheduler.
    pub pwm_priority: u8,
    /// The CPU the program is pinned to; absent leaves it free.
    #[serde(default)]
    pub cpu: Option<usize>,
    /// Lock all memory (mlockall), so the control path takes no page fault.
    pub lock_memory: bool,
}

impl OnboardConfig {
    /// Parse and check a file's text; `file` names it in errors and anchors relative paths.
    pub fn parse(file: &Path, text: &str) -> Result<Self, ConfigError> {
        let parse_error = |key: String, reason: String| ConfigError::Parse {
            file: file.to_path_buf(),
            problem: Problem { key, reason },
        };
        let de = toml::Deserializer::parse(text)
            .map_err(|e| parse_error(String::new(), e.to_string().trim_end().to_string()))?;
        let mut config: OnboardConfig = serde_path_to_error::deserialize(de).map_err(|e| {
            let key = e.path().to_string();
            let key = if key == "." { String::new() } else { key };
            parse_error(key, e.into_inner().to_string().trim_end().to_string())
        })?;
        let problems = config.problems();
        if !problems.is_empty() {
            return Err(ConfigError::Invalid {
                file: file.to_path_buf(),
                problems,
            });
        }
        config.anchor_paths(file.parent().unwrap_or(Path::new("")));
        Ok(config)
    }

    /// Read, parse and check a file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            file: path.to_path_buf(),
            source,
        })?;
        Self::parse(path, &text)
    }

    /// Make every relative path relative to `dir` (the file's directory).
    fn anchor_paths(&mut self, dir: &Path) {
        let anchor = |p: &mut PathBuf| {
            if p.is_relative() {
                *p = dir.join(&*p);
            }
        };
        anchor(&mut self.rig);
        anchor(&mut self.gains);
        if let Some(p) = self.profile.as_mut() {
            anchor(p);
        }
        anchor(&mut self.log_dir);
        if let Some(c) = self.valves.channel.as_mut() {
            anchor(&mut c.socket);
        }
    }

    fn problems(&self) -> Vec<Problem> {
        let mut problems = Vec::new();
        let mut problem = |key: &str, reason: String| {
            problems.push(Problem {
                key: key.into(),
                reason,
            })
        };
        for (key, path) in [
            ("rig", &self.rig),
            ("gains", &self.gains),
            ("log_dir", &self.log_dir),
            ("gyro.port", &self.gyro.port),
        ] {
            if path.as_os_str().is_empty() {
                problem(key, "must not be empty".into());
            }
        }
        match (&self.profile, &self.reference) {
            (Some(_), Some(_)) => problem(
                "profile",
                "give either a profile or [reference], not both".into(),
            ),
            (None, None) => problem(
                "profile",
                "give a formation profile or a [reference] to hold or slew".into(),
            ),
            (Some(p), None) if p.as_os_str().is_empty() => {
                problem("profile", "must not be empty".into())
            }
            _ => {}
        }
        if self.simulator == 0 {
            problem("simulator", "simulator ids start at 1".into());
        }
        match (&self.valves.gpio, &self.valves.channel) {
            (Some(_), Some(_)) => problem(
                "valves",
                "give either [valves.gpio] or [valves.channel], not both".into(),
            ),
            (None, None) => problem(
                "valves",
                "give [valves.gpio] (the rig) or [valves.channel] (HIL)".into(),
            ),
            _ => {}
        }
        if let Some(v) = &self.valves.gpio {
            if v.chip_path.as_os_str().is_empty() {
                problem("valves.gpio.chip_path", "must not be empty".into());
            }
            for (i, offset) in v.line_offsets.iter().enumerate() {
                if v.line_offsets[..i].contains(offset) {
                    problem(
                        &format!("valves.gpio.line_offsets[{i}]"),
                        format!("line {offset} is used twice"),
                    );
                }
            }
        }
        if let Some(c) = &self.valves.channel {
            if c.socket.as_os_str().is_empty() {
                problem("valves.channel.socket", "must not be empty".into());
            }
        }
        match (&self.heartbeat.gpio, self.heartbeat.channel) {
            (Some(_), true) => problem(
                "heartbeat",
                "give either [heartbeat.gpio] or channel = true, not both".into(),
            ),
            (None, false) => problem(
                "heartbeat",
                "the valve-power watchdog needs a heartbeat: [heartbeat.gpio] or channel = true"
                    .into(),
            ),
            (None, true) if self.valves.channel.is_none() => problem(
                "heartbeat.channel",
                "a heartbeat on the valve channel needs [valves.channel]".into(),
            ),
            _ => {}
        }
        if let (Some(h), Some(v)) = (&self.heartbeat.gpio, &self.valves.gpio) {
            if h.chip_path == v.chip_path && v.line_offsets.contains(&h.line_offset) {
                problem(
                    "heartbeat.gpio.line_offset",
                    format!("line {} is a valve line", h.line_offset),
                );
            }
        }
        if self.gyro.baud_rate_bit_s == 0 {
            problem("gyro.baud_rate_bit_s", "must be positive".into());
        }
        if let Some(r) = &self.reel {
            if r.port.as_os_str().is_empty() {
                problem("reel.port", "must not be empty".into());
            }
        }
        if self.start == StartMode::Operator && self.command_link.is_none() {
            problem(
                "start",
                "\"operator\" needs a [command_link] to take the operator's commands; give one, \
                 or start = \"at-epoch\""
                    .into(),
            );
        }
        if let Some(c) = &self.command_link {
            for (i, p) in c.peers.iter().enumerate() {
                if p.id == self.simulator || p.id == 0 {
                    problem(
                        &format!("command_link.peers[{i}].id"),
                        format!("must be another simulator's id, got {}", p.id),
                    );
                }
            }
        }
        let g = &self.ground_link;
        if g.timesync_interval_ms == 0 || g.timesync_interval_ms > 1000 {
            problem(
                "ground_link.timesync_interval_ms",
                format!("must be in 1..=1000 ms, got {}", g.timesync_interval_ms),
            );
        }
        if g.fix_queue == 0 || g.fix_queue > 1024 {
            problem(
                "ground_link.fix_queue",
                format!("must be in 1..=1024, got {}", g.fix_queue),
            );
        }
        if let Some(sg) = &g.signing {
            if sg.key_file.as_os_str().is_empty() {
                problem("ground_link.signing.key_file", "must not be empty".into());
            }
        }
        if g.system_id == g.ground_system_id {
            problem(
                "ground_link.system_id",
                "must differ from ground_system_id".into(),
            );
        }
        let rt = &self.realtime;
        for (key, p) in [
            ("realtime.control_priority", rt.control_priority),
            ("realtime.pwm_priority", rt.pwm_priority),
        ] {
            if p > 99 {
                problem(
                    key,
                    format!("SCHED_FIFO priorities are 1..=99 (0: off), got {p}"),
                );
            }
        }
        if rt.control_priority > 0 && rt.pwm_priority > 0 && rt.pwm_priority <= rt.control_priority
        {
            problem(
                "realtime.pwm_priority",
                format!(
                    "must be above control_priority ({}) so valve edges preempt the control cycle",
                    rt.control_priority
                ),
            );
        }
        problems
    }

    /// The real-time settings of the control thread, in the form `hw::realtime` takes.
    pub fn control_realtime(&self) -> crate::hw::realtime::RealtimeSettings {
        crate::hw::realtime::RealtimeSettings {
            priority: (self.realtime.control_priority > 0)
                .then_some(self.realtime.control_priority),
            cpu: self.realtime.cpu,
            lock_memory: self.realtime.lock_memory,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../configs/onboard")
            .join(name)
    }

    #[test]
    fn the_shipped_files_load_with_paths_next_to_them() {
        for name in ["sim1.toml", "sim2.toml", "sim3.toml", "hil-sim1.toml"] {
            let config = OnboardConfig::load(&shipped(name))
                .unwrap_or_else(|e| panic!("shipped {name} loads: {e}"));
            assert!(
                config.rig.ends_with("configs/onboard/../rig.toml"),
                "{}",
                config.rig.display()
            );
            assert!(config.rig.exists(), "{name}: {}", config.rig.display());
        }
    }

    const GOOD: &str = r#"
simulator = 1
rig = "../rig.toml"
gains = "../gains.toml"
profile = "profile-sim1.csv"
log_dir = "logs"
start = "at-epoch"
[valves.gpio]
chip_path = "/dev/gpiochip0"
line_offsets = [0, 1, 2, 3, 4, 5, 6, 7]
[heartbeat.gpio]
chip_path = "/dev/gpiochip0"
line_offset = 8
[gyro]
port = "/dev/ttyS1"
baud_rate_bit_s = 921600
[ground_link]
bind = "0.0.0.0:14551"
ground_station = "192.168.10.1:14550"
system_id = 1
component_id = 1
ground_system_id = 255
ground_component_id = 197
timesync_interval_ms = 100
fix_queue = 32
[realtime]
control_priority = 80
pwm_priority = 85
lock_memory = true
"#;

    fn keys(text: &str) -> Vec<String> {
        match OnboardConfig::parse(Path::new("/x/sim.toml"), text) {
            Ok(_) => vec![],
            Err(e) => e.problems().into_iter().map(|p| p.key).collect(),
        }
    }

    #[test]
    fn a_good_file_loads_and_every_bad_value_is_named() {
        let ok = OnboardConfig::parse(Path::new("/x/sim.toml"), GOOD).expect("good file");
        assert_eq!(
            ok.profile.as_deref(),
            Some(Path::new("/x/profile-sim1.csv"))
        );
        assert!(ok.reel.is_none());
        // An operator start needs the command link that carries the operator's commands.
        let operator = GOOD.replace("start = \"at-epoch\"\n", "");
        assert_eq!(keys(&operator), ["start"]);
        let with_link = format!(
            "{operator}[command_link]\nbind = \"0.0.0.0:14601\"\n\
             peers = [{{ id = 1, address = \"10.0.0.2:14601\" }}]\n"
        );
        assert_eq!(keys(&with_link), ["command_link.peers[0].id"], "not itself");

        let twice = GOOD.replace("[0, 1, 2, 3, 4, 5, 6, 7]", "[0, 1, 2, 3, 4, 5, 6, 1]");
        assert_eq!(keys(&twice), ["valves.gpio.line_offsets[7]"]);
        let hb_on_valve = GOOD.replace("line_offset = 8", "line_offset = 3");
        assert_eq!(keys(&hb_on_valve), ["heartbeat.gpio.line_offset"]);
        let pwm_below = GOOD.replace("pwm_priority = 85", "pwm_priority = 70");
        assert_eq!(keys(&pwm_below), ["realtime.pwm_priority"]);
        let both = GOOD.replace(
            "[heartbeat.gpio]",
            "[valves.channel]\nsocket = \"v.sock\"\n[heartbeat.gpio]",
        );
        assert_eq!(keys(&both), ["valves"]);
        let no_hb = GOOD.replace(
            "[heartbeat.gpio]\nchip_path = \"/dev/gpiochip0\"\nline_offset = 8\n",
            "[heartbeat]\n",
        );
        assert_eq!(keys(&no_hb), ["heartbeat"]);
        let unknown = GOOD.replace("lock_memory = true", "lock_memory = true\nspeed = 3");
        assert_eq!(keys(&unknown), ["realtime.speed"]);
        let short = GOOD.replace("[0, 1, 2, 3, 4, 5, 6, 7]", "[0, 1, 2]");
        assert_eq!(keys(&short), ["valves.gpio.line_offsets"]);
        let bad_addr = GOOD.replace("192.168.10.1:14550", "ground");
        assert_eq!(keys(&bad_addr), ["ground_link.ground_station"]);
        let hold = GOOD.replace("profile = \"profile-sim1.csv\"\n", "")
            + "[reference]\ninitial = { x_m = 2.5, y_m = 1.5, heading_deg = 0.0 }\n"
            + "motion = { kind = \"hold\", target = { x_m = 2.5, y_m = 1.5, heading_deg = 0.0 } }\n";
        let hold = OnboardConfig::parse(Path::new("/x/sim.toml"), &hold).expect("a hold loads");
        assert!(hold.profile.is_none() && hold.reference.is_some());
        let neither = GOOD.replace("profile = \"profile-sim1.csv\"\n", "");
        assert_eq!(keys(&neither), ["profile"]);
    }
}
