//! Frame-to-frame tracking: search near each simulator's prediction, fall back to the full
//! frame when one is lost, check every candidate pose, and filter the accepted ones.
//!
//! A pose is only reported when at least `min_markers` of the simulator's own markers are
//! seen once each, clear of the image edge, and their corners fit the configured layout to
//! within `max_fit_residual_m`; while tracking it must also lie within `max_innovation_m` of
//! the prediction. Anything else is a miss with a reason, and enough misses in a row make
//! the simulator lost until a full-frame search finds it again.

use crate::detect::{Detection, DetectorSettings, MarkerDetector};
use crate::error::VisionError;
use crate::geometry::CameraGeometry;
use crate::kalman::{ConstantVelocityFilter, FilterState};
use crate::pose::{PoseFit, fit_planar};
use opencv::core::{CV_8UC1, Mat, Rect};
use opencv::prelude::*;
use std::fmt;
use testbed_config::vision::{TAG36H11_CELLS, VisionConfig};

/// Why a simulator has no pose in a frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MissReason {
    /// No frame arrived (camera gap, unreadable file).
    NoFrame,
    /// The frame was empty, the wrong size or the wrong pixel format.
    BadFrame,
    /// Fewer of its markers were seen than a pose needs.
    TooFewMarkers {
        /// How many were usable.
        seen: u32,
    },
    /// One of its marker ids was seen more than once.
    DuplicateId {
        /// The id.
        id: u32,
    },
    /// The corners do not match the marker layout.
    LayoutMismatch {
        /// RMS misfit, m.
        residual_m: f64,
    },
    /// The pose jumped further from the prediction than a simulator can move.
    Jump {
        /// Distance from the prediction, m.
        distance_m: f64,
    },
}

impl fmt::Display for MissReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            MissReason::NoFrame => write!(f, "no frame"),
            MissReason::BadFrame => write!(f, "unusable frame"),
            MissReason::TooFewMarkers { seen } => write!(f, "only {seen} usable marker(s) seen"),
            MissReason::DuplicateId { id } => write!(f, "marker {id} seen more than once"),
            MissReason::LayoutMismatch { residual_m } => {
                write!(f, "corners miss the layout by {:.1} mm", residual_m * 1e3)
            }
            MissReason::Jump { distance_m } => {
                write!(f, "pose {:.0} mm from the prediction", distance_m * 1e3)
            }
        }
    }
}

/// A simulator's state after one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FixStatus {
    /// Tracked: a checked pose, folded into the running filter.
    Tracked,
    /// Found again by a full-frame search; the filter restarted from this pose.
    Acquired,
    /// No pose this frame, not yet lost.
    Missed(MissReason),
    /// Lost: no pose until re-acquired.
    Lost(MissReason),
}

impl FixStatus {
    /// Short name for logs and CSV.
    pub fn name(&self) -> &'static str {
        match self {
            FixStatus::Tracked => "tracked",
            FixStatus::Acquired => "acquired",
            FixStatus::Missed(_) => "missed",
            FixStatus::Lost(_) => "lost",
        }
    }
}

/// One simulator's result for one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SimulatorFix {
    /// Simulator id.
    pub simulator: u8,
    /// What happened.
    pub status: FixStatus,
    /// This frame's measured pose (only when tracked or acquired).
    pub measured: Option<PoseFit>,
    /// The filtered estimate at this frame's capture time (only when tracked or acquired).
    pub filtered: Option<FilterState>,
    /// Markers that made the pose.
    pub markers_used: u32,
}

/// Everything one frame gave.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FrameReport {
    /// Frame number from the source.
    pub frame_index: u64,
    /// Mid-exposure capture time, s.
    pub capture_time_s: f64,
    /// One entry per configured simulator, in config order.
    pub fixes: Vec<SimulatorFix>,
    /// Whether this frame needed a full-frame search.
    pub full_frame_search: bool,
    /// Detections of ids neither on a simulator nor on the floor.
    pub unknown_ids: u32,
}

#[derive(Clone, Debug)]
struct SimulatorLayout {
    id: u8,
    height_m: f64,
    /// (marker id, body-frame corners).
    markers: Vec<(u32, [[f64; 2]; 4])>,
}

#[derive(Clone, Debug)]
struct Track {
    filter: Option<ConstantVelocityFilter>,
    misses: u32,
    lost: bool,
}

