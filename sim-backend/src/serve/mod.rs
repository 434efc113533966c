//! Real-time hardware-in-the-loop: the simulated rig served to the unmodified on-board
//! program (`firmware-host fly`, one process per simulator) over the real transports.
//!
//! - the plant advances in real time on the host's monotonic clock, in absolute 1 ms steps
//!   trailing the wall clock by [`PLANT_LAG`] (so an edge that arrives within that lag is
//!   applied at its exact time); a step that wakes a whole step late is counted. Plant time
//!   zero is the run's start instant: the plant waits, frozen, until then;
//! - the gyro model's samples go out as the device's bytes ([`GyroWire`]) on a
//!   pseudo-terminal (raw, master non-blocking: a missing reader drops samples, counted);
//! - the camera-fix model's fixes (noise, latency, dropouts as in lockstep) go out as
//!   ODOMETRY from a [`GroundStation`] that answers TIMESYNC, capture time on its clock;
//! - a formation's three reel twins are Modbus RTU slaves on pseudo-terminals, stepped by the
//!   plant with the tethers they pay out; each program runs its reel's tension loop over
//!   its own link;
//! - the valve channel's edges are applied to the plant at their on-board time mapped onto
//!   serve's clock (the epoch offset learnt as the minimum of receive time minus on-board
//!   stamp over recent messages), through the plant's valve delays;
//! - the valve-power watchdog: no heartbeat for `rig.toml [valves] watchdog_timeout_ms`
//!   cuts the simulator's valve power (every valve closed at the cut time, edges ignored)
//!   until heartbeats resume.
//!
//! At the end the truth record is judged by the lockstep runner's judges, with what each
//! flight log says the program flew ([`judge`]), and written as `summary.json` with a
//! `realtime` object (docs/realtime-hil.md).

mod board;
pub mod camera;
pub mod faults;
mod gyro;
pub mod hil;
pub mod judge;
pub mod observer;

use crate::gyro_wire::GyroWire;
use crate::runner::formation::{DeploymentJudge, PreparedDeployment, prepare_deployment};
use crate::runner::single::ReferenceJudge;
use crate::runner::summary::Summary;
use crate::runner::{OnboardCounts, RunError, simulator_summary};
use crate::world::{ReelHosting, SimWorld};
use board::ValveBoard;
use firmware_host::hw::valve_channel::{ValveChannelReceiver, ValveMessage};
use firmware_host::onboard::config::{
    CommandLinkSettings, GroundLinkSettings, GyroPort, HeartbeatBackend, LinkSigning,
    OnboardConfig, OnboardReference, PeerAddress, RealtimeConfig, ReelPort, StartMode,
    ValveBackend, ValveChannelSocket,
};
use ground_link::station::{GroundStation, GroundStationConfig, StationFix};
use gyro::{GyroOut, open_gyro_pty};
use judge::{FlownLog, ServeJudge, SlotTruth, Tick};
use rig_api::Timestamp;
use rig_api::planar::BodyKinematics;
use serde::Serialize;
use std::net::{SocketAddr, UdpSocket};
use std::os::fd::OwnedFd;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, mpsc};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime};
use testbed_config::LoadedScenario;

/// The plant's step on the host clock.
pub const STEP: Duration = Duration::from_millis(1);
/// How far the plant trails serve's clock: edges arriving within it apply at their time.
pub const PLANT_LAG: Duration = Duration::from_millis(5);
/// The operator's ground station (`groundctl`) in a served run: its signing link id on the
/// programs' command links.
pub const OPERATOR_LINK_ID: u8 = 200;
const GROUND_SYSTEM: u8 = 255;
/// The signing link id of the run's ground side (serve's station or vision); each program
/// signs with its simulator id.
pub const STATION_LINK_ID: u8 = 0;

/// A fresh 32-byte signing key from the kernel's random source, written as 64 hex digits
/// into `path`, readable by its owner only.
fn write_run_key(path: &Path) -> Result<ground_link::signing::LinkKey, ServeError> {
    use std::io::{Read, Write};
    use std::os::unix::fs::OpenOptionsExt;
    let mut secret = [0u8; 32];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut secret))
        .map_err(io("reading /dev/urandom for the run's signing key"))?;
    let hex: String = secret.iter().map(|b| format!("{b:02x}")).collect();
    let _ = std::fs::remove_file(path);
    std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
        .and_then(|mut f| f.write_all(format!("{hex}\n").as_bytes()))
        .map_err(io(format!("writing {}", path.display())))?;
    ground_link::signing::LinkKey::load(path)
        .map_err(|e| io("the run's signing key")(std::io::Error::other(e)))
}
/// A plant this far behind real time cannot be caught up (an integration slower than real
/// time, as of slack lines in a lumped-mass model): the run stops and says so.
pub const MAX_PLANT_BEHIND: Duration = Duration::from_secs(1);
/// A start instant further ahead than this is refused (as `fly` refuses it).
const START_AHEAD_MAX: Duration = Duration::from_secs(3600);

