//! The tether reel's simulated twin.
//!
//! - [`twin`]: the reel mechanism's physics and its I/O controller's registers.
//! - [`load`]: the bench load, an anchor pulling through a spring.
//! - [`lockstep`]: the reel seam's lockstep backend (twin plus tension loop in process).
//! - [`slave`]: the twin served as a Modbus RTU slave on a pseudo-terminal pair.
//! - [`bench`]: the reel bench scenario, in process (lockstep) or over the pty (real time).

pub mod bench;
pub mod load;
pub mod lockstep;
pub mod slave;
pub mod twin;

pub use lockstep::LockstepReel;
pub use twin::{OuterLoad, ReelTwin, TwinTruth};