/// The tracker for all simulators of one camera.
#[derive(Debug)]
pub struct Tracker {
    geometry: CameraGeometry,
    detector: MarkerDetector,
    layouts: Vec<SimulatorLayout>,
    /// Surveyed floor markers: known, but on no simulator.
    floor_ids: Vec<u32>,
    tracks: Vec<Track>,
    min_markers: u32,
    max_residual_m: f64,
    max_innovation_m: f64,
    lost_after: u32,
    search_margin_px: f64,
    edge_margin_px: f64,
    corner_sigma_px: f64,
    frame_period_s: f64,
    accel_noise: f64,
    angular_noise: f64,
    full_frame_only: bool,
    detections: Vec<Detection>,
    pairs: Vec<([f64; 2], [f64; 2])>,
    report: FrameReport,
}

impl Tracker {
    /// A tracker for the simulators of `config`, seen by `geometry`.
    pub fn new(config: &VisionConfig, geometry: CameraGeometry) -> Result<Self, VisionError> {
        let layouts: Vec<SimulatorLayout> = config
            .simulators
            .iter()
            .map(|s| SimulatorLayout {
                id: s.id,
                height_m: s.marker_height_m,
                markers: s.markers.iter().map(|m| (m.id, m.corners_m())).collect(),
            })
            .collect();
        // The refinement window follows the smallest marker cell as imaged (section 4.6 note:
        // large windows snap corners to neighbouring cell edges).
        let t = &config.tracking;
        let smallest_cell_px = config
            .simulators
            .iter()
            .flat_map(|s| {
                let mpp = geometry.metres_per_pixel(s.marker_height_m);
                s.markers
                    .iter()
                    .map(move |m| m.size_m / mpp / f64::from(TAG36H11_CELLS))
            })
            .fold(f64::INFINITY, f64::min);
        let half_window = (t.subpix_window_cells * smallest_cell_px).round() as i32;
        let detector = MarkerDetector::new(DetectorSettings {
            subpix_half_window_px: half_window.max(t.subpix_window_min_px as i32),
        })?;
        let tracks = layouts
            .iter()
            .map(|_| Track {
                filter: None,
                misses: 0,
                lost: true,
            })
            .collect();
        Ok(Tracker {
            geometry,
            detector,
            tracks,
            floor_ids: config.floor_markers.iter().map(|m| m.id).collect(),
            min_markers: t.min_markers,
            max_residual_m: t.max_fit_residual_m,
            max_innovation_m: t.max_innovation_m,
            lost_after: t.lost_after_frames,
            search_margin_px: f64::from(t.search_margin_px),
            edge_margin_px: t.edge_margin_px,
            corner_sigma_px: t.corner_sigma_px,
            frame_period_s: 1.0 / config.camera.frame_rate_hz,
            accel_noise: config.filter.accel_noise_m_s2,
            angular_noise: config.filter.angular_accel_noise_rad_s2,
            full_frame_only: false,
            detections: Vec::with_capacity(64),
            pairs: Vec::with_capacity(64),
            report: FrameReport {
                fixes: Vec::with_capacity(layouts.len()),
                ..FrameReport::default()
            },
            layouts,
        })
    }

    /// Search the full frame every time (the benchmark's baseline).
    pub fn set_full_frame_only(&mut self, on: bool) {
        self.full_frame_only = on;
    }

    /// The camera in use.
    pub fn geometry(&self) -> &CameraGeometry {
        &self.geometry
    }

    /// Forget every track (all simulators lost, re-acquired from the next frame).
    pub fn reset(&mut self) {
        for t in &mut self.tracks {
            *t = Track {
                filter: None,
                misses: 0,
                lost: true,
            };
        }
    }

    /// Record that a frame was expected but none (or an unreadable one) arrived.
    pub fn missing_frame(
        &mut self,
        frame_index: u64,
        capture_time_s: f64,
        reason: MissReason,
    ) -> &FrameReport {
        tracing::warn!(frame_index, %reason, "frame not processed");
        self.begin(frame_index, capture_time_s);
        for k in 0..self.layouts.len() {
            self.miss(k, reason);
        }
        &self.report
    }

