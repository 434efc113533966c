//! Calibration files: intrinsics (OpenCV's `camera_matrix` / `distortion_coefficients`
//! format) and the floor registration (the camera pose found from surveyed floor markers).

use crate::detect::{Detection, DetectorSettings, MarkerDetector};
use crate::error::VisionError;
use crate::geometry::CameraGeometry;
use nalgebra::{Matrix3, Vector3};
use opencv::aruco;
use opencv::calib3d;
use opencv::core::Ptr;
use opencv::core::{
    CV_64F, FileStorage, FileStorage_READ, FileStorage_WRITE, Mat, Point2f, Point3f, Vector,
};
use opencv::prelude::*;
use std::path::Path;
use testbed_config::VisionConfig;

fn calib_error(file: &Path, reason: impl Into<String>) -> VisionError {
    VisionError::Calibration {
        file: file.to_path_buf(),
        reason: reason.into(),
    }
}

fn read_mat(
    fs: &FileStorage,
    file: &Path,
    name: &str,
    rows: i32,
    cols: i32,
) -> Result<Vec<f64>, VisionError> {
    let node = fs.get(name)?;
    if node.is_none()? {
        return Err(calib_error(file, format!("`{name}` is missing")));
    }
    let m = node.mat()?;
    if m.rows() * m.cols() != rows * cols {
        return Err(calib_error(
            file,
            format!("`{name}` must hold {rows} x {cols} values"),
        ));
    }
    let mut m64 = Mat::default();
    m.convert_to_def(&mut m64, CV_64F)?;
    let values: Vec<f64> = m64.reshape(1, 1)?.data_typed::<f64>()?.to_vec();
    if values.iter().any(|v| !v.is_finite()) {
        return Err(calib_error(
            file,
            format!("`{name}` holds a non-finite value"),
        ));
    }
    Ok(values)
}

/// The camera the service uses: the config's nominal camera, with the intrinsics and floor
/// registration files applied where the config names them.
pub fn load_geometry(config: &VisionConfig) -> Result<CameraGeometry, VisionError> {
    let mut g = CameraGeometry::nominal(&config.camera);
    if let Some(file) = &config.camera.intrinsics_file {
        let fs = FileStorage::new(file, FileStorage_READ, "")?;
        if !fs.is_opened()? {
            return Err(calib_error(file, "cannot open"));
        }
        let width = fs.get("image_width")?.to_i32()?;
        let height = fs.get("image_height")?.to_i32()?;
        if i64::from(width) != i64::from(g.size_px[0])
            || i64::from(height) != i64::from(g.size_px[1])
        {
            return Err(calib_error(
                file,
                format!(
                    "calibrated at {width} x {height}, the camera runs {} x {}",
                    g.size_px[0], g.size_px[1]
                ),
            ));
        }
        let k = read_mat(&fs, file, "camera_matrix", 3, 3)?;
        let d = read_mat(&fs, file, "distortion_coefficients", 1, 5)?;
        if k[0] <= 0.0 || k[4] <= 0.0 {
            return Err(calib_error(file, "focal lengths must be positive"));
        }
        g.focal_px = [k[0], k[4]];
        g.principal_px = [k[2], k[5]];
        g.distortion = [d[0], d[1], d[2], d[3], d[4]];
    }
    if let Some(file) = &config.camera.floor_registration_file {
        let fs = FileStorage::new(file, FileStorage_READ, "")?;
        if !fs.is_opened()? {
            return Err(calib_error(file, "cannot open"));
        }
        let r = read_mat(&fs, file, "rotation_floor_to_camera", 3, 3)?;
        let t = read_mat(&fs, file, "translation_m", 3, 1)?;
        let r = Matrix3::from_row_slice(&r);
        // A rotation: orthonormal with determinant +1.
        if ((r.transpose() * r) - Matrix3::identity()).norm() > 1e-6
            || (r.determinant() - 1.0).abs() > 1e-6
        {
            return Err(calib_error(
                file,
                "rotation_floor_to_camera is not a rotation",
            ));
        }
        g.set_extrinsics(r, Vector3::new(t[0], t[1], t[2]));
    }
    Ok(g)
}

/// The result of a floor registration.
#[derive(Clone, Debug, PartialEq)]
pub struct FloorRegistration {
    /// The camera with its new pose.
    pub geometry: CameraGeometry,
    /// RMS reprojection error of the floor marker corners, px.
    pub reprojection_rms_px: f64,
    /// How many floor markers were used.
    pub markers_used: usize,
}

fn camera_matrix(g: &CameraGeometry) -> Result<(Mat, Mat), VisionError> {
    let k = Mat::from_slice_2d(&[
        [g.focal_px[0], 0.0, g.principal_px[0]],
        [0.0, g.focal_px[1], g.principal_px[1]],
        [0.0, 0.0, 1.0],
    ])?;
    let d = Mat::from_slice_2d(&[g.distortion])?;
    Ok((k, d))
}

