//! Reading and validating files.

use crate::error::{ConfigError, Problem};
use crate::gains::Gains;
use crate::rig::Rig;
use crate::scenario::Scenario;
use crate::validate::Checker;
use serde::de::DeserializeOwned;
use std::path::{Path, PathBuf};

/// A configuration file as read, kept verbatim so every log can carry the exact inputs.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SourceFile {
    /// Where it was read from.
    pub path: PathBuf,
    /// Its text.
    pub text: String,
}

/// A scenario with the rig and gains it names, all validated together.
#[derive(Clone, Debug, PartialEq)]
pub struct LoadedScenario {
    /// The scenario.
    pub scenario: Scenario,
    /// The rig it runs on.
    pub rig: Rig,
    /// The gains it flies with.
    pub gains: Gains,
    /// The three files as read: scenario, rig, gains.
    pub sources: Vec<SourceFile>,
}

pub(crate) fn read(path: &Path) -> Result<SourceFile, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
        file: path.to_path_buf(),
        source,
    })?;
    Ok(SourceFile {
        path: path.to_path_buf(),
        text,
    })
}

/// Parse TOML strictly, reporting the key path of a wrong type or an unknown key.
pub(crate) fn parse<T: DeserializeOwned>(src: &SourceFile) -> Result<T, ConfigError> {
    let parse_error = |key: String, reason: String| ConfigError::Parse {
        file: src.path.clone(),
        problem: Problem { key, reason },
    };
    let de = toml::Deserializer::parse(&src.text)
        .map_err(|e| parse_error(String::new(), e.to_string().trim_end().to_string()))?;
    serde_path_to_error::deserialize(de).map_err(|e| {
        let key = e.path().to_string();
        let key = if key == "." { String::new() } else { key };
        parse_error(key, e.into_inner().to_string().trim_end().to_string())
    })
}

pub(crate) fn finish(file: &Path, checker: Checker) -> Result<(), ConfigError> {
    if checker.problems.is_empty() {
        Ok(())
    } else {
        Err(ConfigError::Invalid {
            file: file.to_path_buf(),
            problems: checker.problems,
        })
    }
}

/// Load and validate a rig file.
pub fn load_rig(path: &Path) -> Result<(Rig, SourceFile), ConfigError> {
    let src = read(path)?;
    let rig: Rig = parse(&src)?;
    let mut c = Checker::default();
    rig.check(&mut c);
    finish(path, c)?;
    Ok((rig, src))
}

/// Load and validate a gains file.
pub fn load_gains(path: &Path) -> Result<(Gains, SourceFile), ConfigError> {
    let src = read(path)?;
    let gains: Gains = parse(&src)?;
    let mut c = Checker::default();
    gains.check(&mut c);
    finish(path, c)?;
    Ok((gains, src))
}

/// Which of a scenario's three files a key belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Document {
    /// The scenario file.
    Scenario,
    /// The rig file it names.
    Rig,
    /// The gains file it names.
    Gains,
}

/// Changes a file's TOML table before it is read strictly (a campaign's variations). Returns
/// whether it changed anything, or why it could not be applied.
pub type Editor<'a> = &'a mut dyn FnMut(Document, &mut toml::Table) -> Result<bool, Problem>;

/// Load a scenario, then the rig and gains it names, and check them against each other.
pub fn load_scenario(path: &Path) -> Result<LoadedScenario, ConfigError> {
    load_scenario_edited(path, &mut |_, _| Ok(false))
}

/// Read a file and apply `edit` to its table; an edited file's text is the edited table,
/// so the log carries the inputs as flown.
fn read_edited(path: &Path, doc: Document, edit: Editor<'_>) -> Result<SourceFile, ConfigError> {
    let src = read(path)?;
    let parse_error = |problem: Problem| ConfigError::Parse {
        file: path.to_path_buf(),
        problem,
    };
    let mut table: toml::Table = src.text.parse().map_err(|e: toml::de::Error| {
        parse_error(Problem {
            key: String::new(),
            reason: e.to_string().trim_end().to_string(),
        })
    })?;
    if !edit(doc, &mut table).map_err(parse_error)? {
        return Ok(src);
    }
    let text = toml::to_string(&table).map_err(|e| {
        parse_error(Problem {
            key: String::new(),
            reason: e.to_string(),
        })
    })?;
    Ok(SourceFile {
        path: src.path,
        text,
    })
}

