//! The position-determination service and its calibration and measurement commands.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use std::io::Write;
use std::net::SocketAddr;
use std::path::PathBuf;
use testbed_config::VisionConfig;
use vision::Tracker;
use vision::calibration::{
    calibrate_intrinsics, charuco_board, load_geometry, register_floor, write_floor_registration,
    write_intrinsics,
};
use vision::frame::FrameSource;
use vision::hil::{HilSettings, run_hil};
use vision::output::{OdometrySender, Unsigned};

#[derive(Parser, Debug)]
#[command(
    name = "vision",
    about = "Overhead-camera position determination for the testbed"
)]
struct Cli {
    /// The vision configuration.
    #[arg(long, default_value = "configs/vision.toml")]
    config: PathBuf,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Track the simulators and stream MAVLink ODOMETRY to each one.
    Run {
        #[command(flatten)]
        source: SourceArgs,
        /// Local UDP address to send from.
        #[arg(long, default_value = "0.0.0.0:0")]
        bind: SocketAddr,
        /// MAVLink system id of the ground station.
        #[arg(long, default_value_t = 250)]
        system_id: u8,
    },
    /// Measure a folder of frames offline: one CSV row per frame and simulator.
    Measure {
        /// Folder of frames (read in name order).
        #[arg(long)]
        frames: PathBuf,
        /// CSV to write.
        #[arg(long)]
        out: PathBuf,
    },
    /// Calibrate intrinsics from a folder of ChArUco board images (odd number of rows).
    CalibrateIntrinsics {
        /// Folder of board images.
        #[arg(long)]
        images: PathBuf,
        /// Squares along the board's x.
        #[arg(long, default_value_t = 7)]
        squares_x: i32,
        /// Squares along the board's y (odd on OpenCV 4.6).
        #[arg(long, default_value_t = 5)]
        squares_y: i32,
        /// Square side, m.
        #[arg(long)]
        square_m: f64,
        /// Marker side, m.
        #[arg(long)]
        marker_m: f64,
        /// Intrinsics file to write (OpenCV calibration format, .yml).
        #[arg(long)]
        out: PathBuf,
    },
    /// Find the camera pose from the surveyed floor markers in one image.
    RegisterFloor {
        /// An image of the empty floor.
        #[arg(long)]
        image: PathBuf,
        /// Registration file to write (OpenCV FileStorage, .yml).
        #[arg(long)]
        out: PathBuf,
    },
    /// Fly a scenario in lockstep with the camera in the loop: every frame is rendered from
    /// the simulated floor, tracked by this service's tracker, and its fixes reach each
    /// simulator's flight software after the rig's camera latency. Writes summary.json,
    /// log.mcap and the plots into --out and prints the figures.
    Hil {
        /// The scenario (for instance configs/scenarios/station-keep.toml).
        scenario: PathBuf,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
        /// Override the scenario's seed.
        #[arg(long)]
        seed: Option<u64>,
        /// Seed of the rendered sensor noise (mixed with the scenario's seed).
        #[arg(long, default_value_t = 0)]
        render_seed: u64,
        /// Sensor noise, one sigma, grey levels.
        #[arg(long, default_value_t = 2.0)]
        noise_sigma_grey: f64,
        /// Optical blur, one sigma, px.
        #[arg(long, default_value_t = 0.7)]
        blur_sigma_px: f64,
        /// Sub-pixel samples per pixel side (anti-aliasing; rendering time grows with its
        /// square).
        #[arg(long, default_value_t = 2)]
        supersampling: u32,
        /// Time samples across the exposure (motion blur); 1 freezes the scene at
        /// mid-exposure, which is exact to micrometres at station-keeping speeds.
        #[arg(long, default_value_t = 1)]
        exposure_samples: u32,
    },
}

#[derive(clap::Args, Debug)]
#[group(required = true, multiple = false)]
struct SourceArgs {
    /// V4L2 camera index.
    #[arg(long)]
    camera: Option<i32>,
    /// Video file.
    #[arg(long)]
    video: Option<PathBuf>,
    /// Folder of frames.
    #[arg(long)]
    frames: Option<PathBuf>,
}

