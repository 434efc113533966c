//! Real backends of the hardware seams on the on-board Linux PC.

pub mod clock;
pub mod gpio;
pub mod heartbeat;
pub mod pwm;
pub mod realtime;
pub mod valve_channel;
