//! Campaign files (`configs/campaigns/*.toml`): many lockstep runs of one scenario with
//! varied scenario, rig or gains values, the figures to collect from each run's
//! `summary.json` and their pass bounds, and optionally a gain sweep.
//!
//! A variation names a key by its path in one of the scenario's three files:
//! `scenario.simulators[0].initial.x_m`, `rig.plant.floor_tilt_mrad[1]`,
//! `gains.formation.k_theta_n_per_rad`. `[*]` stands for every element of an array, each
//! drawn on its own (`rig.thrusters[*].thrust_n`). The varied files then go through the
//! same strict reader and checks as written ones.

use crate::error::{ConfigError, Problem};
use crate::load::{Document, finish, parse, read};
use crate::validate::Checker;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// A campaign file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Campaign {
    /// Name, for the report.
    pub name: String,
    /// What the campaign asks.
    #[serde(default)]
    pub description: String,
    /// The base scenario, relative to the campaign file.
    pub scenario: PathBuf,
    /// Number of runs (a sweep: runs per candidate, on seeds the sweep tunes on).
    pub runs: u32,
    /// The campaign seed: run k's draws and scenario seed come from (seed, k) alone.
    pub seed: u64,
    /// Fly the other deployment kind too in each run (`formation_comparison` figures), as
    /// `sim-backend run` does; it doubles a deployment run's cost.
    #[serde(default)]
    pub comparison_flight: bool,
    /// End a run as soon as every simulator has stopped (SafeHold or Abort) instead of
    /// flying on to the scenario's end: a failed run then costs little (slack lines are the
    /// slowest thing to simulate). Its `sim_time_s` is then short; bound it with a figure
    /// (`path = "sim_time_s"`, `min` = the duration) so such a run fails.
    #[serde(default = "default_true")]
    pub end_when_stopped: bool,
    /// How many of the worst runs the report lists with their repro commands.
    #[serde(default = "default_worst")]
    pub report_worst: u32,
    /// The varied keys.
    #[serde(default)]
    pub variations: Vec<Variation>,
    /// The figures collected into the run table.
    pub figures: Vec<Figure>,
    /// A gain sweep over the same runs.
    #[serde(default)]
    pub sweep: Option<Sweep>,
}

fn default_true() -> bool {
    true
}

fn default_worst() -> u32 {
    5
}

/// How a variation's drawn value is applied to the key.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Apply {
    /// The key is set to the value.
    #[default]
    Set,
    /// The key's value in the file is multiplied by the value.
    Scale,
    /// The value is added to the key's value in the file.
    Offset,
}

/// A variation's distribution.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Dist {
    /// Uniform in [`low`, `high`].
    Uniform,
    /// Normal with `mean` and `std_dev`, cut at `low` / `high` if given (redrawn).
    Normal,
    /// One of `values`, each as likely.
    Choice,
    /// Every one of `values`: the runs go through the grid (the product of all grid
    /// variations, the first fastest), run k at grid point k mod the grid's size.
    Grid,
    /// Always `value`.
    Fixed,
}

/// One varied key.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Variation {
    /// `scenario.`, `rig.` or `gains.` then the key path, `[i]` or `[*]` for array elements.
    pub key: String,
    /// The distribution.
    pub dist: Dist,
    /// How the drawn value is applied (default: set).
    #[serde(default)]
    pub apply: Apply,
    /// Uniform: lower end; normal: optional cut.
    #[serde(default)]
    pub low: Option<f64>,
    /// Uniform: upper end; normal: optional cut.
    #[serde(default)]
    pub high: Option<f64>,
    /// Normal: mean.
    #[serde(default)]
    pub mean: Option<f64>,
    /// Normal: standard deviation.
    #[serde(default)]
    pub std_dev: Option<f64>,
    /// Choice and grid: the values.
    #[serde(default)]
    pub values: Option<Vec<f64>>,
    /// Fixed: the value.
    #[serde(default)]
    pub value: Option<f64>,
}

/// How the elements of a `[*]` figure path are made one number.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reduce {
    /// The largest.
    #[default]
    Max,
    /// The smallest.
    Min,
    /// The mean.
    Mean,
    /// The sum.
    Sum,
}

