//! Position determination: camera, marker layout and tracking settings.
//!
//! One file, `configs/vision.toml`, describes the overhead camera (intrinsics, lens
//! distortion, exposure and its nominal mount), the AprilTag 36h11 markers on each simulator
//! and on the floor, the tracker's limits and where each simulator's fixes are sent.

use crate::error::ConfigError;
use crate::load::SourceFile;
use crate::validate::Checker;
use serde::{Deserialize, Serialize};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// Cells across an AprilTag 36h11 marker as OpenCV's ArUco module sees it: a one-cell black
/// border around 6 x 6 data cells.
pub const TAG36H11_CELLS: u32 = 8;

/// Everything the position-determination service and the camera renderer need.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VisionConfig {
    /// The overhead camera.
    pub camera: Camera,
    /// Each simulator's markers and fix destination.
    pub simulators: Vec<VisionSimulator>,
    /// Surveyed markers on the floor, for floor registration.
    pub floor_markers: Vec<Marker>,
    /// Detection and tracking limits.
    pub tracking: Tracking,
    /// The constant-velocity filter per simulator.
    pub filter: Filter,
}

/// The overhead camera: sensor, lens and nominal mount.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Camera {
    /// Image width, px.
    pub width_px: u32,
    /// Image height, px.
    pub height_px: u32,
    /// Focal length along x, px.
    pub fx_px: f64,
    /// Focal length along y, px.
    pub fy_px: f64,
    /// Principal point x, px.
    pub cx_px: f64,
    /// Principal point y, px.
    pub cy_px: f64,
    /// OpenCV distortion coefficients k1, k2, p1, p2, k3 (dimensionless).
    pub distortion_k1_k2_p1_p2_k3: [f64; 5],
    /// Frame rate, Hz.
    pub frame_rate_hz: f64,
    /// Exposure time, ms (the fix is stamped at its middle).
    pub exposure_ms: f64,
    /// Camera centre in the floor frame, m (z up from the floor).
    pub position_m: [f64; 3],
    /// Mount rotation away from looking straight down with image x along floor x:
    /// roll about floor x, pitch about floor y, yaw about floor z, deg.
    pub roll_pitch_yaw_deg: [f64; 3],
    /// Intrinsics written by the calibration, relative to this file; replaces the values
    /// above when present.
    #[serde(default)]
    pub intrinsics_file: Option<PathBuf>,
    /// Camera pose written by floor registration, relative to this file; replaces the
    /// nominal mount when present.
    #[serde(default)]
    pub floor_registration_file: Option<PathBuf>,
}

/// One square AprilTag 36h11 marker.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Marker {
    /// Tag id in the 36h11 family.
    pub id: u32,
    /// Side of the black square, m.
    pub size_m: f64,
    /// Centre, m: in the body frame for a simulator's marker, in the floor frame for a floor
    /// marker.
    pub position_m: [f64; 2],
    /// Rotation of the marker's x axis from the frame's x axis, counter-clockwise, deg.
    pub rotation_deg: f64,
}

impl Marker {
    /// The four corners in OpenCV's order (top-left, top-right, bottom-right, bottom-left of
    /// the marker image), in the marker's frame (body or floor), m.
    pub fn corners_m(&self) -> [[f64; 2]; 4] {
        let h = self.size_m / 2.0;
        let (s, c) = self.rotation_deg.to_radians().sin_cos();
        [[-h, h], [h, h], [h, -h], [-h, -h]].map(|[a, b]| {
            [
                self.position_m[0] + c * a - s * b,
                self.position_m[1] + s * a + c * b,
            ]
        })
    }
}

/// One simulator as the camera sees it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VisionSimulator {
    /// Simulator id, as on the rig.
    pub id: u8,
    /// Height of the marker plane above the floor, m.
    pub marker_height_m: f64,
    /// Half the side of the square top plate the markers sit on, m.
    pub plate_half_size_m: f64,
    /// The markers on the top plate (two or more, for heading).
    pub markers: Vec<Marker>,
    /// Where this simulator's fixes go, `host:port` (UDP).
    pub udp_target: String,
}

