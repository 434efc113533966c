//! The lockstep hardware-in-the-loop runner.
//!
//! The flight software of each simulator runs in-process, unmodified, against the simulated
//! rig: its cycle clock is the plant's virtual clock, so sleeping to the next deadline is what
//! advances the simulation. Nothing waits on the host's clock, so a run is much faster than
//! real time and the same scenario and seed give the same output, bit for bit.
//!
//! Every run goes through one pipeline: build the world, step the loops, record, then judge.
//! A single-simulator scenario ([`single`]) and a formation deployment ([`formation`]) differ
//! only in the world they build and the judge that turns each cycle into figures; feeds,
//! faults, fix and overrun counts, the flight log and the summary are the pipeline's own.

mod faults;
pub(crate) mod formation;
mod plots;
mod record;
pub mod reel_bench;
pub mod relay;
pub(crate) mod single;
pub mod summary;

use crate::devices::{Lockstep, SimClock, SimGyro, SimReel, SimValves, WorldBusy};
use crate::plant::{BodyTruth, PlantError};
use crate::tether::TetherReadout;
use crate::world::SimWorld;
use faults::{FaultPlan, FaultyFeed, FaultyGyro};
use firmware_host::{CycleTelemetry, FlightError, FlightLoop, FlightSoftware, Mode};
use record::Recorder;
use rig_api::{CycleClock, PositionFeed};
use std::path::{Path, PathBuf};
use std::time::Instant;
use summary::{ErrorStats, SimulatorSummary, Summary};
use testbed_config::LoadedScenario;

pub use formation::FormationError;

