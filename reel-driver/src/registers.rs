//! The reel I/O controller's Modbus register map (REGISTERS.md is the reference).
//!
//! Inputs are one block of input registers read every loop period; outputs are one block of
//! holding registers (function 0x10 to write, 0x03 to read back) written every loop period.
//! Multi-word values are big-endian word order (high word first).
//!
//! Modbus RTU has no transaction id, so a reply that comes too late to its own request would
//! pass as the answer to the next one. The master therefore reads the inputs with function
//! 0x17 (read/write multiple registers): the request writes a fresh tag into
//! [`holding::REQUEST_TAG`] and, in the same transaction (the write is performed before the
//! read), reads the input block's mirror at [`MIRROR_BASE`] up to [`input::TAG_ECHO`], which
//! holds the tag the controller last had written. A reply whose echo is not the tag just sent
//! answers an earlier request.

use thiserror::Error;

/// First input register.
pub const INPUT_BASE: u16 = 0;
/// Number of input registers in the input block (the sample the loop runs on).
pub const INPUT_COUNT: u16 = 12;
/// Number of input registers in the map: the input block and [`input::TAG_ECHO`].
pub const INPUT_MAP_COUNT: u16 = 13;
/// First holding register.
pub const HOLDING_BASE: u16 = 0;
/// Number of holding registers in the output block written each period.
pub const HOLDING_COUNT: u16 = 5;
/// Number of read/write holding registers: the output block and [`holding::REQUEST_TAG`].
pub const HOLDING_MAP_COUNT: u16 = 6;
/// First holding register of the read-only mirror of the input registers: holding register
/// `MIRROR_BASE + a` reads input register `a`, so function 0x17, whose read side addresses
/// holding registers, can read the input block and the tag echo.
pub const MIRROR_BASE: u16 = 0x0100;
/// Words a tagged read takes from [`MIRROR_BASE`]: the input block and the tag echo.
pub const TAGGED_READ_COUNT: u16 = INPUT_MAP_COUNT;

/// Input register addresses.
pub mod input {
    /// Strain gauge A (inner) raw counts, u16.
    pub const GAUGE_A: u16 = 0;
    /// Strain gauge B (outer) raw counts, u16.
    pub const GAUGE_B: u16 = 1;
    /// Strain gauge C (outer, exit pulley) raw counts, u16.
    pub const GAUGE_C: u16 = 2;
    /// Spool encoder count, i32, high word.
    pub const ENCODER_HI: u16 = 3;
    /// Spool encoder count, i32, low word.
    pub const ENCODER_LO: u16 = 4;
    /// Laser displacement to the spool surface, u16, 0.01 mm per count.
    pub const LASER: u16 = 5;
    /// Motor A current, i16, mA (positive reeling in).
    pub const CURRENT_A: u16 = 6;
    /// Motor B current, i16, mA (positive reeling in).
    pub const CURRENT_B: u16 = 7;
    /// Drive supply voltage, u16, mV.
    pub const SUPPLY: u16 = 8;
    /// Status bits, see [`super::status`].
    pub const STATUS: u16 = 9;
    /// Fault bits, see [`super::fault`].
    pub const FAULTS: u16 = 10;
    /// Watchdog trips since power-up, u16, wrapping.
    pub const WATCHDOG_TRIPS: u16 = 11;
    /// The value of [`super::holding::REQUEST_TAG`] when the inputs were sampled: in a
    /// function 0x17 reply, the tag that request wrote.
    pub const TAG_ECHO: u16 = 12;
}

/// Holding register addresses.
pub mod holding {
    /// Motor A current command, i16, mA (positive reeling in).
    pub const COMMAND_A: u16 = 0;
    /// Motor B current command, i16, mA (positive reeling in).
    pub const COMMAND_B: u16 = 1;
    /// Drive enable bits: bit 0 motor A, bit 1 motor B.
    pub const ENABLE: u16 = 2;
    /// Brake: 1 engaged, 0 released.
    pub const BRAKE: u16 = 3;
    /// Link watchdog timeout, u16, ms (0 is refused with an exception).
    pub const WATCHDOG_MS: u16 = 4;
    /// Request tag, u16, any value: written by each tagged read, echoed in
    /// [`super::input::TAG_ECHO`]. A write of this register alone leaves the outputs (and a
    /// watchdog trip) as they are.
    pub const REQUEST_TAG: u16 = 5;
}