/// Why serve could not run.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ServeError {
    /// The scenario is not one serve can fly.
    #[error("{0}")]
    Unsupported(String),
    /// The plant could not be built.
    #[error("building the plant: {0}")]
    Plant(#[from] crate::plant::PlantError),
    /// The deployment could not be planned or tied on.
    #[error("setting up the deployment: {0}")]
    Deployment(Box<RunError>),
    /// A transport could not be set up.
    #[error("{what}: {source}")]
    Io {
        /// Which transport or file.
        what: String,
        /// The error.
        source: std::io::Error,
    },
    /// The ground station could not start.
    #[error("ground station: {0}")]
    Station(#[from] ground_link::station::GroundStationError),
    /// The on-board file serve wrote does not load.
    #[error("the on-board file serve wrote: {0}")]
    Onboard(#[from] testbed_config::ConfigError),
    /// The start instant is not usable.
    #[error("start instant: {0}")]
    StartAt(String),
    /// The camera for the vision service could not be set up.
    #[error("camera: {0}")]
    Camera(#[from] camera::CameraError),
    /// The plant deviation is not usable.
    #[error("plant deviation: {0}")]
    PlantDeviation(String),
}

/// Largest plant thrust scale (`--plant-thrust-scale`), as the scenario's own
/// `true_thrust_scale` is bounded.
pub const MAX_PLANT_THRUST_SCALE: f64 = 2.0;

/// The scenario with every served thruster's true thrust scaled by `scale` (on top of any
/// `simulators[].true_thrust_scale`): a deviation of the plant alone. The on-board files and
/// profiles serve writes name the unmodified rig, gains and plan, so the flight software
/// never sees it. `scale` must be finite, above 0 and at most [`MAX_PLANT_THRUST_SCALE`],
/// and so must each scaled thruster's factor.
pub fn with_plant_thrust_scale(
    loaded: &LoadedScenario,
    scale: f64,
) -> Result<LoadedScenario, ServeError> {
    if !(scale.is_finite() && scale > 0.0 && scale <= MAX_PLANT_THRUST_SCALE) {
        return Err(ServeError::PlantDeviation(format!(
            "--plant-thrust-scale {scale} is outside (0, {MAX_PLANT_THRUST_SCALE}]"
        )));
    }
    let mut l = loaded.clone();
    for sim in &mut l.scenario.simulators {
        let mut v = sim
            .true_thrust_scale
            .clone()
            .unwrap_or_else(|| vec![1.0; rig_api::THRUSTER_COUNT]);
        for x in &mut v {
            *x *= scale;
            if *x > MAX_PLANT_THRUST_SCALE {
                return Err(ServeError::PlantDeviation(format!(
                    "simulator {}'s true_thrust_scale times {scale} is {x}, above \
                     {MAX_PLANT_THRUST_SCALE}",
                    sim.id
                )));
            }
        }
        sim.true_thrust_scale = Some(v);
    }
    Ok(l)
}

fn io(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> ServeError {
    let what = what.into();
    move |source| ServeError::Io { what, source }
}

/// How to serve.
#[derive(Clone, Debug)]
pub struct ServeOptions {
    /// The run directory: on-board files, sockets, flight logs, summary.
    pub dir: PathBuf,
    /// Run this long instead of the scenario's duration, s.
    pub duration_s: Option<f64>,
    /// SCHED_FIFO priorities written into the on-board files (0: normal scheduler).
    pub control_priority: u8,
    /// The PWM thread's priority, above the control thread's (0: normal scheduler).
    pub pwm_priority: u8,
    /// SCHED_FIFO priority of the served reels' Modbus threads (0: normal scheduler; None:
    /// the on-board reel loop's, `rig.toml [reel] loop_rt_priority`), so that a loaded host
    /// does not starve the emulated reel controllers.
    pub reel_priority: Option<u8>,
    /// SCHED_FIFO priority of serve's plant loop (0: normal scheduler).
    pub plant_priority: u8,
    /// The run's start instant (plant time zero), as given to every `fly --start-at`; None:
    /// the plant starts at once.
    pub start_at: Option<SystemTime>,
    /// Sign every MAVLink message of the run (MAVLink 2 signing, a fresh key in
    /// `<dir>/link.key`, mode 0600): serve's station or vision, and each program.
    pub signed: bool,
    /// The programs wait for the operator: `start = "operator"` in their on-board files, so
    /// only `groundctl arm` and `start --at` (with the `ground-station.toml` serve writes)
    /// fly them, and the plant runs from serve's start. Needs signing; not for a formation,
    /// whose bodies start already spinning.
    pub operator: bool,
    /// Put the real vision service in the loop: serve renders the camera's frames for a
    /// `vision run --stream` process, which sends the simulators their ODOMETRY and answers
    /// their TIMESYNC; None: serve's own ground station sends the camera-fix model's fixes.
    pub vision: Option<VisionInLoop>,
    /// Scale every served thruster's true thrust by this (`--plant-thrust-scale`): a plant
    /// deviation the flight software and its files do not know
    /// ([`with_plant_thrust_scale`]); recorded in `realtime.plant_thrust_scale`.
    pub plant_thrust_scale: Option<f64>,
}

/// The vision service in the loop.
#[derive(Clone, Debug)]
pub struct VisionInLoop {
    /// The vision configuration (camera, markers), e.g. configs/vision.toml.
    pub config: PathBuf,
    /// How the rendered frames are degraded.
    pub settings: camera::CameraSettings,
}

/// MAVLink ids `vision run` is started with in the loop (its defaults).
pub const VISION_SYSTEM: u8 = 250;
/// MAVLink component id of `vision run` in the loop.
pub const VISION_COMPONENT: u8 = 197;

/// How to start the vision service of a run with the vision in the loop.
#[derive(Clone, Debug)]
pub struct VisionLaunch {
    /// The run's vision configuration (each simulator's `udp_target` its program's bind).
    pub config: PathBuf,
    /// The frame stream's socket.
    pub stream: PathBuf,
    /// The UDP address vision sends from and answers TIMESYNC on.
    pub bind: SocketAddr,
    /// The run's signing key file, when the run is signed.
    pub key_file: Option<PathBuf>,
}

impl VisionLaunch {
    /// The arguments of `vision` for this run.
    pub fn args(&self) -> Vec<std::ffi::OsString> {
        let mut a: Vec<std::ffi::OsString> = vec!["--config".into(), self.config.clone().into()];
        a.extend(["run".into(), "--stream".into(), self.stream.clone().into()]);
        a.extend([
            "--bind".into(),
            self.bind.to_string().into(),
            "--system-id".into(),
            VISION_SYSTEM.to_string().into(),
            "--component-id".into(),
            VISION_COMPONENT.to_string().into(),
        ]);
        if let Some(key) = &self.key_file {
            a.extend([
                "--key-file".into(),
                key.clone().into(),
                "--link-id".into(),
                STATION_LINK_ID.to_string().into(),
            ]);
        }
        a
    }
}

/// A valve power cut by the watchdog.
#[derive(Clone, Debug, Serialize)]
pub struct WatchdogCut {
    /// The simulator.
    pub simulator: u8,
    /// When the last heartbeat arrived, s on serve's clock.
    pub last_heartbeat_s: f64,
    /// When power was cut, s on serve's clock.
    pub cut_s: f64,
    /// When heartbeats resumed and power returned (null if never).
    pub restored_s: Option<f64>,
    /// Valves the plant had commanded open at the cut.
    pub open_at_cut: u32,
    /// Valve open time in the plant while the power was cut, s (0 by construction).
    pub valve_open_while_cut_s: f64,
    /// Edges that arrived while the power was cut (ignored).
    pub edges_ignored: u64,
    /// Edges that opened a valve after power returned.
    pub openings_after_restore: u64,
}

/// Serve's own figures and per-link counts: the `realtime` object of `summary.json`.
#[derive(Clone, Debug, Default, Serialize)]
pub struct RealtimeFigures {
    /// The plant deviation served (`--plant-thrust-scale`): every thruster's true thrust
    /// times this; null when the plant is the scenario's.
    pub plant_thrust_scale: Option<f64>,
    /// The run's start instant on serve's clock, s: plant time zero, and on-board time zero
    /// of every program given the same start instant.
    pub start_s: f64,
    /// Plant time at which the plant fell more than [`MAX_PLANT_BEHIND`] behind real time
    /// and the run was stopped, s (null in a run that kept up).
    pub fell_behind_at_s: Option<f64>,
    /// Plant steps run.
    pub steps: u64,
    /// Steps that woke a whole step or more after their deadline.
    pub late_steps: u64,
    /// Largest lateness of a step's wake-up, ms.
    pub max_step_lateness_ms: f64,
    /// Valve-power cuts by the watchdog.
    pub watchdog_cuts: u64,
    /// Every cut.
    pub cuts: Vec<WatchdogCut>,
    /// The valve-power watchdog's timeout, ms.
    pub watchdog_timeout_ms: f64,
    /// Per-link counts.
    pub links: LinkCounts,
    /// The camera's frames, with the vision service in the loop.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub camera: Option<camera::CameraFigures>,
    /// How `vision run` ended, with the vision service in the loop (filled by `hil`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub vision_exit: Option<String>,
    /// From each flight log, where read (filled by `hil`).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub onboard: Vec<hil::OnboardFigures>,
    /// Every fault of the schedule: when it was injected and undone, and what the flight
    /// log says the program did about it (docs/fault-injection.md).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub faults: Vec<faults::FaultRecord>,
    /// The ground-link relays of the simulators with a ground-link fault.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub relays: Vec<faults::RelayCounts>,
    /// When each program's profile started (its first Running cycle), on the plant's clock:
    /// from its flight log and its clock as its valve messages tell it (HIL runs).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub profile_starts: Vec<ProfileStart>,
    /// The latest minus the earliest of those, ms.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub profile_start_spread_ms: Option<f64>,
    /// An operator-started run (`hil --operator`): what groundctl did.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub operator: Option<hil::OperatorRecord>,
    /// A signed HIL run: what a ground station listening to every command link heard (each
    /// STATUSTEXT and change of state) and its `groundctl status` near the end.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub station: Option<observer::StationRecord>,
    /// Each program's clock offset (serve's clock minus the on-board clock), ns.
    #[serde(skip)]
    pub clock_offsets_ns: Vec<(u8, i64)>,
    /// The plant's time zero on serve's clock, ns.
    #[serde(skip)]
    pub origin_ns: u64,
}

/// One program's profile start.
#[derive(Clone, Debug, Default, Serialize)]
pub struct ProfileStart {
    /// Simulator id.
    pub simulator: u8,
    /// Its first Running cycle on its own clock, s.
    pub onboard_s: f64,
    /// The same instant on the plant's clock, s.
    pub plant_s: f64,
}

/// What went over each link, and its error counts (every `*_errors`, `*_malformed`,
/// `*_drops` and `*_late` must be 0 in a clean run).
#[derive(Clone, Debug, Default, Serialize)]
pub struct LinkCounts {
    /// Valve-channel messages received.
    pub valve_messages: u64,
    /// Valve-channel datagrams that were not valid messages.
    pub valve_malformed: u64,
    /// Valve-channel sequence numbers never received (dropped at the sender).
    pub valve_seq_gaps: u64,
    /// Valve-channel messages that arrived after a later one (the program's PWM and control
    /// threads share the sequence counter, so two sends can swap); not errors.
    pub valve_reordered: u64,
    /// Edges whose mapped on-board time had already passed in the plant (applied late).
    pub valve_edges_late: u64,
    /// Largest such lateness, ms.
    pub valve_edge_late_max_ms: f64,
    /// Receive-time minus on-board stamp minus the learnt offset, largest, ms (transit).
    pub valve_transit_max_ms: f64,
    /// Heartbeats received.
    pub heartbeats: u64,
    /// TIMESYNC requests answered.
    pub timesync_answered: u64,
    /// Frames serve's station refused, signed runs: unsigned ...
    pub station_refused_unsigned: u64,
    /// ... signed with another key ...
    pub station_refused_bad_signature: u64,
    /// ... and replayed.
    pub station_refused_replay: u64,
    /// ODOMETRY fixes sent.
    pub fixes_sent: u64,
    /// Fixes that could not be sent.
    pub fix_send_errors: u64,
    /// Gyro samples written.
    pub gyro_samples_sent: u64,
    /// Gyro samples dropped because the reader did not keep up.
    pub gyro_write_drops: u64,
    /// Gyro write errors other than a full buffer.
    pub gyro_write_errors: u64,
    /// Modbus requests the served reels heard (formation runs).
    pub reel_requests: u64,
    /// Modbus requests with a bad CRC the served reels refused.
    pub reel_bad_requests: u64,
}

/// One simulator's transports, as bound.
#[derive(Debug)]
pub struct SimulatorLinks {
    /// Simulator id.
    pub id: u8,
    /// The on-board file written for it.
    pub onboard_file: PathBuf,
    /// Its flight-log directory.
    pub log_dir: PathBuf,
    /// Taken by the run (a fault may close it), given back at its end.
    gyro_master: Option<std::fs::File>,
    _gyro_slave: OwnedFd,
    fly_bind: SocketAddr,
    valve_socket: PathBuf,
    /// The ground link through serve, for a simulator with a ground-link fault.
    relay: Option<faults::Relay>,
}

/// Serve, set up: every transport bound, the on-board files written.
pub struct Serve {
    loaded: LoadedScenario,
    options: ServeOptions,
    epoch: Instant,
    world: SimWorld,
    judge: ServeJudge,
    /// Simulator ids in judge-slot order (a deployment's slots, or the scenario's order).
    judge_ids: Vec<u8>,
    station: GroundStation,
    sims: Vec<SimulatorLinks>,
    receivers: Vec<ValveChannelReceiver>,
    camera: Option<(camera::CameraServer, VisionLaunch)>,
    /// The `fly` processes' pids, when the runner starts them (`hil`).
    pids: Option<faults::FlyPids>,
    /// The station's clock (this host's CLOCK_MONOTONIC) at serve's epoch, ns.
    station_clock_ns: i64,
}

impl std::fmt::Debug for Serve {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Serve")
            .field("scenario", &self.loaded.scenario.name)
            .field("sims", &self.sims)
            .finish_non_exhaustive()
    }
}

/// What a served run produced.
#[derive(Clone, Debug, Serialize)]
pub struct ServeSummary {
    /// The figures, judged as in lockstep.
    #[serde(flatten)]
    pub summary: Summary,
    /// Serve's real-time figures.
    pub realtime: RealtimeFigures,
}

/// Refuse, before anything is bound, the faults serve cannot inject: the lockstep kinds,
/// the process kinds when the pids are not known, the ODOMETRY and ground-link kinds with
/// the vision service in the loop (it is the programs' ground station, not serve).
fn check_faults(
    loaded: &LoadedScenario,
    options: &ServeOptions,
    with_processes: bool,
) -> Result<(), ServeError> {
    let scenario = &loaded.scenario;
    let mut problems =
        scenario.faults_unsupported_in(testbed_config::FaultRunner::Realtime { with_processes });
    for (i, f) in scenario.faults.iter().enumerate() {
        use testbed_config::FaultKind as K;
        if matches!(f.kind, K::ReelPtyClose | K::ReelGarble) && scenario.deployment.is_none() {
            problems.push(format!(
                "`faults[{i}].kind`: `{}` needs a served reel: a formation scenario \
                 ([deployment])",
                f.kind
            ));
        }
    }
    if options.vision.is_some() {
        use testbed_config::FaultKind as K;
        for (i, f) in scenario.faults.iter().enumerate() {
            if matches!(
                f.kind,
                K::CameraLoss | K::FrozenPose | K::DatagramCorrupt | K::GroundLinkDrop
            ) {
                problems.push(format!(
                    "`faults[{i}].kind`: `{}` acts on serve's ground station, and with the \
                     vision service in the loop vision is the ground station",
                    f.kind
                ));
            }
        }
    }
    if problems.is_empty() {
        return Ok(());
    }
    Err(ServeError::Unsupported(format!(
        "scenario `{}`: {}",
        scenario.name,
        problems.join("; ")
    )))
}

/// `ground-station.toml` for this run: `groundctl --config <dir>/ground-station.toml` talks to
/// the programs' command links with the run's key.
fn write_station_file(
    dir: &Path,
    key_file: &Path,
    command_links: &[(u8, SocketAddr)],
) -> Result<PathBuf, ServeError> {
    let mut text = format!(
        "# groundctl's file for this served run (sim-backend serve writes it).\n\
         bind = \"127.0.0.1:0\"\nsystem_id = {GROUND_SYSTEM}\ncomponent_id = 190\n\
         key_file = \"{}\"\nlink_id = {OPERATOR_LINK_ID}\nack_timeout_ms = 300\nretries = 5\n\
         status_timeout_ms = 1500\nlog_file = \"{}\"\n",
        key_file.display(),
        dir.join("groundctl.jsonl").display()
    );
    for (id, address) in command_links {
        text.push_str(&format!(
            "\n[[simulators]]\nid = {id}\naddress = \"{address}\"\n"
        ));
    }
    let path = dir.join("ground-station.toml");
    std::fs::write(&path, text).map_err(io(format!("writing {}", path.display())))?;
    Ok(path)
}

fn free_udp_port() -> Result<SocketAddr, ServeError> {
    UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .map_err(io("a free UDP port"))
}

fn absolute(p: &Path) -> PathBuf {
    std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf())
}

/// The world of a scenario, its judge and the simulator ids in judge order, and for a
/// deployment each simulator's profile and reel port.
struct Built {
    world: SimWorld,
    judge: ServeJudge,
    judge_ids: Vec<u8>,
    /// Per simulator id: (profile, reel port).
    formation: Vec<(u8, guidance::profile::Profile, PathBuf)>,
}

fn build(loaded: &LoadedScenario, options: &ServeOptions) -> Result<Built, ServeError> {
    let scenario = &loaded.scenario;
    if scenario.reel_bench.is_some() {
        return Err(ServeError::Unsupported(format!(
            "scenario `{}` is a reel bench: run it with `sim-backend run --reel-link pty`",
            scenario.name
        )));
    }
    let Some(deployment) = &scenario.deployment else {
        return Ok(Built {
            world: SimWorld::new(loaded)?,
            judge: ServeJudge::Reference(ReferenceJudge::new(loaded)),
            judge_ids: scenario.simulators.iter().map(|s| s.id).collect(),
            formation: Vec::new(),
        });
    };
    // The real-time run flies the scenario's own deployment kind only.
    let PreparedDeployment {
        world,
        slots,
        profiles,
    } = prepare_deployment(
        loaded,
        deployment.kind,
        ReelHosting::Served {
            rt_priority: options
                .reel_priority
                .or(loaded.rig.reel.as_ref().map(|r| r.loop_rt_priority))
                .unwrap_or(0),
        },
    )
    .map_err(|e| ServeError::Deployment(Box::new(e)))?;
    let mut formation = Vec::new();
    for (j, (id, profile)) in slots.iter().zip(&profiles).enumerate() {
        let port = world
            .formation()
            .and_then(|f| f.reel_port(j))
            .map(Path::to_path_buf)
            .ok_or_else(|| ServeError::Unsupported(format!("tether {j} has no served reel")))?;
        formation.push((*id, profile.clone(), port));
    }
    Ok(Built {
        world,
        judge: ServeJudge::Deployment(Box::new(DeploymentJudge::new(
            loaded,
            deployment.kind,
            slots,
            profiles,
        ))),
        judge_ids: slots.to_vec(),
        formation,
    })
}

impl Serve {
    /// Build the plant (and a formation's tethers and served reels), bind every transport
    /// and write `<dir>/onboard-sim<N>.toml` (and a formation's `profile-sim<N>.csv`).
    pub fn prepare(loaded: &LoadedScenario, options: ServeOptions) -> Result<Serve, ServeError> {
        Serve::prepare_with_processes(loaded, options, None)
    }

    /// [`Serve::prepare`] for a runner that starts the `fly` processes and puts their pids
    /// into `pids` as it does (`hil`), so that the schedule's `sigstop` and `kill9` can reach
    /// them.
    pub fn prepare_with_processes(
        loaded: &LoadedScenario,
        options: ServeOptions,
        pids: Option<faults::FlyPids>,
    ) -> Result<Serve, ServeError> {
        let deviated;
        let loaded = match options.plant_thrust_scale {
            Some(scale) => {
                deviated = with_plant_thrust_scale(loaded, scale)?;
                &deviated
            }
            None => loaded,
        };
        let scenario = &loaded.scenario;
        check_faults(loaded, &options, pids.is_some())?;
        let dir = absolute(&options.dir);
        std::fs::create_dir_all(&dir).map_err(io(format!("creating {}", dir.display())))?;
        let epoch = Instant::now();
        let key_file = dir.join("link.key");
        let key = if options.signed {
            Some(write_run_key(&key_file)?)
        } else {
            None
        };
        let Built {
            world,
            judge,
            judge_ids,
            formation,
        } = build(loaded, &options)?;
        if options.operator && (!options.signed || !formation.is_empty()) {
            return Err(ServeError::StartAt(
                "an operator start needs signing (groundctl signs) and single simulators: a \
                 formation starts spinning, so its programs start with the plant"
                    .into(),
            ));
        }
        // The station's clock is this host's CLOCK_MONOTONIC, as the vision service's and
        // groundctl's are, so that a `start --at` in ground-station time means one instant.
        let station_clock_ns = camera::monotonic_ns_at(epoch) as i64;
        let station = GroundStation::start(
            GroundStationConfig {
                signing: key
                    .clone()
                    .map(|key| ground_link::signing::SigningSettings {
                        key,
                        link_id: STATION_LINK_ID,
                    }),
                ..GroundStationConfig::new(
                    "127.0.0.1:0"
                        .parse()
                        .map_err(|e| io("address")(std::io::Error::other(e)))?,
                    GROUND_SYSTEM,
                    station_clock_ns,
                )
            },
            epoch,
        )?;
        let rig_file = loaded
            .sources
            .iter()
            .map(|s| s.path.clone())
            .find(|p| p.file_name().is_some_and(|n| n == "rig.toml"));
        let rig_file = absolute(&rig_file.unwrap_or_else(|| scenario_relative(loaded, "rig")));
        let gains_file = absolute(&scenario_relative(loaded, "gains"));
        // With the vision service in the loop, it is the programs' ground station.
        let vision = match &options.vision {
            Some(v) => {
                let (config, _) = testbed_config::load_vision(&v.config)?;
                Some((v, config, free_udp_port()?))
            }
            None => None,
        };
        let (ground_station, ground_system_id, ground_component_id) = match &vision {
            Some((_, _, bind)) => (*bind, VISION_SYSTEM, VISION_COMPONENT),
            None => (station.local_addr(), GROUND_SYSTEM, 197),
        };
        // Every program's command link, for groundctl and, in a formation, each other.
        let mut command_links = Vec::new();
        for sim in &scenario.simulators {
            command_links.push((sim.id, free_udp_port()?));
        }
        let mut sims = Vec::new();
        let mut receivers = Vec::new();
        for sim in &scenario.simulators {
            let (gyro_master, gyro_slave, gyro_path) = open_gyro_pty()?;
            let valve_socket = dir.join(format!("valves-sim{}.sock", sim.id));
            if valve_socket.exists() {
                std::fs::remove_file(&valve_socket)
                    .map_err(io(format!("removing {}", valve_socket.display())))?;
            }
            let receiver = ValveChannelReceiver::bind(&valve_socket)
                .map_err(io(format!("binding {}", valve_socket.display())))?;
            let fly_bind = free_udp_port()?;
            let relay = if vision.is_none() && faults::needs_relay(&scenario.faults, sim.id) {
                Some(faults::Relay::bind(
                    station.local_addr(),
                    fly_bind,
                    scenario.seed ^ u64::from(sim.id),
                )?)
            } else {
                None
            };
            let log_dir = dir.join(format!("sim{}", sim.id));
            // A formation's simulator flies its profile with its reel; one alone, its hold
            // or slew.
            let (profile, reference, reel) = match formation.iter().find(|(id, _, _)| *id == sim.id)
            {
                Some((_, profile, port)) => {
                    let path = dir.join(format!("profile-sim{}.csv", sim.id));
                    std::fs::write(
                        &path,
                        guidance::profile::write_profile(&profile.header, &profile.samples),
                    )
                    .map_err(io(format!("writing {}", path.display())))?;
                    (Some(path), None, Some(ReelPort { port: port.clone() }))
                }
                None => (
                    None,
                    Some(OnboardReference {
                        initial: sim.initial,
                        motion: sim.reference.clone(),
                    }),
                    None,
                ),
            };
            let onboard = OnboardConfig {
                simulator: sim.id,
                rig: rig_file.clone(),
                gains: gains_file.clone(),
                profile,
                reference,
                log_dir: log_dir.clone(),
                valves: ValveBackend {
                    gpio: None,
                    channel: Some(ValveChannelSocket {
                        socket: valve_socket.clone(),
                    }),
                },
                heartbeat: HeartbeatBackend {
                    gpio: None,
                    channel: true,
                },
                gyro: GyroPort {
                    port: gyro_path,
                    baud_rate_bit_s: 921_600,
                },
                reel,
                ground_link: GroundLinkSettings {
                    bind: fly_bind,
                    ground_station: relay.as_ref().map_or(ground_station, |r| r.down_addr),
                    system_id: sim.id,
                    component_id: 1,
                    ground_system_id,
                    ground_component_id,
                    timesync_interval_ms: 50,
                    fix_queue: 32,
                    signing: key.as_ref().map(|_| LinkSigning {
                        key_file: key_file.clone(),
                        link_id: sim.id,
                    }),
                },
                command_link: Some(CommandLinkSettings {
                    bind: command_links
                        .iter()
                        .find(|(id, _)| *id == sim.id)
                        .map_or(fly_bind, |(_, a)| *a),
                    telemetry_to: Vec::new(),
                    peers: if formation.is_empty() {
                        Vec::new()
                    } else {
                        command_links
                            .iter()
                            .filter(|(id, _)| *id != sim.id)
                            .map(|(id, address)| PeerAddress {
                                id: *id,
                                address: *address,
                            })
                            .collect()
                    },
                    watch_ground_heartbeat: true,
                }),
                start: if options.operator {
                    StartMode::Operator
                } else {
                    StartMode::AtEpoch
                },
                realtime: RealtimeConfig {
                    control_priority: options.control_priority,
                    pwm_priority: options.pwm_priority,
                    cpu: None,
                    lock_memory: false,
                },
            };
            let text = toml::to_string(&onboard)
                .map_err(|e| io("writing the on-board file")(std::io::Error::other(e)))?;
            let onboard_file = dir.join(format!("onboard-sim{}.toml", sim.id));
            std::fs::write(&onboard_file, &text)
                .map_err(io(format!("writing {}", onboard_file.display())))?;
            OnboardConfig::parse(&onboard_file, &text)?;
            receivers.push(receiver);
            sims.push(SimulatorLinks {
                id: sim.id,
                onboard_file,
                log_dir,
                gyro_master: Some(gyro_master),
                _gyro_slave: gyro_slave,
                fly_bind,
                valve_socket,
                relay,
            });
        }
        if key.is_some() {
            write_station_file(&dir, &key_file, &command_links)?;
        }
        let camera = match vision {
            Some((v, config, bind)) => {
                let targets: Vec<(u8, SocketAddr)> =
                    sims.iter().map(|s| (s.id, s.fly_bind)).collect();
                let ids: Vec<u8> = sims.iter().map(|s| s.id).collect();
                let stream = dir.join("camera.sock");
                let server = camera::CameraServer::bind(&stream, &config, &ids, &v.settings)?;
                let config = camera::write_vision_config(&dir, &config, &targets)?;
                Some((
                    server,
                    VisionLaunch {
                        config,
                        stream,
                        bind,
                        key_file: key.as_ref().map(|_| key_file.clone()),
                    },
                ))
            }
            None => None,
        };
        Ok(Serve {
            loaded: loaded.clone(),
            options,
            epoch,
            world,
            judge,
            judge_ids,
            station,
            sims,
            receivers,
            camera,
            pids,
            station_clock_ns,
        })
    }

    /// How to start `vision run` for this run, when the vision service is in the loop.
    pub fn vision_launch(&self) -> Option<&VisionLaunch> {
        self.camera.as_ref().map(|(_, l)| l)
    }

    /// Each simulator's transports and on-board file.
    pub fn simulators(&self) -> &[SimulatorLinks] {
        &self.sims
    }

    /// The run directory.
    pub fn dir(&self) -> PathBuf {
        absolute(&self.options.dir)
    }

    /// How long the run lasts, s.
    pub fn duration_s(&self) -> f64 {
        self.options
            .duration_s
            .unwrap_or(self.loaded.scenario.duration_s)
    }

    /// Serve's clock (ns since serve was prepared) at the start instant.
    fn origin_ns(&self) -> Result<u64, ServeError> {
        let Some(start_at) = self.options.start_at else {
            return Ok(0);
        };
        let (now_sys, now_ns) = (SystemTime::now(), elapsed_ns(self.epoch));
        let ahead = start_at.duration_since(now_sys).map_err(|e| {
            ServeError::StartAt(format!(
                "it passed {:.3} s ago; give an instant ahead of now",
                e.duration().as_secs_f64()
            ))
        })?;
        if ahead > START_AHEAD_MAX {
            return Err(ServeError::StartAt(format!(
                "it is {:.0} s ahead, more than {} s",
                ahead.as_secs_f64(),
                START_AHEAD_MAX.as_secs()
            )));
        }
        Ok(now_ns + u64::try_from(ahead.as_nanos()).unwrap_or(u64::MAX))
    }

    /// Run in real time from the start instant for the duration (or until `stop` is set).
    /// The result is judged with [`Served::judge`] once the flight logs are complete.
    pub fn run(self, stop: &AtomicBool) -> Result<Served, ServeError> {
        let duration_s = self.duration_s();
        let origin_ns = self.origin_ns()?;
        if self.options.plant_priority > 0 {
            if let Err(e) =
                firmware_host::hw::realtime::set_thread_fifo(self.options.plant_priority)
            {
                tracing::warn!(
                    priority = self.options.plant_priority,
                    error = %e,
                    "SCHED_FIFO refused for the plant loop; it runs at normal priority"
                );
            }
        }
        let Serve {
            loaded,
            options: _,
            epoch,
            mut world,
            judge,
            judge_ids,
            station,
            mut sims,
            receivers,
            camera,
            pids,
            station_clock_ns,
        } = self;
        let mut camera = camera.map(|(c, _)| c);
        let monotonic_epoch_ns = camera::monotonic_ns_at(epoch);
        let rig = &loaded.rig;
        let watchdog_ns = (rig.valves.watchdog_timeout_ms * 1e6).round() as u64;
        let cycle_ns = u64::from(rig.timing.control_cycle_ms) * 1_000_000;

        // The valve channel's receivers: one thread each, stamping receive time.
        let (tx, rx) = mpsc::channel::<(usize, u64, ValveMessage)>();
        let done = Arc::new(AtomicBool::new(false));
        let malformed: Vec<Arc<AtomicU64>> = receivers
            .iter()
            .map(|_| Arc::new(AtomicU64::new(0)))
            .collect();
        let mut threads: Vec<JoinHandle<()>> = Vec::new();
        for (slot, mut receiver) in receivers.into_iter().enumerate() {
            let (tx, done, bad) = (tx.clone(), Arc::clone(&done), Arc::clone(&malformed[slot]));
            let spawned = std::thread::Builder::new()
                .name(format!("valve-rx-{slot}"))
                .spawn(move || {
                    while !done.load(Ordering::Relaxed) {
                        match receiver.recv(Duration::from_millis(10)) {
                            Ok(Some(m)) => {
                                let at = elapsed_ns(epoch);
                                if tx.send((slot, at, m)).is_err() {
                                    break;
                                }
                            }
                            Ok(None) => {}
                            Err(e) => {
                                tracing::error!(error = %e, "valve channel receive failed");
                                std::thread::sleep(Duration::from_millis(10));
                            }
                        }
                        bad.store(receiver.malformed(), Ordering::Relaxed);
                    }
                })
                .map_err(io("starting the valve channel's receiver"))?;
            threads.push(spawned);
        }
        drop(tx);

        let mut boards: Vec<ValveBoard> = sims.iter().map(|s| ValveBoard::new(s.id)).collect();
        let mut gyro_out: Vec<GyroOut> = sims
            .iter_mut()
            .map(|s| GyroOut::new(s.gyro_master.take()))
            .collect();
        let sim_ids: Vec<u8> = sims.iter().map(|s| s.id).collect();
        let mut injector = faults::Injector::new(
            &loaded.scenario.faults,
            &sim_ids,
            &judge_ids,
            pids,
            loaded.scenario.seed,
            cycle_ns,
        );
        let relays: Vec<Option<faults::Relay>> = sims.iter_mut().map(|s| s.relay.take()).collect();
        // The last fix before a frozen pose, by slot.
        let mut frozen: Vec<Option<rig_api::PoseFix>> = vec![None; sims.len()];
        // The last gyro sample before a `gyro-freeze`, sent again in place of each new one.
        let mut frozen_gyro: Vec<Option<rig_api::GyroSample>> = vec![None; sims.len()];
        // Judge slot -> index into sims/boards.
        let judge_index: Vec<Option<usize>> = judge_ids
            .iter()
            .map(|id| sims.iter().position(|s| s.id == *id))
            .collect();
        let wire = GyroWire::new(30);
        let mut figures = RealtimeFigures {
            plant_thrust_scale: self.options.plant_thrust_scale,
            watchdog_timeout_ms: rig.valves.watchdog_timeout_ms,
            start_s: origin_ns as f64 * 1e-9,
            ..RealtimeFigures::default()
        };
        let lag_ns = PLANT_LAG.as_nanos() as u64;
        let step_ns = STEP.as_nanos() as u64;
        // Plant time at the end of the run.
        let end_ns = (duration_s * 1e9).round() as u64;
        let mut next_tick_ns = cycle_ns;
        let mut ticks: Vec<Tick> = Vec::with_capacity((end_ns / cycle_ns) as usize + 1);
        let mut batch: Vec<(usize, u64, ValveMessage)> = Vec::new();
        let mut started: Option<Instant> = None;
        let mut k: u64 = 1;
        tracing::info!(
            duration_s,
            start_in_s = origin_ns.saturating_sub(elapsed_ns(epoch)) as f64 * 1e-9,
            "serving in real time"
        );
        loop {
            // Serve's clock at this step's deadline: the plant trails it by the lag.
            let deadline_ns = origin_ns + (k * step_ns).min(end_ns + lag_ns);
            sleep_until(epoch, deadline_ns);
            let woke_ns = elapsed_ns(epoch);
            started.get_or_insert_with(Instant::now);
            let late_ns = woke_ns.saturating_sub(deadline_ns);
            figures.max_step_lateness_ms = figures.max_step_lateness_ms.max(late_ns as f64 * 1e-6);
            if late_ns >= step_ns {
                figures.late_steps += 1;
            }
            figures.steps += 1;
            let target_ns = woke_ns
                .saturating_sub(lag_ns)
                .saturating_sub(origin_ns)
                .min(end_ns);

            batch.clear();
            batch.extend(rx.try_iter());
            batch.sort_by_key(|(slot, _, m)| (*slot, m.seq));
            for (slot, recv_ns, m) in batch.drain(..) {
                if let Some(b) = boards.get_mut(slot) {
                    b.receive(&mut world, recv_ns, origin_ns, &m, &mut figures.links);
                }
            }
            for b in &mut boards {
                b.watchdog(&mut world, woke_ns, origin_ns, watchdog_ns, &mut figures);
            }
            // Advance, keeping the truth of each control cycle of the plant.
            while next_tick_ns <= target_ns {
                advance(&mut world, &boards, next_tick_ns, cycle_ns);
                let slots = judge_index
                    .iter()
                    .enumerate()
                    .map(|(slot, index)| {
                        let b = boards.get((*index)?)?;
                        let truth = world.plant().truth(b.id)?;
                        Some(SlotTruth {
                            onboard_s: b.offset_ns.map(|offset| {
                                (next_tick_ns as i128 + i128::from(origin_ns) - i128::from(offset))
                                    as f64
                                    * 1e-9
                            }),
                            truth,
                            line: world.formation().and_then(|f| f.tether_readout(slot)),
                        })
                    })
                    .collect();
                ticks.push(Tick { slots });
                next_tick_ns += cycle_ns;
            }
            advance(&mut world, &boards, target_ns, cycle_ns);
            if !injector.is_empty() {
                injector.step(&mut world, &boards, &mut gyro_out, &relays, origin_ns);
            }
            if let Some(cam) = camera.as_mut() {
                if let Some((index, capture_ns)) = cam.frame_due(world.now().as_nanos()) {
                    // The truths at the capture instant, carried back from now.
                    let back_s = (capture_ns as f64 - world.now().as_nanos() as f64) * 1e-9;
                    let truths: Vec<(u8, BodyKinematics)> = boards
                        .iter()
                        .filter_map(|b| {
                            let t = world.plant().truth(b.id)?;
                            Some((b.id, t.kinematics().coasted(back_s)))
                        })
                        .collect();
                    cam.capture(index, monotonic_epoch_ns + origin_ns + capture_ns, &truths);
                }
            }
            let behind_ns = elapsed_ns(epoch)
                .saturating_sub(origin_ns + lag_ns)
                .saturating_sub(world.now().as_nanos())
                .min(end_ns.saturating_sub(world.now().as_nanos()));
            if behind_ns > MAX_PLANT_BEHIND.as_nanos() as u64 {
                let at_s = world.now().as_secs_f64();
                tracing::error!(
                    plant_s = at_s,
                    behind_s = behind_ns as f64 * 1e-9,
                    "the plant cannot keep up with real time; stopping the run"
                );
                figures.fell_behind_at_s = Some(at_s);
                break;
            }

            // Sensors out: only once the program is up (its first valve message), so a
            // backlog of stale samples never waits for it.
            for (slot, b) in boards.iter().enumerate() {
                let plant = world.plant_mut();
                let sample = plant.take_gyro(b.id);
                let mut fixes = Vec::new();
                while let Some(f) = plant.take_fix(b.id) {
                    fixes.push(f);
                }
                if !b.heard {
                    continue;
                }
                let effects = &injector.effects[slot];
                if let (Some(sample), Some(out), false) =
                    (sample, gyro_out.get_mut(slot), effects.gyro_silent)
                {
                    let sample = match frozen_gyro[slot] {
                        Some(last) if effects.gyro_freeze => last,
                        _ => {
                            frozen_gyro[slot] = Some(sample);
                            sample
                        }
                    };
                    let garble = effects.gyro_garble.then_some(&mut injector.rng);
                    out.send(&wire, &sample, &mut figures.links, garble);
                }
                let effects = &injector.effects[slot];
                if let Some(links) = sims.get(slot).filter(|_| camera.is_none()) {
                    // Its program, or its relay.
                    let fix_to = relays[slot].as_ref().map_or(links.fly_bind, |r| r.up_addr);
                    for f in fixes {
                        if effects.fixes_stop {
                            continue;
                        }
                        // A frozen pose: the last fix before it (or the first, if none
                        // came before), with each new capture time.
                        let f = match frozen[slot] {
                            Some(last) if effects.fixes_freeze => rig_api::PoseFix {
                                capture_time: f.capture_time,
                                ..last
                            },
                            _ => {
                                frozen[slot] = Some(f);
                                f
                            }
                        };
                        let fix = StationFix {
                            capture_time: Timestamp::from_nanos(
                                (f.capture_time.as_nanos() as i128
                                    + i128::from(origin_ns)
                                    + i128::from(station_clock_ns))
                                .clamp(0, i128::from(u64::MAX))
                                    as u64,
                            ),
                            x_m: f.x_m,
                            y_m: f.y_m,
                            heading_rad: f.heading_rad,
                            sigma_pos_m: f.sigma_pos_m,
                            sigma_heading_rad: f.sigma_heading_rad,
                        };
                        match station.send_fix(fix_to, &fix) {
                            Ok(()) => figures.links.fixes_sent += 1,
                            Err(e) => {
                                if figures.links.fix_send_errors == 0 {
                                    tracing::warn!(error = %e, "ODOMETRY not sent");
                                }
                                figures.links.fix_send_errors += 1;
                            }
                        }
                    }
                }
            }
            if target_ns >= end_ns || stop.load(Ordering::Relaxed) {
                break;
            }
            k += 1;
        }
        let wall_time_s = started.map_or(0.0, |s| s.elapsed().as_secs_f64());
        done.store(true, Ordering::Relaxed);
        for t in threads {
            let _ = t.join();
        }
        for bad in &malformed {
            figures.links.valve_malformed += bad.load(Ordering::Relaxed);
        }
        figures.links.timesync_answered = station.answered();
        let refused = station.signing_refusals();
        figures.links.station_refused_unsigned = refused.unsigned;
        figures.links.station_refused_bad_signature = refused.bad_signature;
        figures.links.station_refused_replay = refused.replay;
        if let Some(f) = world.formation() {
            for j in 0..3 {
                if let Some(s) = f.reel_link_stats(j) {
                    figures.links.reel_requests += s.requests_heard;
                    figures.links.reel_bad_requests += s.bad_requests;
                }
            }
        }
        for b in &mut boards {
            b.finish(&world, &mut figures);
            if let Some(offset) = b.offset_ns {
                figures.clock_offsets_ns.push((b.id, offset));
            }
        }
        figures.origin_ns = origin_ns;
        figures.faults = injector.finish(&world);
        for r in &mut figures.faults {
            if r.kind != testbed_config::FaultKind::FrozenPose.name() || r.injected_at_s.is_none() {
                continue;
            }
            let slot = sim_ids.iter().position(|id| *id == r.simulator);
            let pose = slot.and_then(|s| frozen.get(s).copied().flatten());
            if let (Some(p), Some(t)) = (pose, world.plant().truth(r.simulator)) {
                r.truth_off_frozen_pose_m = Some((t.x_m - p.x_m).hypot(t.y_m - p.y_m));
            }
        }
        // The programs still fly until they are stopped: their lines stay up until judged.
        for ((s, out), relay) in sims.iter_mut().zip(gyro_out).zip(relays) {
            s.gyro_master = out.file;
            s.relay = relay;
        }
        // Closing the stream ends `vision run`.
        figures.camera = camera.map(camera::CameraServer::finish);
        Ok(Served {
            loaded,
            world,
            judge,
            judge_ids,
            ticks,
            figures,
            wall_time_s,
            log_dirs: sims.iter().map(|s| (s.id, s.log_dir.clone())).collect(),
            links: sims,
        })
    }
}

/// A finished real-time run, not judged yet: the truth record, the world as it ended (a
/// formation's reels still answer, so the programs can stop theirs), serve's figures.
pub struct Served {
    loaded: LoadedScenario,
    world: SimWorld,
    judge: ServeJudge,
    judge_ids: Vec<u8>,
    ticks: Vec<Tick>,
    figures: RealtimeFigures,
    wall_time_s: f64,
    log_dirs: Vec<(u8, PathBuf)>,
    /// Kept open until judged: a program still flying sees its devices, not a hang-up,
    /// until it is stopped.
    links: Vec<SimulatorLinks>,
}

impl Drop for SimulatorLinks {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.valve_socket);
    }
}

