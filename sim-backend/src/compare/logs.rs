//! Reading a floor run's on-board flight logs for the comparison: which simulator each log
//! is, its cycle records (through the serve judge's reader, [`FlownLog`]) and the files it
//! flew with (the MCAP attachments), checked to be one run's.

use super::CompareError;
use crate::serve::judge::FlownLog;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Two logs of one run were started within this of each other (the unix second in the file
/// name `flight-sim<N>-<unix s>.mcap`, as `fly` names it), s.
pub const SAME_RUN_WITHIN_S: u64 = 60;

/// The attachments the simulation needs of every log.
pub const NEEDED_ATTACHMENTS: [&str; 4] = ["onboard.toml", "rig.toml", "gains.toml", "profile.csv"];

/// One simulator's flight log.
#[derive(Clone, Debug)]
pub struct OnboardLog {
    /// The file.
    pub path: PathBuf,
    /// The simulator id its metadata names.
    pub simulator: u8,
    /// Whether the file was finished (a clean stop).
    pub complete: bool,
    /// Its `/onboard/cycle` records, as the serve judge reads them.
    pub flown: FlownLog,
    /// Its attachments by name.
    pub attachments: BTreeMap<String, Vec<u8>>,
    /// The on-board metadata record.
    pub metadata: BTreeMap<String, String>,
}

impl OnboardLog {
    /// Read one flight log, finished or not.
    pub fn read(path: &Path) -> Result<OnboardLog, CompareError> {
        let bytes = std::fs::read(path).map_err(|source| CompareError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let not_a_log = |reason: String| CompareError::NotALog {
            path: path.to_path_buf(),
            reason,
        };
        let reader = mcap::read::LinearReader::new_with_options(
            &bytes,
            mcap::read::Options::IgnoreEndMagic.into(),
        )
        .map_err(|e| not_a_log(e.to_string()))?;
        let mut attachments = BTreeMap::new();
        let mut metadata = BTreeMap::new();
        // Attachments and metadata come first; a killed run's file ends in a broken chunk.
        for record in reader {
            match record {
                Ok(mcap::records::Record::Attachment { header, data, .. }) => {
                    attachments.insert(header.name.clone(), data.into_owned());
                }
                Ok(mcap::records::Record::Metadata(m)) if m.name == "onboard" => {
                    metadata = m.metadata;
                }
                Ok(_) => {}
                Err(_) => break,
            }
        }
        let (messages, complete) = flight_log::read_messages_lenient(&bytes);
        let mut flown = FlownLog::default();
        for m in messages.iter().filter(|m| m.topic == "/onboard/cycle") {
            if let Ok(v) = serde_json::from_slice::<serde_json::Value>(&m.data) {
                flown.record(&v);
            }
        }
        let simulator = metadata
            .get("simulator")
            .and_then(|s| s.parse::<u8>().ok())
            .ok_or_else(|| {
                not_a_log("no `onboard` metadata naming the simulator: not a flight log".into())
            })?;
        Ok(OnboardLog {
            path: path.to_path_buf(),
            simulator,
            complete,
            flown,
            attachments,
            metadata,
        })
    }

    /// An attachment's text.
    pub fn attachment_text(&self, name: &'static str) -> Result<String, CompareError> {
        let bytes = self
            .attachments
            .get(name)
            .ok_or(CompareError::MissingAttachment {
                simulator: self.simulator,
                path: self.path.clone(),
                name,
            })?;
        String::from_utf8(bytes.clone()).map_err(|_| CompareError::NotALog {
            path: self.path.clone(),
            reason: format!("attachment {name} is not text"),
        })
    }

    /// The unix second `fly` put into the file name, if it is a `fly` name.
    pub fn started_unix_s(&self) -> Option<u64> {
        let stem = self.path.file_stem()?.to_str()?;
        stem.rsplit('-').next()?.parse().ok()
    }
}

fn newest_mcap(dir: &Path) -> Result<Option<PathBuf>, CompareError> {
    let entries = std::fs::read_dir(dir).map_err(|source| CompareError::Read {
        path: dir.to_path_buf(),
        source,
    })?;
    Ok(entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .max_by_key(|p| std::fs::metadata(p).and_then(|m| m.modified()).ok()))
}

/// The log files under the inputs: a file is a log; a directory with `sim<N>/`
/// subdirectories (a HIL run directory) gives the newest log of each; any other directory
/// gives every `.mcap` in it.
pub fn find_logs(inputs: &[PathBuf]) -> Result<Vec<PathBuf>, CompareError> {
    let mut found = Vec::new();
    for input in inputs {
        if input.is_file() {
            found.push(input.clone());
            continue;
        }
        if !input.is_dir() {
            return Err(CompareError::Read {
                path: input.clone(),
                source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
            });
        }
        let entries = std::fs::read_dir(input).map_err(|source| CompareError::Read {
            path: input.clone(),
            source,
        })?;
        let mut sim_dirs = Vec::new();
        let mut files = Vec::new();
        for p in entries.filter_map(|e| e.ok().map(|e| e.path())) {
            let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
            if p.is_dir() && name.starts_with("sim") && name[3..].parse::<u8>().is_ok() {
                sim_dirs.push(p);
            } else if p.extension().is_some_and(|x| x == "mcap") {
                files.push(p);
            }
        }
        sim_dirs.sort();
        files.sort();
        let before = found.len();
        if sim_dirs.is_empty() {
            found.extend(files);
        } else {
            for d in sim_dirs {
                found.extend(newest_mcap(&d)?);
            }
        }
        if found.len() == before {
            return Err(CompareError::NoLogs {
                path: input.clone(),
            });
        }
    }
    Ok(found)
}

/// The simulators a set of logs' profiles name: each profile's own and the one it reels to.
pub fn named_simulators(logs: &[OnboardLog]) -> Vec<u8> {
    let mut ids: Vec<u8> = Vec::new();
    for log in logs {
        ids.push(log.simulator);
        if let Ok(text) = log.attachment_text("profile.csv") {
            if let Ok(p) = guidance::profile::parse_profile(&text) {
                ids.push(p.header.next_simulator_id);
            }
        }
    }
    ids.sort_unstable();
    ids.dedup();
    ids
}

/// Read the logs and check they are one formation run's: one log per simulator, each with
/// cycle records and every attachment the simulation needs, the same rig and gains, profiles
/// of one plan, started together, and every simulator the profiles name present.
pub fn read_run(paths: &[PathBuf]) -> Result<Vec<OnboardLog>, CompareError> {
    let mut logs: Vec<OnboardLog> = Vec::new();
    for p in paths {
        let log = OnboardLog::read(p)?;
        if let Some(other) = logs.iter().find(|l| l.simulator == log.simulator) {
            return Err(CompareError::MixedRuns(format!(
                "two logs of simulator {}: {} and {}",
                log.simulator,
                other.path.display(),
                log.path.display()
            )));
        }
        logs.push(log);
    }
    logs.sort_by_key(|l| l.simulator);
    for log in &logs {
        for name in NEEDED_ATTACHMENTS {
            log.attachment_text(name)?;
        }
        if log.flown.samples.is_empty() {
            return Err(CompareError::NoCycles {
                simulator: log.simulator,
                path: log.path.clone(),
            });
        }
    }
    for id in named_simulators(&logs) {
        if !logs.iter().any(|l| l.simulator == id) {
            return Err(CompareError::MissingSimulator {
                simulator: id,
                given: logs.iter().map(|l| l.path.clone()).collect(),
            });
        }
    }
    let Some(first) = logs.first() else {
        return Err(CompareError::NoLogs {
            path: paths.first().cloned().unwrap_or_default(),
        });
    };
    for log in &logs[1..] {
        for name in ["rig.toml", "gains.toml"] {
            if log.attachments.get(name) != first.attachments.get(name) {
                return Err(CompareError::MixedRuns(format!(
                    "{} and {} flew different {name} files",
                    first.path.display(),
                    log.path.display()
                )));
            }
        }
        let header = |l: &OnboardLog| {
            l.attachment_text("profile.csv")
                .ok()
                .and_then(|t| guidance::profile::parse_profile(&t).ok())
                .map(|p| (p.header.scenario, p.header.deployment, p.header.rig))
        };
        if header(log) != header(first) {
            return Err(CompareError::MixedRuns(format!(
                "{} and {} flew profiles of different plans (scenario, deployment or rig)",
                first.path.display(),
                log.path.display()
            )));
        }
        if let (Some(a), Some(b)) = (first.started_unix_s(), log.started_unix_s()) {
            if a.abs_diff(b) > SAME_RUN_WITHIN_S {
                return Err(CompareError::MixedRuns(format!(
                    "{} and {} were started {} s apart (one run's programs start together, \
                     within {SAME_RUN_WITHIN_S} s)",
                    first.path.display(),
                    log.path.display(),
                    a.abs_diff(b)
                )));
            }
        }
    }
    Ok(logs)
}
