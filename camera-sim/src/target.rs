//! A flat calibration target (a ChArUco board) held anywhere in front of the camera.

use super::render::{CameraRenderer, GreyFrame, RenderError};
use super::tag36h11;

/// A planar target: black squares and markers drawn on a white sheet.
#[derive(Clone, Debug, PartialEq)]
pub struct PlanarTarget {
    /// Sheet size in its own plane, m (the sheet spans `[0, w] x [0, h]`).
    pub sheet_m: [f64; 2],
    /// Black axis-aligned squares, `[x0, y0, x1, y1]` in the sheet plane, m.
    pub black_squares: Vec<[f64; 4]>,
    /// Markers: id and corners in OpenCV's order (top-left, top-right, bottom-right,
    /// bottom-left of the marker image), sheet plane, m.
    pub markers: Vec<(u32, [[f64; 2]; 4])>,
}

/// Where the sheet is: its origin and in-plane axes in the floor frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TargetPose {
    /// Sheet origin, floor frame, m.
    pub origin_m: [f64; 3],
    /// Unit vector of the sheet's x axis, floor frame.
    pub x_axis: [f64; 3],
    /// Unit vector of the sheet's y axis, floor frame (perpendicular to `x_axis`).
    pub y_axis: [f64; 3],
}

const WHITE: f32 = 235.0;
const BLACK: f32 = 20.0;
const BACKGROUND: f32 = 70.0;

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

struct Prepared {
    cells: Vec<[[bool; tag36h11::CELLS]; tag36h11::CELLS]>,
}

impl PlanarTarget {
    fn prepare(&self) -> Result<Prepared, RenderError> {
        let cells = self
            .markers
            .iter()
            .map(|(id, _)| tag36h11::cells(*id).ok_or(RenderError::UnknownTag(*id)))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Prepared { cells })
    }

    fn shade(&self, prepared: &Prepared, p: [f64; 2]) -> Option<f32> {
        if !(0.0..=self.sheet_m[0]).contains(&p[0]) || !(0.0..=self.sheet_m[1]).contains(&p[1]) {
            return None;
        }
        for ((_, c), cells) in self.markers.iter().zip(&prepared.cells) {
            let a = [c[1][0] - c[0][0], c[1][1] - c[0][1]];
            let b = [c[3][0] - c[0][0], c[3][1] - c[0][1]];
            let d = [p[0] - c[0][0], p[1] - c[0][1]];
            let fa = (d[0] * a[0] + d[1] * a[1]) / (a[0] * a[0] + a[1] * a[1]);
            let fb = (d[0] * b[0] + d[1] * b[1]) / (b[0] * b[0] + b[1] * b[1]);
            if (0.0..1.0).contains(&fa) && (0.0..1.0).contains(&fb) {
                let n = tag36h11::CELLS as f64;
                let white = cells[(fb * n) as usize][(fa * n) as usize];
                return Some(if white { WHITE } else { BLACK });
            }
        }
        let black = self
            .black_squares
            .iter()
            .any(|s| p[0] >= s[0] && p[0] < s[2] && p[1] >= s[1] && p[1] < s[3]);
        Some(if black { BLACK } else { WHITE })
    }
}

impl CameraRenderer {
    /// Render the target at `pose` in front of a plain background, with this renderer's
    /// anti-aliasing, blur and noise.
    pub fn render_target(
        &mut self,
        target: &PlanarTarget,
        pose: &TargetPose,
    ) -> Result<GreyFrame, RenderError> {
        let prepared = target.prepare()?;
        let normal = cross(pose.x_axis, pose.y_axis);
        let centre = self.camera().mount.centre_m;
        let rel = [
            pose.origin_m[0] - centre[0],
            pose.origin_m[1] - centre[1],
            pose.origin_m[2] - centre[2],
        ];
        let rel_n = dot(rel, normal);
        let image = self.shade_all(|ray| {
            let dn = dot(ray, normal);
            if dn.abs() < 1e-12 {
                return BACKGROUND;
            }
            let s = rel_n / dn;
            if s <= 0.0 {
                return BACKGROUND;
            }
            let q = [
                s * ray[0] - rel[0],
                s * ray[1] - rel[1],
                s * ray[2] - rel[2],
            ];
            target
                .shade(&prepared, [dot(q, pose.x_axis), dot(q, pose.y_axis)])
                .unwrap_or(BACKGROUND)
        });
        Ok(self.finish(image))
    }
}
