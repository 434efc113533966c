//! Camera in the loop: lockstep runs where the flight software flies on poses that the real
//! tracker measured in rendered frames of the simulated floor.
//!
//! This is the simulator side of the position-determination seam: it links the lockstep
//! runner of `sim-backend` (and through it the flight software), the renderer of
//! `camera-sim` and the tracker of `vision`, so that the ground-station service itself links
//! none of the simulator.
//!
//! One [`HilCamera`] per run renders every frame once, with every simulator of the scenario
//! in view, tracks it, and queues each simulator's fix; each simulator's [`CameraFeed`] takes
//! its own fixes from that shared camera once their on-board arrival time has come.
//!
//! Frames are captured on the grid `k / camera.frame_rate_hz` of `configs/vision.toml`: that
//! is the camera being rendered, and the tracker's filter runs at that period. Fixes reach
//! the simulator `camera.latency_ms` of the rig after capture, the latency the statistical
//! fix model uses. The plant only holds the present, so a frame captured at `t_c <= now` is
//! drawn from the truth at `now` carried back to `t_c` with its velocity and yaw rate; over
//! one control cycle at station-keeping speeds (mm/s) that error is a few micrometres, far
//! under the tracker's noise.
//!
//! Each fix goes through the same ODOMETRY message the UDP link carries
//! ([`vision::output::odometry`] and [`ground_link::pose_fix`]), so the flight software
//! sees what it would over the link, quantisation included. Rendering and tracking run on the
//! ground-station side of the seam and allocate; the flight software's cycle does not wait on
//! them in lockstep, since simulated time stands still while they run.
#![warn(missing_docs)]

use camera_sim::{CameraModel, CameraRenderer, RenderSettings, SimulatorView};
use ground_link::pose_fix;
use rig_api::planar::BodyKinematics;
use rig_api::{CycleClock, FeedError, PoseFix, PositionFeed, Timestamp};
use sim_backend::devices::{Lockstep, SimClock};
use sim_backend::runner::{RunError, RunOutput, run_scenario_with_feeds};
use std::cell::RefCell;
use std::collections::VecDeque;
use std::path::Path;
use std::rc::Rc;
use std::time::Instant;
use testbed_config::{LoadedScenario, VisionConfig};
use vision::calibration::load_geometry;
use vision::output::odometry;
use vision::{FixStatus, MissReason, Tracker, VisionError};

/// Arrived fixes kept per simulator when its flight software does not take them (a stalled
/// loop), beyond those in flight; the oldest go first.
const UNTAKEN_FIXES_KEPT: usize = 64;

