//! The per-simulator profile file: what the planner writes and the on-board program loads.
//!
//! A CSV file with a commented header (see the crate README for the full description):
//!
//! ```text
//! # formation-profile 2
//! # simulator_id = 1
//! # ...
//! t_s,x_m,y_m,vx_m_s,vy_m_s,heading_rad,rate_rad_s,centre_x_m,centre_y_m,tether_length_m,tether_rate_m_s,tension_n,ff_tangential_n,ff_radial_n
//! 0,1.5,2.25,...
//! ```

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use testbed_config::Rig;

/// First line of every profile file; the number is the format version.
pub const MAGIC: &str = "# formation-profile 2";

/// The column header line, in order.
pub const COLUMNS: &str = "t_s,x_m,y_m,vx_m_s,vy_m_s,heading_rad,rate_rad_s,centre_x_m,centre_y_m,tether_length_m,tether_rate_m_s,tension_n,ff_tangential_n,ff_radial_n";

const COLUMN_COUNT: usize = 14;

/// Relative tolerance on rig numbers copied through the header (they are written exactly).
const RIG_MATCH_REL: f64 = 1e-9;

/// One row of a profile: the desired state of one simulator at one instant.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct ProfileSample {
    /// Time from the start of the run, s.
    pub t_s: f64,
    /// Desired position on the floor, m.
    pub position_m: [f64; 2],
    /// Desired velocity, m/s.
    pub velocity_m_s: [f64; 2],
    /// Desired heading, rad, continuous (not wrapped), so it interpolates linearly.
    pub heading_rad: f64,
    /// Desired heading rate, rad/s.
    pub rate_rad_s: f64,
    /// The structure's centre, m (Eq. 37 measures angles about it).
    pub centre_m: [f64; 2],
    /// Desired length of the tether this simulator reels (to the next slot), m.
    pub tether_length_m: f64,
    /// Its desired rate, m/s.
    pub tether_rate_m_s: f64,
    /// Equilibrium tension command f_j^d (Eq. 40), N.
    pub tension_n: f64,
    /// Feed-forward tangential thrust, N, positive counter-clockwise about the centre (the
    /// sense of positive spin).
    pub ff_tangential_n: f64,
    /// Feed-forward radial thrust, N, positive outward from the centre, asked for on every
    /// cycle: sqrt(3) times how much the tension command exceeds the equilibrium tension
    /// (a command held at the reel's minimum while the spin is too slow to need it), else 0.
    pub ff_radial_n: f64,
}

impl ProfileSample {
    /// Whether the sample pushes the body outward: its tension command is above what the
    /// spin holds, so the lines' pull is the thrusters' to balance (a formation at rest).
    pub fn pushes_out(&self) -> bool {
        self.ff_radial_n > 0.0
    }

    fn values(&self) -> [f64; COLUMN_COUNT] {
        [
            self.t_s,
            self.position_m[0],
            self.position_m[1],
            self.velocity_m_s[0],
            self.velocity_m_s[1],
            self.heading_rad,
            self.rate_rad_s,
            self.centre_m[0],
            self.centre_m[1],
            self.tether_length_m,
            self.tether_rate_m_s,
            self.tension_n,
            self.ff_tangential_n,
            self.ff_radial_n,
        ]
    }

    fn from_values(v: &[f64; COLUMN_COUNT]) -> Self {
        Self {
            t_s: v[0],
            position_m: [v[1], v[2]],
            velocity_m_s: [v[3], v[4]],
            heading_rad: v[5],
            rate_rad_s: v[6],
            centre_m: [v[7], v[8]],
            tether_length_m: v[9],
            tether_rate_m_s: v[10],
            tension_n: v[11],
            ff_tangential_n: v[12],
            ff_radial_n: v[13],
        }
    }

    /// Linear blend `self + f (other - self)`.
    fn lerp(&self, other: &Self, f: f64) -> Self {
        let (a, b) = (self.values(), other.values());
        let mut out = [0.0; COLUMN_COUNT];
        for ((o, x), y) in out.iter_mut().zip(a).zip(b) {
            *o = x + f * (y - x);
        }
        Self::from_values(&out)
    }
}

