//! The frame stream: grey frames from a renderer to the vision service over a byte stream
//! (a Unix stream socket in real-time HIL), without OpenCV on either side
//! (docs/camera-stream.md).
//!
//! Each frame is a 32-byte header followed by `width * height` grey bytes, row-major. All
//! integers are little endian:
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 4 | magic `b"CSGF"` |
//! | 4 | 2 | version, [`VERSION`] |
//! | 6 | 2 | reserved, 0 |
//! | 8 | 8 | frame index (u64) |
//! | 16 | 8 | mid-exposure capture time, ns on CLOCK_MONOTONIC (u64, [`monotonic_now_ns`]) |
//! | 24 | 4 | width, px (u32) |
//! | 28 | 4 | height, px (u32) |
//!
//! The capture time is the absolute CLOCK_MONOTONIC reading, so that the renderer's process
//! and the vision process share it without any exchange. Frames follow each other with no
//! padding; the stream ends when the writer closes it, at a frame boundary.

use std::io::{self, Read, Write};

/// First four bytes of every frame.
pub const MAGIC: [u8; 4] = *b"CSGF";
/// The format version this module writes and reads.
pub const VERSION: u16 = 1;
/// Bytes before the pixels.
pub const HEADER_LEN: usize = 32;
/// Largest frame side accepted, px: far above any camera of the rig, small enough that a
/// corrupt header cannot make the reader allocate gigabytes.
pub const MAX_SIDE_PX: u32 = 8192;

/// What the header of a frame says.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameHeader {
    /// Frame index, counted by the writer.
    pub index: u64,
    /// Mid-exposure capture time, ns on CLOCK_MONOTONIC.
    pub capture_ns: u64,
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
}

impl FrameHeader {
    /// Pixel bytes that follow the header.
    pub fn pixel_len(&self) -> usize {
        self.width as usize * self.height as usize
    }
}

/// Why a frame could not be written or read.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum StreamError {
    /// The first bytes are not the magic: not a frame stream, or out of step.
    #[error("bad magic {0:02x?}: not a frame stream, or out of step")]
    BadMagic([u8; 4]),
    /// A version this reader does not know.
    #[error("frame stream version {0}, this reader knows {VERSION}")]
    Version(u16),
    /// The reserved field is not zero.
    #[error("reserved header field is {0}, not 0")]
    Reserved(u16),
    /// A side is zero or above [`MAX_SIDE_PX`].
    #[error("frame size {width} x {height} is out of range (1..={MAX_SIDE_PX} per side)")]
    BadSize {
        /// Width, px.
        width: u32,
        /// Height, px.
        height: u32,
    },
    /// The pixels given do not match the size in the header.
    #[error("{got} pixel bytes for a {width} x {height} frame")]
    PixelCount {
        /// Width, px.
        width: u32,
        /// Height, px.
        height: u32,
        /// Bytes given.
        got: usize,
    },
    /// The stream ended inside a frame.
    #[error("the stream ended inside a frame")]
    Truncated,
    /// Reading or writing the stream failed.
    #[error("frame stream i/o: {0}")]
    Io(#[from] io::Error),
}

fn check_size(width: u32, height: u32) -> Result<(), StreamError> {
    if width == 0 || height == 0 || width > MAX_SIDE_PX || height > MAX_SIDE_PX {
        return Err(StreamError::BadSize { width, height });
    }
    Ok(())
}

/// The header's bytes, after checking the size.
pub fn encode_header(header: &FrameHeader) -> Result<[u8; HEADER_LEN], StreamError> {
    check_size(header.width, header.height)?;
    let mut out = [0u8; HEADER_LEN];
    out[0..4].copy_from_slice(&MAGIC);
    out[4..6].copy_from_slice(&VERSION.to_le_bytes());
    out[8..16].copy_from_slice(&header.index.to_le_bytes());
    out[16..24].copy_from_slice(&header.capture_ns.to_le_bytes());
    out[24..28].copy_from_slice(&header.width.to_le_bytes());
    out[28..32].copy_from_slice(&header.height.to_le_bytes());
    Ok(out)
}

/// A header from its bytes: refuses a bad magic, version, reserved field or size.
pub fn decode_header(bytes: &[u8; HEADER_LEN]) -> Result<FrameHeader, StreamError> {
    let u16_at = |i: usize| u16::from_le_bytes([bytes[i], bytes[i + 1]]);
    let u32_at =
        |i: usize| u32::from_le_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]]);
    let u64_at = |i: usize| {
        let mut b = [0u8; 8];
        b.copy_from_slice(&bytes[i..i + 8]);
        u64::from_le_bytes(b)
    };
    let magic = [bytes[0], bytes[1], bytes[2], bytes[3]];
    if magic != MAGIC {
        return Err(StreamError::BadMagic(magic));
    }
    let version = u16_at(4);
    if version != VERSION {
        return Err(StreamError::Version(version));
    }
    let reserved = u16_at(6);
    if reserved != 0 {
        return Err(StreamError::Reserved(reserved));
    }
    let header = FrameHeader {
        index: u64_at(8),
        capture_ns: u64_at(16),
        width: u32_at(24),
        height: u32_at(28),
    };
    check_size(header.width, header.height)?;
    Ok(header)
}

/// Append one whole frame (header and pixels) to `out`.
pub fn encode_frame(
    header: &FrameHeader,
    pixels: &[u8],
    out: &mut Vec<u8>,
) -> Result<(), StreamError> {
    let head = encode_header(header)?;
    if pixels.len() != header.pixel_len() {
        return Err(StreamError::PixelCount {
            width: header.width,
            height: header.height,
            got: pixels.len(),
        });
    }
    out.reserve(HEADER_LEN + pixels.len());
    out.extend_from_slice(&head);
    out.extend_from_slice(pixels);
    Ok(())
}

