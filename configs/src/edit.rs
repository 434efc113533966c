//! Writing tuned values back into a configuration file without losing its comments, order or
//! layout (`toml_edit`), with the values replaced kept in a history file beside it.

use crate::params::{PARAMS, ParamFile, ParamKind};
use std::io::Write as _;
use std::path::{Path, PathBuf};
use toml_edit::{DocumentMut, Item, Value};

/// Why a file could not be edited.
#[derive(Debug, thiserror::Error)]
pub enum EditError {
    /// Reading or writing the file.
    #[error("{file}: {source}")]
    Io {
        /// The file.
        file: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// The file is not TOML.
    #[error("{file}: {reason}")]
    Parse {
        /// The file.
        file: PathBuf,
        /// The parser's words.
        reason: String,
    },
    /// The file has no such key (or it is not a number).
    #[error("{file}: no number at {key}")]
    MissingKey {
        /// The file.
        file: PathBuf,
        /// The key.
        key: String,
    },
}

/// One value to write: its key as the parameter table names it.
#[derive(Clone, Debug, PartialEq)]
pub struct KeyValue {
    /// `section.field`, `section.sub.field` or `thrusters[i].field`.
    pub key: String,
    /// The new value.
    pub value: f64,
    /// Float or integer in the file.
    pub kind: ParamKind,
}

/// A value that changed in a save.
#[derive(Clone, Debug, PartialEq)]
pub struct Change {
    /// Its key.
    pub key: String,
    /// The value the file held.
    pub old: f64,
    /// The value written.
    pub new: f64,
}

/// The shortest decimal that reads back as this `f32`: a value that came over MAVLink as
/// 0.0075_f32 is saved as 0.0075, not 0.007499999832361937.
pub fn f32_to_decimal(value: f32) -> f64 {
    format!("{value}").parse().unwrap_or(f64::from(value))
}

/// The keys in one key path: `thrusters[2].thrust_n` -> thrusters, 2, thrust_n.
enum Segment<'a> {
    Key(&'a str),
    Index(usize),
}

fn segments(key: &str) -> Option<Vec<Segment<'_>>> {
    let mut out = Vec::new();
    for part in key.split('.') {
        match part.split_once('[') {
            Some((name, rest)) => {
                out.push(Segment::Key(name));
                let index = rest.strip_suffix(']')?.parse().ok()?;
                out.push(Segment::Index(index));
            }
            None => out.push(Segment::Key(part)),
        }
    }
    Some(out)
}

fn number_at<'a>(doc: &'a mut DocumentMut, key: &str) -> Option<&'a mut Value> {
    // A table inside an array of tables is not an `Item`, so the walk holds either.
    enum Cursor<'a> {
        Item(&'a mut Item),
        Table(&'a mut toml_edit::Table),
    }
    let mut cursor = Cursor::Item(doc.as_item_mut());
    for segment in segments(key)? {
        cursor = match (cursor, segment) {
            (Cursor::Item(item), Segment::Key(k)) => Cursor::Item(item.get_mut(k)?),
            (Cursor::Table(table), Segment::Key(k)) => Cursor::Item(table.get_mut(k)?),
            (Cursor::Item(Item::ArrayOfTables(tables)), Segment::Index(i)) => {
                Cursor::Table(tables.get_mut(i)?)
            }
            (Cursor::Item(item), Segment::Index(i)) => Cursor::Item(item.get_mut(i)?),
            (Cursor::Table(_), Segment::Index(_)) => return None,
        };
    }
    match cursor {
        Cursor::Item(Item::Value(v @ (Value::Float(_) | Value::Integer(_)))) => Some(v),
        _ => None,
    }
}

fn as_number(value: &Value) -> Option<f64> {
    match value {
        Value::Float(f) => Some(*f.value()),
        Value::Integer(i) => Some(*i.value() as f64),
        _ => None,
    }
}