/// Detection and tracking limits.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tracking {
    /// Sub-pixel refinement window as a fraction of a marker cell in pixels.
    pub subpix_window_cells: f64,
    /// Smallest sub-pixel window half-size, px.
    pub subpix_window_min_px: u32,
    /// Margin added around each predicted marker when searching near it, px.
    pub search_margin_px: u32,
    /// A marker with a corner closer than this to the image edge is ignored, px.
    pub edge_margin_px: f64,
    /// Fewest markers of one simulator that make a pose.
    pub min_markers: u32,
    /// Largest RMS misfit of the corners to the marker layout, m; worse is rejected.
    pub max_fit_residual_m: f64,
    /// Largest jump from the predicted position while tracking, m; larger means lost.
    pub max_innovation_m: f64,
    /// Consecutive frames without a pose after which a simulator is reported lost.
    pub lost_after_frames: u32,
    /// One-sigma corner position noise assumed for covariance, px.
    pub corner_sigma_px: f64,
}

/// Constant-velocity Kalman filter settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Filter {
    /// White acceleration noise driving the position states, m/s^2 per sqrt(Hz).
    pub accel_noise_m_s2: f64,
    /// White angular-acceleration noise driving the heading states, rad/s^2 per sqrt(Hz).
    pub angular_accel_noise_rad_s2: f64,
}

impl VisionConfig {
    /// The simulator that carries marker `id`, and the marker.
    pub fn marker_owner(&self, id: u32) -> Option<(&VisionSimulator, &Marker)> {
        self.simulators
            .iter()
            .find_map(|s| s.markers.iter().find(|m| m.id == id).map(|m| (s, m)))
    }

    pub(crate) fn check(&self, c: &mut Checker) {
        let cam = &self.camera;
        if cam.width_px < 1280 || cam.height_px < 960 {
            c.fail(
                "camera.width_px",
                format!(
                    "the rig needs at least 1280 x 960 px, got {} x {}",
                    cam.width_px, cam.height_px
                ),
            );
        }
        c.positive("camera.fx_px", cam.fx_px);
        c.positive("camera.fy_px", cam.fy_px);
        c.in_range("camera.cx_px", cam.cx_px, 0.0, f64::from(cam.width_px));
        c.in_range("camera.cy_px", cam.cy_px, 0.0, f64::from(cam.height_px));
        for (i, k) in cam.distortion_k1_k2_p1_p2_k3.iter().enumerate() {
            c.in_range(
                &format!("camera.distortion_k1_k2_p1_p2_k3[{i}]"),
                *k,
                -2.0,
                2.0,
            );
        }
        c.positive("camera.frame_rate_hz", cam.frame_rate_hz);
        c.positive("camera.exposure_ms", cam.exposure_ms);
        if cam.frame_rate_hz > 0.0 && cam.exposure_ms * 1e-3 * cam.frame_rate_hz > 1.0 {
            c.fail(
                "camera.exposure_ms",
                "exposure must fit in one frame period",
            );
        }
        for (i, p) in cam.position_m.iter().enumerate() {
            c.finite(&format!("camera.position_m[{i}]"), *p);
        }
        c.positive("camera.position_m[2]", cam.position_m[2]);
        for (i, a) in cam.roll_pitch_yaw_deg.iter().enumerate() {
            c.in_range(
                &format!("camera.roll_pitch_yaw_deg[{i}]"),
                *a,
                -180.0,
                180.0,
            );
        }

        let mut ids = BTreeSet::new();
        let mut sim_ids = BTreeSet::new();
        if self.simulators.is_empty() {
            c.fail("simulators", "at least one simulator is needed");
        }
        for (i, s) in self.simulators.iter().enumerate() {
            let key = format!("simulators[{i}]");
            if !sim_ids.insert(s.id) {
                c.fail(
                    format!("{key}.id"),
                    format!("simulator {} listed twice", s.id),
                );
            }
            c.positive(&format!("{key}.marker_height_m"), s.marker_height_m);
            if s.marker_height_m >= cam.position_m[2] {
                c.fail(
                    format!("{key}.marker_height_m"),
                    "markers must be below the camera",
                );
            }
            c.positive(&format!("{key}.plate_half_size_m"), s.plate_half_size_m);
            if s.markers.len() < 2 {
                c.fail(
                    format!("{key}.markers"),
                    "two or more markers are needed for heading",
                );
            }
            for (j, m) in s.markers.iter().enumerate() {
                let mkey = format!("{key}.markers[{j}]");
                check_marker(c, &mkey, m, &mut ids);
                let inside = m.corners_m().iter().all(|p| {
                    p[0].abs() <= s.plate_half_size_m && p[1].abs() <= s.plate_half_size_m
                });
                if !inside {
                    c.fail(mkey, "marker does not fit on the top plate");
                }
            }
            if s.udp_target.parse::<std::net::SocketAddr>().is_err() {
                c.fail(
                    format!("{key}.udp_target"),
                    format!("`{}` is not an ip:port address", s.udp_target),
                );
            }
        }
        for (j, m) in self.floor_markers.iter().enumerate() {
            check_marker(c, &format!("floor_markers[{j}]"), m, &mut ids);
        }
        if self.floor_markers.len() < 4 {
            c.fail(
                "floor_markers",
                "floor registration needs four or more surveyed markers",
            );
        }

        let t = &self.tracking;
        c.in_range(
            "tracking.subpix_window_cells",
            t.subpix_window_cells,
            0.05,
            1.0,
        );
        if t.subpix_window_min_px == 0 {
            c.fail("tracking.subpix_window_min_px", "must be at least 1");
        }
        c.non_negative("tracking.edge_margin_px", t.edge_margin_px);
        if t.min_markers == 0 {
            c.fail("tracking.min_markers", "must be at least 1");
        }
        c.positive("tracking.max_fit_residual_m", t.max_fit_residual_m);
        c.positive("tracking.max_innovation_m", t.max_innovation_m);
        if t.lost_after_frames == 0 {
            c.fail("tracking.lost_after_frames", "must be at least 1");
        }
        c.positive("tracking.corner_sigma_px", t.corner_sigma_px);
        c.positive("filter.accel_noise_m_s2", self.filter.accel_noise_m_s2);
        c.positive(
            "filter.angular_accel_noise_rad_s2",
            self.filter.angular_accel_noise_rad_s2,
        );
    }
}

