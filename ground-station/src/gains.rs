//! `groundctl gains` and `groundctl step-test`: the parameters of one simulator from a
//! script, each answer one JSON object on stdout (docs/parameters.md).

use crate::params::{ParamEntry, ParamError, file_of};
use crate::station::Station;
use serde_json::{Value, json};
use std::path::Path;
use std::time::Duration;
use testbed_config::edit::{KeyValue, edit_text, f32_to_decimal};
use testbed_config::params::{PARAMS, ParamFile, find};

/// The simulator answered and accepted.
pub const EXIT_OK: u8 = 0;
/// Another failure (socket, file).
pub const EXIT_OTHER: u8 = 1;
/// An argument or file was refused.
pub const EXIT_CONFIG: u8 = 2;
/// The simulator refused (out of range, unknown name, not running).
pub const EXIT_DENIED: u8 = 3;
/// The simulator did not answer.
pub const EXIT_NO_ANSWER: u8 = 4;
/// `diff`: the live values differ from the file.
pub const EXIT_DIFFERS: u8 = 6;

/// The exit code of a parameter error.
pub fn exit_code(e: &ParamError) -> u8 {
    match e {
        ParamError::UnknownSimulator(_) => EXIT_CONFIG,
        ParamError::NoAnswer { .. } => EXIT_NO_ANSWER,
        ParamError::Refused { .. } => EXIT_DENIED,
    }
}

/// A parameter as `list` and `get` print it: the value with the table's unit, range, file
/// and key.
pub fn describe(p: &ParamEntry) -> Value {
    let spec = find(&p.name).map(|(_, s)| s);
    json!({
        "name": p.name,
        "value": f32_to_decimal(p.value),
        "index": p.index,
        "unit": spec.map(|s| s.unit),
        "min": spec.map(|s| s.min),
        "max": spec.map(|s| s.max),
        "file": spec.map(|s| s.file.name()),
        "key": spec.map(|s| s.key),
    })
}

/// The live values that differ from the files' (`gains_file`, `rig_file`): one entry each,
/// with both values.
pub fn diff(live: &[ParamEntry], gains_file: &Path, rig_file: &Path) -> Result<Value, String> {
    let (mut gains, _) = testbed_config::load_gains(gains_file).map_err(|e| e.to_string())?;
    let (mut rig, _) = testbed_config::load_rig(rig_file).map_err(|e| e.to_string())?;
    let mut differ = Vec::new();
    for p in live {
        let Some((_, spec)) = find(&p.name) else {
            continue;
        };
        let live = f32_to_decimal(p.value);
        let file = spec.get(&mut gains, &mut rig);
        // Compare as the wire carries them: a file's 0.0075 is the f32 0.0075.
        if file.map(|f| f as f32) != Some(p.value) {
            differ.push(json!({
                "name": p.name, "key": spec.key, "file": spec.file.name(),
                "file_value": file, "live_value": live,
            }));
        }
    }
    Ok(json!({ "differ": differ }))
}

/// A unified diff of two texts, with `context` lines around each change.
pub fn unified_diff(old: &str, new: &str, old_name: &str, new_name: &str) -> String {
    let diff = similar::TextDiff::from_lines(old, new);
    diff.unified_diff()
        .context_radius(2)
        .header(old_name, new_name)
        .to_string()
}

/// `gains pull`: the gains file a simulator saved, read where it is (over ssh when the
/// station's configuration gives the simulator's ssh target, else on this machine, as in
/// HIL), and the repository file rewritten with its values, comments kept. Returns the saved
/// file's path, the new text of `into`, and the diff.
pub fn pull(
    station: &mut Station,
    simulator: u8,
    into: &Path,
    rig_file: &Path,
    timeout: Duration,
) -> Result<(String, String, String), (u8, String)> {
    // Gains parameters do not read the rig, but the table's accessor takes both files.
    let (mut rig, _) =
        testbed_config::load_rig(rig_file).map_err(|e| (EXIT_CONFIG, e.to_string()))?;
    let files = station.param_files(simulator, timeout).ok_or((
        EXIT_NO_ANSWER,
        format!("simulator {simulator} did not say which files it saves"),
    ))?;
    let saved_path =
        file_of(&files, "gains").ok_or((EXIT_OTHER, format!("no gains file in {files:?}")))?;
    let ssh = station
        .config()
        .simulator(simulator)
        .and_then(|s| s.ssh.clone());
    let saved_text = match ssh {
        Some(target) => {
            let out = std::process::Command::new("ssh")
                .args(["-o", "BatchMode=yes", &target, "cat", "--", &saved_path])
                .output()
                .map_err(|e| (EXIT_OTHER, format!("ssh {target}: {e}")))?;
            if !out.status.success() {
                return Err((
                    EXIT_OTHER,
                    format!(
                        "ssh {target} cat {saved_path}: {}",
                        String::from_utf8_lossy(&out.stderr).trim()
                    ),
                ));
            }
            String::from_utf8(out.stdout)
                .map_err(|_| (EXIT_OTHER, format!("{saved_path} is not text")))?
        }
        None => std::fs::read_to_string(&saved_path)
            .map_err(|e| (EXIT_OTHER, format!("{saved_path}: {e}")))?,
    };
    // The saved file's values, through the strict loader, into the repository's text.
    let tmp = tempfile::NamedTempFile::new().map_err(|e| (EXIT_OTHER, e.to_string()))?;
    std::fs::write(tmp.path(), &saved_text).map_err(|e| (EXIT_OTHER, e.to_string()))?;
    let (mut gains, _) = testbed_config::load_gains(tmp.path())
        .map_err(|e| (EXIT_CONFIG, format!("the saved file {saved_path}: {e}")))?;
    let old = std::fs::read_to_string(into)
        .map_err(|e| (EXIT_CONFIG, format!("{}: {e}", into.display())))?;
    let values: Vec<KeyValue> = PARAMS
        .iter()
        .filter(|p| p.file == ParamFile::Gains)
        .filter_map(|p| {
            p.get(&mut gains, &mut rig).map(|value| KeyValue {
                key: p.key.to_string(),
                value,
                kind: p.kind,
            })
        })
        .collect();
    let (new, _) = edit_text(into, &old, &values).map_err(|e| (EXIT_CONFIG, e.to_string()))?;
    let diff = unified_diff(
        &old,
        &new,
        &into.display().to_string(),
        &format!("sim{simulator}:{saved_path}"),
    );
    Ok((saved_path, new, diff))
}
