//! The ground station's configuration file (`configs/ground-station.toml`): strict TOML,
//! unknown keys refused, every value checked.

use serde::Deserialize;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// One simulator the station commands.
#[derive(Clone, Debug, Deserialize, PartialEq, Eq)]
#[serde(deny_unknown_fields)]
pub struct SimulatorEntry {
    /// Its simulator id, also its MAVLink system id (1 to 254).
    pub id: u8,
    /// Its command socket (`CommandLinkConfig::bind` on board).
    pub address: SocketAddr,
    /// `user@host` to reach its PC over ssh (`groundctl gains pull` reads the saved gains
    /// file there); without it the file is read on this machine, as in HIL.
    #[serde(default)]
    pub ssh: Option<String>,
    /// The directory of its flight logs (`groundctl collect`): on its PC when `ssh` is given
    /// (default /var/log/firmware-host), else on this machine (default `sim<N>` beside this
    /// file, as a HIL run's).
    #[serde(default)]
    pub flight_logs: Option<PathBuf>,
}

/// The ground station's configuration.
#[derive(Clone, Debug, Deserialize, PartialEq, Eq)]
#[serde(deny_unknown_fields)]
pub struct StationConfig {
    /// The station's own UDP address.
    pub bind: SocketAddr,
    /// Its MAVLink system id (255); the simulators accept commands only from it.
    pub system_id: u8,
    /// Its MAVLink component id (190, `MAV_COMP_ID_MISSIONPLANNER`).
    pub component_id: u8,
    /// The signing key file (64 hex digits, mode 0600), shared with the simulators. Relative
    /// to the configuration file's directory.
    pub key_file: PathBuf,
    /// The station's MAVLink signing link id.
    pub link_id: u8,
    /// How long to wait for a COMMAND_ACK before sending again, ms.
    pub ack_timeout_ms: u64,
    /// Sends after the first before a simulator counts as not answering.
    pub retries: u8,
    /// How long `status` (and `arm`'s check) waits for each simulator's telemetry, ms.
    pub status_timeout_ms: u64,
    /// The station's log: one JSON line per command sent or answered. Relative to the
    /// configuration file's directory.
    pub log_file: PathBuf,
    /// The simulators.
    pub simulators: Vec<SimulatorEntry>,
}

/// Why the configuration was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read the ground station configuration {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Not valid TOML, an unknown key, or a value of the wrong type.
    #[error("invalid ground station configuration {path}: {source}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's error.
        source: Box<toml::de::Error>,
    },
    /// A value out of range.
    #[error("invalid ground station configuration {path}: {problem}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
}

impl StationConfig {
    /// Read, parse and validate a configuration file; relative paths in it become relative to
    /// its directory.
    pub fn load(path: impl AsRef<Path>) -> Result<StationConfig, ConfigError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let mut config: StationConfig =
            toml::from_str(&text).map_err(|source| ConfigError::Parse {
                path: path.to_path_buf(),
                source: Box::new(source),
            })?;
        let dir = path.parent().unwrap_or(Path::new("."));
        if config.key_file.is_relative() {
            config.key_file = dir.join(&config.key_file);
        }
        if config.log_file.is_relative() {
            config.log_file = dir.join(&config.log_file);
        }
        config.validate().map_err(|problem| ConfigError::Invalid {
            path: path.to_path_buf(),
            problem,
        })?;
        Ok(config)
    }

    /// Check every value.
    pub fn validate(&self) -> Result<(), String> {
        if self.system_id == 0 {
            return Err("system_id must be 1 to 255".into());
        }
        if !(1..=10_000).contains(&self.ack_timeout_ms) {
            return Err("ack_timeout_ms must be 1 to 10000".into());
        }
        if self.retries > 20 {
            return Err("retries must be at most 20".into());
        }
        if !(1..=60_000).contains(&self.status_timeout_ms) {
            return Err("status_timeout_ms must be 1 to 60000".into());
        }
        if self.simulators.is_empty() {
            return Err("at least one [[simulators]] entry is needed".into());
        }
        for (i, sim) in self.simulators.iter().enumerate() {
            if sim.id == 0 || sim.id == 255 {
                return Err(format!("simulator id {} must be 1 to 254", sim.id));
            }
            if sim.id == self.system_id {
                return Err(format!(
                    "simulator id {} is the station's own system_id",
                    sim.id
                ));
            }
            if self.simulators[..i].iter().any(|s| s.id == sim.id) {
                return Err(format!("simulator id {} appears twice", sim.id));
            }
            if sim.address.ip().is_unspecified() || sim.address.port() == 0 {
                return Err(format!(
                    "simulator {}'s address {} must be a real host and port",
                    sim.id, sim.address
                ));
            }
        }
        Ok(())
    }

    /// `ack_timeout_ms` as a duration.
    pub fn ack_timeout(&self) -> Duration {
        Duration::from_millis(self.ack_timeout_ms)
    }

    /// `status_timeout_ms` as a duration.
    pub fn status_timeout(&self) -> Duration {
        Duration::from_millis(self.status_timeout_ms)
    }

    /// The simulator with this id.
    pub fn simulator(&self, id: u8) -> Option<&SimulatorEntry> {
        self.simulators.iter().find(|s| s.id == id)
    }

    /// Every simulator's id, in file order.
    pub fn simulator_ids(&self) -> Vec<u8> {
        self.simulators.iter().map(|s| s.id).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
bind = "127.0.0.1:0"
system_id = 255
component_id = 190
key_file = "link.key"
link_id = 3
ack_timeout_ms = 300
retries = 5
status_timeout_ms = 1500
log_file = "groundctl.jsonl"
[[simulators]]
id = 1
address = "127.0.0.1:14561"
"#;

    fn parse(text: &str) -> Result<StationConfig, String> {
        let config: StationConfig = toml::from_str(text).map_err(|e| e.to_string())?;
        config.validate()?;
        Ok(config)
    }

    #[test]
    fn the_shipped_file_is_valid() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/ground-station.toml");
        let config = StationConfig::load(&path).expect("configs/ground-station.toml is valid");
        assert_eq!(config.simulator_ids(), [1, 2, 3]);
        assert_eq!((config.system_id, config.component_id), (255, 190));
    }

    #[test]
    fn unknown_keys_and_bad_values_are_refused() {
        assert!(parse(GOOD).is_ok());
        assert!(parse(&format!("{GOOD}colour = 1\n")).is_err());
        assert!(parse(&GOOD.replace("retries = 5", "retries = 50")).is_err());
        assert!(parse(&GOOD.replace("ack_timeout_ms = 300", "ack_timeout_ms = 0")).is_err());
        assert!(parse(&GOOD.replace("id = 1", "id = 255")).is_err());
        let twice = format!("{GOOD}[[simulators]]\nid = 1\naddress = \"127.0.0.1:2\"\n");
        assert!(parse(&twice).expect_err("refused").contains("twice"));
    }
}