/// The 36h11 family has 587 tags.
const TAG36H11_CODES: u32 = 587;

fn check_marker(c: &mut Checker, key: &str, m: &Marker, ids: &mut BTreeSet<u32>) {
    if m.id >= TAG36H11_CODES {
        c.fail(
            format!("{key}.id"),
            format!("36h11 ids run 0..{TAG36H11_CODES}, got {}", m.id),
        );
    }
    if !ids.insert(m.id) {
        c.fail(
            format!("{key}.id"),
            format!("marker id {} is used twice", m.id),
        );
    }
    c.positive(&format!("{key}.size_m"), m.size_m);
    c.finite(&format!("{key}.position_m[0]"), m.position_m[0]);
    c.finite(&format!("{key}.position_m[1]"), m.position_m[1]);
    c.finite(&format!("{key}.rotation_deg"), m.rotation_deg);
}

/// Load and validate a vision file. Calibration file paths in it are made relative to the
/// file's folder.
pub fn load_vision(path: &Path) -> Result<(VisionConfig, SourceFile), ConfigError> {
    let src = crate::load::read(path)?;
    let mut config: VisionConfig = crate::load::parse(&src)?;
    let mut c = Checker::default();
    config.check(&mut c);
    crate::load::finish(path, c)?;
    let dir = path.parent().unwrap_or(Path::new("."));
    let cam = &mut config.camera;
    for file in [&mut cam.intrinsics_file, &mut cam.floor_registration_file]
        .into_iter()
        .flatten()
    {
        *file = dir.join(&*file);
    }
    Ok((config, src))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped() -> VisionConfig {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("vision.toml");
        load_vision(&path).expect("shipped vision.toml loads").0
    }

    #[test]
    fn shipped_file_is_valid() {
        let v = shipped();
        assert!(v.simulators.len() >= 3);
        assert!(v.simulators.iter().all(|s| s.markers.len() >= 2));
    }

    #[test]
    fn duplicate_ids_and_small_sensors_are_rejected() {
        let mut v = shipped();
        v.camera.width_px = 640;
        let dup = v.simulators[0].markers[0].id;
        v.simulators[1].markers[0].id = dup;
        let mut c = Checker::default();
        v.check(&mut c);
        let keys: Vec<_> = c.problems.iter().map(|p| p.key.as_str()).collect();
        assert!(keys.contains(&"camera.width_px"), "{keys:?}");
        assert!(keys.contains(&"simulators[1].markers[0].id"), "{keys:?}");
    }

    #[test]
    fn corners_follow_rotation() {
        let m = Marker {
            id: 0,
            size_m: 0.2,
            position_m: [1.0, 2.0],
            rotation_deg: 90.0,
        };
        let c = m.corners_m();
        // Top-left of an unrotated marker is (-0.1, +0.1); a quarter turn takes it to (-0.1, -0.1).
        assert!((c[0][0] - 0.9).abs() < 1e-12 && (c[0][1] - 1.9).abs() < 1e-12);
    }
}