/// Find the camera pose from the surveyed floor markers seen in `image`, starting from
/// `geometry`'s intrinsics.
pub fn register_floor(
    config: &VisionConfig,
    geometry: &CameraGeometry,
    image: &Mat,
) -> Result<FloorRegistration, VisionError> {
    let mut detector = MarkerDetector::new(DetectorSettings {
        subpix_half_window_px: 2,
    })?;
    let mut found: Vec<Detection> = Vec::new();
    detector.detect(image, None, &mut found)?;
    let mut object = Vector::<Point3f>::new();
    let mut pixels = Vector::<Point2f>::new();
    let mut used = 0;
    for m in &config.floor_markers {
        let mut hits = found.iter().filter(|d| d.id == m.id);
        let (Some(d), None) = (hits.next(), hits.next()) else {
            continue;
        };
        used += 1;
        for (c, px) in m.corners_m().iter().zip(&d.corners_px) {
            object.push(Point3f::new(c[0] as f32, c[1] as f32, 0.0));
            pixels.push(Point2f::new(px[0] as f32, px[1] as f32));
        }
    }
    if used < 3 {
        return Err(VisionError::CalibrationFailed(format!(
            "{used} surveyed floor marker(s) seen, at least 3 are needed"
        )));
    }
    let (k, d) = camera_matrix(geometry)?;
    let mut rvec = Mat::default();
    let mut tvec = Mat::default();
    if !calib3d::solve_pnp(
        &object,
        &pixels,
        &k,
        &d,
        &mut rvec,
        &mut tvec,
        false,
        calib3d::SOLVEPNP_ITERATIVE,
    )? {
        return Err(VisionError::CalibrationFailed(
            "solvePnP found no pose".into(),
        ));
    }
    let mut projected = Vector::<Point2f>::new();
    calib3d::project_points_def(&object, &rvec, &tvec, &k, &d, &mut projected)?;
    let sq: f64 = projected
        .iter()
        .zip(pixels.iter())
        .map(|(a, b)| f64::from(a.x - b.x).powi(2) + f64::from(a.y - b.y).powi(2))
        .sum();
    let rms = (sq / pixels.len() as f64).sqrt();
    let mut rmat = Mat::default();
    calib3d::rodrigues_def(&rvec, &mut rmat)?;
    let r: Vec<f64> = rmat.reshape(1, 1)?.data_typed::<f64>()?.to_vec();
    let t: Vec<f64> = tvec.reshape(1, 1)?.data_typed::<f64>()?.to_vec();
    if r.len() != 9 || t.len() != 3 {
        return Err(VisionError::CalibrationFailed(
            "unexpected solvePnP output".into(),
        ));
    }
    let mut g = geometry.clone();
    g.set_extrinsics(Matrix3::from_row_slice(&r), Vector3::new(t[0], t[1], t[2]));
    Ok(FloorRegistration {
        geometry: g,
        reprojection_rms_px: rms,
        markers_used: used,
    })
}

/// Write a floor registration file that [`load_geometry`] reads back.
pub fn write_floor_registration(file: &Path, reg: &FloorRegistration) -> Result<(), VisionError> {
    let mut fs = FileStorage::new(file, FileStorage_WRITE, "")?;
    if !fs.is_opened()? {
        return Err(calib_error(file, "cannot create"));
    }
    let r = reg.geometry.floor_to_camera;
    let rows: [[f64; 3]; 3] = [0, 1, 2].map(|i| [r[(i, 0)], r[(i, 1)], r[(i, 2)]]);
    let t = reg.geometry.translation();
    fs.write_mat("rotation_floor_to_camera", &Mat::from_slice_2d(&rows)?)?;
    fs.write_mat(
        "translation_m",
        &Mat::from_slice_2d(&[[t.x], [t.y], [t.z]])?,
    )?;
    fs.write_f64("reprojection_rms_px", reg.reprojection_rms_px)?;
    fs.write_i32("markers_used", reg.markers_used as i32)?;
    fs.release()?;
    Ok(())
}

/// Intrinsics found by [`calibrate_intrinsics`].
#[derive(Clone, Debug, PartialEq)]
pub struct Intrinsics {
    /// Image size, px.
    pub size_px: [u32; 2],
    /// Row-major 3 x 3 camera matrix, px.
    pub camera_matrix: [f64; 9],
    /// k1, k2, p1, p2, k3.
    pub distortion: [f64; 5],
    /// RMS reprojection error of the board corners, px.
    pub reprojection_rms_px: f64,
    /// Images that contributed.
    pub views_used: usize,
}