/// Write one whole frame to `w`.
pub fn write_frame<W: Write>(
    w: &mut W,
    header: &FrameHeader,
    pixels: &[u8],
) -> Result<(), StreamError> {
    let mut out = Vec::new();
    encode_frame(header, pixels, &mut out)?;
    w.write_all(&out)?;
    Ok(())
}

/// Read the next frame from `r` into `pixels` (resized to fit). `None` when the stream ends
/// cleanly at a frame boundary; [`StreamError::Truncated`] when it ends inside one.
pub fn read_frame<R: Read>(
    r: &mut R,
    pixels: &mut Vec<u8>,
) -> Result<Option<FrameHeader>, StreamError> {
    let mut head = [0u8; HEADER_LEN];
    match fill(r, &mut head)? {
        0 => return Ok(None),
        n if n < HEADER_LEN => return Err(StreamError::Truncated),
        _ => {}
    }
    let header = decode_header(&head)?;
    pixels.resize(header.pixel_len(), 0);
    if fill(r, pixels)? < pixels.len() {
        return Err(StreamError::Truncated);
    }
    Ok(Some(header))
}

/// Read until `buf` is full or the stream ends; returns the bytes read.
fn fill<R: Read>(r: &mut R, buf: &mut [u8]) -> Result<usize, io::Error> {
    let mut got = 0;
    while got < buf.len() {
        match r.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(got)
}

/// CLOCK_MONOTONIC now, ns: the clock of the stream's capture times.
pub fn monotonic_now_ns() -> u64 {
    // CLOCK_MONOTONIC cannot fail on Linux; a zero reading would only show as a stale stamp.
    match nix::time::clock_gettime(nix::time::ClockId::CLOCK_MONOTONIC) {
        Ok(ts) => (ts.tv_sec() as u64)
            .saturating_mul(1_000_000_000)
            .saturating_add(ts.tv_nsec() as u64),
        Err(_) => 0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header() -> FrameHeader {
        FrameHeader {
            index: 7,
            capture_ns: 123_456_789_012,
            width: 5,
            height: 3,
        }
    }

    #[test]
    fn frames_round_trip_and_the_stream_ends_cleanly() {
        let pixels: Vec<u8> = (0..15).collect();
        let mut second = header();
        second.index = 8;
        second.capture_ns += 33_333_333;
        let mut bytes = Vec::new();
        encode_frame(&header(), &pixels, &mut bytes).expect("encodes");
        write_frame(&mut bytes, &second, &pixels).expect("writes");
        assert_eq!(bytes.len(), 2 * (HEADER_LEN + 15));
        assert_eq!(&bytes[0..4], b"CSGF");
        let mut r = bytes.as_slice();
        let mut got = Vec::new();
        assert_eq!(read_frame(&mut r, &mut got).expect("reads"), Some(header()));
        assert_eq!(got, pixels);
        assert_eq!(read_frame(&mut r, &mut got).expect("reads"), Some(second));
        assert!(read_frame(&mut r, &mut got).expect("clean end").is_none());
    }

    #[test]
    fn a_bad_magic_version_or_size_is_refused() {
        let good = encode_header(&header()).expect("encodes");
        let mut bad = good;
        bad[0] = b'X';
        assert!(matches!(decode_header(&bad), Err(StreamError::BadMagic(_))));
        let mut bad = good;
        bad[4] = 2;
        assert!(matches!(decode_header(&bad), Err(StreamError::Version(2))));
        let mut bad = good;
        bad[6] = 1;
        assert!(matches!(decode_header(&bad), Err(StreamError::Reserved(1))));
        let mut bad = good;
        bad[24..28].copy_from_slice(&0u32.to_le_bytes());
        assert!(matches!(
            decode_header(&bad),
            Err(StreamError::BadSize { width: 0, .. })
        ));
        let mut bad = good;
        bad[28..32].copy_from_slice(&(MAX_SIDE_PX + 1).to_le_bytes());
        assert!(matches!(
            decode_header(&bad),
            Err(StreamError::BadSize { .. })
        ));
        let mut huge = header();
        huge.width = MAX_SIDE_PX + 1;
        assert!(matches!(
            encode_header(&huge),
            Err(StreamError::BadSize { .. })
        ));
    }

    #[test]
    fn pixels_that_do_not_fit_the_header_are_refused() {
        let mut out = Vec::new();
        let err = encode_frame(&header(), &[0u8; 14], &mut out).expect_err("short");
        assert!(matches!(err, StreamError::PixelCount { got: 14, .. }));
        assert!(out.is_empty());
    }

    #[test]
    fn a_stream_cut_inside_a_frame_is_truncated() {
        let mut bytes = Vec::new();
        encode_frame(&header(), &[1u8; 15], &mut bytes).expect("encodes");
        let mut got = Vec::new();
        for cut in [10, HEADER_LEN, HEADER_LEN + 14] {
            let mut r = &bytes[..cut];
            assert!(
                matches!(read_frame(&mut r, &mut got), Err(StreamError::Truncated)),
                "cut at {cut}"
            );
        }
    }

    #[test]
    fn the_clock_does_not_go_back() {
        let a = monotonic_now_ns();
        let b = monotonic_now_ns();
        assert!(a > 0 && b >= a);
    }
}
