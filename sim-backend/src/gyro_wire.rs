//! The gyro twin's wire: the plant's gyro samples as the bytes the real gyro sends on its
//! RS-232C line (the KVH DSP-1750-class normal-mode message of `gyro_driver::frame`), so
//! real-time HIL can serve them on a pseudo-terminal to the unmodified on-board driver.
//!
//! The plant models the vertical rate only: the message carries it as the Z rate, zero X and
//! Y rates, a level floor's 1 g on Z, every valid bit set, and the sample's counter modulo
//! the device's 128.

use gyro_driver::frame::{FRAME_LEN, GyroFrame, SEQUENCE_MODULUS, encode, status};
use rig_api::GyroSample;
use std::io::Write;

/// Encodes the plant's gyro samples as the device's messages.
#[derive(Clone, Copy, Debug)]
pub struct GyroWire {
    temperature_c: i16,
}

impl GyroWire {
    /// A wire reporting `temperature_c` as the sensor's temperature in every message.
    pub fn new(temperature_c: i16) -> Self {
        GyroWire { temperature_c }
    }

    /// The device's message for one sample.
    pub fn frame(&self, sample: &GyroSample) -> [u8; FRAME_LEN] {
        let modulus = u32::from(SEQUENCE_MODULUS);
        encode(&GyroFrame {
            rate_rad_s: [0.0, 0.0, sample.rate_rad_s as f32],
            accel_g: [0.0, 0.0, 1.0],
            status: status::ALL_VALID,
            sequence: u8::try_from(sample.counter % modulus).unwrap_or(0),
            temperature_c: self.temperature_c,
        })
    }

    /// Write one sample's message to `out` (a pseudo-terminal's master side, for instance).
    pub fn write(&self, sample: &GyroSample, out: &mut impl Write) -> std::io::Result<()> {
        out.write_all(&self.frame(sample))
    }
}
