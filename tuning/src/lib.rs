//! Loop tuning helpers, free of rig and flight-software types so that the ground tools, the
//! simulator and the tests can share them.
//!
//! - [`step`]: the figures of a sampled step response (rise time, overshoot, settling time,
//!   steady-state error, peak).
//! - [`relay`]: Astrom-Hagglund relay identification: the ultimate gain and period from the
//!   record of a relay experiment.
//! - [`rules`]: tuning rules from the ultimate point to PID gains.

pub mod relay;
pub mod rules;
pub mod step;
