//! The named parameters of the running flight software: every gain and limit an operator may
//! tune live, each with the MAVLink parameter id it is served under (at most 16 characters),
//! the file and key it is saved to, its unit and the range a set must fall in.
//!
//! The table is the one place that knows these names: the on-board program serves it over
//! the parameter protocol, `groundctl gains` reads files with it, and `docs/parameters.md`
//! is checked against it by a test.

use crate::gains::Gains;
use crate::rig::Rig;

/// MAVLink's limit on a parameter id.
pub const MAX_NAME_LEN: usize = 16;

/// The file a parameter is saved to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ParamFile {
    /// The gains file (`configs/gains.toml`, or the on-board PC's installed one).
    Gains,
    /// The rig file (`configs/rig.toml`).
    Rig,
}

impl ParamFile {
    /// "gains" or "rig".
    pub fn name(self) -> &'static str {
        match self {
            ParamFile::Gains => "gains",
            ParamFile::Rig => "rig",
        }
    }
}

/// How a value is held in its file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ParamKind {
    /// A TOML float.
    Float,
    /// A TOML integer (a set must be a whole number).
    Integer,
}

/// The loop or part a parameter belongs to: its name's prefix.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ParamGroup {
    /// `POS_`: the position controller.
    Position,
    /// `ATT_`: the attitude controller.
    Attitude,
    /// `FRM_`: the formation laws, Eq. 37 and 38.
    Formation,
    /// `TET_`: the tether outer loop, Eq. 39.
    Tether,
    /// `REEL_`: the reel driver's tension, inner and speed loops.
    Reel,
    /// `THR_`: the thruster mapping.
    Thrusters,
    /// `SAFE_`: the safety monitor's thresholds.
    Safety,
}

/// Where a parameter's value lives in the loaded files.
#[derive(Debug)]
pub enum Place<'a> {
    /// A float field.
    Float(&'a mut f64),
    /// An integer field.
    Integer(&'a mut u32),
}

impl Place<'_> {
    /// The value as a float.
    pub fn get(&self) -> f64 {
        match self {
            Place::Float(v) => **v,
            Place::Integer(v) => f64::from(**v),
        }
    }

    fn set(&mut self, value: f64) {
        match self {
            Place::Float(v) => **v = value,
            // Range-checked and whole before it gets here.
            Place::Integer(v) => **v = value as u32,
        }
    }
}

/// One parameter.
#[derive(Clone, Copy)]
pub struct ParamSpec {
    /// Its MAVLink id, at most [`MAX_NAME_LEN`] characters.
    pub name: &'static str,
    /// The file it is saved to.
    pub file: ParamFile,
    /// Its key in that file, as `section.field` or `thrusters[i].field`.
    pub key: &'static str,
    /// Its unit.
    pub unit: &'static str,
    /// The smallest value a set may give.
    pub min: f64,
    /// The largest value a set may give.
    pub max: f64,
    /// Float or integer.
    pub kind: ParamKind,
    /// Its loop.
    pub group: ParamGroup,
    /// What it does, in a few words.
    pub about: &'static str,
    place: for<'a> fn(&'a mut Gains, &'a mut Rig) -> Option<Place<'a>>,
}

impl core::fmt::Debug for ParamSpec {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("ParamSpec")
            .field("name", &self.name)
            .field("key", &self.key)
            .finish_non_exhaustive()
    }
}

/// Why a set was refused.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum ParamRefusal {
    /// No parameter has that name.
    #[error("no parameter of that name")]
    Unknown,
    /// The value is not a finite number.
    #[error("not a finite number")]
    NotFinite,
    /// Below the parameter's range.
    #[error("{value} < min {min}")]
    BelowMin {
        /// The value asked for.
        value: f64,
        /// The smallest allowed.
        min: f64,
    },
    /// Above the parameter's range.
    #[error("{value} > max {max}")]
    AboveMax {
        /// The value asked for.
        value: f64,
        /// The largest allowed.
        max: f64,
    },
    /// An integer parameter was given a fraction.
    #[error("{0} is not a whole number")]
    NotWhole(f64),
    /// The loaded files have no such section (a simulator without a reel or formation).
    #[error("this simulator's files have no such section")]
    Absent,
    /// The value is in range but breaks a rule that ties it to another value.
    #[error("breaks {0}")]
    Inconsistent(&'static str),
}

