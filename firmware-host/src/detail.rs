//! Fixed-capacity text: what an event or a safety transition says, without an allocation.
//! It uses no other module, so the safety monitor and the events can both carry it.

use core::fmt;
use serde::{Serialize, Serializer};

/// Bytes of text an event carries; longer text is cut at a character boundary.
pub const DETAIL_CAPACITY: usize = 96;

/// Fixed-capacity UTF-8 text: an event's detail without an allocation.
///
/// Written through [`core::fmt::Write`], so a seam error's `Display` goes straight into the
/// buffer; what does not fit is cut at the last whole character.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct Detail {
    bytes: [u8; DETAIL_CAPACITY],
    len: u8,
    truncated: bool,
}

impl Detail {
    /// No text.
    pub const EMPTY: Detail = Detail {
        bytes: [0; DETAIL_CAPACITY],
        len: 0,
        truncated: false,
    };

    /// `text`, cut to [`DETAIL_CAPACITY`] bytes at a character boundary.
    pub fn new(text: &str) -> Self {
        let mut d = Detail::EMPTY;
        d.push_str(text);
        d
    }

    /// The `Display` of `value`, cut to [`DETAIL_CAPACITY`] bytes at a character boundary.
    pub fn display(value: &dyn fmt::Display) -> Self {
        let mut d = Detail::EMPTY;
        // `Detail`'s writer never fails; a failing `Display` leaves what it wrote so far.
        let _ = fmt::write(&mut d, format_args!("{value}"));
        d
    }

    /// The text.
    pub fn as_str(&self) -> &str {
        let bytes = &self.bytes[..usize::from(self.len)];
        // Only whole characters of `&str`s are ever copied in; the fallback is unreachable.
        core::str::from_utf8(bytes).unwrap_or("")
    }

    /// True when text was cut off.
    pub fn is_truncated(&self) -> bool {
        self.truncated
    }

    /// Append `text`, as much of it as fits, cut at a character boundary.
    pub fn push_str(&mut self, text: &str) {
        let used = usize::from(self.len);
        let room = DETAIL_CAPACITY - used;
        let mut take = text.len().min(room);
        while !text.is_char_boundary(take) {
            take -= 1;
        }
        if take < text.len() {
            self.truncated = true;
        }
        self.bytes[used..used + take].copy_from_slice(&text.as_bytes()[..take]);
        // `used + take <= DETAIL_CAPACITY = 96` fits a u8.
        self.len = (used + take) as u8;
    }
}

impl Default for Detail {
    fn default() -> Self {
        Detail::EMPTY
    }
}

impl fmt::Write for Detail {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        self.push_str(s);
        Ok(())
    }
}

impl fmt::Debug for Detail {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Debug::fmt(self.as_str(), f)
    }
}

impl fmt::Display for Detail {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl Serialize for Detail {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_str(self.as_str())
    }
}
