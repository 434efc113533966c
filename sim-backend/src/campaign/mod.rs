//! Campaigns: many lockstep runs of one scenario with varied scenario, rig and gains values,
//! on every core of this machine or as a Slurm array job, with the same run table.
//!
//! Run k's values and scenario seed come from the campaign seed and k alone
//! ([`Plan::spec`]), so any run can be flown again by itself. Each run builds its own world
//! and flies it through the one runner pipeline ([`crate::runner::summarise_scenario`]); the
//! figures are read from its summary as `summary.json` has them.
//!
//! Rows are appended, one whole line per finished run, to a part file under `<out>/rows/`
//! (one per process, so shards on shared storage never write the same file). Collecting reads
//! every part file, keeps one row per run and writes `runs.csv` sorted by run index, with the
//! host's wall time per run apart in `wall_times.csv`: the table is the same byte for byte
//! whatever order the runs finished in, how they were split and how often the campaign was
//! interrupted.

pub mod report;
pub mod slurm;
pub mod sweep;

use crate::runner::{RunError, summarise_scenario};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, mpsc};
use std::time::Instant;
use testbed_config as configs;
use testbed_config::campaign::{Apply, Dist, LoadedCampaign, Reduce, Step};
use testbed_config::{ConfigError, Document, LoadedScenario};

/// Why a campaign could not go on.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CampaignError {
    /// The campaign file or its base scenario could not be loaded.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A variation's key does not name a value of the base scenario's files.
    #[error("{file}: `variations[{index}].key` = `{key}`: {reason}")]
    Key {
        /// The campaign file.
        file: PathBuf,
        /// The variation.
        index: usize,
        /// Its key.
        key: String,
        /// Why.
        reason: String,
    },
    /// A file of the output directory could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The output directory holds another campaign's runs.
    #[error(
        "{dir} holds the runs of another campaign file (its campaign.toml differs): use a new \
         --out directory"
    )]
    OtherCampaign {
        /// The output directory.
        dir: PathBuf,
    },
    /// Not every run has a row yet.
    #[error(
        "{missing} of {runs} runs have no row yet (first missing: run {first}); run them first"
    )]
    Incomplete {
        /// Runs without a row.
        missing: u64,
        /// Runs in the campaign.
        runs: u64,
        /// The first run without a row.
        first: u64,
    },
    /// The campaign was interrupted; the finished runs are kept.
    #[error("interrupted after {done} of {runs} runs: run the same command again to resume")]
    Interrupted {
        /// Runs with a row.
        done: u64,
        /// Runs asked for.
        runs: u64,
    },
    /// A report plot could not be drawn.
    #[error("plot: {0}")]
    Plot(String),
    /// A shard was named wrongly.
    #[error("--shard `{0}`: give i/n with 0 <= i < n")]
    Shard(String),
    /// A sweep could not be set up.
    #[error("sweep: {0}")]
    Sweep(String),
    /// Slurm refused or could not be reached.
    #[error("slurm: {0}")]
    Slurm(String),
    /// A run asked for by index is not in the campaign.
    #[error("run {run} is not in the campaign (runs 0 .. {runs})")]
    NoSuchRun {
        /// The run asked for.
        run: u64,
        /// Runs in the campaign.
        runs: u64,
    },
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> CampaignError + '_ {
    move |source| CampaignError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// SplitMix64: a small, well-mixed generator; one per run, seeded from (campaign seed, run).
#[derive(Clone, Debug)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// The generator of run `index` of a campaign seeded `seed`.
    pub fn for_run(seed: u64, index: u64) -> Self {
        let mut g = SplitMix64(seed);
        let s = g.next_u64();
        SplitMix64(s ^ index.wrapping_mul(0xD1B5_4A32_D192_ED03))
    }

    /// The next 64 bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Standard normal (Box-Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// One varied value of a run: the file, the concrete key, how it is applied, the value.
#[derive(Clone, Debug, PartialEq)]
pub struct Setting {
    /// Which file.
    pub doc: Document,
    /// The concrete key path.
    pub steps: Vec<Step>,
    /// How the value is applied.
    pub apply: Apply,
    /// The value.
    pub value: f64,
}

/// What run k flies: its scenario seed and its values, one per column.
#[derive(Clone, Debug, PartialEq)]
pub struct RunSpec {
    /// Run index.
    pub index: u64,
    /// The scenario's seed for this run.
    pub scenario_seed: u64,
    /// The varied values, in column order.
    pub settings: Vec<Setting>,
}