/// [`load_scenario`] with `edit` applied to each file's TOML table before it is read and
/// validated, so an edited value goes through the same strict reader and checks as a
/// written one.
pub fn load_scenario_edited(path: &Path, edit: Editor<'_>) -> Result<LoadedScenario, ConfigError> {
    let src = read_edited(path, Document::Scenario, edit)?;
    let scenario: Scenario = parse(&src)?;
    let mut c = Checker::default();
    scenario.check(&mut c);
    finish(path, c)?;

    let dir = path.parent().unwrap_or(Path::new("."));
    let rig_src = read_edited(&dir.join(&scenario.rig), Document::Rig, edit)?;
    let rig: Rig = parse(&rig_src)?;
    let mut c = Checker::default();
    rig.check(&mut c);
    finish(&rig_src.path, c)?;
    let gains_src = read_edited(&dir.join(&scenario.gains), Document::Gains, edit)?;
    let gains: Gains = parse(&gains_src)?;
    let mut c = Checker::default();
    gains.check(&mut c);
    finish(&gains_src.path, c)?;

    let mut c = Checker::default();
    for (i, s) in scenario.simulators.iter().enumerate() {
        if !rig.simulators.iter().any(|r| r.id == s.id) {
            c.fail(
                format!("simulators[{i}].id"),
                format!(
                    "simulator {} is not on the rig ({})",
                    s.id,
                    rig_src.path.display()
                ),
            );
        }
        let margin = rig.body.half_size_m;
        let poses = [
            Some(("initial", s.initial)),
            s.reference.final_pose().map(|p| ("reference.target", p)),
        ];
        for (what, pose) in poses.into_iter().flatten() {
            let inside = pose.x_m >= margin
                && pose.x_m <= rig.floor.length_x_m - margin
                && pose.y_m >= margin
                && pose.y_m <= rig.floor.width_y_m - margin;
            if !inside {
                c.fail(
                    format!("simulators[{i}].{what}"),
                    format!(
                        "({}, {}) m puts the body off the {} m x {} m floor",
                        pose.x_m, pose.y_m, rig.floor.length_x_m, rig.floor.width_y_m
                    ),
                );
            }
        }
    }
    finish(path, c)?;

    Ok(LoadedScenario {
        scenario,
        rig,
        gains,
        sources: vec![src, rig_src, gains_src],
    })
}

/// Load a faults file (`serve --faults`, `hil --faults`): `[[faults]]` tables as in a
/// scenario, checked as a scenario's are against `scenario`'s simulators (keys
/// `faults[i]...` of the file).
pub fn load_faults(
    path: &std::path::Path,
    scenario: &crate::scenario::Scenario,
) -> Result<Vec<crate::scenario::Fault>, ConfigError> {
    let src = read(path)?;
    let file: crate::scenario::FaultFile = parse(&src)?;
    let mut c = crate::validate::Checker::default();
    for (i, f) in file.faults.iter().enumerate() {
        f.check(&mut c, &format!("faults[{i}]"), &scenario.simulators);
    }
    finish(path, c)?;
    Ok(file.faults)
}

/// The problems the loader would find in these gains (none: valid), for values changed after
/// loading, such as a live parameter set.
pub fn gains_problems(gains: &Gains) -> Vec<Problem> {
    let mut c = Checker::default();
    gains.check(&mut c);
    c.problems
}

/// The problems the loader would find in this rig (none: valid).
pub fn rig_problems(rig: &Rig) -> Vec<Problem> {
    let mut c = Checker::default();
    rig.check(&mut c);
    c.problems
}