impl ParamRefusal {
    /// Its reason in a few fixed words (for a control loop that must not format).
    pub fn describe(&self) -> &'static str {
        match self {
            ParamRefusal::Unknown => "no parameter of that name",
            ParamRefusal::NotFinite => "not a finite number",
            ParamRefusal::BelowMin { .. } => "below its minimum",
            ParamRefusal::AboveMax { .. } => "above its maximum",
            ParamRefusal::NotWhole(_) => "not a whole number",
            ParamRefusal::Absent => "no such section on this simulator",
            ParamRefusal::Inconsistent(rule) => rule,
        }
    }

    /// A stable code for the wire (the STATUSTEXT and the log carry the text as well).
    pub fn code(&self) -> u16 {
        match self {
            ParamRefusal::Unknown => 1,
            ParamRefusal::NotFinite => 2,
            ParamRefusal::BelowMin { .. } => 3,
            ParamRefusal::AboveMax { .. } => 4,
            ParamRefusal::NotWhole(_) => 5,
            ParamRefusal::Absent => 6,
            ParamRefusal::Inconsistent(_) => 7,
        }
    }
}

impl ParamSpec {
    /// The value in these files, if they have its section.
    pub fn get(&self, gains: &mut Gains, rig: &mut Rig) -> Option<f64> {
        (self.place)(gains, rig).map(|p| p.get())
    }

    /// Check a value against the range and kind alone.
    pub fn check_range(&self, value: f64) -> Result<(), ParamRefusal> {
        if !value.is_finite() {
            return Err(ParamRefusal::NotFinite);
        }
        if value < self.min {
            return Err(ParamRefusal::BelowMin {
                value,
                min: self.min,
            });
        }
        if value > self.max {
            return Err(ParamRefusal::AboveMax {
                value,
                max: self.max,
            });
        }
        if self.kind == ParamKind::Integer && value.fract() != 0.0 {
            return Err(ParamRefusal::NotWhole(value));
        }
        Ok(())
    }

    /// Set a value in these files, range-checked; returns the old value. The files' rules
    /// that tie values together are checked by [`check_consistency`]. Nothing allocates.
    pub fn set(&self, gains: &mut Gains, rig: &mut Rig, value: f64) -> Result<f64, ParamRefusal> {
        self.check_range(value)?;
        let mut place = (self.place)(gains, rig).ok_or(ParamRefusal::Absent)?;
        let old = place.get();
        place.set(value);
        Ok(old)
    }
}

/// The rules between values that a single set can break, checked without allocating.
pub fn check_consistency(gains: &Gains, rig: &Rig) -> Result<(), ParamRefusal> {
    let s = &rig.safety;
    if s.tension_low_n >= s.tension_high_n {
        return Err(ParamRefusal::Inconsistent(
            "safety.tension_low_n < safety.tension_high_n",
        ));
    }
    if s.late_cycle_ms >= f64::from(rig.timing.control_cycle_ms) {
        return Err(ParamRefusal::Inconsistent(
            "safety.late_cycle_ms < timing.control_cycle_ms",
        ));
    }
    if rig.valves.min_on_time_ms >= rig.timing.control_cycle_ms {
        return Err(ParamRefusal::Inconsistent(
            "valves.min_on_time_ms < timing.control_cycle_ms",
        ));
    }
    if gains.position.integral_limit_n > gains.position.max_force_n {
        return Err(ParamRefusal::Inconsistent(
            "position.integral_limit_n <= position.max_force_n",
        ));
    }
    if gains.attitude.integral_limit_nm > gains.attitude.max_torque_nm {
        return Err(ParamRefusal::Inconsistent(
            "attitude.integral_limit_nm <= attitude.max_torque_nm",
        ));
    }
    Ok(())
}