/// Status register bits.
pub mod status {
    /// Motor A drive enabled.
    pub const MOTOR_A_ENABLED: u16 = 1 << 0;
    /// Motor B drive enabled.
    pub const MOTOR_B_ENABLED: u16 = 1 << 1;
    /// Brake engaged.
    pub const BRAKE_ENGAGED: u16 = 1 << 2;
    /// The link watchdog has tripped; cleared by the next holding-register write.
    pub const WATCHDOG_TRIPPED: u16 = 1 << 3;
}

/// Fault register bits.
pub mod fault {
    /// Motor A current limit reached.
    pub const MOTOR_A_CURRENT_LIMIT: u16 = 1 << 0;
    /// Motor B current limit reached.
    pub const MOTOR_B_CURRENT_LIMIT: u16 = 1 << 1;
    /// Supply voltage out of range.
    pub const SUPPLY: u16 = 1 << 2;
    /// A strain-gauge amplifier is saturated.
    pub const GAUGE_SATURATED: u16 = 1 << 3;
}

/// Enable bit for motor A.
pub const ENABLE_A: u16 = 1 << 0;
/// Enable bit for motor B.
pub const ENABLE_B: u16 = 1 << 1;

/// Milliamps per amp in the current registers.
pub const MA_PER_A: f64 = 1000.0;
/// Laser register counts per mm.
pub const LASER_COUNTS_PER_MM: f64 = 100.0;
/// Supply register counts per volt.
pub const MV_PER_V: f64 = 1000.0;

/// A register block of the wrong size.
#[derive(Debug, Error, PartialEq, Eq)]
#[error("register block has {got} words, expected {expected}")]
pub struct BlockSizeError {
    /// Words received.
    pub got: usize,
    /// Words expected.
    pub expected: usize,
}

/// The decoded input block.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Inputs {
    /// Raw gauge counts A, B, C.
    pub gauge_counts: [u16; 3],
    /// Spool encoder count.
    pub encoder_count: i32,
    /// Laser displacement, 0.01 mm.
    pub laser_counts: u16,
    /// Motor currents A, B, mA.
    pub current_ma: [i16; 2],
    /// Supply, mV.
    pub supply_mv: u16,
    /// Status bits.
    pub status: u16,
    /// Fault bits.
    pub faults: u16,
    /// Watchdog trips since power-up.
    pub watchdog_trips: u16,
}

impl Inputs {
    /// Decode the input block as read from [`INPUT_BASE`].
    pub fn decode(words: &[u16]) -> Result<Self, BlockSizeError> {
        if words.len() != usize::from(INPUT_COUNT) {
            return Err(BlockSizeError {
                got: words.len(),
                expected: usize::from(INPUT_COUNT),
            });
        }
        let w = |a: u16| words[usize::from(a - INPUT_BASE)];
        Ok(Self {
            gauge_counts: [w(input::GAUGE_A), w(input::GAUGE_B), w(input::GAUGE_C)],
            encoder_count: ((u32::from(w(input::ENCODER_HI)) << 16)
                | u32::from(w(input::ENCODER_LO))) as i32,
            laser_counts: w(input::LASER),
            current_ma: [w(input::CURRENT_A) as i16, w(input::CURRENT_B) as i16],
            supply_mv: w(input::SUPPLY),
            status: w(input::STATUS),
            faults: w(input::FAULTS),
            watchdog_trips: w(input::WATCHDOG_TRIPS),
        })
    }

    /// Encode, as the controller (or its twin) serves it.
    pub fn encode(&self) -> [u16; INPUT_COUNT as usize] {
        let enc = self.encoder_count as u32;
        let mut w = [0u16; INPUT_COUNT as usize];
        w[usize::from(input::GAUGE_A)] = self.gauge_counts[0];
        w[usize::from(input::GAUGE_B)] = self.gauge_counts[1];
        w[usize::from(input::GAUGE_C)] = self.gauge_counts[2];
        w[usize::from(input::ENCODER_HI)] = (enc >> 16) as u16;
        w[usize::from(input::ENCODER_LO)] = (enc & 0xFFFF) as u16;
        w[usize::from(input::LASER)] = self.laser_counts;
        w[usize::from(input::CURRENT_A)] = self.current_ma[0] as u16;
        w[usize::from(input::CURRENT_B)] = self.current_ma[1] as u16;
        w[usize::from(input::SUPPLY)] = self.supply_mv;
        w[usize::from(input::STATUS)] = self.status;
        w[usize::from(input::FAULTS)] = self.faults;
        w[usize::from(input::WATCHDOG_TRIPS)] = self.watchdog_trips;
        w
    }
}

/// The words of a tagged read (from [`MIRROR_BASE`]): the input block and the tag it echoes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TaggedInputs {
    /// The input block.
    pub inputs: Inputs,
    /// The request tag the controller held when it sampled them.
    pub tag_echo: u16,
}

