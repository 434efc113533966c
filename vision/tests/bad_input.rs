//! Bad input never gives a wrong pose: every case in the issue, on rendered frames.

mod common;

use camera_sim::{CameraModel, CameraRenderer, Occluder, SimulatorView};
use opencv::core::{CV_8UC1, CV_8UC3, Mat, Scalar};
use opencv::prelude::*;
use vision::frame::FrameSource;
use vision::{FixStatus, FrameReport, MissReason};

/// Every pose reported must be the true one (1.5 mm, 0.2 deg); returns how many were.
fn assert_only_true_poses(report: &FrameReport, truth: &[SimulatorView]) -> usize {
    let mut good = 0;
    for fix in &report.fixes {
        let Some(m) = fix.measured else {
            assert!(fix.filtered.is_none(), "{fix:?}");
            assert!(matches!(
                fix.status,
                FixStatus::Missed(_) | FixStatus::Lost(_)
            ));
            continue;
        };
        let t = truth
            .iter()
            .find(|v| v.id == fix.simulator)
            .unwrap_or_else(|| panic!("pose for simulator {} that is not in view", fix.simulator));
        let err = (m.pose.x_m - t.x_m).hypot(m.pose.y_m - t.y_m);
        let dh = rig_api::planar::wrap_angle(m.pose.heading_rad - t.heading_rad);
        assert!(
            err < 1.5e-3,
            "simulator {} off by {:.1} mm",
            t.id,
            err * 1e3
        );
        assert!(
            dh.abs().to_degrees() < 0.2,
            "simulator {} heading off {dh}",
            t.id
        );
        good += 1;
    }
    good
}

fn statuses(report: &FrameReport) -> Vec<FixStatus> {
    report.fixes.iter().map(|f| f.status).collect()
}

#[test]
fn empty_wrong_size_colour_and_untimed_frames_give_no_pose() {
    let cfg = common::config();
    let mut t = common::tracker(&cfg);
    let mut r = common::renderer(&cfg, 5);
    let good = common::frame(&mut r, &common::three(), &[]);
    assert_eq!(
        assert_only_true_poses(t.process(&good, 0, 0.0).expect("ok"), &common::three()),
        3
    );

    let small = Mat::new_rows_cols_with_default(480, 640, CV_8UC1, Scalar::all(90.0)).expect("mat");
    let colour =
        Mat::new_rows_cols_with_default(960, 1280, CV_8UC3, Scalar::all(90.0)).expect("mat");
    let cases: [(&Mat, f64); 4] = [
        (&Mat::default(), 0.1),
        (&small, 0.2),
        (&colour, 0.3),
        (&good, f64::NAN),
    ];
    for (k, (img, time)) in cases.into_iter().enumerate() {
        let report = t
            .process(img, k as u64 + 1, time)
            .expect("bad frames are reported, not errors");
        assert_eq!(report.fixes.len(), 3);
        assert!(report.fixes.iter().all(|f| f.measured.is_none()));
        assert!(
            report.fixes.iter().all(|f| matches!(
                f.status,
                FixStatus::Missed(MissReason::BadFrame) | FixStatus::Lost(MissReason::BadFrame)
            )),
            "{:?}",
            statuses(report)
        );
    }
    // Four bad frames in a row exceed lost_after_frames (3): every simulator is lost.
    let cfg_lost = cfg.tracking.lost_after_frames;
    assert!(cfg_lost <= 4);
    let report = t.missing_frame(9, 0.3, MissReason::NoFrame);
    assert!(
        report
            .fixes
            .iter()
            .all(|f| matches!(f.status, FixStatus::Lost(_)))
    );
}

#[test]
fn missing_frames_make_simulators_lost_and_reacquired() {
    let cfg = common::config();
    let mut t = common::tracker(&cfg);
    let mut r = common::renderer(&cfg, 6);
    let views = common::three();
    let img = common::frame(&mut r, &views, &[]);
    t.process(&img, 0, 0.0).expect("ok");
    for k in 1..=cfg.tracking.lost_after_frames {
        let report = t.missing_frame(u64::from(k), f64::from(k) / 30.0, MissReason::NoFrame);
        let lost = k >= cfg.tracking.lost_after_frames;
        for f in &report.fixes {
            assert!(f.measured.is_none());
            assert_eq!(
                matches!(f.status, FixStatus::Lost(MissReason::NoFrame)),
                lost,
                "{f:?}"
            );
        }
    }
    let img = common::frame(&mut r, &views, &[]);
    let report = t.process(&img, 9, 9.0 / 30.0).expect("ok");
    assert!(report.full_frame_search);
    assert!(report.fixes.iter().all(|f| f.status == FixStatus::Acquired));
    assert_eq!(assert_only_true_poses(report, &views), 3);
}

