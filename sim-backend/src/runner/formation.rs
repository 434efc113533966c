//! The three-simulator tethered formation in lockstep (a scenario with `[deployment]`).
//!
//! The deployment is planned offline as the ground station does (`guidance::plan::plan`);
//! each simulator's flight software arms on its own profile (`FlightSoftware::formation`) and
//! flies it through its thrusters and its reel, whose twin pulls on the lumped-mass tether
//! in the plant. Every body starts on its slot moving as the profile's start says (with the
//! slow spin a spin-up starts from), the lines at their planned length, stretched to the
//! tension the reel first holds.
//!
//! Both deployment kinds are flown, the scenario's own for the figures and `summary.json`,
//! the other for the Deployment I versus II comparison.

mod plots;

use super::record::Recorder;
use super::summary::{ErrorStats, SimulatorSummary, Summary};
use super::{RunError, RunOutput, wrap_angle};
use crate::devices::{Lockstep, SimClock, SimFeed, SimGyro, SimValves};
use crate::plant::SimWorld;
use firmware_host::{FlightLoop, FlightSoftware, Mode};
use guidance::profile::{Profile, ProfileSample};
use rig_api::{Reel, ReelError, ReelSetpoint, ReelState};
use serde::Serialize;
use std::path::Path;
use std::time::Instant;
use testbed_config::LoadedScenario;
use testbed_config::deployment::DeploymentKind;

/// The `formation` object of `summary.json`.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct FormationFigures {
    /// "I" or "II".
    pub deployment: String,
    /// RMS of the true tangential angle error theta (Eq. 37) over the run, all simulators, rad.
    pub theta_err_rms_rad: f64,
    /// RMS of the true position error against the profile from the start to the end of the
    /// deployment (t_sd to t_ed), all simulators, m.
    pub pos_err_rms_m: f64,
    /// RMS of the true heading error against the profile over the run, rad.
    pub heading_err_rms_rad: f64,
    /// RMS of the true outer tension against the reel's tension set-point (Eq. 39) over the
    /// cycles the reels hold tension, all tethers, N.
    #[serde(rename = "tension_err_rms_N")]
    pub tension_err_rms_n: f64,
    /// RMS of the true outer tension against the profile's equilibrium tension f_d, N.
    #[serde(rename = "tension_err_vs_profile_rms_N")]
    pub tension_err_vs_profile_rms_n: f64,
    /// Largest thrust one simulator delivered from the start to the end of the deployment
    /// (t_sd to t_ea), as the mean force over a window of `THRUST_WINDOW_CYCLES` cycles, N.
    /// On/off thrusters deliver 0 or 2.22 N at any instant and position and attitude take
    /// turns, so a cycle's force says little; the window's mean is the paper's continuous
    /// thrust.
    #[serde(rename = "max_thrust_per_sim_N")]
    pub max_thrust_per_sim_n: f64,
    /// Largest force one simulator delivered in one cycle over the whole run, N.
    #[serde(rename = "peak_cycle_thrust_N")]
    pub peak_cycle_thrust_n: f64,
    /// Times a tether's end element went slack, all tethers.
    pub slack_events: u32,
    /// Slack events the reels' own tension loops detected.
    pub reel_slack_events: u32,
    /// Smallest distance from a footprint (its rotating corners) to a floor edge, m.
    pub min_floor_margin_m: f64,
    /// Largest fraction of a tank one simulator used.
    pub air_used_fraction: f64,
    /// Largest spin radius a simulator reached, m.
    pub max_radius_m: f64,
    /// Final spin radius, mean of the three, m.
    pub final_radius_m: f64,
    /// Tether integration steps that were taken linearised (did not converge).
    pub unconverged_tether_steps: u64,
    /// Fewest lumped elements one tether had at a control cycle (masses + 1).
    pub tether_elements_min: usize,
    /// Most lumped elements one tether had at a control cycle (masses + 1).
    pub tether_elements_max: usize,
}