/// The rig numbers a profile was planned for; the loader compares them with the rig it runs on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlannedRig {
    /// Control cycle, ms.
    pub control_cycle_ms: u32,
    /// Mass of each body the plan assumed, kg.
    pub body_mass_kg: f64,
    /// Inertia of each body the plan assumed, kg m^2.
    pub body_inertia_kg_m2: f64,
    /// Floor extent along x, m.
    pub floor_length_x_m: f64,
    /// Floor extent along y, m.
    pub floor_width_y_m: f64,
    /// Half the body's footprint, m.
    pub body_half_size_m: f64,
}

impl PlannedRig {
    /// The numbers of a rig file, with its own body.
    pub fn from_rig(rig: &Rig) -> Self {
        Self {
            control_cycle_ms: rig.timing.control_cycle_ms,
            body_mass_kg: rig.body.mass_kg,
            body_inertia_kg_m2: rig.body.inertia_kg_m2,
            floor_length_x_m: rig.floor.length_x_m,
            floor_width_y_m: rig.floor.width_y_m,
            body_half_size_m: rig.body.half_size_m,
        }
    }
}

/// The header of a profile file.
#[derive(Clone, Debug, PartialEq)]
pub struct ProfileHeader {
    /// The simulator this profile is for.
    pub simulator_id: u8,
    /// Its slot on the structure, 1..=3.
    pub slot: u8,
    /// The simulator at the other end of the tether this one reels.
    pub next_simulator_id: u8,
    /// "I" or "II".
    pub deployment: String,
    /// Scenario name.
    pub scenario: String,
    /// Sample step, ms.
    pub step_ms: u32,
    /// Number of samples.
    pub samples: usize,
    /// What the plan assumed about the rig.
    pub rig: PlannedRig,
}

/// A loaded and checked profile.
#[derive(Clone, Debug, PartialEq)]
pub struct Profile {
    /// Its header.
    pub header: ProfileHeader,
    /// Its rows, at `header.step_ms` from t = 0.
    pub samples: Vec<ProfileSample>,
}