fn open_source(cfg: &VisionConfig, s: &SourceArgs) -> Result<FrameSource> {
    let exposure_s = cfg.camera.exposure_ms * 1e-3;
    let rate = cfg.camera.frame_rate_hz;
    Ok(match (s.camera, &s.video, &s.frames) {
        (Some(i), _, _) => FrameSource::camera(i, exposure_s)?,
        (_, Some(v), _) => FrameSource::video(v, rate, exposure_s)?,
        (_, _, Some(f)) => FrameSource::folder(f, rate, exposure_s)?,
        _ => bail!("give --camera, --video or --frames"),
    })
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let (cfg, _) = testbed_config::load_vision(&cli.config)?;
    if let Command::Hil {
        scenario,
        out,
        seed,
        render_seed,
        noise_sigma_grey,
        blur_sigma_px,
        supersampling,
        exposure_samples,
    } = &cli.command
    {
        let settings = HilSettings {
            noise_sigma_grey: *noise_sigma_grey,
            blur_sigma_px: *blur_sigma_px,
            supersampling: *supersampling,
            exposure_samples: *exposure_samples,
            render_seed: *render_seed,
        };
        return hil(&cfg, scenario, out, *seed, &settings);
    }
    let geometry = load_geometry(&cfg)?;
    match cli.command {
        Command::Run {
            source,
            bind,
            system_id,
        } => {
            let mut source = open_source(&cfg, &source)?;
            let targets = cfg
                .simulators
                .iter()
                .map(|s| Ok((s.id, s.udp_target.parse()?)))
                .collect::<Result<Vec<(u8, SocketAddr)>>>()?;
            let mut sender = OdometrySender::new(bind, targets, system_id, Box::new(Unsigned))?;
            let mut tracker = Tracker::new(&cfg, geometry)?;
            while let Some(frame) = source.next_frame()? {
                let report = tracker.process(&frame.image, frame.index, frame.capture_time_s)?;
                sender.send(report)?;
            }
            tracing::info!("frame source ended");
        }
        Command::Measure { frames, out } => {
            let exposure_s = cfg.camera.exposure_ms * 1e-3;
            let mut source = FrameSource::folder(&frames, cfg.camera.frame_rate_hz, exposure_s)?;
            let mut tracker = Tracker::new(&cfg, geometry)?;
            let file = std::fs::File::create(&out)
                .with_context(|| format!("creating {}", out.display()))?;
            let mut csv = std::io::BufWriter::new(file);
            writeln!(
                csv,
                "frame,simulator,x_m,y_m,heading_rad,vx_m_s,vy_m_s,status"
            )?;
            let mut rows = 0u64;
            while let Some(frame) = source.next_frame()? {
                let report = tracker.process(&frame.image, frame.index, frame.capture_time_s)?;
                for fix in &report.fixes {
                    match (fix.measured, fix.filtered) {
                        (Some(m), Some(f)) => writeln!(
                            csv,
                            "{},{},{:.6},{:.6},{:.6},{:.6},{:.6},{}",
                            report.frame_index,
                            fix.simulator,
                            m.pose.x_m,
                            m.pose.y_m,
                            m.pose.heading_rad,
                            f.velocity_m_s[0],
                            f.velocity_m_s[1],
                            fix.status.name()
                        )?,
                        _ => writeln!(
                            csv,
                            "{},{},,,,,,{}",
                            report.frame_index,
                            fix.simulator,
                            fix.status.name()
                        )?,
                    }
                    rows += 1;
                }
            }
            csv.flush()?;
            println!("{rows} rows written to {}", out.display());
        }
        Command::CalibrateIntrinsics {
            images,
            squares_x,
            squares_y,
            square_m,
            marker_m,
            out,
        } => {
            let board = charuco_board(squares_x, squares_y, square_m, marker_m)?;
            let mut source = FrameSource::folder(&images, cfg.camera.frame_rate_hz, 0.0)?;
            let mut frames = Vec::new();
            while let Some(f) = source.next_frame()? {
                frames.push(f.image);
            }
            let cal = calibrate_intrinsics(&frames, &board)?;
            write_intrinsics(&out, &cal)?;
            let k = &cal.camera_matrix;
            println!(
                "intrinsics from {} of {} images: reprojection RMS {:.3} px, fx {:.2} fy {:.2} cx {:.2} cy {:.2} px, distortion {:?}; written to {}",
                cal.views_used,
                frames.len(),
                cal.reprojection_rms_px,
                k[0],
                k[4],
                k[2],
                k[5],
                cal.distortion,
                out.display()
            );
        }
        Command::Hil { .. } => {}
        Command::RegisterFloor { image, out } => {
            let img = opencv::imgcodecs::imread(&image, opencv::imgcodecs::IMREAD_GRAYSCALE)?;
            if opencv::prelude::MatTraitConst::empty(&img) {
                bail!("cannot read {}", image.display());
            }
            let reg = register_floor(&cfg, &geometry, &img)?;
            write_floor_registration(&out, &reg)?;
            let c = reg.geometry.centre_m;
            println!(
                "floor registered from {} markers: reprojection RMS {:.3} px, camera at ({:.4}, {:.4}, {:.4}) m; written to {}",
                reg.markers_used,
                reg.reprojection_rms_px,
                c.x,
                c.y,
                c.z,
                out.display()
            );
        }
    }
    Ok(())
}

