//! Names of the reel fault bits in `ReelState::faults` that the monitor tells apart.

use crate::detail::Detail;

/// The outer tether is slack; the reel is taking it up.
pub const SLACK: u16 = 1 << 12;
/// The outer tether is over-tensioned; the reel is paying out.
pub const OVER_TENSION: u16 = 1 << 13;
/// The link to the reel controller is down; its watchdog has stopped the motors.
pub const LINK_DOWN: u16 = 1 << 14;
/// The controller reports that its link watchdog tripped.
pub const WATCHDOG_TRIPPED: u16 = 1 << 15;

/// The names of the set bits, for an event's detail.
pub fn describe(bits: u16, out: &mut Detail) {
    let named = [
        (SLACK, "SLACK"),
        (OVER_TENSION, "OVER_TENSION"),
        (LINK_DOWN, "LINK_DOWN"),
        (WATCHDOG_TRIPPED, "WATCHDOG_TRIPPED"),
    ];
    let mut first = true;
    for (bit, name) in named {
        if bits & bit != 0 {
            if !first {
                out.push_str("|");
            }
            out.push_str(name);
            first = false;
        }
    }
    let controller = bits & 0x0FFF;
    if controller != 0 {
        if !first {
            out.push_str("|");
        }
        let _ = core::fmt::write(out, format_args!("controller 0x{controller:03x}"));
    }
}