/// A column the variations fill: its file, concrete key and the variation it comes from.
#[derive(Clone, Debug)]
struct Column {
    name: String,
    doc: Document,
    steps: Vec<Step>,
    variation: usize,
}

/// A loaded campaign, with its variations expanded against the base scenario's files.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The campaign.
    pub loaded: LoadedCampaign,
    columns: Vec<Column>,
    /// The base scenario (as loaded, unvaried), for the report.
    pub base: LoadedScenario,
}

fn table_of(src: &testbed_config::SourceFile) -> Result<toml::Table, CampaignError> {
    src.text.parse().map_err(|e: toml::de::Error| {
        CampaignError::Config(ConfigError::Parse {
            file: src.path.clone(),
            problem: testbed_config::Problem {
                key: String::new(),
                reason: e.to_string(),
            },
        })
    })
}

impl Plan {
    /// Load a campaign file and the scenario it names, and expand its variations.
    pub fn load(path: &Path) -> Result<Plan, CampaignError> {
        let loaded = configs::campaign::load_campaign(path)?;
        let base = testbed_config::load_scenario(&loaded.scenario_path)?;
        let tables = [
            table_of(&base.sources[0])?,
            table_of(&base.sources[1])?,
            table_of(&base.sources[2])?,
        ];
        let mut columns = Vec::new();
        for (i, v) in loaded.campaign.variations.iter().enumerate() {
            let key_error = |reason: String| CampaignError::Key {
                file: path.to_path_buf(),
                index: i,
                key: v.key.clone(),
                reason,
            };
            let (doc, steps) = configs::campaign::parse_key(&v.key).map_err(key_error)?;
            let table = match doc {
                Document::Scenario => &tables[0],
                Document::Rig => &tables[1],
                Document::Gains => &tables[2],
            };
            let concrete = configs::campaign::expand(table, &steps).map_err(key_error)?;
            if concrete.is_empty() {
                return Err(key_error("names no value".into()));
            }
            let prefix = match doc {
                Document::Scenario => "scenario",
                Document::Rig => "rig",
                Document::Gains => "gains",
            };
            for steps in concrete {
                let name = format!("{prefix}.{}", configs::campaign::show_path(&steps));
                if columns.iter().any(|c: &Column| c.name == name) {
                    return Err(key_error(format!("`{name}` is varied twice")));
                }
                columns.push(Column {
                    name,
                    doc,
                    steps,
                    variation: i,
                });
            }
        }
        Ok(Plan {
            loaded,
            columns,
            base,
        })
    }

    /// The campaign file's contents.
    pub fn campaign(&self) -> &configs::campaign::Campaign {
        &self.loaded.campaign
    }

    /// The varied columns' names (`rig.thrusters[0].thrust_n`).
    pub fn column_names(&self) -> Vec<String> {
        self.columns.iter().map(|c| c.name.clone()).collect()
    }

    /// Runs in the campaign.
    pub fn runs(&self) -> u64 {
        u64::from(self.campaign().runs)
    }

