//! `configs/autotune.toml`: the relay experiments' settings, checked against the rig.

use serde::Deserialize;
use std::path::{Path, PathBuf};
use testbed_config::{Gains, Rig};

/// The whole file.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct AutotuneConfig {
    /// The reel's tension-loop relay.
    pub reel: ReelRelayConfig,
    /// The attitude relay.
    pub attitude: AttitudeRelaySettings,
}

/// `[reel]`.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ReelRelayConfig {
    /// The bench scenario (relative to the file).
    pub bench_scenario: PathBuf,
    /// Tension the relay oscillates about, N.
    pub setpoint_n: f64,
    /// Relay step as tension at the drum, N (d = this x drum radius).
    pub relay_amplitude_n: f64,
    /// Hysteresis on the tension error, N.
    pub hysteresis_n: f64,
    /// The speed relay's step as tension at the drum, N.
    pub speed_relay_amplitude_n: f64,
    /// Hysteresis on the speed error, m/s.
    pub speed_hysteresis_m_s: f64,
    /// Largest allowed |tension - set-point|, N.
    pub max_excursion_n: f64,
    /// Time held with the given gains before the relay, s.
    pub settle_s: f64,
    /// Time the relay runs, s.
    pub relay_s: f64,
    /// Full periods averaged.
    pub periods: usize,
    /// Largest period and amplitude spread, %.
    pub max_spread_pct: f64,
    /// Largest kp / drum radius.
    pub loop_gain_limit: f64,
}

/// `[attitude]`.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct AttitudeRelaySettings {
    /// The single-simulator scenario (relative to the file).
    pub scenario: PathBuf,
    /// Relay amplitude, N m.
    pub relay_amplitude_nm: f64,
    /// Hysteresis on the heading error, rad.
    pub hysteresis_rad: f64,
    /// Largest allowed |heading error|, deg.
    pub max_excursion_deg: f64,
    /// The largest heading step the proposed gains must take, deg.
    pub design_step_deg: f64,
    /// Attitude time held before the relay, s.
    pub settle_s: f64,
    /// Time the relay runs, s.
    pub relay_s: f64,
    /// Full periods averaged.
    pub periods: usize,
    /// Largest period and amplitude spread, %.
    pub max_spread_pct: f64,
}

/// Why the file was refused.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum AutotuneConfigError {
    /// It could not be read.
    #[error("reading {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// It does not parse.
    #[error("parsing {path}: {reason}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// A number is out of its range.
    #[error("{path}: {problems}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// Every problem, `; `-separated.
        problems: String,
    },
}

