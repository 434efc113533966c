//! `firmware-host check-config`: validate a complete on-board set before a start, as the
//! systemd unit does in its `ExecStartPre` (docs/deploy.md).
//!
//! The set is the on-board file, the rig and gains files it names, the profile (with the arm
//! check the flight software makes) or the `[reference]`, and the signing key: present, 64 hex
//! digits, owned by the user the program runs as and readable by that user only (mode 0600 or
//! 0400). Every problem names its file, its key and the reason. With `devices` it also opens
//! every device the on-board file names, through [`super::check::check_onboard`], without
//! opening a valve.

use super::check::{self, CheckReport};
use super::config::OnboardConfig;
use super::fly;
use core::time::Duration;
use std::fmt;
use std::path::{Path, PathBuf};
use testbed_config::ConfigError;

/// Exit code: the set is valid (and, with `--devices`, every device opened).
pub const EXIT_OK: u8 = 0;
/// Exit code: a file or the key is invalid (the problems are printed).
pub const EXIT_INVALID: u8 = 1;
/// Exit code: the files are valid but a device failed (`--devices`).
pub const EXIT_DEVICE: u8 = 3;

/// One problem: the file, the key in it (empty for the whole file), and why.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Finding {
    /// The file the problem is in.
    pub file: PathBuf,
    /// The dotted key in that file, or empty when the whole file is meant.
    pub key: String,
    /// What is wrong.
    pub reason: String,
}

impl fmt::Display for Finding {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.key.is_empty() {
            write!(f, "{}: {}", self.file.display(), self.reason)
        } else {
            write!(
                f,
                "{}: `{}`: {}",
                self.file.display(),
                self.key,
                self.reason
            )
        }
    }
}

/// What to check beyond the files.
#[derive(Clone, Debug, Default)]
pub struct CheckConfigOptions {
    /// The uid that must own the key file (`None`: the effective uid of this process, which
    /// under the unit is the service user).
    pub key_owner: Option<u32>,
    /// Also open every device, waiting this long for each to answer.
    pub devices: Option<Duration>,
}

/// The result of a check.
#[derive(Debug, Default)]
pub struct ConfigCheck {
    /// What was found valid, one line each.
    pub passed: Vec<String>,
    /// The problems with the files and the key.
    pub problems: Vec<Finding>,
    /// Notes that do not fail the check (an unsigned link, the real-time grant, a silent
    /// ground station).
    pub notes: Vec<String>,
    /// The devices' results (`--devices` only).
    pub devices: Option<CheckReport>,
    /// The devices that failed (`--devices` only).
    pub device_problems: Vec<Finding>,
}

impl ConfigCheck {
    /// The documented exit code: [`EXIT_INVALID`] before [`EXIT_DEVICE`].
    pub fn exit_code(&self) -> u8 {
        if !self.problems.is_empty() {
            EXIT_INVALID
        } else if !self.device_problems.is_empty() {
            EXIT_DEVICE
        } else {
            EXIT_OK
        }
    }
}

fn findings(error: &ConfigError, fallback: &Path) -> Vec<Finding> {
    let file = match error {
        ConfigError::Read { file, .. }
        | ConfigError::Parse { file, .. }
        | ConfigError::Invalid { file, .. } => file.clone(),
        _ => fallback.to_path_buf(),
    };
    let mut out: Vec<Finding> = error
        .problems()
        .into_iter()
        .map(|p| Finding {
            file: file.clone(),
            key: p.key,
            reason: p.reason,
        })
        .collect();
    if out.is_empty() {
        out.push(Finding {
            file,
            key: String::new(),
            reason: error.to_string(),
        });
    }
    out
}

/// The key file's problems: missing, unreadable, wrong owner, readable or writable by group or
/// others, or not 64 hex digits.
fn key_problems(onboard_file: &Path, key_file: &Path, owner: u32) -> Vec<Finding> {
    use std::os::unix::fs::MetadataExt;
    let finding = |reason: String| Finding {
        file: key_file.to_path_buf(),
        key: String::new(),
        reason,
    };
    let named = format!(
        "(named by `ground_link.signing.key_file` in {})",
        onboard_file.display()
    );
    let meta = match std::fs::metadata(key_file) {
        Ok(m) => m,
        Err(e) => return vec![finding(format!("cannot read the signing key {named}: {e}"))],
    };
    let mut out = Vec::new();
    let mode = meta.mode() & 0o7777;
    if mode & 0o077 != 0 {
        out.push(finding(format!(
            "mode {mode:04o}: group or others may read or write the signing key {named}; it \
             must be 0600 or 0400 (chmod 600)"
        )));
    }
    if meta.uid() != owner {
        out.push(finding(format!(
            "owned by uid {}, not by uid {owner} that the program runs as {named} (chown it)",
            meta.uid()
        )));
    }
    if out.is_empty() {
        if let Err(e) = ground_link::signing::LinkKey::load(key_file) {
            out.push(finding(format!("{e} {named}")));
        }
    }
    out
}

