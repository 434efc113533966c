//! The reel bench: one simulator held fixed, its tether tied to an anchor through a spring.
//! A tension step, a half-cosine profile, then the anchor jumps toward the reel and the tether
//! goes slack. Run in process (lockstep, the tension-loop step called directly on the twin's
//! registers) or over a pseudo-terminal (the real driver, real serial path, real time, against
//! the served twin). Both produce the same figures from the twin's true state.

use crate::reel::load::SpringAnchor;
use crate::reel::lockstep::LockstepReel;
use crate::reel::slave::{ServedTwin, SlaveError};
use crate::reel::twin::{OuterLoad, ReelTwin, TwinTruth};
use plot_kit::plotters::style::{BLACK, BLUE, RED};
use plot_kit::{Chart, Figure, LegendPosition, Line, PlotError, RGBColor};
use reel_driver::driver::{DriverError, LinkStats, ReelDriver};
use rig_api::{Reel, ReelMode, ReelSetpoint};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use testbed_config::LoadedScenario;
use testbed_config::reel::ReelBench;

/// How the flight code reaches the twin.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BenchTransport {
    /// The tension loop steps the twin in process, lockstep and deterministic.
    InProcess,
    /// The real driver over a pseudo-terminal to the served twin, in real time.
    Pty,
}

/// The bench figures of one simulator (summary.json's `reel` object).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct ReelFigures {
    /// Peak overshoot of the step, % of the step size.
    pub step_overshoot_pct: f64,
    /// Time from the step until the tension stays within the settling band, s.
    pub step_settle_s: f64,
    /// RMS of true tension minus the half-cosine profile, N.
    #[serde(rename = "profile_rms_err_N")]
    pub profile_rms_err_n: f64,
    /// Lowest true inner tension over the whole run, N.
    #[serde(rename = "min_inner_tension_N")]
    pub min_inner_tension_n: f64,
    /// Slack events the tension loop detected.
    pub slack_events: u32,
    /// Failed Modbus requests (always 0 in process).
    pub link_errors: u32,
}

/// What a bench run produced.
#[derive(Clone, Debug)]
pub struct BenchReport {
    /// Figures per simulator on the bench.
    pub per_simulator: Vec<(u8, ReelFigures)>,
    /// The transport used.
    pub transport: BenchTransport,
    /// The twin's true state, every loop period.
    pub truth: Vec<TwinTruth>,
    /// The plots written.
    pub plots: Vec<PathBuf>,
    /// The driver's link statistics (pty runs only).
    pub link_stats: Option<LinkStats>,
}

