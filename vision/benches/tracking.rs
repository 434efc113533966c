//! The position-determination benchmark on rendered frames: accuracy against exact ground
//! truth, the per-frame time with tracking, and the speed-up over full-frame detection on
//! the same frames, measured in the same run on one core.
//!
//! Run: `cargo bench -p vision --bench tracking` (add `-- --sequences N --frames M` to change
//! the run; defaults 12 x 25; `--rig FILE` for another rig file, `--seed N`).

use camera_sim::{CameraModel, CameraRenderer, RenderSettings, SimulatorView};
use opencv::core::set_num_threads;
use rig_api::planar::SplitMix64;
use std::path::PathBuf;
use std::time::Instant;
use vision::{CameraGeometry, Tracker};

/// Benchmark degradation fixed by the issue: noise sigma 2 grey levels, 0.7 px blur.
const NOISE_SIGMA_GREY: f64 = 2.0;
const BLUR_SIGMA_PX: f64 = 0.7;
/// Simulator motion within a sequence: slow drift, as in station keeping and deployment.
const MAX_SPEED_M_S: f64 = 0.15;
const MAX_YAW_RATE_RAD_S: f64 = 0.3;
/// Closest two simulator centres may be, m (their plates must not overlap).
const MIN_SEPARATION_M: f64 = 0.9;

struct Args {
    rig: Option<PathBuf>,
    sequences: u32,
    frames: u32,
    seed: u64,
}

fn parse_args() -> Args {
    let mut a = Args {
        rig: None,
        sequences: 12,
        frames: 25,
        seed: 2026,
    };
    let argv: Vec<String> = std::env::args().collect();
    let mut i = 1;
    while i < argv.len() {
        let value = argv.get(i + 1).and_then(|v| v.parse::<u64>().ok());
        match (argv[i].as_str(), value) {
            ("--sequences", Some(v)) => a.sequences = v as u32,
            ("--frames", Some(v)) => a.frames = v as u32,
            ("--seed", Some(v)) => a.seed = v,
            ("--rig", _) => a.rig = argv.get(i + 1).map(PathBuf::from),
            _ => {}
        }
        i += 1;
    }
    a
}

fn random_scene(
    rng: &mut SplitMix64,
    ids: &[u8],
    floor: [f64; 2],
    margin: f64,
) -> Vec<SimulatorView> {
    loop {
        let views: Vec<SimulatorView> = ids
            .iter()
            .map(|&id| {
                let x = margin + rng.uniform() * (floor[0] - 2.0 * margin);
                let y = margin + rng.uniform() * (floor[1] - 2.0 * margin);
                let h = (rng.uniform() * 2.0 - 1.0) * std::f64::consts::PI;
                let speed = rng.uniform() * MAX_SPEED_M_S;
                let dir = rng.uniform() * std::f64::consts::TAU;
                SimulatorView {
                    id,
                    x_m: x,
                    y_m: y,
                    heading_rad: h,
                    vx_m_s: speed * dir.cos(),
                    vy_m_s: speed * dir.sin(),
                    yaw_rate_rad_s: (rng.uniform() * 2.0 - 1.0) * MAX_YAW_RATE_RAD_S,
                }
            })
            .collect();
        let apart = views.iter().enumerate().all(|(i, a)| {
            views[i + 1..]
                .iter()
                .all(|b| (a.x_m - b.x_m).hypot(a.y_m - b.y_m) >= MIN_SEPARATION_M)
        });
        if apart {
            return views;
        }
    }
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        f64::NAN
    } else {
        v[v.len() / 2]
    }
}

#[derive(Default)]
struct Errors {
    sq_pos: f64,
    max_pos: f64,
    sq_heading: f64,
    n: u64,
}

impl Errors {
    fn add(&mut self, pos: f64, heading: f64) {
        self.sq_pos += pos * pos;
        self.max_pos = self.max_pos.max(pos);
        self.sq_heading += heading * heading;
        self.n += 1;
    }
    fn rms_pos_mm(&self) -> f64 {
        (self.sq_pos / self.n.max(1) as f64).sqrt() * 1e3
    }
    fn rms_heading_deg(&self) -> f64 {
        (self.sq_heading / self.n.max(1) as f64).sqrt().to_degrees()
    }
}

