//! Real-time hardware-in-the-loop: the simulated rig served to the unmodified on-board
//! program (`firmware-host fly`, its own process) over the real transports.
//!
//! - the plant advances in real time on the host's monotonic clock, in absolute 1 ms steps
//!   trailing the wall clock by [`PLANT_LAG`] (so an edge that arrives within that lag is
//!   applied at its exact time); a step that wakes a whole step late is counted;
//! - the gyro model's samples go out as the device's bytes ([`GyroWire`]) on a
//!   pseudo-terminal (raw, master non-blocking: a missing reader drops samples, counted);
//! - the camera-fix model's fixes (noise, latency, dropouts as in lockstep) go out as
//!   ODOMETRY from a [`GroundStation`] that answers TIMESYNC, capture time on its clock;
//! - the valve channel's edges are applied to the plant at their on-board time mapped onto
//!   serve's clock (the epoch offset learnt as the minimum of receive time minus on-board
//!   stamp over recent messages), through the plant's valve delays;
//! - the valve-power watchdog: no heartbeat for `rig.toml [valves] watchdog_timeout_ms`
//!   cuts the simulator's valve power (every valve closed at the cut time, edges ignored)
//!   until heartbeats resume.
//!
//! At the end the truth record is judged by the lockstep runner's judge and written as
//! `summary.json` with a `realtime` object (docs/realtime-hil.md).

pub mod camera;
pub mod hil;

use crate::gyro_wire::GyroWire;
use crate::plant::Plant;
use crate::runner::single::ReferenceJudge;
use crate::runner::summary::Summary;
use crate::runner::{Judge, OnboardCounts, simulator_summary};
use crate::world::SimWorld;
use firmware_host::hw::valve_channel::{MessageKind, ValveChannelReceiver, ValveMessage};
use firmware_host::onboard::config::{
    GroundLinkSettings, GyroPort, HeartbeatBackend, OnboardConfig, OnboardReference,
    RealtimeConfig, ValveBackend, ValveChannelSocket,
};
use ground_link::station::{GroundStation, GroundStationConfig, StationFix};
use nix::pty::openpty;
use nix::sys::termios::{SetArg, cfmakeraw, tcgetattr, tcsetattr};
use rig_api::{THRUSTER_COUNT, Timestamp, ValveCommand};
use serde::Serialize;
use std::collections::VecDeque;
use std::io::Write;
use std::net::{SocketAddr, UdpSocket};
use std::os::fd::OwnedFd;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, mpsc};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use testbed_config::LoadedScenario;

/// The plant's step on the host clock.
pub const STEP: Duration = Duration::from_millis(1);
/// How far the plant trails serve's clock: edges arriving within it apply at their time.
pub const PLANT_LAG: Duration = Duration::from_millis(5);
/// The ground station's clock runs this far ahead of serve's clock (any offset works: the
/// on-board program learns it by TIMESYNC).
pub const STATION_AHEAD_NS: i64 = 5_000_000_000;
/// Messages over which the epoch offset's minimum is taken (about two seconds).
const OFFSET_WINDOW: usize = 64;
/// Gyro bytes kept for a slow reader before samples are dropped.
const GYRO_PENDING_MAX: usize = 4096;
const GROUND_SYSTEM: u8 = 255;

/// Why serve could not run.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ServeError {
    /// The scenario is not a single-simulator one.
    #[error("{0}")]
    Unsupported(String),
    /// The plant could not be built.
    #[error("building the plant: {0}")]
    Plant(#[from] crate::plant::PlantError),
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
    /// From each flight log, where read (filled by `hil`).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub onboard: Vec<hil::OnboardFigures>,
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
    gyro_master: std::fs::File,
    _gyro_slave: OwnedFd,
    fly_bind: SocketAddr,
    valve_socket: PathBuf,
}