    /// Process one frame (8-bit grey, configured size) captured at `capture_time_s`
    /// (mid-exposure).
    pub fn process(
        &mut self,
        image: &Mat,
        frame_index: u64,
        capture_time_s: f64,
    ) -> Result<&FrameReport, VisionError> {
        let [w, h] = self.geometry.size_px;
        let usable = !image.empty()
            && image.typ() == CV_8UC1
            && i64::from(image.cols()) == i64::from(w)
            && i64::from(image.rows()) == i64::from(h)
            && capture_time_s.is_finite();
        if !usable {
            tracing::warn!(
                frame_index,
                cols = image.cols(),
                rows = image.rows(),
                typ = image.typ(),
                "unusable frame: expected {w} x {h} 8-bit grey"
            );
            return Ok(self.missing_frame(frame_index, capture_time_s, MissReason::BadFrame));
        }
        self.begin(frame_index, capture_time_s);
        self.expire_stale_tracks(capture_time_s);

        self.detections.clear();
        let mut need_full = self.full_frame_only || self.tracks.iter().any(|t| t.lost);
        if !need_full {
            for k in 0..self.layouts.len() {
                match self.search_region(k, capture_time_s) {
                    Some(r) => {
                        self.detector.detect(image, Some(r), &mut self.detections)?;
                    }
                    None => need_full = true,
                }
            }
            if !need_full {
                need_full = (0..self.layouts.len())
                    .any(|k| self.own_detections(k) < self.min_markers as usize);
            }
        }
        if need_full {
            self.detections.clear();
            self.detector.detect(image, None, &mut self.detections)?;
            self.report.full_frame_search = true;
        }
        self.clean_detections();

        for k in 0..self.layouts.len() {
            self.evaluate(k, capture_time_s);
        }
        Ok(&self.report)
    }

    fn begin(&mut self, frame_index: u64, capture_time_s: f64) {
        self.report.frame_index = frame_index;
        self.report.capture_time_s = capture_time_s;
        self.report.fixes.clear();
        self.report.full_frame_search = false;
        self.report.unknown_ids = 0;
    }

    /// A track not updated for longer than the loss limit is dropped: the simulator may have
    /// been moved meanwhile, so the old prediction must not steer the search or the gate.
    fn expire_stale_tracks(&mut self, now_s: f64) {
        let limit = f64::from(self.lost_after) * self.frame_period_s;
        for (k, t) in self.tracks.iter_mut().enumerate() {
            if let Some(f) = &t.filter
                && now_s - f.time_s() > limit + 0.5 * self.frame_period_s
            {
                tracing::warn!(
                    simulator = self.layouts[k].id,
                    gap_s = now_s - f.time_s(),
                    "track is stale, searching the full frame"
                );
                t.filter = None;
                t.lost = true;
            }
        }
    }

    /// The pixel box around simulator `k`'s predicted markers, or `None` if it must be found
    /// in the full frame.
    fn search_region(&self, k: usize, now_s: f64) -> Option<Rect> {
        let filter = self.tracks[k].filter.as_ref()?;
        let layout = &self.layouts[k];
        let p = filter.predicted(now_s);
        let (s, c) = p.heading_rad.sin_cos();
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        for (_, corners) in &layout.markers {
            for b in corners {
                let f = [
                    p.x_m + c * b[0] - s * b[1],
                    p.y_m + s * b[0] + c * b[1],
                    layout.height_m,
                ];
                let px = self.geometry.project(f)?;
                for i in 0..2 {
                    lo[i] = lo[i].min(px[i]);
                    hi[i] = hi[i].max(px[i]);
                }
            }
        }
        let [w, h] = self.geometry.size_px.map(f64::from);
        let m = self.search_margin_px;
        let x0 = (lo[0] - m).floor().max(0.0);
        let y0 = (lo[1] - m).floor().max(0.0);
        let x1 = (hi[0] + m).ceil().min(w);
        let y1 = (hi[1] + m).ceil().min(h);
        if x1 - x0 < 16.0 || y1 - y0 < 16.0 {
            return None;
        }
        Some(Rect::new(
            x0 as i32,
            y0 as i32,
            (x1 - x0) as i32,
            (y1 - y0) as i32,
        ))
    }

    fn own_detections(&self, k: usize) -> usize {
        let layout = &self.layouts[k];
        self.detections
            .iter()
            .filter(|d| layout.markers.iter().any(|(id, _)| *id == d.id))
            .count()
    }

