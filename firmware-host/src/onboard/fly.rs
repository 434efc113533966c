//! `firmware-host fly`: one simulator's flight from start to stop, on its real drivers.
//!
//! The order of a start is the order of safety:
//! 1. the on-board file is read, and the valve lines are requested and driven low before
//!    anything else (before the rig, gains and profile are even read);
//! 2. the rig, gains and profile are loaded and the profile is checked (the arm check);
//! 3. real-time set-up (memory lock, CPU affinity, SCHED_FIFO for this, the control thread)
//!    before any thread starts; what the system refuses is reported once;
//! 4. the threads start: flight log, PWM (at its own priority), gyro reader, reel loop,
//!    ground link. SIGINT and SIGTERM are blocked in all of them, so they reach the control
//!    thread and cut its sleep short;
//! 5. the control loop: one [`FlightLoop`] cycle every 60 ms, the heartbeat toggled after each,
//!    the cycle's telemetry and events pushed to the log without a lock or an allocation.
//!
//! Every end is the same: SIGINT, SIGTERM, or a panic on any thread. The loop latches Safe
//! with the reason, closes every valve and has the PWM thread confirm it, sends the reel its
//! safe set-point and stops the reel loop (motors off, brake on), stops the readers, and
//! finishes the log (summary and index) with the reason. The exit codes are in
//! [`super::signals`].

use super::config::{OnboardConfig, StartMode};
use super::identity::{Identity, identity};
use super::operator::OperatorLink;
use super::signals::{self, StopCause};
use crate::flight_loop::{FlightLoop, NoReel};
use crate::fsw::{FlightError, FlightSoftware};
use crate::hw::clock::{MonotonicClock, MonotonicEpoch, StartAtError};
use crate::hw::gpio::{GpioHeartbeat, GpioLines};
use crate::hw::heartbeat::HeartbeatOutput;
use crate::hw::pwm::{OutputLines, PwmExecutor, PwmOptions, PwmTiming};
use crate::hw::realtime::{self, RealtimeGrant};
use crate::hw::valve_channel::ValveChannel;
use crate::logger::{LogReport, LoggerConfig, LoggerError, OnboardLogger};
use crate::telemetry::CycleTelemetry;
use crate::{ReferenceTrajectory, SafeReason};
use core::time::Duration;
use rig_api::{
    CycleClock, Reel, ReelError, ReelSetpoint, ReelState, THRUSTER_COUNT, Timestamp, ValveError,
    Wake,
};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use testbed_config::{ConfigError, Gains, Rig};

/// Records that can wait in the log queue: about 8 s of cycles with their edges and events.
const LOG_QUEUE: usize = 4096;
/// The log is chunked and flushed at least this often, so a `kill -9` loses at most this much.
const LOG_FLUSH: Duration = Duration::from_millis(500);
pub use crate::hw::clock::START_AT_MAX_AHEAD;

/// How a flight starts, beyond its on-board file.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FlyOptions {
    /// The flight's epoch (on-board time zero) as a Unix time on CLOCK_REALTIME, s, so that
    /// several simulators on synchronised clocks start their profiles together. `None`: the
    /// epoch is the moment the program starts. The first cycle is then one cycle after it.
    pub start_at: Option<f64>,
}

