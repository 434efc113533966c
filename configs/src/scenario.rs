//! Scenarios: which rig and gains, how long, the seed, and what each simulator should do.

use crate::validate::Checker;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// A run of the testbed, simulated or real.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Short name, used in logs and the summary.
    pub name: String,
    /// What the run shows, for the reader of the file and the log.
    #[serde(default)]
    pub description: String,
    /// Seed of every random process in the simulated rig.
    pub seed: u64,
    /// Simulated time, s.
    pub duration_s: f64,
    /// Errors are measured from this time on, s.
    pub settle_s: f64,
    /// Rig file, relative to this file.
    pub rig: PathBuf,
    /// Gains file, relative to this file.
    pub gains: PathBuf,
    /// Tolerances the run is judged by.
    pub tolerances: Tolerances,
    /// What each simulator does.
    pub simulators: Vec<ScenarioSimulator>,
    /// A reel bench run instead of free flight, where present.
    #[serde(default)]
    pub reel_bench: Option<crate::reel::ReelBench>,
    /// A formation deployment, where present.
    #[serde(default)]
    pub deployment: Option<crate::deployment::Deployment>,
    /// The orbit case's model file (`orbit-sim`: tether, orbit, actuators, gains),
    /// relative to this file, where the scenario is flown in orbit.
    #[serde(default)]
    pub orbit: Option<PathBuf>,
    /// Faults injected into the simulated rig, to show how the flight software reacts.
    #[serde(default)]
    pub faults: Vec<Fault>,
}

/// A fault injected into a simulated run: lockstep (`sim-backend run`) injects it into the
/// in-process seams, real-time HIL (`serve`, `hil`) into the real transports and processes
/// (docs/fault-injection.md). Which kinds each can inject: [`FaultKind::lockstep`],
/// [`FaultKind::realtime`]; [`Scenario::check_faults_for`] says why a kind is refused.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fault {
    /// Which simulator it hits.
    pub simulator: u8,
    /// When it starts, s of plant time.
    pub at_s: f64,
    /// What fails.
    pub kind: FaultKind,
    /// How long it lasts, s, after which it is undone (real time only, and only for the
    /// kinds that can be undone, [`FaultKind::undoable`]; `sigstop` needs it). None: for the
    /// rest of the run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub for_s: Option<f64>,
    /// `gauge-offset` only: how far the outer strain gauges read high, N (negative: low).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub offset_n: Option<f64>,
}

/// What a fault breaks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FaultKind {
    /// The position-determination service stops sending fixes (real time: serve sends that
    /// simulator no more ODOMETRY). Also spelt `fixes-stop`.
    #[serde(alias = "fixes-stop")]
    CameraLoss,
    /// The position-determination service keeps sending the last fix, re-stamped as new
    /// (the frozen-pose failure of other testbeds). Also spelt `fixes-freeze`.
    #[serde(alias = "fixes-freeze")]
    FrozenPose,
    /// The gyro stops sending (real time: nothing more is written to its pseudo-terminal).
    GyroLoss,
    /// The flight loop hangs and stops refreshing the valves (lockstep only; in real time
    /// `sigstop` stops the whole program).
    LoopStall,
    /// Real time: serve closes (hangs up) the gyro's pseudo-terminal master.
    GyroPtyClose,
    /// Real time: serve closes (hangs up) the served reel's pseudo-terminal master.
    ReelPtyClose,
    /// Real time: the bytes written to the gyro's pseudo-terminal are corrupted.
    GyroGarble,
    /// Real time: the served reel's replies are corrupted (one byte's bits flipped in each).
    ReelGarble,
    /// Real time: the ODOMETRY datagrams to the simulator are corrupted on the wire.
    DatagramCorrupt,
    /// Real time: every datagram between the ground station and the simulator is dropped,
    /// both ways (ODOMETRY down, TIMESYNC up and its answers down).
    GroundLinkDrop,
    /// Real time: SIGSTOP to the simulator's `fly` process, SIGCONT after `for_s`.
    Sigstop,
    /// Real time: SIGKILL to the simulator's `fly` process.
    #[serde(rename = "kill9")]
    Kill9,
    /// The simulator's air tank is empty: its thrusters give no thrust from then on.
    AirEmpty,
    /// Real time: the gyro goes on sending, but every message repeats the last one, sequence
    /// counter included (a hung sensor whose interface still clocks out its last frame).
    GyroFreeze,
    /// Real time: the ground station's HEARTBEATs to the simulator are dropped on the ground
    /// link; its fixes and TIMESYNC still pass.
    GroundHeartbeatDrop,
    /// Real time: the served reel's I/O controller reports its drive-supply fault bit.
    ReelFault,
    /// Real time: the served reel's outer strain gauges read `offset_n` N off the true
    /// tension (a drifted bridge).
    GaugeOffset,
    /// Real time (`hil`): the `fly` process is stopped from 10 ms before each of its cycle
    /// deadlines until 60 % of a cycle after it, so every cycle runs late (a starved CPU).
    Starve,
}