/// The device names of [`check::check_onboard`] and the key of the on-board file each comes
/// from; the ones that are notes rather than failures (`fly` starts without them).
fn device_key(device: &str) -> (&'static str, bool) {
    match device {
        "valves" => ("valves", false),
        "files" => ("", false),
        "log dir" => ("log_dir", false),
        "gyro" => ("gyro.port", false),
        "reel" => ("reel.port", false),
        "signing key" => ("ground_link.signing.key_file", false),
        // The station may be down when a simulator boots; fly waits for it.
        "ground link" => ("ground_link", true),
        // fly goes on without what the system refuses, and says so.
        "real time" => ("realtime", true),
        _ => ("", false),
    }
}

/// `path` with `.` and `dir/..` taken out, without asking the file system.
fn tidy(path: &Path) -> PathBuf {
    use std::path::Component;
    let mut out = PathBuf::new();
    for c in path.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir
                if matches!(out.components().next_back(), Some(Component::Normal(_))) =>
            {
                out.pop();
            }
            c => out.push(c),
        }
    }
    out
}

/// Check the on-board set whose on-board file is `path`.
pub fn check_config(path: &Path, options: &CheckConfigOptions) -> ConfigCheck {
    let mut out = ConfigCheck::default();
    let onboard = match OnboardConfig::load(path) {
        Ok(mut o) => {
            // `onboard/../rig.toml` reads as `rig.toml` in every message.
            o.rig = tidy(&o.rig);
            o.gains = tidy(&o.gains);
            o.profile = o.profile.as_deref().map(tidy);
            o
        }
        Err(e) => {
            out.problems = findings(&e, path);
            return out;
        }
    };
    out.passed
        .push(format!("{}: on-board file valid", path.display()));

    let rig = testbed_config::load_rig(&onboard.rig);
    let gains = testbed_config::load_gains(&onboard.gains);
    match &rig {
        Ok(_) => out
            .passed
            .push(format!("{}: rig file valid", onboard.rig.display())),
        Err(e) => out.problems.extend(findings(e, &onboard.rig)),
    }
    match &gains {
        Ok(_) => out
            .passed
            .push(format!("{}: gains file valid", onboard.gains.display())),
        Err(e) => out.problems.extend(findings(e, &onboard.gains)),
    }

    match &onboard.ground_link.signing {
        Some(s) => {
            let owner = options
                .key_owner
                .unwrap_or_else(|| nix::unistd::geteuid().as_raw());
            let problems = key_problems(path, &s.key_file, owner);
            if problems.is_empty() {
                out.passed.push(format!(
                    "{}: signing key valid (64 hex digits, owner uid {owner} only)",
                    s.key_file.display()
                ));
            }
            out.problems.extend(problems);
        }
        None => out.notes.push(format!(
            "{}: no [ground_link.signing]: the links are unsigned",
            path.display()
        )),
    }

    if rig.is_ok() && gains.is_ok() {
        // The profile and the arm check; the key was checked above.
        let mut unsigned = onboard.clone();
        unsigned.ground_link.signing = None;
        let flown = onboard
            .profile
            .clone()
            .unwrap_or_else(|| path.to_path_buf());
        let key = if onboard.profile.is_some() {
            "profile"
        } else {
            "reference"
        };
        match fly::load(path, unsigned) {
            Ok(_) => out.passed.push(format!(
                "{}: {} passes the arm check",
                flown.display(),
                if onboard.profile.is_some() {
                    "the profile"
                } else {
                    "the [reference]"
                }
            )),
            Err(fly::FlyError::Config(e)) => out.problems.extend(findings(&e, &flown)),
            Err(fly::FlyError::Read { file, source }) => out.problems.push(Finding {
                file: file.clone(),
                key: String::new(),
                reason: format!(
                    "cannot read (named by `{key}` in {}): {source}",
                    path.display()
                ),
            }),
            Err(e) => out.problems.push(Finding {
                file: flown,
                key: String::new(),
                reason: format!("{e} (named by `{key}` in {})", path.display()),
            }),
        }
    }

    if let Some(wait) = options.devices {
        if !out.problems.is_empty() {
            out.notes
                .push("devices not opened: the files are invalid".into());
            return out;
        }
        match check::check_onboard(path, wait) {
            Ok(report) => {
                for d in &report.devices {
                    if let Err(why) = &d.outcome {
                        let (key, note) = device_key(&d.device);
                        if note {
                            out.notes.push(format!("{}: {why}", d.device));
                        } else {
                            out.device_problems.push(Finding {
                                file: path.to_path_buf(),
                                key: key.into(),
                                reason: format!("{}: {why}", d.device),
                            });
                        }
                    }
                }
                out.devices = Some(report);
            }
            Err(e) => out.device_problems.push(Finding {
                file: path.to_path_buf(),
                key: String::new(),
                reason: e.to_string(),
            }),
        }
    }
    out
}
