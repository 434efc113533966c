//! Time `CameraRenderer::render` against the full-frame reference it replaced, in one run.
//!
//! `cargo run --release -p camera-sim --example render_speed [frames]` renders the same moving
//! scene (three simulators, the camera-in-the-loop settings: 2x2 supersampling, one exposure
//! sample, 0.7 px blur, 2 grey levels of noise) through both paths, alternating, and prints
//! each path's mean time a frame and their ratio. A second pass uses the vision benchmark's
//! heavier settings (4x4 supersampling, three exposure samples).

use camera_sim::{CameraModel, CameraRenderer, RenderSettings, SimulatorView};
use std::path::PathBuf;
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let frames: u32 = match std::env::args().nth(1) {
        Some(a) => a.parse()?,
        None => 30,
    };
    // For profiling the windowed path alone.
    let windowed_only = std::env::var_os("WINDOWED_ONLY").is_some();
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs/vision.toml");
    let (cfg, _) = testbed_config::load_vision(&path)?;
    for (name, supersampling, exposure_samples) in
        [("camera-hil", 2, 1), ("vision benchmark", 4, 3)]
    {
        let settings = RenderSettings {
            noise_sigma_grey: 2.0,
            blur_sigma_px: 0.7,
            supersampling,
            exposure_samples,
            exposure_s: cfg.camera.exposure_ms * 1e-3,
            seed: 5,
        };
        let camera = CameraModel::from_config(&cfg.camera);
        let mut new = CameraRenderer::new(&cfg, camera.clone(), settings.clone())?;
        let mut old = CameraRenderer::new(&cfg, camera, settings)?;
        let (mut t_new, mut t_old) = (0.0, 0.0);
        for k in 0..frames {
            let t = f64::from(k) / 30.0;
            let views: Vec<SimulatorView> = cfg
                .simulators
                .iter()
                .enumerate()
                .map(|(i, s)| {
                    let i = i as f64;
                    SimulatorView {
                        id: s.id,
                        x_m: 1.0 + 1.4 * i + 0.2 * t,
                        y_m: 1.0 + 0.5 * i + 0.1 * t,
                        heading_rad: 0.3 * i + 0.5 * t,
                        vx_m_s: 0.2,
                        vy_m_s: 0.1,
                        yaw_rate_rad_s: 0.5,
                    }
                })
                .collect();
            let a = Instant::now();
            let f = new.render(&views, &[]);
            let b = Instant::now();
            if !windowed_only {
                let g = old.render_reference(&views, &[]);
                assert_eq!(f.pixels.len(), g.pixels.len());
            }
            let c = Instant::now();
            t_new += (b - a).as_secs_f64();
            t_old += (c - b).as_secs_f64();
        }
        let n = f64::from(frames.max(1));
        let a = Instant::now();
        for _ in 0..frames {
            new.render(&[], &[]);
        }
        let m_empty = a.elapsed().as_secs_f64() / n * 1e3;
        let (m_new, m_old) = (t_new / n * 1e3, t_old / n * 1e3);
        println!(
            "{name} ({} simulators, {supersampling}x{supersampling} samples, {exposure_samples} exposure samples, {frames} frames): full-frame reference {m_old:.1} ms, windowed {m_new:.1} ms a frame ({m_empty:.1} ms of it the bare floor, blur and noise), {:.1}x faster",
            cfg.simulators.len(),
            m_old / m_new
        );
    }
    Ok(())
}
