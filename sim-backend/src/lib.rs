//! The simulated rig.
//!
//! - [`plant`]: rigid bodies on the floor, thrusters with valve delays, disturbances, gas use.
//! - [`tether`]: the lumped-mass tether model, knowing only the points it is tied to.
//! - [`world`]: the plant with the formation's tethers and reels tied to it.
//! - [`devices`]: simulated backends of every `rig-api` seam, driven by the plant.
//! - [`gyro_wire`]: the gyro samples as the real gyro's RS-232C messages, for a pseudo-terminal.
//! - [`noise`]: the seeded random processes behind every sensor model.
//! - [`reel`]: the tether reel's simulated twin, in process or served as a Modbus RTU slave.
//! - [`runner`]: the lockstep hardware-in-the-loop runner and what it writes.
//! - [`serve`]: real-time HIL, the simulated rig served to `firmware-host fly` processes.
#![warn(missing_docs)]

pub mod autotune;
pub mod campaign;
pub mod compare;
pub mod devices;
pub mod gyro_wire;
pub mod noise;
pub mod plant;
pub mod reel;
pub mod runner;
pub mod serve;
pub mod tether;
pub mod world;
