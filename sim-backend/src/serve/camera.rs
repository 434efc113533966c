//! The overhead camera for real-time HIL: frames of the served plant, rendered by
//! `camera-sim` and streamed over a Unix socket to the real `vision run --stream` process
//! (docs/camera-stream.md).
//!
//! The serve loop asks [`CameraServer::frame_due`] at each plant step whether a frame is due
//! on the grid `k / camera.frame_rate_hz` of the vision configuration (plant time), and hands
//! the simulators' truths at that capture time to [`CameraServer::capture`] with the capture
//! time on CLOCK_MONOTONIC. `capture` never blocks: it queues the truths for a render thread
//! (at most [`RENDER_QUEUE`] waiting); a full queue drops the frame ("render behind"). The
//! render thread draws the frame with the windowed renderer (about 13.5 ms a frame in a
//! release build) and writes it to the connected client with short write timeouts, keeping
//! the stream's framing whole: a frame that comes while the previous one is still going out
//! is dropped ("client behind"); a frame with nobody connected is dropped unrendered; a
//! client that goes away is counted and the next one accepted.
//!
//! This module depends on `camera-sim` only, neither on `vision` nor on OpenCV.

use camera_sim::stream::{FrameHeader, StreamError, encode_frame};
use camera_sim::{CameraModel, CameraRenderer, RenderError, RenderSettings, SimulatorView};
use rig_api::planar::BodyKinematics;
use serde::Serialize;
use std::io::{ErrorKind, Write};
use std::net::SocketAddr;
use std::os::unix::fs::FileTypeExt;
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender, TryRecvError, TrySendError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use testbed_config::VisionConfig;

/// Frames waiting for the render thread before `capture` drops new ones.
pub const RENDER_QUEUE: usize = 2;
/// Longest a single write to the client blocks; the thread then looks for new frames.
const CLIENT_WRITE_WAIT: Duration = Duration::from_millis(2);
/// At the end, how long the last frame may take to go out before the client is closed.
const FINAL_FLUSH: Duration = Duration::from_millis(200);
/// How often an idle render thread looks for a client.
const IDLE_WAIT: Duration = Duration::from_millis(20);