/// The parameter of this name.
pub fn find(name: &str) -> Option<(usize, &'static ParamSpec)> {
    PARAMS.iter().enumerate().find(|(_, p)| p.name == name)
}

macro_rules! float {
    ($name:literal, $file:ident, $group:ident, $key:literal, $unit:literal, $min:expr, $max:expr, $about:literal, |$g:ident, $r:ident| $place:expr) => {
        ParamSpec {
            name: $name,
            file: ParamFile::$file,
            key: $key,
            unit: $unit,
            min: $min,
            max: $max,
            kind: ParamKind::Float,
            group: ParamGroup::$group,
            about: $about,
            #[allow(unused_variables)]
            place: |$g, $r| Some(Place::Float($place)),
        }
    };
}

macro_rules! integer {
    ($name:literal, $file:ident, $group:ident, $key:literal, $unit:literal, $min:expr, $max:expr, $about:literal, |$g:ident, $r:ident| $place:expr) => {
        ParamSpec {
            name: $name,
            file: ParamFile::$file,
            key: $key,
            unit: $unit,
            min: $min,
            max: $max,
            kind: ParamKind::Integer,
            group: ParamGroup::$group,
            about: $about,
            #[allow(unused_variables)]
            place: |$g, $r| Some(Place::Integer($place)),
        }
    };
}

/// A field of an optional gains section: the section's absence is `None`.
macro_rules! optional {
    ($name:literal, $group:ident, $key:literal, $unit:literal, $min:expr, $max:expr, $about:literal, |$g:ident| $section:ident . $($path:ident).+) => {
        ParamSpec {
            name: $name,
            file: ParamFile::Gains,
            key: $key,
            unit: $unit,
            min: $min,
            max: $max,
            kind: ParamKind::Float,
            group: ParamGroup::$group,
            about: $about,
            place: |$g, _| $g.$section.as_mut().map(|s| Place::Float(&mut s.$($path).+)),
        }
    };
}

macro_rules! thrust {
    ($name:literal, $key:literal, $i:literal) => {
        ParamSpec {
            name: $name,
            file: ParamFile::Rig,
            key: $key,
            unit: "N",
            min: 0.5,
            max: 5.0,
            kind: ParamKind::Float,
            group: ParamGroup::Thrusters,
            about: "this thruster's thrust, as the allocation believes it",
            place: |_, r| {
                r.thrusters
                    .get_mut($i)
                    .map(|t| Place::Float(&mut t.thrust_n))
            },
        }
    };
}

