//! `camera-hil`: fly a scenario in lockstep with the camera in the loop.

use anyhow::{Context, Result};
use camera_hil::{HilSettings, run_hil};
use clap::Parser;
use std::path::{Path, PathBuf};
use testbed_config::VisionConfig;

/// Fly a scenario in lockstep with the camera in the loop: every frame is rendered from the
/// simulated floor, tracked by the position-determination service's tracker, and its fixes
/// reach each simulator's flight software after the rig's camera latency. Writes
/// summary.json, log.mcap and the plots into --out and prints the figures.
#[derive(Parser, Debug)]
#[command(name = "camera-hil")]
struct Cli {
    /// The vision configuration.
    #[arg(long, default_value = "configs/vision.toml")]
    config: PathBuf,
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
    let settings = HilSettings {
        noise_sigma_grey: cli.noise_sigma_grey,
        blur_sigma_px: cli.blur_sigma_px,
        supersampling: cli.supersampling,
        exposure_samples: cli.exposure_samples,
        render_seed: cli.render_seed,
    };
    hil(&cfg, &cli.scenario, &cli.out, cli.seed, &settings)
}

/// Run, then print the runner's and the camera's figures.
fn hil(
    cfg: &VisionConfig,
    scenario: &Path,
    out: &Path,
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