impl std::fmt::Debug for Served {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Served")
            .field("scenario", &self.loaded.scenario.name)
            .field("ticks", &self.ticks.len())
            .finish_non_exhaustive()
    }
}

impl Served {
    /// Each simulator's flight-log directory.
    pub fn log_dirs(&self) -> &[(u8, PathBuf)] {
        &self.log_dirs
    }

    /// Judge the run by the lockstep runner's judge, each simulator's cycles paired with
    /// what its flight log `flown` says it flew then (a simulator without a log is judged
    /// on the plant alone).
    pub fn judge(self, flown: &[(u8, FlownLog)]) -> ServeSummary {
        let Served {
            loaded,
            world,
            mut judge,
            judge_ids,
            ticks,
            mut figures,
            wall_time_s,
            log_dirs: _,
            mut links,
        } = self;
        for l in &mut links {
            if let Some(relay) = l.relay.take() {
                figures.relays.push(relay.finish(l.id));
            }
        }
        drop(links);
        for r in &mut figures.faults {
            let Some(injected_s) = r.injected_at_s else {
                continue;
            };
            let log = flown
                .iter()
                .find(|(id, _)| *id == r.simulator)
                .map(|(_, l)| l);
            let mut d = match (log, r.onboard_at_s) {
                (Some(log), Some(at)) => faults::detect(log, at),
                _ => faults::Detection::default(),
            };
            // The cuts are on serve's clock; the injection on the plant's.
            let injected_serve_s = injected_s + figures.start_s;
            d.watchdog_cut_after_s = figures
                .cuts
                .iter()
                .filter(|c| c.simulator == r.simulator && c.cut_s >= injected_serve_s - 1e-9)
                .map(|c| c.cut_s - injected_serve_s)
                .reduce(f64::min);
            r.detection = Some(d);
        }
        let logs: Vec<Option<&FlownLog>> = judge_ids
            .iter()
            .map(|id| flown.iter().find(|(f, _)| f == id).map(|(_, l)| l))
            .collect();
        judge::judge_ticks(&mut judge, &ticks, &logs, loaded.rig.cycle_s());
        let simulators: Vec<_> = judge_ids
            .iter()
            .enumerate()
            .map(|(slot, id)| {
                let stats = world.plant().stats(*id).copied().unwrap_or_default();
                simulator_summary(
                    &loaded,
                    *id,
                    &judge.tracking(slot),
                    &stats,
                    &OnboardCounts::default(),
                )
            })
            .collect();
        let formation = match &judge {
            ServeJudge::Deployment(j) => Some(j.figures(&world, &simulators)),
            ServeJudge::Reference(_) => None,
        };
        let sim_time_s = world.now().as_secs_f64();
        let cycles = (sim_time_s / loaded.rig.cycle_s()).floor() as u64;
        let summary = Summary {
            scenario: loaded.scenario.name.clone(),
            seed: loaded.scenario.seed,
            sim_time_s,
            wall_time_s,
            speedup: sim_time_s / wall_time_s.max(1e-9),
            cycles,
            overruns: 0,
            simulators,
            formation,
            formation_comparison: None,
        };
        ServeSummary {
            summary,
            realtime: figures,
        }
    }
}