/// Why the camera could not be set up.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CameraError {
    /// A simulator of the run carries no markers in the vision configuration.
    #[error("simulator {0} has no marker layout in the vision configuration")]
    NoMarkers(u8),
    /// The frame rate is not usable.
    #[error("camera.frame_rate_hz {0} is not a usable frame rate")]
    FrameRate(f64),
    /// The renderer refused its settings or the configuration.
    #[error("camera renderer: {0}")]
    Render(#[from] RenderError),
    /// The frame is too large for the stream.
    #[error("frame stream: {0}")]
    Stream(#[from] StreamError),
    /// The socket could not be bound, or the render thread not started.
    #[error("{what}: {source}")]
    Io {
        /// What was being done.
        what: String,
        /// The error.
        source: std::io::Error,
    },
    /// The vision configuration did not serialise.
    #[error("writing the vision configuration: {0}")]
    Toml(#[from] toml::ser::Error),
}

fn io(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> CameraError {
    let what = what.into();
    move |source| CameraError::Io { what, source }
}

/// How frames are degraded; the camera itself comes from the vision configuration.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraSettings {
    /// One-sigma sensor noise, grey levels.
    pub noise_sigma_grey: f64,
    /// One-sigma optical blur, px.
    pub blur_sigma_px: f64,
    /// Sub-pixel samples per pixel side.
    pub supersampling: u32,
    /// Time samples across the exposure (motion blur).
    pub exposure_samples: u32,
    /// Seed of the sensor noise.
    pub seed: u64,
}

impl Default for CameraSettings {
    /// As camera-in-the-loop lockstep (`camera_hil::HilSettings`): noise sigma 2 grey
    /// levels, blur 0.7 px, 2 x 2 anti-aliasing, the scene frozen at mid-exposure.
    fn default() -> Self {
        CameraSettings {
            noise_sigma_grey: 2.0,
            blur_sigma_px: 0.7,
            supersampling: 2,
            exposure_samples: 1,
            seed: 0,
        }
    }
}

/// What the camera did over a run: the `camera` object a serve summary can carry.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct CameraFigures {
    /// Frame rate of the grid, Hz.
    pub frame_rate_hz: f64,
    /// Frames handed to [`CameraServer::capture`].
    pub frames_captured: u64,
    /// Grid points passed over by [`CameraServer::frame_due`] (the loop woke too late).
    pub frames_skipped: u64,
    /// Frames rendered.
    pub frames_rendered: u64,
    /// Frames written whole to a client.
    pub frames_sent: u64,
    /// Dropped by `capture`: the render queue was full.
    pub dropped_render_behind: u64,
    /// Dropped by the render thread: the previous frame was still going out.
    pub dropped_client_behind: u64,
    /// Dropped unrendered: no client connected.
    pub dropped_no_client: u64,
    /// Clients that went away (a write failed), each mid-frame or between frames.
    pub client_errors: u64,
    /// Clients accepted.
    pub clients_accepted: u64,
    /// A client was connected at the end.
    pub client_connected: bool,
    /// Host time per rendered frame, mean, ms.
    pub render_ms_mean: f64,
    /// Host time per rendered frame, largest, ms.
    pub render_ms_max: f64,
}

/// One frame for the render thread.
#[derive(Debug)]
struct Job {
    index: u64,
    capture_ns: u64,
    truths: Vec<(u8, BodyKinematics)>,
}

/// The render thread's counts.
#[derive(Debug, Default)]
struct RenderCounts {
    rendered: u64,
    sent: u64,
    client_behind: u64,
    no_client: u64,
    client_errors: u64,
    accepted: u64,
    connected: bool,
    render_s_sum: f64,
    render_s_max: f64,
}

/// The camera of a real-time serve: the frame grid, the render thread and the socket.
#[derive(Debug)]
pub struct CameraServer {
    socket_path: PathBuf,
    frame_rate_hz: f64,
    next_frame: u64,
    captured: u64,
    skipped: u64,
    render_behind: u64,
    jobs: Option<SyncSender<Job>>,
    thread: Option<JoinHandle<RenderCounts>>,
    connected: Arc<AtomicBool>,
}

/// Capture time of frame `index` on the grid, ns of plant time.
pub fn capture_plant_ns(index: u64, frame_rate_hz: f64) -> u64 {
    (index as f64 * 1e9 / frame_rate_hz).round() as u64
}

/// The CLOCK_MONOTONIC reading, ns, of `instant` (on Linux `Instant` is CLOCK_MONOTONIC, so
/// this is exact to the few ns between two clock reads): the stream's clock for a serve
/// whose epoch is an `Instant`.
pub fn monotonic_ns_at(instant: Instant) -> u64 {
    let now_ns = camera_sim::stream::monotonic_now_ns();
    let now = Instant::now();
    if now >= instant {
        now_ns.saturating_sub(u64::try_from((now - instant).as_nanos()).unwrap_or(u64::MAX))
    } else {
        now_ns.saturating_add(u64::try_from((instant - now).as_nanos()).unwrap_or(u64::MAX))
    }
}

impl CameraServer {
    /// Listen on `socket_path` (a stale socket there is replaced) and build the renderer for
    /// the camera and markers of `vision`, drawing the simulators `simulators` (each must
    /// have markers in `vision`).
    pub fn bind(
        socket_path: &Path,
        vision: &VisionConfig,
        simulators: &[u8],
        settings: &CameraSettings,
    ) -> Result<CameraServer, CameraError> {
        let rate = vision.camera.frame_rate_hz;
        if !(rate.is_finite() && rate > 0.0) {
            return Err(CameraError::FrameRate(rate));
        }
        let mut drawn = vision.clone();
        drawn.simulators.retain(|s| simulators.contains(&s.id));
        if let Some(&missing) = simulators
            .iter()
            .find(|id| !drawn.simulators.iter().any(|s| s.id == **id))
        {
            return Err(CameraError::NoMarkers(missing));
        }
        let render = RenderSettings {
            noise_sigma_grey: settings.noise_sigma_grey,
            blur_sigma_px: settings.blur_sigma_px,
            supersampling: settings.supersampling,
            exposure_samples: settings.exposure_samples,
            exposure_s: vision.camera.exposure_ms * 1e-3,
            seed: settings.seed,
        };
        let renderer =
            CameraRenderer::new(&drawn, CameraModel::from_config(&drawn.camera), render)?;
        // Refuse a camera the stream cannot carry now rather than at the first frame.
        camera_sim::stream::encode_header(&FrameHeader {
            index: 0,
            capture_ns: 0,
            width: drawn.camera.width_px,
            height: drawn.camera.height_px,
        })?;
        let shown = socket_path.display().to_string();
        // Only a leftover socket is removed; any other file there makes bind fail.
        if std::fs::symlink_metadata(socket_path).is_ok_and(|m| m.file_type().is_socket()) {
            std::fs::remove_file(socket_path).map_err(io(format!("removing {shown}")))?;
        }
        let listener = UnixListener::bind(socket_path).map_err(io(format!("binding {shown}")))?;
        listener
            .set_nonblocking(true)
            .map_err(io(format!("setting up {shown}")))?;
        let (jobs, rx) = mpsc::sync_channel(RENDER_QUEUE);
        let connected = Arc::new(AtomicBool::new(false));
        let thread_connected = connected.clone();
        let thread = std::thread::Builder::new()
            .name("camera-render".into())
            .spawn(move || RenderThread::new(renderer, listener, thread_connected).run(&rx))
            .map_err(io("starting the camera's render thread"))?;
        tracing::info!(socket = %shown, frame_rate_hz = rate, "camera stream listening");
        Ok(CameraServer {
            socket_path: socket_path.to_path_buf(),
            frame_rate_hz: rate,
            next_frame: 0,
            captured: 0,
            skipped: 0,
            render_behind: 0,
            jobs: Some(jobs),
            thread: Some(thread),
            connected,
        })
    }

    /// A client is connected now (as the render thread last saw it; it looks for one every
    /// 20 ms while idle).
    pub fn client_connected(&self) -> bool {
        self.connected.load(Ordering::Relaxed)
    }

    /// The frame grid's rate, Hz.
    pub fn frame_rate_hz(&self) -> f64 {
        self.frame_rate_hz
    }

    /// The socket's path.
    pub fn socket_path(&self) -> &Path {
        &self.socket_path
    }

    /// The newest frame due by `plant_ns` and not yet returned: `(index, capture plant ns)`
    /// on the grid `index / frame_rate_hz`, or `None`. Grid points passed over (a late wake)
    /// are skipped and counted: a camera does not capture the past.
    pub fn frame_due(&mut self, plant_ns: u64) -> Option<(u64, u64)> {
        let rate = self.frame_rate_hz;
        if capture_plant_ns(self.next_frame, rate) > plant_ns {
            return None;
        }
        let mut k = ((plant_ns as f64 * rate / 1e9).floor() as u64).max(self.next_frame);
        // The grid's rounding can put the estimate one point off either way.
        while capture_plant_ns(k + 1, rate) <= plant_ns {
            k += 1;
        }
        while k > self.next_frame && capture_plant_ns(k, rate) > plant_ns {
            k -= 1;
        }
        self.skipped += k - self.next_frame;
        self.next_frame = k + 1;
        Some((k, capture_plant_ns(k, rate)))
    }

    /// Hand frame `index`, captured at `capture_monotonic_ns` (CLOCK_MONOTONIC, the stream's
    /// clock), to the render thread with each simulator's truth at the capture time (carry a
    /// later truth back with [`BodyKinematics::coasted`]). Never blocks: with the render
    /// queue full the frame is dropped and counted.
    pub fn capture(
        &mut self,
        index: u64,
        capture_monotonic_ns: u64,
        truths: &[(u8, BodyKinematics)],
    ) {
        self.captured += 1;
        let Some(jobs) = &self.jobs else {
            return;
        };
        let job = Job {
            index,
            capture_ns: capture_monotonic_ns,
            truths: truths.to_vec(),
        };
        match jobs.try_send(job) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => self.render_behind += 1,
            Err(TrySendError::Disconnected(_)) => {
                tracing::error!("the camera's render thread is gone");
                self.render_behind += 1;
                self.jobs = None;
            }
        }
    }

    /// Stop: render and send what is queued, close the client and the socket, and report.
    pub fn finish(mut self) -> CameraFigures {
        self.jobs = None;
        let counts = match self.thread.take().map(JoinHandle::join) {
            Some(Ok(c)) => c,
            Some(Err(_)) => {
                tracing::error!("the camera's render thread panicked");
                RenderCounts::default()
            }
            None => RenderCounts::default(),
        };
        if let Err(e) = std::fs::remove_file(&self.socket_path) {
            tracing::debug!(error = %e, "camera socket not removed");
        }
        CameraFigures {
            frame_rate_hz: self.frame_rate_hz,
            frames_captured: self.captured,
            frames_skipped: self.skipped,
            frames_rendered: counts.rendered,
            frames_sent: counts.sent,
            dropped_render_behind: self.render_behind,
            dropped_client_behind: counts.client_behind,
            dropped_no_client: counts.no_client,
            client_errors: counts.client_errors,
            clients_accepted: counts.accepted,
            client_connected: counts.connected,
            render_ms_mean: if counts.rendered > 0 {
                counts.render_s_sum * 1e3 / counts.rendered as f64
            } else {
                0.0
            },
            render_ms_max: counts.render_s_max * 1e3,
        }
    }
}

