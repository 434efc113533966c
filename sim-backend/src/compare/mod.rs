//! `sim-backend compare`: a floor run's on-board flight logs against the same scenario flown
//! in lockstep from the logged initial state (docs/compare.md).
//!
//! A floor run has no truth: only what each program logged of itself (its estimate, its
//! reference, the reel's measured tension, the force its valve schedule delivers). The
//! simulation is compared by the same on-board view: the lockstep runner flies the same
//! flight software in-process and records the same cycle records, read by the same reader
//! ([`crate::serve::judge::FlownLog`]). The differences are set beside the spread of the
//! same differences between lockstep runs of the scenario at other seeds.

pub mod logs;
mod plots;

use crate::devices::Lockstep;
use crate::runner::summary::{Summary, THRUST_WINDOW_CYCLES};
use crate::runner::{RunError, run_scenario_with_feeds};
use crate::serve::judge::{FlownLog, OnboardSample};
use logs::OnboardLog;
use rig_api::planar::wrap_angle;
use serde::Serialize;
use std::path::{Path, PathBuf};
use testbed_config::LoadedScenario;

/// Why a comparison could not be made.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CompareError {
    /// A file or directory could not be read.
    #[error("reading {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// No flight log was found where one was given.
    #[error(
        "no flight log (*.mcap) in {path}: give a HIL run directory (with sim1..3), a \
         directory of logs or the logs themselves"
    )]
    NoLogs {
        /// Where it looked.
        path: PathBuf,
    },
    /// A file is not an on-board flight log.
    #[error("{path} is not an on-board flight log: {reason}")]
    NotALog {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// A log has no cycle records.
    #[error(
        "simulator {simulator}'s log {path} has no /onboard/cycle records: the program never \
         flew a cycle, or the file lost them"
    )]
    NoCycles {
        /// Simulator id.
        simulator: u8,
        /// The file.
        path: PathBuf,
    },
    /// A log lacks a file the simulation needs.
    #[error(
        "simulator {simulator}'s log {path} has no {name} attachment: the simulation needs \
         the files the program flew with (onboard.toml, rig.toml, gains.toml, profile.csv)"
    )]
    MissingAttachment {
        /// Simulator id.
        simulator: u8,
        /// The file.
        path: PathBuf,
        /// The attachment.
        name: &'static str,
    },
    /// A simulator of the formation has no log.
    #[error(
        "simulator {simulator}'s flight log is missing: the profiles name it, but the logs \
         given are {}", given.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
    )]
    MissingSimulator {
        /// Simulator id.
        simulator: u8,
        /// The logs that were given.
        given: Vec<PathBuf>,
    },
    /// The logs are not one run's.
    #[error("the logs are not one run's: {0}")]
    MixedRuns(String),
    /// No scenario was given and none could be found from the logs.
    #[error(
        "no scenario: the logs' profiles were planned from scenario `{name}`, but no \
         {name}.toml was found (tried {}); give it with --scenario",
        tried.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
    )]
    NoScenario {
        /// The scenario the profiles name.
        name: String,
        /// Where it looked.
        tried: Vec<PathBuf>,
    },
    /// The scenario could not be loaded.
    #[error("scenario {path}: {source}")]
    Scenario {
        /// The file.
        path: PathBuf,
        /// The error.
        source: testbed_config::ConfigError,
    },
    /// The scenario is not the one the logs flew.
    #[error("the scenario {scenario} is not what the logs flew: {reason}")]
    ScenarioMismatch {
        /// The scenario file.
        scenario: PathBuf,
        /// What differs.
        reason: String,
    },
    /// A log has no cycle with a usable estimate to start the simulation from.
    #[error("simulator {0}'s log has no Running cycle with a finite estimate to start from")]
    NoInitialState(u8),
    /// The spread's seeds are not usable.
    #[error("--spread-seeds {0}: give a range `21-24` or a list `21,22,23` of at least two seeds")]
    Seeds(String),
    /// A lockstep flight failed.
    #[error("flying seed {seed} in lockstep: {source}")]
    Run {
        /// The seed.
        seed: u64,
        /// The error.
        source: Box<RunError>,
    },
    /// A lockstep flight's log could not be read back.
    #[error("the simulation's log {0} has no cycle records of every simulator")]
    SimulationLog(PathBuf),
    /// An output file could not be written.
    #[error("writing {path}: {source}")]
    Output {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// A plot could not be drawn.
    #[error("plot {path}: {reason}")]
    Plot {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

impl From<plot_kit::PlotError> for CompareError {
    fn from(e: plot_kit::PlotError) -> Self {
        CompareError::Plot {
            path: e.path,
            reason: e.reason,
        }
    }
}

fn output(path: &Path) -> impl FnOnce(std::io::Error) -> CompareError + '_ {
    move |source| CompareError::Output {
        path: path.to_path_buf(),
        source,
    }
}

/// What to compare and how.
#[derive(Clone, Debug)]
pub struct CompareOptions {
    /// The logs: a HIL run directory, directories of logs, or the log files.
    pub inputs: Vec<PathBuf>,
    /// The scenario; None: the one the logs' profiles name, found beside the rig file the
    /// on-board file names (`<rig dir>/scenarios/<name>.toml`) or in `configs/scenarios/`.
    pub scenario: Option<PathBuf>,
    /// The output directory.
    pub out: PathBuf,
    /// The seeds whose lockstep runs make the spread.
    pub spread_seeds: Vec<u64>,
}

/// Parse `21-24` or `21,22,23`.
pub fn parse_seeds(s: &str) -> Result<Vec<u64>, CompareError> {
    let bad = || CompareError::Seeds(s.to_string());
    let seeds: Vec<u64> = if let Some((a, b)) = s.split_once('-') {
        let (a, b): (u64, u64) = (
            a.trim().parse().map_err(|_| bad())?,
            b.trim().parse().map_err(|_| bad())?,
        );
        if b < a || b - a > 63 {
            return Err(bad());
        }
        (a..=b).collect()
    } else {
        s.split(',')
            .map(|x| x.trim().parse().map_err(|_| bad()))
            .collect::<Result<_, _>>()?
    };
    let mut unique = seeds.clone();
    unique.sort_unstable();
    unique.dedup();
    if unique.len() < 2 || unique.len() != seeds.len() {
        return Err(bad());
    }
    Ok(seeds)
}

/// Where the logged initial state of one body came from, and what it is.
#[derive(Clone, Debug, Serialize)]
pub struct InitialState {
    /// Simulator id.
    pub simulator: u8,
    /// The cycle it was taken from, on-board time, s.
    pub from_time_s: f64,
    /// The pose the simulation starts from, m.
    pub x_m: f64,
    /// The pose the simulation starts from, m.
    pub y_m: f64,
    /// The pose the simulation starts from, deg.
    pub heading_deg: f64,
}

/// When a body's program started Running and when it released its floor acceleration
/// (the first Running cycle where it is not held at zero), on-board time, s (None: never).
#[derive(Clone, Debug, Serialize)]
pub struct Timing {
    /// Simulator id.
    pub simulator: u8,
    /// The experiment's first Running cycle, s.
    pub experiment_running_s: Option<f64>,
    /// The experiment's first cycle with the floor acceleration released, s.
    pub experiment_floor_released_s: Option<f64>,
    /// The simulation's first Running cycle, s.
    pub simulation_running_s: Option<f64>,
    /// The simulation's first cycle with the floor acceleration released, s.
    pub simulation_floor_released_s: Option<f64>,
}

fn timing(experiment: &[Track], simulation: &[Track]) -> Vec<Timing> {
    let first = |t: Option<&Track>, released: bool| {
        t.and_then(|t| {
            (0..t.t_s.len())
                .find(|&k| t.running[k] && (!released || !t.floor_held[k]))
                .map(|k| t.t_s[k])
        })
    };
    experiment
        .iter()
        .map(|e| {
            let s = simulation.iter().find(|s| s.id == e.id);
            Timing {
                simulator: e.id,
                experiment_running_s: first(Some(e), false),
                experiment_floor_released_s: first(Some(e), true),
                simulation_running_s: first(s, false),
                simulation_floor_released_s: first(s, true),
            }
        })
        .collect()
}

/// The quantities compared.
pub const QUANTITIES: [(&str, &str); 10] = [
    ("position", "m"),
    ("theta", "rad"),
    ("heading", "rad"),
    ("tension", "N"),
    ("thrust", "N"),
    ("impulse", "N s"),
    ("net_impulse", "N s"),
    ("position_error", "m"),
    ("floor_accel", "m/s^2"),
    ("position_held", "m"),
];

/// RMS and largest magnitude of one quantity's differences.
#[derive(Clone, Copy, Debug, Default, Serialize, PartialEq)]
pub struct DiffStats {
    /// Root mean square, in the quantity's unit.
    pub rms: f64,
    /// Largest magnitude.
    pub max: f64,
    /// Mean (signed: experiment minus simulation; position: of the distance).
    pub mean: f64,
    /// Samples (cycles of every simulator) compared.
    pub samples: u64,
}

/// One quantity's row of the table.
#[derive(Clone, Debug, Serialize)]
pub struct Row {
    /// The quantity (`position`, `theta`, ...).
    pub quantity: String,
    /// Its unit.
    pub unit: String,
    /// Experiment against the simulation.
    pub experiment: DiffStats,
    /// The spread: the largest RMS, the largest max and the largest magnitude of the mean
    /// over every pair of spread runs.
    pub spread: DiffStats,
    /// experiment.rms / spread.rms.
    pub rms_ratio: f64,
    /// experiment.max / spread.max.
    pub max_ratio: f64,
    /// Whether the experiment's RMS is above the spread's.
    pub rms_outside: bool,
    /// Whether the experiment's max is above the spread's.
    pub max_outside: bool,
    /// |experiment.mean| / spread.mean.
    pub mean_ratio: f64,
    /// Whether the experiment's mean's magnitude is above the spread's.
    pub mean_outside: bool,
}

/// One pair of spread runs' differences.
#[derive(Clone, Debug, Serialize)]
pub struct SpreadPair {
    /// The seeds (the first sampled, the second interpolated).
    pub seeds: [u64; 2],
    /// Per quantity, in [`QUANTITIES`] order.
    pub figures: Vec<DiffStats>,
}

/// The comparison, as `compare.json` has it.
#[derive(Clone, Debug, Serialize)]
pub struct Comparison {
    /// The logs compared.
    pub logs: Vec<PathBuf>,
    /// Whether each log was finished cleanly.
    pub logs_complete: Vec<bool>,
    /// The scenario flown.
    pub scenario: PathBuf,
    /// The simulation's seed (the scenario's).
    pub simulation_seed: u64,
    /// The spread's seeds.
    pub spread_seeds: Vec<u64>,
    /// How long the simulations flew: the experiment's shortest log, s.
    pub duration_s: f64,
    /// The estimator's `floor_accel_hold_s` the simulations flew: the gains' hold, lengthened
    /// by how much later the experiment's programs started (their first fix), so the floor
    /// acceleration is released at the experiment's time, s.
    pub floor_accel_hold_s: f64,
    /// The bodies' initial state taken from the logs.
    pub initial_state: Vec<InitialState>,
    /// When each body's program started Running and released its floor acceleration, in
    /// the experiment and in the simulation.
    pub timing: Vec<Timing>,
    /// The table.
    pub rows: Vec<Row>,
    /// Every pair of spread runs.
    pub spread_pairs: Vec<SpreadPair>,
}

/// Everything `compare` wrote.
#[derive(Debug)]
pub struct CompareOutput {
    /// The comparison.
    pub comparison: Comparison,
    /// The simulation's summary (also `<out>/summary.json`).
    pub summary: Summary,
    /// Files written.
    pub files: Vec<PathBuf>,
}

/// One run's per-simulator series of the compared quantities, on its own cycle grid.
#[derive(Clone, Debug, Default)]
pub(crate) struct Track {
    pub id: u8,
    pub t_s: Vec<f64>,
    pub x_m: Vec<f64>,
    pub y_m: Vec<f64>,
    pub heading_rad: Vec<f64>,
    /// Theta error against the profile (Eq. 37): reference angle minus estimate angle about
    /// the deployment's centre, rad.
    pub theta_rad: Vec<f64>,
    /// The reel's measured tension, N (NaN: none).
    pub tension_n: Vec<f64>,
    /// The delivered force's magnitude averaged over THRUST_WINDOW_CYCLES cycles (as the
    /// mean force of `max_thrust_per_sim_n`), N (NaN until the window is full).
    pub thrust_n: Vec<f64>,
    /// The delivered force's magnitude integrated over the Running cycles since the start,
    /// N s: the impulse the program commanded.
    pub impulse_n_s: Vec<f64>,
    /// The delivered force turned into the floor frame by the estimated heading and
    /// integrated over the Running cycles since the start, N s: the momentum the program
    /// meant to give the body (chatter cancels in it, the feed-forward does not).
    pub net_impulse_n_s: Vec<[f64; 2]>,
    /// Distance of the estimate from the reference, m.
    pub pos_err_m: Vec<f64>,
    /// The estimate's floor acceleration (the program's reading of an unmodelled steady
    /// force, floor frame), m/s^2 (NaN: not Running or not logged).
    pub floor_accel_m_s2: Vec<[f64; 2]>,
    /// Its magnitude, m/s^2 (for the plot).
    pub floor_accel_mag_m_s2: Vec<f64>,
    /// Whether the floor acceleration is still held at zero (the estimator's
    /// `floor_accel_hold_s` after its first fix), Running cycles only.
    pub floor_held: Vec<bool>,
    pub running: Vec<bool>,
}

impl Track {
    pub(crate) fn of(id: u8, samples: &[OnboardSample], centre_m: [f64; 2]) -> Track {
        let mut t = Track {
            id,
            ..Track::default()
        };
        let angle = |x: f64, y: f64| (y - centre_m[1]).atan2(x - centre_m[0]);
        let mut impulse = 0.0;
        let mut net = [0.0; 2];
        let mut last: Option<(f64, [f64; 2])> = None;
        let mut window: std::collections::VecDeque<[f64; 2]> =
            std::collections::VecDeque::with_capacity(THRUST_WINDOW_CYCLES + 1);
        for s in samples {
            // Before the first fix the program is not Running and its estimate is not one.
            let flying = |v: f64| if s.running { v } else { f64::NAN };
            t.t_s.push(s.time_s);
            t.x_m.push(flying(s.x_m));
            t.y_m.push(flying(s.y_m));
            t.heading_rad.push(flying(s.heading_rad));
            t.theta_rad.push(flying(wrap_angle(
                angle(s.ref_x_m, s.ref_y_m) - angle(s.x_m, s.y_m),
            )));
            t.tension_n.push(s.tension_n.unwrap_or(f64::NAN));
            window.push_back(s.delivered_force_n);
            if window.len() > THRUST_WINDOW_CYCLES {
                window.pop_front();
            }
            let n = window.len() as f64;
            let (fx, fy) = window
                .iter()
                .fold((0.0, 0.0), |(a, b), f| (a + f[0], b + f[1]));
            t.thrust_n.push(if window.len() == THRUST_WINDOW_CYCLES {
                (fx / n).hypot(fy / n)
            } else {
                f64::NAN
            });
            // Each cycle's force acts until the next cycle starts.
            if let Some((prev, f)) = last {
                let dt = s.time_s - prev;
                impulse += f[0].hypot(f[1]) * dt;
                net[0] += f[0] * dt;
                net[1] += f[1] * dt;
            }
            let (sin, cos) = s.heading_rad.sin_cos();
            let [fx, fy] = s.delivered_force_n;
            let floor = if s.running && s.heading_rad.is_finite() {
                [cos * fx - sin * fy, sin * fx + cos * fy]
            } else {
                [0.0; 2]
            };
            last = Some((s.time_s, floor));
            t.impulse_n_s.push(impulse);
            t.net_impulse_n_s.push(net);
            t.pos_err_m
                .push(flying((s.x_m - s.ref_x_m).hypot(s.y_m - s.ref_y_m)));
            let a = s.floor_accel_m_s2.map(flying);
            t.floor_accel_m_s2.push(a);
            t.floor_accel_mag_m_s2.push(a[0].hypot(a[1]));
            t.floor_held.push(s.running && a == [0.0; 2]);
            t.running.push(s.running);
        }
        t
    }

    /// The bracketing samples of `t_s` and the fraction between them, both Running.
    fn bracket(&self, t_s: f64) -> Option<(usize, usize, f64)> {
        let i = self.t_s.partition_point(|c| *c <= t_s);
        if i == 0 {
            return None;
        }
        let a = i - 1;
        if (self.t_s[a] - t_s).abs() < 1e-9 {
            return self.running[a].then_some((a, a, 0.0));
        }
        let b = i;
        let tb = *self.t_s.get(b)?;
        (self.running[a] && self.running[b])
            .then(|| (a, b, (t_s - self.t_s[a]) / (tb - self.t_s[a])))
    }
}

fn lerp(v: &[f64], (a, b, f): (usize, usize, f64)) -> f64 {
    v[a] + f * (v[b] - v[a])
}

fn lerp_angle(v: &[f64], (a, b, f): (usize, usize, f64)) -> f64 {
    v[a] + f * wrap_angle(v[b] - v[a])
}

#[derive(Default)]
struct Acc {
    sum: f64,
    sum_sq: f64,
    max: f64,
    n: u64,
}

impl Acc {
    fn add(&mut self, d: f64) {
        if d.is_finite() {
            self.sum += d;
            self.sum_sq += d * d;
            self.max = self.max.max(d.abs());
            self.n += 1;
        }
    }
    fn stats(&self) -> DiffStats {
        DiffStats {
            rms: if self.n == 0 {
                0.0
            } else {
                (self.sum_sq / self.n as f64).sqrt()
            },
            max: self.max,
            mean: if self.n == 0 {
                0.0
            } else {
                self.sum / self.n as f64
            },
            samples: self.n,
        }
    }
}

/// The differences of `a` against `b`, per quantity in [`QUANTITIES`] order: at each
/// Running cycle of `a`, `b` interpolated linearly to its time (both Running), pooled over
/// the simulators.
pub(crate) fn differences(a: &[Track], b: &[Track]) -> Vec<DiffStats> {
    let mut acc: Vec<Acc> = QUANTITIES.iter().map(|_| Acc::default()).collect();
    for ta in a {
        let Some(tb) = b.iter().find(|t| t.id == ta.id) else {
            continue;
        };
        for k in 0..ta.t_s.len() {
            if !ta.running[k] {
                continue;
            }
            let Some(br) = tb.bracket(ta.t_s[k]) else {
                continue;
            };
            let dx = ta.x_m[k] - lerp(&tb.x_m, br);
            let dy = ta.y_m[k] - lerp(&tb.y_m, br);
            acc[0].add(dx.hypot(dy));
            acc[1].add(ta.theta_rad[k] - lerp(&tb.theta_rad, br));
            acc[2].add(wrap_angle(
                ta.heading_rad[k] - lerp_angle(&tb.heading_rad, br),
            ));
            acc[3].add(ta.tension_n[k] - lerp(&tb.tension_n, br));
            acc[4].add(ta.thrust_n[k] - lerp(&tb.thrust_n, br));
            acc[5].add(ta.impulse_n_s[k] - lerp(&tb.impulse_n_s, br));
            let (net, (i, j, f)) = (ta.net_impulse_n_s[k], br);
            let (na, nb) = (tb.net_impulse_n_s[i], tb.net_impulse_n_s[j]);
            let nb = [na[0] + f * (nb[0] - na[0]), na[1] + f * (nb[1] - na[1])];
            acc[6].add((net[0] - nb[0]).hypot(net[1] - nb[1]));
            acc[7].add(ta.pos_err_m[k] - lerp(&tb.pos_err_m, br));
            let (fa, fb) = (
                ta.floor_accel_m_s2[k],
                [0, 1].map(|c| {
                    let (x, y) = (tb.floor_accel_m_s2[i][c], tb.floor_accel_m_s2[j][c]);
                    x + f * (y - x)
                }),
            );
            acc[8].add((fa[0] - fb[0]).hypot(fa[1] - fb[1]));
            // The estimates' distance apart while both programs still hold their floor
            // acceleration at zero: the trajectory before the feed-forward can make up for
            // an unknown force.
            if ta.floor_held[k] && tb.floor_held[i] && tb.floor_held[j] {
                acc[9].add(dx.hypot(dy));
            }
        }
    }
    acc.iter().map(Acc::stats).collect()
}

/// The table's rows: the experiment's differences beside the spread (the largest RMS and the
/// largest max over the pairs).
pub(crate) fn rows(experiment: &[DiffStats], pairs: &[SpreadPair]) -> Vec<Row> {
    QUANTITIES
        .iter()
        .enumerate()
        .map(|(q, (name, unit))| {
            let e = experiment.get(q).copied().unwrap_or_default();
            let spread = pairs.iter().fold(DiffStats::default(), |s, p| {
                let f = p.figures.get(q).copied().unwrap_or_default();
                DiffStats {
                    rms: s.rms.max(f.rms),
                    max: s.max.max(f.max),
                    mean: s.mean.max(f.mean.abs()),
                    samples: s.samples + f.samples,
                }
            });
            let ratio = |x: f64, y: f64| if y > 0.0 { x / y } else { f64::INFINITY };
            Row {
                quantity: name.to_string(),
                unit: unit.to_string(),
                experiment: e,
                spread,
                rms_ratio: ratio(e.rms, spread.rms),
                max_ratio: ratio(e.max, spread.max),
                rms_outside: e.rms > spread.rms,
                max_outside: e.max > spread.max,
                mean_ratio: ratio(e.mean.abs(), spread.mean),
                mean_outside: e.mean.abs() > spread.mean,
            }
        })
        .collect()
}

/// Find the scenario the logs' profiles name.
fn find_scenario(logs: &[OnboardLog]) -> Result<PathBuf, CompareError> {
    let first = logs.first().ok_or(CompareError::NoLogs {
        path: PathBuf::new(),
    })?;
    let text = first.attachment_text("profile.csv")?;
    let profile = guidance::profile::parse_profile(&text).map_err(|e| CompareError::NotALog {
        path: first.path.clone(),
        reason: format!("its profile.csv attachment does not parse: {e}"),
    })?;
    let name = profile.header.scenario;
    let file = format!("{name}.toml");
    let mut tried = Vec::new();
    if let Ok(onboard) = first.attachment_text("onboard.toml") {
        if let Some(rig) = onboard
            .parse::<toml::Table>()
            .ok()
            .and_then(|t| t.get("rig").and_then(|r| r.as_str()).map(PathBuf::from))
        {
            if let Some(dir) = rig.parent() {
                tried.push(dir.join("scenarios").join(&file));
            }
        }
    }
    tried.push(Path::new("configs/scenarios").join(&file));
    match tried.iter().find(|p| p.is_file()) {
        Some(p) => Ok(p.clone()),
        None => Err(CompareError::NoScenario { name, tried }),
    }
}

/// Check the scenario is what the logs flew: the same rig and gains files, and the plan it
/// makes gives each simulator the profile it logged.
fn check_scenario(
    path: &Path,
    loaded: &LoadedScenario,
    logs: &[OnboardLog],
) -> Result<(), CompareError> {
    let mismatch = |reason: String| CompareError::ScenarioMismatch {
        scenario: path.to_path_buf(),
        reason,
    };
    let deployment =
        loaded.scenario.deployment.as_ref().ok_or_else(|| {
            mismatch("it has no [deployment]: compare flies formation runs".into())
        })?;
    for (name, source) in [("rig.toml", 1), ("gains.toml", 2)] {
        let Some(src) = loaded.sources.get(source) else {
            continue;
        };
        for log in logs {
            if log.attachment_text(name)? != src.text {
                return Err(mismatch(format!(
                    "simulator {} flew another {name} than {}",
                    log.simulator,
                    src.path.display()
                )));
            }
        }
    }
    let plan = guidance::plan::plan(loaded, Some(deployment.kind))
        .map_err(|e| mismatch(format!("it does not plan: {e}")))?;
    for log in logs {
        let planned = plan
            .simulators
            .iter()
            .find(|s| s.header.simulator_id == log.simulator)
            .ok_or_else(|| {
                mismatch(format!("its deployment has no simulator {}", log.simulator))
            })?;
        let planned = guidance::profile::write_profile(&planned.header, &planned.samples);
        let logged = log.attachment_text("profile.csv")?;
        let same = logged == planned
            || guidance::profile::parse_profile(&logged)
                .map(|p| guidance::profile::write_profile(&p.header, &p.samples) == planned)
                .unwrap_or(false);
        if !same {
            return Err(mismatch(format!(
                "its plan gives simulator {} another profile than the one it flew",
                log.simulator
            )));
        }
    }
    if let Some(id) = deployment
        .simulator_ids
        .iter()
        .find(|id| !logs.iter().any(|l| l.simulator == **id))
    {
        return Err(CompareError::MissingSimulator {
            simulator: *id,
            given: logs.iter().map(|l| l.path.clone()).collect(),
        });
    }
    Ok(())
}

/// Each body's logged initial state: its offset from its profile at the first Running cycle
/// with a finite estimate (the estimator starts on the first fix, some cycles after the start
/// instant), carried back to the profile's start. The offset is taken in the frame turning
/// with the reference about the deployment's centre, so a body that starts 2 cm outside its
/// slot starts 2 cm outside it in the simulation too.
fn initial_states(
    logs: &[OnboardLog],
    centre_m: [f64; 2],
) -> Result<Vec<InitialState>, CompareError> {
    logs.iter()
        .map(|log| {
            let s = log
                .flown
                .samples
                .iter()
                .find(|s| {
                    s.running
                        && [
                            s.x_m,
                            s.y_m,
                            s.heading_rad,
                            s.ref_x_m,
                            s.ref_y_m,
                            s.ref_heading_rad,
                        ]
                        .iter()
                        .all(|v| v.is_finite())
                })
                .ok_or(CompareError::NoInitialState(log.simulator))?;
            let text = log.attachment_text("profile.csv")?;
            let profile =
                guidance::profile::parse_profile(&text).map_err(|e| CompareError::NotALog {
                    path: log.path.clone(),
                    reason: format!("its profile.csv attachment does not parse: {e}"),
                })?;
            let start = profile.sample_at(0.0);
            let angle = |x: f64, y: f64| (y - centre_m[1]).atan2(x - centre_m[0]);
            // The reference's turn about the centre since the start, undone on the offset.
            let turn =
                angle(s.ref_x_m, s.ref_y_m) - angle(start.position_m[0], start.position_m[1]);
            let (sin, cos) = (-turn).sin_cos();
            let (dx, dy) = (s.x_m - s.ref_x_m, s.y_m - s.ref_y_m);
            let heading_off = wrap_angle(s.heading_rad - s.ref_heading_rad);
            Ok(InitialState {
                simulator: log.simulator,
                from_time_s: s.time_s,
                x_m: start.position_m[0] + cos * dx - sin * dy,
                y_m: start.position_m[1] + sin * dx + cos * dy,
                heading_deg: wrap_angle(start.heading_rad + heading_off).to_degrees(),
            })
        })
        .collect()
}

/// The scenario as the comparison flies it: the bodies start where the logs say, for as long
/// as the logs fly.
fn from_logged_state(
    loaded: &LoadedScenario,
    initial: &[InitialState],
    duration_s: f64,
) -> LoadedScenario {
    let mut l = loaded.clone();
    for sim in &mut l.scenario.simulators {
        if let Some(s) = initial.iter().find(|s| s.simulator == sim.id) {
            sim.initial.x_m = s.x_m;
            sim.initial.y_m = s.y_m;
            sim.initial.heading_deg = s.heading_deg;
        }
    }
    l.scenario.duration_s = duration_s;
    l
}

/// The experiment's programs start Running on their first fix (about 0.54 s into a HIL
/// flight), the simulation's on its first (a cycle or so in), and each holds its floor
/// acceleration for `floor_accel_hold_s` from then on: left alone, the simulation's
/// feed-forward would start about half a second before the experiment's. A probe flight of
/// the simulation's first second measures when its programs start; the hold is lengthened by
/// the difference (the mean over the bodies of the experiment's release time minus the
/// simulation's), so both release it at the same on-board time. Returns the hold flown, s.
fn align_floor_hold(
    flying: &mut LoadedScenario,
    experiment: &[Track],
    centre_m: [f64; 2],
    out: &Path,
) -> Result<f64, CompareError> {
    let hold_s = flying.gains.estimator.floor_accel_hold_s;
    let released: Vec<f64> = timing(experiment, experiment)
        .iter()
        .filter_map(|t| t.experiment_floor_released_s)
        .collect();
    if released.is_empty() {
        return Ok(hold_s);
    }
    let mut probe = flying.clone();
    probe.scenario.duration_s = flying.scenario.duration_s.min(1.0);
    let dir = out.join("simulation");
    let (_, flown) = fly_seed(&probe, flying.scenario.seed, &dir, &mut |_| {})?;
    let started: Vec<f64> = timing(&tracks(&flown, centre_m), &[])
        .iter()
        .filter_map(|t| t.experiment_running_s)
        .collect();
    if started.is_empty() {
        return Ok(hold_s);
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let aligned_s = (mean(&released) - mean(&started)).max(hold_s);
    flying.gains.estimator.floor_accel_hold_s = aligned_s;
    Ok(aligned_s)
}

/// Fly `loaded` at `seed` in lockstep into `dir` (summary.json, log.mcap, the formation's
/// plots) and read back each simulator's cycle records.
fn fly_seed(
    loaded: &LoadedScenario,
    seed: u64,
    dir: &Path,
    progress: &mut dyn FnMut(f64),
) -> Result<(Summary, Vec<(u8, FlownLog)>), CompareError> {
    let mut l = loaded.clone();
    l.scenario.seed = seed;
    let mut feeds =
        |id: u8, lockstep: &Lockstep| -> Result<Box<dyn rig_api::PositionFeed>, String> {
            Ok(Box::new(lockstep.feed(id)))
        };
    let out =
        run_scenario_with_feeds(&l, dir, progress, &mut feeds).map_err(|e| CompareError::Run {
            seed,
            source: Box::new(e),
        })?;
    let log_path = dir.join("log.mcap");
    let bytes = std::fs::read(&log_path).map_err(|source| CompareError::Read {
        path: log_path.clone(),
        source,
    })?;
    let (messages, _) = flight_log::read_messages_lenient(&bytes);
    let mut flown: Vec<(u8, FlownLog)> = l
        .scenario
        .simulators
        .iter()
        .map(|s| (s.id, FlownLog::default()))
        .collect();
    for m in &messages {
        let Some(id) = m
            .topic
            .strip_prefix("/sim")
            .and_then(|t| t.strip_suffix("/telemetry"))
            .and_then(|t| t.parse::<u8>().ok())
        else {
            continue;
        };
        if let (Some((_, log)), Ok(v)) = (
            flown.iter_mut().find(|(i, _)| *i == id),
            serde_json::from_slice::<serde_json::Value>(&m.data),
        ) {
            log.record(&v);
        }
    }
    if flown.iter().any(|(_, f)| f.samples.is_empty()) {
        return Err(CompareError::SimulationLog(log_path));
    }
    Ok((out.summary, flown))
}

fn tracks(flown: &[(u8, FlownLog)], centre_m: [f64; 2]) -> Vec<Track> {
    flown
        .iter()
        .map(|(id, f)| Track::of(*id, &f.samples, centre_m))
        .collect()
}

/// Load the scenario for the logs: the given file, or the one their profiles name.
fn load_for(
    scenario: Option<&Path>,
    logs: &[OnboardLog],
) -> Result<(PathBuf, LoadedScenario), CompareError> {
    let path = match scenario {
        Some(p) => p.to_path_buf(),
        None => find_scenario(logs)?,
    };
    let loaded = testbed_config::load_scenario(&path).map_err(|source| CompareError::Scenario {
        path: path.clone(),
        source,
    })?;
    check_scenario(&path, &loaded, logs)?;
    Ok((path, loaded))
}

/// Read and check the logs and find the scenario, without flying anything: what `compare`
/// refuses, it refuses here.
pub fn prepare(
    options: &CompareOptions,
) -> Result<(Vec<OnboardLog>, PathBuf, LoadedScenario), CompareError> {
    let paths = logs::find_logs(&options.inputs)?;
    let logs = logs::read_run(&paths)?;
    let (path, loaded) = load_for(options.scenario.as_deref(), &logs)?;
    Ok((logs, path, loaded))
}

/// Compare: read the logs, fly the scenario from their initial state at its own seed and at
/// each spread seed, and write the table, the plots and the simulation's `summary.json`.
/// `progress` gets a stage name and the fraction of all flying done.
pub fn compare(
    options: &CompareOptions,
    progress: &mut dyn FnMut(&str, f64),
) -> Result<CompareOutput, CompareError> {
    progress("reading the flight logs", 0.0);
    let (logs, scenario_path, loaded) = prepare(options)?;
    let centre_m = loaded
        .scenario
        .deployment
        .as_ref()
        .map_or([0.0; 2], |d| d.centre_m);
    let initial = initial_states(&logs, centre_m)?;
    let cycle_s = loaded.rig.cycle_s();
    let shortest_s = logs
        .iter()
        .filter_map(|l| l.flown.samples.last().map(|s| s.time_s))
        .fold(f64::INFINITY, f64::min);
    let duration_s = ((shortest_s / cycle_s).ceil() * cycle_s).min(loaded.scenario.duration_s);
    let mut flying = from_logged_state(&loaded, &initial, duration_s);
    let out = &options.out;
    std::fs::create_dir_all(out).map_err(output(out))?;
    let experiment: Vec<Track> = logs
        .iter()
        .map(|l| Track::of(l.simulator, &l.flown.samples, centre_m))
        .collect();
    let floor_hold_s = align_floor_hold(&mut flying, &experiment, centre_m, out)?;

    let sim_seed = loaded.scenario.seed;
    let mut seeds = vec![sim_seed];
    seeds.extend(options.spread_seeds.iter().filter(|s| **s != sim_seed));
    let n = seeds.len() as f64;
    let mut runs: Vec<(u64, Vec<Track>)> = Vec::new();
    let mut summary = None;
    let mut files = Vec::new();
    for (k, seed) in seeds.iter().enumerate() {
        let (stage, dir) = if k == 0 {
            (format!("simulation, seed {seed}"), out.join("simulation"))
        } else {
            (
                format!("spread, seed {seed}"),
                out.join("spread").join(format!("seed-{seed}")),
            )
        };
        let (s, flown) = fly_seed(&flying, *seed, &dir, &mut |f| {
            progress(&stage, (k as f64 + f) / n);
        })?;
        if k == 0 {
            summary = Some(s);
        }
        runs.push((*seed, tracks(&flown, centre_m)));
    }
    let (Some(summary), Some((_, sim))) = (summary, runs.first()) else {
        return Err(CompareError::Seeds(format!("{:?}", options.spread_seeds)));
    };
    let exp_diff = differences(&experiment, sim);
    let spread_runs: Vec<&(u64, Vec<Track>)> = runs
        .iter()
        .filter(|(s, _)| options.spread_seeds.contains(s))
        .collect();
    let mut pairs = Vec::new();
    for i in 0..spread_runs.len() {
        for j in i + 1..spread_runs.len() {
            pairs.push(SpreadPair {
                seeds: [spread_runs[i].0, spread_runs[j].0],
                figures: differences(&spread_runs[i].1, &spread_runs[j].1),
            });
        }
    }
    let comparison = Comparison {
        logs: logs.iter().map(|l| l.path.clone()).collect(),
        logs_complete: logs.iter().map(|l| l.complete).collect(),
        scenario: scenario_path,
        simulation_seed: sim_seed,
        spread_seeds: options.spread_seeds.clone(),
        duration_s,
        floor_accel_hold_s: floor_hold_s,
        initial_state: initial,
        timing: timing(&experiment, sim),
        rows: rows(&exp_diff, &pairs),
        spread_pairs: pairs,
    };
    progress("writing the table and plots", 1.0);
    files.extend(write_outputs(out, &comparison, &summary)?);
    files.extend(plots::draw_all(out, &flying, &experiment, sim)?);
    Ok(CompareOutput {
        comparison,
        summary,
        files,
    })
}

fn number(v: f64) -> String {
    if v == 0.0 {
        "0".into()
    } else if v.is_infinite() {
        "inf".into()
    } else {
        format!("{v:.4e}")
    }
}

/// The table as markdown.
pub fn markdown(c: &Comparison) -> String {
    let mut s = format!(
        "Experiment ({} logs) against the simulation of `{}` at seed {} from the logged \
         initial state, {:.2} s; spread: the largest over every pair of lockstep runs at \
         seeds {:?}.\n\n",
        c.logs.len(),
        c.scenario.display(),
        c.simulation_seed,
        c.duration_s,
        c.spread_seeds
    );
    s.push_str(
        "| quantity | unit | RMS | max | mean | spread RMS | spread max | spread mean | \
         RMS / spread | max / spread | mean / spread | outside |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in &c.rows {
        let outside: Vec<&str> = [
            (r.rms_outside, "RMS"),
            (r.max_outside, "max"),
            (r.mean_outside, "mean"),
        ]
        .iter()
        .filter(|(o, _)| *o)
        .map(|(_, n)| *n)
        .collect();
        let outside = if outside.is_empty() {
            "no".to_string()
        } else {
            format!("**{}**", outside.join(", "))
        };
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {:.2} | {:.2} | {:.2} | {} |\n",
            r.quantity,
            r.unit,
            number(r.experiment.rms),
            number(r.experiment.max),
            number(r.experiment.mean),
            number(r.spread.rms),
            number(r.spread.max),
            number(r.spread.mean),
            r.rms_ratio,
            r.max_ratio,
            r.mean_ratio,
            outside
        ));
    }
    s
}

