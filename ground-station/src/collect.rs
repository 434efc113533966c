//! `groundctl collect <run-id>`: a flight's logs in one folder with a manifest.
//!
//! For each simulator of the station's configuration it looks through that simulator's flight
//! logs (`flight-sim<N>-<start>.mcap`; on its PC over ssh when its entry has `ssh`, else on
//! this machine, as in HIL) and takes every one whose `/onboard/cycle` records carry the run
//! id (the operator's `start` gives it; docs/onboard-log.md). It adds the vision service's
//! log and the station's own log (`log_file`), and writes `manifest.json`: each file, where it
//! came from, its size and SHA-256, and what was looked for and not found.

use crate::config::StationConfig;
use serde::Serialize;
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// Where a simulator's flight logs are on its PC when its entry names no `flight_logs`.
pub const PC_FLIGHT_LOGS: &str = "/var/log/firmware-host";

/// Why the logs could not be collected.
#[derive(Debug, thiserror::Error)]
pub enum CollectError {
    /// A file or directory could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// ssh or scp to a simulator's PC failed.
    #[error("simulator {simulator}: {what}")]
    Remote {
        /// The simulator.
        simulator: u8,
        /// What failed.
        what: String,
    },
    /// No flight log of any simulator carries the run id.
    #[error("no flight log carries run id {0}")]
    NoRun(u32),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CollectError + '_ {
    move |source| CollectError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// One file in the folder.
#[derive(Clone, Debug, Serialize, PartialEq, Eq)]
pub struct ManifestEntry {
    /// Its name in the folder.
    pub file: String,
    /// What it is: `flight log`, `vision log`, `station log`.
    pub kind: String,
    /// The simulator, for a flight log.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub simulator: Option<u8>,
    /// Where it came from: a path on this machine, or `user@host:path`.
    pub source: String,
    /// Bytes.
    pub size: u64,
    /// SHA-256, hex.
    pub sha256: String,
}

/// `manifest.json`.
#[derive(Clone, Debug, Serialize, PartialEq, Eq)]
pub struct Manifest {
    /// The run.
    pub run_id: u32,
    /// When it was collected, Unix ms.
    pub collected_unix_ms: u64,
    /// The version of groundctl that collected it.
    pub collector: String,
    /// Every file.
    pub files: Vec<ManifestEntry>,
    /// What was looked for and not found.
    pub missing: Vec<String>,
}

/// SHA-256 of a file, hex.
pub fn sha256_file(path: &Path) -> Result<(String, u64), CollectError> {
    let bytes = std::fs::read(path).map_err(io(path))?;
    let digest = Sha256::digest(&bytes);
    let hex: String = digest.iter().map(|b| format!("{b:02x}")).collect();
    Ok((hex, bytes.len() as u64))
}

/// The run ids a flight log's `/onboard/cycle` records carry (0, before any start, left
/// out). A log cut short (a killed program) is read up to its last whole record.
pub fn run_ids(mcap: &[u8]) -> Vec<u32> {
    let (messages, _) = flight_log::read_messages_lenient(mcap);
    let mut ids: Vec<u32> = Vec::new();
    for m in messages.iter().filter(|m| m.topic == "/onboard/cycle") {
        let id = serde_json::from_slice::<serde_json::Value>(&m.data)
            .ok()
            .and_then(|v| v.get("run_id").and_then(serde_json::Value::as_u64))
            .and_then(|id| u32::try_from(id).ok());
        if let Some(id) = id.filter(|id| *id != 0) {
            if !ids.contains(&id) {
                ids.push(id);
            }
        }
    }
    ids
}

fn is_flight_log(name: &str, simulator: u8) -> bool {
    name.starts_with(&format!("flight-sim{simulator}-")) && name.ends_with(".mcap")
}

/// A simulator's candidate flight logs, copied into `staging`: (local copy, source).
fn fetch_candidates(
    config: &StationConfig,
    config_dir: &Path,
    simulator: u8,
    staging: &Path,
) -> Result<Vec<(PathBuf, String)>, CollectError> {
    let entry = config.simulator(simulator);
    let ssh = entry.and_then(|e| e.ssh.clone());
    let dir = entry.and_then(|e| e.flight_logs.clone());
    let mut out = Vec::new();
    match ssh {
        Some(target) => {
            let dir = dir.unwrap_or_else(|| PathBuf::from(PC_FLIGHT_LOGS));
            let remote = |what: String| CollectError::Remote { simulator, what };
            let listing = std::process::Command::new("ssh")
                .args(["-o", "BatchMode=yes", &target, "ls", "-1"])
                .arg(&dir)
                .output()
                .map_err(|e| remote(format!("ssh {target}: {e}")))?;
            if !listing.status.success() {
                return Err(remote(format!(
                    "ssh {target} ls {}: {}",
                    dir.display(),
                    String::from_utf8_lossy(&listing.stderr).trim()
                )));
            }
            for name in String::from_utf8_lossy(&listing.stdout).lines() {
                let name = name.trim();
                if !is_flight_log(name, simulator) {
                    continue;
                }
                let from = format!("{target}:{}", dir.join(name).display());
                let local = staging.join(name);
                let status = std::process::Command::new("scp")
                    .args(["-q", "-o", "BatchMode=yes", &from])
                    .arg(&local)
                    .status()
                    .map_err(|e| remote(format!("scp {from}: {e}")))?;
                if !status.success() {
                    return Err(remote(format!("scp {from}: {status}")));
                }
                out.push((local, from));
            }
        }
        None => {
            let dir = match dir {
                Some(d) if d.is_relative() => config_dir.join(d),
                Some(d) => d,
                None => config_dir.join(format!("sim{simulator}")),
            };
            let Ok(entries) = std::fs::read_dir(&dir) else {
                return Ok(out);
            };
            let mut names: Vec<PathBuf> = entries
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    p.file_name()
                        .and_then(|n| n.to_str())
                        .is_some_and(|n| is_flight_log(n, simulator))
                })
                .collect();
            names.sort();
            for p in names {
                let source = p.display().to_string();
                out.push((p, source));
            }
        }
    }
    Ok(out)
}

