//! The position-determination service and its calibration and measurement commands.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use ground_link::signing::{LinkKey, SigningSettings};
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
use vision::output::{
    COMPONENT_VISUAL_INERTIAL_ODOMETRY, MessageEncoder, OdometrySender, Signed, Unsigned,
};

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
        /// MAVLink system id of the ground station (the simulators' `ground_system_id`).
        #[arg(long, default_value_t = 250)]
        system_id: u8,
        /// MAVLink component id of the ground station (the simulators'
        /// `ground_component_id`).
        #[arg(long, default_value_t = COMPONENT_VISUAL_INERTIAL_ODOMETRY)]
        component_id: u8,
        /// Sign everything sent and answer only signed TIMESYNC requests, with the shared
        /// MAVLink 2 signing key in this file (64 hex digits, mode 0600).
        #[arg(long)]
        key_file: Option<PathBuf>,
        /// MAVLink signing link id of this side (with --key-file).
        #[arg(long, requires = "key_file", default_value_t = DEFAULT_LINK_ID)]
        link_id: u8,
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
}

/// The ground station's signing link id, as in ground-link's README (simulators use 10 + id).
const DEFAULT_LINK_ID: u8 = 1;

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
    /// Unix stream socket of a renderer's frame stream (docs/camera-stream.md).
    #[arg(long)]
    stream: Option<PathBuf>,
}

fn open_source(cfg: &VisionConfig, s: &SourceArgs) -> Result<FrameSource> {
    let exposure_s = cfg.camera.exposure_ms * 1e-3;
    let rate = cfg.camera.frame_rate_hz;
    Ok(match (s.camera, &s.video, &s.frames, &s.stream) {
        (Some(i), _, _, _) => FrameSource::camera(i, exposure_s)?,
        (_, Some(v), _, _) => FrameSource::video(v, rate, exposure_s)?,
        (_, _, Some(f), _) => FrameSource::folder(f, rate, exposure_s)?,
        (_, _, _, Some(p)) => FrameSource::stream(p)?,
        _ => bail!("give --camera, --video, --frames or --stream"),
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
    let geometry = load_geometry(&cfg)?;
    match cli.command {
        Command::Run {
            source,
            bind,
            system_id,
            component_id,
            key_file,
            link_id,
        } => {
            // The key first: a bad key file stops the run before any camera is opened.
            let encoder: Box<dyn MessageEncoder> = match &key_file {
                Some(path) => {
                    let key = LinkKey::load(path)?;
                    tracing::info!(key_file = %path.display(), link_id, "signing on");
                    Box::new(Signed::new(&SigningSettings { key, link_id }))
                }
                None => Box::new(Unsigned),
            };
            let mut source = open_source(&cfg, &source)?;
            let targets = cfg
                .simulators
                .iter()
                .map(|s| Ok((s.id, s.udp_target.parse()?)))
                .collect::<Result<Vec<(u8, SocketAddr)>>>()?;
            let mut sender = OdometrySender::new(bind, targets, system_id, encoder)?
                .with_component_id(component_id);
            // TIMESYNC only means something on the clock the capture times are on: a camera's
            // or a stream's; a replayed video or folder is stamped from frame 0.
            let timesync = if source.on_monotonic_clock() {
                Some(sender.answer_timesync(camera_sim::stream::monotonic_now_ns)?)
            } else {
                tracing::info!("replayed frames: TIMESYNC is not answered");
                None
            };
            tracing::info!(
                bind = %sender.local_addr()?,
                system_id,
                component_id,
                "sending ODOMETRY"
            );
            let mut tracker = Tracker::new(&cfg, geometry)?;
            while let Some(frame) = source.next_frame()? {
                let report = tracker.process(&frame.image, frame.index, frame.capture_time_s)?;
                sender.send(report)?;
            }
            tracing::info!("frame source ended");
            if let (Some(_), Some(timesync)) = (&key_file, &timesync) {
                let refused = timesync.signing_refusals();
                tracing::info!(
                    unsigned = refused.unsigned,
                    bad_signature = refused.bad_signature,
                    replay = refused.replay,
                    "TIMESYNC frames refused by signature check"
                );
            }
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