fn csv(c: &Comparison) -> String {
    let mut s = String::from(
        "quantity,unit,rms,max,mean,samples,spread_rms,spread_max,spread_mean,rms_ratio,\
         max_ratio,mean_ratio,rms_outside,max_outside,mean_outside\n",
    );
    for r in &c.rows {
        s.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
            r.quantity,
            r.unit,
            r.experiment.rms,
            r.experiment.max,
            r.experiment.mean,
            r.experiment.samples,
            r.spread.rms,
            r.spread.max,
            r.spread.mean,
            r.rms_ratio,
            r.max_ratio,
            r.mean_ratio,
            r.rms_outside,
            r.max_outside,
            r.mean_outside
        ));
    }
    s
}

fn write_outputs(
    out: &Path,
    c: &Comparison,
    summary: &Summary,
) -> Result<Vec<PathBuf>, CompareError> {
    let json = |v: &dyn erased::Json, path: &Path| -> Result<(), CompareError> {
        let text = v.to_json().map_err(output(path))?;
        std::fs::write(path, text + "\n").map_err(output(path))
    };
    let mut files = Vec::new();
    let p = out.join("compare.json");
    json(c, &p)?;
    files.push(p);
    let p = out.join("summary.json");
    json(summary, &p)?;
    files.push(p);
    let p = out.join("compare.md");
    std::fs::write(&p, markdown(c)).map_err(output(&p))?;
    files.push(p);
    let p = out.join("compare.csv");
    std::fs::write(&p, csv(c)).map_err(output(&p))?;
    files.push(p);
    Ok(files)
}