impl TaggedInputs {
    /// Decode the words of a tagged read.
    pub fn decode(words: &[u16]) -> Result<Self, BlockSizeError> {
        let expected = usize::from(TAGGED_READ_COUNT);
        if words.len() != expected {
            return Err(BlockSizeError {
                got: words.len(),
                expected,
            });
        }
        let (block, echo) = words.split_at(usize::from(INPUT_COUNT));
        Ok(Self {
            inputs: Inputs::decode(block)?,
            tag_echo: echo[0],
        })
    }

    /// Encode, as the controller (or its twin) serves the input registers.
    pub fn encode(&self) -> [u16; INPUT_MAP_COUNT as usize] {
        let mut w = [0u16; INPUT_MAP_COUNT as usize];
        w[..usize::from(INPUT_COUNT)].copy_from_slice(&self.inputs.encode());
        w[usize::from(input::TAG_ECHO)] = self.tag_echo;
        w
    }
}

/// The holding block the master writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Outputs {
    /// Current commands A, B, mA (positive reeling in).
    pub command_ma: [i16; 2],
    /// Enable bits ([`ENABLE_A`], [`ENABLE_B`]).
    pub enable: u16,
    /// Brake engaged.
    pub brake: bool,
    /// Link watchdog timeout, ms.
    pub watchdog_ms: u16,
}

impl Outputs {
    /// Motors off, brake on: what every fault path sends.
    pub fn safe(watchdog_ms: u16) -> Self {
        Self {
            command_ma: [0, 0],
            enable: 0,
            brake: true,
            watchdog_ms,
        }
    }

    /// Encode for a write at [`HOLDING_BASE`].
    pub fn encode(&self) -> [u16; HOLDING_COUNT as usize] {
        let mut w = [0u16; HOLDING_COUNT as usize];
        w[usize::from(holding::COMMAND_A)] = self.command_ma[0] as u16;
        w[usize::from(holding::COMMAND_B)] = self.command_ma[1] as u16;
        w[usize::from(holding::ENABLE)] = self.enable;
        w[usize::from(holding::BRAKE)] = u16::from(self.brake);
        w[usize::from(holding::WATCHDOG_MS)] = self.watchdog_ms;
        w
    }

    /// Decode a holding block.
    pub fn decode(words: &[u16]) -> Result<Self, BlockSizeError> {
        if words.len() != usize::from(HOLDING_COUNT) {
            return Err(BlockSizeError {
                got: words.len(),
                expected: usize::from(HOLDING_COUNT),
            });
        }
        Ok(Self {
            command_ma: [
                words[usize::from(holding::COMMAND_A)] as i16,
                words[usize::from(holding::COMMAND_B)] as i16,
            ],
            enable: words[usize::from(holding::ENABLE)],
            brake: words[usize::from(holding::BRAKE)] != 0,
            watchdog_ms: words[usize::from(holding::WATCHDOG_MS)],
        })
    }
}

/// A current in amps as the nearest register value, saturating at the i16 range.
pub fn amps_to_ma(amps: f64) -> i16 {
    let ma = (amps * MA_PER_A).round();
    if ma.is_nan() {
        0
    } else {
        ma.clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inputs_round_trip_including_negative_encoder() {
        let i = Inputs {
            gauge_counts: [1, 2, 65535],
            encoder_count: -123_456,
            laser_counts: 4000,
            current_ma: [-1500, 1999],
            supply_mv: 24000,
            status: status::BRAKE_ENGAGED,
            faults: fault::SUPPLY,
            watchdog_trips: 7,
        };
        assert_eq!(Inputs::decode(&i.encode()), Ok(i));
        assert!(Inputs::decode(&[0; 3]).is_err());
        let tagged = TaggedInputs {
            inputs: i,
            tag_echo: 0xBEEF,
        };
        let words = tagged.encode();
        assert_eq!(words[usize::from(input::TAG_ECHO)], 0xBEEF);
        assert_eq!(TaggedInputs::decode(&words), Ok(tagged));
        assert!(TaggedInputs::decode(&i.encode()).is_err());
    }

    #[test]
    fn outputs_round_trip_and_amps_saturate() {
        let o = Outputs {
            command_ma: [-2000, 150],
            enable: ENABLE_A | ENABLE_B,
            brake: false,
            watchdog_ms: 100,
        };
        assert_eq!(Outputs::decode(&o.encode()), Ok(o));
        assert_eq!(amps_to_ma(1e9), i16::MAX);
        assert_eq!(amps_to_ma(f64::NAN), 0);
        assert_eq!(amps_to_ma(-0.0014), -1);
    }
}
