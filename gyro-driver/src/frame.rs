//! The gyro's binary message: encoding, checking and a streaming decoder.
//!
//! The framing follows the normal-mode output message of the KVH DSP-1750 / DSP-1760 family of
//! fibre-optic gyros as KVH's DSP-1750 technical manual describes it (the "format A" message,
//! header `0xFE81FF55`). Every multi-byte number is big-endian. One message is 36 bytes:
//!
//! | offset | size | field                                                        |
//! |-------:|-----:|--------------------------------------------------------------|
//! |      0 |    4 | header `FE 81 FF 55`                                         |
//! |      4 |    4 | X rotation, `f32`                                            |
//! |      8 |    4 | Y rotation, `f32`                                            |
//! |     12 |    4 | Z rotation, `f32` (the rig's vertical axis)                  |
//! |     16 |    4 | X acceleration, `f32`, g                                     |
//! |     20 |    4 | Y acceleration, `f32`, g                                     |
//! |     24 |    4 | Z acceleration, `f32`, g                                     |
//! |     28 |    1 | status, bit flags (see [`status`])                           |
//! |     29 |    1 | sequence counter, 0..=127, wraps to 0                        |
//! |     30 |    2 | temperature, `i16`, whole degrees Celsius                    |
//! |     32 |    4 | CRC-32 over bytes 0..32                                      |
//!
//! The device reports rotation either as a rate (rad/s) or as a delta angle per sample (rad),
//! depending on its configuration; this crate assumes the rig's units are configured for rate
//! in rad/s. The CRC is CRC-32/MPEG-2: polynomial `0x04C11DB7`, initial value `0xFFFFFFFF`,
//! not reflected, no final XOR.

use crc::{CRC_32_MPEG_2, Crc};

/// The four bytes every message starts with.
pub const HEADER: [u8; 4] = [0xFE, 0x81, 0xFF, 0x55];
/// Length of one message, bytes.
pub const FRAME_LEN: usize = 36;
/// Bytes covered by the CRC (everything before it).
pub const CRC_COVERED: usize = 32;
/// The sequence counter counts modulo this (0..=127).
pub const SEQUENCE_MODULUS: u8 = 128;

/// The CRC the device appends: CRC-32/MPEG-2.
pub const CRC32: Crc<u32> = Crc::<u32>::new(&CRC_32_MPEG_2);

/// Bit flags of the status byte: a set bit means that axis' data is valid.
pub mod status {
    /// Gyro X valid.
    pub const GYRO_X_VALID: u8 = 0x01;
    /// Gyro Y valid.
    pub const GYRO_Y_VALID: u8 = 0x02;
    /// Gyro Z valid.
    pub const GYRO_Z_VALID: u8 = 0x04;
    /// Accelerometer X valid.
    pub const ACCEL_X_VALID: u8 = 0x10;
    /// Accelerometer Y valid.
    pub const ACCEL_Y_VALID: u8 = 0x20;
    /// Accelerometer Z valid.
    pub const ACCEL_Z_VALID: u8 = 0x40;
    /// Every axis valid.
    pub const ALL_VALID: u8 =
        GYRO_X_VALID | GYRO_Y_VALID | GYRO_Z_VALID | ACCEL_X_VALID | ACCEL_Y_VALID | ACCEL_Z_VALID;
}

/// One decoded message.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GyroFrame {
    /// Rotation rate about X, Y, Z, rad/s (Z is the rig's vertical axis).
    pub rate_rad_s: [f32; 3],
    /// Acceleration along X, Y, Z, g.
    pub accel_g: [f32; 3],
    /// Status bit flags ([`status`]).
    pub status: u8,
    /// Sequence counter, 0..=127.
    pub sequence: u8,
    /// Temperature, degrees Celsius.
    pub temperature_c: i16,
}

impl GyroFrame {
    /// Whether the Z gyro's data is flagged valid.
    pub fn z_valid(&self) -> bool {
        self.status & status::GYRO_Z_VALID != 0
    }
}

/// Why 36 bytes are not a message.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// The first four bytes are not [`HEADER`].
    #[error("bad header {0:02X?}")]
    BadHeader([u8; 4]),
    /// The CRC in the message does not match the bytes.
    #[error("CRC mismatch: message says {received:#010X}, bytes give {computed:#010X}")]
    BadCrc {
        /// The CRC carried in the message.
        received: u32,
        /// The CRC computed over the message's bytes.
        computed: u32,
    },
}

/// CRC-32/MPEG-2 of `bytes`.
pub fn crc32(bytes: &[u8]) -> u32 {
    CRC32.checksum(bytes)
}

fn put_f32(out: &mut [u8; FRAME_LEN], at: usize, v: f32) {
    out[at..at + 4].copy_from_slice(&v.to_be_bytes());
}

