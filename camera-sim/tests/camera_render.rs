//! The camera renderer: repeatable, geometrically exact, with the noise and blur asked for.

use camera_sim::{CameraModel, CameraRenderer, GreyFrame, Occluder, RenderSettings, SimulatorView};
use std::path::PathBuf;
use testbed_config::VisionConfig;

fn config() -> VisionConfig {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs/vision.toml");
    testbed_config::load_vision(&path)
        .expect("vision.toml loads")
        .0
}

fn renderer(cfg: &VisionConfig, noise: f64, blur: f64, seed: u64) -> CameraRenderer {
    let settings = RenderSettings {
        noise_sigma_grey: noise,
        blur_sigma_px: blur,
        supersampling: 3,
        exposure_samples: 1,
        exposure_s: 0.004,
        seed,
    };
    CameraRenderer::new(cfg, CameraModel::from_config(&cfg.camera), settings).expect("renderer")
}

fn at(f: &GreyFrame, px: [f64; 2]) -> u8 {
    let (u, v) = (px[0].round() as usize, px[1].round() as usize);
    f.pixels[v * f.width as usize + u]
}

#[test]
fn same_seed_gives_the_same_frame_bit_for_bit() {
    let cfg = config();
    let views = [SimulatorView::at_rest(1, 2.0, 1.5, 0.4)];
    let a = renderer(&cfg, 2.0, 0.7, 9).render(&views, &[]);
    let b = renderer(&cfg, 2.0, 0.7, 9).render(&views, &[]);
    let c = renderer(&cfg, 2.0, 0.7, 10).render(&views, &[]);
    assert_eq!(a, b);
    assert_ne!(a, c);
    assert_eq!(
        a.pixels.len(),
        (cfg.camera.width_px * cfg.camera.height_px) as usize
    );
}

#[test]
fn markers_land_where_the_camera_model_projects_them() {
    let cfg = config();
    let mut r = renderer(&cfg, 0.0, 0.0, 1);
    let view = SimulatorView::at_rest(1, 3.1, 1.2, 0.0);
    let f = r.render(&[view], &[]);
    let cam = r.camera().clone();
    let m = &cfg.simulators[0].markers[0];
    let h = cfg.simulators[0].marker_height_m;
    let cell = m.size_m / 8.0;
    // Centre of the top-left border cell is black; half a cell outside the marker is the plate.
    let inside = [
        view.x_m + m.position_m[0] - m.size_m / 2.0 + cell / 2.0,
        view.y_m + m.position_m[1] + m.size_m / 2.0 - cell / 2.0,
        h,
    ];
    let outside = [inside[0] - cell, inside[1] + cell, h];
    assert!(at(&f, cam.project(inside).expect("in view")) < 40);
    assert!(at(&f, cam.project(outside).expect("in view")) > 180);
    // The floor far from anything is the floor grey.
    assert!((60..=80).contains(&at(&f, cam.project([0.8, 1.5, 0.0]).expect("in view"))));
}

#[test]
fn sensor_noise_has_the_configured_sigma() {
    let cfg = config();
    let f = renderer(&cfg, 2.0, 0.0, 3).render(&[], &[]);
    // A patch of bare floor near the image centre.
    let w = f.width as usize;
    let vals: Vec<f64> = (400..440)
        .flat_map(|v| (600..680).map(move |u| (u, v)))
        .map(|(u, v)| f64::from(f.pixels[v * w + u]))
        .collect();
    let mean = vals.iter().sum::<f64>() / vals.len() as f64;
    let sd = (vals.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / vals.len() as f64).sqrt();
    assert!((sd - 2.0).abs() < 0.2, "noise sigma {sd}");
}

