//! The on-board program of one simulator's PC: its configuration file, the wiring of the
//! real drivers to the flight loop, and the `fly` run with its real-time set-up, signals,
//! flight log and orderly stop.
//!
//! - [`config`]: `configs/onboard/*.toml`, what differs per PC (devices, addresses,
//!   real-time settings), loaded as strictly as every other file;
//! - [`fly`]: the run itself, start to stop, with its exit codes;
//! - [`check`]: `check-onboard`, which prints the wiring and opens every device without
//!   opening a valve;
//! - [`check_config`]: `check-config`, the whole on-board set validated before a start
//!   (files, profile, key permissions; with `--devices`, [`check`]'s device checks);
//! - [`identity`]: the hashes of the configuration parts the formation must share, which the
//!   ground station compares before it arms;
//! - [`operator`]: the command link on the control thread: the operator's commands applied
//!   between cycles, the peers and the ground station watched, status and STATUSTEXT out.

pub mod check;
pub mod check_config;
pub mod config;
pub mod fly;
pub mod identity;
pub mod operator;
pub(crate) mod params;
pub mod signals;

pub use config::{OnboardConfig, ValveOutputs};
