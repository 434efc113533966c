//! The station's own log: one JSON object per line, appended and flushed as it happens.

use crate::ground_now;
use serde_json::{Value, json};
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

/// An open log file.
#[derive(Debug)]
pub struct Journal {
    path: PathBuf,
    file: File,
}

impl Journal {
    /// Open `path` for appending (created if missing, with its directory).
    pub fn open(path: &Path) -> std::io::Result<Journal> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)?;
        }
        let file = OpenOptions::new().create(true).append(true).open(path)?;
        Ok(Journal {
            path: path.to_path_buf(),
            file,
        })
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Append one event: `fields` (an object) plus `unix_ms` (wall clock) and `ground_ns`
    /// (the ground station's clock). A write error is reported on stderr, not fatal: the
    /// command has gone out already.
    pub fn record(&mut self, event: &str, fields: Value) {
        let unix_ms = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_millis() as u64)
            .unwrap_or(0);
        let mut line = json!({
            "unix_ms": unix_ms,
            "ground_ns": ground_now().as_nanos(),
            "event": event,
        });
        if let (Some(line), Value::Object(fields)) = (line.as_object_mut(), fields) {
            line.extend(fields);
        }
        // One write per line: lines of two groundctl processes (watch and a command, say)
        // appending to one file do not interleave.
        let result = serde_json::to_vec(&line)
            .map_err(std::io::Error::other)
            .and_then(|mut bytes| {
                bytes.push(b'\n');
                self.file.write_all(&bytes)
            })
            .and_then(|()| self.file.flush());
        if let Err(e) = result {
            eprintln!(
                "groundctl: cannot write the station log {}: {e}",
                self.path.display()
            );
        }
    }
}