    /// Run `index`'s scenario seed and values: from the campaign seed and `index` alone.
    pub fn spec(&self, index: u64) -> RunSpec {
        let c = self.campaign();
        let mut rng = SplitMix64::for_run(c.seed, index);
        let scenario_seed = rng.next_u64() >> 1;
        // Grid variations: run k is grid point k mod the grid's size, the first fastest.
        let mut grid_rest = index;
        let mut grid_pick: BTreeMap<usize, f64> = BTreeMap::new();
        for (i, v) in c.variations.iter().enumerate() {
            if v.dist == Dist::Grid {
                let values = v.values.as_deref().unwrap_or(&[]);
                let n = values.len().max(1) as u64;
                grid_pick.insert(
                    i,
                    values.get((grid_rest % n) as usize).copied().unwrap_or(0.0),
                );
                grid_rest /= n;
            }
        }
        let settings = self
            .columns
            .iter()
            .map(|col| {
                let v = &c.variations[col.variation];
                let value = match v.dist {
                    Dist::Uniform => {
                        let (lo, hi) = (v.low.unwrap_or(0.0), v.high.unwrap_or(0.0));
                        lo + (hi - lo) * rng.uniform()
                    }
                    Dist::Normal => {
                        let (m, s) = (v.mean.unwrap_or(0.0), v.std_dev.unwrap_or(0.0));
                        let (lo, hi) = (
                            v.low.unwrap_or(f64::NEG_INFINITY),
                            v.high.unwrap_or(f64::INFINITY),
                        );
                        // Cut by redrawing; after many misses, the nearest end.
                        let mut x = m + s * rng.normal();
                        let mut tries = 0;
                        while !(lo..=hi).contains(&x) && tries < 1000 {
                            x = m + s * rng.normal();
                            tries += 1;
                        }
                        x.clamp(lo, hi)
                    }
                    Dist::Choice => {
                        let values = v.values.as_deref().unwrap_or(&[]);
                        let k = (rng.uniform() * values.len() as f64) as usize;
                        values
                            .get(k.min(values.len().saturating_sub(1)))
                            .copied()
                            .unwrap_or(0.0)
                    }
                    Dist::Grid => grid_pick.get(&col.variation).copied().unwrap_or(0.0),
                    Dist::Fixed => v.value.unwrap_or(0.0),
                };
                Setting {
                    doc: col.doc,
                    steps: col.steps.clone(),
                    apply: v.apply,
                    value,
                }
            })
            .collect();
        RunSpec {
            index,
            scenario_seed,
            settings,
        }
    }

    /// Load run `spec`'s scenario: the base files with its values applied, through the
    /// strict reader, and its seed. `extra` settings (a sweep's gains) are applied after.
    pub fn scenario(
        &self,
        spec: &RunSpec,
        extra: &[Setting],
    ) -> Result<LoadedScenario, ConfigError> {
        let mut edit = |doc: Document, table: &mut toml::Table| {
            let mut changed = false;
            for s in spec.settings.iter().chain(extra).filter(|s| s.doc == doc) {
                configs::campaign::apply(table, &s.steps, s.apply, s.value).map_err(|reason| {
                    configs::campaign::key_problem(&configs::campaign::show_path(&s.steps), reason)
                })?;
                changed = true;
            }
            Ok(changed)
        };
        let mut loaded =
            testbed_config::load_scenario_edited(&self.loaded.scenario_path, &mut edit)?;
        loaded.scenario.seed = spec.scenario_seed;
        Ok(loaded)
    }

    /// The run table's header.
    pub fn header(&self) -> String {
        let mut cols = vec!["run".to_string(), "scenario_seed".to_string()];
        cols.extend(self.column_names());
        cols.extend(self.campaign().figures.iter().map(|f| f.name.clone()));
        cols.push("pass".into());
        cols.push("error".into());
        cols.join(",")
    }

    /// Fly run `spec` (with `extra` settings) and make its row.
    pub fn fly(&self, spec: &RunSpec, extra: &[Setting]) -> Row {
        let started = Instant::now();
        let result = self
            .scenario(spec, extra)
            .map_err(|e| e.to_string())
            .and_then(|loaded| {
                summarise_scenario(
                    &loaded,
                    self.campaign().comparison_flight,
                    self.campaign().end_when_stopped,
                )
                .map_err(|e: RunError| e.to_string())
            })
            .and_then(|summary| serde_json::to_value(&summary).map_err(|e| e.to_string()));
        let (figures, error) = match result {
            Ok(json) => (
                self.campaign()
                    .figures
                    .iter()
                    .map(|f| figure_of(&json, &f.path, f.reduce))
                    .collect(),
                None,
            ),
            Err(e) => (vec![None; self.campaign().figures.len()], Some(e)),
        };
        Row {
            index: spec.index,
            scenario_seed: spec.scenario_seed,
            values: spec.settings.iter().map(|s| s.value).collect(),
            figures,
            error,
            wall_s: started.elapsed().as_secs_f64(),
        }
    }

    /// Whether a row passes every bound (and flew).
    pub fn passes(&self, figures: &[Option<f64>], error: &Option<String>) -> bool {
        error.is_none()
            && self
                .campaign()
                .figures
                .iter()
                .zip(figures)
                .all(|(f, v)| match v {
                    Some(v) => f.max.is_none_or(|m| *v <= m) && f.min.is_none_or(|m| *v >= m),
                    None => f.max.is_none() && f.min.is_none(),
                })
    }

