//! The operator's ground station for the three simulators: `groundctl` and its library.
//!
//! - [`config::StationConfig`]: `configs/ground-station.toml`, strict and validated;
//! - [`station::Station`]: a signed MAVLink 2 socket to the simulators' command links
//!   (`ground_link::CommandLink`): [`station::Station::status`] collects their telemetry,
//!   [`station::Station::command`] sends an `OperatorCommand` as COMMAND_LONG and waits for
//!   each COMMAND_ACK with bounded retries, [`station::Station::start_at`] starts a run with a
//!   fresh run id, [`station::Station::arm`] arms only if every simulator flies the same
//!   shared configuration ([`station::check_identity`]);
//! - [`collect`]: `groundctl collect`, a run's flight logs, the vision and station logs in one
//!   folder with a manifest;
//! - [`journal::Journal`]: the station's own log, one JSON line per command sent or answered;
//! - [`ground_now`]: the ground station's clock, this host's CLOCK_MONOTONIC (the clock the
//!   vision service stamps its fixes on, and the one `Start { at }` is given on);
//! - [`tune`]: the terminal tuner (`groundctl tune`) over the [`tune::TuneLink`] trait.

pub mod collect;
pub mod config;
pub mod gains;
pub mod journal;
pub mod params;
pub mod station;
pub mod tune;

pub use config::{ConfigError, SimulatorEntry, StationConfig};
pub use journal::Journal;
pub use station::{
    Answer, ArmRefused, CommandResult, IdentityMismatch, SharedPart, SimStatus, Station,
    StationError, check_identity, parse_at,
};

use nix::time::{ClockId, clock_gettime};
use rig_api::Timestamp;

/// The ground station's clock: this host's CLOCK_MONOTONIC, ns.
pub fn ground_now() -> Timestamp {
    // CLOCK_MONOTONIC always exists on Linux; clock_gettime fails only for an unknown clock.
    match clock_gettime(ClockId::CLOCK_MONOTONIC) {
        Ok(t) => Timestamp::from_nanos(
            u64::try_from(t.tv_sec()).unwrap_or(0) * 1_000_000_000
                + u64::try_from(t.tv_nsec()).unwrap_or(0),
        ),
        Err(_) => Timestamp::ZERO,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::{SystemTime, UNIX_EPOCH};

    #[test]
    fn the_ground_clock_is_monotonic_time_not_the_wall_clock() {
        let wall_ns = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(0);
        let a = ground_now();
        let b = ground_now();
        assert!(a > Timestamp::ZERO && b >= a);
        // CLOCK_MONOTONIC counts from boot: far below the Unix time of any year after 1990.
        assert!(
            a.as_nanos() < wall_ns / 2,
            "{a:?} looks like the wall clock"
        );
    }
}
