//! Hardware seams of the formation-flying testbed.
//!
//! Every piece of hardware the on-board program touches sits behind one trait here. Each trait
//! has a real backend (GPIO, serial, Modbus RTU, MAVLink) and a simulated one in `sim-backend`,
//! so the same control code runs on the rig, in real-time hardware-in-the-loop and in lockstep
//! simulation. This crate holds traits and plain data only: no I/O, no allocation, no threads.
#![warn(missing_docs)]

pub mod clock;
pub mod gyro;
pub mod position;
pub mod reel;
pub mod time;
pub mod valves;

pub use clock::{CycleClock, Wake};
pub use gyro::{Gyro, GyroSample, SensorError};
pub use position::{FeedError, PoseFix, PositionFeed};
pub use reel::{Reel, ReelError, ReelMode, ReelSetpoint, ReelState};
pub use time::Timestamp;
pub use valves::{THRUSTER_COUNT, ValveBank, ValveCommand, ValveError};
