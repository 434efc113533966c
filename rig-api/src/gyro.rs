//! The on-board attitude sensor (RS-232C): heading and angular rate.

use crate::time::Timestamp;
use serde::{Deserialize, Serialize};

/// One gyro sample, stamped on the on-board clock when it was received.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GyroSample {
    /// Receive time on the on-board clock.
    pub time: Timestamp,
    /// Sensor's own message counter, to spot dropped frames.
    pub counter: u32,
    /// Angular rate about the vertical axis, rad/s, counter-clockwise positive.
    pub rate_rad_s: f64,
    /// Integrated heading from the sensor, rad (drifts; fused with camera heading on board).
    pub heading_rad: f64,
}

/// Why a sensor read failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SensorError {
    /// The port or device is gone.
    #[error("sensor link down: {0}")]
    LinkDown(String),
    /// A frame failed its sync or CRC check (the frame is discarded and counted).
    #[error("corrupt sensor frame: {0}")]
    Corrupt(String),
}

/// The gyro. `latest` returns the newest sample received since the previous call, or `None`
/// if none arrived; it never blocks.
pub trait Gyro {
    /// The newest sample since the last call.
    fn latest(&mut self) -> Result<Option<GyroSample>, SensorError>;
}
