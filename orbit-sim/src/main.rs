//! orbit-sim: the paper's orbit case (section V) flown in closed loop in 3-D.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use orbit_sim::flight::{self, RunChoice, Setup};
use orbit_sim::report;
use std::path::PathBuf;
use testbed_config::deployment::DeploymentKind;

/// Fly the paper's orbit case: three 50 kg spacecraft with wheels and thrusters, three
/// lumped-mass tethers (the paper's line: 15 elements over 64 m), Hill-Clohessy-Wiltshire
/// relative gravity about an 800 km orbit, the spin axis 45 deg from the orbit normal, and
/// the paper's controllers on the project's guidance. The model is the scenario's `orbit`
/// file (configs/orbit.toml); see docs/paper-reproduction.md.
#[derive(Parser, Debug)]
#[command(name = "orbit-sim", version)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Fly one run; write summary.json and trace.csv into --out.
    Fly {
        /// Scenario with a [deployment] and an `orbit` key (configs/scenarios/paper-orbit.toml).
        scenario: PathBuf,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
        /// Deployment I (momentum profile) or II (tension profile); default: the scenario's.
        #[arg(long)]
        kind: Option<String>,
        /// X, the share of the momentum change given during deployment; default: the scenario's.
        #[arg(long)]
        x: Option<f64>,
        /// gamma of the radius profile; default: the scenario's.
        #[arg(long)]
        gamma: Option<f64>,
        /// Seed of the perturbations and noise; default: the scenario's.
        #[arg(long)]
        seed: Option<u64>,
    },
    /// Fly the paper's ten runs (I at X = 0, 0.5, 1, 1.5, 2 with gamma 0.8; I at gamma 0 and
    /// 0.4 with X = 1; II at gamma 0, 0.4, 0.8); write each run's folder, figures 19-26 as
    /// PNG, table.md and summary.json into --out.
    Figures {
        /// Scenario, as for `fly`.
        scenario: PathBuf,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
    },
}

fn kind(label: &str) -> Result<DeploymentKind> {
    match label {
        "I" | "1" => Ok(DeploymentKind::MomentumProfile),
        "II" | "2" => Ok(DeploymentKind::TensionProfile),
        other => anyhow::bail!("--kind must be I or II, got {other}"),
    }
}

/// The paper's ten runs.
fn paper_set() -> Vec<RunChoice> {
    let i = DeploymentKind::MomentumProfile;
    let ii = DeploymentKind::TensionProfile;
    let mut runs: Vec<RunChoice> = [0.0, 0.5, 1.0, 1.5, 2.0]
        .into_iter()
        .map(|x| RunChoice {
            kind: i,
            x,
            gamma: 0.8,
        })
        .collect();
    for gamma in [0.0, 0.4] {
        runs.push(RunChoice {
            kind: i,
            x: 1.0,
            gamma,
        });
    }
    for gamma in [0.0, 0.4, 0.8] {
        runs.push(RunChoice {
            kind: ii,
            x: 1.0,
            gamma,
        });
    }
    runs
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Command::Fly {
            scenario,
            out,
            kind: k,
            x,
            gamma,
            seed,
        } => {
            let mut setup = Setup::load(&scenario)
                .with_context(|| format!("loading {}", scenario.display()))?;
            let d = &setup.deployment;
            let run = RunChoice {
                kind: match k {
                    Some(k) => kind(&k)?,
                    None => d.kind,
                },
                x: x.unwrap_or(d.momentum_share_x),
                gamma: gamma.unwrap_or(d.gamma),
            };
            setup = setup.with_run(run);
            if let Some(seed) = seed {
                setup.seed = seed;
            }
            let f = flight::fly(&setup)?;
            report::write_flight(&f, &out)?;
            println!("{}", serde_json::to_string_pretty(&f.summary)?);
        }
        Command::Figures { scenario, out } => {
            let setup = Setup::load(&scenario)
                .with_context(|| format!("loading {}", scenario.display()))?;
            let mut flights = Vec::new();
            for run in paper_set() {
                let f = flight::fly(&setup.with_run(run))?;
                let name = format!("{}-x{}-gamma{}", run.kind.label(), run.x, run.gamma);
                report::write_flight(&f, &out.join(&name))?;
                eprintln!(
                    "{name}: {:.1} s wall, {:.0}x real time",
                    f.summary.wall_time_s, f.summary.real_time_factor
                );
                flights.push(f);
            }
            report::figures(&flights, &out)?;
            let summaries: Vec<_> = flights.iter().map(|f| f.summary.clone()).collect();
            std::fs::write(out.join("table.md"), report::table(&summaries))?;
            std::fs::write(
                out.join("summary.json"),
                serde_json::to_string_pretty(&summaries)?,
            )?;
            print!("{}", report::table(&summaries));
        }
    }
    Ok(())
}
