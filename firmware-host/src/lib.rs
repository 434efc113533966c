//! The on-board flight software of one air-bearing simulator.
//!
//! [`FlightSoftware`] is the pure computation of one 60 ms cycle: estimation, guidance
//! reference, the position / attitude controllers (on alternate cycles), thruster allocation
//! and PWM, and the safety monitor. [`FlightLoop`] drives it against the hardware seams of
//! `rig-api` on absolute deadlines. The `hw` module holds the real backends: the monotonic
//! cycle clock, the PWM executor with its deadman, and the GPIO valve bank.
#![warn(missing_docs)]

pub mod allocation;
pub mod control;
pub mod estimator;
mod flight_loop;
pub mod formation;
mod fsw;
pub mod hw;
pub mod onboard;
pub mod reference;
pub mod safety;
pub mod telemetry;

pub use allocation::{Allocation, AllocationError, Allocator};
pub use flight_loop::{FlightLoop, NoReel};
pub use fsw::{FlightError, FlightSoftware};
pub use reference::{RefState, ReferenceTrajectory};
pub use safety::{Mode, SafeReason};
pub use telemetry::{CycleKind, CycleTelemetry, Estimate, SeamErrors, Wrench};