impl AutotuneConfig {
    /// Read and parse `path`; the scenario paths come back absolute (joined to its folder).
    pub fn load(path: &Path) -> Result<Self, AutotuneConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| AutotuneConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let mut cfg: AutotuneConfig =
            toml::from_str(&text).map_err(|e| AutotuneConfigError::Parse {
                path: path.to_path_buf(),
                reason: e.to_string(),
            })?;
        let dir = path.parent().unwrap_or(Path::new("."));
        cfg.reel.bench_scenario = dir.join(&cfg.reel.bench_scenario);
        cfg.attitude.scenario = dir.join(&cfg.attitude.scenario);
        let problems = cfg.problems(None, None);
        if !problems.is_empty() {
            return Err(AutotuneConfigError::Invalid {
                path: path.to_path_buf(),
                problems: problems.join("; "),
            });
        }
        Ok(cfg)
    }

    /// Check against a rig and gains (the relay's torque, the excursion band against the
    /// reel's limits).
    pub fn check_against(
        &self,
        path: &Path,
        rig: &Rig,
        gains: &Gains,
    ) -> Result<(), AutotuneConfigError> {
        let problems = self.problems(Some(rig), Some(gains));
        if problems.is_empty() {
            Ok(())
        } else {
            Err(AutotuneConfigError::Invalid {
                path: path.to_path_buf(),
                problems: problems.join("; "),
            })
        }
    }

    fn problems(&self, rig: Option<&Rig>, gains: Option<&Gains>) -> Vec<String> {
        let mut p = Vec::new();
        let mut positive = |name: &str, v: f64| {
            if !(v.is_finite() && v > 0.0) {
                p.push(format!("{name} must be positive, is {v}"));
            }
        };
        let r = &self.reel;
        positive("reel.setpoint_n", r.setpoint_n);
        positive("reel.relay_amplitude_n", r.relay_amplitude_n);
        positive("reel.speed_relay_amplitude_n", r.speed_relay_amplitude_n);
        positive("reel.max_excursion_n", r.max_excursion_n);
        positive("reel.relay_s", r.relay_s);
        positive("reel.max_spread_pct", r.max_spread_pct);
        positive("reel.loop_gain_limit", r.loop_gain_limit);
        let a = &self.attitude;
        positive("attitude.relay_amplitude_nm", a.relay_amplitude_nm);
        positive("attitude.max_excursion_deg", a.max_excursion_deg);
        positive("attitude.design_step_deg", a.design_step_deg);
        positive("attitude.relay_s", a.relay_s);
        positive("attitude.max_spread_pct", a.max_spread_pct);
        for (name, v) in [
            ("reel.hysteresis_n", r.hysteresis_n),
            ("reel.speed_hysteresis_m_s", r.speed_hysteresis_m_s),
            ("reel.settle_s", r.settle_s),
            ("attitude.hysteresis_rad", a.hysteresis_rad),
            ("attitude.settle_s", a.settle_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                p.push(format!("{name} must be zero or positive, is {v}"));
            }
        }
        if r.periods < 2 || a.periods < 2 {
            p.push("periods must be at least 2".to_string());
        }
        if r.loop_gain_limit >= 1.0 {
            p.push(format!(
                "reel.loop_gain_limit {} must stay below 1",
                r.loop_gain_limit
            ));
        }
        if r.hysteresis_n >= r.max_excursion_n {
            p.push("reel.hysteresis_n must be below reel.max_excursion_n".to_string());
        }
        if a.hysteresis_rad >= a.max_excursion_deg.to_radians() {
            p.push("attitude.hysteresis_rad must be below attitude.max_excursion_deg".to_string());
        }
        if a.max_excursion_deg > 45.0 {
            p.push(format!(
                "attitude.max_excursion_deg {} above 45 deg",
                a.max_excursion_deg
            ));
        }
        if let Some(reel) = rig.and_then(|rig| rig.reel.as_ref()) {
            let lim = &reel.limits;
            let (lo, hi) = (
                r.setpoint_n - r.max_excursion_n,
                r.setpoint_n + r.max_excursion_n,
            );
            let floor = lim
                .tension_min_n
                .max(lim.slack_tension_n + lim.recovery_margin_n);
            let ceiling = lim
                .tension_max_n
                .min(lim.over_tension_n - lim.recovery_margin_n);
            if lo < floor || hi > ceiling {
                p.push(format!(
                    "reel band {lo:.3} .. {hi:.3} N (setpoint_n +- max_excursion_n) leaves \
                     the reel's {floor:.3} .. {ceiling:.3} N"
                ));
            }
            let max_torque = reel.motor_b.max_current_a * reel.motor_b.torque_constant_nm_per_a;
            let d = r.relay_amplitude_n.max(r.speed_relay_amplitude_n) * reel.drum_radius_m;
            if d > 0.5 * max_torque {
                p.push(format!(
                    "reel relay amplitude {d:.4} N m above half motor B's {max_torque:.4} N m"
                ));
            }
        }
        if let (Some(reel), Some(rg)) = (
            rig.and_then(|rig| rig.reel.as_ref()),
            gains.and_then(|g| g.reel.as_ref()),
        ) {
            // The speed governor keeps motor B within speed.kp x (max speed -+ the rate) of
            // the load: a relay beyond half of that would be clipped.
            let governor = rg.speed.kp_nm_s_per_m * reel.limits.max_speed_m_s;
            let d = r.relay_amplitude_n * reel.drum_radius_m;
            if d > 0.5 * governor {
                p.push(format!(
                    "reel relay amplitude {d:.5} N m above half the speed governor's {governor:.5} \
                     N m (speed.kp_nm_s_per_m x limits.max_speed_m_s): lower \
                     reel.relay_amplitude_n to at most {:.3} N",
                    0.5 * governor / reel.drum_radius_m
                ));
            }
        }
        if let Some(g) = gains {
            if a.relay_amplitude_nm >= g.attitude.max_torque_nm {
                p.push(format!(
                    "attitude.relay_amplitude_nm {} not below attitude.max_torque_nm {}",
                    a.relay_amplitude_nm, g.attitude.max_torque_nm
                ));
            }
        }
        p
    }
}