/// Why a profile file was refused.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ProfileError {
    /// The file could not be read.
    #[error("{}: cannot read: {source}", file.display())]
    Read {
        /// The file.
        file: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The header is missing, malformed, or a key is absent.
    #[error("line {line}: bad header: {reason}")]
    Header {
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// A data row is malformed or out of range.
    #[error("line {line}: {reason}")]
    Row {
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// The profile is for another simulator.
    #[error("profile is for simulator {found}, this is simulator {expected}")]
    WrongSimulator {
        /// This simulator.
        expected: u8,
        /// The header's id.
        found: u8,
    },
    /// The profile was planned for a rig that does not match this one.
    #[error("profile was planned for another rig: {0}")]
    RigMismatch(String),
    /// The profile has no rows, or a different number than its header says.
    #[error("profile has {found} samples, header says {expected} (at least 2 are needed)")]
    SampleCount {
        /// From the header.
        expected: usize,
        /// Rows found.
        found: usize,
    },
}

/// Write a profile file's text.
pub fn write_profile(header: &ProfileHeader, samples: &[ProfileSample]) -> String {
    let mut out = String::with_capacity(200 * (samples.len() + 20));
    let r = &header.rig;
    let _ = writeln!(out, "{MAGIC}");
    let _ = writeln!(out, "# simulator_id = {}", header.simulator_id);
    let _ = writeln!(out, "# slot = {}", header.slot);
    let _ = writeln!(out, "# next_simulator_id = {}", header.next_simulator_id);
    let _ = writeln!(out, "# deployment = {}", header.deployment);
    let _ = writeln!(out, "# scenario = {}", header.scenario);
    let _ = writeln!(out, "# step_ms = {}", header.step_ms);
    let _ = writeln!(out, "# samples = {}", samples.len());
    let _ = writeln!(out, "# rig.control_cycle_ms = {}", r.control_cycle_ms);
    let _ = writeln!(out, "# rig.body_mass_kg = {}", r.body_mass_kg);
    let _ = writeln!(out, "# rig.body_inertia_kg_m2 = {}", r.body_inertia_kg_m2);
    let _ = writeln!(out, "# rig.floor_length_x_m = {}", r.floor_length_x_m);
    let _ = writeln!(out, "# rig.floor_width_y_m = {}", r.floor_width_y_m);
    let _ = writeln!(out, "# rig.body_half_size_m = {}", r.body_half_size_m);
    let _ = writeln!(out, "{COLUMNS}");
    for s in samples {
        for (i, v) in s.values().iter().enumerate() {
            let sep = if i == 0 { "" } else { "," };
            // Shortest text that reads back to the same bits; exponent form for tiny and
            // huge values, which would otherwise print dozens of digits.
            let _ = if *v != 0.0 && !(1e-4..1e9).contains(&v.abs()) {
                write!(out, "{sep}{v:e}")
            } else {
                write!(out, "{sep}{v}")
            };
        }
        out.push('\n');
    }
    out
}

fn header_err(line: usize, reason: impl Into<String>) -> ProfileError {
    ProfileError::Header {
        line,
        reason: reason.into(),
    }
}

fn row_err(line: usize, reason: impl Into<String>) -> ProfileError {
    ProfileError::Row {
        line,
        reason: reason.into(),
    }
}

/// Header values by key, in file order.
struct HeaderFields<'a> {
    fields: Vec<(usize, &'a str, &'a str)>,
    end_line: usize,
}

impl<'a> HeaderFields<'a> {
    fn get<T: std::str::FromStr>(&self, key: &str) -> Result<T, ProfileError> {
        let (line, _, value) = self
            .fields
            .iter()
            .find(|(_, k, _)| *k == key)
            .ok_or_else(|| header_err(self.end_line, format!("missing `{key}`")))?;
        value
            .parse()
            .map_err(|_| header_err(*line, format!("`{key}` = `{value}` is not valid")))
    }
}

/// Parse a profile's text without checking it against a rig.
pub fn parse_profile(text: &str) -> Result<Profile, ProfileError> {
    let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l));
    match lines.next() {
        Some((_, l)) if l.trim_end() == MAGIC => {}
        _ => return Err(header_err(1, format!("first line must be `{MAGIC}`"))),
    }
    let mut fields = Vec::new();
    let mut columns_line = None;
    for (n, line) in lines.by_ref() {
        let line = line.trim_end();
        if let Some(body) = line.strip_prefix('#') {
            let Some((k, v)) = body.split_once('=') else {
                continue; // a free comment
            };
            fields.push((n, k.trim(), v.trim()));
        } else {
            if line != COLUMNS {
                return Err(header_err(
                    n,
                    format!("expected the column line `{COLUMNS}`"),
                ));
            }
            columns_line = Some(n);
            break;
        }
    }
    let end_line = columns_line.ok_or_else(|| header_err(1, "no column line"))?;
    let h = HeaderFields { fields, end_line };
    let header = ProfileHeader {
        simulator_id: h.get("simulator_id")?,
        slot: h.get("slot")?,
        next_simulator_id: h.get("next_simulator_id")?,
        deployment: h.get("deployment")?,
        scenario: h.get("scenario")?,
        step_ms: h.get("step_ms")?,
        samples: h.get("samples")?,
        rig: PlannedRig {
            control_cycle_ms: h.get("rig.control_cycle_ms")?,
            body_mass_kg: h.get("rig.body_mass_kg")?,
            body_inertia_kg_m2: h.get("rig.body_inertia_kg_m2")?,
            floor_length_x_m: h.get("rig.floor_length_x_m")?,
            floor_width_y_m: h.get("rig.floor_width_y_m")?,
            body_half_size_m: h.get("rig.body_half_size_m")?,
        },
    };
    if !(1..=3).contains(&header.slot) {
        return Err(header_err(
            end_line,
            format!("slot {} is not 1, 2 or 3", header.slot),
        ));
    }
    if header.step_ms == 0 {
        return Err(header_err(end_line, "step_ms must be greater than 0"));
    }
    let step_s = f64::from(header.step_ms) / 1000.0;
    // The header is not trusted with a huge allocation; the vector grows past this if needed.
    let mut samples = Vec::with_capacity(header.samples.min(1 << 20));
    for (n, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        let mut v = [0.0; COLUMN_COUNT];
        let mut count = 0;
        for (i, field) in line.split(',').enumerate() {
            if i >= COLUMN_COUNT {
                count = i + 1;
                break;
            }
            let x: f64 = field.trim().parse().map_err(|_| {
                row_err(
                    n,
                    format!("column {} (`{}`) is not a number", i + 1, field.trim()),
                )
            })?;
            if !x.is_finite() {
                return Err(row_err(n, format!("column {} is not finite", i + 1)));
            }
            v[i] = x;
            count = i + 1;
        }
        if count != COLUMN_COUNT {
            return Err(row_err(
                n,
                format!("expected {COLUMN_COUNT} columns, found {count}"),
            ));
        }
        let s = ProfileSample::from_values(&v);
        let expected_t = samples.len() as f64 * step_s;
        if let Some(prev) = samples.last() {
            let prev: &ProfileSample = prev;
            if s.t_s <= prev.t_s {
                return Err(row_err(
                    n,
                    format!(
                        "time {} s does not increase (previous {} s)",
                        s.t_s, prev.t_s
                    ),
                ));
            }
        }
        if (s.t_s - expected_t).abs() > 1e-6 * step_s.max(expected_t) {
            return Err(row_err(
                n,
                format!(
                    "time {} s is off the {} ms grid (expected {} s)",
                    s.t_s, header.step_ms, expected_t
                ),
            ));
        }
        if s.tension_n < 0.0 {
            return Err(row_err(
                n,
                format!("tension command {} N is negative", s.tension_n),
            ));
        }
        if s.tether_length_m <= 0.0 {
            return Err(row_err(
                n,
                format!("tether length {} m is not positive", s.tether_length_m),
            ));
        }
        samples.push(s);
    }
    if samples.len() != header.samples || samples.len() < 2 {
        return Err(ProfileError::SampleCount {
            expected: header.samples,
            found: samples.len(),
        });
    }
    Ok(Profile { header, samples })
}

