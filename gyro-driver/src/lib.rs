//! The fibre-optic gyro over RS-232C.
//!
//! [`frame`] encodes and decodes the KVH DSP-1750/1760 normal-mode binary message (the
//! simulator uses [`frame::encode`] to produce the same bytes the device sends);
//! [`sequence`] follows the device's message counter; [`driver`] reads the serial port on its
//! own thread and serves the newest sample through [`rig_api::Gyro`].
#![warn(missing_docs)]

pub mod driver;
pub mod frame;
pub mod sequence;

pub use driver::{DriverError, GyroConfig, GyroDriver, GyroMonitor, GyroStats};
pub use frame::{DecoderCounters, FrameDecoder, FrameError, GyroFrame, decode, encode};
pub use sequence::{SequenceEvent, SequenceMonitor};
