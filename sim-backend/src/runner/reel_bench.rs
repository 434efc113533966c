//! The reel bench scenario: one simulator held fixed, its tether tied to an anchor through a
//! spring, flown by the tension loop in process or by the real driver over a pseudo-terminal.

use super::RunError;
use crate::reel::bench::{BenchTransport, ReelFigures, run_bench};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;
use testbed_config::LoadedScenario;

/// `summary.json` of a reel bench run.
#[derive(Clone, Debug, Serialize)]
pub struct BenchSummary {
    /// Scenario name.
    pub scenario: String,
    /// Seed of the twin's noise.
    pub seed: u64,
    /// `in-process` (lockstep) or `pty` (real driver, real time).
    pub transport: &'static str,
    /// Simulated time, s.
    pub sim_time_s: f64,
    /// Host time of the run, s.
    pub wall_time_s: f64,
    /// One entry per simulator on the bench.
    pub simulators: Vec<BenchSimulator>,
}

/// One simulator's bench figures.
#[derive(Clone, Debug, Serialize)]
pub struct BenchSimulator {
    /// Simulator id.
    pub id: u8,
    /// The reel figures.
    pub reel: ReelFigures,
}

/// What a bench run produced.
#[derive(Debug)]
pub struct BenchOutput {
    /// The figures, as written to `summary.json`.
    pub summary: BenchSummary,
    /// Files written.
    pub files: Vec<PathBuf>,
}

/// Run the scenario's `[reel_bench]` and write `summary.json` and the plots into `out_dir`.
pub fn run_reel_bench(
    loaded: &LoadedScenario,
    transport: BenchTransport,
    out_dir: &Path,
    progress: &mut dyn FnMut(f64),
) -> Result<BenchOutput, RunError> {
    std::fs::create_dir_all(out_dir).map_err(|source| RunError::Output {
        path: out_dir.to_path_buf(),
        source,
    })?;
    let started = Instant::now();
    let report = run_bench(loaded, transport, out_dir, progress)
        .map_err(|e| RunError::Unsupported(format!("reel bench: {e}")))?;
    let wall_time_s = started.elapsed().as_secs_f64();
    let summary = BenchSummary {
        scenario: loaded.scenario.name.clone(),
        seed: loaded.scenario.seed,
        transport: match transport {
            BenchTransport::InProcess => "in-process",
            BenchTransport::Pty => "pty",
        },
        sim_time_s: loaded.scenario.duration_s,
        wall_time_s,
        simulators: report
            .per_simulator
            .iter()
            .map(|(id, reel)| BenchSimulator {
                id: *id,
                reel: *reel,
            })
            .collect(),
    };
    let path = out_dir.join("summary.json");
    let json = serde_json::to_string_pretty(&summary).map_err(|e| RunError::Output {
        path: path.clone(),
        source: std::io::Error::other(e),
    })?;
    std::fs::write(&path, json + "\n").map_err(|source| RunError::Output {
        path: path.clone(),
        source,
    })?;
    let mut files = report.plots;
    files.push(path);
    Ok(BenchOutput { summary, files })
}
