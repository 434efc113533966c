//! Hardware seams of the formation-flying testbed.
//!
//! Every piece of hardware the on-board program touches sits behind one trait here, with a
//! simulated backend in `sim-backend`, so the same control code runs on the rig and in lockstep
//! simulation. The real backends: the valves on GPIO and the clock in `firmware-host`, the reel
//! over Modbus RTU in `reel-driver`, the position feed over MAVLink in `ground-link`, the gyro
//! over RS-232C in `gyro-driver` (not yet wired into an on-board program). [`planar`] holds the planar maths every side
//! shares. This crate holds traits, plain data and pure functions only: no I/O, no allocation,
//! no threads.
#![warn(missing_docs)]

pub mod clock;
pub mod gyro;
pub mod planar;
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
