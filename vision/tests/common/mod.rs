//! Shared set-up: the shipped vision config, a renderer on its nominal camera, and frames
//! as OpenCV matrices.
#![allow(dead_code)]

use camera_sim::{CameraModel, CameraRenderer, Occluder, RenderSettings, SimulatorView};
use opencv::core::Mat;
use std::path::PathBuf;
use testbed_config::VisionConfig;
use vision::{CameraGeometry, Tracker};

pub fn config() -> VisionConfig {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs/vision.toml");
    testbed_config::load_vision(&path)
        .expect("vision.toml loads")
        .0
}

/// The benchmark's degradation: sigma 2 grey levels of noise and 0.7 px of blur.
pub fn settings(seed: u64) -> RenderSettings {
    RenderSettings {
        noise_sigma_grey: 2.0,
        blur_sigma_px: 0.7,
        supersampling: 4,
        exposure_samples: 1,
        exposure_s: 0.004,
        seed,
    }
}

pub fn renderer(config: &VisionConfig, seed: u64) -> CameraRenderer {
    CameraRenderer::new(
        config,
        CameraModel::from_config(&config.camera),
        settings(seed),
    )
    .expect("renderer builds")
}

pub fn tracker(config: &VisionConfig) -> Tracker {
    Tracker::new(config, CameraGeometry::nominal(&config.camera)).expect("tracker builds")
}

pub fn frame(r: &mut CameraRenderer, views: &[SimulatorView], occluders: &[Occluder]) -> Mat {
    let f = r.render(views, occluders);
    vision::frame::grey_mat(f.width, f.height, &f.pixels).expect("frame converts")
}

/// Three simulators well inside the floor.
pub fn three() -> Vec<SimulatorView> {
    vec![
        SimulatorView::at_rest(1, 1.2, 1.0, 0.3),
        SimulatorView::at_rest(2, 2.6, 2.1, -1.9),
        SimulatorView::at_rest(3, 4.0, 1.1, 2.8),
    ]
}