/// Rewrite `text` with these values, keeping every comment, blank line and the order of the
/// keys; each value keeps its own trailing comment. Returns the new text and what changed.
pub fn edit_text(
    file: &Path,
    text: &str,
    values: &[KeyValue],
) -> Result<(String, Vec<Change>), EditError> {
    let mut doc: DocumentMut =
        text.parse()
            .map_err(|e: toml_edit::TomlError| EditError::Parse {
                file: file.to_path_buf(),
                reason: e.to_string(),
            })?;
    let mut changes = Vec::new();
    for kv in values {
        let missing = || EditError::MissingKey {
            file: file.to_path_buf(),
            key: kv.key.clone(),
        };
        let slot = number_at(&mut doc, &kv.key).ok_or_else(missing)?;
        let old = as_number(slot).ok_or_else(missing)?;
        if old == kv.value {
            continue;
        }
        let decor = slot.decor().clone();
        let mut new = match kv.kind {
            ParamKind::Integer => Value::from(kv.value.round() as i64),
            ParamKind::Float => Value::from(kv.value),
        };
        *new.decor_mut() = decor;
        *slot = new;
        changes.push(Change {
            key: kv.key.clone(),
            old,
            new: kv.value,
        });
    }
    Ok((doc.to_string(), changes))
}

/// The history file kept beside a configuration file: `gains.toml` -> `gains.toml.history`.
pub fn history_path(file: &Path) -> PathBuf {
    let mut name = file
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_default();
    name.push(".history");
    file.with_file_name(name)
}

/// Write these values into `file` (atomically: a sibling temporary file, then a rename), and
/// append the values they replace to its history file. A save that changes nothing writes
/// nothing.
pub fn save_values(
    file: &Path,
    values: &[KeyValue],
    time_unix_s: f64,
) -> Result<Vec<Change>, EditError> {
    let io = |source| EditError::Io {
        file: file.to_path_buf(),
        source,
    };
    let text = std::fs::read_to_string(file).map_err(io)?;
    let (new_text, changes) = edit_text(file, &text, values)?;
    if changes.is_empty() {
        return Ok(changes);
    }
    let mut tmp_name = file
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_default();
    tmp_name.push(".saving");
    let tmp = file.with_file_name(tmp_name);
    std::fs::write(&tmp, new_text).map_err(io)?;
    if let Ok(meta) = std::fs::metadata(file) {
        // Keep the installed file's mode (a conffile's 0644, say).
        let _ = std::fs::set_permissions(&tmp, meta.permissions());
    }
    std::fs::rename(&tmp, file).map_err(io)?;
    let history = history_path(file);
    let mut record = format!("[[save]]\ntime_unix_s = {time_unix_s:.3}\nchanges = [\n");
    for c in &changes {
        record.push_str(&format!(
            "  {{ key = \"{}\", old = {:?}, new = {:?} }},\n",
            c.key, c.old, c.new
        ));
    }
    record.push_str("]\n\n");
    let mut h = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&history)
        .map_err(|source| EditError::Io {
            file: history.clone(),
            source,
        })?;
    h.write_all(record.as_bytes())
        .map_err(|source| EditError::Io {
            file: history.clone(),
            source,
        })?;
    Ok(changes)
}

