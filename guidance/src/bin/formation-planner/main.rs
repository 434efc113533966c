//! `formation-planner`: plans a scenario's formation deployment on the ground station.

mod plots;

use anyhow::{Context, Result, bail};
use clap::{Parser, ValueEnum};
use guidance::plan::{Plan, plan};
use guidance::profile::write_profile;
use std::path::{Path, PathBuf};
use testbed_config::deployment::DeploymentKind;

const ABOUT: &str = "Plan a spinning-formation deployment and write what the simulators fly.";

const LONG_ABOUT: &str = "\
Plan a spinning-formation deployment and write what the simulators fly.

Reads the scenario's [deployment] section (with the rig and gains it names), integrates
the virtual structure along the Deployment I or II command, and writes into OUT:

  profile-sim<ID>.csv   one per simulator: desired position, velocity, heading, rate,
                        tether length and rate, tension command and feed-forward thrust
                        at a fixed step (the format is in guidance/README.md);
  plan.json             H_all, F1, F2, T_s, T_e, peak feed-forward thrust, tension range;
  *.png                 d, omega, H, tension command and feed-forward thrust against time,
                        with the other deployment kind for comparison, and the
                        desired trajectories.";

/// The command line.
#[derive(Debug, Parser)]
#[command(name = "formation-planner", version, about = ABOUT, long_about = LONG_ABOUT)]
struct Args {
    /// The scenario file (TOML) with a `[deployment]` section.
    scenario: PathBuf,
    /// Output directory (created if missing).
    #[arg(long)]
    out: PathBuf,
    /// Plan this deployment kind instead of the scenario's.
    #[arg(long, value_enum)]
    kind: Option<Kind>,
    /// Skip the PNG plots.
    #[arg(long)]
    no_plots: bool,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum Kind {
    /// Deployment I: angular-momentum profile.
    #[value(name = "I")]
    One,
    /// Deployment II: tether-tension profile.
    #[value(name = "II")]
    Two,
}

impl From<Kind> for DeploymentKind {
    fn from(k: Kind) -> Self {
        match k {
            Kind::One => DeploymentKind::MomentumProfile,
            Kind::Two => DeploymentKind::TensionProfile,
        }
    }
}

fn other(kind: DeploymentKind) -> DeploymentKind {
    match kind {
        DeploymentKind::MomentumProfile => DeploymentKind::TensionProfile,
        DeploymentKind::TensionProfile => DeploymentKind::MomentumProfile,
    }
}

fn write(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

fn write_plan(out: &Path, p: &Plan) -> Result<Vec<String>> {
    let mut files = Vec::new();
    for s in &p.simulators {
        let name = format!("profile-sim{}.csv", s.header.simulator_id);
        write(&out.join(&name), &write_profile(&s.header, &s.samples))?;
        files.push(name);
    }
    let mut json = serde_json::to_string_pretty(&p.summary)?;
    json.push('\n');
    write(&out.join("plan.json"), &json)?;
    files.push("plan.json".to_string());
    Ok(files)
}

fn main() -> Result<()> {
    let args = Args::parse();
    let loaded = testbed_config::load_scenario(&args.scenario)?;
    let Some(d) = &loaded.scenario.deployment else {
        bail!(
            "{}: the scenario has no [deployment] section",
            args.scenario.display()
        );
    };
    let kind = args.kind.map(DeploymentKind::from).unwrap_or(d.kind);
    let main_plan = plan(&loaded, Some(kind)).context("planning the deployment")?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let mut files = write_plan(&args.out, &main_plan)?;
    if !args.no_plots {
        let other_plan = plan(&loaded, Some(other(kind))).context("planning the comparison")?;
        files.extend(plots::write_all(&args.out, &main_plan, &other_plan)?);
    }
    let s = &main_plan.summary;
    println!(
        "Deployment {}: H_all {:.4} N m s, F1 {:.4} N, F2 {:.4} N, T_s {:.4} N, T_e {:.4} N, \
         peak feed-forward {:.4} N per simulator, tension {:.4}..{:.4} N, {} samples at {} s",
        s.deployment,
        s.h_all_nms,
        s.f1_n,
        s.f2_n,
        s.t_s_n,
        s.t_e_n,
        s.max_ff_thrust_per_sim_n,
        s.tension_min_n,
        s.tension_max_n,
        s.samples,
        s.step_s
    );
    for f in files {
        println!("  {}", args.out.join(f).display());
    }
    Ok(())
}