/// Why a run could not be completed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RunError {
    /// The plant could not be built from the scenario.
    #[error("building the simulated rig: {0}")]
    Plant(#[from] PlantError),
    /// The flight software refused the configuration.
    #[error("simulator {id}: flight software: {source}")]
    Flight {
        /// Simulator id.
        id: u8,
        /// The reason.
        source: FlightError,
    },
    /// The output directory or a file in it could not be written.
    #[error("writing {path}: {source}")]
    Output {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The flight log could not be written.
    #[error("flight log: {0}")]
    Log(#[from] flight_log::LogError),
    /// A simulator's position feed could not be set up.
    #[error("simulator {id}: position feed: {reason}")]
    Feed {
        /// Simulator id.
        id: u8,
        /// Why.
        reason: String,
    },
    /// The scenario asks for something this runner does not fly.
    #[error("{0}")]
    Unsupported(String),
    /// A formation deployment could not be planned or set up on the floor.
    #[error("formation: {0}")]
    Formation(#[from] FormationError),
    /// The simulated world was in use when the runner read it.
    #[error("runner: {0}")]
    WorldBusy(#[from] WorldBusy),
    /// A plot could not be drawn.
    #[error("plot {path}: {reason}")]
    Plot {
        /// The plot file.
        path: PathBuf,
        /// The drawing error.
        reason: String,
    },
}

/// What a run produced.
#[derive(Debug)]
pub struct RunOutput {
    /// The figures, as written to `summary.json`.
    pub summary: Summary,
    /// Files written into the output directory.
    pub files: Vec<PathBuf>,
}

/// Makes each simulator's position feed: the simulated camera-fix model by default, or
/// another source (the rendered camera through the real vision pipeline, for instance).
pub type FeedFactory<'a> =
    &'a mut dyn FnMut(u8, &Lockstep) -> Result<Box<dyn PositionFeed>, String>;

/// Run a scenario in lockstep and write `summary.json`, `log.mcap` and the plots into
/// `out_dir`, every simulator on the statistical camera-fix model. A deployment scenario
/// also flies the other deployment kind for the comparison. `progress` is called with the
/// fraction done, a few hundred times per run.
pub fn run_scenario(
    loaded: &LoadedScenario,
    out_dir: &Path,
    progress: &mut dyn FnMut(f64),
) -> Result<RunOutput, RunError> {
    let mut statistical = statistical_feeds;
    run(loaded, out_dir, progress, &mut statistical, true)
}

/// [`run_scenario`] with each simulator's position feed made by `make_feed`. A deployment
/// scenario flies its own kind only: the comparison flight is a feature of the statistical
/// model's runs, and would double the cost of a rendered camera.
pub fn run_scenario_with_feeds(
    loaded: &LoadedScenario,
    out_dir: &Path,
    progress: &mut dyn FnMut(f64),
    make_feed: FeedFactory<'_>,
) -> Result<RunOutput, RunError> {
    run(loaded, out_dir, progress, make_feed, false)
}

/// Fly a scenario in lockstep as [`run_scenario`] does, on the statistical camera-fix model,
/// and return its figures without writing anything: no log, no plots, no `summary.json`
/// (a campaign's runs). A deployment flies the comparison flight too if `compare`. The
/// figures are those [`run_scenario`] writes for the same inputs, unless `end_when_stopped`:
/// then the run ends as soon as every simulator has stopped (SafeHold or Abort), and
/// `sim_time_s` and the figures cover the run up to there.
pub fn summarise_scenario(
    loaded: &LoadedScenario,
    compare: bool,
    end_when_stopped: bool,
) -> Result<Summary, RunError> {
    let scenario = &loaded.scenario;
    if scenario.reel_bench.is_some() {
        return Err(RunError::Unsupported(format!(
            "scenario `{}` is a reel bench: a campaign flies lockstep scenarios only",
            scenario.name
        )));
    }
    faults::check_lockstep(loaded)?;
    let mut statistical = statistical_feeds;
    let mut progress = |_: f64| {};
    if scenario.deployment.is_some() {
        formation::summarise(
            loaded,
            &mut statistical,
            compare,
            end_when_stopped,
            &mut progress,
        )
    } else {
        let setup = single::setup(loaded)?;
        let flown = fly_until(
            loaded,
            setup,
            &mut statistical,
            None,
            &mut progress,
            end_when_stopped,
        )?;
        Ok(flown.summary(loaded, None, None))
    }
}

fn statistical_feeds(id: u8, lockstep: &Lockstep) -> Result<Box<dyn PositionFeed>, String> {
    Ok(Box::new(lockstep.feed(id)))
}

fn run(
    loaded: &LoadedScenario,
    out_dir: &Path,
    progress: &mut dyn FnMut(f64),
    make_feed: FeedFactory<'_>,
    compare_deployments: bool,
) -> Result<RunOutput, RunError> {
    let scenario = &loaded.scenario;
    if scenario.reel_bench.is_some() {
        return Err(RunError::Unsupported(format!(
            "scenario `{}` is a reel bench: run it with `reel_bench::run_reel_bench`",
            scenario.name
        )));
    }
    faults::check_lockstep(loaded)?;
    std::fs::create_dir_all(out_dir).map_err(output_error(out_dir))?;
    let log_path = out_dir.join("log.mcap");
    let mut recorder = Recorder::create(&log_path, loaded)?;
    let mut files = vec![log_path];

    let summary = if scenario.deployment.is_some() {
        let (summary, plots) = formation::run(
            loaded,
            out_dir,
            &mut recorder,
            make_feed,
            compare_deployments,
            progress,
        )?;
        recorder.finish()?;
        files.extend(plots);
        summary
    } else {
        let setup = single::setup(loaded)?;
        let flown = fly(loaded, setup, make_feed, Some(&mut recorder), progress)?;
        let summary = flown.summary(loaded, None, None);
        let series = recorder.finish()?;
        files.extend(plots::draw_all(out_dir, loaded, &series)?);
        summary
    };

    let summary_path = out_dir.join("summary.json");
    let json = serde_json::to_string_pretty(&summary).map_err(|e| RunError::Output {
        path: summary_path.clone(),
        source: std::io::Error::other(e),
    })?;
    std::fs::write(&summary_path, json + "\n").map_err(output_error(&summary_path))?;
    files.push(summary_path);
    Ok(RunOutput { summary, files })
}

fn output_error(path: &Path) -> impl FnOnce(std::io::Error) -> RunError {
    let path = path.to_path_buf();
    move |source| RunError::Output { path, source }
}

/// The tracking figures a judge keeps for one simulator's summary.
#[derive(Clone, Debug, Default)]
pub(crate) struct Tracking {
    pub pos_err: ErrorStats,
    pub heading_err: ErrorStats,
    pub target_reached_s: Option<f64>,
}

/// The rig as the flight software is given it: the plant's truth that no on-board file
/// holds, the floor's slope (`plant.floor_tilt_mrad`), is zeroed, so the slope the software
/// flies against is only what its estimator made of the bodies' motion.
pub(crate) fn flight_rig(rig: &testbed_config::Rig) -> testbed_config::Rig {
    let mut rig = rig.clone();
    rig.plant.floor_tilt_mrad = [0.0; 2];
    rig
}

/// What the on-board program reported of itself, for one simulator's summary.
#[derive(Clone, Debug, Default)]
pub(crate) struct OnboardCounts {
    pub safe_reason: Option<String>,
    /// When the program entered SafeHold or Abort (valves closed), s.
    pub safe_at_s: Option<f64>,
    /// When it began braking toward rest (a predicted floor-edge contact), s.
    pub braking_at_s: Option<f64>,
    /// The plant's valve open time when the safe mode tripped, s.
    pub valve_open_at_safe_s: f64,
    pub fixes_used: u64,
    pub fixes_rejected: u64,
}

/// One simulator's figures: a judge's tracking, the plant's gas and event counts, and what
/// the on-board program counted. Lockstep and real-time runs both build their summary here.
pub(crate) fn simulator_summary(
    loaded: &LoadedScenario,
    id: u8,
    tracking: &Tracking,
    stats: &crate::plant::GasStats,
    onboard: &OnboardCounts,
) -> SimulatorSummary {
    let tank_kg = loaded.rig.air.tank_gas_kg();
    SimulatorSummary {
        id,
        pos_err_rms_m: tracking.pos_err.rms(),
        pos_err_max_m: tracking.pos_err.max(),
        heading_err_rms_rad: tracking.heading_err.rms(),
        heading_err_max_rad: tracking.heading_err.max(),
        final_pos_err_m: tracking.pos_err.last,
        final_heading_err_rad: tracking.heading_err.last,
        valve_open_s: stats.valve_open_s,
        impulse_n_s: stats.impulse_n_s,
        gas_used_kg: stats.gas_kg,
        air_used_fraction: stats.gas_kg / tank_kg,
        floor_contacts: stats.floor_contacts,
        deadman_trips: stats.deadman_trips,
        first_deadman_trip_s: stats.first_deadman_trip_s,
        valve_open_after_deadman_s: stats
            .first_deadman_trip_s
            .map(|_| stats.valve_open_s - stats.valve_open_at_first_deadman_s),
        target_reached_s: tracking.target_reached_s,
        safe_mode: onboard.safe_reason.clone(),
        safe_mode_at_s: onboard.safe_at_s,
        braking_at_s: onboard.braking_at_s,
        valve_open_in_safe_mode_s: onboard
            .safe_at_s
            .map(|_| stats.valve_open_s - onboard.valve_open_at_safe_s),
        fixes_used: onboard.fixes_used,
        fixes_rejected: onboard.fixes_rejected,
    }
}

/// What turns each flown cycle into the figures a kind of run is judged by.
/// What a judge needs of a flown cycle: the flight software's record in lockstep, the flight
/// log's in real-time HIL.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FlownCycle {
    /// The force the cycle's valve schedule delivers, body frame (fx, fy), N.
    pub delivered_force_n: [f64; 2],
    /// The reel's tension set-point, when the reel holds tension, N.
    pub tension_setpoint_n: Option<f64>,
    /// The on-board estimate of the floor's acceleration (its slope's pull), floor frame,
    /// m/s^2.
    pub floor_accel_m_s2: [f64; 2],
}

impl FlownCycle {
    /// The judge's part of a cycle's record.
    pub fn of(tm: &CycleTelemetry) -> Self {
        FlownCycle {
            delivered_force_n: [tm.delivered.fx_n, tm.delivered.fy_n],
            tension_setpoint_n: tm
                .reel_setpoint
                .filter(|s| s.mode == rig_api::ReelMode::Tension)
                .map(|s| s.tension_n),
            floor_accel_m_s2: tm.estimate.floor_accel_m_s2,
        }
    }
}

pub(crate) trait Judge {
    /// Simulator `slot` flew a cycle (`flown`), or, with `flown` None, every loop was stalled
    /// and only the plant moved on to `t_s`. `line` is the tether slot `slot`'s reel pays out,
    /// as it is now. Returns the (position, heading) error to log.
    fn cycle(
        &mut self,
        slot: usize,
        t_s: f64,
        flown: Option<&FlownCycle>,
        truth: &BodyTruth,
        line: Option<&TetherReadout>,
    ) -> (f64, f64);

    /// The tracking figures of simulator `slot`.
    fn tracking(&self, slot: usize) -> Tracking;
}

/// A world ready to fly: the world, and each simulator's flight software with the tether its
/// reel pays out (None for a simulator flying alone), in slot order.
pub(crate) struct Setup<J> {
    pub world: SimWorld,
    pub crew: Vec<(u8, FlightSoftware, Option<usize>)>,
    pub judge: J,
}

type SimLoop = FlightLoop<
    SimClock,
    SimValves,
    FaultyGyro<SimGyro>,
    FaultyFeed<Box<dyn PositionFeed>>,
    SimReel,
>;

/// One simulator's flight software on its seams, and what the pipeline counts of it.
struct Flight {
    id: u8,
    flight: SimLoop,
    faults: FaultPlan,
    safe_reason: Option<String>,
    safe_at_s: Option<f64>,
    braking_at_s: Option<f64>,
    valve_open_at_safe_s: f64,
    fixes_used: u64,
    fixes_rejected: u64,
}

/// A finished flight: its judge, the world as it ended, and the pipeline's counts.
pub(crate) struct Flown<J> {
    pub judge: J,
    pub lockstep: Lockstep,
    flights: Vec<Flight>,
    pub wall_time_s: f64,
    pub cycles: u64,
    overruns: u64,
}

/// Fly a set-up world for the scenario's duration: step every loop each cycle, apply the
/// scenario's faults, record every cycle into `recorder` (if given), and judge it.
pub(crate) fn fly<J: Judge>(
    loaded: &LoadedScenario,
    setup: Setup<J>,
    make_feed: FeedFactory<'_>,
    recorder: Option<&mut Recorder>,
    progress: &mut dyn FnMut(f64),
) -> Result<Flown<J>, RunError> {
    fly_until(loaded, setup, make_feed, recorder, progress, false)
}

/// [`fly`], ending early once every simulator has stopped (SafeHold or Abort) if
/// `end_when_stopped`: the figures then cover the run up to that cycle.
pub(crate) fn fly_until<J: Judge>(
    loaded: &LoadedScenario,
    setup: Setup<J>,
    make_feed: FeedFactory<'_>,
    mut recorder: Option<&mut Recorder>,
    progress: &mut dyn FnMut(f64),
    end_when_stopped: bool,
) -> Result<Flown<J>, RunError> {
    let scenario = &loaded.scenario;
    let rig = &loaded.rig;
    let Setup {
        world,
        crew,
        mut judge,
    } = setup;
    let lockstep = Lockstep::new(world);

    let mut flights = Vec::with_capacity(crew.len());
    for (id, fsw, tether) in crew {
        let faults = FaultPlan::for_simulator(&scenario.faults, id);
        let feed = make_feed(id, &lockstep).map_err(|reason| RunError::Feed { id, reason })?;
        let flight = FlightLoop::with_reel(
            lockstep.clock(),
            lockstep.valves(id),
            FaultyGyro::new(lockstep.gyro(id), lockstep.clock(), faults),
            FaultyFeed::new(feed, lockstep.clock(), faults),
            lockstep.reel(tether),
            fsw,
        );
        flights.push(Flight {
            id,
            flight,
            faults,
            safe_reason: None,
            safe_at_s: None,
            braking_at_s: None,
            valve_open_at_safe_s: 0.0,
            fixes_used: 0,
            fixes_rejected: 0,
        });
    }

    // A formation's simulators watch each other, as their heartbeats let them on the rig:
    // here each hears the others' states of the cycle before.
    let ids: Vec<u8> = flights.iter().map(|f| f.id).collect();
    let formation_run = flights.len() > 1
        && flights
            .iter_mut()
            .all(|f| f.flight.flight_software_mut().is_formation());
    if formation_run {
        for f in &mut flights {
            f.flight.flight_software_mut().watch_peers(&ids);
        }
    }

    let cycle_s = rig.cycle_s();
    let planned_cycles = (scenario.duration_s / cycle_s).round() as u64;
    let mut cycles = planned_cycles;
    let progress_every = (planned_cycles / 200).max(1);
    let mut overruns = 0u64;
    // Drives the plant while every flight loop is stalled by an injected fault.
    let mut idle_clock = lockstep.clock();
    let cycle = std::time::Duration::from_millis(u64::from(rig.timing.control_cycle_ms));

    let started = Instant::now();
    for k in 0..planned_cycles {
        if end_when_stopped && flights.iter().all(|f| f.safe_at_s.is_some()) {
            cycles = k;
            break;
        }
        let before = lockstep.world()?.now();
        if formation_run && k > 0 {
            relay_peer_states(&mut flights, before);
        }
        for (slot, f) in flights.iter_mut().enumerate() {
            if f.faults.loop_stall.is_some_and(|t| before >= t) {
                continue;
            }
            // A copy, so the record can be read while the figures are updated.
            let tm = f.flight.step().clone();
            // The control path records events instead of logging; lockstep logs them here.
            f.flight
                .flight_software_mut()
                .drain_events(firmware_host::log_event);
            overruns += u64::from(tm.overrun);
            f.fixes_used += u64::from(tm.fixes_used);
            f.fixes_rejected += u64::from(tm.fixes_rejected);
            let world = lockstep.world()?;
            let stopping = matches!(tm.mode, Mode::Braking | Mode::SafeHold | Mode::Abort);
            if stopping && f.safe_reason.is_none() {
                f.safe_reason = Some(
                    tm.safe_reason
                        .map(|r| format!("{r:?}: {}", r.describe()))
                        .unwrap_or_else(|| "unknown".to_string()),
                );
            }
            if tm.mode == Mode::Braking && f.braking_at_s.is_none() {
                f.braking_at_s = Some(tm.time_s);
            }
            if tm.mode.is_stopped() && f.safe_at_s.is_none() {
                f.safe_at_s = Some(tm.time_s);
                f.valve_open_at_safe_s = world.plant().stats(f.id).map_or(0.0, |s| s.valve_open_s);
            }
            if let Some(truth) = world.plant().truth(f.id) {
                let line = world.formation().and_then(|l| l.tether_readout(slot));
                let (pos_err, heading_err) = judge.cycle(
                    slot,
                    tm.time_s,
                    Some(&FlownCycle::of(&tm)),
                    &truth,
                    line.as_ref(),
                );
                if let Some(rec) = recorder.as_deref_mut() {
                    rec.cycle(f.id, &tm, &truth, pos_err, heading_err)?;
                }
            }
        }
        let now = lockstep.world()?.now();
        if now == before {
            // Every loop is stalled: time still passes for the plant.
            let next = before.saturating_add(cycle);
            idle_clock.sleep_until(next);
            let t_s = next.as_secs_f64();
            let world = lockstep.world()?;
            for (slot, f) in flights.iter().enumerate() {
                if let Some(truth) = world.plant().truth(f.id) {
                    let line = world.formation().and_then(|l| l.tether_readout(slot));
                    judge.cycle(slot, t_s, None, &truth, line.as_ref());
                }
            }
        }
        if k % progress_every == 0 {
            progress(k as f64 / planned_cycles as f64);
        }
    }
    for f in &mut flights {
        f.flight.shutdown("end of scenario");
    }
    let wall_time_s = started.elapsed().as_secs_f64();
    progress(1.0);
    Ok(Flown {
        judge,
        lockstep,
        flights,
        wall_time_s,
        cycles,
        overruns,
    })
}

impl<J: Judge> Flown<J> {
    /// Each simulator's figures: the judge's tracking and the plant's gas and event counts.
    pub fn simulators(&self, loaded: &LoadedScenario) -> Vec<SimulatorSummary> {
        let world = self.lockstep.world().ok();
        self.flights
            .iter()
            .enumerate()
            .map(|(slot, f)| {
                let stats = world
                    .as_ref()
                    .and_then(|w| w.plant().stats(f.id).cloned())
                    .unwrap_or_default();
                simulator_summary(
                    loaded,
                    f.id,
                    &self.judge.tracking(slot),
                    &stats,
                    &OnboardCounts {
                        safe_reason: f.safe_reason.clone(),
                        safe_at_s: f.safe_at_s,
                        braking_at_s: f.braking_at_s,
                        valve_open_at_safe_s: f.valve_open_at_safe_s,
                        fixes_used: f.fixes_used,
                        fixes_rejected: f.fixes_rejected,
                    },
                )
            })
            .collect()
    }

    /// The run's `summary.json`, with the formation's figures where the kind has them.
    pub fn summary(
        &self,
        loaded: &LoadedScenario,
        formation: Option<summary::FormationFigures>,
        formation_comparison: Option<summary::FormationFigures>,
    ) -> Summary {
        let sim_time_s = self.cycles as f64 * loaded.rig.cycle_s();
        Summary {
            scenario: loaded.scenario.name.clone(),
            seed: loaded.scenario.seed,
            sim_time_s,
            wall_time_s: self.wall_time_s,
            speedup: sim_time_s / self.wall_time_s.max(1e-9),
            cycles: self.cycles,
            overruns: self.overruns,
            simulators: self.simulators(loaded),
            formation,
            formation_comparison,
        }
    }
}

/// Hand each formation flight the others' states as of their last cycle (a stalled flight
/// is silent: it sends nothing).
fn relay_peer_states(flights: &mut [Flight], now: rig_api::Timestamp) {
    let states: Vec<(u8, u8, bool)> = flights
        .iter_mut()
        .map(|f| {
            let stalled = f.faults.loop_stall.is_some_and(|t| now >= t);
            let code = f.flight.flight_software_mut().mode().code();
            (f.id, code, stalled)
        })
        .collect();
    for f in flights.iter_mut() {
        for &(id, code, stalled) in &states {
            if id != f.id && !stalled {
                f.flight.flight_software_mut().on_peer(id, code, now);
            }
        }
    }
}
