//! The message codec and the streaming decoder, byte for byte.

use gyro_driver::frame::{
    self, FRAME_LEN, FrameDecoder, FrameError, GyroFrame, HEADER, encode, status,
};
use gyro_driver::sequence::{SequenceEvent, SequenceMonitor};

/// CRC-32/MPEG-2 the slow way: polynomial 0x04C11DB7, init 0xFFFFFFFF, MSB first, no XOR out.
fn bitwise_crc32(bytes: &[u8]) -> u32 {
    let mut crc: u32 = 0xFFFF_FFFF;
    for &b in bytes {
        crc ^= u32::from(b) << 24;
        for _ in 0..8 {
            crc = if crc & 0x8000_0000 != 0 {
                (crc << 1) ^ 0x04C1_1DB7
            } else {
                crc << 1
            };
        }
    }
    crc
}

fn sample(seq: u8) -> GyroFrame {
    GyroFrame {
        rate_rad_s: [0.001 * f32::from(seq), -0.25, 0.5 + 0.01 * f32::from(seq)],
        accel_g: [0.002, -0.003, 1.0],
        status: status::ALL_VALID,
        sequence: seq,
        temperature_c: 31,
    }
}

fn decode_all(decoder: &mut FrameDecoder, bytes: &[u8]) -> Vec<GyroFrame> {
    let mut out = Vec::new();
    decoder.push(bytes, |f| out.push(f));
    out
}

#[test]
fn crc_matches_the_check_value() {
    // The catalogue check value of CRC-32/MPEG-2 over "123456789".
    assert_eq!(bitwise_crc32(b"123456789"), 0x0376_E6E7);
    assert_eq!(frame::crc32(b"123456789"), 0x0376_E6E7);
}

#[test]
fn round_trip() {
    for seq in [0u8, 1, 64, 127] {
        let f = sample(seq);
        let bytes = encode(&f);
        assert_eq!(frame::decode(&bytes), Ok(f));
    }
}

#[test]
fn hand_built_frame_decodes() {
    let mut b: Vec<u8> = Vec::new();
    b.extend_from_slice(&[0xFE, 0x81, 0xFF, 0x55]);
    // 0.125 rad/s = 0x3E000000, -1.5 = 0xBFC00000, 2.0 = 0x40000000 (IEEE 754, big-endian).
    b.extend_from_slice(&[0x3E, 0x00, 0x00, 0x00]);
    b.extend_from_slice(&[0xBF, 0xC0, 0x00, 0x00]);
    b.extend_from_slice(&[0x40, 0x00, 0x00, 0x00]);
    // 0.0 g, 0.5 g = 0x3F000000, 1.0 g = 0x3F800000.
    b.extend_from_slice(&[0x00, 0x00, 0x00, 0x00]);
    b.extend_from_slice(&[0x3F, 0x00, 0x00, 0x00]);
    b.extend_from_slice(&[0x3F, 0x80, 0x00, 0x00]);
    b.push(0x77); // all six valid bits set
    b.push(0x2A); // counter 42
    b.extend_from_slice(&[0xFF, 0xF6]); // -10 deg C
    let crc = bitwise_crc32(&b);
    b.extend_from_slice(&[
        (crc >> 24) as u8,
        (crc >> 16) as u8,
        (crc >> 8) as u8,
        crc as u8,
    ]);
    assert_eq!(b.len(), FRAME_LEN);

    let expected = GyroFrame {
        rate_rad_s: [0.125, -1.5, 2.0],
        accel_g: [0.0, 0.5, 1.0],
        status: status::ALL_VALID,
        sequence: 42,
        temperature_c: -10,
    };
    let arr: [u8; FRAME_LEN] = b.clone().try_into().expect("36 bytes");
    assert_eq!(frame::decode(&arr), Ok(expected));
    // The encoder produces exactly these bytes.
    assert_eq!(encode(&expected).to_vec(), b);
    // And the streaming decoder finds it.
    let mut d = FrameDecoder::new();
    assert_eq!(decode_all(&mut d, &b), vec![expected]);
    assert_eq!(d.counters().frames, 1);
    assert_eq!(d.counters().bytes_discarded, 0);
}

#[test]
fn bad_header_and_bad_crc_are_refused() {
    let mut b = encode(&sample(3));
    b[31] ^= 0x01;
    assert!(matches!(frame::decode(&b), Err(FrameError::BadCrc { .. })));
    let mut b = encode(&sample(3));
    b[1] = 0x80;
    assert!(matches!(frame::decode(&b), Err(FrameError::BadHeader(_))));
}

