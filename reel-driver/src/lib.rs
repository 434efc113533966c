//! The tether reel over RS-485.
//!
//! - [`registers`]: the reel I/O controller's Modbus register map (see REGISTERS.md).
//! - [`pid`]: the discrete PID used by the tension loops.
//! - [`controller`]: one tension-loop step: modes, motor A inner tension, slack and
//!   over-tension detection and reactions.
//! - [`geometry`]: tether length from the spool encoder, with the growing spool radius.
//! - [`outer`]: SPEC Eq. 39, the tension set-point the on-board program sends each cycle.
//! - [`link`]: the Modbus RTU master (tokio-modbus over a serial port, kernel RS-485 mode
//!   where the port has it), with timeouts, retries and reconnection counted.
//! - [`driver`]: the loop task and the non-blocking [`rig_api::Reel`] handle.
//! - [`calibration`]: strain-gauge tare, two-point scale, linearity check, and writing the
//!   result back into the rig file with its comments kept.
#![warn(missing_docs)]

pub mod calibration;
pub mod controller;
pub mod driver;
pub mod geometry;
pub mod link;
pub mod outer;
pub mod pid;
pub mod registers;
pub mod relay;

pub use controller::{ReelController, ReelEvent, StepResult};
pub use driver::{DriverError, LinkStats, ReelDriver, ReelMonitor};
pub use link::{LinkError, ModbusLink};
