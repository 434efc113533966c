//! The live parameters as the command link serves them (`ground_link::params::ParamServer`),
//! on the link thread: which of `testbed_config::params::PARAMS` this simulator's files have,
//! the check of a set against the whole file's rules, and the save that writes the gains and
//! rig files the program was started with, comments and layout kept, with a history beside
//! each (docs/parameters.md).
//!
//! The control loop applies a checked set between two cycles (`FlightSoftware::set_param`);
//! this store then records the value, so a save writes what the loops fly.

use ground_link::params::ParamServer;
use std::path::{Path, PathBuf};
use testbed_config::edit::{f32_to_decimal, save_values, values_of};
use testbed_config::params::{PARAMS, ParamFile, ParamKind, check_consistency, find};
use testbed_config::{Gains, Rig, gains_problems, rig_problems};

/// The parameters of one simulator's files.
#[derive(Debug)]
pub(crate) struct ParamStore {
    /// `PARAMS` indices of the parameters these files have, in served order.
    served: Vec<usize>,
    values: Vec<f32>,
    gains: Gains,
    rig: Rig,
    gains_file: PathBuf,
    rig_file: PathBuf,
}

fn absolute(path: &Path) -> PathBuf {
    std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf())
}

impl ParamStore {
    /// The parameters of these (loaded and validated) files.
    pub(crate) fn new(gains: &Gains, rig: &Rig, gains_file: &Path, rig_file: &Path) -> Self {
        let (mut g, mut r) = (gains.clone(), rig.clone());
        let mut served = Vec::new();
        let mut values = Vec::new();
        for (i, p) in PARAMS.iter().enumerate() {
            if let Some(v) = p.get(&mut g, &mut r) {
                served.push(i);
                values.push(v as f32);
            }
        }
        ParamStore {
            served,
            values,
            gains: g,
            rig: r,
            gains_file: absolute(gains_file),
            rig_file: absolute(rig_file),
        }
    }

    /// The `PARAMS` index of served index `index`.
    pub(crate) fn table_index(&self, index: u16) -> Option<usize> {
        self.served.get(usize::from(index)).copied()
    }

    /// `PARAMS` index for every served index, for the control loop.
    pub(crate) fn table_indices(&self) -> Vec<usize> {
        self.served.clone()
    }

    fn save_file(&mut self, file: ParamFile, path: &Path, now_s: f64) -> Result<String, String> {
        let values = values_of(file, &mut self.gains, &mut self.rig);
        let changes = save_values(path, &values, now_s).map_err(|e| e.to_string())?;
        if changes.is_empty() {
            return Ok(format!("{} {}: unchanged", file.name(), path.display()));
        }
        let list: Vec<String> = changes
            .iter()
            .map(|c| format!("{} {} -> {}", c.key, c.old, c.new))
            .collect();
        tracing::info!(file = %path.display(), changes = ?list, "parameters saved");
        Ok(format!(
            "{} {}: {}",
            file.name(),
            path.display(),
            list.join(", ")
        ))
    }
}

impl ParamServer for ParamStore {
    fn count(&self) -> u16 {
        self.served.len() as u16
    }

    fn name(&self, index: u16) -> Option<&str> {
        self.table_index(index).map(|i| PARAMS[i].name)
    }

    fn value(&self, index: u16) -> Option<f32> {
        self.values.get(usize::from(index)).copied()
    }

    fn is_integer(&self, index: u16) -> bool {
        self.table_index(index)
            .is_some_and(|i| PARAMS[i].kind == ParamKind::Integer)
    }

    fn index_of(&self, name: &str) -> Option<u16> {
        let (i, _) = find(name)?;
        self.served.iter().position(|&s| s == i).map(|p| p as u16)
    }

    fn check(&mut self, index: u16, value: f32) -> Result<f64, String> {
        let i = self.table_index(index).ok_or("unknown parameter")?;
        let spec = &PARAMS[i];
        let value = f32_to_decimal(value);
        let (mut gains, mut rig) = (self.gains.clone(), self.rig.clone());
        spec.set(&mut gains, &mut rig, value)
            .map_err(|e| e.to_string())?;
        check_consistency(&gains, &rig).map_err(|e| e.to_string())?;
        // The loader's own rules as well: a set must leave files it would load.
        let problems = match spec.file {
            ParamFile::Gains => gains_problems(&gains),
            ParamFile::Rig => rig_problems(&rig),
        };
        if let Some(p) = problems.first() {
            return Err(format!("{}: {}", p.key, p.reason));
        }
        Ok(value)
    }

    fn applied(&mut self, index: u16, value: f64) {
        let Some(i) = self.table_index(index) else {
            return;
        };
        if PARAMS[i].set(&mut self.gains, &mut self.rig, value).is_ok() {
            self.values[usize::from(index)] = value as f32;
        }
    }

    fn save(&mut self) -> Result<String, String> {
        let now_s = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64());
        let (gains_file, rig_file) = (self.gains_file.clone(), self.rig_file.clone());
        let gains = self.save_file(ParamFile::Gains, &gains_file, now_s)?;
        let rig = self.save_file(ParamFile::Rig, &rig_file, now_s)?;
        Ok(format!("{gains}; {rig}"))
    }

    fn files(&self) -> String {
        format!(
            "gains={} rig={}",
            self.gains_file.display(),
            self.rig_file.display()
        )
    }
}