/// A figure collected from each run's `summary.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Figure {
    /// Its column in the run table.
    pub name: String,
    /// Its path in `summary.json`: `formation.pos_err_rms_m`, `simulators[*].floor_contacts`.
    pub path: String,
    /// For a `[*]` path: how the elements are reduced (default: max).
    #[serde(default)]
    pub reduce: Reduce,
    /// The run fails if the figure is above this.
    #[serde(default)]
    pub max: Option<f64>,
    /// The run fails if the figure is below this.
    #[serde(default)]
    pub min: Option<f64>,
}

/// How a sweep proposes gains.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SweepMethod {
    /// Every point of the parameters' grids.
    Grid,
    /// Nelder-Mead simplex in the logarithm of the gains, from `start`, within the bounds.
    NelderMead,
}

/// A gain sweep: the parameters, the objective and the budget.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sweep {
    /// How candidates are proposed.
    pub method: SweepMethod,
    /// The swept keys (positive gains).
    pub parameters: Vec<SweepParameter>,
    /// The objective: a weighted sum of figures' means over the candidate's runs.
    pub objective: Vec<ObjectiveTerm>,
    /// Added to the objective per unit of relative excess over a figure's bound, for each
    /// bounded figure (`[[figures]]` max/min), averaged over the runs.
    #[serde(default = "default_penalty")]
    pub penalty: f64,
    /// Most candidates evaluated (Nelder-Mead), each over `runs` runs.
    #[serde(default = "default_evaluations")]
    pub max_evaluations: u32,
    /// Nelder-Mead: the first simplex's step, as a factor on each gain (0.5: x1.5).
    #[serde(default = "default_step")]
    pub initial_step: f64,
    /// Nelder-Mead: stop when the simplex's objective values span less than this.
    #[serde(default = "default_tolerance")]
    pub tolerance: f64,
    /// Runs of the best candidate and of the file's gains on fresh seeds, for the report.
    #[serde(default = "default_fresh")]
    pub fresh_runs: u32,
}

fn default_penalty() -> f64 {
    10.0
}
fn default_evaluations() -> u32 {
    60
}
fn default_step() -> f64 {
    0.5
}
fn default_tolerance() -> f64 {
    1e-3
}
fn default_fresh() -> u32 {
    8
}

/// One swept gain.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepParameter {
    /// `gains.` key path of the gain.
    pub key: String,
    /// Nelder-Mead: where the search starts.
    #[serde(default)]
    pub start: Option<f64>,
    /// The lowest value tried.
    pub low: f64,
    /// The highest value tried.
    pub high: f64,
    /// Grid: the values tried.
    #[serde(default)]
    pub grid: Option<Vec<f64>>,
}

/// One term of a sweep's objective.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectiveTerm {
    /// A figure's `name`.
    pub figure: String,
    /// Its weight (in the inverse of the figure's unit).
    pub weight: f64,
}

/// A loaded campaign.
#[derive(Clone, Debug, PartialEq)]
pub struct LoadedCampaign {
    /// The file's contents.
    pub campaign: Campaign,
    /// Where it was read from.
    pub path: PathBuf,
    /// The base scenario's path (the campaign file's directory joined with `scenario`).
    pub scenario_path: PathBuf,
}

/// One step of a key path.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Step {
    /// A table key.
    Key(String),
    /// An array element.
    Index(usize),
    /// Every element of an array.
    Each,
}

/// Split a variation's key into its document and steps.
pub fn parse_key(key: &str) -> Result<(Document, Vec<Step>), String> {
    let (doc, rest) = key
        .split_once('.')
        .ok_or_else(|| "must start with `scenario.`, `rig.` or `gains.`".to_string())?;
    let doc = match doc {
        "scenario" => Document::Scenario,
        "rig" => Document::Rig,
        "gains" => Document::Gains,
        other => {
            return Err(format!(
                "`{other}` is not a file: start with `scenario.`, `rig.` or `gains.`"
            ));
        }
    };
    Ok((doc, parse_path(rest)?))
}