impl ServeSummary {
    /// Write `summary.json` into `dir`.
    pub fn write(&self, dir: &Path) -> Result<PathBuf, ServeError> {
        let path = dir.join("summary.json");
        let json = serde_json::to_string_pretty(self)
            .map_err(|e| io("summary.json")(std::io::Error::other(e)))?;
        std::fs::write(&path, json + "\n").map_err(io(format!("writing {}", path.display())))?;
        Ok(path)
    }
}

fn scenario_relative(loaded: &LoadedScenario, which: &str) -> PathBuf {
    let name = format!("{which}.toml");
    loaded
        .sources
        .iter()
        .map(|s| s.path.clone())
        .find(|p| p.file_name().is_some_and(|n| n.to_string_lossy() == name))
        .unwrap_or_else(|| PathBuf::from(name))
}

fn elapsed_ns(epoch: Instant) -> u64 {
    u64::try_from(Instant::now().saturating_duration_since(epoch).as_nanos()).unwrap_or(u64::MAX)
}

fn sleep_until(epoch: Instant, deadline_ns: u64) {
    let deadline = epoch + Duration::from_nanos(deadline_ns);
    let now = Instant::now();
    if deadline > now {
        std::thread::sleep(deadline - now);
    }
}

/// Advance the plant to `t_ns`, keeping every powered, open valve open (a held valve is
/// re-commanded at each step, so it stays open however long the program holds it).
fn advance(world: &mut SimWorld, boards: &[ValveBoard], t_ns: u64, cycle_ns: u64) {
    if t_ns <= world.now().as_nanos() {
        return;
    }
    world.advance_to(Timestamp::from_nanos(t_ns));
    for b in boards {
        if b.holding_open() {
            b.command(world.plant_mut(), cycle_ns);
        }
    }
}
