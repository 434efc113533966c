//! AprilTag 36h11 detection with OpenCV's ArUco module, over the full frame or a region.

use crate::error::VisionError;
use opencv::aruco;
use opencv::core::{Mat, Point2f, Ptr, Rect, Vector};
use opencv::prelude::*;

/// One detected marker: its id and its four corners in OpenCV's order, full-frame pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Detection {
    /// Tag id.
    pub id: u32,
    /// Corners, px.
    pub corners_px: [[f64; 2]; 4],
}

impl Detection {
    /// Mean of the corners, px.
    pub fn centre_px(&self) -> [f64; 2] {
        let mut c = [0.0; 2];
        for p in &self.corners_px {
            c[0] += p[0] / 4.0;
            c[1] += p[1] / 4.0;
        }
        c
    }
}

/// Detector settings derived from the configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DetectorSettings {
    /// Half-size of the sub-pixel refinement window, px.
    pub subpix_half_window_px: i32,
}

/// An ArUco detector with its buffers, reused frame after frame.
pub struct MarkerDetector {
    dictionary: Ptr<aruco::Dictionary>,
    params: Ptr<aruco::DetectorParameters>,
    corners: Vector<Vector<Point2f>>,
    ids: Vector<i32>,
    rejected: Vector<Vector<Point2f>>,
}

impl std::fmt::Debug for MarkerDetector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MarkerDetector").finish_non_exhaustive()
    }
}

impl MarkerDetector {
    /// A 36h11 detector with SUBPIX corner refinement in a window of the given size.
    pub fn new(settings: DetectorSettings) -> Result<Self, VisionError> {
        let dictionary = aruco::get_predefined_dictionary(
            aruco::PREDEFINED_DICTIONARY_NAME::DICT_APRILTAG_36h11,
        )?;
        let mut params = aruco::DetectorParameters::create()?;
        params.set_corner_refinement_method(aruco::CORNER_REFINE_SUBPIX);
        params.set_corner_refinement_win_size(settings.subpix_half_window_px);
        params.set_corner_refinement_max_iterations(50);
        params.set_corner_refinement_min_accuracy(0.005);
        // Markers are 30-50 px across with cells of about 5 px: two threshold windows cover
        // them, where the default three cost a third more time.
        params.set_adaptive_thresh_win_size_min(7);
        params.set_adaptive_thresh_win_size_max(17);
        params.set_adaptive_thresh_win_size_step(10);
        Ok(MarkerDetector {
            dictionary,
            params,
            corners: Vector::new(),
            ids: Vector::new(),
            rejected: Vector::new(),
        })
    }

    /// The dictionary in use.
    pub fn dictionary(&self) -> &Ptr<aruco::Dictionary> {
        &self.dictionary
    }

    /// Detect markers in `image` (8-bit grey), inside `region` if given, appending to `out`
    /// with full-frame pixel coordinates.
    pub fn detect(
        &mut self,
        image: &Mat,
        region: Option<Rect>,
        out: &mut Vec<Detection>,
    ) -> Result<(), VisionError> {
        let (offset, result) = match region {
            Some(r) => {
                let view = Mat::roi(image, r)?;
                let res = aruco::detect_markers(
                    &view,
                    &self.dictionary,
                    &mut self.corners,
                    &mut self.ids,
                    &self.params,
                    &mut self.rejected,
                );
                ([f64::from(r.x), f64::from(r.y)], res)
            }
            None => {
                let res = aruco::detect_markers(
                    image,
                    &self.dictionary,
                    &mut self.corners,
                    &mut self.ids,
                    &self.params,
                    &mut self.rejected,
                );
                ([0.0, 0.0], res)
            }
        };
        result?;
        for (k, id) in self.ids.iter().enumerate() {
            let quad = self.corners.get(k)?;
            let Ok(id) = u32::try_from(id) else {
                continue;
            };
            if quad.len() != 4 {
                continue;
            }
            let mut corners_px = [[0.0; 2]; 4];
            for (c, p) in corners_px.iter_mut().zip(quad.iter()) {
                *c = [f64::from(p.x) + offset[0], f64::from(p.y) + offset[1]];
            }
            out.push(Detection { id, corners_px });
        }
        Ok(())
    }
}