    /// A row as a line of the run table.
    pub fn line(&self, row: &Row) -> String {
        let mut cells = vec![row.index.to_string(), row.scenario_seed.to_string()];
        cells.extend(row.values.iter().map(|v| number(*v)));
        cells.extend(
            row.figures
                .iter()
                .map(|v| v.map(number).unwrap_or_default()),
        );
        cells.push(if self.passes(&row.figures, &row.error) {
            "true".into()
        } else {
            "false".into()
        });
        cells.push(match &row.error {
            Some(e) => format!("\"{}\"", e.replace('"', "'").replace(['\n', '\r'], "; ")),
            None => String::new(),
        });
        cells.join(",")
    }

    /// The repro command of run `index`.
    pub fn repro_command(&self, index: u64) -> String {
        format!(
            "sim-backend campaign repro {} --run {index}",
            self.loaded.path.display()
        )
    }
}

/// A number as the run table writes it: the shortest text that reads back to the same value.
pub fn number(v: f64) -> String {
    format!("{v}")
}

/// A figure of a summary (as JSON) by path; `[*]` elements reduced. None: absent or null.
pub fn figure_of(json: &serde_json::Value, path: &str, reduce: Reduce) -> Option<f64> {
    let steps = configs::campaign::parse_path(path).ok()?;
    let mut found = Vec::new();
    gather(json, &steps, &mut found);
    if found.is_empty() {
        return None;
    }
    Some(match reduce {
        Reduce::Max => found.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        Reduce::Min => found.iter().copied().fold(f64::INFINITY, f64::min),
        Reduce::Sum => found.iter().sum(),
        Reduce::Mean => found.iter().sum::<f64>() / found.len() as f64,
    })
}

fn gather(v: &serde_json::Value, steps: &[Step], out: &mut Vec<f64>) {
    let Some((first, rest)) = steps.split_first() else {
        match v {
            serde_json::Value::Number(n) => out.extend(n.as_f64()),
            serde_json::Value::Bool(b) => out.push(f64::from(u8::from(*b))),
            _ => {}
        }
        return;
    };
    match first {
        Step::Key(k) => {
            if let Some(next) = v.get(k) {
                gather(next, rest, out);
            }
        }
        Step::Index(i) => {
            if let Some(next) = v.get(*i) {
                gather(next, rest, out);
            }
        }
        Step::Each => {
            if let Some(a) = v.as_array() {
                for next in a {
                    gather(next, rest, out);
                }
            }
        }
    }
}

/// One run's row.
#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    /// Run index.
    pub index: u64,
    /// Its scenario seed.
    pub scenario_seed: u64,
    /// The varied values, in column order.
    pub values: Vec<f64>,
    /// The collected figures (None: absent in the summary, or the run failed).
    pub figures: Vec<Option<f64>>,
    /// Why the run could not be flown (a refused value, a runner error).
    pub error: Option<String>,
    /// Host time the run took, s.
    pub wall_s: f64,
}

/// The campaign's output directory.
#[derive(Debug, Clone)]
pub struct OutDir {
    /// Its path.
    pub dir: PathBuf,
}

/// Where the campaign file is recorded in the output directory.
const SOURCE_FILE: &str = "campaign-file.txt";

impl OutDir {
    /// Take `dir` for `plan`'s campaign: create it, or check it holds the same campaign.
    pub fn prepare(dir: &Path, plan: &Plan) -> Result<OutDir, CampaignError> {
        let rows = dir.join("rows");
        std::fs::create_dir_all(&rows).map_err(io_error(&rows))?;
        let copy = dir.join("campaign.toml");
        let text =
            std::fs::read_to_string(&plan.loaded.path).map_err(io_error(&plan.loaded.path))?;
        match std::fs::read_to_string(&copy) {
            Ok(old) if old != text => {
                return Err(CampaignError::OtherCampaign {
                    dir: dir.to_path_buf(),
                });
            }
            Ok(_) => {}
            Err(_) => std::fs::write(&copy, &text).map_err(io_error(&copy))?,
        }
        let source = dir.join(SOURCE_FILE);
        let abs = std::fs::canonicalize(&plan.loaded.path).map_err(io_error(&plan.loaded.path))?;
        std::fs::write(&source, format!("{}\n", abs.display())).map_err(io_error(&source))?;
        Ok(OutDir {
            dir: dir.to_path_buf(),
        })
    }