/// Control cycles in the window over which `max_thrust_per_sim_N` averages the delivered
/// force: 20 cycles of 60 ms, 1.2 s, ten position cycles.
pub const THRUST_WINDOW_CYCLES: usize = 20;

/// What one flight of a deployment kind produced.
#[derive(Debug)]
pub(crate) struct FormationFlight {
    pub figures: FormationFigures,
    pub simulators: Vec<SimulatorSummary>,
    pub traces: Vec<SlotTrace>,
    pub wall_time_s: f64,
    pub cycles: u64,
}

/// One slot's recorded series, one point per control cycle.
#[derive(Clone, Debug, Default)]
pub(crate) struct SlotTrace {
    pub id: u8,
    pub t_s: Vec<f64>,
    pub x_m: Vec<f64>,
    pub y_m: Vec<f64>,
    pub ref_x_m: Vec<f64>,
    pub ref_y_m: Vec<f64>,
    pub theta_rad: Vec<f64>,
    pub pos_err_m: Vec<f64>,
    pub heading_err_rad: Vec<f64>,
    /// True outer tension of the tether this slot reels, N.
    pub tension_n: Vec<f64>,
    /// The reel's tension set-point (Eq. 39), N (NaN while not in tension mode).
    pub tension_cmd_n: Vec<f64>,
    /// The profile's equilibrium tension, N.
    pub tension_profile_n: Vec<f64>,
    /// Delivered thrust magnitude of the cycle, N.
    pub thrust_n: Vec<f64>,
    /// Distance from the centre, m.
    pub radius_m: Vec<f64>,
}

/// The reel seam of one simulator: its tether's reel twin and tension loop in the plant.
#[derive(Debug)]
pub struct SimReel {
    lockstep: Lockstep,
    tether: usize,
}

impl Reel for SimReel {
    fn command(&mut self, setpoint: &ReelSetpoint) -> Result<(), ReelError> {
        if self
            .lockstep
            .world_mut()
            .command_reel(self.tether, setpoint)
        {
            Ok(())
        } else {
            Err(ReelError::Controller(format!(
                "no reel on tether {} in the simulated rig",
                self.tether
            )))
        }
    }

    fn state(&mut self) -> Result<Option<ReelState>, ReelError> {
        Ok(self.lockstep.world_mut().take_reel_state(self.tether))
    }
}

type FormationLoop = FlightLoop<SimClock, SimValves, SimGyro, SimFeed, SimReel>;

fn formation_error(reason: impl Into<String>) -> RunError {
    RunError::Formation(reason.into())
}

/// Deployed (unstretched) length that spans `span_m` at `tension_n`.
fn unstretched_length_m(span_m: f64, tension_n: f64, axial_stiffness_n: f64) -> f64 {
    span_m / (1.0 + tension_n.max(0.0) / axial_stiffness_n)
}

/// Smallest distance from a square footprint at (x, y) turned by `heading` to a floor edge.
fn floor_margin_m(x: f64, y: f64, heading: f64, half: f64, length: f64, width: f64) -> f64 {
    let (s, c) = heading.sin_cos();
    let reach = half * (c.abs() + s.abs());
    (x - reach)
        .min(length - x - reach)
        .min(y - reach)
        .min(width - y - reach)
}

