//! The on-board PC's own configuration (`configs/onboard.toml`): which GPIO lines drive the
//! valves. Parsed as strictly as the rig files: unknown keys are errors, values are checked.

use rig_api::THRUSTER_COUNT;
use serde::Deserialize;
use std::path::{Path, PathBuf};
use testbed_config::{ConfigError, Problem};

/// The whole file.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OnboardConfig {
    /// The valve output lines.
    pub valve_outputs: ValveOutputs,
}

/// The GPIO lines of the eight valves.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ValveOutputs {
    /// GPIO character device, e.g. /dev/gpiochip0.
    pub chip_path: PathBuf,
    /// Line offset of each valve, in thruster order (T1..T8).
    pub line_offsets: [u32; THRUSTER_COUNT],
    /// True if a low line opens the valve (driver board inverts).
    #[serde(default)]
    pub active_low: bool,
}

impl OnboardConfig {
    /// Parse and check a file's text; `file` names it in errors.
    pub fn parse(file: &Path, text: &str) -> Result<Self, ConfigError> {
        let parse_error = |key: String, reason: String| ConfigError::Parse {
            file: file.to_path_buf(),
            problem: Problem { key, reason },
        };
        let de = toml::Deserializer::parse(text)
            .map_err(|e| parse_error(String::new(), e.to_string().trim_end().to_string()))?;
        let config: OnboardConfig = serde_path_to_error::deserialize(de).map_err(|e| {
            let key = e.path().to_string();
            let key = if key == "." { String::new() } else { key };
            parse_error(key, e.into_inner().to_string().trim_end().to_string())
        })?;
        let problems = config.problems();
        if problems.is_empty() {
            Ok(config)
        } else {
            Err(ConfigError::Invalid {
                file: file.to_path_buf(),
                problems,
            })
        }
    }

    /// Read, parse and check a file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            file: path.to_path_buf(),
            source,
        })?;
        Self::parse(path, &text)
    }

    fn problems(&self) -> Vec<Problem> {
        let mut problems = Vec::new();
        let v = &self.valve_outputs;
        if v.chip_path.as_os_str().is_empty() {
            problems.push(Problem {
                key: "valve_outputs.chip_path".into(),
                reason: "must not be empty".into(),
            });
        }
        for (i, offset) in v.line_offsets.iter().enumerate() {
            if v.line_offsets[..i].contains(offset) {
                problems.push(Problem {
                    key: format!("valve_outputs.line_offsets[{i}]"),
                    reason: format!("line {offset} is used twice"),
                });
            }
        }
        problems
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_shipped_file_and_rejects_bad_ones() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/onboard.toml");
        let config = OnboardConfig::load(&path).expect("shipped onboard.toml loads");
        assert_eq!(config.valve_outputs.line_offsets.len(), THRUSTER_COUNT);

        let f = Path::new("x.toml");
        let twice =
            "[valve_outputs]\nchip_path = \"/dev/gpiochip0\"\nline_offsets = [1,2,3,4,5,6,7,1]\n";
        let err = OnboardConfig::parse(f, twice).expect_err("duplicate line");
        assert_eq!(err.problems()[0].key, "valve_outputs.line_offsets[7]");

        let short = "[valve_outputs]\nchip_path = \"/dev/gpiochip0\"\nline_offsets = [1,2,3]\n";
        assert!(OnboardConfig::parse(f, short).is_err());

        let unknown = "[valve_outputs]\nchip_path = \"/dev/gpiochip0\"\nline_offsets = [0,1,2,3,4,5,6,7]\nspeed = 3\n";
        let err = OnboardConfig::parse(f, unknown).expect_err("unknown key");
        assert!(err.to_string().contains("speed"), "{err}");
    }
}