fn same(a: f64, b: f64) -> bool {
    (a - b).abs() <= RIG_MATCH_REL * a.abs().max(b.abs())
}

impl Profile {
    /// Check the profile against the simulator and rig it is to fly on: the id, the control
    /// cycle (the step must not exceed it), the body and floor the plan assumed, that every
    /// desired position keeps the body on the floor outside the safety edge margin, and,
    /// where the rig has a reel, that tension, tether length and rate stay inside its limits.
    pub fn check_for(&self, simulator_id: u8, rig: &Rig) -> Result<(), ProfileError> {
        let h = &self.header;
        if h.simulator_id != simulator_id {
            return Err(ProfileError::WrongSimulator {
                expected: simulator_id,
                found: h.simulator_id,
            });
        }
        let (p, here) = (&h.rig, PlannedRig::from_rig(rig));
        let mismatch = |what: &str, planned: f64, here: f64| {
            Err(ProfileError::RigMismatch(format!(
                "{what}: planned for {planned}, this rig has {here}"
            )))
        };
        if p.control_cycle_ms != here.control_cycle_ms {
            return mismatch(
                "control_cycle_ms",
                f64::from(p.control_cycle_ms),
                f64::from(here.control_cycle_ms),
            );
        }
        if h.step_ms > here.control_cycle_ms {
            return mismatch(
                "step_ms (at most the cycle)",
                f64::from(h.step_ms),
                f64::from(here.control_cycle_ms),
            );
        }
        for (what, planned, here) in [
            ("body_mass_kg", p.body_mass_kg, here.body_mass_kg),
            (
                "body_inertia_kg_m2",
                p.body_inertia_kg_m2,
                here.body_inertia_kg_m2,
            ),
            (
                "floor_length_x_m",
                p.floor_length_x_m,
                here.floor_length_x_m,
            ),
            ("floor_width_y_m", p.floor_width_y_m, here.floor_width_y_m),
            (
                "body_half_size_m",
                p.body_half_size_m,
                here.body_half_size_m,
            ),
        ] {
            if !same(planned, here) {
                return mismatch(what, planned, here);
            }
        }
        let refuse = |t_s: f64, what: String| {
            Err(ProfileError::RigMismatch(format!("at t = {t_s} s {what}")))
        };
        let m = here.body_half_size_m + rig.safety.edge_margin_m;
        let (lx, ly) = (here.floor_length_x_m, here.floor_width_y_m);
        for s in &self.samples {
            let [x, y] = s.position_m;
            if x < m || x > lx - m || y < m || y > ly - m {
                return refuse(
                    s.t_s,
                    format!(
                        "the desired position ({x:.3}, {y:.3}) m puts the body off the {lx} m x {ly} m floor \
                         (or within the {} m safety margin of an edge)",
                        rig.safety.edge_margin_m
                    ),
                );
            }
        }
        if let Some(reel) = &rig.reel {
            let l = &reel.limits;
            for s in &self.samples {
                if s.tension_n < l.tension_min_n || s.tension_n > l.tension_max_n {
                    return refuse(
                        s.t_s,
                        format!(
                            "the tension command {:.4} N is outside the reel's {} .. {} N",
                            s.tension_n, l.tension_min_n, l.tension_max_n
                        ),
                    );
                }
                if s.tether_rate_m_s.abs() > l.max_speed_m_s {
                    return refuse(
                        s.t_s,
                        format!(
                            "the tether rate {:.4} m/s is faster than the reel's {} m/s",
                            s.tether_rate_m_s, l.max_speed_m_s
                        ),
                    );
                }
                if s.tether_length_m > reel.tether_total_length_m {
                    return refuse(
                        s.t_s,
                        format!(
                            "the tether length {:.3} m is more than the reel holds ({} m)",
                            s.tether_length_m, reel.tether_total_length_m
                        ),
                    );
                }
            }
        }
        Ok(())
    }