/// Every parameter of `file`'s kind as a value to write, from loaded files.
pub fn values_of(file: ParamFile, gains: &mut crate::Gains, rig: &mut crate::Rig) -> Vec<KeyValue> {
    PARAMS
        .iter()
        .filter(|p| p.file == file)
        .filter_map(|p| {
            p.get(gains, rig).map(|value| KeyValue {
                key: p.key.to_string(),
                value,
                kind: p.kind,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const TEXT: &str = "\
# Header comment.

[position]
kp_n_per_m = 30.0         # natural frequency about 0.6 rad/s
ki_n_per_m_s = 3.0

[[thrusters]]
name = \"T1\"
thrust_n = 2.22   # measured

[[thrusters]]
name = \"T2\"
thrust_n = 2.22

[valves]
min_on_time_ms = 8        # repeatable impulse
";

    fn kv(key: &str, value: f64, kind: ParamKind) -> KeyValue {
        KeyValue {
            key: key.into(),
            value,
            kind,
        }
    }

    #[test]
    fn an_edit_changes_only_the_values_and_keeps_every_comment() {
        let (text, changes) = edit_text(
            Path::new("t.toml"),
            TEXT,
            &[
                kv("position.kp_n_per_m", 60.0, ParamKind::Float),
                kv("position.ki_n_per_m_s", 3.0, ParamKind::Float),
                kv("thrusters[1].thrust_n", 2.1, ParamKind::Float),
                kv("valves.min_on_time_ms", 10.0, ParamKind::Integer),
            ],
        )
        .expect("edits");
        let expected = TEXT
            .replace("kp_n_per_m = 30.0 ", "kp_n_per_m = 60.0 ")
            .replace(
                "name = \"T2\"\nthrust_n = 2.22",
                "name = \"T2\"\nthrust_n = 2.1",
            )
            .replace("min_on_time_ms = 8 ", "min_on_time_ms = 10 ");
        assert_eq!(text, expected);
        assert_eq!(changes.len(), 3, "an unchanged value is not a change");
    }

    #[test]
    fn a_missing_key_is_an_error_naming_it() {
        let err = edit_text(
            Path::new("t.toml"),
            TEXT,
            &[kv("attitude.kp", 1.0, ParamKind::Float)],
        )
        .expect_err("no such key");
        assert!(err.to_string().contains("attitude.kp"), "{err}");
    }

    #[test]
    fn a_value_from_the_wire_is_saved_as_its_shortest_decimal() {
        assert_eq!(f32_to_decimal(0.0075), 0.0075);
        assert_eq!(f32_to_decimal(20.0), 20.0);
    }

    #[test]
    fn a_save_writes_the_file_and_appends_the_old_values_to_the_history() {
        let dir = tempfile::tempdir().expect("tempdir");
        let file = dir.path().join("gains.toml");
        std::fs::write(&file, TEXT).expect("write");
        let changes = save_values(
            &file,
            &[kv("position.kp_n_per_m", 45.0, ParamKind::Float)],
            1.0,
        )
        .expect("save");
        assert_eq!(changes.len(), 1);
        let written = std::fs::read_to_string(&file).expect("read");
        assert_eq!(
            written,
            TEXT.replace("kp_n_per_m = 30.0 ", "kp_n_per_m = 45.0 ")
        );
        let history = std::fs::read_to_string(history_path(&file)).expect("history");
        assert!(
            history.contains("key = \"position.kp_n_per_m\", old = 30.0, new = 45.0"),
            "{history}"
        );
        let again = save_values(
            &file,
            &[kv("position.kp_n_per_m", 45.0, ParamKind::Float)],
            2.0,
        )
        .expect("save");
        assert!(again.is_empty(), "nothing new to save");
    }
}

#[cfg(test)]
mod shipped_file {
    use super::*;

    #[test]
    fn every_value_of_the_shipped_gains_rewritten_changes_only_its_own_line() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("gains.toml");
        let text = std::fs::read_to_string(&path).expect("shipped gains");
        let (mut gains, _) = crate::load_gains(&path).expect("loads");
        let (mut rig, _) = crate::load_rig(&path.with_file_name("rig.toml")).expect("loads");
        // Each gains parameter doubled (or set to 1 where it is 0), one file edit for all.
        let values: Vec<KeyValue> = values_of(ParamFile::Gains, &mut gains, &mut rig)
            .into_iter()
            .map(|kv| KeyValue {
                value: if kv.value == 0.0 { 1.0 } else { kv.value * 2.0 },
                ..kv
            })
            .collect();
        let (new, changes) = edit_text(&path, &text, &values).expect("edits");
        assert_eq!(changes.len(), values.len());
        let (old_lines, new_lines): (Vec<&str>, Vec<&str>) =
            (text.lines().collect(), new.lines().collect());
        assert_eq!(old_lines.len(), new_lines.len(), "no line added or lost");
        let changed = old_lines
            .iter()
            .zip(&new_lines)
            .filter(|(a, b)| a != b)
            .count();
        assert_eq!(changed, values.len(), "one line per value");
        for (a, b) in old_lines.iter().zip(&new_lines) {
            // Comment lines, blank lines and headers are untouched; a value's own comment too.
            if a.trim_start().starts_with('#') || a.trim().is_empty() || a.starts_with('[') {
                assert_eq!(a, b);
            }
            assert_eq!(
                a.split_once('#').map(|c| c.1),
                b.split_once('#').map(|c| c.1)
            );
        }
    }
}