/// Copy `from` into `out` as `name` and list it.
fn add(
    files: &mut Vec<ManifestEntry>,
    out: &Path,
    from: &Path,
    name: String,
    kind: &str,
    simulator: Option<u8>,
    source: String,
) -> Result<(), CollectError> {
    let to = out.join(&name);
    if from != to {
        std::fs::copy(from, &to).map_err(io(from))?;
    }
    let (sha256, size) = sha256_file(&to)?;
    files.push(ManifestEntry {
        file: name,
        kind: kind.into(),
        simulator,
        source,
        size,
        sha256,
    });
    Ok(())
}

/// Collect run `run_id` into `out` (created; files already in it are replaced). `config_dir`
/// anchors the defaults of a HIL run (`sim<N>/`, `vision.log` beside the configuration);
/// `vision_log` overrides where the vision service's log is.
pub fn collect(
    config: &StationConfig,
    config_dir: &Path,
    run_id: u32,
    out: &Path,
    vision_log: Option<&Path>,
) -> Result<Manifest, CollectError> {
    std::fs::create_dir_all(out).map_err(io(out))?;
    let staging = out.join(".staging");
    std::fs::create_dir_all(&staging).map_err(io(&staging))?;
    let mut files = Vec::new();
    let mut missing = Vec::new();
    for simulator in config.simulator_ids() {
        let candidates = fetch_candidates(config, config_dir, simulator, &staging)?;
        let mut found = false;
        for (local, source) in candidates {
            let bytes = std::fs::read(&local).map_err(io(&local))?;
            if run_ids(&bytes).contains(&run_id) {
                let name = local
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_else(|| format!("flight-sim{simulator}.mcap"));
                add(
                    &mut files,
                    out,
                    &local,
                    name,
                    "flight log",
                    Some(simulator),
                    source,
                )?;
                found = true;
            }
        }
        if !found {
            missing.push(format!(
                "simulator {simulator}: no flight log carries run id {run_id}"
            ));
        }
    }
    if !files.iter().any(|f| f.kind == "flight log") {
        let _ = std::fs::remove_dir_all(&staging);
        return Err(CollectError::NoRun(run_id));
    }
    let vision = vision_log
        .map(Path::to_path_buf)
        .unwrap_or_else(|| config_dir.join("vision.log"));
    if vision.is_file() {
        let source = vision.display().to_string();
        add(
            &mut files,
            out,
            &vision,
            "vision.log".into(),
            "vision log",
            None,
            source,
        )?;
    } else {
        missing.push(format!("the vision log {}", vision.display()));
    }
    if config.log_file.is_file() {
        let source = config.log_file.display().to_string();
        add(
            &mut files,
            out,
            &config.log_file,
            "groundctl.jsonl".into(),
            "station log",
            None,
            source,
        )?;
    } else {
        missing.push(format!("the station log {}", config.log_file.display()));
    }
    let _ = std::fs::remove_dir_all(&staging);
    let manifest = Manifest {
        run_id,
        collected_unix_ms: std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_millis() as u64),
        collector: format!(
            "groundctl {} ({})",
            env!("CARGO_PKG_VERSION"),
            env!("TESTBED_GIT_HASH")
        ),
        files,
        missing,
    };
    let path = out.join("manifest.json");
    let mut text = serde_json::to_string_pretty(&manifest).unwrap_or_default();
    text.push('\n');
    std::fs::write(&path, text).map_err(io(&path))?;
    Ok(manifest)
}
