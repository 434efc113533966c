//! The AprilTag 36h11 family: the codes of the first tags and where each code bit sits.
//!
//! Codes and bit positions are those of the public AprilTag 3 library (`tag36h11.c`, University
//! of Michigan, BSD licence). Only the first tags are carried: the rig's markers and the
//! calibration board use low ids. A code bit of 1 is a white cell; bit 35 (the most
//! significant) is the first entry of the position tables.

/// How many tags this table carries (ids `0..TAG_COUNT`).
pub const TAG_COUNT: u32 = 64;

/// Cells across the tag, black border included.
pub const CELLS: usize = 8;

/// The first codes of the 36h11 family, by id.
const CODES: [u64; TAG_COUNT as usize] = [
    0xd7e00984b,
    0xdda664ca7,
    0xdc4a1c821,
    0xe17b470e9,
    0xef91d01b1,
    0xf429cdd73,
    0x05da29225,
    0x1106cba43,
    0x223bed79d,
    0x21f51213c,
    0x33eb19ca6,
    0x3f76eb0f8,
    0x469a97414,
    0x45dcfe0b0,
    0x4a6465f72,
    0x51801db96,
    0x5eb946b4e,
    0x68a7cc2ec,
    0x6f0ba2652,
    0x78765559d,
    0x87b83d129,
    0x86cc4a5c5,
    0x8b64df90f,
    0x9c577b611,
    0xa3810f2f5,
    0xaf4d75b83,
    0xb59a03fef,
    0xbb1096f85,
    0xd1b92fc76,
    0xd0dd509d2,
    0xe2cfda160,
    0x2ff497c63,
    0x47240671b,
    0x5047a2e55,
    0x635ca87c7,
    0x691254166,
    0x68f43d94a,
    0x6ef24bdb6,
    0x8cdd8f886,
    0x9de96b718,
    0xaff6e5a8a,
    0xbae46f029,
    0xd225b6d59,
    0xdf8ba8c01,
    0xe3744a22f,
    0xfbb59375d,
    0x18a916828,
    0x22f29c1ba,
    0x286887d58,
    0x41392322e,
    0x75d18ecd1,
    0x87c302743,
    0x8c6317ba9,
    0x9e40f36d7,
    0xc0e5a806a,
    0xcc78cb87c,
    0x12d2f2d01,
    0x379f36a21,
    0x6973f59ac,
    0x7789ea9f4,
    0x8f1c73e84,
    0x8dd287a20,
    0x94a4eee4c,
    0xa455379b5,
];

/// Column of each code bit (1..=6, inside the one-cell border), most significant bit first.
const BIT_X: [u8; 36] = [
    1, 2, 3, 4, 5, 2, 3, 4, 3, 6, 6, 6, 6, 6, 5, 5, 5, 4, 6, 5, 4, 3, 2, 5, 4, 3, 4, 1, 1, 1, 1, 1,
    2, 2, 2, 3,
];
/// Row of each code bit (1..=6, inside the one-cell border), most significant bit first.
const BIT_Y: [u8; 36] = [
    1, 1, 1, 1, 1, 2, 2, 2, 3, 1, 2, 3, 4, 5, 2, 3, 4, 3, 6, 6, 6, 6, 6, 5, 5, 5, 4, 6, 5, 4, 3, 2,
    5, 4, 3, 4,
];

/// The tag's cells as OpenCV's ArUco module expects them upright, `cells[row][col]`, row 0
/// at the top of the marker image; `true` is white.
/// `None` for an id this table does not carry.
pub fn cells(id: u32) -> Option<[[bool; CELLS]; CELLS]> {
    let code = *CODES.get(usize::try_from(id).ok()?)?;
    let mut cells = [[false; CELLS]; CELLS];
    for bit in 0..36 {
        if code & (1u64 << (35 - bit)) != 0 {
            // OpenCV's DICT_APRILTAG_36h11 holds each tag a half turn from the AprilTag
            // library's bit positions; follow OpenCV so corner order agrees with its detector.
            cells[CELLS - 1 - usize::from(BIT_Y[bit])][CELLS - 1 - usize::from(BIT_X[bit])] = true;
        }
    }
    Some(cells)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn border_is_black_and_codes_differ() {
        let a = cells(0).expect("tag 0");
        assert!(a[0].iter().chain(&a[CELLS - 1]).all(|white| !white));
        assert!(a.iter().all(|row| !row[0] && !row[CELLS - 1]));
        assert_ne!(cells(0), cells(1));
        assert!(cells(TAG_COUNT).is_none());
    }

    #[test]
    fn every_data_cell_is_used_once() {
        let mut seen = [[false; CELLS]; CELLS];
        for bit in 0..36 {
            let (x, y) = (usize::from(BIT_X[bit]), usize::from(BIT_Y[bit]));
            assert!((1..=6).contains(&x) && (1..=6).contains(&y));
            assert!(!seen[y][x], "cell ({x}, {y}) used twice");
            seen[y][x] = true;
        }
    }
}