#[test]
fn occluders_and_motion_change_the_picture() {
    let cfg = config();
    let still = SimulatorView::at_rest(1, 2.5, 1.5, 0.0);
    let moving = SimulatorView {
        vx_m_s: 2.0,
        ..still
    };
    let mut fast = CameraRenderer::new(
        &cfg,
        CameraModel::from_config(&cfg.camera),
        RenderSettings {
            noise_sigma_grey: 0.0,
            blur_sigma_px: 0.0,
            supersampling: 2,
            exposure_samples: 8,
            exposure_s: 0.02,
            seed: 1,
        },
    )
    .expect("renderer");
    let sharp = fast.render(&[still], &[]);
    let smeared = fast.render(&[moving], &[]);
    assert_ne!(
        sharp, smeared,
        "motion during the exposure blurs the markers"
    );
    let arm = Occluder {
        centre_m: [2.5, 1.5],
        radius_m: 0.2,
        height_m: 1.5,
    };
    let hidden = fast.render(&[still], &[arm]);
    let centre = fast.camera().project([2.5, 1.5, 1.5]).expect("in view");
    assert!(at(&hidden, centre) < 50);
}

#[test]
fn bad_settings_are_refused() {
    let cfg = config();
    let bad = RenderSettings {
        noise_sigma_grey: f64::NAN,
        blur_sigma_px: 0.0,
        supersampling: 2,
        exposure_samples: 1,
        exposure_s: 0.0,
        seed: 0,
    };
    assert!(CameraRenderer::new(&cfg, CameraModel::from_config(&cfg.camera), bad).is_err());
    let mut unknown = cfg.clone();
    unknown.simulators[0].markers[0].id = 500;
    let ok = RenderSettings {
        noise_sigma_grey: 0.0,
        blur_sigma_px: 0.0,
        supersampling: 2,
        exposure_samples: 1,
        exposure_s: 0.0,
        seed: 0,
    };
    assert!(CameraRenderer::new(&unknown, CameraModel::from_config(&cfg.camera), ok).is_err());
}

fn settings(noise: f64, supersampling: u32, exposure_samples: u32) -> RenderSettings {
    blurred(noise, 0.7, supersampling, exposure_samples)
}

fn blurred(noise: f64, blur: f64, supersampling: u32, exposure_samples: u32) -> RenderSettings {
    RenderSettings {
        noise_sigma_grey: noise,
        blur_sigma_px: blur,
        supersampling,
        exposure_samples,
        exposure_s: 0.02,
        seed: 4,
    }
}

/// Scenes that exercise the windows: three simulators apart, two whose windows overlap, one
/// half out of the image (clipped windows), an occluder over a plate, and motion blur.
fn scenes() -> Vec<(Vec<SimulatorView>, Vec<Occluder>)> {
    let moving = |id, x, y, h| SimulatorView {
        vx_m_s: 0.6,
        vy_m_s: -0.3,
        yaw_rate_rad_s: 1.5,
        ..SimulatorView::at_rest(id, x, y, h)
    };
    vec![
        (
            vec![
                SimulatorView::at_rest(1, 1.0, 1.0, 0.3),
                SimulatorView::at_rest(2, 2.5, 1.8, -1.2),
                SimulatorView::at_rest(3, 4.0, 1.2, 2.6),
            ],
            vec![],
        ),
        (
            vec![moving(1, 2.0, 1.5, 0.1), moving(2, 2.55, 1.7, 0.9)],
            vec![Occluder {
                centre_m: [2.2, 1.6],
                radius_m: 0.12,
                height_m: 1.4,
            }],
        ),
        (
            vec![
                moving(3, -0.2, 0.1, 0.7),
                SimulatorView::at_rest(1, 5.1, 3.0, 0.0),
            ],
            vec![],
        ),
        // Plate corners pointing at the window's edges, where the blur reaches furthest out.
        (
            vec![
                SimulatorView::at_rest(1, 1.2, 2.2, std::f64::consts::FRAC_PI_4),
                SimulatorView::at_rest(2, 3.8, 0.8, -std::f64::consts::FRAC_PI_4),
                SimulatorView::at_rest(3, 2.5, 1.5, 3.0 * std::f64::consts::FRAC_PI_4),
            ],
            vec![],
        ),
    ]
}