/// The `hil` command: run, then print the runner's and the camera's figures.
fn hil(
    cfg: &VisionConfig,
    scenario: &std::path::Path,
    out: &std::path::Path,
    seed: Option<u64>,
    settings: &HilSettings,
) -> Result<()> {
    // One OpenCV thread: lockstep runs share the host, and timing figures stay comparable.
    opencv::core::set_num_threads(1)?;
    let mut loaded = testbed_config::load_scenario(scenario)
        .with_context(|| format!("loading {}", scenario.display()))?;
    if let Some(seed) = seed {
        loaded.scenario.seed = seed;
    }
    let mut reported = 0u32;
    let output = run_hil(&loaded, cfg, settings, out, &mut |f| {
        let tenth = (f * 10.0).floor() as u32;
        if tenth > reported {
            reported = tenth;
            eprintln!("{:>3} % simulated", tenth * 10);
        }
    })
    .with_context(|| format!("camera-in-the-loop run of {}", scenario.display()))?;
    let s = &output.run.summary;
    let c = &output.camera;
    println!(
        "{} with the camera in the loop: {:.1} s simulated in {:.1} s, {} cycles, {} overruns",
        s.scenario, s.sim_time_s, s.wall_time_s, s.cycles, s.overruns
    );
    let per_frame_ms = |wall_s: f64| wall_s * 1e3 / c.frames.max(1) as f64;
    println!(
        "  camera: {} frames ({} unusable), {:.1} ms render + {:.2} ms tracking per frame, {} fixes dropped untaken",
        c.frames,
        c.frames_failed,
        per_frame_ms(c.render_wall_s),
        per_frame_ms(c.track_wall_s),
        c.fixes_overflowed
    );
    for (id, queued, missed) in &c.per_simulator {
        println!(
            "  simulator {id}: {queued} fixes from the tracker, {missed} frames without a pose"
        );
    }
    for sim in &s.simulators {
        println!(
            "  simulator {}: pos_err_rms_m {:.5}, pos_err_max_m {:.5}, heading_err_rms_rad {:.5}, heading_err_max_rad {:.5}; {} floor contact(s); safe mode {}; fixes used {}, rejected {}",
            sim.id,
            sim.pos_err_rms_m,
            sim.pos_err_max_m,
            sim.heading_err_rms_rad,
            sim.heading_err_max_rad,
            sim.floor_contacts,
            sim.safe_mode.as_deref().unwrap_or("never"),
            sim.fixes_used,
            sim.fixes_rejected
        );
    }
    for f in &output.run.files {
        println!("  wrote {}", f.display());
    }
    Ok(())
}