#[test]
fn corrupt_and_undecodable_frames_give_no_pose() {
    let cfg = common::config();
    let mut t = common::tracker(&cfg);
    // Pure sensor noise of the right size.
    let mut rng = rig_api::planar::SplitMix64::new(11);
    let noise: Vec<u8> = (0..1280 * 960)
        .map(|_| (rng.next_u64() & 0xff) as u8)
        .collect();
    let img = vision::frame::grey_mat(1280, 960, &noise).expect("mat");
    let report = t.process(&img, 0, 0.0).expect("ok");
    assert_eq!(assert_only_true_poses(report, &[]), 0);

    // A truncated PNG in a frame folder decodes to nothing and is reported as a bad frame.
    let dir = tempfile::tempdir().expect("tempdir");
    std::fs::write(
        dir.path().join("0001.png"),
        b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR\0\0",
    )
    .expect("write");
    let mut source = FrameSource::folder(dir.path(), 30.0, 0.004).expect("folder");
    let frame = source.next_frame().expect("read").expect("one frame");
    assert!(frame.image.empty());
    let report = t
        .process(&frame.image, frame.index, frame.capture_time_s)
        .expect("ok");
    assert!(report.fixes.iter().all(|f| matches!(
        f.status,
        FixStatus::Missed(MissReason::BadFrame) | FixStatus::Lost(MissReason::BadFrame)
    )));
    assert!(source.next_frame().expect("read").is_none());
}

#[test]
fn frame_without_markers_reports_every_simulator_lost() {
    let cfg = common::config();
    let mut t = common::tracker(&cfg);
    let mut r = common::renderer(&cfg, 7);
    let img = common::frame(&mut r, &[], &[]);
    let report = t.process(&img, 0, 0.0).expect("ok");
    assert!(report.full_frame_search);
    for f in &report.fixes {
        assert_eq!(
            f.status,
            FixStatus::Lost(MissReason::TooFewMarkers { seen: 0 })
        );
    }
}

#[test]
fn unknown_ids_are_ignored() {
    let cfg = common::config();
    let mut scene = cfg.clone();
    // A fourth plate the service does not know about.
    let mut stranger = cfg.simulators[0].clone();
    stranger.id = 9;
    for (k, m) in stranger.markers.iter_mut().enumerate() {
        m.id = 40 + k as u32;
    }
    scene.simulators.push(stranger);
    let mut r = CameraRenderer::new(
        &scene,
        CameraModel::from_config(&cfg.camera),
        common::settings(8),
    )
    .expect("renderer");
    let mut views = common::three();
    views.push(SimulatorView::at_rest(9, 2.5, 0.6, 0.0));
    let img = common::frame(&mut r, &views, &[]);
    let mut t = common::tracker(&cfg);
    let report = t.process(&img, 0, 0.0).expect("ok");
    assert_eq!(report.unknown_ids, 4);
    assert_eq!(assert_only_true_poses(report, &views), 3);
}

#[test]
fn duplicate_ids_give_no_pose_for_the_simulators_involved() {
    let cfg = common::config();
    let mut scene = cfg.clone();
    // Simulator 2's plate wrongly carries simulator 1's markers.
    let ids: Vec<u32> = cfg.simulators[0].markers.iter().map(|m| m.id).collect();
    for (m, id) in scene.simulators[1].markers.iter_mut().zip(ids) {
        m.id = id;
    }
    let mut r = CameraRenderer::new(
        &scene,
        CameraModel::from_config(&cfg.camera),
        common::settings(9),
    )
    .expect("renderer");
    let views = common::three();
    let img = common::frame(&mut r, &views, &[]);
    let mut t = common::tracker(&cfg);
    let report = t.process(&img, 0, 0.0).expect("ok");
    assert!(
        matches!(
            report.fixes[0].status,
            FixStatus::Lost(MissReason::DuplicateId { .. })
        ),
        "{:?}",
        statuses(report)
    );
    assert!(matches!(
        report.fixes[1].status,
        FixStatus::Lost(MissReason::TooFewMarkers { seen: 0 })
    ));
    assert_eq!(assert_only_true_poses(report, &views), 1);
}

