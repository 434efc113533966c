//! The lockstep hardware-in-the-loop runner.
//!
//! The flight software of each simulator runs in-process, unmodified, against the simulated
//! rig: its cycle clock is the plant's virtual clock, so sleeping to the next deadline is what
//! advances the simulation. Nothing waits on the host's clock, so a run is much faster than
//! real time and the same scenario and seed give the same output, bit for bit.

mod faults;
pub mod formation;
mod plots;
mod record;
pub mod reel_bench;
pub mod summary;

use crate::devices::{Lockstep, SimClock, SimGyro, SimValves};
use crate::plant::{PlantError, SimWorld};
use faults::{FaultPlan, FaultyFeed, FaultyGyro};
use firmware_host::reference::ReferenceTrajectory;
use firmware_host::{FlightError, FlightLoop, FlightSoftware, Mode};
use record::Recorder;
use rig_api::{CycleClock, PositionFeed};
use std::path::{Path, PathBuf};
use std::time::Instant;
use summary::{ErrorStats, SettleTracker, SimulatorSummary, Summary};
use testbed_config::LoadedScenario;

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
    Formation(String),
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

type SimLoop =
    FlightLoop<SimClock, SimValves, FaultyGyro<SimGyro>, FaultyFeed<Box<dyn PositionFeed>>>;

/// Makes each simulator's position feed: the simulated camera-fix model by default, or
/// another source (the rendered camera through the real vision pipeline, for instance).
pub type FeedFactory<'a> =
    &'a mut dyn FnMut(u8, &Lockstep) -> Result<Box<dyn PositionFeed>, String>;

/// One simulator's flight software with its reference and running figures.
struct Flight {
    id: u8,
    flight: SimLoop,
    reference: ReferenceTrajectory,
    final_target: (f64, f64, f64),
    pos_err: ErrorStats,
    heading_err: ErrorStats,
    settle: SettleTracker,
    faults: FaultPlan,
    safe_reason: Option<String>,
    safe_at_s: Option<f64>,
    valve_open_at_safe_s: f64,
    fixes_used: u64,
    fixes_rejected: u64,
}

/// Run a scenario in lockstep and write `summary.json`, `log.mcap` and the plots into
/// `out_dir`. `progress` is called with the fraction done, a few hundred times per run.
pub fn run_scenario(
    loaded: &LoadedScenario,
    out_dir: &Path,
    progress: &mut dyn FnMut(f64),
) -> Result<RunOutput, RunError> {
    run_scenario_with_feeds(loaded, out_dir, progress, &mut |id, lockstep| {
        Ok(Box::new(lockstep.feed(id)))
    })
}