/// Every parameter, in the order they are served (their MAVLink index).
pub static PARAMS: &[ParamSpec] = &[
    // Position (position cycles).
    float!(
        "POS_KP",
        Gains,
        Position,
        "position.kp_n_per_m",
        "N/m",
        0.0,
        200.0,
        "proportional gain",
        |g, r| &mut g.position.kp_n_per_m
    ),
    float!(
        "POS_KI",
        Gains,
        Position,
        "position.ki_n_per_m_s",
        "N/(m s)",
        0.0,
        50.0,
        "integral gain",
        |g, r| &mut g.position.ki_n_per_m_s
    ),
    float!(
        "POS_KD",
        Gains,
        Position,
        "position.kd_n_s_per_m",
        "N s/m",
        0.0,
        500.0,
        "derivative gain",
        |g, r| &mut g.position.kd_n_s_per_m
    ),
    float!(
        "POS_I_LIM",
        Gains,
        Position,
        "position.integral_limit_n",
        "N",
        0.0,
        4.44,
        "integral term limit",
        |g, r| &mut g.position.integral_limit_n
    ),
    float!(
        "POS_MAX_F",
        Gains,
        Position,
        "position.max_force_n",
        "N",
        0.1,
        4.44,
        "force demand limit per axis (two thrusters give 4.44 N)",
        |g, r| &mut g.position.max_force_n
    ),
    float!(
        "POS_I_ZONE",
        Gains,
        Position,
        "position.integral_zone_m",
        "m",
        0.001,
        1.0,
        "error beyond which the integral is frozen",
        |g, r| &mut g.position.integral_zone_m
    ),
    // Attitude (attitude cycles).
    float!(
        "ATT_KP",
        Gains,
        Attitude,
        "attitude.kp_nm_per_rad",
        "N m/rad",
        0.0,
        100.0,
        "proportional gain",
        |g, r| &mut g.attitude.kp_nm_per_rad
    ),
    float!(
        "ATT_KI",
        Gains,
        Attitude,
        "attitude.ki_nm_per_rad_s",
        "N m/(rad s)",
        0.0,
        20.0,
        "integral gain",
        |g, r| &mut g.attitude.ki_nm_per_rad_s
    ),
    float!(
        "ATT_KD",
        Gains,
        Attitude,
        "attitude.kd_nm_s_per_rad",
        "N m s/rad",
        0.0,
        100.0,
        "derivative gain",
        |g, r| &mut g.attitude.kd_nm_s_per_rad
    ),
    float!(
        "ATT_I_LIM",
        Gains,
        Attitude,
        "attitude.integral_limit_nm",
        "N m",
        0.0,
        0.888,
        "integral term limit",
        |g, r| &mut g.attitude.integral_limit_nm
    ),
    float!(
        "ATT_MAX_TQ",
        Gains,
        Attitude,
        "attitude.max_torque_nm",
        "N m",
        0.01,
        0.888,
        "torque demand limit (two thrusters give 0.888 N m)",
        |g, r| &mut g.attitude.max_torque_nm
    ),
    float!(
        "ATT_I_ZONE",
        Gains,
        Attitude,
        "attitude.integral_zone_rad",
        "rad",
        0.001,
        1.0,
        "error beyond which the integral is frozen",
        |g, r| &mut g.attitude.integral_zone_rad
    ),
    // Formation (Eq. 37 and 38).
    optional!(
        "FRM_K_TH",
        Formation,
        "formation.k_theta_n_per_rad",
        "N/rad",
        0.0,
        200.0,
        "Eq. 37 K_theta",
        |g| formation.k_theta_n_per_rad
    ),
    optional!(
        "FRM_K_THD",
        Formation,
        "formation.k_theta_rate_n_s_per_rad",
        "N s/rad",
        0.0,
        500.0,
        "Eq. 37 K_theta'",
        |g| formation.k_theta_rate_n_s_per_rad
    ),
    optional!(
        "FRM_K_E",
        Formation,
        "formation.k_e_nm_per_rad",
        "N m/rad",
        0.0,
        100.0,
        "Eq. 38 K_e",
        |g| formation.k_e_nm_per_rad
    ),
    optional!(
        "FRM_K_W",
        Formation,
        "formation.k_w_nm_s_per_rad",
        "N m s/rad",
        0.0,
        100.0,
        "Eq. 38 K_w",
        |g| formation.k_w_nm_s_per_rad
    ),
    optional!(
        "FRM_MAX_F",
        Formation,
        "formation.max_tangential_force_n",
        "N",
        0.1,
        4.44,
        "largest tangential force demand",
        |g| formation.max_tangential_force_n
    ),
    optional!(
        "FRM_MAX_TQ",
        Formation,
        "formation.max_torque_nm",
        "N m",
        0.01,
        0.888,
        "largest torque demand",
        |g| formation.max_torque_nm
    ),
    // Tether outer loop (Eq. 39).
    optional!(
        "TET_KL",
        Tether,
        "reel.outer.k_l_n_per_m",
        "N/m",
        0.0,
        200.0,
        "Eq. 39 K_L",
        |g| reel.outer.k_l_n_per_m
    ),
    optional!(
        "TET_KL_RATE",
        Tether,
        "reel.outer.k_l_rate_n_s_per_m",
        "N s/m",
        0.0,
        200.0,
        "Eq. 39 K_L'",
        |g| reel.outer.k_l_rate_n_s_per_m
    ),
    optional!(
        "TET_RATE_LIM",
        Tether,
        "reel.outer.rate_limit_n_per_s",
        "N/s",
        0.1,
        50.0,
        "the tension command's slew limit",
        |g| reel.outer.rate_limit_n_per_s
    ),
    // Reel driver loops (run by the reel's own 10 ms loop).
    optional!(
        "REEL_T_KP",
        Reel,
        "reel.tension.kp_nm_per_n",
        "N m/N",
        0.0,
        0.03,
        "tension PID proportional gain",
        |g| reel.tension.kp_nm_per_n
    ),
    optional!(
        "REEL_T_KI",
        Reel,
        "reel.tension.ki_nm_per_n_s",
        "N m/(N s)",
        0.0,
        1.0,
        "tension PID integral gain",
        |g| reel.tension.ki_nm_per_n_s
    ),
    optional!(
        "REEL_T_KD",
        Reel,
        "reel.tension.kd_nm_s_per_n",
        "N m s/N",
        0.0,
        0.01,
        "tension PID derivative gain (on the measurement)",
        |g| reel.tension.kd_nm_s_per_n
    ),
    optional!(
        "REEL_T_DFILT",
        Reel,
        "reel.tension.derivative_filter_s",
        "s",
        0.001,
        0.5,
        "tension derivative filter",
        |g| reel.tension.derivative_filter_s
    ),
    optional!(
        "REEL_T_DAMP",
        Reel,
        "reel.tension.drum_damping_nm_s_per_m",
        "N m s/m",
        0.0,
        0.5,
        "drum damping on its measured rate",
        |g| reel.tension.drum_damping_nm_s_per_m
    ),
    optional!(
        "REEL_I_KP",
        Reel,
        "reel.inner.kp_nm_per_n",
        "N m/N",
        0.0,
        0.2,
        "inner (motor A) tension proportional gain",
        |g| reel.inner.kp_nm_per_n
    ),
    optional!(
        "REEL_I_KI",
        Reel,
        "reel.inner.ki_nm_per_n_s",
        "N m/(N s)",
        0.0,
        2.0,
        "inner (motor A) tension integral gain",
        |g| reel.inner.ki_nm_per_n_s
    ),
    optional!(
        "REEL_S_KP",
        Reel,
        "reel.speed.kp_nm_s_per_m",
        "N m s/m",
        0.0,
        1.0,
        "speed loop proportional gain",
        |g| reel.speed.kp_nm_s_per_m
    ),
    optional!(
        "REEL_S_KI",
        Reel,
        "reel.speed.ki_nm_per_m",
        "N m/m",
        0.0,
        5.0,
        "speed loop integral gain",
        |g| reel.speed.ki_nm_per_m
    ),
    // Thruster mapping.
    integer!(
        "THR_MIN_ON_MS",
        Rig,
        Thrusters,
        "valves.min_on_time_ms",
        "ms",
        0.0,
        30.0,
        "shortest valve pulse",
        |g, r| &mut r.valves.min_on_time_ms
    ),
    thrust!("THR_T1_N", "thrusters[0].thrust_n", 0),
    thrust!("THR_T2_N", "thrusters[1].thrust_n", 1),
    thrust!("THR_T3_N", "thrusters[2].thrust_n", 2),
    thrust!("THR_T4_N", "thrusters[3].thrust_n", 3),
    thrust!("THR_T5_N", "thrusters[4].thrust_n", 4),
    thrust!("THR_T6_N", "thrusters[5].thrust_n", 5),
    thrust!("THR_T7_N", "thrusters[6].thrust_n", 6),
    thrust!("THR_T8_N", "thrusters[7].thrust_n", 7),
    // Safety thresholds.
    float!(
        "SAFE_FIX_TO_MS",
        Rig,
        Safety,
        "safety.fix_timeout_ms",
        "ms",
        60.0,
        2000.0,
        "oldest camera fix flown on",
        |g, r| &mut r.safety.fix_timeout_ms
    ),
    float!(
        "SAFE_GYRO_TO_MS",
        Rig,
        Safety,
        "safety.gyro_timeout_ms",
        "ms",
        20.0,
        1000.0,
        "oldest gyro sample flown on",
        |g, r| &mut r.safety.gyro_timeout_ms
    ),
    float!(
        "SAFE_EDGE_M",
        Rig,
        Safety,
        "safety.edge_margin_m",
        "m",
        0.0,
        0.5,
        "keep-out band beyond the body's half size",
        |g, r| &mut r.safety.edge_margin_m
    ),
    float!(
        "SAFE_BRK_FRAC",
        Rig,
        Safety,
        "safety.braking_authority_fraction",
        "1",
        0.1,
        1.0,
        "share of the force limit braking plans with",
        |g, r| &mut r.safety.braking_authority_fraction
    ),
    float!(
        "SAFE_BRK_MRG_M",
        Rig,
        Safety,
        "safety.braking_margin_m",
        "m",
        0.0,
        0.5,
        "kept between the stopping point and the keep-out line",
        |g, r| &mut r.safety.braking_margin_m
    ),
    integer!(
        "SAFE_OVR_STREAK",
        Rig,
        Safety,
        "safety.overrun_streak",
        "cycles",
        1.0,
        50.0,
        "overrun cycles in a row that trip SafeHold",
        |g, r| &mut r.safety.overrun_streak
    ),
    float!(
        "SAFE_LATE_MS",
        Rig,
        Safety,
        "safety.late_cycle_ms",
        "ms",
        1.0,
        59.0,
        "a wake-up this late counts as an overrun",
        |g, r| &mut r.safety.late_cycle_ms
    ),
    float!(
        "SAFE_GND_TO_MS",
        Rig,
        Safety,
        "safety.ground_heartbeat_timeout_ms",
        "ms",
        500.0,
        30000.0,
        "running without a ground heartbeat this long trips SafeHold",
        |g, r| &mut r.safety.ground_heartbeat_timeout_ms
    ),
    float!(
        "SAFE_AIR_RES",
        Rig,
        Safety,
        "safety.air_reserve_fraction",
        "1",
        0.0,
        0.5,
        "air left below this trips SafeHold",
        |g, r| &mut r.safety.air_reserve_fraction
    ),
    float!(
        "SAFE_TENS_LO_N",
        Rig,
        Safety,
        "safety.tension_low_n",
        "N",
        0.0,
        2.0,
        "outer tension below this (for the grace) trips SafeHold",
        |g, r| &mut r.safety.tension_low_n
    ),
    float!(
        "SAFE_TENS_HI_N",
        Rig,
        Safety,
        "safety.tension_high_n",
        "N",
        0.5,
        10.0,
        "outer tension above this (for the grace) trips SafeHold",
        |g, r| &mut r.safety.tension_high_n
    ),
    float!(
        "SAFE_TENS_GR_MS",
        Rig,
        Safety,
        "safety.tension_grace_ms",
        "ms",
        0.0,
        10000.0,
        "how long the tension may stay outside its limits",
        |g, r| &mut r.safety.tension_grace_ms
    ),
    float!(
        "SAFE_PEER_TO_MS",
        Rig,
        Safety,
        "safety.peer_timeout_ms",
        "ms",
        500.0,
        30000.0,
        "a peer silent this long trips SafeHold",
        |g, r| &mut r.safety.peer_timeout_ms
    ),
];

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashSet;
    use std::path::Path;

    fn shipped() -> (Gains, Rig) {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR"));
        let (gains, _) = crate::load_gains(&dir.join("gains.toml")).expect("shipped gains");
        let (rig, _) = crate::load_rig(&dir.join("rig.toml")).expect("shipped rig");
        (gains, rig)
    }

    #[test]
    fn names_are_unique_short_and_prefixed_by_their_group() {
        let mut seen = HashSet::new();
        for p in PARAMS {
            assert!(p.name.len() <= MAX_NAME_LEN, "{} is too long", p.name);
            assert!(p.name.is_ascii(), "{}", p.name);
            assert!(seen.insert(p.name), "{} twice", p.name);
            let prefix = match p.group {
                ParamGroup::Position => "POS_",
                ParamGroup::Attitude => "ATT_",
                ParamGroup::Formation => "FRM_",
                ParamGroup::Tether => "TET_",
                ParamGroup::Reel => "REEL_",
                ParamGroup::Thrusters => "THR_",
                ParamGroup::Safety => "SAFE_",
            };
            assert!(p.name.starts_with(prefix), "{}", p.name);
            assert!(p.min <= p.max, "{}", p.name);
        }
    }

    #[test]
    fn every_shipped_value_is_inside_its_range() {
        let (mut gains, mut rig) = shipped();
        for p in PARAMS {
            let value = p
                .get(&mut gains, &mut rig)
                .expect("the shipped files have every section");
            assert!(
                p.check_range(value).is_ok(),
                "{} = {value} is outside its range",
                p.name
            );
        }
        assert!(check_consistency(&gains, &rig).is_ok());
    }

    #[test]
    fn a_set_reaches_its_key_and_returns_the_old_value() {
        let (mut gains, mut rig) = shipped();
        let (_, kp) = find("ATT_KP").expect("ATT_KP");
        assert_eq!(kp.set(&mut gains, &mut rig, 20.0), Ok(10.0));
        assert_eq!(gains.attitude.kp_nm_per_rad, 20.0);
        let (_, t3) = find("THR_T3_N").expect("THR_T3_N");
        t3.set(&mut gains, &mut rig, 2.0).expect("in range");
        assert_eq!(rig.thrusters[2].thrust_n, 2.0);
        let (_, kp) = find("REEL_T_KP").expect("REEL_T_KP");
        kp.set(&mut gains, &mut rig, 0.01).expect("in range");
        assert_eq!(
            gains.reel.as_ref().map(|r| r.tension.kp_nm_per_n),
            Some(0.01)
        );
    }

    #[test]
    fn out_of_range_fractions_and_absent_sections_are_refused() {
        let (mut gains, mut rig) = shipped();
        let (_, kp) = find("POS_KP").expect("POS_KP");
        assert!(matches!(
            kp.set(&mut gains, &mut rig, 1e6),
            Err(ParamRefusal::AboveMax { .. })
        ));
        assert!(matches!(
            kp.set(&mut gains, &mut rig, -1.0),
            Err(ParamRefusal::BelowMin { .. })
        ));
        assert_eq!(
            kp.set(&mut gains, &mut rig, f64::NAN),
            Err(ParamRefusal::NotFinite)
        );
        assert_eq!(
            gains.position.kp_n_per_m, 30.0,
            "a refused set changes nothing"
        );
        let (_, streak) = find("SAFE_OVR_STREAK").expect("SAFE_OVR_STREAK");
        assert_eq!(
            streak.set(&mut gains, &mut rig, 2.5),
            Err(ParamRefusal::NotWhole(2.5))
        );
        gains.reel = None;
        let (_, reel) = find("REEL_T_KI").expect("REEL_T_KI");
        assert_eq!(
            reel.set(&mut gains, &mut rig, 0.1),
            Err(ParamRefusal::Absent)
        );
        let (_, lo) = find("SAFE_TENS_LO_N").expect("SAFE_TENS_LO_N");
        lo.set(&mut gains, &mut rig, 1.9).expect("in range");
        rig.safety.tension_high_n = 1.0;
        assert!(matches!(
            check_consistency(&gains, &rig),
            Err(ParamRefusal::Inconsistent(_))
        ));
    }
}