impl FaultKind {
    /// Every kind.
    pub const ALL: [FaultKind; 18] = [
        FaultKind::CameraLoss,
        FaultKind::FrozenPose,
        FaultKind::GyroLoss,
        FaultKind::LoopStall,
        FaultKind::GyroPtyClose,
        FaultKind::ReelPtyClose,
        FaultKind::GyroGarble,
        FaultKind::ReelGarble,
        FaultKind::DatagramCorrupt,
        FaultKind::GroundLinkDrop,
        FaultKind::Sigstop,
        FaultKind::Kill9,
        FaultKind::AirEmpty,
        FaultKind::GyroFreeze,
        FaultKind::GroundHeartbeatDrop,
        FaultKind::ReelFault,
        FaultKind::GaugeOffset,
        FaultKind::Starve,
    ];

    /// The kind as written in a file.
    pub fn name(self) -> &'static str {
        match self {
            FaultKind::CameraLoss => "camera-loss",
            FaultKind::FrozenPose => "frozen-pose",
            FaultKind::GyroLoss => "gyro-loss",
            FaultKind::LoopStall => "loop-stall",
            FaultKind::GyroPtyClose => "gyro-pty-close",
            FaultKind::ReelPtyClose => "reel-pty-close",
            FaultKind::GyroGarble => "gyro-garble",
            FaultKind::ReelGarble => "reel-garble",
            FaultKind::DatagramCorrupt => "datagram-corrupt",
            FaultKind::GroundLinkDrop => "ground-link-drop",
            FaultKind::Sigstop => "sigstop",
            FaultKind::Kill9 => "kill9",
            FaultKind::AirEmpty => "air-empty",
            FaultKind::GyroFreeze => "gyro-freeze",
            FaultKind::GroundHeartbeatDrop => "ground-heartbeat-drop",
            FaultKind::ReelFault => "reel-fault",
            FaultKind::GaugeOffset => "gauge-offset",
            FaultKind::Starve => "starve",
        }
    }

    /// Whether the lockstep runner can inject it (it has in-process seams, no transports
    /// or processes).
    pub fn lockstep(self) -> bool {
        matches!(
            self,
            FaultKind::CameraLoss
                | FaultKind::FrozenPose
                | FaultKind::GyroLoss
                | FaultKind::LoopStall
        )
    }

    /// Whether real-time serve can inject it. `loop-stall` has no meaning there (the loop
    /// is the program's: `sigstop` stops it).
    pub fn realtime(self) -> bool {
        self != FaultKind::LoopStall
    }

    /// Whether it can be undone after `for_s` (a hung-up line, a killed process and an
    /// empty tank stay so).
    pub fn undoable(self) -> bool {
        !matches!(
            self,
            FaultKind::GyroPtyClose
                | FaultKind::ReelPtyClose
                | FaultKind::Kill9
                | FaultKind::AirEmpty
                | FaultKind::LoopStall
        )
    }

    /// Whether it acts on the simulator's `fly` process (real time needs its pid: `hil`).
    pub fn needs_process(self) -> bool {
        matches!(
            self,
            FaultKind::Sigstop | FaultKind::Kill9 | FaultKind::Starve
        )
    }
}

impl std::fmt::Display for FaultKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Which runner a scenario's faults are checked for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FaultRunner {
    /// `sim-backend run`: the flight software in process.
    Lockstep,
    /// `sim-backend serve` / `hil`: the real transports; `with_processes` when the runner
    /// started the `fly` processes and knows their pids (`hil`).
    Realtime {
        /// Whether the `fly` processes' pids are known.
        with_processes: bool,
    },
}