    /// Drop detections too near the image edge, merge the same marker found in two
    /// overlapping regions, and count ids that belong to no simulator.
    fn clean_detections(&mut self) {
        let [w, h] = self.geometry.size_px.map(f64::from);
        let e = self.edge_margin_px;
        self.detections.retain(|d| {
            d.corners_px
                .iter()
                .all(|p| p[0] >= e && p[1] >= e && p[0] <= w - 1.0 - e && p[1] <= h - 1.0 - e)
        });
        // The same marker from two overlapping search regions: keep one.
        let mut i = 0;
        while i < self.detections.len() {
            let a = self.detections[i];
            let twin = self.detections[..i].iter().any(|b| {
                let (ca, cb) = (a.centre_px(), b.centre_px());
                b.id == a.id && (ca[0] - cb[0]).hypot(ca[1] - cb[1]) < 1.0
            });
            if twin {
                self.detections.remove(i);
            } else {
                i += 1;
            }
        }
        let layouts = &self.layouts;
        let floor_ids = &self.floor_ids;
        let unknown = self
            .detections
            .iter()
            .filter(|d| {
                !floor_ids.contains(&d.id)
                    && !layouts
                        .iter()
                        .any(|l| l.markers.iter().any(|(id, _)| *id == d.id))
            })
            .count();
        if unknown > 0 {
            tracing::debug!(unknown, "ignoring markers that are on no simulator");
        }
        self.report.unknown_ids = unknown as u32;
    }

    fn evaluate(&mut self, k: usize, now_s: f64) {
        let layout = &self.layouts[k];
        self.pairs.clear();
        let mut seen = 0u32;
        for (id, body) in &layout.markers {
            let mut found = self.detections.iter().filter(|d| d.id == *id);
            let Some(d) = found.next() else {
                continue;
            };
            if found.next().is_some() {
                let id = *id;
                return self.miss(k, MissReason::DuplicateId { id });
            }
            let mut floor = [[0.0; 2]; 4];
            let mut mapped = true;
            for (f, px) in floor.iter_mut().zip(&d.corners_px) {
                match self.geometry.pixel_to_plane(*px, layout.height_m) {
                    Some(p) => *f = p,
                    None => mapped = false,
                }
            }
            if !mapped {
                continue;
            }
            seen += 1;
            self.pairs.extend(body.iter().copied().zip(floor));
        }
        if seen < self.min_markers {
            return self.miss(k, MissReason::TooFewMarkers { seen });
        }
        let sigma_m = self.corner_sigma_px * self.geometry.metres_per_pixel(layout.height_m);
        let Some(fit) = fit_planar(&self.pairs, sigma_m) else {
            return self.miss(k, MissReason::TooFewMarkers { seen });
        };
        if fit.residual_m > self.max_residual_m {
            let residual_m = fit.residual_m;
            return self.miss(k, MissReason::LayoutMismatch { residual_m });
        }
        let track = &mut self.tracks[k];
        let status = match &mut track.filter {
            Some(filter) if !track.lost => {
                let p = filter.predicted(now_s);
                let distance_m = (fit.pose.x_m - p.x_m).hypot(fit.pose.y_m - p.y_m);
                if distance_m > self.max_innovation_m {
                    // Something is wrong (a swapped plate, a bump): trust neither the old
                    // track nor this pose, and start again from a clean search.
                    track.filter = None;
                    return self.miss(k, MissReason::Jump { distance_m });
                }
                filter.update(&fit, now_s);
                FixStatus::Tracked
            }
            _ => {
                tracing::info!(
                    simulator = layout.id,
                    x_m = fit.pose.x_m,
                    y_m = fit.pose.y_m,
                    "simulator acquired"
                );
                track.filter = Some(ConstantVelocityFilter::start(
                    &fit,
                    now_s,
                    self.accel_noise,
                    self.angular_noise,
                ));
                FixStatus::Acquired
            }
        };
        track.lost = false;
        track.misses = 0;
        let filtered = track.filter.as_ref().map(ConstantVelocityFilter::state);
        self.report.fixes.push(SimulatorFix {
            simulator: layout.id,
            status,
            measured: Some(fit),
            filtered,
            markers_used: seen,
        });
    }

    fn miss(&mut self, k: usize, reason: MissReason) {
        let id = self.layouts[k].id;
        let track = &mut self.tracks[k];
        track.misses = track.misses.saturating_add(1);
        let status = if track.lost || track.misses >= self.lost_after || track.filter.is_none() {
            if !track.lost {
                tracing::warn!(simulator = id, %reason, "simulator lost");
            }
            track.lost = true;
            track.filter = None;
            FixStatus::Lost(reason)
        } else {
            tracing::debug!(simulator = id, %reason, "no pose this frame");
            FixStatus::Missed(reason)
        };
        self.report.fixes.push(SimulatorFix {
            simulator: id,
            status,
            measured: None,
            filtered: None,
            markers_used: 0,
        });
    }
}