/// Why the bench could not run.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BenchError {
    /// The scenario has no `[reel_bench]`, or the rig or gains have no `[reel]`.
    #[error("not a reel bench: {0}")]
    NotConfigured(&'static str),
    /// The served twin failed.
    #[error(transparent)]
    Slave(#[from] SlaveError),
    /// The driver failed.
    #[error(transparent)]
    Driver(#[from] DriverError),
    /// The output directory could not be written.
    #[error("cannot write {path}: {reason}")]
    Output {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

/// The commanded tension at `t_s`: step, hold, half-cosine, hold.
pub fn bench_setpoint_n(b: &ReelBench, t_s: f64) -> f64 {
    let end = b.profile_start_s + b.profile_duration_s;
    if t_s < b.step_at_s {
        b.step_from_n
    } else if t_s < b.profile_start_s {
        b.step_to_n
    } else if t_s < end {
        let phase = std::f64::consts::PI * (t_s - b.profile_start_s) / b.profile_duration_s;
        0.5 * (b.step_to_n + b.profile_to_n) + 0.5 * (b.step_to_n - b.profile_to_n) * phase.cos()
    } else {
        b.profile_to_n
    }
}

/// The figures from the true state. `slack_events` and `link_errors` come from the loop.
pub fn figures(
    b: &ReelBench,
    truth: &[TwinTruth],
    slack_events: u32,
    link_errors: u32,
) -> ReelFigures {
    let step = b.step_to_n - b.step_from_n;
    let in_step = truth
        .iter()
        .filter(|s| s.time_s >= b.step_at_s && s.time_s < b.profile_start_s);
    let peak = in_step
        .clone()
        .map(|s| (s.outer_tension_n - b.step_to_n) * step.signum())
        .fold(0.0_f64, f64::max);
    let band = b.settle_band_pct / 100.0 * step.abs();
    let last_outside = in_step
        .filter(|s| (s.outer_tension_n - b.step_to_n).abs() > band)
        .map(|s| s.time_s)
        .fold(b.step_at_s, f64::max);
    let profile_end = b.profile_start_s + b.profile_duration_s;
    let (sum, n) = truth
        .iter()
        .filter(|s| s.time_s >= b.profile_start_s && s.time_s <= profile_end)
        .fold((0.0, 0usize), |(sum, n), s| {
            let e = s.outer_tension_n - bench_setpoint_n(b, s.time_s);
            (sum + e * e, n + 1)
        });
    ReelFigures {
        step_overshoot_pct: 100.0 * peak / step.abs(),
        step_settle_s: last_outside - b.step_at_s,
        profile_rms_err_n: if n > 0 {
            (sum / n as f64).sqrt()
        } else {
            f64::NAN
        },
        min_inner_tension_n: truth
            .iter()
            .map(|s| s.inner_tension_n)
            .fold(f64::INFINITY, f64::min),
        slack_events,
        link_errors,
    }
}

/// The set-point the on-board loop sends: the bench profile, refreshed once per control cycle.
fn cycle_setpoint(b: &ReelBench, cycle_s: f64, t_s: f64) -> ReelSetpoint {
    let cycle_start = (t_s / cycle_s).floor() * cycle_s;
    ReelSetpoint {
        mode: ReelMode::Tension,
        tension_n: bench_setpoint_n(b, cycle_start),
        speed_m_s: 0.0,
    }
}

/// Run the bench. Plots go into `out_dir`; `progress` hears 0..1 as the run goes.
pub fn run_bench(
    loaded: &LoadedScenario,
    transport: BenchTransport,
    out_dir: &Path,
    progress: &mut dyn FnMut(f64),
) -> Result<BenchReport, BenchError> {
    let bench = loaded
        .scenario
        .reel_bench
        .as_ref()
        .ok_or(BenchError::NotConfigured(
            "the scenario has no [reel_bench]",
        ))?;
    let rig = loaded
        .rig
        .reel
        .as_ref()
        .ok_or(BenchError::NotConfigured("the rig has no [reel]"))?;
    let gains = loaded
        .gains
        .reel
        .as_ref()
        .ok_or(BenchError::NotConfigured("the gains have no [reel]"))?;
    let duration_s = loaded.scenario.duration_s;
    let cycle_s = loaded.rig.cycle_s();
    let period_s = f64::from(rig.loop_period_ms) * 1e-3;
    let load: Box<dyn OuterLoad> = Box::new(SpringAnchor::from_bench(bench));
    let mut twin = ReelTwin::new(
        rig,
        bench.initial_length_m,
        gains.inner.setpoint_n,
        load,
        crate::noise::NoiseStream::for_stream(
            loaded.scenario.seed,
            bench.simulator,
            crate::noise::StreamKind::Reel,
        )
        .next_u64(),
    );
    twin.record_every(period_s);

    let mut link_stats = None;
    let (truth, slack_events, link_errors) = match transport {
        BenchTransport::InProcess => {
            let mut reel = LockstepReel::new(twin, rig, gains);
            let steps = (duration_s / period_s).round() as u64;
            for k in 0..steps {
                let t = k as f64 * period_s;
                if let Err(e) = reel.command(&cycle_setpoint(bench, cycle_s, t)) {
                    tracing::warn!(error = %e, "reel bench: command refused");
                }
                reel.advance_to(t);
                if k % 100 == 0 {
                    progress(t / duration_s);
                }
            }
            reel.advance_to(duration_s);
            let slack = reel.counters().slack_events;
            (reel.twin_mut().take_record(), slack, 0)
        }
        BenchTransport::Pty => {
            let served = ServedTwin::start(twin, rig.link.slave_id, rig.loop_rt_priority)?;
            let epoch = Instant::now();
            let mut driver = ReelDriver::spawn(served.port_path(), rig, gains, epoch)?;
            let cycle = Duration::from_secs_f64(cycle_s);
            let mut next = epoch;
            loop {
                let t = next.saturating_duration_since(epoch).as_secs_f64();
                if t >= duration_s {
                    break;
                }
                if let Err(e) = driver.command(&cycle_setpoint(bench, cycle_s, t)) {
                    tracing::warn!(error = %e, "reel bench: command refused");
                }
                // The on-board loop reads the state every cycle too.
                let _ = driver.state();
                progress(t / duration_s);
                next += cycle;
                if let Some(wait) = next.checked_duration_since(Instant::now()) {
                    std::thread::sleep(wait);
                }
            }
            let stats = driver.stats();
            link_stats = Some(stats);
            let counters = driver.counters();
            driver.shutdown();
            let twin = served.stop();
            let mut twin = twin.lock().unwrap_or_else(|p| p.into_inner());
            (
                twin.take_record(),
                counters.slack_events,
                u32::try_from(stats.link_errors()).unwrap_or(u32::MAX),
            )
        }
    };
    progress(1.0);
    let figs = figures(bench, &truth, slack_events, link_errors);
    let plots = plot(out_dir, bench, &truth, transport)?;
    Ok(BenchReport {
        per_simulator: vec![(bench.simulator, figs)],
        transport,
        truth,
        plots,
        link_stats,
    })
}

fn plot(
    out_dir: &Path,
    bench: &ReelBench,
    truth: &[TwinTruth],
    transport: BenchTransport,
) -> Result<Vec<PathBuf>, BenchError> {
    let suffix = match transport {
        BenchTransport::InProcess => "",
        BenchTransport::Pty => "_pty",
    };
    std::fs::create_dir_all(out_dir).map_err(|e| BenchError::Output {
        path: out_dir.to_path_buf(),
        reason: e.to_string(),
    })?;
    let id = bench.simulator;
    let t: Vec<f64> = truth.iter().map(|s| s.time_s).collect();
    let sp: Vec<f64> = t.iter().map(|&t| bench_setpoint_n(bench, t)).collect();
    let outer: Vec<f64> = truth.iter().map(|s| s.outer_tension_n).collect();
    let inner: Vec<f64> = truth.iter().map(|s| s.inner_tension_n).collect();
    let cmd_a: Vec<f64> = truth.iter().map(|s| f64::from(s.command_ma[0])).collect();
    let cmd_b: Vec<f64> = truth.iter().map(|s| f64::from(s.command_ma[1])).collect();
    let jobs: [PlotJob<'_>; 3] = [
        (
            format!("sim{id}_reel_tension{suffix}.png"),
            "outer tension against the set-point",
            "N",
            vec![("set-point", &sp, BLACK), ("outer tension", &outer, BLUE)],
        ),
        (
            format!("sim{id}_reel_inner_tension{suffix}.png"),
            "inner (spool-side) tension",
            "N",
            vec![("inner tension", &inner, RED)],
        ),
        (
            format!("sim{id}_reel_motor_commands{suffix}.png"),
            "motor current commands",
            "mA",
            vec![
                ("motor A (spool)", &cmd_a, RED),
                ("motor B (drum)", &cmd_b, BLUE),
            ],
        ),
    ];
    let mut files = Vec::new();
    for (name, caption, unit, series) in jobs {
        let path = out_dir.join(name);
        draw(&path, id, caption, unit, &t, &series).map_err(|e| BenchError::Output {
            path: path.clone(),
            reason: e.to_string(),
        })?;
        files.push(path);
    }
    Ok(files)
}

type Series<'a> = (&'a str, &'a Vec<f64>, RGBColor);
/// File name, caption, unit and the series of one plot.
type PlotJob<'a> = (String, &'a str, &'a str, Vec<Series<'a>>);

/// Draw one bench plot at `path`. On failure returns plot-kit's reason alone: the caller
/// pairs it with the same `path` in [`BenchError::Output`].
fn draw(
    path: &Path,
    id: u8,
    caption: &str,
    unit: &str,
    t: &[f64],
    series: &[Series<'_>],
) -> Result<(), String> {
    let t_end = t.last().copied().unwrap_or(1.0).max(1e-3);
    let chart = Chart::new(format!("simulator {id}: {caption}"))
        .x_label("time (s)")
        .y_label(unit)
        .x_range(0.0, t_end)
        .include_zero()
        .lines(
            series
                .iter()
                .map(|(label, values, colour)| Line::time_series(*label, *colour, t, values, 1.0)),
        )
        .legend(Some(LegendPosition::UpperRight));
    Figure::new((1200, 600))
        .panel(chart)
        .draw(path)
        .map_err(|PlotError { path: _, reason }| reason)
}