#[test]
fn windowed_frames_equal_the_full_frame_reference_bit_for_bit() {
    let cfg = config();
    // The camera-in-the-loop settings, motion blur, and a blur reaching well out of the
    // windows.
    for (blur, supersampling, exposure_samples) in [(0.7, 2, 1), (0.7, 2, 3), (2.5, 1, 1)] {
        let s = blurred(0.0, blur, supersampling, exposure_samples);
        let camera = CameraModel::from_config(&cfg.camera);
        let mut new = CameraRenderer::new(&cfg, camera.clone(), s.clone()).expect("renderer");
        let mut old = CameraRenderer::new(&cfg, camera, s).expect("renderer");
        // The same renderer through every scene in turn: each frame's windows must be undone
        // before the next.
        for _ in 0..2 {
            for (k, (views, occluders)) in scenes().iter().enumerate() {
                let a = new.render(views, occluders);
                let b = old.render_reference(views, occluders);
                let differing = a
                    .pixels
                    .iter()
                    .zip(&b.pixels)
                    .filter(|(x, y)| x != y)
                    .count();
                assert_eq!(
                    differing, 0,
                    "scene {k}, blur {blur} px, {supersampling}x{supersampling} samples, {exposure_samples} exposure samples"
                );
            }
        }
        // An empty frame after all that is the bare floor.
        assert_eq!(new.render(&[], &[]), old.render_reference(&[], &[]));
    }
}

/// Mean, sigma and correlation of two noise images.
fn noise_stats(a: &[f64], b: &[f64]) -> (f64, f64, f64) {
    let n = a.len() as f64;
    let mean = a.iter().sum::<f64>() / n;
    let sd = (a.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
    let mean_b = b.iter().sum::<f64>() / n;
    let sd_b = (b.iter().map(|x| (x - mean_b).powi(2)).sum::<f64>() / n).sqrt();
    let cov = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - mean) * (y - mean_b))
        .sum::<f64>()
        / n;
    (mean, sd, cov / (sd * sd_b))
}

#[test]
fn windowed_noise_keeps_its_statistics_in_the_windows_and_over_time() {
    let cfg = config();
    let camera = CameraModel::from_config(&cfg.camera);
    let mut clean = CameraRenderer::new(&cfg, camera.clone(), settings(0.0, 2, 1)).expect("r");
    let mut noisy = CameraRenderer::new(&cfg, camera, settings(2.0, 2, 1)).expect("r");
    let views = [SimulatorView::at_rest(2, 2.5, 1.5, 0.5)];
    let truth = clean.render(&views, &[]);
    let centre = clean.camera().project([2.5, 1.5, 0.3]).expect("in view");
    let w = truth.width as usize;
    // Pixels of the simulator's window mid-grey enough that the noise is never clipped.
    let window: Vec<usize> = (centre[1] as usize - 60..centre[1] as usize + 60)
        .flat_map(|v| (centre[0] as usize - 60..centre[0] as usize + 60).map(move |u| v * w + u))
        .filter(|&i| (15..=240).contains(&truth.pixels[i]))
        .collect();
    assert!(window.len() > 8000, "{} usable pixels", window.len());
    let residual = |f: &GreyFrame, shift: usize| -> Vec<f64> {
        window
            .iter()
            .map(|&i| f64::from(f.pixels[i + shift]) - f64::from(truth.pixels[i + shift]))
            .collect()
    };
    let first = noisy.render(&views, &[]);
    let second = noisy.render(&views, &[]);
    let (mean, sd, over_time) = noise_stats(&residual(&first, 0), &residual(&second, 0));
    // Quantising the noisy level adds 1/12 of a grey level squared.
    let expected = (4.0f64 + 1.0 / 12.0).sqrt();
    assert!(mean.abs() < 0.1, "noise mean {mean}");
    assert!((sd - expected).abs() < 0.15, "noise sigma {sd}");
    assert!(
        over_time.abs() < 0.05,
        "frame-to-frame correlation {over_time}"
    );
    let (_, _, across) = noise_stats(&residual(&first, 0), &residual(&first, 1));
    assert!(across.abs() < 0.05, "neighbour correlation {across}");
}