/// Serve, set up: every transport bound, the on-board files written.
pub struct Serve {
    loaded: LoadedScenario,
    options: ServeOptions,
    epoch: Instant,
    world: SimWorld,
    station: GroundStation,
    sims: Vec<SimulatorLinks>,
    receivers: Vec<ValveChannelReceiver>,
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

fn open_gyro_pty() -> Result<(std::fs::File, OwnedFd, PathBuf), ServeError> {
    let pty = openpty(None, None).map_err(|e| io("openpty")(e.into()))?;
    for fd in [&pty.master, &pty.slave] {
        let mut t = tcgetattr(fd).map_err(|e| io("tcgetattr")(e.into()))?;
        cfmakeraw(&mut t);
        tcsetattr(fd, SetArg::TCSANOW, &t).map_err(|e| io("tcsetattr")(e.into()))?;
    }
    let path = nix::unistd::ttyname(&pty.slave).map_err(|e| io("ttyname")(e.into()))?;
    let flags = nix::fcntl::fcntl(&pty.master, nix::fcntl::FcntlArg::F_GETFL)
        .map_err(|e| io("F_GETFL")(e.into()))?;
    let flags = nix::fcntl::OFlag::from_bits_truncate(flags) | nix::fcntl::OFlag::O_NONBLOCK;
    nix::fcntl::fcntl(&pty.master, nix::fcntl::FcntlArg::F_SETFL(flags))
        .map_err(|e| io("F_SETFL")(e.into()))?;
    Ok((std::fs::File::from(pty.master), pty.slave, path))
}

fn free_udp_port() -> Result<SocketAddr, ServeError> {
    UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .map_err(io("a free UDP port"))
}

fn absolute(p: &Path) -> PathBuf {
    std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf())
}

impl Serve {
    /// Build the plant, bind every transport and write `<dir>/onboard-sim<N>.toml`.
    pub fn prepare(loaded: &LoadedScenario, options: ServeOptions) -> Result<Serve, ServeError> {
        let scenario = &loaded.scenario;
        if scenario.deployment.is_some() || scenario.reel_bench.is_some() {
            return Err(ServeError::Unsupported(format!(
                "scenario `{}`: serve flies single simulators only (no deployment, no reel bench)",
                scenario.name
            )));
        }
        let dir = absolute(&options.dir);
        std::fs::create_dir_all(&dir).map_err(io(format!("creating {}", dir.display())))?;
        let epoch = Instant::now();
        let world = SimWorld::new(loaded)?;
        let station = GroundStation::start(
            GroundStationConfig::new(
                "127.0.0.1:0"
                    .parse()
                    .map_err(|e| io("address")(std::io::Error::other(e)))?,
                GROUND_SYSTEM,
                STATION_AHEAD_NS,
            ),
            epoch,
        )?;
        let rig_file = loaded
            .sources
            .iter()
            .map(|s| s.path.clone())
            .find(|p| p.file_name().is_some_and(|n| n == "rig.toml"));
        let rig_file = absolute(&rig_file.unwrap_or_else(|| scenario_relative(loaded, "rig")));
        let gains_file = absolute(&scenario_relative(loaded, "gains"));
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
            let log_dir = dir.join(format!("sim{}", sim.id));
            let onboard = OnboardConfig {
                simulator: sim.id,
                rig: rig_file.clone(),
                gains: gains_file.clone(),
                profile: None,
                reference: Some(OnboardReference {
                    initial: sim.initial,
                    motion: sim.reference.clone(),
                }),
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
                reel: None,
                ground_link: GroundLinkSettings {
                    bind: fly_bind,
                    ground_station: station.local_addr(),
                    system_id: sim.id,
                    component_id: 1,
                    ground_system_id: GROUND_SYSTEM,
                    ground_component_id: 197,
                    timesync_interval_ms: 50,
                    fix_queue: 32,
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
                gyro_master,
                _gyro_slave: gyro_slave,
                fly_bind,
                valve_socket,
            });
        }
        Ok(Serve {
            loaded: loaded.clone(),
            options,
            epoch,
            world,
            station,
            sims,
            receivers,
        })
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