/// Fly the scenario's deployment as `kind` and gather its figures and series.
pub(crate) fn fly(
    loaded: &LoadedScenario,
    kind: DeploymentKind,
    mut recorder: Option<&mut Recorder>,
    progress: &mut dyn FnMut(f64),
) -> Result<FormationFlight, RunError> {
    let scenario = &loaded.scenario;
    let rig = &loaded.rig;
    let deployment = scenario
        .deployment
        .as_ref()
        .ok_or_else(|| formation_error("the scenario has no [deployment]"))?;
    let model = rig
        .tether
        .as_ref()
        .ok_or_else(|| formation_error("the rig has no [tether] model"))?;
    let reel_rig = rig
        .reel
        .as_ref()
        .ok_or_else(|| formation_error("the rig has no [reel]"))?;
    let reel_gains = loaded
        .gains
        .reel
        .as_ref()
        .ok_or_else(|| formation_error("gains.toml has no [reel] gains"))?;
    if deployment.tether_out_attach_m != model.out_attach_m
        || deployment.tether_in_attach_m != model.in_attach_m
    {
        return Err(formation_error(
            "deployment.tether_out_attach_m / tether_in_attach_m differ from the rig's \
             [tether] out_attach_m / in_attach_m: the plan would not fit the lines",
        ));
    }
    let plan = guidance::plan::plan(loaded, Some(kind))
        .map_err(|e| formation_error(format!("planning the deployment: {e}")))?;
    let slots = deployment.simulator_ids;
    let mut profiles: Vec<Profile> = Vec::with_capacity(3);
    for (j, id) in slots.iter().enumerate() {
        let sp = plan
            .simulators
            .iter()
            .find(|s| s.header.simulator_id == *id)
            .ok_or_else(|| formation_error(format!("the plan has no profile for {id}")))?;
        if usize::from(sp.header.slot) != j + 1 {
            return Err(formation_error(format!(
                "simulator {id} is in slot {} of the plan, expected {}",
                sp.header.slot,
                j + 1
            )));
        }
        profiles.push(Profile {
            header: sp.header.clone(),
            samples: sp.samples.clone(),
        });
    }

    let mut world = SimWorld::new(loaded)?;
    let ea = model.youngs_modulus_n_per_mm2 * model.cross_section_mm2;
    let mut lengths = [0.0; 3];
    for (j, (id, profile)) in slots.iter().zip(&profiles).enumerate() {
        let start: ProfileSample = profile.sample_at(0.0);
        let truth = world
            .truth(*id)
            .ok_or_else(|| formation_error(format!("simulator {id} is not in the scenario")))?;
        let off = (truth.x_m - start.position_m[0]).hypot(truth.y_m - start.position_m[1]);
        let turn = wrap_angle(truth.heading_rad - start.heading_rad).abs();
        // The scenario's initial poses are the slots the plan starts on; 1 cm and 1 deg of
        // rounding in the file are tolerated.
        if off > 0.01 || turn > 1f64.to_radians() {
            return Err(formation_error(format!(
                "simulator {id} starts {off:.3} m and {:.1} deg from its slot at \
                 ({:.4}, {:.4}) m, {:.2} deg: set its initial pose to the plan's start",
                turn.to_degrees(),
                start.position_m[0],
                start.position_m[1],
                start.heading_rad.to_degrees()
            )));
        }
        if !world.set_body_motion(
            *id,
            start.velocity_m_s[0],
            start.velocity_m_s[1],
            start.rate_rad_s,
        ) {
            return Err(formation_error(format!(
                "simulator {id}: the profile's start motion is not usable"
            )));
        }
        // At the tension the reel will first hold: the profile's, never below the reel's
        // minimum set-point.
        let laid_tension_n = start.tension_n.max(reel_rig.limits.tension_min_n);
        lengths[j] = unstretched_length_m(start.tether_length_m, laid_tension_n, ea);
    }
    world.attach_tethers(model, reel_rig, reel_gains, slots, lengths, scenario.seed)?;

    let lockstep = Lockstep::new(world);
    let mut flights: Vec<FormationLoop> = Vec::with_capacity(3);
    for (j, (id, profile)) in slots.iter().zip(&profiles).enumerate() {
        let fsw = FlightSoftware::formation(rig, &loaded.gains, *id, profile.clone())
            .map_err(|source| RunError::Flight { id: *id, source })?;
        flights.push(FlightLoop::with_reel(
            lockstep.clock(),
            lockstep.valves(*id),
            lockstep.gyro(*id),
            lockstep.feed(*id),
            SimReel {
                lockstep: lockstep.clone(),
                tether: j,
            },
            fsw,
        ));
    }

    let cycle_s = rig.cycle_s();
    let cycles = (scenario.duration_s / cycle_s).round() as u64;
    let progress_every = (cycles / 200).max(1);
    let schedule = deployment.schedule;
    let (length, width, half) = (
        rig.floor.length_x_m,
        rig.floor.width_y_m,
        rig.body.half_size_m,
    );
    let centre = deployment.centre_m;

    let mut traces: Vec<SlotTrace> = slots
        .iter()
        .map(|id| SlotTrace {
            id: *id,
            ..SlotTrace::default()
        })
        .collect();
    let mut theta = ErrorStats::default();
    let mut pos_dep = ErrorStats::default();
    let mut heading = ErrorStats::default();
    let mut tension_cmd = ErrorStats::default();
    let mut tension_prof = ErrorStats::default();
    let mut pos_all: Vec<ErrorStats> = vec![ErrorStats::default(); 3];
    let mut head_all: Vec<ErrorStats> = vec![ErrorStats::default(); 3];
    let mut max_thrust: f64 = 0.0;
    let mut peak_cycle_thrust: f64 = 0.0;
    // The last THRUST_WINDOW_CYCLES delivered forces of each simulator, and their sum.
    let mut thrust_windows: Vec<std::collections::VecDeque<[f64; 2]>> =
        vec![std::collections::VecDeque::with_capacity(THRUST_WINDOW_CYCLES + 1); 3];
    let mut thrust_sums = [[0.0f64; 2]; 3];
    let mut min_margin = f64::INFINITY;
    let (mut elements_min, mut elements_max) = (usize::MAX, 0usize);
    let mut max_radius: f64 = 0.0;
    let mut safe: Vec<Option<(String, f64)>> = vec![None; 3];

    let started = Instant::now();
    for k in 0..cycles {
        for (j, flight) in flights.iter_mut().enumerate() {
            let tm = flight.step().clone();
            if tm.mode == Mode::Safe && safe[j].is_none() {
                let reason = tm
                    .safe_reason
                    .map(|r| format!("{r:?}: {}", r.describe()))
                    .unwrap_or_else(|| "unknown".to_string());
                safe[j] = Some((reason, tm.time_s));
            }
            let world = lockstep.world();
            let Some(truth) = world.truth(slots[j]) else {
                continue;
            };
            let want = profiles[j].sample_at(tm.time_s);
            let pos_err = (truth.x_m - want.position_m[0]).hypot(truth.y_m - want.position_m[1]);
            let heading_err = wrap_angle(truth.heading_rad - want.heading_rad);
            let angle_of = |x: f64, y: f64| (y - centre[1]).atan2(x - centre[0]);
            let theta_err = wrap_angle(
                angle_of(want.position_m[0], want.position_m[1]) - angle_of(truth.x_m, truth.y_m),
            );
            let radius = (truth.x_m - centre[0]).hypot(truth.y_m - centre[1]);
            let readout = world.tether_readout(j);
            if let Some(r) = &readout {
                elements_min = elements_min.min(r.masses + 1);
                elements_max = elements_max.max(r.masses + 1);
            }
            let line = readout.unwrap_or_default();
            let thrust = tm.delivered.fx_n.hypot(tm.delivered.fy_n);
            let cmd = tm
                .reel_setpoint
                .filter(|s| s.mode == rig_api::ReelMode::Tension)
                .map_or(f64::NAN, |s| s.tension_n);

            theta.add(theta_err);
            heading.add(heading_err);
            pos_all[j].add(pos_err);
            head_all[j].add(heading_err);
            if (schedule.t_sd_s..=schedule.t_ed_s).contains(&tm.time_s) {
                pos_dep.add(pos_err);
            }
            if cmd.is_finite() {
                tension_cmd.add(line.outer_tension_n - cmd);
            }
            tension_prof.add(line.outer_tension_n - want.tension_n);
            peak_cycle_thrust = peak_cycle_thrust.max(thrust);
            let force = [tm.delivered.fx_n, tm.delivered.fy_n];
            let window = &mut thrust_windows[j];
            let sum = &mut thrust_sums[j];
            window.push_back(force);
            sum[0] += force[0];
            sum[1] += force[1];
            if window.len() > THRUST_WINDOW_CYCLES {
                if let Some(old) = window.pop_front() {
                    sum[0] -= old[0];
                    sum[1] -= old[1];
                }
            }
            if window.len() == THRUST_WINDOW_CYCLES
                && (schedule.t_sd_s..=schedule.t_ea_s).contains(&tm.time_s)
            {
                let n = THRUST_WINDOW_CYCLES as f64;
                max_thrust = max_thrust.max((sum[0] / n).hypot(sum[1] / n));
            }
            max_radius = max_radius.max(radius);
            min_margin = min_margin.min(floor_margin_m(
                truth.x_m,
                truth.y_m,
                truth.heading_rad,
                half,
                length,
                width,
            ));

            let tr = &mut traces[j];
            tr.t_s.push(tm.time_s);
            tr.x_m.push(truth.x_m);
            tr.y_m.push(truth.y_m);
            tr.ref_x_m.push(want.position_m[0]);
            tr.ref_y_m.push(want.position_m[1]);
            tr.theta_rad.push(theta_err);
            tr.pos_err_m.push(pos_err);
            tr.heading_err_rad.push(heading_err);
            tr.tension_n.push(line.outer_tension_n);
            tr.tension_cmd_n.push(cmd);
            tr.tension_profile_n.push(want.tension_n);
            tr.thrust_n.push(thrust);
            tr.radius_m.push(radius);
            if let Some(rec) = recorder.as_deref_mut() {
                rec.cycle(slots[j], &tm, &truth, pos_err, heading_err)?;
            }
        }
        if k % progress_every == 0 {
            progress(k as f64 / cycles as f64);
        }
    }
    for flight in &mut flights {
        flight.shutdown("end of scenario");
    }
    let wall_time_s = started.elapsed().as_secs_f64();
    progress(1.0);

    let world = lockstep.world();
    if let Some(reason) = world.tether_failure() {
        tracing::error!(%reason, "the tethers failed during the run");
    }
    let tank_kg = rig.air.tank_gas_kg();
    let mut air_used: f64 = 0.0;
    let mut simulators = Vec::with_capacity(3);
    for (j, id) in slots.iter().enumerate() {
        let stats = world.stats(*id).cloned().unwrap_or_default();
        air_used = air_used.max(stats.gas_kg / tank_kg);
        simulators.push(SimulatorSummary {
            id: *id,
            pos_err_rms_m: pos_all[j].rms(),
            pos_err_max_m: pos_all[j].max(),
            heading_err_rms_rad: head_all[j].rms(),
            heading_err_max_rad: head_all[j].max(),
            final_pos_err_m: pos_all[j].last,
            final_heading_err_rad: head_all[j].last,
            valve_open_s: stats.valve_open_s,
            impulse_ns: stats.impulse_ns,
            gas_used_kg: stats.gas_kg,
            air_used_fraction: stats.gas_kg / tank_kg,
            floor_contacts: stats.floor_contacts,
            deadman_trips: stats.deadman_trips,
            target_reached_s: None,
            safe_mode: safe[j].as_ref().map(|(r, _)| r.clone()),
            safe_mode_at_s: safe[j].as_ref().map(|(_, t)| *t),
            valve_open_in_safe_mode_s: None,
            fixes_used: 0,
            fixes_rejected: 0,
        });
    }
    let slack_events = (0..3)
        .map(|j| world.tether_slack_events(j).unwrap_or(0))
        .sum();
    let reel_slack_events = (0..3)
        .map(|j| world.reel_counters(j).map_or(0, |c| c.slack_events))
        .sum();
    let unconverged_tether_steps = (0..3)
        .map(|j| world.tether_readout(j).map_or(0, |r| r.unconverged_steps))
        .sum();
    let final_radius_m = traces
        .iter()
        .map(|t| t.radius_m.last().copied().unwrap_or(0.0))
        .sum::<f64>()
        / 3.0;
    let figures = FormationFigures {
        deployment: kind.label().to_string(),
        theta_err_rms_rad: theta.rms(),
        pos_err_rms_m: pos_dep.rms(),
        heading_err_rms_rad: heading.rms(),
        tension_err_rms_n: tension_cmd.rms(),
        tension_err_vs_profile_rms_n: tension_prof.rms(),
        max_thrust_per_sim_n: max_thrust,
        peak_cycle_thrust_n: peak_cycle_thrust,
        slack_events,
        reel_slack_events,
        min_floor_margin_m: min_margin,
        air_used_fraction: air_used,
        max_radius_m: max_radius,
        final_radius_m,
        unconverged_tether_steps,
        tether_elements_min: if elements_max == 0 { 0 } else { elements_min },
        tether_elements_max: elements_max,
    };
    Ok(FormationFlight {
        figures,
        simulators,
        traces,
        wall_time_s,
        cycles,
    })
}