/// Why a flight could not start.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FlyError {
    /// A configuration file is missing or invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A file named by the on-board file could not be read.
    #[error("{file}: cannot read: {source}")]
    Read {
        /// The file.
        file: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The flight software refused to arm (profile, rig or gains).
    #[error("simulator does not arm: {0}")]
    Arm(#[from] FlightError),
    /// The valve outputs or the heartbeat could not be opened.
    #[error("valves: {0}")]
    Valves(ValveError),
    /// The on-board file names a reel, but the rig or gains have none.
    #[error("the on-board file names a reel port, but {0} has no reel section")]
    NoReel(&'static str),
    /// The gyro reader could not start.
    #[error("gyro: {0}")]
    Gyro(#[from] gyro_driver::DriverError),
    /// The reel loop could not start.
    #[error("reel: {0}")]
    Reel(#[from] reel_driver::DriverError),
    /// The ground link could not start.
    #[error("ground link: {0}")]
    GroundLink(#[from] ground_link::GroundLinkError),
    /// The flight log could not be created.
    #[error("flight log: {0}")]
    Log(#[from] LoggerError),
    /// The ground link's signing key could not be used.
    #[error("ground_link.signing: {0}")]
    Key(#[from] ground_link::signing::KeyError),
    /// The on-board file names neither a profile nor a reference.
    #[error("the on-board file names neither a profile nor a [reference]")]
    NoFlight,
    /// A signal handler could not be installed.
    #[error("signal handlers: {0}")]
    Signals(#[from] nix::Error),
    /// The start time (`--start-at`) cannot be kept.
    #[error("--start-at: {0}")]
    StartAt(#[from] StartAtError),
    /// The command link could not start.
    #[error("command link: {0}")]
    Operator(#[from] super::operator::OperatorError),
}

/// How a flight ended.
#[derive(Debug)]
pub struct FlyOutcome {
    /// Why it stopped.
    pub cause: StopCause,
    /// Control cycles flown.
    pub cycles: u64,
    /// The flight log, or why it could not be completed.
    pub log: Result<LogReport, LoggerError>,
    /// What the real-time set-up obtained.
    pub realtime: RealtimeGrant,
}

impl FlyOutcome {
    /// The documented exit code (see [`super::signals`]).
    pub fn exit_code(&self) -> i32 {
        match (&self.cause, &self.log) {
            (StopCause::Panic { .. }, _) => signals::EXIT_PANIC,
            (_, Err(_)) => signals::EXIT_LOG_FAILED,
            (cause, Ok(_)) => cause.exit_code(),
        }
    }
}

/// The valve outputs of either backend behind one type, for the PWM executor.
struct AnyLines(Box<dyn OutputLines>);

impl OutputLines for AnyLines {
    fn set(&mut self, levels: [bool; THRUSTER_COUNT]) -> Result<(), ValveError> {
        self.0.set(levels)
    }

    fn close_all(&mut self) -> Result<(), ValveError> {
        self.0.close_all()
    }
}

/// The reel seam: the real driver, or none on a simulator without a reel.
#[derive(Debug)]
enum OnboardReel {
    None(NoReel),
    Driver(reel_driver::ReelDriver),
}

impl Reel for OnboardReel {
    fn command(&mut self, setpoint: &ReelSetpoint) -> Result<(), ReelError> {
        match self {
            OnboardReel::None(r) => r.command(setpoint),
            OnboardReel::Driver(r) => r.command(setpoint),
        }
    }

    fn state(&mut self) -> Result<Option<ReelState>, ReelError> {
        match self {
            OnboardReel::None(r) => r.state(),
            OnboardReel::Driver(r) => r.state(),
        }
    }
}

/// The cycle clock of a flight: CLOCK_MONOTONIC on absolute deadlines, whose sleep a stop
/// request cuts short (SIGINT and SIGTERM interrupt it, see the module docs), so the valves
/// close within the cycle in which the stop came.
#[derive(Debug)]
struct FlightClock {
    clock: MonotonicClock,
    stop: fn() -> Option<StopCause>,
}

impl CycleClock for FlightClock {
    fn now(&self) -> Timestamp {
        self.clock.now()
    }

    fn sleep_until(&mut self, deadline: Timestamp) -> Wake {
        let stop = self.stop;
        self.clock
            .sleep_until_unless(deadline, || stop().is_some())
            .unwrap_or(Wake {
                at: self.clock.now(),
                overrun: false,
            })
    }
}

/// The rig, gains and profile of a flight, read and checked.
#[derive(Debug)]
pub struct Loaded {
    /// The on-board file.
    pub onboard: OnboardConfig,
    /// The rig.
    pub rig: Rig,
    /// The gains.
    pub gains: Gains,
    /// The flight software, armed with the checked profile.
    pub fsw: FlightSoftware,
    /// The files flown with, verbatim, to attach to the flight log.
    pub files: Vec<(String, Vec<u8>)>,
    /// The ground link's signing, its key read and checked (None: unsigned).
    pub signing: Option<ground_link::signing::SigningSettings>,
    /// The shared parts' hashes and the calibrations, for the ground station's arm check.
    pub identity: Identity,
}

/// Read the rig, gains and profile the on-board file names, check them and arm the flight
/// software. Touches no device.
pub fn load(onboard_path: &Path, onboard: OnboardConfig) -> Result<Loaded, FlyError> {
    let signing = link_signing(&onboard)?;
    let (rig, _) = testbed_config::load_rig(&onboard.rig)?;
    let (gains, _) = testbed_config::load_gains(&onboard.gains)?;
    if onboard.reel.is_some() {
        if rig.reel.is_none() {
            return Err(FlyError::NoReel("the rig file"));
        }
        if gains.reel.is_none() {
            return Err(FlyError::NoReel("the gains file"));
        }
    }
    let fsw = match (&onboard.profile, &onboard.reference) {
        (Some(profile), _) => {
            FlightSoftware::formation_from_file(&rig, &gains, onboard.simulator, profile)?
        }
        (None, Some(r)) => FlightSoftware::new(
            &rig,
            &gains,
            onboard.simulator,
            ReferenceTrajectory::from_config(&r.motion, &r.initial),
        )?,
        // The loader refuses a file with neither.
        (None, None) => return Err(FlyError::NoFlight),
    };
    let fsw = fsw.with_start_policy(match onboard.start {
        StartMode::Operator => crate::safety::StartPolicy::Operator,
        StartMode::AtEpoch => crate::safety::StartPolicy::AtEpoch,
    });
    let identity = identity(
        &rig,
        &onboard.rig,
        &gains,
        &onboard.gains,
        fsw.profile().zip(onboard.profile.as_deref()),
    );
    let mut files = Vec::new();
    let mut named = vec![
        ("onboard.toml", onboard_path),
        ("rig.toml", onboard.rig.as_path()),
        ("gains.toml", onboard.gains.as_path()),
    ];
    if let Some(profile) = &onboard.profile {
        named.push(("profile.csv", profile.as_path()));
    }
    for (name, path) in named {
        let bytes = std::fs::read(path).map_err(|source| FlyError::Read {
            file: path.to_path_buf(),
            source,
        })?;
        files.push((name.to_string(), bytes));
    }
    Ok(Loaded {
        onboard,
        rig,
        gains,
        fsw,
        files,
        signing,
        identity,
    })
}

/// The ground link's signing, its key file read and its permissions checked.
pub(crate) fn link_signing(
    onboard: &OnboardConfig,
) -> Result<Option<ground_link::signing::SigningSettings>, FlyError> {
    let Some(s) = &onboard.ground_link.signing else {
        return Ok(None);
    };
    Ok(Some(ground_link::signing::SigningSettings {
        key: ground_link::signing::LinkKey::load(&s.key_file)?,
        link_id: s.link_id,
    }))
}

/// The valve lines and heartbeat of the on-board file, opened and driven low.
pub(crate) struct Outputs {
    lines: AnyLines,
    heartbeat: Box<dyn HeartbeatOutput>,
    pub(crate) channel: Option<ValveChannel>,
}

pub(crate) fn open_outputs(
    onboard: &OnboardConfig,
    epoch: MonotonicEpoch,
) -> Result<Outputs, FlyError> {
    let channel = match &onboard.valves.channel {
        Some(c) => {
            Some(ValveChannel::new(&c.socket, onboard.simulator, epoch).map_err(FlyError::Valves)?)
        }
        None => None,
    };
    let mut lines = match (&onboard.valves.gpio, &channel) {
        (Some(gpio), _) => AnyLines(Box::new(GpioLines::open(gpio).map_err(FlyError::Valves)?)),
        (None, Some(channel)) => AnyLines(Box::new(channel.lines())),
        (None, None) => {
            return Err(FlyError::Valves(ValveError::Device(
                "the on-board file names no valve outputs".into(),
            )));
        }
    };
    lines.close_all().map_err(FlyError::Valves)?;
    let heartbeat: Box<dyn HeartbeatOutput> = match (&onboard.heartbeat.gpio, &channel) {
        (Some(line), _) => Box::new(GpioHeartbeat::open(line).map_err(FlyError::Valves)?),
        (None, Some(channel)) if onboard.heartbeat.channel => Box::new(channel.heartbeat()),
        _ => {
            return Err(FlyError::Valves(ValveError::Device(
                "the on-board file names no heartbeat output".into(),
            )));
        }
    };
    Ok(Outputs {
        lines,
        heartbeat,
        channel,
    })
}

fn log_path(onboard: &OnboardConfig) -> PathBuf {
    let unix_s = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    onboard
        .log_dir
        .join(format!("flight-sim{}-{unix_s}.mcap", onboard.simulator))
}

/// The gyro driver's settings: the port from the on-board file, the rest from the rig.
pub(crate) fn gyro_config(
    onboard: &OnboardConfig,
    gyro: &testbed_config::GyroModel,
) -> gyro_driver::GyroConfig {
    let ms = |v: f64| Duration::from_secs_f64(v.max(0.0) / 1e3);
    gyro_driver::GyroConfig {
        path: onboard.gyro.port.clone(),
        baud_rate: onboard.gyro.baud_rate_bit_s,
        sample_rate_hz: gyro.sample_rate_hz,
        read_timeout: ms(gyro.link.read_timeout_ms),
        stale_after: ms(gyro.link.stale_after_ms),
        frozen_frames: gyro.link.frozen_messages,
        reopen_interval: ms(gyro.link.reopen_interval_ms),
    }
}

/// The ground link's settings in the form `ground-link` takes.
pub(crate) fn ground_link_config(onboard: &OnboardConfig) -> ground_link::GroundLinkConfig {
    let g = &onboard.ground_link;
    ground_link::GroundLinkConfig {
        bind: g.bind,
        ground_station: g.ground_station,
        simulator: onboard.simulator,
        system_id: g.system_id,
        component_id: g.component_id,
        ground_system_id: g.ground_system_id,
        ground_component_id: g.ground_component_id,
        timesync_interval: Duration::from_millis(u64::from(g.timesync_interval_ms)),
        timesync: ground_link::TimesyncConfig::default(),
        fix_queue: g.fix_queue,
    }
}

/// Fly the simulator the on-board file at `onboard_path` describes until `stop` says why to
/// stop. `on_cycle` sees every cycle's telemetry on the control thread (the binary passes a
/// no-op; tests count with it); it must not block or allocate.
///
/// Call [`signals::install`] first when `stop` is [`signals::requested`].
pub fn fly(
    onboard_path: &Path,
    stop: fn() -> Option<StopCause>,
    on_cycle: &mut dyn FnMut(&CycleTelemetry),
) -> Result<FlyOutcome, FlyError> {
    fly_with(onboard_path, FlyOptions::default(), stop, on_cycle)
}

/// [`fly`] with the start options: with [`FlyOptions::start_at`] the epoch is that Unix
/// time, refused if it passed more than one control cycle ago or is more than
/// [`START_AT_MAX_AHEAD`] away (after the valves are low, before any thread starts).
pub fn fly_with(
    onboard_path: &Path,
    options: FlyOptions,
    stop: fn() -> Option<StopCause>,
    on_cycle: &mut dyn FnMut(&CycleTelemetry),
) -> Result<FlyOutcome, FlyError> {
    // 1. The valves low before anything else.
    let onboard = OnboardConfig::load(onboard_path)?;
    // The epoch is fixed once, here: the valve channel, the PWM executor, the loop and the
    // drivers all count from it.
    let (epoch, instant) = match options.start_at {
        Some(unix_s) => MonotonicEpoch::at_unix_time(unix_s)?,
        None => MonotonicEpoch::now_with_instant(),
    };
    let outputs = open_outputs(&onboard, epoch)?;
    tracing::info!(simulator = onboard.simulator, "valve outputs requested low");

    // 2. The files, checked; the flight software armed.
    let loaded = load(onboard_path, onboard)?;
    let Loaded {
        onboard,
        rig,
        gains,
        mut fsw,
        files,
        signing,
        identity,
    } = loaded;
    if let Some(unix_s) = options.start_at {
        // Past by up to one cycle still flies cycle 1 first; the cycle is the rig's.
        let until = epoch.check_start(fsw.cycle_period(), START_AT_MAX_AHEAD)?;
        tracing::info!(
            simulator = onboard.simulator,
            start_at_unix_s = unix_s,
            in_s = until.as_secs_f64(),
            "the flight starts at the given instant"
        );
    }

    // 3. Real time, before any thread.
    let grant = realtime::apply_process(&onboard.control_realtime());
    grant.log();

    // 4. The threads, with the stop signals blocked in them.
    let _blocked = signals::BlockedInNewThreads::block()?;
    let mut metadata = BTreeMap::new();
    metadata.insert("simulator".to_string(), onboard.simulator.to_string());
    metadata.insert("version".to_string(), env!("CARGO_PKG_VERSION").to_string());
    metadata.insert("git".to_string(), crate::GIT_HASH.to_string());
    metadata.insert(
        "realtime".to_string(),
        serde_json::to_string(&grant).unwrap_or_default(),
    );
    let gyro_config = gyro_config(&onboard, &rig.gyro);
    let gyro = gyro_driver::GyroDriver::start(gyro_config, instant)?;
    let (ground, feed) = ground_link::GroundLink::start_signed(
        ground_link_config(&onboard),
        signing.clone(),
        instant,
    )?;
    let params = super::params::ParamStore::new(&gains, &rig, &onboard.gains, &onboard.rig);
    let mut operator = OperatorLink::start(
        &onboard,
        &identity,
        signing,
        ground.clock_map(),
        instant,
        params,
    )?;
    if let Some(op) = &operator {
        op.prepare(&onboard, &mut fsw);
    }
    let ground = std::sync::Arc::new(ground);
    let mut status_sources: Vec<(String, Box<dyn FnMut() -> serde_json::Value + Send>)> =
        Vec::new();
    let gyro_monitor = gyro.monitor();
    status_sources.push((
        "gyro".into(),
        Box::new(move || serde_json::to_value(gyro_monitor.stats()).unwrap_or_default()),
    ));
    let ground_status = std::sync::Arc::clone(&ground);
    status_sources.push((
        "ground_link".into(),
        Box::new(move || {
            serde_json::json!({
                "link": serde_json::to_value(ground_status.stats()).unwrap_or_default(),
                "timesync": serde_json::to_value(ground_status.timesync()).unwrap_or_default(),
            })
        }),
    ));
    if let Some(channel) = outputs.channel.clone() {
        status_sources.push((
            "valve_channel".into(),
            Box::new(move || serde_json::to_value(channel.stats()).unwrap_or_default()),
        ));
    }
    let reel = match (&onboard.reel, rig.reel.as_ref(), gains.reel.as_ref()) {
        (Some(port), Some(reel_rig), Some(reel_gains)) => OnboardReel::Driver(
            reel_driver::ReelDriver::spawn(&port.port, reel_rig, reel_gains, instant)?,
        ),
        _ => OnboardReel::None(NoReel),
    };
    if let OnboardReel::Driver(driver) = &reel {
        let monitor = driver.monitor();
        status_sources.push((
            "reel".into(),
            Box::new(move || serde_json::to_value(monitor.stats()).unwrap_or_default()),
        ));
    }
    std::fs::create_dir_all(&onboard.log_dir).map_err(|source| FlyError::Read {
        file: onboard.log_dir.clone(),
        source,
    })?;
    let (logger, log) = OnboardLogger::start(LoggerConfig {
        path: log_path(&onboard),
        queue_capacity: LOG_QUEUE,
        flush_interval: LOG_FLUSH,
        attachments: files,
        metadata,
        status_sources,
    })?;
    let timing = PwmTiming::from_rig(&rig.timing);
    let pwm_priority = onboard.realtime.pwm_priority;
    let valves = PwmExecutor::start_with(
        outputs.lines,
        epoch,
        timing,
        PwmOptions {
            rt_priority: (pwm_priority > 0).then_some(pwm_priority),
            observer: Some(Box::new(log.clone())),
        },
    )
    .map_err(FlyError::Valves)?;
    drop(_blocked);

    // 5. The control loop on this thread.
    let clock = FlightClock {
        clock: MonotonicClock::with_epoch(epoch),
        stop,
    };
    let cycle_period = fsw.cycle_period();
    let mut flight = FlightLoop::with_reel(clock, valves, gyro, feed, reel, fsw);
    if options.start_at.is_some()
        && flight.next_deadline().saturating_since(Timestamp::ZERO) > cycle_period
    {
        // Start-up took past the start instant: the first cycles of the profile are skipped.
        tracing::warn!(
            first_cycle_s = flight.next_deadline().as_secs_f64(),
            "started after the start instant"
        );
    }
    let mut heartbeat = outputs.heartbeat;
    tracing::info!(
        simulator = onboard.simulator,
        log = %logger.path().display(),
        "flying"
    );
    let flown = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let mut cycles = 0u64;
        if options.start_at.is_some() {
            // Up to an hour: in cycle-long slices, so that a stop is seen as in flight.
            epoch.sleep_to_origin_unless(cycle_period, || stop().is_some());
        }
        while stop().is_none() {
            if let Some(op) = operator.as_mut() {
                op.before_cycle(flight.flight_software_mut());
            }
            if let Some(reel_gains) = flight.flight_software_mut().take_reel_gains_change() {
                // The reel's own 10 ms loop takes them at its next period.
                if let OnboardReel::Driver(driver) = flight.reel() {
                    driver.set_gains(&reel_gains);
                }
            }
            flight.step();
            cycles += 1;
            if heartbeat.toggle().is_err() {
                // Without a heartbeat the watchdog cuts valve power: go Safe and say why.
                flight
                    .flight_software_mut()
                    .trip(SafeReason::ValveFault, "the heartbeat output failed");
            }
            let telemetry = flight.flight_software().telemetry();
            log.cycle(telemetry);
            on_cycle(telemetry);
            if let Some(op) = operator.as_mut() {
                op.after_cycle(flight.flight_software());
            }
            flight.flight_software_mut().drain_events(|e| {
                log.event(e);
                if let Some(op) = operator.as_mut() {
                    op.on_event(e);
                }
            });
        }
        cycles
    }));

    // Every end is the same from here.
    let (cause, cycles) = match flown {
        Ok(cycles) => (stop().unwrap_or(StopCause::Signal(0)), cycles),
        Err(_) => (
            signals::panicked().unwrap_or(StopCause::Panic {
                thread: "control".into(),
                message: "(no message)".into(),
            }),
            0,
        ),
    };
    let reason = cause.describe();
    flight.shutdown(&reason);
    flight.flight_software_mut().drain_events(|e| {
        log.event(e);
        if let Some(op) = operator.as_mut() {
            op.on_event(e);
        }
    });
    if let Some(op) = operator.take() {
        // The last state and its STATUSTEXT go out before the link stops.
        let mut op = op;
        op.after_cycle(flight.flight_software());
        std::thread::sleep(Duration::from_millis(100));
        op.stop();
    }
    let (_, valves, gyro, _, reel, _) = flight.into_parts();
    // Dropping the executor joins its thread, which closes the lines once more.
    drop(valves);
    if let OnboardReel::Driver(driver) = reel {
        let stats = driver.stats();
        // Its last request is motors off, brake on.
        driver.shutdown();
        tracing::info!(?stats, "reel loop stopped");
    }
    drop(gyro);
    let log_result = logger.finish(&reason);
    if let Ok(ground) = std::sync::Arc::try_unwrap(ground) {
        ground.stop();
    }
    match &log_result {
        Ok(report) => tracing::info!(
            path = %report.path.display(),
            cycles = report.cycles,
            dropped = report.dropped,
            "flight log complete"
        ),
        Err(e) => tracing::error!(%e, "the flight log could not be completed"),
    }
    tracing::info!(reason = %reason, "stopped: every valve closed");
    Ok(FlyOutcome {
        cause,
        cycles,
        log: log_result,
        realtime: grant,
    })
}