/// The ChArUco board OpenCV 4.6 expects: `squares_y` (rows) must be odd, because 4.6 lays
/// even-row boards out differently from later releases.
pub fn charuco_board(
    squares_x: i32,
    squares_y: i32,
    square_m: f64,
    marker_m: f64,
) -> Result<Ptr<aruco::CharucoBoard>, VisionError> {
    if squares_y % 2 == 0 || squares_y < 3 || squares_x < 3 {
        return Err(VisionError::CalibrationFailed(format!(
            "a {squares_x} x {squares_y} board: use at least 3 x 3 squares and an odd number of rows"
        )));
    }
    if !(marker_m > 0.0 && marker_m < square_m) {
        return Err(VisionError::CalibrationFailed(
            "the marker must be smaller than its square".into(),
        ));
    }
    let dict =
        aruco::get_predefined_dictionary(aruco::PREDEFINED_DICTIONARY_NAME::DICT_APRILTAG_36h11)?;
    Ok(aruco::CharucoBoard::create(
        squares_x,
        squares_y,
        square_m as f32,
        marker_m as f32,
        &dict,
    )?)
}

/// Fewest interpolated ChArUco corners for an image to count.
const MIN_CORNERS_PER_VIEW: i32 = 8;

/// Calibrate intrinsics from images of a ChArUco board.
pub fn calibrate_intrinsics(
    images: &[Mat],
    board: &Ptr<aruco::CharucoBoard>,
) -> Result<Intrinsics, VisionError> {
    let dict =
        aruco::get_predefined_dictionary(aruco::PREDEFINED_DICTIONARY_NAME::DICT_APRILTAG_36h11)?;
    let mut params = aruco::DetectorParameters::create()?;
    params.set_corner_refinement_method(aruco::CORNER_REFINE_SUBPIX);
    params.set_corner_refinement_win_size(2);
    let mut all_corners = Vector::<Mat>::new();
    let mut all_ids = Vector::<Mat>::new();
    let mut size: Option<opencv::core::Size> = None;
    for image in images {
        if image.empty() {
            continue;
        }
        let s = image.size()?;
        if size.is_some_and(|z| z != s) {
            return Err(VisionError::CalibrationFailed(
                "images differ in size".into(),
            ));
        }
        size = Some(s);
        let mut corners = Vector::<Vector<Point2f>>::new();
        let mut ids = Vector::<i32>::new();
        let mut rejected = Vector::<Vector<Point2f>>::new();
        aruco::detect_markers(image, &dict, &mut corners, &mut ids, &params, &mut rejected)?;
        if ids.len() < 4 {
            continue;
        }
        let mut ch_corners = Mat::default();
        let mut ch_ids = Mat::default();
        let n = aruco::interpolate_corners_charuco_def(
            &corners,
            &ids,
            image,
            board,
            &mut ch_corners,
            &mut ch_ids,
        )?;
        if n >= MIN_CORNERS_PER_VIEW {
            all_corners.push(ch_corners);
            all_ids.push(ch_ids);
        }
    }
    let Some(size) = size else {
        return Err(VisionError::CalibrationFailed("no readable images".into()));
    };
    if all_corners.len() < 4 {
        return Err(VisionError::CalibrationFailed(format!(
            "the board was found in {} image(s), at least 4 are needed",
            all_corners.len()
        )));
    }
    let mut k = Mat::default();
    let mut d = Mat::default();
    let rms =
        aruco::calibrate_camera_charuco_def(&all_corners, &all_ids, board, size, &mut k, &mut d)?;
    let k: Vec<f64> = k.reshape(1, 1)?.data_typed::<f64>()?.to_vec();
    let d: Vec<f64> = d.reshape(1, 1)?.data_typed::<f64>()?.to_vec();
    if k.len() != 9 || d.len() < 5 || !rms.is_finite() {
        return Err(VisionError::CalibrationFailed(
            "calibration gave no usable camera".into(),
        ));
    }
    let mut camera_matrix = [0.0; 9];
    camera_matrix.copy_from_slice(&k);
    Ok(Intrinsics {
        size_px: [size.width as u32, size.height as u32],
        camera_matrix,
        distortion: [d[0], d[1], d[2], d[3], d[4]],
        reprojection_rms_px: rms,
        views_used: all_corners.len(),
    })
}

/// Write intrinsics in OpenCV's calibration file format, which [`load_geometry`] reads.
pub fn write_intrinsics(file: &Path, i: &Intrinsics) -> Result<(), VisionError> {
    let mut fs = FileStorage::new(file, FileStorage_WRITE, "")?;
    if !fs.is_opened()? {
        return Err(calib_error(file, "cannot create"));
    }
    let k = &i.camera_matrix;
    fs.write_i32("image_width", i.size_px[0] as i32)?;
    fs.write_i32("image_height", i.size_px[1] as i32)?;
    fs.write_mat(
        "camera_matrix",
        &Mat::from_slice_2d(&[[k[0], k[1], k[2]], [k[3], k[4], k[5]], [k[6], k[7], k[8]]])?,
    )?;
    fs.write_mat(
        "distortion_coefficients",
        &Mat::from_slice_2d(&[i.distortion])?,
    )?;
    fs.write_f64("reprojection_rms_px", i.reprojection_rms_px)?;
    fs.write_i32("views_used", i.views_used as i32)?;
    fs.release()?;
    Ok(())
}