/// A file of faults for `serve --faults` / `hil --faults`: `[[faults]]` tables, the schema
/// of a scenario's own.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultFile {
    /// The faults.
    #[serde(default)]
    pub faults: Vec<Fault>,
}

/// How close counts as "at the target".
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tolerances {
    /// Position tolerance, m.
    pub position_m: f64,
    /// Heading tolerance, deg.
    pub heading_deg: f64,
}

/// A planar pose on the floor.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pose {
    /// x, m.
    pub x_m: f64,
    /// y, m.
    pub y_m: f64,
    /// Heading, deg, counter-clockwise from the floor's x axis.
    pub heading_deg: f64,
}

/// One simulator's part in a scenario.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioSimulator {
    /// Which simulator of the rig.
    pub id: u8,
    /// Where it starts, at rest.
    pub initial: Pose,
    /// What it is asked to do.
    pub reference: Reference,
    /// True thrust of each valve relative to the rig file's value (real valves differ by
    /// 10-15 %); the flight software does not know this. Default: all 1.
    #[serde(default)]
    pub true_thrust_scale: Option<Vec<f64>>,
}

/// The commanded motion.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Reference {
    /// Hold a pose.
    Hold {
        /// The pose to hold.
        target: Pose,
    },
    /// Move from the initial pose to a target along a smooth (minimum-jerk) path, then hold.
    Slew(SlewReference),
    /// Drive from the initial pose at a constant velocity (after a smooth ramp), heading held,
    /// with no end: a test of the floor-edge braking, which is what stops it.
    Drive(DriveReference),
}

/// A drive at a constant velocity.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriveReference {
    /// When the ramp up starts, s.
    pub start_s: f64,
    /// How long the minimum-jerk ramp from rest to the velocity takes, s.
    pub ramp_s: f64,
    /// The floor-frame velocity, m/s.
    pub velocity_m_s: [f64; 2],
}

/// A smooth move to a target.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SlewReference {
    /// When the move starts, s.
    pub start_s: f64,
    /// How long the move takes, s.
    pub duration_s: f64,
    /// Where it ends.
    pub target: Pose,
}

impl Reference {
    /// The pose held at the end; a drive has none.
    pub fn final_pose(&self) -> Option<Pose> {
        match self {
            Reference::Hold { target } => Some(*target),
            Reference::Slew(s) => Some(s.target),
            Reference::Drive(_) => None,
        }
    }
}

impl Scenario {
    pub(crate) fn check(&self, c: &mut Checker) {
        if self.name.trim().is_empty() {
            c.fail("name", "must not be empty");
        }
        c.positive("duration_s", self.duration_s);
        c.non_negative("settle_s", self.settle_s);
        if self.settle_s >= self.duration_s {
            c.fail("settle_s", "must be shorter than duration_s");
        }
        c.positive("tolerances.position_m", self.tolerances.position_m);
        c.positive("tolerances.heading_deg", self.tolerances.heading_deg);
        if self.simulators.is_empty() {
            c.fail("simulators", "at least one simulator is needed");
        }
        for (i, s) in self.simulators.iter().enumerate() {
            let key = |f: &str| format!("simulators[{i}].{f}");
            check_pose(c, &key("initial"), &s.initial);
            match &s.reference {
                Reference::Hold { target } => check_pose(c, &key("reference.target"), target),
                Reference::Slew(r) => {
                    c.non_negative(&key("reference.start_s"), r.start_s);
                    c.positive(&key("reference.duration_s"), r.duration_s);
                    check_pose(c, &key("reference.target"), &r.target);
                }
                Reference::Drive(d) => {
                    c.non_negative(&key("reference.start_s"), d.start_s);
                    c.positive(&key("reference.ramp_s"), d.ramp_s);
                    for (axis, v) in d.velocity_m_s.iter().enumerate() {
                        c.in_range(
                            &key(&format!("reference.velocity_m_s[{axis}]")),
                            *v,
                            -1.0,
                            1.0,
                        );
                    }
                }
            }
            if let Some(scale) = &s.true_thrust_scale {
                if scale.len() != rig_api::THRUSTER_COUNT {
                    c.fail(
                        key("true_thrust_scale"),
                        format!(
                            "needs one value per thruster ({}), found {}",
                            rig_api::THRUSTER_COUNT,
                            scale.len()
                        ),
                    );
                }
                for (j, v) in scale.iter().enumerate() {
                    c.in_range(&format!("{}[{j}]", key("true_thrust_scale")), *v, 0.0, 2.0);
                }
            }
            if self.simulators[..i].iter().any(|o| o.id == s.id) {
                c.fail(key("id"), format!("simulator {} appears twice", s.id));
            }
        }
        for (i, f) in self.faults.iter().enumerate() {
            f.check(c, &format!("faults[{i}]"), &self.simulators);
        }
        if let Some(d) = &self.deployment {
            d.check(c);
        }
        if let Some(r) = &self.reel_bench {
            r.check(c);
        }
    }
}