fn get_f32(b: &[u8; FRAME_LEN], at: usize) -> f32 {
    f32::from_be_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

/// The 36 bytes the device sends for `frame`, CRC included.
pub fn encode(frame: &GyroFrame) -> [u8; FRAME_LEN] {
    let mut out = [0u8; FRAME_LEN];
    out[..4].copy_from_slice(&HEADER);
    for (i, v) in frame.rate_rad_s.iter().enumerate() {
        put_f32(&mut out, 4 + 4 * i, *v);
    }
    for (i, v) in frame.accel_g.iter().enumerate() {
        put_f32(&mut out, 16 + 4 * i, *v);
    }
    out[28] = frame.status;
    out[29] = frame.sequence;
    out[30..32].copy_from_slice(&frame.temperature_c.to_be_bytes());
    let crc = crc32(&out[..CRC_COVERED]);
    out[32..36].copy_from_slice(&crc.to_be_bytes());
    out
}

/// Check the header and CRC of one message and decode it.
pub fn decode(bytes: &[u8; FRAME_LEN]) -> Result<GyroFrame, FrameError> {
    let header = [bytes[0], bytes[1], bytes[2], bytes[3]];
    if header != HEADER {
        return Err(FrameError::BadHeader(header));
    }
    let received = u32::from_be_bytes([bytes[32], bytes[33], bytes[34], bytes[35]]);
    let computed = crc32(&bytes[..CRC_COVERED]);
    if received != computed {
        return Err(FrameError::BadCrc { received, computed });
    }
    Ok(GyroFrame {
        rate_rad_s: [get_f32(bytes, 4), get_f32(bytes, 8), get_f32(bytes, 12)],
        accel_g: [get_f32(bytes, 16), get_f32(bytes, 20), get_f32(bytes, 24)],
        status: bytes[28],
        sequence: bytes[29],
        temperature_c: i16::from_be_bytes([bytes[30], bytes[31]]),
    })
}

/// What a [`FrameDecoder`] has seen.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DecoderCounters {
    /// Bytes that were not part of a valid message (garbage, half messages, the first byte of
    /// every message that failed its CRC).
    pub bytes_discarded: u64,
    /// Messages whose header was found but whose CRC did not match.
    pub crc_errors: u64,
    /// Valid messages decoded.
    pub frames: u64,
}

/// Capacity of the decoder's buffer: two messages.
const BUFFER_LEN: usize = 2 * FRAME_LEN;

/// A streaming decoder: feed it byte chunks of any size, get back every valid message.
///
/// It searches for [`HEADER`], waits for 36 bytes, and checks the CRC. A message with a bad CRC
/// costs one byte: the search resumes at the byte after that header, so a real message that
/// starts inside the corrupt one is still found. Bytes that cannot start a message are dropped
/// and counted; a tail that could be the start of a header is kept for the next chunk. The
/// buffer has a fixed capacity; nothing is allocated.
#[derive(Clone, Debug)]
pub struct FrameDecoder {
    buf: [u8; BUFFER_LEN],
    len: usize,
    counters: DecoderCounters,
}

impl Default for FrameDecoder {
    fn default() -> Self {
        Self::new()
    }
}

impl FrameDecoder {
    /// An empty decoder.
    pub fn new() -> Self {
        Self {
            buf: [0; BUFFER_LEN],
            len: 0,
            counters: DecoderCounters::default(),
        }
    }

    /// What it has seen so far.
    pub fn counters(&self) -> DecoderCounters {
        self.counters
    }

    /// Bytes held back waiting for the rest of a message.
    pub fn pending(&self) -> usize {
        self.len
    }

    /// Drop any partial message (after the port was reopened); the counters stay.
    pub fn reset(&mut self) {
        self.len = 0;
    }

    /// Feed `chunk`; `on_frame` is called with every valid message completed by it, in order.
    pub fn push(&mut self, mut chunk: &[u8], mut on_frame: impl FnMut(GyroFrame)) {
        while !chunk.is_empty() {
            let room = BUFFER_LEN - self.len;
            let take = room.min(chunk.len());
            self.buf[self.len..self.len + take].copy_from_slice(&chunk[..take]);
            self.len += take;
            chunk = &chunk[take..];
            self.scan(&mut on_frame);
        }
    }

    /// Drop the first `n` buffered bytes.
    fn consume(&mut self, n: usize) {
        self.buf.copy_within(n..self.len, 0);
        self.len -= n;
    }

    fn discard(&mut self, n: usize) {
        self.counters.bytes_discarded += n as u64;
        self.consume(n);
    }

    /// Decode what the buffer holds; leaves fewer than [`FRAME_LEN`] bytes.
    fn scan(&mut self, on_frame: &mut impl FnMut(GyroFrame)) {
        loop {
            let data = &self.buf[..self.len];
            match find_header(data) {
                Search::At(0) => {}
                Search::At(p) => {
                    self.discard(p);
                    continue;
                }
                Search::Partial(p) => {
                    // The tail may be the start of a header: keep it.
                    self.discard(p);
                    return;
                }
            }
            if self.len < FRAME_LEN {
                return;
            }
            let mut msg = [0u8; FRAME_LEN];
            msg.copy_from_slice(&self.buf[..FRAME_LEN]);
            match decode(&msg) {
                Ok(frame) => {
                    self.counters.frames += 1;
                    self.consume(FRAME_LEN);
                    on_frame(frame);
                }
                Err(_) => {
                    // Bad CRC (the header matched): slide one byte and search again.
                    self.counters.crc_errors += 1;
                    self.discard(1);
                }
            }
        }
    }
}

enum Search {
    /// A full header starts here.
    At(usize),
    /// No full header; from here on the bytes are a prefix of one (or the buffer's end).
    Partial(usize),
}

fn find_header(data: &[u8]) -> Search {
    if let Some(p) = data.windows(HEADER.len()).position(|w| w == HEADER) {
        return Search::At(p);
    }
    // Longest suffix (up to 3 bytes) that is a prefix of the header.
    let max = data.len().min(HEADER.len() - 1);
    for k in (1..=max).rev() {
        if data[data.len() - k..] == HEADER[..k] {
            return Search::Partial(data.len() - k);
        }
    }
    Search::Partial(data.len())
}