/// Split a dotted path with `[i]` / `[*]` indices into steps.
pub fn parse_path(path: &str) -> Result<Vec<Step>, String> {
    let mut steps = Vec::new();
    for part in path.split('.') {
        let (name, mut rest) = match part.find('[') {
            Some(i) => (&part[..i], &part[i..]),
            None => (part, ""),
        };
        if name.is_empty() {
            return Err(format!("empty key in `{path}`"));
        }
        steps.push(Step::Key(name.to_string()));
        while !rest.is_empty() {
            let close = rest
                .find(']')
                .ok_or_else(|| format!("unclosed `[` in `{path}`"))?;
            let inner = rest.get(1..close).unwrap_or("");
            steps.push(if inner == "*" {
                Step::Each
            } else {
                Step::Index(
                    inner
                        .parse()
                        .map_err(|_| format!("`[{inner}]` is not an index in `{path}`"))?,
                )
            });
            rest = &rest[close + 1..];
            if !rest.is_empty() && !rest.starts_with('[') {
                return Err(format!("unexpected `{rest}` in `{path}`"));
            }
        }
    }
    Ok(steps)
}

/// Expand `[*]` steps against a table: every concrete path the key names, as index lists.
pub fn expand(table: &toml::Table, steps: &[Step]) -> Result<Vec<Vec<Step>>, String> {
    fn walk(
        value: &toml::Value,
        steps: &[Step],
        done: &mut Vec<Step>,
        out: &mut Vec<Vec<Step>>,
    ) -> Result<(), String> {
        let Some((first, rest)) = steps.split_first() else {
            out.push(done.clone());
            return Ok(());
        };
        match first {
            Step::Key(k) => {
                let next = value
                    .as_table()
                    .and_then(|t| t.get(k))
                    .ok_or_else(|| format!("no key `{k}`"))?;
                done.push(first.clone());
                walk(next, rest, done, out)?;
                done.pop();
            }
            Step::Index(i) => {
                let next = value
                    .as_array()
                    .and_then(|a| a.get(*i))
                    .ok_or_else(|| format!("no element [{i}]"))?;
                done.push(first.clone());
                walk(next, rest, done, out)?;
                done.pop();
            }
            Step::Each => {
                let array = value.as_array().ok_or_else(|| "not an array".to_string())?;
                for (i, next) in array.iter().enumerate() {
                    done.push(Step::Index(i));
                    walk(next, rest, done, out)?;
                    done.pop();
                }
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    // The last key of a `set` may be absent (an optional key): expand its parent only.
    let root = toml::Value::Table(table.clone());
    match steps.split_last() {
        Some((Step::Key(last), parent)) => {
            let mut parents = Vec::new();
            walk(&root, parent, &mut Vec::new(), &mut parents)?;
            for mut p in parents {
                p.push(Step::Key(last.clone()));
                out.push(p);
            }
        }
        _ => walk(&root, steps, &mut Vec::new(), &mut out)?,
    }
    Ok(out)
}

/// Show a concrete path as a key (`simulators[0].initial.x_m`).
pub fn show_path(steps: &[Step]) -> String {
    let mut s = String::new();
    for step in steps {
        match step {
            Step::Key(k) => {
                if !s.is_empty() {
                    s.push('.');
                }
                s.push_str(k);
            }
            Step::Index(i) => s.push_str(&format!("[{i}]")),
            Step::Each => s.push_str("[*]"),
        }
    }
    s
}

/// Apply `value` to the concrete path `steps` of `table` as `apply` says.
pub fn apply(
    table: &mut toml::Table,
    steps: &[Step],
    apply: Apply,
    value: f64,
) -> Result<(), String> {
    let Some((Step::Key(last), parent)) = steps.split_last() else {
        // The last step is an array element.
        let (last, parent) = steps.split_last().ok_or("empty key")?;
        let Step::Index(i) = last else {
            return Err("unexpanded `[*]`".into());
        };
        let array = descend(table, parent)?
            .as_array_mut()
            .ok_or("not an array")?;
        let slot = array
            .get_mut(*i)
            .ok_or_else(|| format!("no element [{i}]"))?;
        return set(slot, apply, value);
    };
    let t = if parent.is_empty() {
        table
    } else {
        descend(table, parent)?
            .as_table_mut()
            .ok_or_else(|| format!("`{}` is not a table", show_path(parent)))?
    };
    match t.get_mut(last) {
        Some(slot) => set(slot, apply, value),
        None if apply == Apply::Set => {
            t.insert(last.clone(), toml::Value::Float(value));
            Ok(())
        }
        None => Err(format!(
            "no key `{last}` to {}",
            if apply == Apply::Scale {
                "scale"
            } else {
                "offset"
            }
        )),
    }
}

fn descend<'a>(table: &'a mut toml::Table, steps: &[Step]) -> Result<&'a mut toml::Value, String> {
    let missing = || format!("no key `{}`", show_path(steps));
    let (first, rest) = steps.split_first().ok_or("empty key")?;
    let Step::Key(k) = first else {
        return Err(missing());
    };
    let mut here = table.get_mut(k).ok_or_else(missing)?;
    for step in rest {
        here = match step {
            Step::Key(k) => here.as_table_mut().and_then(|t| t.get_mut(k)),
            Step::Index(i) => here.as_array_mut().and_then(|a| a.get_mut(*i)),
            Step::Each => None,
        }
        .ok_or_else(missing)?;
    }
    Ok(here)
}

fn set(slot: &mut toml::Value, apply: Apply, value: f64) -> Result<(), String> {
    let base = match slot {
        toml::Value::Float(f) => Some(*f),
        toml::Value::Integer(i) => Some(*i as f64),
        _ => None,
    };
    let new = match (apply, base) {
        (Apply::Set, _) => value,
        (Apply::Scale, Some(b)) => b * value,
        (Apply::Offset, Some(b)) => b + value,
        (_, None) => return Err("is not a number".into()),
    };
    // An integer key stays an integer when the value is whole (a seed, a count).
    *slot = match slot {
        toml::Value::Integer(_) if new.fract() == 0.0 && new.abs() < 9.0e15 => {
            toml::Value::Integer(new as i64)
        }
        _ => toml::Value::Float(new),
    };
    Ok(())
}

impl Campaign {
    fn check(&self, c: &mut Checker) {
        if self.name.trim().is_empty() {
            c.fail("name", "must not be empty");
        }
        if self.runs == 0 {
            c.fail("runs", "must be at least 1");
        }
        for (i, v) in self.variations.iter().enumerate() {
            let k = |f: &str| format!("variations[{i}].{f}");
            if let Err(reason) = parse_key(&v.key) {
                c.fail(k("key"), reason);
            }
            let need = |c: &mut Checker, name: &str, x: Option<f64>| match x {
                Some(x) => {
                    c.finite(&k(name), x);
                }
                None => c.fail(k(name), format!("a {:?} variation needs `{name}`", v.dist)),
            };
            match v.dist {
                Dist::Uniform => {
                    need(c, "low", v.low);
                    need(c, "high", v.high);
                    if let (Some(lo), Some(hi)) = (v.low, v.high)
                        && lo > hi
                    {
                        c.fail(k("high"), format!("{hi} is below low = {lo}"));
                    }
                }
                Dist::Normal => {
                    need(c, "mean", v.mean);
                    need(c, "std_dev", v.std_dev);
                    if let Some(s) = v.std_dev {
                        c.non_negative(&k("std_dev"), s);
                    }
                    if let (Some(m), Some(lo), Some(hi)) = (v.mean, v.low, v.high)
                        && !(lo <= m && m <= hi)
                    {
                        c.fail(k("mean"), format!("{m} is outside the cut {lo} .. {hi}"));
                    }
                }
                Dist::Choice | Dist::Grid => match &v.values {
                    Some(vals) if !vals.is_empty() => {
                        for (j, x) in vals.iter().enumerate() {
                            c.finite(&k(&format!("values[{j}]")), *x);
                        }
                    }
                    _ => c.fail(k("values"), "needs at least one value"),
                },
                Dist::Fixed => need(c, "value", v.value),
            }
        }
        if self.figures.is_empty() {
            c.fail("figures", "name at least one figure to collect");
        }
        for (i, f) in self.figures.iter().enumerate() {
            let k = |n: &str| format!("figures[{i}].{n}");
            if f.name.is_empty() || f.name.contains([',', '"', ' ']) {
                c.fail(
                    k("name"),
                    "must be a plain column name (no spaces, commas or quotes)",
                );
            }
            if self.figures[..i].iter().any(|g| g.name == f.name) {
                c.fail(k("name"), format!("`{}` is named twice", f.name));
            }
            if let Err(reason) = parse_path(&f.path) {
                c.fail(k("path"), reason);
            }
            if let (Some(lo), Some(hi)) = (f.min, f.max)
                && lo > hi
            {
                c.fail(k("max"), format!("{hi} is below min = {lo}"));
            }
        }
        if let Some(s) = &self.sweep {
            if s.parameters.is_empty() {
                c.fail("sweep.parameters", "name at least one gain");
            }
            for (i, p) in s.parameters.iter().enumerate() {
                let k = |n: &str| format!("sweep.parameters[{i}].{n}");
                match parse_key(&p.key) {
                    Ok((Document::Gains, steps)) if !steps.contains(&Step::Each) => {}
                    Ok(_) => c.fail(k("key"), "must be one `gains.` key (no `[*]`)"),
                    Err(reason) => c.fail(k("key"), reason),
                }
                c.positive(&k("low"), p.low);
                c.positive(&k("high"), p.high);
                if p.low > p.high {
                    c.fail(k("high"), format!("{} is below low = {}", p.high, p.low));
                }
                match s.method {
                    SweepMethod::NelderMead => match p.start {
                        Some(x) => c.in_range(&k("start"), x, p.low, p.high),
                        None => c.fail(k("start"), "Nelder-Mead needs a start"),
                    },
                    SweepMethod::Grid => match &p.grid {
                        Some(g) if !g.is_empty() => {
                            for (j, x) in g.iter().enumerate() {
                                c.in_range(&k(&format!("grid[{j}]")), *x, p.low, p.high);
                            }
                        }
                        _ => c.fail(k("grid"), "a grid sweep needs the values"),
                    },
                }
            }
            if s.objective.is_empty() {
                c.fail("sweep.objective", "name at least one figure");
            }
            for (i, t) in s.objective.iter().enumerate() {
                if !self.figures.iter().any(|f| f.name == t.figure) {
                    c.fail(
                        format!("sweep.objective[{i}].figure"),
                        format!("`{}` is not one of [[figures]]", t.figure),
                    );
                }
                c.non_negative(&format!("sweep.objective[{i}].weight"), t.weight);
            }
            c.non_negative("sweep.penalty", s.penalty);
            if s.max_evaluations == 0 {
                c.fail("sweep.max_evaluations", "must be at least 1");
            }
            c.in_range("sweep.initial_step", s.initial_step, 0.01, 10.0);
            c.non_negative("sweep.tolerance", s.tolerance);
            if s.fresh_runs == 0 {
                c.fail("sweep.fresh_runs", "must be at least 1");
            }
        }
    }

    /// The size of the grid the grid variations span (1 without any).
    pub fn grid_size(&self) -> u64 {
        self.variations
            .iter()
            .filter(|v| v.dist == Dist::Grid)
            .map(|v| v.values.as_ref().map_or(1, |x| x.len() as u64))
            .product()
    }
}

/// Load and validate a campaign file (the scenario it names is loaded by the runs).
pub fn load_campaign(path: &Path) -> Result<LoadedCampaign, ConfigError> {
    let src = read(path)?;
    let campaign: Campaign = parse(&src)?;
    let mut c = Checker::default();
    campaign.check(&mut c);
    finish(path, c)?;
    let dir = path.parent().unwrap_or(Path::new("."));
    Ok(LoadedCampaign {
        scenario_path: dir.join(&campaign.scenario),
        campaign,
        path: path.to_path_buf(),
    })
}

/// A problem with a key, for editors that report through [`ConfigError`].
pub fn key_problem(key: &str, reason: impl Into<String>) -> Problem {
    Problem {
        key: key.to_string(),
        reason: reason.into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_parse_and_apply() {
        let mut t: toml::Table = "a = [1.0, 2.0]\n[[s]]\nx = 3.0\n[[s]]\nx = 4\n"
            .parse()
            .unwrap_or_default();
        let steps = parse_path("s[*].x").unwrap_or_default();
        let all = expand(&t, &steps).unwrap_or_default();
        assert_eq!(all.len(), 2);
        for p in &all {
            apply(&mut t, p, Apply::Scale, 2.0).unwrap_or_else(|e| panic!("{e}"));
        }
        apply(
            &mut t,
            &parse_path("a[1]").unwrap_or_default(),
            Apply::Offset,
            0.5,
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let text = toml::to_string(&t).unwrap_or_default();
        assert!(text.contains("x = 6.0"), "{text}");
        assert!(text.contains("x = 8"), "{text}");
        assert!(text.contains("2.5"), "{text}");
        assert!(parse_key("floor.tilt").is_err());
        assert!(
            apply(
                &mut t,
                &parse_path("b").unwrap_or_default(),
                Apply::Scale,
                1.0
            )
            .is_err()
        );
    }
}