#[test]
fn marker_half_out_of_view_never_gives_a_wrong_pose() {
    let cfg = common::config();
    let mut r = common::renderer(&cfg, 10);
    let mut none = 0;
    // Slide simulator 1 out past the right edge of the image, 2 cm a frame.
    for k in 0..30u32 {
        let x = 4.9 + 0.02 * f64::from(k);
        let views = [SimulatorView::at_rest(1, x, 1.5, 0.1)];
        let img = common::frame(&mut r, &views, &[]);
        let mut t = common::tracker(&cfg);
        let report = t.process(&img, 0, 0.0).expect("ok");
        if assert_only_true_poses(report, &views) == 0 {
            none += 1;
        }
    }
    assert!(none > 0, "the simulator never left the view");
}

#[test]
fn edge_of_view_marker_is_ignored() {
    // A marker with a corner on the image edge is dropped, not fitted.
    let cfg = common::config();
    let mut r = common::renderer(&cfg, 12);
    let mut t = common::tracker(&cfg);
    let geo = t.geometry().clone();
    // Find x where marker 0's outer corner sits at the right edge.
    let mut x = 4.9;
    while x < 6.0 {
        let m = &cfg.simulators[0].markers[0];
        let right = m
            .corners_m()
            .iter()
            .filter_map(|c| geo.project([x + c[0], 1.5 + c[1], 0.7]))
            .map(|p| p[0])
            .fold(f64::MIN, f64::max);
        if right > 1279.0 - cfg.tracking.edge_margin_px + 1.0 {
            break;
        }
        x += 0.002;
    }
    let views = [SimulatorView::at_rest(1, x, 1.5, 0.0)];
    let img = common::frame(&mut r, &views, &[]);
    let report = t.process(&img, 0, 0.0).expect("ok");
    let fix = report.fixes[0];
    assert!(fix.markers_used < 4, "{fix:?}");
    assert_only_true_poses(report, &views);
}

#[test]
fn simulator_moved_while_not_tracked_is_reacquired_at_its_new_place() {
    let cfg = common::config();
    let mut r = common::renderer(&cfg, 13);
    let mut t = common::tracker(&cfg);
    let before = common::three();
    for k in 0..3u64 {
        let img = common::frame(&mut r, &before, &[]);
        assert_eq!(
            assert_only_true_poses(t.process(&img, k, k as f64 / 30.0).expect("ok"), &before),
            3
        );
    }
    // The camera stops for two seconds while simulator 2 is carried across the floor.
    let mut after = before.clone();
    after[1] = SimulatorView::at_rest(2, 1.4, 2.3, 0.5);
    let img = common::frame(&mut r, &after, &[]);
    let report = t.process(&img, 63, 63.0 / 30.0).expect("ok");
    assert_eq!(assert_only_true_poses(report, &after), 3);
    assert_eq!(report.fixes[1].status, FixStatus::Acquired);

    // Now with no gap: simulator 3 is swapped 0.3 m away between two frames.
    let mut jumped = after.clone();
    jumped[2] = SimulatorView::at_rest(3, 3.7, 1.2, 2.8);
    for k in 64..70u64 {
        let views = if k == 64 { &after } else { &jumped };
        let img = common::frame(&mut r, views, &[]);
        let report = t.process(&img, k, k as f64 / 30.0).expect("ok");
        assert_only_true_poses(report, views);
        if k == 65 {
            assert!(
                matches!(
                    report.fixes[2].status,
                    FixStatus::Lost(MissReason::Jump { .. })
                ),
                "{:?}",
                statuses(report)
            );
        }
        if k == 66 {
            assert_eq!(report.fixes[2].status, FixStatus::Acquired);
        }
    }
}

#[test]
fn occluded_simulator_is_reported_missing_and_the_others_tracked() {
    let cfg = common::config();
    let mut r = common::renderer(&cfg, 14);
    let mut t = common::tracker(&cfg);
    let views = common::three();
    let arm = Occluder {
        centre_m: [views[1].x_m, views[1].y_m],
        radius_m: 0.3,
        height_m: 1.2,
    };
    for k in 0..5u64 {
        let img = common::frame(&mut r, &views, &[arm]);
        let report = t.process(&img, k, k as f64 / 30.0).expect("ok");
        assert!(report.fixes[1].measured.is_none());
        assert!(report.fixes[0].measured.is_some() && report.fixes[2].measured.is_some());
        assert_only_true_poses(report, &views);
    }
}