/// Why a camera-in-the-loop run could not be set up or completed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum HilError {
    /// The vision side could not be built.
    #[error(transparent)]
    Vision(#[from] VisionError),
    /// The renderer refused its settings.
    #[error("camera renderer: {0}")]
    Render(String),
    /// A simulator of the scenario carries no markers in the vision configuration.
    #[error("simulator {0} of the scenario has no marker layout in the vision configuration")]
    NoMarkers(u8),
    /// A rate, latency or exposure is not usable.
    #[error("{0}")]
    BadSetting(String),
    /// The lockstep run failed.
    #[error(transparent)]
    Run(#[from] RunError),
    /// `summary.json` could not be read or written to add the camera's figures.
    #[error("adding the camera figures to {path}: {source}")]
    SummaryFile {
        /// The summary file.
        path: std::path::PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// `summary.json` did not parse, or the camera's figures did not serialise.
    #[error("adding the camera figures to {path}: {source}")]
    SummaryJson {
        /// The summary file.
        path: std::path::PathBuf,
        /// The JSON error.
        source: serde_json::Error,
    },
}

/// How the frames are degraded; the camera itself (intrinsics, distortion, mount, exposure
/// time, markers) comes from the vision configuration.
#[derive(Clone, Debug, PartialEq)]
pub struct HilSettings {
    /// One-sigma sensor noise, grey levels.
    pub noise_sigma_grey: f64,
    /// One-sigma optical blur, px.
    pub blur_sigma_px: f64,
    /// Sub-pixel samples per pixel side.
    pub supersampling: u32,
    /// Time samples across the exposure (motion blur).
    pub exposure_samples: u32,
    /// Seed of the sensor noise, mixed with the scenario's seed.
    pub render_seed: u64,
}

impl Default for HilSettings {
    /// The benchmark's noise and blur (sigma 2 grey levels, 0.7 px), 2 x 2 anti-aliasing,
    /// and the scene frozen at mid-exposure: at station-keeping speeds (mm/s) a 4 ms
    /// exposure smears a few micrometres, and one time sample renders several times faster.
    fn default() -> Self {
        HilSettings {
            noise_sigma_grey: 2.0,
            blur_sigma_px: 0.7,
            supersampling: 2,
            exposure_samples: 1,
            render_seed: 0,
        }
    }
}

/// What the camera did over a run.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct HilStats {
    /// Frames rendered and tracked.
    pub frames: u64,
    /// Frames the tracker could not use at all (conversion or OpenCV failure).
    pub frames_failed: u64,
    /// Per simulator, in scenario order: (id, fixes queued, frames without a pose).
    pub per_simulator: Vec<(u8, u64, u64)>,
    /// Fixes dropped because their flight software did not take them.
    pub fixes_overflowed: u64,
    /// Host time spent rendering, s (not an output of the run: timing only).
    pub render_wall_s: f64,
    /// Host time spent tracking, s.
    pub track_wall_s: f64,
}

#[derive(Clone, Copy, Debug)]
struct InFlight {
    arrival_ns: u64,
    fix: PoseFix,
}

#[derive(Debug)]
struct SimulatorQueue {
    id: u8,
    queue: VecDeque<InFlight>,
    queued: u64,
    missed: u64,
}

/// The overhead camera of one lockstep run, shared by every simulator's [`CameraFeed`].
#[derive(Debug)]
pub struct HilCamera {
    lockstep: Lockstep,
    renderer: CameraRenderer,
    tracker: Tracker,
    frame_rate_hz: f64,
    latency_ns: u64,
    next_frame: u64,
    capacity: usize,
    queues: Vec<SimulatorQueue>,
    truths: Vec<(u8, BodyKinematics)>,
    views: Vec<SimulatorView>,
    stats: HilStats,
}

/// Every simulator of the world on `lockstep` with its true planar state now, in the world's
/// order, written into `out` (cleared first).
///
/// The only place this crate reads the simulated world. A world busy with another access
/// (which lockstep code between two calls cannot be) leaves `out` empty and is logged.
pub fn read_truths(lockstep: &Lockstep, out: &mut Vec<(u8, BodyKinematics)>) {
    out.clear();
    let world = match lockstep.world() {
        Ok(w) => w,
        Err(e) => {
            tracing::error!(error = %e, "camera could not read the simulated world");
            return;
        }
    };
    let plant = world.plant();
    out.extend(
        plant
            .simulator_ids()
            .filter_map(|id| Some((id, plant.truth(id)?.kinematics()))),
    );
}

/// Capture time of frame `k` on the grid, ns.
fn capture_ns(k: u64, rate_hz: f64) -> u64 {
    (k as f64 * 1e9 / rate_hz).round() as u64
}

impl HilCamera {
    /// The camera for the run on `lockstep`: renders every simulator of the world, tracks the
    /// ones `vision` lays out, and delivers each fix `latency_ms` after capture.
    pub fn new(
        lockstep: &Lockstep,
        vision: &VisionConfig,
        latency_ms: f64,
        scenario_seed: u64,
        settings: &HilSettings,
    ) -> Result<Self, HilError> {
        let mut truths = Vec::new();
        read_truths(lockstep, &mut truths);
        let ids: Vec<u8> = truths.iter().map(|&(id, _)| id).collect();
        // Track only the simulators on the floor in this run: the others would be searched
        // for in every frame and reported lost for the whole run.
        let mut tracked = vision.clone();
        tracked.simulators.retain(|s| ids.contains(&s.id));
        if let Some(&missing) = ids
            .iter()
            .find(|id| !tracked.simulators.iter().any(|s| s.id == **id))
        {
            return Err(HilError::NoMarkers(missing));
        }
        let rate = vision.camera.frame_rate_hz;
        if !(rate.is_finite() && rate > 0.0) {
            return Err(HilError::BadSetting(format!(
                "camera.frame_rate_hz {rate} is not a usable frame rate"
            )));
        }
        if !(latency_ms.is_finite() && latency_ms >= 0.0) {
            return Err(HilError::BadSetting(format!(
                "camera.latency_ms {latency_ms} is not a usable latency"
            )));
        }
        let render = RenderSettings {
            noise_sigma_grey: settings.noise_sigma_grey,
            blur_sigma_px: settings.blur_sigma_px,
            supersampling: settings.supersampling,
            exposure_samples: settings.exposure_samples,
            exposure_s: vision.camera.exposure_ms * 1e-3,
            // Distinct scenarios and render seeds give distinct, repeatable sensor noise.
            seed: scenario_seed.rotate_left(32) ^ settings.render_seed,
        };
        let renderer =
            CameraRenderer::new(&tracked, CameraModel::from_config(&tracked.camera), render)
                .map_err(|e| HilError::Render(e.to_string()))?;
        let tracker = Tracker::new(&tracked, load_geometry(&tracked)?)?;
        // Every fix in flight plus a margin of arrived ones nobody has taken yet.
        let in_flight = (latency_ms * 1e-3 * rate).ceil() as usize + 1;
        let capacity = in_flight.saturating_add(UNTAKEN_FIXES_KEPT);
        let queues = ids
            .iter()
            .map(|&id| SimulatorQueue {
                id,
                queue: VecDeque::with_capacity(capacity),
                queued: 0,
                missed: 0,
            })
            .collect();
        tracing::info!(
            frame_rate_hz = rate,
            latency_ms,
            simulators = ids.len(),
            "camera in the loop"
        );
        Ok(HilCamera {
            lockstep: lockstep.clone(),
            renderer,
            tracker,
            frame_rate_hz: rate,
            latency_ns: (latency_ms * 1e6).round() as u64,
            next_frame: 0,
            capacity,
            queues,
            truths,
            views: Vec::with_capacity(ids.len()),
            stats: HilStats::default(),
        })
    }

    /// Render and track every frame captured by `now` and not yet rendered.
    pub fn advance(&mut self, now: Timestamp) {
        loop {
            let t_ns = capture_ns(self.next_frame, self.frame_rate_hz);
            if t_ns > now.0 {
                break;
            }
            self.capture(self.next_frame, t_ns, now);
            self.next_frame += 1;
        }
    }

    /// The oldest fix for `simulator` that has arrived by `now`.
    pub fn take(&mut self, simulator: u8, now: Timestamp) -> Option<PoseFix> {
        let q = self.queues.iter_mut().find(|q| q.id == simulator)?;
        match q.queue.front() {
            Some(f) if f.arrival_ns <= now.0 => q.queue.pop_front().map(|f| f.fix),
            _ => None,
        }
    }

    /// What the camera has done so far.
    pub fn stats(&self) -> HilStats {
        let mut s = self.stats.clone();
        s.per_simulator = self
            .queues
            .iter()
            .map(|q| (q.id, q.queued, q.missed))
            .collect();
        s
    }

    fn capture(&mut self, index: u64, t_ns: u64, now: Timestamp) {
        // Carry the present truth back to the capture time (module docs).
        let back_s = now.0.saturating_sub(t_ns) as f64 * 1e-9;
        read_truths(&self.lockstep, &mut self.truths);
        self.views.clear();
        for q in &self.queues {
            if let Some((_, now_truth)) = self.truths.iter().find(|(id, _)| *id == q.id) {
                self.views
                    .push(SimulatorView::moving(q.id, &now_truth.coasted(-back_s)));
            }
        }
        let started = Instant::now();
        let frame = self.renderer.render(&self.views, &[]);
        let rendered = Instant::now();
        self.stats.render_wall_s += (rendered - started).as_secs_f64();
        self.stats.frames += 1;
        let t_s = t_ns as f64 * 1e-9;
        let report = match vision::frame::grey_mat(frame.width, frame.height, &frame.pixels)
            .and_then(|mat| self.tracker.process(&mat, index, t_s))
        {
            Ok(report) => report,
            Err(e) => {
                tracing::warn!(frame = index, error = %e, "rendered frame not tracked");
                self.stats.frames_failed += 1;
                self.tracker.missing_frame(index, t_s, MissReason::BadFrame)
            }
        };
        self.stats.track_wall_s += rendered.elapsed().as_secs_f64();
        let arrival_ns = t_ns.saturating_add(self.latency_ns);
        for fix in &report.fixes {
            let Some(q) = self.queues.iter_mut().find(|q| q.id == fix.simulator) else {
                continue;
            };
            let delivered = match fix.status {
                FixStatus::Tracked | FixStatus::Acquired => {
                    odometry(fix, t_s).and_then(|m| pose_fix(fix.simulator, &m).ok())
                }
                FixStatus::Missed(_) | FixStatus::Lost(_) => None,
            };
            let Some(pose) = delivered else {
                q.missed += 1;
                continue;
            };
            if q.queue.len() >= self.capacity {
                q.queue.pop_front();
                self.stats.fixes_overflowed += 1;
            }
            q.queue.push_back(InFlight {
                arrival_ns,
                fix: pose,
            });
            q.queued += 1;
        }
    }
}

/// One simulator's position feed from the shared rendered camera.
#[derive(Debug)]
pub struct CameraFeed {
    camera: Rc<RefCell<HilCamera>>,
    clock: SimClock,
    simulator: u8,
}

impl CameraFeed {
    /// The feed of `simulator`, reading `camera` on the run's simulated clock.
    pub fn new(camera: Rc<RefCell<HilCamera>>, clock: SimClock, simulator: u8) -> Self {
        CameraFeed {
            camera,
            clock,
            simulator,
        }
    }
}

impl PositionFeed for CameraFeed {
    fn next_fix(&mut self) -> Result<Option<PoseFix>, FeedError> {
        let now = self.clock.now();
        let mut camera = self
            .camera
            .try_borrow_mut()
            .map_err(|_| FeedError::LinkDown("camera busy with another simulator".into()))?;
        camera.advance(now);
        Ok(camera.take(self.simulator, now))
    }
}

/// What a camera-in-the-loop run produced.
#[derive(Debug)]
pub struct HilOutput {
    /// The runner's figures and files.
    pub run: RunOutput,
    /// The camera's counts and timing.
    pub camera: HilStats,
}

/// Fly `loaded` in lockstep with every simulator's fixes from the rendered camera through the
/// tracker, and write the runner's outputs (`summary.json`, `log.mcap`, plots) into `out_dir`.
pub fn run_hil(
    loaded: &LoadedScenario,
    vision: &VisionConfig,
    settings: &HilSettings,
    out_dir: &Path,
    progress: &mut dyn FnMut(f64),
) -> Result<HilOutput, HilError> {
    let mut shared: Option<Rc<RefCell<HilCamera>>> = None;
    let latency_ms = loaded.rig.camera.latency_ms;
    let seed = loaded.scenario.seed;
    let run = run_scenario_with_feeds(loaded, out_dir, progress, &mut |id, lockstep| {
        let camera = match &shared {
            Some(c) => Rc::clone(c),
            None => {
                let c = HilCamera::new(lockstep, vision, latency_ms, seed, settings)
                    .map_err(|e| e.to_string())?;
                let c = Rc::new(RefCell::new(c));
                shared = Some(Rc::clone(&c));
                c
            }
        };
        Ok(Box::new(CameraFeed::new(camera, lockstep.clock(), id)))
    })?;
    let camera = shared.map(|c| c.borrow().stats()).unwrap_or_default();
    add_camera_figures(out_dir, &camera)?;
    Ok(HilOutput { run, camera })
}

/// Add the camera's counts to the run's `summary.json` as its `camera` object
/// (docs/summary-json.md): what the tracker delivered, to set beside what each simulator's
/// flight software used (`fixes_used`).
fn add_camera_figures(out_dir: &Path, camera: &HilStats) -> Result<(), HilError> {
    let path = out_dir.join("summary.json");
    let file = |source| HilError::SummaryFile {
        path: path.clone(),
        source,
    };
    let json = |source| HilError::SummaryJson {
        path: path.clone(),
        source,
    };
    let text = std::fs::read_to_string(&path).map_err(file)?;
    let mut summary: serde_json::Value = serde_json::from_str(&text).map_err(json)?;
    let simulators: Vec<serde_json::Value> = camera
        .per_simulator
        .iter()
        .map(|(id, delivered, missed)| {
            serde_json::json!({ "id": id, "fixes_delivered": delivered, "frames_without_pose": missed })
        })
        .collect();
    if let Some(obj) = summary.as_object_mut() {
        obj.insert(
            "camera".to_string(),
            serde_json::json!({
                "frames": camera.frames,
                "frames_failed": camera.frames_failed,
                "fixes_overflowed": camera.fixes_overflowed,
                "simulators": simulators,
            }),
        );
    }
    let text = serde_json::to_string_pretty(&summary).map_err(json)?;
    std::fs::write(&path, text + "\n").map_err(file)
}
