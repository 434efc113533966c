//! The camera model: a pinhole with OpenCV's radial/tangential distortion, and its mount.

use testbed_config::vision::Camera;

/// Intrinsics and distortion, in OpenCV's conventions (pixel centres at integer coordinates).
#[derive(Clone, Debug, PartialEq)]
pub struct Lens {
    /// Image width, px.
    pub width_px: u32,
    /// Image height, px.
    pub height_px: u32,
    /// Focal lengths, px.
    pub focal_px: [f64; 2],
    /// Principal point, px.
    pub principal_px: [f64; 2],
    /// k1, k2, p1, p2, k3.
    pub distortion: [f64; 5],
}

impl Lens {
    /// The lens a camera section describes.
    pub fn from_config(camera: &Camera) -> Self {
        Lens {
            width_px: camera.width_px,
            height_px: camera.height_px,
            focal_px: [camera.fx_px, camera.fy_px],
            principal_px: [camera.cx_px, camera.cy_px],
            distortion: camera.distortion_k1_k2_p1_p2_k3,
        }
    }

    /// Distort an ideal normalised image point.
    pub fn distort(&self, [x, y]: [f64; 2]) -> [f64; 2] {
        let [k1, k2, p1, p2, k3] = self.distortion;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        [
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        ]
    }

    /// Invert [`Lens::distort`] by Newton's method; `None` where it does not converge
    /// (outside the lens's useful field).
    pub fn undistort(&self, target: [f64; 2]) -> Option<[f64; 2]> {
        let mut p = target;
        for _ in 0..30 {
            let d = self.distort(p);
            let err = [d[0] - target[0], d[1] - target[1]];
            if err[0].abs() < 1e-14 && err[1].abs() < 1e-14 {
                return Some(p);
            }
            // Numerical Jacobian: the distortion is a smooth polynomial.
            let h = 1e-7;
            let dx = self.distort([p[0] + h, p[1]]);
            let dy = self.distort([p[0], p[1] + h]);
            let j = [
                [(dx[0] - d[0]) / h, (dy[0] - d[0]) / h],
                [(dx[1] - d[1]) / h, (dy[1] - d[1]) / h],
            ];
            let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
            if det.abs() < 1e-9 {
                return None;
            }
            p[0] -= (j[1][1] * err[0] - j[0][1] * err[1]) / det;
            p[1] -= (-j[1][0] * err[0] + j[0][0] * err[1]) / det;
        }
        let d = self.distort(p);
        ((d[0] - target[0]).abs() < 1e-10 && (d[1] - target[1]).abs() < 1e-10).then_some(p)
    }

    /// Pixel of a distorted normalised point.
    pub fn to_pixel(&self, [x, y]: [f64; 2]) -> [f64; 2] {
        [
            self.focal_px[0] * x + self.principal_px[0],
            self.focal_px[1] * y + self.principal_px[1],
        ]
    }

    /// Distorted normalised point of a pixel.
    pub fn from_pixel(&self, [u, v]: [f64; 2]) -> [f64; 2] {
        [
            (u - self.principal_px[0]) / self.focal_px[0],
            (v - self.principal_px[1]) / self.focal_px[1],
        ]
    }
}

/// Where the camera is and which way it looks, in the floor frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Mount {
    /// Camera centre, floor frame, m.
    pub centre_m: [f64; 3],
    /// Rotation taking camera-frame vectors to floor-frame vectors (columns: camera axes).
    pub camera_to_floor: [[f64; 3]; 3],
}

impl Mount {
    /// The nominal mount a camera section describes: straight down, image x along floor x,
    /// then rotated by roll about x, pitch about y and yaw about z.
    pub fn from_config(camera: &Camera) -> Self {
        let [roll, pitch, yaw] = camera.roll_pitch_yaw_deg.map(f64::to_radians);
        let rx = rot_x(roll);
        let ry = rot_y(pitch);
        let rz = rot_z(yaw);
        let down = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]];
        Mount {
            centre_m: camera.position_m,
            camera_to_floor: mat_mul(&mat_mul(&mat_mul(&rz, &ry), &rx), &down),
        }
    }

    /// A floor-frame point in the camera frame.
    pub fn to_camera(&self, p: [f64; 3]) -> [f64; 3] {
        let d = [
            p[0] - self.centre_m[0],
            p[1] - self.centre_m[1],
            p[2] - self.centre_m[2],
        ];
        let r = &self.camera_to_floor;
        // Transpose: floor to camera.
        [0, 1, 2].map(|i| r[0][i] * d[0] + r[1][i] * d[1] + r[2][i] * d[2])
    }

    /// A camera-frame direction in the floor frame.
    pub fn to_floor_direction(&self, d: [f64; 3]) -> [f64; 3] {
        let r = &self.camera_to_floor;
        [0, 1, 2].map(|i| r[i][0] * d[0] + r[i][1] * d[1] + r[i][2] * d[2])
    }
}

/// The camera: lens plus mount.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraModel {
    /// Intrinsics and distortion.
    pub lens: Lens,
    /// Pose in the floor frame.
    pub mount: Mount,
}

impl CameraModel {
    /// The nominal camera a config section describes.
    pub fn from_config(camera: &Camera) -> Self {
        CameraModel {
            lens: Lens::from_config(camera),
            mount: Mount::from_config(camera),
        }
    }

    /// The pixel a floor-frame point images to, or `None` behind the camera.
    pub fn project(&self, p: [f64; 3]) -> Option<[f64; 2]> {
        let c = self.mount.to_camera(p);
        if c[2] <= 1e-9 {
            return None;
        }
        Some(
            self.lens
                .to_pixel(self.lens.distort([c[0] / c[2], c[1] / c[2]])),
        )
    }
}

fn rot_x(a: f64) -> [[f64; 3]; 3] {
    let (s, c) = a.sin_cos();
    [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
}

fn rot_y(a: f64) -> [[f64; 3]; 3] {
    let (s, c) = a.sin_cos();
    [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
}

fn rot_z(a: f64) -> [[f64; 3]; 3] {
    let (s, c) = a.sin_cos();
    [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
}

fn mat_mul(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut m = [[0.0; 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lens() -> Lens {
        Lens {
            width_px: 1280,
            height_px: 960,
            focal_px: [680.0, 680.0],
            principal_px: [639.5, 479.5],
            distortion: [-0.12, 0.03, 0.0004, -0.0003, 0.0],
        }
    }

    #[test]
    fn undistort_inverts_distort_across_the_field() {
        let l = lens();
        for &x in &[-0.95, -0.5, 0.0, 0.3, 0.9] {
            for &y in &[-0.7, 0.0, 0.6] {
                let d = l.distort([x, y]);
                let u = l.undistort(d).expect("converges");
                assert!((u[0] - x).abs() < 1e-10 && (u[1] - y).abs() < 1e-10);
            }
        }
    }

    #[test]
    fn straight_down_mount_maps_floor_axes_to_image_axes() {
        let m = Mount {
            centre_m: [2.5, 1.5, 3.5],
            camera_to_floor: [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]],
        };
        let c = m.to_camera([3.5, 2.5, 0.0]);
        assert_eq!(c, [1.0, -1.0, 3.5]);
    }
}
