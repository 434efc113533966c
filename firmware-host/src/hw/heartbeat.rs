//! The heartbeat that feeds the valve-power watchdog: the control loop toggles it once per
//! completed cycle, so a hung, killed or crashed program stops the toggle and the watchdog
//! cuts valve power. Backends: a GPIO line
//! ([`crate::hw::gpio::GpioHeartbeat`]) on the rig, heartbeat messages on the valve channel
//! ([`crate::hw::valve_channel::ValveChannelHeartbeat`]) in HIL.

use rig_api::ValveError;

/// A heartbeat output: toggled once per control cycle, so whoever powers the valves can cut
/// them when it stops.
pub trait HeartbeatOutput: Send {
    /// Flip the level; returns the new level.
    fn toggle(&mut self) -> Result<bool, ValveError>;
}