/// Run a formation deployment scenario: fly its own kind (logged to `log.mcap`, judged in
/// `summary.json`) and the other kind for the comparison, and draw the plots.
pub fn run_formation(
    loaded: &LoadedScenario,
    out_dir: &Path,
    progress: &mut dyn FnMut(f64),
) -> Result<RunOutput, RunError> {
    let scenario = &loaded.scenario;
    let deployment = scenario
        .deployment
        .as_ref()
        .ok_or_else(|| formation_error("the scenario has no [deployment]"))?;
    std::fs::create_dir_all(out_dir).map_err(|source| RunError::Output {
        path: out_dir.to_path_buf(),
        source,
    })?;
    let own = deployment.kind;
    let other = match own {
        DeploymentKind::MomentumProfile => DeploymentKind::TensionProfile,
        DeploymentKind::TensionProfile => DeploymentKind::MomentumProfile,
    };
    let log_path = out_dir.join("log.mcap");
    let mut recorder = Recorder::create(&log_path, loaded)?;
    let main = fly(loaded, own, Some(&mut recorder), &mut |f| progress(0.5 * f))?;
    recorder.finish()?;
    let comparison = fly(loaded, other, None, &mut |f| progress(0.5 + 0.5 * f))?;

    let cycle_s = loaded.rig.cycle_s();
    let sim_time_s = main.cycles as f64 * cycle_s;
    let summary = Summary {
        scenario: scenario.name.clone(),
        seed: scenario.seed,
        sim_time_s,
        wall_time_s: main.wall_time_s,
        speedup: sim_time_s / main.wall_time_s.max(1e-9),
        cycles: main.cycles,
        overruns: 0,
        simulators: main.simulators.clone(),
        formation: Some(main.figures.clone()),
        formation_comparison: Some(comparison.figures.clone()),
    };
    let mut files = vec![log_path];
    files.extend(plots::draw_all(out_dir, loaded, &main, &comparison)?);
    let summary_path = out_dir.join("summary.json");
    let json = serde_json::to_string_pretty(&summary).map_err(|e| RunError::Output {
        path: summary_path.clone(),
        source: std::io::Error::other(e),
    })?;
    std::fs::write(&summary_path, json + "\n").map_err(|source| RunError::Output {
        path: summary_path.clone(),
        source,
    })?;
    files.push(summary_path);
    Ok(RunOutput { summary, files })
}