impl Fault {
    pub(crate) fn check(&self, c: &mut Checker, key: &str, simulators: &[ScenarioSimulator]) {
        c.non_negative(&format!("{key}.at_s"), self.at_s);
        if !simulators.iter().any(|s| s.id == self.simulator) {
            c.fail(
                format!("{key}.simulator"),
                format!("simulator {} is not in this scenario", self.simulator),
            );
        }
        match self.for_s {
            Some(_) if !self.kind.undoable() => c.fail(
                format!("{key}.for_s"),
                format!("`{}` cannot be undone: leave `for_s` out", self.kind),
            ),
            Some(d) => c.positive(&format!("{key}.for_s"), d),
            None if self.kind == FaultKind::Sigstop => c.fail(
                format!("{key}.for_s"),
                "`sigstop` needs `for_s`: how long the process stays stopped before SIGCONT",
            ),
            None => {}
        }
        match (self.kind, self.offset_n) {
            (FaultKind::GaugeOffset, Some(offset)) => {
                if !offset.is_finite() || offset == 0.0 {
                    c.fail(
                        format!("{key}.offset_n"),
                        format!("must be a finite, non-zero tension offset, N; got {offset}"),
                    );
                }
            }
            (FaultKind::GaugeOffset, None) => c.fail(
                format!("{key}.offset_n"),
                "`gauge-offset` needs `offset_n`: how far the outer gauges read off, N",
            ),
            (_, Some(_)) => c.fail(
                format!("{key}.offset_n"),
                format!("only `gauge-offset` takes `offset_n`, not `{}`", self.kind),
            ),
            (_, None) => {}
        }
    }

    /// Why `runner` cannot inject this fault (`key` names it in the message), or None.
    pub fn unsupported_in(&self, runner: FaultRunner, key: &str) -> Option<String> {
        let kind = self.kind;
        match runner {
            FaultRunner::Lockstep if !kind.lockstep() => Some(format!(
                "`{key}.kind`: `{kind}` is a real-time fault (sim-backend serve / hil): the \
                 lockstep runner has no pseudo-terminals, datagrams, processes or air tank to \
                 break"
            )),
            FaultRunner::Lockstep if self.for_s.is_some() => Some(format!(
                "`{key}.for_s`: the lockstep runner does not undo faults (real time only)"
            )),
            FaultRunner::Realtime { .. } if kind == FaultKind::LoopStall => Some(format!(
                "`{key}.kind`: `loop-stall` is a lockstep fault (the loop is in process); in \
                 real time stop the program with `sigstop`"
            )),
            FaultRunner::Realtime { .. } if !kind.realtime() => Some(format!(
                "`{key}.kind`: `{kind}` is not implemented in real-time serve yet"
            )),
            FaultRunner::Realtime {
                with_processes: false,
            } if kind.needs_process() => Some(format!(
                "`{key}.kind`: `{kind}` acts on the `fly` process, whose pid only `sim-backend \
                 hil` knows (it starts the processes): run it with `hil`"
            )),
            _ => None,
        }
    }
}

impl Scenario {
    /// Every fault `runner` cannot inject, one message each naming its key; empty: all can.
    pub fn faults_unsupported_in(&self, runner: FaultRunner) -> Vec<String> {
        self.faults
            .iter()
            .enumerate()
            .filter_map(|(i, f)| f.unsupported_in(runner, &format!("faults[{i}]")))
            .collect()
    }
}

fn check_pose(c: &mut Checker, key: &str, p: &Pose) {
    c.finite(&format!("{key}.x_m"), p.x_m);
    c.finite(&format!("{key}.y_m"), p.y_m);
    c.finite(&format!("{key}.heading_deg"), p.heading_deg);
}