/// [`run_scenario`] with each simulator's position feed made by `make_feed`.
pub fn run_scenario_with_feeds(
    loaded: &LoadedScenario,
    out_dir: &Path,
    progress: &mut dyn FnMut(f64),
    make_feed: FeedFactory<'_>,
) -> Result<RunOutput, RunError> {
    let output_error = |path: &Path| {
        let path = path.to_path_buf();
        move |source| RunError::Output { path, source }
    };
    let scenario = &loaded.scenario;
    if scenario.reel_bench.is_some() {
        return Err(RunError::Unsupported(format!(
            "scenario `{}` is a reel bench: run it with `reel_bench::run_reel_bench`",
            scenario.name
        )));
    }
    if scenario.deployment.is_some() {
        return formation::run_formation(loaded, out_dir, progress);
    }
    std::fs::create_dir_all(out_dir).map_err(output_error(out_dir))?;

    let rig = &loaded.rig;
    let lockstep = Lockstep::new(SimWorld::new(loaded)?);

    let mut flights = Vec::with_capacity(scenario.simulators.len());
    for sim in &scenario.simulators {
        let reference = ReferenceTrajectory::from_config(&sim.reference, &sim.initial);
        let fsw = FlightSoftware::new(rig, &loaded.gains, sim.id, reference.clone())
            .map_err(|source| RunError::Flight { id: sim.id, source })?;
        let faults = FaultPlan::for_simulator(&scenario.faults, sim.id);
        let flight = FlightLoop::new(
            lockstep.clock(),
            lockstep.valves(sim.id),
            FaultyGyro::new(lockstep.gyro(sim.id), lockstep.clock(), faults),
            FaultyFeed::new(
                make_feed(sim.id, &lockstep)
                    .map_err(|reason| RunError::Feed { id: sim.id, reason })?,
                lockstep.clock(),
                faults,
            ),
            fsw,
        );
        let target = sim.reference.final_pose();
        flights.push(Flight {
            id: sim.id,
            flight,
            reference,
            final_target: (target.x_m, target.y_m, target.heading_deg.to_radians()),
            pos_err: ErrorStats::default(),
            heading_err: ErrorStats::default(),
            settle: SettleTracker::default(),
            faults,
            safe_reason: None,
            safe_at_s: None,
            valve_open_at_safe_s: 0.0,
            fixes_used: 0,
            fixes_rejected: 0,
        });
    }

    let log_path = out_dir.join("log.mcap");
    let mut recorder = Recorder::create(&log_path, loaded)?;

    let cycle_s = rig.cycle_s();
    let cycles = (scenario.duration_s / cycle_s).round() as u64;
    let progress_every = (cycles / 200).max(1);
    let tol_pos = scenario.tolerances.position_m;
    let tol_heading = scenario.tolerances.heading_deg.to_radians();
    let mut overruns = 0u64;

    // Drives the plant while every flight loop is stalled by an injected fault.
    let mut idle_clock = lockstep.clock();
    let cycle = std::time::Duration::from_millis(u64::from(rig.timing.control_cycle_ms));

    let started = Instant::now();
    for k in 0..cycles {
        let before = lockstep.world().now();
        for f in &mut flights {
            if f.faults.loop_stall.is_some_and(|t| before >= t) {
                continue;
            }
            // A copy, so the record can be read while the figures are updated.
            let tm = f.flight.step().clone();
            overruns += u64::from(tm.overrun);
            f.fixes_used += u64::from(tm.fixes_used);
            f.fixes_rejected += u64::from(tm.fixes_rejected);
            if tm.mode == Mode::Safe && f.safe_reason.is_none() {
                f.safe_reason = Some(
                    tm.safe_reason
                        .map(|r| format!("{r:?}: {}", r.describe()))
                        .unwrap_or_else(|| "unknown".to_string()),
                );
                f.safe_at_s = Some(tm.time_s);
                f.valve_open_at_safe_s =
                    lockstep.world().stats(f.id).map_or(0.0, |s| s.valve_open_s);
            }
            let world = lockstep.world();
            if let Some(truth) = world.truth(f.id) {
                let (pos_err, heading_err) =
                    f.track(&truth, tm.time_s, scenario.settle_s, tol_pos, tol_heading);
                recorder.cycle(f.id, &tm, &truth, pos_err, heading_err)?;
            }
        }
        let now = lockstep.world().now();
        if now == before {
            // Every loop is stalled: time still passes for the plant.
            let next = before.saturating_add(cycle);
            idle_clock.sleep_until(next);
            let t_s = next.as_secs_f64();
            let world = lockstep.world();
            for f in &mut flights {
                if let Some(truth) = world.truth(f.id) {
                    f.track(&truth, t_s, scenario.settle_s, tol_pos, tol_heading);
                }
            }
        }
        if k % progress_every == 0 {
            progress(k as f64 / cycles as f64);
        }
    }
    for f in &mut flights {
        f.flight.shutdown("end of scenario");
    }
    let wall_time_s = started.elapsed().as_secs_f64();
    progress(1.0);

    let world = lockstep.world();
    let tank_kg = rig.air.tank_gas_kg();
    let simulators = flights
        .iter()
        .map(|f| {
            let stats = world.stats(f.id).cloned().unwrap_or_default();
            SimulatorSummary {
                id: f.id,
                pos_err_rms_m: f.pos_err.rms(),
                pos_err_max_m: f.pos_err.max(),
                heading_err_rms_rad: f.heading_err.rms(),
                heading_err_max_rad: f.heading_err.max(),
                final_pos_err_m: f.pos_err.last,
                final_heading_err_rad: f.heading_err.last,
                valve_open_s: stats.valve_open_s,
                impulse_ns: stats.impulse_ns,
                gas_used_kg: stats.gas_kg,
                air_used_fraction: stats.gas_kg / tank_kg,
                floor_contacts: stats.floor_contacts,
                deadman_trips: stats.deadman_trips,
                target_reached_s: f.settle.since(),
                safe_mode: f.safe_reason.clone(),
                safe_mode_at_s: f.safe_at_s,
                valve_open_in_safe_mode_s: f
                    .safe_at_s
                    .map(|_| stats.valve_open_s - f.valve_open_at_safe_s),
                fixes_used: f.fixes_used,
                fixes_rejected: f.fixes_rejected,
            }
        })
        .collect();
    drop(world);

    let sim_time_s = cycles as f64 * cycle_s;
    let summary = Summary {
        scenario: scenario.name.clone(),
        seed: scenario.seed,
        sim_time_s,
        wall_time_s,
        speedup: sim_time_s / wall_time_s.max(1e-9),
        cycles,
        overruns,
        simulators,
        formation: None,
        formation_comparison: None,
    };

    let series = recorder.finish()?;
    let mut files = vec![log_path];
    files.extend(plots::draw_all(out_dir, loaded, &series)?);
    let summary_path = out_dir.join("summary.json");
    let json = serde_json::to_string_pretty(&summary).map_err(|e| RunError::Output {
        path: summary_path.clone(),
        source: std::io::Error::other(e),
    })?;
    std::fs::write(&summary_path, json + "\n").map_err(output_error(&summary_path))?;
    files.push(summary_path);
    Ok(RunOutput { summary, files })
}

impl Flight {
    /// Add the truth at `t_s` to the error figures; returns (position, heading) error.
    fn track(
        &mut self,
        truth: &crate::plant::BodyTruth,
        t_s: f64,
        settle_s: f64,
        tol_pos_m: f64,
        tol_heading_rad: f64,
    ) -> (f64, f64) {
        let r = self.reference.sample(t_s);
        let pos_err = (truth.x_m - r.x_m).hypot(truth.y_m - r.y_m);
        let heading_err = wrap_angle(truth.heading_rad - r.heading_rad);
        if t_s >= settle_s {
            self.pos_err.add(pos_err);
            self.heading_err.add(heading_err);
        }
        let (tx, ty, th) = self.final_target;
        let inside = (truth.x_m - tx).hypot(truth.y_m - ty) <= tol_pos_m
            && wrap_angle(truth.heading_rad - th).abs() <= tol_heading_rad;
        self.settle.update(t_s, inside);
        (pos_err, heading_err)
    }
}

/// An angle folded into (-pi, pi].
pub(crate) fn wrap_angle(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let w = a - t * (a / t).round();
    if w <= -std::f64::consts::PI { w + t } else { w }
}

#[cfg(test)]
mod tests {
    use super::wrap_angle;
    use std::f64::consts::PI;

    #[test]
    fn wraps_into_half_open_interval() {
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(0.1 - 4.0 * PI) - 0.1).abs() < 1e-12);
    }
}