#[test]
fn garbage_before_between_and_after() {
    let mut stream = vec![0x00, 0xFE, 0x81, 0x13, 0xFF, 0x55, 0xFE]; // 7 bytes of garbage
    stream.extend_from_slice(&encode(&sample(1)));
    stream.extend_from_slice(&[0xAA; 11]);
    stream.extend_from_slice(&[0xFE, 0x81, 0xFF]); // a header cut short
    stream.extend_from_slice(&encode(&sample(2)));
    stream.extend_from_slice(&[0x12, 0x34, 0xFE, 0x81]);
    let mut d = FrameDecoder::new();
    let frames = decode_all(&mut d, &stream);
    assert_eq!(frames, vec![sample(1), sample(2)]);
    let c = d.counters();
    assert_eq!(c.frames, 2);
    assert_eq!(c.crc_errors, 0);
    // The trailing FE 81 may be a header's start: held back, not yet discarded.
    assert_eq!(d.pending(), 2);
    assert_eq!(c.bytes_discarded, 7 + 11 + 3 + 2);
}

#[test]
fn truncated_frames_then_a_good_one() {
    let mut stream = Vec::new();
    stream.extend_from_slice(&encode(&sample(5))[..20]);
    stream.extend_from_slice(&encode(&sample(6))[..35]);
    stream.extend_from_slice(&encode(&sample(7)));
    let mut d = FrameDecoder::new();
    let frames = decode_all(&mut d, &stream);
    assert_eq!(frames, vec![sample(7)]);
    let c = d.counters();
    assert_eq!(c.frames, 1);
    assert_eq!(c.bytes_discarded, 20 + 35);
    // The truncated ones were seen as bad CRCs at their headers.
    assert_eq!(c.crc_errors, 2);
    assert_eq!(d.pending(), 0);
}

#[test]
fn flipped_bit_costs_one_frame() {
    for bit in 0..(8 * (FRAME_LEN - HEADER.len())) {
        let mut bad = encode(&sample(9));
        bad[HEADER.len() + bit / 8] ^= 1 << (bit % 8);
        let mut stream = bad.to_vec();
        stream.extend_from_slice(&encode(&sample(10)));
        let mut d = FrameDecoder::new();
        let frames = decode_all(&mut d, &stream);
        assert_eq!(frames, vec![sample(10)], "bit {bit}");
        assert_eq!(d.counters().crc_errors, 1, "bit {bit}");
        assert_eq!(d.counters().bytes_discarded, FRAME_LEN as u64, "bit {bit}");
    }
}

#[test]
fn split_at_every_boundary() {
    let mut stream = Vec::new();
    for seq in 20..23 {
        stream.extend_from_slice(&encode(&sample(seq)));
    }
    stream.insert(36, 0x99); // a garbage byte between the first two frames
    for cut in 0..=stream.len() {
        let mut d = FrameDecoder::new();
        let mut frames = decode_all(&mut d, &stream[..cut]);
        frames.extend(decode_all(&mut d, &stream[cut..]));
        assert_eq!(
            frames,
            vec![sample(20), sample(21), sample(22)],
            "cut {cut}"
        );
        assert_eq!(d.counters().bytes_discarded, 1, "cut {cut}");
        assert_eq!(d.counters().crc_errors, 0, "cut {cut}");
    }
}

#[test]
fn byte_at_a_time_and_large_chunks() {
    let mut stream = Vec::new();
    for seq in 0..50 {
        stream.extend_from_slice(&encode(&sample(seq)));
    }
    let mut d = FrameDecoder::new();
    let mut frames = Vec::new();
    for b in &stream {
        d.push(std::slice::from_ref(b), |f| frames.push(f));
    }
    assert_eq!(frames.len(), 50);
    let mut d = FrameDecoder::new();
    assert_eq!(decode_all(&mut d, &stream).len(), 50);
}

#[test]
fn sequence_wraps_without_a_false_gap() {
    let mut stream = Vec::new();
    for seq in (120u8..128).chain(0..6) {
        stream.extend_from_slice(&encode(&sample(seq)));
    }
    // Two messages lost across the wrap: 126 -> 1 skips 127 and 0.
    stream.extend_from_slice(&encode(&sample(126)));
    stream.extend_from_slice(&encode(&sample(1)));
    let mut d = FrameDecoder::new();
    let mut m = SequenceMonitor::new();
    let events: Vec<SequenceEvent> = decode_all(&mut d, &stream)
        .iter()
        .map(|f| m.observe(f.sequence))
        .collect();
    assert_eq!(events.len(), 16);
    assert_eq!(events[0], SequenceEvent::First);
    assert!(
        events[1..14].iter().all(|e| *e == SequenceEvent::Next),
        "{events:?}"
    );
    // 5 -> 126 is a jump of 121 (120 lost), then 126 -> 1 loses 127 and 0.
    assert_eq!(events[14], SequenceEvent::Gap { missed: 120 });
    assert_eq!(events[15], SequenceEvent::Gap { missed: 2 });
}

#[test]
fn frozen_counter_repeats_are_counted() {
    let mut m = SequenceMonitor::new();
    assert_eq!(m.observe(17), SequenceEvent::First);
    assert_eq!(m.observe(17), SequenceEvent::Repeat { repeats: 2 });
    assert_eq!(m.observe(17), SequenceEvent::Repeat { repeats: 3 });
    assert_eq!(m.observe(18), SequenceEvent::Next);
    assert_eq!(m.observe(18), SequenceEvent::Repeat { repeats: 2 });
}
