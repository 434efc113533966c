//! The testbed's configuration: the rig, the gains and the scenarios, in TOML.
//!
//! Every number that describes the rig lives in a file under `configs/`, never in code. Each
//! file is parsed strictly (unknown keys and wrong types are errors) and then validated; an
//! error names the file, the key and the reason, and lists every problem found, not just the
//! first.
#![warn(missing_docs)]

pub mod campaign;
pub mod deployment;
pub mod edit;
mod error;
mod gains;
mod load;
pub mod orbit;
pub mod params;
pub mod reel;
mod rig;
mod scenario;
pub mod tether;
mod validate;
pub mod vision;

pub use error::{ConfigError, Problem};
pub use gains::{AttitudeGains, EstimatorGains, FormationGains, Gains, PositionGains};
pub use load::{
    Document, Editor, LoadedScenario, SourceFile, gains_problems, load_faults, load_gains,
    load_rig, load_scenario, load_scenario_edited, rig_problems,
};
pub use rig::{
    AirSupply, Body, CameraFixModel, Floor, GyroLink, GyroModel, PlantModel, Rig, Safety,
    SimulatorRig, Thruster, Timing, Valves,
};
pub use scenario::{
    DriveReference, Fault, FaultFile, FaultKind, FaultRunner, Pose, Reference, Scenario,
    ScenarioSimulator, SlewReference, Tolerances,
};
pub use vision::{VisionConfig, load_vision};