    /// The step, s.
    pub fn step_s(&self) -> f64 {
        f64::from(self.header.step_ms) / 1000.0
    }

    /// Time of the last sample, s.
    pub fn end_s(&self) -> f64 {
        self.samples.last().map_or(0.0, |s| s.t_s)
    }

    /// The desired state at `t_s`, interpolated linearly between samples and held at the
    /// ends. Constant time, no allocation: the samples are on a fixed grid.
    pub fn sample_at(&self, t_s: f64) -> ProfileSample {
        let (Some(first), Some(last)) = (self.samples.first(), self.samples.last()) else {
            return ProfileSample::default();
        };
        if t_s.is_nan() || t_s <= first.t_s {
            return *first;
        }
        if t_s >= last.t_s {
            return *last;
        }
        let x = t_s / self.step_s();
        let i = (x.floor() as usize).min(self.samples.len() - 2);
        let (a, b) = (&self.samples[i], &self.samples[i + 1]);
        a.lerp(b, ((t_s - a.t_s) / (b.t_s - a.t_s)).clamp(0.0, 1.0))
    }
}

/// Read, parse and check the profile file at `path` for simulator `simulator_id` on `rig`.
/// This is what the on-board program calls before it can arm.
pub fn load_profile(path: &Path, simulator_id: u8, rig: &Rig) -> Result<Profile, ProfileError> {
    let text = std::fs::read_to_string(path).map_err(|source| ProfileError::Read {
        file: path.to_path_buf(),
        source,
    })?;
    let profile = parse_profile(&text)?;
    profile.check_for(simulator_id, rig)?;
    Ok(profile)
}
