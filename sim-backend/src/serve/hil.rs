//! `sim-backend hil`: one command for a whole real-time HIL run. Serve, then the unmodified
//! `firmware-host fly` as its own process per simulator, every one given the same start
//! instant; at the end SIGTERM, wait, judge the run with what each flight log says was
//! flown, and merge the logs' own figures into the summary.

use super::judge::FlownLog;
use super::observer::Observer;
use super::{Serve, ServeError, ServeOptions, ServeSummary};
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use serde::Serialize;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime};
use testbed_config::LoadedScenario;

/// The listening station's `groundctl status` is taken this long before the plant's end,
/// while every program still flies on live sensors.
const STATUS_BEFORE_END: Duration = Duration::from_millis(1500);
/// How long a fly process gets to exit after SIGTERM before it is killed.
const EXIT_WAIT: Duration = Duration::from_secs(10);
/// The start instant is this long after the programs are launched: time to come up, open
/// their devices and learn the ground station's clock by TIMESYNC.
pub const START_LEAD: Duration = Duration::from_secs(2);

/// What one simulator's flight log says.
#[derive(Clone, Debug, Default, Serialize)]
pub struct OnboardFigures {
    /// Simulator id.
    pub simulator: u8,
    /// The flight log read (null if none was found).
    pub mcap: Option<PathBuf>,
    /// Whether the log had its summary (a clean stop).
    pub complete: bool,
    /// `/onboard/cycle` records.
    pub cycles: u64,
    /// Cycles with `overrun` set in the record. `firmware-host fly`'s cycle clock sets it on
    /// every cycle it slept to (it asks the inner clock to sleep again once the deadline has
    /// passed), so this counts wake-ups, not overruns; see `missed_deadlines`.
    pub overrun_flags: u64,
    /// Control-cycle deadlines the loop skipped: gaps of more than one and a half cycles
    /// between consecutive cycle records (the loop skips to the next grid point after a real
    /// overrun). This is what `summary.json`'s `overruns` reports for a HIL run.
    pub missed_deadlines: u64,
    /// Largest gap between consecutive cycle records, ms.
    pub max_cycle_gap_ms: f64,
    /// The first safe-mode cycle's reason, if any.
    pub safe_mode: Option<String>,
    /// On-board time of the first safe-mode cycle, s.
    pub safe_mode_at_s: Option<f64>,
    /// Fixes the estimator used.
    pub fixes_used: u64,
    /// Fixes the innovation gate rejected.
    pub fixes_rejected: u64,
    /// How late the control thread woke after each cycle's deadline, median, ms.
    pub wake_late_p50_ms: f64,
    /// The same, 99th percentile, ms.
    pub wake_late_p99_ms: f64,
    /// The same, largest, ms.
    pub wake_late_max_ms: f64,
    /// `/onboard/valve_edge` records.
    pub edges: u64,
    /// PWM edge lateness, median, ms.
    pub edge_lateness_p50_ms: f64,
    /// PWM edge lateness, 99th percentile, ms.
    pub edge_lateness_p99_ms: f64,
    /// PWM edge lateness, largest, ms.
    pub edge_lateness_max_ms: f64,
    /// Seam errors in the last cycle record (gyro, feed, valve, reel).
    pub seam_errors: Option<Value>,
    /// The fly process's exit status as text.
    pub exit: String,
    /// Every change of state its cycles record, in order.
    pub mode_changes: Vec<ModeChange>,
}

/// A change of the on-board state, as the flight log records it.
#[derive(Clone, Debug, Default, Serialize)]
pub struct ModeChange {
    /// The state entered.
    pub mode: String,
    /// The reason recorded with it.
    pub reason: Option<String>,
    /// Its first cycle, on-board clock, s.
    pub onboard_s: f64,
    /// The same instant on the plant's clock, s (null if the program's clock is unknown).
    pub plant_s: Option<f64>,
}