impl Drop for CameraServer {
    fn drop(&mut self) {
        self.jobs = None;
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
            let _ = std::fs::remove_file(&self.socket_path);
        }
    }
}

/// The render thread: renders each job and writes it to the client.
struct RenderThread {
    renderer: CameraRenderer,
    listener: UnixListener,
    client: Option<UnixStream>,
    /// The frame going out, and how much of it has.
    out: Vec<u8>,
    written: usize,
    views: Vec<SimulatorView>,
    counts: RenderCounts,
    connected: Arc<AtomicBool>,
}

impl RenderThread {
    fn new(renderer: CameraRenderer, listener: UnixListener, connected: Arc<AtomicBool>) -> Self {
        RenderThread {
            renderer,
            listener,
            client: None,
            out: Vec::new(),
            written: 0,
            views: Vec::new(),
            counts: RenderCounts::default(),
            connected,
        }
    }

    fn set_client(&mut self, client: Option<UnixStream>) {
        self.connected.store(client.is_some(), Ordering::Relaxed);
        self.client = client;
    }

    fn sending(&self) -> bool {
        self.written < self.out.len()
    }

    fn run(mut self, jobs: &Receiver<Job>) -> RenderCounts {
        loop {
            let job = if self.sending() {
                self.write_some();
                match jobs.try_recv() {
                    Ok(job) => job,
                    Err(TryRecvError::Empty) => continue,
                    Err(TryRecvError::Disconnected) => break,
                }
            } else {
                match jobs.recv_timeout(IDLE_WAIT) {
                    Ok(job) => job,
                    Err(RecvTimeoutError::Timeout) => {
                        self.accept();
                        continue;
                    }
                    Err(RecvTimeoutError::Disconnected) => break,
                }
            };
            self.take(job);
        }
        let until = Instant::now() + FINAL_FLUSH;
        while self.sending() && Instant::now() < until {
            self.write_some();
        }
        self.counts.connected = self.client.is_some();
        self.counts
    }

