//! ChArUco intrinsics calibration on rendered board images recovers the renderer's camera.

mod common;

use camera_sim::{CameraModel, CameraRenderer, PlanarTarget, RenderSettings, TargetPose};
use opencv::aruco::{BoardTraitConst, CharucoBoardTraitConst};
use vision::calibration::{calibrate_intrinsics, charuco_board, load_geometry, write_intrinsics};

const SQUARES_X: i32 = 7;
const SQUARES_Y: i32 = 5;
const SQUARE_M: f64 = 0.16;
const MARKER_M: f64 = 0.12;

/// The board's drawing, taken from OpenCV's own layout so ids and corner order agree.
fn board_target() -> PlanarTarget {
    let board = charuco_board(SQUARES_X, SQUARES_Y, SQUARE_M, MARKER_M).expect("board");
    let ids = board.ids();
    let markers: Vec<(u32, [[f64; 2]; 4])> = board
        .obj_points()
        .iter()
        .zip(ids.iter())
        .map(|(quad, id)| {
            let mut c = [[0.0; 2]; 4];
            for (k, p) in quad.iter().enumerate().take(4) {
                c[k] = [f64::from(p.x), f64::from(p.y)];
            }
            (id as u32, c)
        })
        .collect();
    let mut black_squares = Vec::new();
    for j in 0..SQUARES_Y {
        for i in 0..SQUARES_X {
            let sq = [
                f64::from(i) * SQUARE_M,
                f64::from(j) * SQUARE_M,
                f64::from(i + 1) * SQUARE_M,
                f64::from(j + 1) * SQUARE_M,
            ];
            let has_marker = markers.iter().any(|(_, c)| {
                let cx = (c[0][0] + c[2][0]) / 2.0;
                let cy = (c[0][1] + c[2][1]) / 2.0;
                cx > sq[0] && cx < sq[2] && cy > sq[1] && cy < sq[3]
            });
            if !has_marker {
                black_squares.push(sq);
            }
        }
    }
    assert_eq!(
        board.chessboard_corners().len(),
        ((SQUARES_X - 1) * (SQUARES_Y - 1)) as usize
    );
    PlanarTarget {
        sheet_m: [
            f64::from(SQUARES_X) * SQUARE_M,
            f64::from(SQUARES_Y) * SQUARE_M,
        ],
        black_squares,
        markers,
    }
}

fn rotate(v: [f64; 3], about_x: f64, about_y: f64) -> [f64; 3] {
    let (sx, cx) = about_x.sin_cos();
    let (sy, cy) = about_y.sin_cos();
    let v = [v[0], cx * v[1] - sx * v[2], sx * v[1] + cx * v[2]];
    [cy * v[0] + sy * v[2], v[1], -sy * v[0] + cy * v[2]]
}

#[test]
fn rendered_board_views_calibrate_to_the_true_intrinsics() {
    let cfg = common::config();
    let settings = RenderSettings {
        noise_sigma_grey: 1.0,
        blur_sigma_px: 0.5,
        supersampling: 3,
        exposure_samples: 1,
        exposure_s: 0.0,
        seed: 31,
    };
    let mut r = CameraRenderer::new(&cfg, CameraModel::from_config(&cfg.camera), settings)
        .expect("renderer");
    let target = board_target();
    let mut images = Vec::new();
    let tilts = [
        (0.0, 0.0),
        (0.35, 0.0),
        (-0.35, 0.1),
        (0.0, 0.35),
        (0.1, -0.35),
        (0.3, 0.3),
        (-0.3, -0.25),
        (0.25, -0.3),
        (-0.2, 0.3),
    ];
    for (k, (ax, ay)) in tilts.iter().enumerate() {
        let cx = 2.5 + [-1.1, 0.0, 1.1][k % 3];
        let cy = 1.5 + [-0.6, 0.6, 0.0][(k / 3) % 3];
        let x_axis = rotate([1.0, 0.0, 0.0], *ax, *ay);
        // OpenCV's board y runs down its image: seen from above, it points along floor -y.
        let y_axis = rotate([0.0, -1.0, 0.0], *ax, *ay);
        let half = [target.sheet_m[0] / 2.0, target.sheet_m[1] / 2.0];
        let origin =
            [0, 1, 2].map(|i| [cx, cy, 1.4][i] - half[0] * x_axis[i] - half[1] * y_axis[i]);
        let pose = TargetPose {
            origin_m: origin,
            x_axis,
            y_axis,
        };
        let f = r.render_target(&target, &pose).expect("renders");
        images.push(vision::frame::grey_mat(f.width, f.height, &f.pixels).expect("mat"));
    }
    let board = charuco_board(SQUARES_X, SQUARES_Y, SQUARE_M, MARKER_M).expect("board");
    let cal = calibrate_intrinsics(&images, &board).expect("calibrates");
    println!("{cal:?}");
    assert!(cal.views_used >= 7, "{cal:?}");
    assert!(cal.reprojection_rms_px < 0.5, "{cal:?}");
    let c = &cfg.camera;
    assert!(
        (cal.camera_matrix[0] / c.fx_px - 1.0).abs() < 0.01,
        "{cal:?}"
    );
    assert!(
        (cal.camera_matrix[4] / c.fy_px - 1.0).abs() < 0.01,
        "{cal:?}"
    );
    assert!(
        (cal.camera_matrix[2] - c.cx_px).abs() < 5.0
            && (cal.camera_matrix[5] - c.cy_px).abs() < 5.0,
        "{cal:?}"
    );
    assert!(
        (cal.distortion[0] - c.distortion_k1_k2_p1_p2_k3[0]).abs() < 0.03,
        "{cal:?}"
    );

    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("intrinsics.yml");
    write_intrinsics(&file, &cal).expect("write");
    let mut with_file = cfg.clone();
    with_file.camera.intrinsics_file = Some(file);
    let g = load_geometry(&with_file).expect("loads");
    assert_eq!(g.focal_px, [cal.camera_matrix[0], cal.camera_matrix[4]]);
    assert_eq!(g.distortion, cal.distortion);
}

#[test]
fn even_row_boards_and_blank_images_are_refused() {
    assert!(charuco_board(7, 6, SQUARE_M, MARKER_M).is_err());
    assert!(charuco_board(7, 5, 0.1, 0.12).is_err());
    let board = charuco_board(SQUARES_X, SQUARES_Y, SQUARE_M, MARKER_M).expect("board");
    let blank = vision::frame::grey_mat(1280, 960, &vec![90u8; 1280 * 960]).expect("mat");
    assert!(calibrate_intrinsics(&[blank.clone(), blank], &board).is_err());
}