    /// Run in real time for the duration (or until `stop` is set), then judge.
    pub fn run(self, stop: &AtomicBool) -> Result<ServeSummary, ServeError> {
        let duration_s = self.duration_s();
        let Serve {
            loaded,
            options: _,
            epoch,
            mut world,
            station,
            sims,
            receivers,
        } = self;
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

        let mut state: Vec<SimState> = sims.iter().map(|s| SimState::new(s.id)).collect();
        let mut gyro_out: Vec<GyroOut> = sims
            .iter()
            .map(|s| GyroOut {
                file: &s.gyro_master,
                pending: Vec::with_capacity(GYRO_PENDING_MAX),
            })
            .collect();
        let wire = GyroWire::new(30);
        let mut judge = ReferenceJudge::new(&loaded);
        let mut figures = RealtimeFigures {
            watchdog_timeout_ms: rig.valves.watchdog_timeout_ms,
            ..RealtimeFigures::default()
        };
        let lag_ns = PLANT_LAG.as_nanos() as u64;
        let step_ns = STEP.as_nanos() as u64;
        let end_ns = (duration_s * 1e9).round() as u64 + lag_ns;
        let mut next_judge_ns = cycle_ns;
        let mut batch: Vec<(usize, u64, ValveMessage)> = Vec::new();
        let started = Instant::now();
        let mut k: u64 = 1;
        tracing::info!(duration_s, "serving in real time");
        loop {
            let deadline_ns = (k * step_ns).min(end_ns);
            sleep_until(epoch, deadline_ns);
            let woke_ns = elapsed_ns(epoch);
            let late_ns = woke_ns.saturating_sub(deadline_ns);
            figures.max_step_lateness_ms = figures.max_step_lateness_ms.max(late_ns as f64 * 1e-6);
            if late_ns >= step_ns {
                figures.late_steps += 1;
            }
            figures.steps += 1;
            let target_ns = woke_ns.saturating_sub(lag_ns).min(end_ns - lag_ns);

            batch.clear();
            batch.extend(rx.try_iter());
            batch.sort_by_key(|(slot, _, m)| (*slot, m.seq));
            for (slot, recv_ns, m) in batch.drain(..) {
                let (Some(st), Some(links)) = (state.get_mut(slot), sims.get(slot)) else {
                    continue;
                };
                st.receive(
                    &mut world,
                    links.id,
                    recv_ns,
                    &m,
                    watchdog_ns,
                    &mut figures.links,
                );
            }
            for st in &mut state {
                st.watchdog(&mut world, target_ns, watchdog_ns, &mut figures);
            }
            // Advance, judging each control cycle on the on-board program's clock.
            while next_judge_ns <= target_ns {
                advance(&mut world, &mut state, next_judge_ns, cycle_ns);
                for (slot, st) in state.iter().enumerate() {
                    let (Some(offset), Some(truth)) = (st.offset_ns, world.plant().truth(st.id))
                    else {
                        continue;
                    };
                    let t_s = (next_judge_ns as i128 - offset as i128) as f64 * 1e-9;
                    if t_s >= 0.0 {
                        judge.cycle(slot, t_s, None, &truth, &world);
                    }
                }
                next_judge_ns += cycle_ns;
            }
            advance(&mut world, &mut state, target_ns, cycle_ns);

            // Sensors out: only once the program is up (its first valve message), so a
            // backlog of stale samples never waits for it.
            for (slot, st) in state.iter().enumerate() {
                let plant = world.plant_mut();
                let sample = plant.take_gyro(st.id);
                let mut fixes = Vec::new();
                while let Some(f) = plant.take_fix(st.id) {
                    fixes.push(f);
                }
                if st.offset_ns.is_none() {
                    continue;
                }
                if let (Some(sample), Some(out)) = (sample, gyro_out.get_mut(slot)) {
                    out.send(&wire, &sample, &mut figures.links);
                }
                if let Some(links) = sims.get(slot) {
                    for f in fixes {
                        let fix = StationFix {
                            capture_time: Timestamp::from_nanos(
                                (f.capture_time.as_nanos() as i128 + i128::from(STATION_AHEAD_NS))
                                    .clamp(0, i128::from(u64::MAX))
                                    as u64,
                            ),
                            x_m: f.x_m,
                            y_m: f.y_m,
                            heading_rad: f.heading_rad,
                            sigma_pos_m: f.sigma_pos_m,
                            sigma_heading_rad: f.sigma_heading_rad,
                        };
                        match station.send_fix(links.fly_bind, &fix) {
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
            if deadline_ns >= end_ns || stop.load(Ordering::Relaxed) {
                break;
            }
            k += 1;
        }
        let wall_time_s = started.elapsed().as_secs_f64();
        done.store(true, Ordering::Relaxed);
        for t in threads {
            let _ = t.join();
        }
        for (slot, bad) in malformed.iter().enumerate() {
            let _ = slot;
            figures.links.valve_malformed += bad.load(Ordering::Relaxed);
        }
        figures.links.timesync_answered = station.answered();
        for st in &mut state {
            st.finish(&world, &mut figures);
        }
        for s in &sims {
            let _ = std::fs::remove_file(&s.valve_socket);
        }
        let simulators = state
            .iter()
            .enumerate()
            .map(|(slot, st)| {
                let stats = world.plant().stats(st.id).copied().unwrap_or_default();
                simulator_summary(
                    &loaded,
                    st.id,
                    &judge.tracking(slot),
                    &stats,
                    &OnboardCounts::default(),
                )
            })
            .collect();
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
            formation: None,
            formation_comparison: None,
        };
        Ok(ServeSummary {
            summary,
            realtime: figures,
        })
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
fn advance(world: &mut SimWorld, state: &mut [SimState], t_ns: u64, cycle_ns: u64) {
    if t_ns <= world.now().as_nanos() {
        return;
    }
    world.advance_to(Timestamp::from_nanos(t_ns));
    for st in state.iter() {
        if st.powered && st.levels.iter().any(|l| *l) {
            st.command(world.plant_mut(), cycle_ns);
        }
    }
}

struct GyroOut<'a> {
    file: &'a std::fs::File,
    pending: Vec<u8>,
}

impl GyroOut<'_> {
    fn send(&mut self, wire: &GyroWire, sample: &rig_api::GyroSample, links: &mut LinkCounts) {
        let frame = wire.frame(sample);
        if self.pending.len() + frame.len() > GYRO_PENDING_MAX {
            links.gyro_write_drops += 1;
        } else {
            self.pending.extend_from_slice(&frame);
            links.gyro_samples_sent += 1;
        }
        while !self.pending.is_empty() {
            match self.file.write(&self.pending) {
                Ok(0) => break,
                Ok(n) => {
                    self.pending.drain(..n);
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => {
                    if links.gyro_write_errors == 0 {
                        tracing::warn!(error = %e, "gyro pty write failed");
                    }
                    links.gyro_write_errors += 1;
                    self.pending.clear();
                    break;
                }
            }
        }
    }
}

/// One simulator's valve board: levels, epoch offset, watchdog.
struct SimState {
    id: u8,
    levels: [bool; THRUSTER_COUNT],
    powered: bool,
    offsets: VecDeque<i64>,
    offset_ns: Option<i64>,
    last_seq: Option<u64>,
    last_heartbeat_ns: Option<u64>,
    cut: Option<WatchdogCut>,
    open_at_cut_valve_s: f64,
    restored: bool,
}

impl SimState {
    fn new(id: u8) -> Self {
        SimState {
            id,
            levels: [false; THRUSTER_COUNT],
            powered: true,
            offsets: VecDeque::with_capacity(OFFSET_WINDOW),
            offset_ns: None,
            last_seq: None,
            last_heartbeat_ns: None,
            cut: None,
            open_at_cut_valve_s: 0.0,
            restored: false,
        }
    }

    /// Command the present levels from now on, for one cycle (re-commanded while held).
    fn command(&self, plant: &mut Plant, cycle_ns: u64) {
        if !self.levels.iter().any(|l| *l) {
            plant.close_valves(self.id, "valve channel: every valve closed");
            return;
        }
        let now = plant.now();
        let mut on_time = [Duration::ZERO; THRUSTER_COUNT];
        for (t, open) in on_time.iter_mut().zip(self.levels) {
            if open {
                *t = Duration::from_nanos(cycle_ns);
            }
        }
        let cmd = ValveCommand {
            cycle: 0,
            start: now,
            on_time,
        };
        if let Err(e) = plant.apply_valves(self.id, &cmd) {
            tracing::error!(simulator = self.id, error = %e, "valve levels refused by the plant");
        }
    }

    fn receive(
        &mut self,
        world: &mut SimWorld,
        id: u8,
        recv_ns: u64,
        m: &ValveMessage,
        _watchdog_ns: u64,
        links: &mut LinkCounts,
    ) {
        links.valve_messages += 1;
        if let Some(last) = self.last_seq {
            if m.seq > last + 1 {
                links.valve_seq_gaps += m.seq - last - 1;
            }
            if m.seq < last {
                // A new sender (the program restarted): forget what was learnt of the old one.
                self.offsets.clear();
            }
        }
        self.last_seq = Some(self.last_seq.map_or(m.seq, |l| l.max(m.seq)).max(m.seq));
        let sample = recv_ns as i64 - m.onboard.as_nanos() as i64;
        if self.offsets.len() == OFFSET_WINDOW {
            self.offsets.pop_front();
        }
        self.offsets.push_back(sample);
        let offset = self.offsets.iter().copied().min().unwrap_or(sample);
        self.offset_ns = Some(offset);
        links.valve_transit_max_ms = links
            .valve_transit_max_ms
            .max((sample - offset) as f64 * 1e-6);
        let at_ns = u64::try_from(m.onboard.as_nanos() as i64 + offset).unwrap_or(0);

        match m.kind {
            MessageKind::Heartbeat => {
                links.heartbeats += 1;
                self.last_heartbeat_ns = Some(recv_ns);
                if !self.powered {
                    self.powered = true;
                    self.restored = true;
                    let open_s = world.plant().stats(id).map_or(0.0, |s| s.valve_open_s);
                    if let Some(c) = self.cut.as_mut() {
                        c.restored_s = Some(recv_ns as f64 * 1e-9);
                        c.valve_open_while_cut_s = open_s - self.open_at_cut_valve_s;
                    }
                    tracing::warn!(
                        simulator = id,
                        t_s = recv_ns as f64 * 1e-9,
                        "heartbeats resumed: valve power restored, every valve closed until the next edge"
                    );
                }
            }
            MessageKind::Edge | MessageKind::AllClosed => {
                if !self.powered {
                    if let Some(c) = self.cut.as_mut() {
                        c.edges_ignored += 1;
                    }
                    return;
                }
                let plant_now = world.now().as_nanos();
                let apply_ns = if at_ns < plant_now {
                    links.valve_edges_late += 1;
                    links.valve_edge_late_max_ms = links
                        .valve_edge_late_max_ms
                        .max((plant_now - at_ns) as f64 * 1e-6);
                    plant_now
                } else {
                    at_ns
                };
                world.advance_to(Timestamp::from_nanos(apply_ns));
                let levels = firmware_host::hw::valve_channel::mask_to_levels(m.mask);
                let opens = levels
                    .iter()
                    .zip(self.levels)
                    .any(|(new, old)| *new && !old);
                if opens && self.restored {
                    if let Some(c) = self.cut.as_mut() {
                        c.openings_after_restore += 1;
                    }
                }
                self.levels = levels;
                let cycle_ns = world.plant().control_cycle().as_nanos() as u64;
                self.command(world.plant_mut(), cycle_ns);
            }
        }
    }

    /// Cut the valve power if no heartbeat arrived for the timeout (by serve time `now_ns`).
    fn watchdog(
        &mut self,
        world: &mut SimWorld,
        now_ns: u64,
        watchdog_ns: u64,
        figures: &mut RealtimeFigures,
    ) {
        let Some(last) = self.last_heartbeat_ns else {
            return;
        };
        let cut_ns = last.saturating_add(watchdog_ns);
        if !self.powered || now_ns < cut_ns {
            return;
        }
        if cut_ns > world.now().as_nanos() {
            world.advance_to(Timestamp::from_nanos(cut_ns));
        }
        let at_ns = world.now().as_nanos();
        let plant = world.plant_mut();
        let open_at_cut = plant
            .valve_levels(self.id)
            .map_or(0, |l| l.iter().filter(|o| **o).count() as u32);
        plant.close_valves(self.id, "valve-power watchdog: heartbeat missing");
        self.open_at_cut_valve_s = plant.stats(self.id).map_or(0.0, |s| s.valve_open_s);
        self.levels = [false; THRUSTER_COUNT];
        self.powered = false;
        self.restored = false;
        figures.watchdog_cuts += 1;
        tracing::warn!(
            simulator = self.id,
            last_heartbeat_s = last as f64 * 1e-9,
            cut_s = at_ns as f64 * 1e-9,
            open_at_cut,
            "valve-power watchdog: no heartbeat for the timeout, valve power cut"
        );
        if let Some(prev) = self.cut.take() {
            figures.cuts.push(prev);
        }
        self.cut = Some(WatchdogCut {
            simulator: self.id,
            last_heartbeat_s: last as f64 * 1e-9,
            cut_s: at_ns as f64 * 1e-9,
            restored_s: None,
            open_at_cut,
            valve_open_while_cut_s: 0.0,
            edges_ignored: 0,
            openings_after_restore: 0,
        });
    }

    fn finish(&mut self, world: &SimWorld, figures: &mut RealtimeFigures) {
        if let Some(mut c) = self.cut.take() {
            if c.restored_s.is_none() {
                let now = world.plant().stats(self.id).map_or(0.0, |s| s.valve_open_s);
                c.valve_open_while_cut_s = now - self.open_at_cut_valve_s;
            }
            figures.cuts.push(c);
        }
    }
}