    fn accept(&mut self) {
        if self.client.is_some() {
            return;
        }
        match self.listener.accept() {
            Ok((stream, _)) => {
                // Blocking writes with a short timeout: partial writes keep the framing, and
                // the thread is never held long by a slow reader.
                if let Err(e) = stream
                    .set_nonblocking(false)
                    .and_then(|()| stream.set_write_timeout(Some(CLIENT_WRITE_WAIT)))
                {
                    tracing::warn!(error = %e, "camera client refused");
                    return;
                }
                tracing::info!("camera client connected");
                self.counts.accepted += 1;
                self.set_client(Some(stream));
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock => {}
            Err(e) => tracing::warn!(error = %e, "camera socket accept failed"),
        }
    }

    fn take(&mut self, job: Job) {
        self.accept();
        if self.client.is_none() {
            self.counts.no_client += 1;
            return;
        }
        if self.sending() {
            self.counts.client_behind += 1;
            return;
        }
        self.views.clear();
        self.views.extend(
            job.truths
                .iter()
                .map(|(id, b)| SimulatorView::moving(*id, b)),
        );
        let started = Instant::now();
        let frame = self.renderer.render(&self.views, &[]);
        let render_s = started.elapsed().as_secs_f64();
        self.counts.rendered += 1;
        self.counts.render_s_sum += render_s;
        self.counts.render_s_max = self.counts.render_s_max.max(render_s);
        let header = FrameHeader {
            index: job.index,
            capture_ns: job.capture_ns,
            width: frame.width,
            height: frame.height,
        };
        self.out.clear();
        self.written = 0;
        if let Err(e) = encode_frame(&header, &frame.pixels, &mut self.out) {
            // The size was checked at bind: only a renderer bug gets here.
            tracing::error!(error = %e, "rendered frame not encoded");
            self.out.clear();
            return;
        }
        self.write_some();
    }

    /// One write of what is left of the frame (at most `CLIENT_WRITE_WAIT`).
    fn write_some(&mut self) {
        let Some(client) = &mut self.client else {
            self.out.clear();
            self.written = 0;
            return;
        };
        match client.write(&self.out[self.written..]) {
            Ok(n) => {
                self.written += n;
                if !self.sending() {
                    self.counts.sent += 1;
                }
            }
            Err(e)
                if matches!(
                    e.kind(),
                    ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
                ) => {}
            Err(e) => {
                tracing::warn!(error = %e, "camera client gone");
                self.counts.client_errors += 1;
                self.set_client(None);
                self.out.clear();
                self.written = 0;
            }
        }
    }
}

/// Write the vision configuration of a run to `dir/vision.toml` and return its path: a copy
/// of `vision` with only the simulators of `targets`, each simulator's `udp_target` set to
/// its address there, and calibration files made absolute so they load from `dir`.
pub fn write_vision_config(
    dir: &Path,
    vision: &VisionConfig,
    targets: &[(u8, SocketAddr)],
) -> Result<PathBuf, CameraError> {
    let mut run = vision.clone();
    run.simulators
        .retain(|s| targets.iter().any(|(id, _)| *id == s.id));
    for (id, addr) in targets {
        let Some(sim) = run.simulators.iter_mut().find(|s| s.id == *id) else {
            return Err(CameraError::NoMarkers(*id));
        };
        sim.udp_target = addr.to_string();
    }
    let cam = &mut run.camera;
    for file in [&mut cam.intrinsics_file, &mut cam.floor_registration_file]
        .into_iter()
        .flatten()
    {
        *file = std::path::absolute(&*file).map_err(io(format!("resolving {}", file.display())))?;
    }
    let text = toml::to_string(&run)?;
    let path = dir.join("vision.toml");
    std::fs::write(&path, text).map_err(io(format!("writing {}", path.display())))?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_are_due_on_the_grid_and_late_ones_are_skipped() {
        let vision_rate = 30.0;
        let mut grid = CameraServer {
            socket_path: PathBuf::new(),
            frame_rate_hz: vision_rate,
            next_frame: 0,
            captured: 0,
            skipped: 0,
            render_behind: 0,
            jobs: None,
            thread: None,
            connected: Arc::new(AtomicBool::new(false)),
        };
        assert_eq!(grid.frame_due(0), Some((0, 0)));
        assert_eq!(grid.frame_due(0), None);
        assert_eq!(grid.frame_due(33_000_000), None);
        assert_eq!(grid.frame_due(33_333_333), Some((1, 33_333_333)));
        assert_eq!(grid.frame_due(34_000_000), None);
        // Woken at 170 ms: frames 2..=4 passed over, 5 (166.7 ms) is the newest.
        assert_eq!(grid.frame_due(170_000_000), Some((5, 166_666_667)));
        assert_eq!(grid.skipped, 3);
        let mut steps = 0;
        for ms in 171..=1000u64 {
            if grid.frame_due(ms * 1_000_000).is_some() {
                steps += 1;
            }
        }
        assert_eq!(steps, 25, "frames 6..=30 in (170, 1000] ms");
        assert_eq!(grid.skipped, 3);
    }

    #[test]
    fn the_run_vision_config_loads_with_the_given_targets_only() {
        let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/vision.toml");
        let (vision, _) = testbed_config::load_vision(&shipped).expect("shipped vision.toml");
        let dir = tempfile::tempdir().expect("temp dir");
        let to: SocketAddr = "127.0.0.1:40001".parse().expect("address");
        let path = write_vision_config(dir.path(), &vision, &[(2, to)]).expect("written");
        let (run, _) = testbed_config::load_vision(&path).expect("the written file loads");
        assert_eq!(run.simulators.len(), 1);
        assert_eq!(run.simulators[0].id, 2);
        assert_eq!(run.simulators[0].udp_target, "127.0.0.1:40001");
        assert_eq!(run.camera, vision.camera);
        assert_eq!(run.tracking, vision.tracking);
        assert!(matches!(
            write_vision_config(dir.path(), &vision, &[(99, to)]),
            Err(CameraError::NoMarkers(99))
        ));
    }

    #[test]
    fn the_monotonic_reading_of_an_instant_is_the_clock() {
        let before = camera_sim::stream::monotonic_now_ns();
        let at = monotonic_ns_at(Instant::now());
        let after = camera_sim::stream::monotonic_now_ns();
        assert!(
            before <= at + 1_000 && at <= after + 1_000,
            "{before} {at} {after}"
        );
        let earlier = Instant::now() - Duration::from_millis(5);
        let back = before.saturating_sub(monotonic_ns_at(earlier));
        assert!((4_900_000..6_000_000).contains(&back), "{back}");
    }
}