mod erased {
    /// Pretty JSON of either output.
    pub trait Json {
        fn to_json(&self) -> Result<String, std::io::Error>;
    }
    impl<T: serde::Serialize> Json for T {
        fn to_json(&self) -> Result<String, std::io::Error> {
            serde_json::to_string_pretty(self).map_err(std::io::Error::other)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn track(id: u8, offset_m: f64, thrust_n: f64) -> Track {
        track_released(id, offset_m, thrust_n, usize::MAX)
    }

    /// A track whose floor acceleration is held at zero before cycle `release`, 1 mm/s^2
    /// along x from then on.
    fn track_released(id: u8, offset_m: f64, thrust_n: f64, release: usize) -> Track {
        let samples: Vec<OnboardSample> = (0..100)
            .map(|k| {
                let t = k as f64 * 0.06;
                OnboardSample {
                    time_s: t,
                    x_m: 3.0 + offset_m + 0.1 * t,
                    y_m: 1.5,
                    heading_rad: 0.2 * t,
                    ref_x_m: 3.0 + 0.1 * t,
                    ref_y_m: 1.5,
                    ref_heading_rad: 0.2 * t,
                    tension_n: Some(1.0),
                    delivered_force_n: [thrust_n, 0.0],
                    floor_accel_m_s2: if k < release { [0.0; 2] } else { [1e-3, 0.0] },
                    running: true,
                }
            })
            .collect();
        Track::of(id, &samples, [2.5, 1.5])
    }

    #[test]
    fn a_run_against_itself_differs_by_nothing_and_an_offset_by_the_offset() {
        let a = vec![track(1, 0.0, 0.3)];
        let same = differences(&a, &a);
        assert!(same.iter().all(|d| d.rms == 0.0 && d.max == 0.0));
        let b = vec![track(1, 0.01, 0.33)];
        let d = differences(&a, &b);
        assert!((d[0].rms - 0.01).abs() < 1e-9, "{:?}", d[0]);
        assert!((d[4].rms - 0.03).abs() < 1e-9, "{:?}", d[4]);
        // Experiment minus simulation: a's thrust is the smaller.
        assert!((d[4].mean + 0.03).abs() < 1e-9, "{:?}", d[4]);
        // The impulse of 0.03 N more over every cycle but the last, before the last sample.
        let span_s = 0.06 * 99.0;
        assert!((d[5].max - 0.03 * span_s).abs() < 1e-6, "{:?}", d[5]);
        assert_eq!(d[3].rms, 0.0);
        // Both hold their floor acceleration at zero throughout: no floor difference, and
        // the held window's position is the whole flight's.
        assert_eq!(d[8].rms, 0.0);
        assert!((d[9].rms - 0.01).abs() < 1e-9, "{:?}", d[9]);
    }

    #[test]
    fn the_held_position_counts_only_while_both_hold_and_the_floor_estimates_differ_after() {
        let a = vec![track(1, 0.0, 0.3)];
        let b = vec![track_released(1, 0.01, 0.3, 50)];
        let d = differences(&a, &b);
        // Held in both for cycles 0-49 only.
        assert_eq!(d[9].samples, 50, "{:?}", d[9]);
        assert!((d[9].rms - 0.01).abs() < 1e-9, "{:?}", d[9]);
        // 1 mm/s^2 apart over the last 50 of 100 cycles.
        assert!((d[8].max - 1e-3).abs() < 1e-12, "{:?}", d[8]);
        assert!((d[8].rms - 1e-3 * 0.5f64.sqrt()).abs() < 1e-9, "{:?}", d[8]);
        let t = timing(&b, &a);
        assert_eq!(t[0].experiment_running_s, Some(0.0));
        assert!((t[0].experiment_floor_released_s.unwrap_or(f64::NAN) - 3.0).abs() < 1e-9);
        assert_eq!(t[0].simulation_floor_released_s, None);
    }

    #[test]
    fn seeds_parse_as_a_range_or_a_list() {
        assert_eq!(parse_seeds("21-24").ok(), Some(vec![21, 22, 23, 24]));
        assert_eq!(parse_seeds("3,5").ok(), Some(vec![3, 5]));
        assert!(parse_seeds("21").is_err());
        assert!(parse_seeds("24-21").is_err());
        assert!(parse_seeds("3,3").is_err());
    }
}
