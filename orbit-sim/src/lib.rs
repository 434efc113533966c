//! The paper's orbit case (section V) flown in closed loop, in 3-D.
//!
//! Three rigid spacecraft (quaternion attitude, thrusters as force commands, reaction wheels
//! as the inner torquers) joined by three lumped-mass tethers with the paper's line, about
//! an 800 km circular orbit (Hill-Clohessy-Wiltshire relative gravity and gravity-gradient
//! torque), the spin axis held 45 deg from the orbit normal. The paper's controllers
//! (section III.B.3) are driven by the project's guidance (`guidance::plan::Formation`: the
//! same radius, spin and tension commands and the same virtual structure the floor uses).
//!
//! - [`plant`]: bodies, tethers, relative gravity, the RK4 step, mass release and retrieval;
//! - [`control`]: Eq. 37 (thrusters), Eq. 38 (wheels), Eq. 39 (tension);
//! - [`flight`]: one run and its summary figures;
//! - [`report`]: summary.json, the CSV trace and the figures laid out as the paper's 19-26.
//!
//! docs/paper-reproduction.md gives the model's choices, the bands and the flown values.
#![warn(missing_docs)]

pub mod control;
pub mod flight;
pub mod math;
pub mod plant;
pub mod report;
pub mod rng;

/// What can go wrong setting up or writing a flight.
#[derive(Debug, thiserror::Error)]
pub enum OrbitError {
    /// A configuration file is missing or wrong.
    #[error(transparent)]
    Config(#[from] testbed_config::ConfigError),
    /// The guidance refused the deployment.
    #[error(transparent)]
    Guidance(#[from] guidance::GuidanceError),
    /// The scenario has no `[deployment]`.
    #[error("the scenario has no [deployment] section to fly")]
    NoDeployment,
    /// The scenario names no orbit file.
    #[error("the scenario has no `orbit` key naming the orbit-case file (configs/orbit.toml)")]
    NoOrbitFile,
    /// Writing an output failed.
    #[error("cannot write {path}: {source}")]
    Write {
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A figure failed.
    #[error(transparent)]
    Plot(#[from] plot_kit::PlotError),
    /// JSON serialisation failed.
    #[error(transparent)]
    Json(#[from] serde_json::Error),
}