/// How an operator-started HIL run (`hil --operator`) is started.
#[derive(Clone, Copy, Debug)]
pub struct OperatorStart {
    /// Between one `fly` launch and the next, so each program's clock is offset from the
    /// others' by this much.
    pub stagger: Duration,
    /// `groundctl start --at +<this>` once every simulator is armed.
    pub start_in: Duration,
}

/// What the HIL launcher did as the operator.
#[derive(Clone, Debug, Default, Serialize)]
pub struct OperatorRecord {
    /// When every simulator was in Standby, plant clock, s.
    pub standby_at_s: Option<f64>,
    /// The run id `start` sent.
    pub run_id: Option<u32>,
    /// The start instant, on the ground station's clock (CLOCK_MONOTONIC), s.
    pub start_at_ground_s: Option<f64>,
    /// The same instant on the plant's clock, s.
    pub start_at_plant_s: Option<f64>,
    /// Each command and how each simulator answered.
    pub commands: Vec<String>,
    /// Why the operator gave up, if it did.
    pub error: Option<String>,
}

/// Why a HIL run failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum HilError {
    /// Serve failed.
    #[error(transparent)]
    Serve(#[from] ServeError),
    /// The flight software could not be started.
    #[error("starting {program}: {source}")]
    Spawn {
        /// The program.
        program: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// Serve has the vision service in the loop, but no `vision` program was given.
    #[error("the vision service is in the loop but no vision program was given")]
    NoVision,
    /// The thread starting the flight software panicked.
    #[error("the thread starting the flight software failed")]
    Launcher,
    /// A file in the run directory could not be written.
    #[error("writing {path}: {source}")]
    Output {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
}

/// The `firmware-host` next to the running executable.
pub fn default_firmware() -> Option<PathBuf> {
    next_to_exe("firmware-host")
}

/// The `vision` next to the running executable.
pub fn default_vision() -> Option<PathBuf> {
    next_to_exe("vision")
}

fn next_to_exe(name: &str) -> Option<PathBuf> {
    let exe = std::env::current_exe().ok()?;
    Some(exe.parent()?.join(name))
}

/// The programs a HIL run starts.
#[derive(Clone, Debug)]
pub struct HilPrograms {
    /// The on-board program, `firmware-host`.
    pub firmware: PathBuf,
    /// The position-determination service, `vision` (used when serve has the vision in the
    /// loop).
    pub vision: Option<PathBuf>,
}

/// Run a whole HIL: serve `loaded` into `options.dir`, launch `fly` for each simulator once
/// serve has run for `fly_after` (serve is up first, as when started by hand), every one with
/// the same start instant ([`START_LEAD`] after the launch, unless `options.start_at` says),
/// stop them at the end, judge the run with their flight logs and write `summary.json`.
pub fn run(
    loaded: &LoadedScenario,
    options: ServeOptions,
    programs: &HilPrograms,
    fly_after: Duration,
) -> Result<ServeSummary, HilError> {
    run_with(loaded, options, programs, fly_after, None)
}

/// [`run`], or with `operator` an operator-started run: the programs are launched
/// `operator.stagger` apart with no start instant and wait in Standby; once all are, the
/// launcher arms them with groundctl's library and starts them at `operator.start_in` ahead
/// on the ground station's clock, as `groundctl start --at` does.
pub fn run_with(
    loaded: &LoadedScenario,
    mut options: ServeOptions,
    programs: &HilPrograms,
    fly_after: Duration,
    operator: Option<OperatorStart>,
) -> Result<ServeSummary, HilError> {
    let firmware = programs.firmware.as_path();
    options.operator = operator.is_some();
    let start_at = if operator.is_some() {
        None
    } else {
        Some(
            *options
                .start_at
                .get_or_insert_with(|| SystemTime::now() + fly_after + START_LEAD),
        )
    };
    let pids: super::faults::FlyPids = Arc::default();
    let duration = Duration::from_secs_f64(
        options
            .duration_s
            .unwrap_or(loaded.scenario.duration_s)
            .max(0.0),
    );
    let signed = options.signed;
    let serve = Serve::prepare_with_processes(loaded, options, Some(Arc::clone(&pids)))?;
    let dir = serve.dir();
    // The vision service first: it is the programs' ground station.
    let mut vision = match (serve.vision_launch(), &programs.vision) {
        (Some(launch), Some(program)) => {
            let child = spawn_logged(program, launch.args(), &dir.join("vision.log"))?;
            tracing::info!(pid = child.id(), "vision started");
            Some(child)
        }
        (Some(_), None) => return Err(HilError::NoVision),
        (None, _) => None,
    };
    let flights: Vec<(u8, PathBuf, PathBuf)> = serve
        .simulators()
        .iter()
        .map(|s| (s.id, s.onboard_file.clone(), s.log_dir.clone()))
        .collect();
    let stop = Arc::new(AtomicBool::new(false));
    let serve_epoch = Instant::now();
    // A signed run has a ground station file: listen to the run as the operator would.
    let observer = signed.then(|| {
        let plant_zero = start_at.map_or(serve_epoch, |t| {
            serve_epoch + t.duration_since(SystemTime::now()).unwrap_or_default()
        });
        let status_at = plant_zero + duration.saturating_sub(STATUS_BEFORE_END);
        let ids = flights.iter().map(|(id, _, _)| *id).collect();
        Observer::start(dir.join("ground-station.toml"), ids, status_at)
    });
    let launcher = {
        let (dir, firmware, stop) = (dir.clone(), firmware.to_path_buf(), Arc::clone(&stop));
        let pids = Arc::clone(&pids);
        let stagger = operator.map_or(Duration::ZERO, |o| o.stagger);
        std::thread::spawn(move || {
            std::thread::sleep(fly_after);
            let started = launch(&dir, &firmware, &flights, start_at, stagger, &pids);
            if started.is_err() {
                stop.store(true, Ordering::Relaxed);
                return (started, None);
            }
            let record = operator.map(|o| act_as_operator(&dir, &flights, o, serve_epoch));
            (started, record)
        })
    };
    let served = serve.run(&stop);
    let (mut children, operator_record) = match launcher.join() {
        Ok((started, record)) => (started?, record),
        Err(_) => return Err(HilError::Launcher),
    };
    // Every program is told at once, so none flies on past the plant's end into a safe
    // mode of its own while another is being waited for.
    for (_, child, _) in &children {
        signal_stop(child);
    }
    // Only then the listening station: it may be between two receive passes.
    let station_record = observer.map(Observer::finish);
    let mut exits = Vec::new();
    for (id, child, _) in &mut children {
        exits.push((*id, stop_child(child)));
    }
    // The end of the frame stream ends vision; SIGTERM if it has not gone by itself.
    let vision_exit = vision.as_mut().map(|child| {
        let until = Instant::now() + Duration::from_secs(2);
        while Instant::now() < until {
            if let Ok(Some(status)) = child.try_wait() {
                return format!("{status}");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        stop_child(child)
    });
    let served = served?;
    let mut logs = Vec::new();
    let mut onboard = Vec::new();
    for ((id, _, log_dir), (_, exit)) in children.iter().zip(exits) {
        let (mut figures, flown) = read_flight_log(*id, log_dir, loaded.rig.cycle_s());
        figures.exit = exit;
        logs.push((*id, flown));
        onboard.push(figures);
    }
    let mut summary = served.judge(&logs);
    summary.realtime.vision_exit = vision_exit;
    let plant_s = |id: u8, onboard_s: f64, r: &super::RealtimeFigures| {
        r.clock_offsets_ns
            .iter()
            .find(|(sim, _)| *sim == id)
            .map(|(_, offset)| {
                ((onboard_s * 1e9) as i64 + offset - r.origin_ns as i64) as f64 * 1e-9
            })
    };
    for mut figures in onboard {
        merge(&mut summary, &figures);
        let id = figures.simulator;
        for change in &mut figures.mode_changes {
            change.plant_s = plant_s(id, change.onboard_s, &summary.realtime);
        }
        if let Some(first) = figures.mode_changes.iter().find(|c| c.mode == "Running") {
            if let Some(plant) = first.plant_s {
                summary.realtime.profile_starts.push(super::ProfileStart {
                    simulator: id,
                    onboard_s: first.onboard_s,
                    plant_s: plant,
                });
            }
        }
        summary.realtime.onboard.push(figures);
    }
    let starts: Vec<f64> = summary
        .realtime
        .profile_starts
        .iter()
        .map(|p| p.plant_s)
        .collect();
    if starts.len() > 1 {
        let (lo, hi) = starts
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), t| {
                (lo.min(*t), hi.max(*t))
            });
        summary.realtime.profile_start_spread_ms = Some((hi - lo) * 1e3);
    }
    // The plant's zero on the ground station's clock: serve's clock is CLOCK_MONOTONIC less
    // its epoch, and the plant's zero is `origin_ns` on it.
    let plant_zero_ground_s = super::camera::monotonic_ns_at(serve_epoch) as f64 * 1e-9
        + summary.realtime.origin_ns as f64 * 1e-9;
    if let Some(mut record) = operator_record {
        record.start_at_plant_s = record.start_at_ground_s.map(|g| g - plant_zero_ground_s);
        summary.realtime.operator = Some(record);
    }
    if let Some(mut record) = station_record {
        record.to_plant_time(plant_zero_ground_s);
        summary.realtime.station = Some(record);
    }
    summary.write(&dir)?;
    Ok(summary)
}

/// The launcher as the operator: wait for every simulator's Standby, arm them (the arm
/// check compares their shared configuration), start them `start_in` ahead on the ground
/// station's clock. What went wrong is recorded, not raised: the run goes on and is judged.
fn act_as_operator(
    dir: &Path,
    flights: &[(u8, PathBuf, PathBuf)],
    o: OperatorStart,
    serve_epoch: Instant,
) -> OperatorRecord {
    let mut record = OperatorRecord::default();
    let config = match ground_station::StationConfig::load(dir.join("ground-station.toml")) {
        Ok(c) => c,
        Err(e) => {
            record.error = Some(e.to_string());
            return record;
        }
    };
    let mut station = match ground_station::Station::connect(config) {
        Ok(s) => s,
        Err(e) => {
            record.error = Some(e.to_string());
            return record;
        }
    };
    let ids: Vec<u8> = flights.iter().map(|(id, _, _)| *id).collect();
    let until = Instant::now() + Duration::from_secs(30);
    loop {
        let statuses = station.status(&ids, Duration::from_millis(1500));
        if statuses
            .iter()
            .all(|s| s.state.as_deref() == Some("standby"))
        {
            record.standby_at_s = Some(serve_epoch.elapsed().as_secs_f64());
            break;
        }
        if Instant::now() > until {
            record.error = Some(format!(
                "not every simulator reached standby: {:?}",
                statuses
                    .iter()
                    .map(|s| (s.simulator, s.state.clone()))
                    .collect::<Vec<_>>()
            ));
            return record;
        }
    }
    let describe = |what: &str, results: &[ground_station::CommandResult]| {
        let answers: Vec<String> = results
            .iter()
            .map(|r| format!("{} {}", r.simulator, r.answer.describe()))
            .collect();
        format!("{what}: {}", answers.join(", "))
    };
    match station.arm(&ids) {
        Ok(results) => record.commands.push(describe("arm", &results)),
        Err((refused, _)) => {
            record.error = Some(format!("arm refused: {refused}"));
            return record;
        }
    }
    let at = rig_api::Timestamp::from_nanos(
        ground_station::ground_now().as_nanos() + o.start_in.as_nanos() as u64,
    );
    let (run_id, results) = station.start_at(&ids, at);
    record.commands.push(describe("start", &results));
    record.run_id = Some(run_id);
    record.start_at_ground_s = Some(at.as_secs_f64());
    record
}

/// Unix time of `t`, s, as `fly --start-at` takes it.
pub fn unix_seconds(t: SystemTime) -> f64 {
    t.duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

type Flights = Vec<(u8, Child, PathBuf)>;

/// Start `fly` per simulator: stderr to `fly-sim<N>.log`, the pid in `fly-sim<N>.pid`.
fn launch(
    dir: &Path,
    firmware: &Path,
    flights: &[(u8, PathBuf, PathBuf)],
    start_at: Option<SystemTime>,
    stagger: Duration,
    pids: &super::faults::FlyPids,
) -> Result<Flights, HilError> {
    let start_at = start_at.map(|t| format!("{:.6}", unix_seconds(t)));
    let mut children = Vec::new();
    for (k, (id, onboard_file, log_dir)) in flights.iter().enumerate() {
        if k > 0 {
            std::thread::sleep(stagger);
        }
        let mut args: Vec<&std::ffi::OsStr> = vec![
            "fly".as_ref(),
            "--onboard".as_ref(),
            onboard_file.as_os_str(),
        ];
        if let Some(at) = &start_at {
            args.push("--start-at".as_ref());
            args.push(at.as_ref());
        }
        let child = spawn_logged(firmware, args, &dir.join(format!("fly-sim{id}.log")))?;
        let pid_file = dir.join(format!("fly-sim{id}.pid"));
        let written = std::fs::write(&pid_file, format!("{}\n", child.id()));
        tracing::info!(simulator = id, pid = child.id(), "fly started");
        pids.lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .push((*id, child.id()));
        children.push((*id, child, log_dir.clone()));
        written.map_err(|source| HilError::Output {
            path: pid_file,
            source,
        })?;
    }
    Ok(children)
}

/// Start `program` with `args`, its stderr into `log`, RUST_LOG passed on (info if unset).
fn spawn_logged<I, S>(program: &Path, args: I, log: &Path) -> Result<Child, HilError>
where
    I: IntoIterator<Item = S>,
    S: AsRef<std::ffi::OsStr>,
{
    let stderr = std::fs::File::create(log).map_err(|source| HilError::Output {
        path: log.to_path_buf(),
        source,
    })?;
    Command::new(program)
        .args(args)
        .env(
            "RUST_LOG",
            std::env::var("RUST_LOG").unwrap_or("info".into()),
        )
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(stderr)
        .spawn()
        .map_err(|source| HilError::Spawn {
            program: program.to_path_buf(),
            source,
        })
}

/// SIGTERM, and SIGCONT so that a stopped process can act on it.
fn signal_stop(child: &Child) {
    if let Ok(pid) = i32::try_from(child.id()) {
        let _ = kill(Pid::from_raw(pid), Signal::SIGTERM);
        let _ = kill(Pid::from_raw(pid), Signal::SIGCONT);
    }
}

/// Stop `child` (SIGTERM, then SIGKILL after [`EXIT_WAIT`]) and say how it ended.
fn stop_child(child: &mut Child) -> String {
    if let Ok(Some(status)) = child.try_wait() {
        return format!("{status}");
    }
    signal_stop(child);
    let until = Instant::now() + EXIT_WAIT;
    loop {
        match child.try_wait() {
            Ok(Some(status)) => return format!("{status}"),
            Ok(None) if Instant::now() < until => std::thread::sleep(Duration::from_millis(20)),
            _ => {
                let _ = child.kill();
                let status = child.wait().map(|s| format!("{s}")).unwrap_or_default();
                return format!("killed after no exit on SIGTERM ({status})");
            }
        }
    }
}

fn newest_mcap(dir: &Path) -> Option<PathBuf> {
    std::fs::read_dir(dir)
        .ok()?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .max_by_key(|p| std::fs::metadata(p).and_then(|m| m.modified()).ok())
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// The figures of the newest flight log in `log_dir`, and the cycles it says were flown.
/// A stop on request (SIGTERM at the end of the run) is not counted as a safe mode. `cycle_s`
/// is the control cycle.
pub fn read_flight_log(simulator: u8, log_dir: &Path, cycle_s: f64) -> (OnboardFigures, FlownLog) {
    let mut f = OnboardFigures {
        simulator,
        ..OnboardFigures::default()
    };
    let mut flown = FlownLog::default();
    let Some(path) = newest_mcap(log_dir) else {
        return (f, flown);
    };
    let Ok(bytes) = std::fs::read(&path) else {
        return (f, flown);
    };
    f.mcap = Some(path);
    let (messages, complete) = flight_log::read_messages_lenient(&bytes);
    f.complete = complete;
    let mut lateness = Vec::new();
    let mut wake_late = Vec::new();
    let mut last_time_s: Option<f64> = None;
    for m in &messages {
        let Ok(v) = serde_json::from_slice::<Value>(&m.data) else {
            continue;
        };
        match m.topic.as_str() {
            "/onboard/cycle" => {
                f.cycles += 1;
                flown.record(&v);
                if let Some(us) = v["wake_late_us"].as_f64() {
                    wake_late.push(us * 1e-3);
                }
                f.overrun_flags += u64::from(v["overrun"].as_bool().unwrap_or(false));
                if let Some(t) = v["time_s"].as_f64() {
                    if let Some(prev) = last_time_s {
                        let gap_s = t - prev;
                        f.max_cycle_gap_ms = f.max_cycle_gap_ms.max(gap_s * 1e3);
                        if gap_s > 1.5 * cycle_s {
                            f.missed_deadlines += 1;
                        }
                    }
                    last_time_s = Some(t);
                }
                f.fixes_used += v["fixes_used"].as_u64().unwrap_or(0);
                f.fixes_rejected += v["fixes_rejected"].as_u64().unwrap_or(0);
                let shutdown = v["safe_reason"].as_str() == Some("Shutdown");
                let stopped = matches!(v["mode"].as_str(), Some("Braking" | "SafeHold" | "Abort"));
                if f.safe_mode.is_none() && stopped && !shutdown {
                    f.safe_mode = Some(v["safe_reason"].to_string());
                    f.safe_mode_at_s = v["time_s"].as_f64();
                }
                f.seam_errors = Some(v["seam_errors"].clone());
                if let (Some(mode), Some(t)) = (v["mode"].as_str(), v["time_s"].as_f64()) {
                    if f.mode_changes.last().is_none_or(|c| c.mode != mode) {
                        f.mode_changes.push(ModeChange {
                            mode: mode.to_string(),
                            reason: v["safe_reason"].as_str().map(str::to_string),
                            onboard_s: t,
                            plant_s: None,
                        });
                    }
                }
            }
            "/onboard/valve_edge" => {
                f.edges += 1;
                if let Some(ns) = v["lateness_ns"].as_f64() {
                    lateness.push(ns * 1e-6);
                }
            }
            _ => {}
        }
    }
    lateness.sort_by(f64::total_cmp);
    f.edge_lateness_p50_ms = percentile(&lateness, 0.5);
    f.edge_lateness_p99_ms = percentile(&lateness, 0.99);
    f.edge_lateness_max_ms = lateness.last().copied().unwrap_or(0.0);
    wake_late.sort_by(f64::total_cmp);
    f.wake_late_p50_ms = percentile(&wake_late, 0.5);
    f.wake_late_p99_ms = percentile(&wake_late, 0.99);
    f.wake_late_max_ms = wake_late.last().copied().unwrap_or(0.0);
    (f, flown)
}

/// What the flight log knows and the plant does not: overruns, safe mode, fixes.
fn merge(served: &mut ServeSummary, f: &OnboardFigures) {
    served.summary.overruns += f.missed_deadlines;
    if let Some(s) = served
        .summary
        .simulators
        .iter_mut()
        .find(|s| s.id == f.simulator)
    {
        s.safe_mode.clone_from(&f.safe_mode);
        s.safe_mode_at_s = f.safe_mode_at_s;
        s.fixes_used = f.fixes_used;
        s.fixes_rejected = f.fixes_rejected;
    }
}