    /// The campaign file an output directory was made for.
    pub fn campaign_file(dir: &Path) -> Result<PathBuf, CampaignError> {
        let source = dir.join(SOURCE_FILE);
        let text = std::fs::read_to_string(&source).map_err(io_error(&source))?;
        Ok(PathBuf::from(text.trim_end()))
    }

    /// The part file this process appends its rows to.
    pub fn part(&self, name: &str) -> PathBuf {
        self.dir.join("rows").join(format!("{name}.csv"))
    }

    /// Every complete row found in the part files: the table line and wall time, by run.
    /// A line without its newline (a process killed mid-write) is ignored.
    pub fn rows(&self) -> Result<BTreeMap<u64, (String, f64)>, CampaignError> {
        let rows_dir = self.dir.join("rows");
        let mut out = BTreeMap::new();
        let mut parts: Vec<PathBuf> = std::fs::read_dir(&rows_dir)
            .map_err(io_error(&rows_dir))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "csv"))
            .collect();
        parts.sort();
        for part in parts {
            let text = std::fs::read_to_string(&part).map_err(io_error(&part))?;
            let mut lines: Vec<&str> = text.split('\n').collect();
            // The piece after the last newline is unfinished (or empty).
            lines.pop();
            for line in lines {
                let Some((row, wall)) = line.rsplit_once(',') else {
                    continue;
                };
                let Some(index) = row.split(',').next().and_then(|s| s.parse::<u64>().ok()) else {
                    continue;
                };
                let Ok(wall) = wall.parse::<f64>() else {
                    continue;
                };
                out.entry(index).or_insert((row.to_string(), wall));
            }
        }
        Ok(out)
    }
}

/// Appends whole rows to a part file.
struct PartWriter {
    path: PathBuf,
    file: std::fs::File,
}

impl PartWriter {
    fn open(path: PathBuf) -> Result<Self, CampaignError> {
        // A line left unfinished by a killed process would run into the next one: start on a
        // fresh line.
        let unfinished = std::fs::read(&path)
            .map(|b| b.last().is_some_and(|c| *c != b'\n'))
            .unwrap_or(false);
        let mut file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(io_error(&path))?;
        if unfinished {
            file.write_all(b"\n").map_err(io_error(&path))?;
        }
        Ok(PartWriter { path, file })
    }

    fn append(&mut self, line: &str, wall_s: f64) -> Result<(), CampaignError> {
        // One write of the whole line, then to the disk: a row is there whole or not at all.
        let text = format!("{line},{wall_s:.3}\n");
        self.file
            .write_all(text.as_bytes())
            .and_then(|()| self.file.sync_data())
            .map_err(io_error(&self.path))
    }
}

/// How a set of runs is executed.
#[derive(Debug)]
pub struct Execution<'a> {
    /// Worker threads.
    pub jobs: usize,
    /// Set (by SIGINT) to stop handing out runs; the runs in flight finish and are written.
    pub stop: Arc<AtomicBool>,
    /// Shown as runs finish.
    pub bar: &'a indicatif::ProgressBar,
}

