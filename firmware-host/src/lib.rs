//! The on-board flight software of one air-bearing simulator.
//!
//! [`FlightSoftware`] is the pure computation of one 60 ms cycle: estimation, guidance
//! reference, the position / attitude controllers (on alternate cycles), thruster allocation
//! and PWM, and the safety monitor. In formation mode ([`FlightSoftware::formation`]) it flies
//! its slot of a checked virtual-structure profile instead: Eq. 37 on position cycles, Eq. 38
//! on attitude cycles and the Eq. 39 reel set-point every cycle (module [`formation`]).
//! [`FlightLoop`] drives it against the hardware seams of `rig-api` on absolute deadlines. The `hw` module holds the real backends: the monotonic
//! cycle clock, the PWM executor with its deadman, and the GPIO valve bank.
#![warn(missing_docs)]

pub mod allocation;
pub mod control;
pub mod cycle;
pub mod detail;
pub mod estimator;
pub mod events;
pub mod experiment;
mod flight_loop;
pub mod formation;
mod fsw;
pub mod hw;
pub mod logger;
pub mod onboard;
pub mod reel_faults;
pub mod reference;
pub mod safety;
pub mod telemetry;

/// The commit this program was built from: `git rev-parse --short=7 HEAD`, `-dirty` when the
/// tree had changes, `unknown` outside a git tree (set by build.rs).
pub const GIT_HASH: &str = env!("TESTBED_GIT_HASH");
/// The version and commit, e.g. `0.1.0 (abc1234)`: `--version`, the flight log's metadata
/// and the STATUSTEXT the command link sends at start.
pub const VERSION: &str = concat!(
    env!("CARGO_PKG_VERSION"),
    " (",
    env!("TESTBED_GIT_HASH"),
    ")"
);

pub use allocation::{Allocation, AllocationError, Allocator};
pub use cycle::{CycleKind, Estimate, Wrench};
pub use events::{Detail, EventKind, EventLevel, FswEvent, log_event};
pub use flight_loop::{FlightLoop, NoReel};
pub use fsw::{FlightError, FlightSoftware, ParamApplied, StepAxis, StepRefusal};
pub use logger::{LogReport, LogSender, LoggerConfig, LoggerError, OnboardLogger};
pub use reference::{RefState, ReferenceTrajectory};
pub use safety::{Mode, SafeReason};
pub use telemetry::{CycleTelemetry, SeamErrors};
