//! The renderer's AprilTag table agrees with OpenCV's 36h11 dictionary, and rendered frames
//! give back the right ids and poses.

mod common;

use camera_sim::tag36h11;
use opencv::aruco;
use opencv::prelude::*;
use std::collections::BTreeSet;
use vision::FixStatus;
use vision::detect::{DetectorSettings, MarkerDetector};

#[test]
fn tag_table_matches_opencv_dictionary_bit_for_bit() {
    let dict =
        aruco::get_predefined_dictionary(aruco::PREDEFINED_DICTIONARY_NAME::DICT_APRILTAG_36h11)
            .expect("dictionary");
    let bytes = dict.bytes_list();
    for id in 0..tag36h11::TAG_COUNT {
        let row = bytes.row(id as i32).expect("row");
        let bits = aruco::Dictionary::get_bits_from_byte_list(&row, 6).expect("bits");
        let cells = tag36h11::cells(id).expect("carried id");
        for r in 0..6 {
            for c in 0..6 {
                let white = *bits.at_2d::<u8>(r as i32, c as i32).expect("bit") != 0;
                assert_eq!(cells[r + 1][c + 1], white, "tag {id} cell ({r}, {c})");
            }
        }
    }
}

fn detected_ids(views: &[camera_sim::SimulatorView], seed: u64) -> Vec<u32> {
    let cfg = common::config();
    let mut r = common::renderer(&cfg, seed);
    let img = common::frame(&mut r, views, &[]);
    let mut det = MarkerDetector::new(DetectorSettings {
        subpix_half_window_px: 2,
    })
    .expect("detector");
    let mut found = Vec::new();
    det.detect(&img, None, &mut found).expect("detect");
    found.iter().map(|d| d.id).collect()
}

#[test]
fn rendered_simulators_give_back_their_ids_once_each() {
    let cfg = common::config();
    let found = detected_ids(&common::three(), 1);
    let unique: BTreeSet<u32> = found.iter().copied().collect();
    assert_eq!(unique.len(), found.len(), "each marker once: {found:?}");
    let sim_ids: BTreeSet<u32> = cfg
        .simulators
        .iter()
        .flat_map(|s| s.markers.iter().map(|m| m.id))
        .collect();
    let floor_ids: BTreeSet<u32> = cfg.floor_markers.iter().map(|m| m.id).collect();
    assert!(sim_ids.is_subset(&unique), "{unique:?}");
    assert!(
        unique
            .iter()
            .all(|id| sim_ids.contains(id) || floor_ids.contains(id))
    );
}

#[test]
fn empty_floor_shows_every_surveyed_marker() {
    let cfg = common::config();
    let found: BTreeSet<u32> = detected_ids(&[], 3).into_iter().collect();
    let floor_ids: BTreeSet<u32> = cfg.floor_markers.iter().map(|m| m.id).collect();
    assert_eq!(found, floor_ids);
}

#[test]
fn poses_from_rendered_frames_are_within_a_millimetre() {
    let cfg = common::config();
    let mut r = common::renderer(&cfg, 2);
    let mut t = common::tracker(&cfg);
    let views = common::three();
    for k in 0..3u64 {
        let img = common::frame(&mut r, &views, &[]);
        let report = t.process(&img, k, k as f64 / 30.0).expect("process");
        for (fix, truth) in report.fixes.iter().zip(&views) {
            assert_eq!(fix.simulator, truth.id);
            assert!(
                matches!(fix.status, FixStatus::Tracked | FixStatus::Acquired),
                "{fix:?}"
            );
            let m = fix.measured.expect("pose").pose;
            let err = (m.x_m - truth.x_m).hypot(m.y_m - truth.y_m);
            let dh = rig_api::planar::wrap_angle(m.heading_rad - truth.heading_rad);
            // Measured: at most 0.25 mm here, 0.30 mm over seeds 1 to 12.
            assert!(err < 1.0e-3, "sim {} off by {:.2} mm", truth.id, err * 1e3);
            assert!(
                dh.abs().to_degrees() < 0.15,
                "sim {} heading off {dh}",
                truth.id
            );
        }
        assert_eq!(
            report.full_frame_search,
            k == 0,
            "tracking after the first frame"
        );
    }
}

#[test]
fn same_frames_give_the_same_reports_bit_for_bit() {
    let cfg = common::config();
    let run = || {
        let mut r = common::renderer(&cfg, 77);
        let mut t = common::tracker(&cfg);
        let mut out = Vec::new();
        for k in 0..4u64 {
            let views: Vec<_> = common::three()
                .into_iter()
                .map(|v| camera_sim::SimulatorView {
                    x_m: v.x_m + 0.003 * k as f64,
                    ..v
                })
                .collect();
            let img = common::frame(&mut r, &views, &[]);
            out.push(t.process(&img, k, k as f64 / 30.0).expect("ok").clone());
        }
        out
    };
    let (a, b) = (run(), run());
    assert_eq!(format!("{a:?}"), format!("{b:?}"));
    assert!(
        a.iter()
            .all(|r| r.fixes.iter().all(|f| f.measured.is_some()))
    );
}
