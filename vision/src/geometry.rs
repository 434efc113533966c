//! The calibrated camera: pixels to rays to points on a horizontal plane, and back.

use nalgebra::{Matrix3, Rotation3, Vector3};
use testbed_config::vision::Camera;

/// Intrinsics, distortion and pose of the overhead camera, in OpenCV's conventions.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraGeometry {
    /// Image size, px.
    pub size_px: [u32; 2],
    /// fx, fy, px.
    pub focal_px: [f64; 2],
    /// cx, cy, px.
    pub principal_px: [f64; 2],
    /// k1, k2, p1, p2, k3.
    pub distortion: [f64; 5],
    /// Rotation taking floor-frame vectors into the camera frame (OpenCV `R` of solvePnP).
    pub floor_to_camera: Matrix3<f64>,
    /// Camera centre in the floor frame, m.
    pub centre_m: Vector3<f64>,
}

impl CameraGeometry {
    /// The nominal camera of a config section: straight down, image x along floor x, then
    /// rotated by roll (x), pitch (y) and yaw (z).
    pub fn nominal(camera: &Camera) -> Self {
        let [roll, pitch, yaw] = camera.roll_pitch_yaw_deg.map(f64::to_radians);
        let mount = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw)
            * Rotation3::from_axis_angle(&Vector3::y_axis(), pitch)
            * Rotation3::from_axis_angle(&Vector3::x_axis(), roll);
        let down = Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0);
        let camera_to_floor = mount.matrix() * down;
        CameraGeometry {
            size_px: [camera.width_px, camera.height_px],
            focal_px: [camera.fx_px, camera.fy_px],
            principal_px: [camera.cx_px, camera.cy_px],
            distortion: camera.distortion_k1_k2_p1_p2_k3,
            floor_to_camera: camera_to_floor.transpose(),
            centre_m: Vector3::from(camera.position_m),
        }
    }

    /// Set the pose from OpenCV's extrinsics (`x_cam = R x_floor + t`).
    pub fn set_extrinsics(&mut self, floor_to_camera: Matrix3<f64>, t: Vector3<f64>) {
        self.floor_to_camera = floor_to_camera;
        self.centre_m = -(floor_to_camera.transpose() * t);
    }

    /// OpenCV's translation `t` for the current pose.
    pub fn translation(&self) -> Vector3<f64> {
        -(self.floor_to_camera * self.centre_m)
    }

    fn distort(&self, [x, y]: [f64; 2]) -> [f64; 2] {
        let [k1, k2, p1, p2, k3] = self.distortion;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        [
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        ]
    }

    /// The ideal (undistorted) normalised image point of a pixel, by Newton's method;
    /// `None` where the lens model does not invert.
    pub fn undistort(&self, [u, v]: [f64; 2]) -> Option<[f64; 2]> {
        let target = [
            (u - self.principal_px[0]) / self.focal_px[0],
            (v - self.principal_px[1]) / self.focal_px[1],
        ];
        if !(target[0].is_finite() && target[1].is_finite()) {
            return None;
        }
        let mut p = target;
        for _ in 0..20 {
            let d = self.distort(p);
            let e = [d[0] - target[0], d[1] - target[1]];
            if e[0].abs() < 1e-13 && e[1].abs() < 1e-13 {
                return Some(p);
            }
            let h = 1e-7;
            let dx = self.distort([p[0] + h, p[1]]);
            let dy = self.distort([p[0], p[1] + h]);
            let (a, b) = ((dx[0] - d[0]) / h, (dy[0] - d[0]) / h);
            let (c, dd) = ((dx[1] - d[1]) / h, (dy[1] - d[1]) / h);
            let det = a * dd - b * c;
            if det.abs() < 1e-9 {
                return None;
            }
            p[0] -= (dd * e[0] - b * e[1]) / det;
            p[1] -= (-c * e[0] + a * e[1]) / det;
        }
        let d = self.distort(p);
        ((d[0] - target[0]).abs() < 1e-9 && (d[1] - target[1]).abs() < 1e-9).then_some(p)
    }

    /// Where the ray through pixel `px` meets the horizontal plane at height `z_m`.
    pub fn pixel_to_plane(&self, px: [f64; 2], z_m: f64) -> Option<[f64; 2]> {
        let [x, y] = self.undistort(px)?;
        let ray = self.floor_to_camera.transpose() * Vector3::new(x, y, 1.0);
        if ray.z.abs() < 1e-12 {
            return None;
        }
        let s = (z_m - self.centre_m.z) / ray.z;
        (s > 0.0).then(|| [self.centre_m.x + s * ray.x, self.centre_m.y + s * ray.y])
    }

    /// The pixel a floor-frame point images to, or `None` behind the camera.
    pub fn project(&self, p: [f64; 3]) -> Option<[f64; 2]> {
        let c = self.floor_to_camera * (Vector3::from(p) - self.centre_m);
        if c.z <= 1e-9 {
            return None;
        }
        let [x, y] = self.distort([c.x / c.z, c.y / c.z]);
        Some([
            self.focal_px[0] * x + self.principal_px[0],
            self.focal_px[1] * y + self.principal_px[1],
        ])
    }

    /// Floor distance per pixel at height `z_m` below the camera centre, m/px.
    pub fn metres_per_pixel(&self, z_m: f64) -> f64 {
        (self.centre_m.z - z_m).abs() / self.focal_px[0]
    }
}