/// Fly `indices` (with `extra` settings) on `jobs` threads, handing each row to `done` as it
/// finishes. Returns the rows in the order they finished. Stops early if `stop` is set.
pub fn fly_many(
    plan: &Plan,
    indices: &[u64],
    extra: &[Setting],
    exec: &Execution<'_>,
    done: &mut dyn FnMut(&Row) -> Result<(), CampaignError>,
) -> Result<Vec<Row>, CampaignError> {
    let next = AtomicUsize::new(0);
    let (tx, rx) = mpsc::channel::<Row>();
    let mut rows = Vec::with_capacity(indices.len());
    let mut failure = None;
    std::thread::scope(|s| {
        for _ in 0..exec.jobs.max(1).min(indices.len().max(1)) {
            let tx = tx.clone();
            let next = &next;
            s.spawn(move || {
                loop {
                    if exec.stop.load(Ordering::SeqCst) {
                        break;
                    }
                    let k = next.fetch_add(1, Ordering::SeqCst);
                    let Some(index) = indices.get(k) else {
                        break;
                    };
                    let row = plan.fly(&plan.spec(*index), extra);
                    if tx.send(row).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        for row in rx {
            exec.bar.inc(1);
            if failure.is_none()
                && let Err(e) = done(&row)
            {
                // Stop the others: nothing more can be written.
                exec.stop.store(true, Ordering::SeqCst);
                failure = Some(e);
            }
            rows.push(row);
        }
    });
    match failure {
        Some(e) => Err(e),
        None => Ok(rows),
    }
}

/// A progress bar for `n` runs with an estimated end (hidden if `quiet`).
pub fn progress_bar(n: u64, quiet: bool) -> indicatif::ProgressBar {
    let bar = if quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(n)
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{msg} [{bar:40}] {pos}/{len} runs, {elapsed} elapsed, about {eta} to go",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar
}

/// Run the runs of `shard` (i, n: runs k with k mod n = i; all for (0, 1)) that have no row
/// in `out` yet, appending rows to the part file `part`. Returns the runs done now.
pub fn run_shard(
    plan: &Plan,
    out: &OutDir,
    shard: (u64, u64),
    part: &str,
    exec: &Execution<'_>,
) -> Result<u64, CampaignError> {
    let have = out.rows()?;
    let todo: Vec<u64> = (0..plan.runs())
        .filter(|k| k % shard.1 == shard.0 && !have.contains_key(k))
        .collect();
    let mine = (0..plan.runs()).filter(|k| k % shard.1 == shard.0).count() as u64;
    exec.bar.set_length(mine);
    exec.bar.set_position(mine - todo.len() as u64);
    exec.bar.reset_eta();
    let mut writer = PartWriter::open(out.part(part))?;
    let rows = fly_many(plan, &todo, &[], exec, &mut |row| {
        writer.append(&plan.line(row), row.wall_s)
    })?;
    let done = rows.len() as u64;
    if done < todo.len() as u64 {
        return Err(CampaignError::Interrupted {
            done: mine - todo.len() as u64 + done,
            runs: mine,
        });
    }
    Ok(done)
}

/// Gather every row in `out` into `runs.csv` (sorted by run, no wall time) and
/// `wall_times.csv`, and write the report. Fails if any run has no row.
pub fn collect(plan: &Plan, out: &OutDir) -> Result<report::Report, CampaignError> {
    let rows = out.rows()?;
    let runs = plan.runs();
    let missing: Vec<u64> = (0..runs).filter(|k| !rows.contains_key(k)).collect();
    if let Some(first) = missing.first() {
        return Err(CampaignError::Incomplete {
            missing: missing.len() as u64,
            runs,
            first: *first,
        });
    }
    let mut table = plan.header() + "\n";
    let mut walls = String::from("run,wall_s\n");
    for (k, (line, wall)) in rows.range(0..runs) {
        table.push_str(line);
        table.push('\n');
        walls.push_str(&format!("{k},{wall:.3}\n"));
    }
    let path = out.dir.join("runs.csv");
    std::fs::write(&path, &table).map_err(io_error(&path))?;
    let path = out.dir.join("wall_times.csv");
    std::fs::write(&path, &walls).map_err(io_error(&path))?;
    report::write(plan, &out.dir, &table)
}

/// Parse `i/n`.
pub fn parse_shard(s: &str) -> Result<(u64, u64), CampaignError> {
    let bad = || CampaignError::Shard(s.to_string());
    let (i, n) = s.split_once('/').ok_or_else(bad)?;
    let (i, n): (u64, u64) = (
        i.trim().parse().map_err(|_| bad())?,
        n.trim().parse().map_err(|_| bad())?,
    );
    if n == 0 || i >= n {
        return Err(bad());
    }
    Ok((i, n))
}

/// Fly run `index` again and compare its line with the one in `out`'s table, if given.
/// Returns the line flown now and the one recorded (if any).
pub fn repro(
    plan: &Plan,
    index: u64,
    out: Option<&Path>,
) -> Result<(String, Option<String>), CampaignError> {
    if index >= plan.runs() {
        return Err(CampaignError::NoSuchRun {
            run: index,
            runs: plan.runs(),
        });
    }
    let row = plan.fly(&plan.spec(index), &[]);
    let line = plan.line(&row);
    let recorded = match out {
        Some(dir) => {
            let table = dir.join("runs.csv");
            let text = std::fs::read_to_string(&table).map_err(io_error(&table))?;
            text.lines()
                .skip(1)
                .find(|l| l.split(',').next() == Some(index.to_string().as_str()))
                .map(str::to_string)
        }
        None => None,
    };
    Ok((line, recorded))
}