fn main() -> anyhow::Result<()> {
    let args = parse_args();
    set_num_threads(1)?;
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs/vision.toml");
    let (cfg, _) = testbed_config::load_vision(&path)?;
    let rig_path = args
        .rig
        .clone()
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs/rig.toml"));
    let (rig, _) = testbed_config::load_rig(&rig_path)?;
    let floor = [rig.floor.length_x_m, rig.floor.width_y_m];
    let margin = rig.body.half_size_m;

    let exposure_s = cfg.camera.exposure_ms * 1e-3;
    let mut renderer = CameraRenderer::new(
        &cfg,
        CameraModel::from_config(&cfg.camera),
        RenderSettings {
            noise_sigma_grey: NOISE_SIGMA_GREY,
            blur_sigma_px: BLUR_SIGMA_PX,
            supersampling: 4,
            exposure_samples: 3,
            exposure_s,
            seed: args.seed,
        },
    )?;
    let geometry = CameraGeometry::nominal(&cfg.camera);
    let mut tracking = Tracker::new(&cfg, geometry.clone())?;
    let mut full = Tracker::new(&cfg, geometry)?;
    full.set_full_frame_only(true);

    let ids: Vec<u8> = cfg.simulators.iter().map(|s| s.id).collect();
    let period = 1.0 / cfg.camera.frame_rate_hz;
    let mut rng = SplitMix64::new(args.seed ^ 0x5eed);
    let (mut t_track, mut t_full) = (Vec::new(), Vec::new());
    let (mut err_track, mut err_full) = (Errors::default(), Errors::default());
    let (mut expected, mut detected, mut frames) = (0u64, 0u64, 0u64);

    println!(
        "vision benchmark: {} sequences x {} frames, {} x {} px, camera {:.2} m up, noise {} grey, blur {} px, one core",
        args.sequences,
        args.frames,
        cfg.camera.width_px,
        cfg.camera.height_px,
        cfg.camera.position_m[2],
        NOISE_SIGMA_GREY,
        BLUR_SIGMA_PX
    );
    for _ in 0..args.sequences {
        let start = random_scene(&mut rng, &ids, floor, margin);
        tracking.reset();
        for k in 0..args.frames {
            let t = f64::from(k) * period;
            let views: Vec<SimulatorView> = start
                .iter()
                .map(|v| SimulatorView {
                    x_m: v.x_m + v.vx_m_s * t,
                    y_m: v.y_m + v.vy_m_s * t,
                    heading_rad: v.heading_rad + v.yaw_rate_rad_s * t,
                    ..*v
                })
                .collect();
            let f = renderer.render(&views, &[]);
            let img = vision::frame::grey_mat(f.width, f.height, &f.pixels)?;
            frames += 1;

            let t0 = Instant::now();
            let report = tracking.process(&img, frames, t)?;
            let dt = t0.elapsed().as_secs_f64();
            // The first frame of a sequence is an acquisition; the tracked time is the rest.
            if k > 0 {
                t_track.push(dt * 1e3);
            }
            for (fix, truth) in report.fixes.iter().zip(&views) {
                expected += 1;
                if let Some(m) = fix.measured {
                    detected += 1;
                    let e = (m.pose.x_m - truth.x_m).hypot(m.pose.y_m - truth.y_m);
                    let h = rig_api::planar::wrap_angle(m.pose.heading_rad - truth.heading_rad);
                    err_track.add(e, h);
                }
            }

            let t0 = Instant::now();
            let report = full.process(&img, frames, t)?;
            if k > 0 {
                t_full.push(t0.elapsed().as_secs_f64() * 1e3);
            }
            for (fix, truth) in report.fixes.iter().zip(&views) {
                if let Some(m) = fix.measured {
                    let e = (m.pose.x_m - truth.x_m).hypot(m.pose.y_m - truth.y_m);
                    let h = rig_api::planar::wrap_angle(m.pose.heading_rad - truth.heading_rad);
                    err_full.add(e, h);
                }
            }
        }
    }
    let med_track = median(&mut t_track);
    let med_full = median(&mut t_full);
    let detection_pct = 100.0 * detected as f64 / expected.max(1) as f64;
    let speedup = med_full / med_track;
    println!("frames: {frames}, simulator views: {expected}");
    println!(
        "tracking:   position RMS {:.3} mm, max {:.3} mm, heading RMS {:.4} deg, detected {:.1} %",
        err_track.rms_pos_mm(),
        err_track.max_pos * 1e3,
        err_track.rms_heading_deg(),
        detection_pct
    );
    println!(
        "full frame: position RMS {:.3} mm, max {:.3} mm, heading RMS {:.4} deg",
        err_full.rms_pos_mm(),
        err_full.max_pos * 1e3,
        err_full.rms_heading_deg()
    );
    println!(
        "median per-frame time: tracking {med_track:.2} ms, full frame {med_full:.2} ms, speed-up {speedup:.1}x"
    );
    let checks = [
        ("position RMS <= 1 mm", err_track.rms_pos_mm() <= 1.0),
        ("position max <= 3 mm", err_track.max_pos * 1e3 <= 3.0),
        ("heading RMS <= 0.1 deg", err_track.rms_heading_deg() <= 0.1),
        ("100 % detected", detected == expected),
        ("tracking median <= 5 ms", med_track <= 5.0),
        ("speed-up >= 3x", speedup >= 3.0),
    ];
    let mut all = true;
    for (what, ok) in checks {
        println!("  [{}] {what}", if ok { "pass" } else { "FAIL" });
        all &= ok;
    }
    if !all {
        std::process::exit(1);
    }
    Ok(())
}
