//! Watching the gyro's sequence counter: gaps (dropped messages) and a frozen counter.

use crate::frame::SEQUENCE_MODULUS;

/// What one new counter value means.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SequenceEvent {
    /// The first counter seen (after start or a reopen).
    First,
    /// The next counter, as expected.
    Next,
    /// The counter jumped: `missed` messages were lost.
    Gap {
        /// Messages missing between the previous counter and this one.
        missed: u8,
    },
    /// The same counter as the previous message; `repeats` is how many messages in a row
    /// carried it (2 for the first repeat).
    Repeat {
        /// Consecutive messages carrying this counter, this one included.
        repeats: u32,
    },
}

impl SequenceEvent {
    /// Counter steps since the previous message (0 for the first message and for a repeat).
    pub fn steps(&self) -> u32 {
        match *self {
            SequenceEvent::First | SequenceEvent::Repeat { .. } => 0,
            SequenceEvent::Next => 1,
            SequenceEvent::Gap { missed } => u32::from(missed) + 1,
        }
    }
}

/// Follows the counter modulo 128 (127 is followed by 0 without a gap).
#[derive(Clone, Copy, Debug, Default)]
pub struct SequenceMonitor {
    last: Option<u8>,
    repeats: u32,
}

impl SequenceMonitor {
    /// Nothing seen yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Forget the previous counter (after a reopen: the next one is a new start).
    pub fn reset(&mut self) {
        *self = Self::default();
    }

    /// Take the next counter.
    pub fn observe(&mut self, sequence: u8) -> SequenceEvent {
        let seq = sequence % SEQUENCE_MODULUS;
        let event = match self.last {
            None => SequenceEvent::First,
            Some(last) => {
                let diff = (seq + SEQUENCE_MODULUS - last) % SEQUENCE_MODULUS;
                match diff {
                    0 => SequenceEvent::Repeat {
                        repeats: self.repeats + 1,
                    },
                    1 => SequenceEvent::Next,
                    d => SequenceEvent::Gap { missed: d - 1 },
                }
            }
        };
        self.repeats = match event {
            SequenceEvent::Repeat { repeats } => repeats,
            _ => 1,
        };
        self.last = Some(seq);
        event
    }
}
