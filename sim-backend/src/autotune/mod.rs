//! Relay (Astrom-Hagglund) auto-tuning of the reel's tension loop and the attitude loop, in
//! lockstep on the simulated rig (docs/tuning.md "Relay auto-tuning").
//!
//! - Reel: the twin on the bench spring, the real tension loop of reel-driver with its relay
//!   mode ([`reel_driver::relay`]): motor B's torque is the loop's feed-forward +- d by the
//!   sign of the tension error. The rule's kp is then held to `loop_gain_limit x drum
//!   radius` (the stiff-line bound), ki scaled with it (Ti kept); the tension derivative
//!   stays off (its gain grows with the line's stiffness) and the rule's derivative goes to
//!   the drum damping instead, through the bench spring: `kd dT/dt = kd k_spring (-rate)`.
//! - Attitude: the flight software's own attitude cycles ([`firmware_host::experiment`]):
//!   the relay on the heading around the closed rate loop (the gains' kd kept in the loop),
//!   through allocation, PWM, the valves and the alternate cycles. The proposed kd is the
//!   damping the relay ran with plus the rule's derivative.
//!
//! [`run_autotune`] is the `sim-backend autotune` command: it writes `autotune.json`, a
//! proposed gains file (the input with only the tuned keys changed, comments and layout
//! kept) and PNG plots of the oscillation.

pub mod config;

use crate::noise::{NoiseStream, StreamKind};
use crate::reel::bench::{BenchTransport, ReelFigures, run_bench};
use crate::reel::load::SpringAnchor;
use crate::reel::lockstep::LockstepReel;
use crate::reel::twin::ReelTwin;
use crate::runner::RunError;
use crate::runner::relay::{HeadingFlight, fly_heading};
use config::{AutotuneConfig, AutotuneConfigError};
use firmware_host::experiment::{AttitudeRelay, AttitudeRelayConfig, RelayPhase};
use plot_kit::plotters::style::{BLACK, BLUE, RED};
use plot_kit::{Chart, Figure, LegendPosition, Line};
use reel_driver::relay::{RelayLoop, RelayStatus, TensionRelay};
use rig_api::{Reel, ReelMode, ReelSetpoint};
use serde::Serialize;
use std::path::{Path, PathBuf};
use testbed_config::{Gains, LoadedScenario, ScenarioSimulator};
use tuning::relay::{Identified, RelayError, RelaySpec, identify};
use tuning::rules::{PidGains, Rule, RuleError};
use tuning::step::{StepFigures, step_figures};

/// Which loop to tune.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum TunedLoop {
    /// The reel's outer tension loop.
    Reel,
    /// The attitude loop.
    Attitude,
}

/// Why auto-tuning did not propose gains.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum AutotuneError {
    /// The experiments' settings were refused.
    #[error(transparent)]
    Config(#[from] AutotuneConfigError),
    /// A scenario, rig or gains file was refused.
    #[error(transparent)]
    Load(#[from] testbed_config::ConfigError),
    /// Something the experiment needs is missing.
    #[error("{0}")]
    Missing(&'static str),
    /// The loop left its allowed excursion: the experiment was aborted into the safe state.
    #[error("relay experiment aborted: {0}")]
    Aborted(String),
    /// The record gave no ultimate point.
    #[error(transparent)]
    Identify(#[from] RelayError),
    /// The rule could not be applied.
    #[error(transparent)]
    Rule(#[from] RuleError),
    /// A lockstep flight failed.
    #[error(transparent)]
    Run(#[from] RunError),
    /// The reel bench failed.
    #[error("reel bench: {0}")]
    Bench(String),
    /// An output could not be written.
    #[error("writing {path}: {reason}")]
    Output {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// The gains file could not be edited.
    #[error("gains file {path}: {reason}")]
    GainsFile {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

/// The gains a tuning proposes, in the gains file's keys.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(untagged)]
pub enum Proposal {
    /// `[reel.tension]` and `[reel.speed]`.
    Reel {
        /// speed.kp_nm_s_per_m.
        speed_kp_nm_s_per_m: f64,
        /// speed.ki_nm_per_m.
        speed_ki_nm_per_m: f64,
        /// kp_nm_per_n.
        kp_nm_per_n: f64,
        /// ki_nm_per_n_s.
        ki_nm_per_n_s: f64,
        /// kd_nm_s_per_n.
        kd_nm_s_per_n: f64,
        /// drum_damping_nm_s_per_m.
        drum_damping_nm_s_per_m: f64,
    },
    /// `[attitude]`.
    Attitude {
        /// kp_nm_per_rad.
        kp_nm_per_rad: f64,
        /// ki_nm_per_rad_s.
        ki_nm_per_rad_s: f64,
        /// kd_nm_s_per_rad.
        kd_nm_s_per_rad: f64,
    },
}

impl Proposal {
    /// `gains` with the proposal applied.
    pub fn apply(&self, gains: &Gains) -> Gains {
        let mut g = gains.clone();
        match *self {
            Proposal::Reel {
                speed_kp_nm_s_per_m,
                speed_ki_nm_per_m,
                kp_nm_per_n,
                ki_nm_per_n_s,
                kd_nm_s_per_n,
                drum_damping_nm_s_per_m,
            } => {
                if let Some(r) = g.reel.as_mut() {
                    r.speed.kp_nm_s_per_m = speed_kp_nm_s_per_m;
                    r.speed.ki_nm_per_m = speed_ki_nm_per_m;
                    r.tension.kp_nm_per_n = kp_nm_per_n;
                    r.tension.ki_nm_per_n_s = ki_nm_per_n_s;
                    r.tension.kd_nm_s_per_n = kd_nm_s_per_n;
                    r.tension.drum_damping_nm_s_per_m = drum_damping_nm_s_per_m;
                }
            }
            Proposal::Attitude {
                kp_nm_per_rad,
                ki_nm_per_rad_s,
                kd_nm_s_per_rad,
            } => {
                g.attitude.kp_nm_per_rad = kp_nm_per_rad;
                g.attitude.ki_nm_per_rad_s = ki_nm_per_rad_s;
                g.attitude.kd_nm_s_per_rad = kd_nm_s_per_rad;
            }
        }
        g
    }

    /// (table path, key, value) for the gains file.
    fn entries(&self) -> Vec<(&'static [&'static str], &'static str, f64)> {
        match *self {
            Proposal::Reel {
                speed_kp_nm_s_per_m,
                speed_ki_nm_per_m,
                kp_nm_per_n,
                ki_nm_per_n_s,
                kd_nm_s_per_n,
                drum_damping_nm_s_per_m,
            } => {
                const T: &[&str] = &["reel", "tension"];
                const S: &[&str] = &["reel", "speed"];
                vec![
                    (S, "kp_nm_s_per_m", speed_kp_nm_s_per_m),
                    (S, "ki_nm_per_m", speed_ki_nm_per_m),
                    (T, "kp_nm_per_n", kp_nm_per_n),
                    (T, "ki_nm_per_n_s", ki_nm_per_n_s),
                    (T, "kd_nm_s_per_n", kd_nm_s_per_n),
                    (T, "drum_damping_nm_s_per_m", drum_damping_nm_s_per_m),
                ]
            }
            Proposal::Attitude {
                kp_nm_per_rad,
                ki_nm_per_rad_s,
                kd_nm_s_per_rad,
            } => {
                const A: &[&str] = &["attitude"];
                vec![
                    (A, "kp_nm_per_rad", kp_nm_per_rad),
                    (A, "ki_nm_per_rad_s", ki_nm_per_rad_s),
                    (A, "kd_nm_s_per_rad", kd_nm_s_per_rad),
                ]
            }
        }
    }
}

/// A relay experiment's record.
#[derive(Clone, Debug, Default)]
pub struct RelayRecord {
    /// (time since the relay started s, error: set-point minus measurement).
    pub error: Vec<(f64, f64)>,
    /// (time s, actuator: motor B torque or the torque asked, N m).
    pub actuator: Vec<(f64, f64)>,
}

impl RelayRecord {
    /// `time_s,error,actuator` lines with a header.
    pub fn csv(&self) -> String {
        let mut s = String::from("time_s,error,actuator_nm\n");
        for (e, u) in self.error.iter().zip(&self.actuator) {
            s.push_str(&format!("{},{},{}\n", e.0, e.1, u.1));
        }
        s
    }

    /// The ultimate point of this record.
    pub fn identify(&self, spec: &RelaySpec) -> Result<Identified, AutotuneError> {
        Ok(identify(&self.error, spec)?)
    }
}

/// What one tuning found and proposes (`autotune.json`).
#[derive(Clone, Debug, Serialize)]
pub struct TuningReport {
    /// The loop.
    #[serde(rename = "loop")]
    pub tuned_loop: TunedLoop,
    /// The rule, by its short name.
    pub rule: String,
    /// The relay and how its record was judged.
    pub relay: RelaySpec,
    /// The ultimate point.
    pub identified: Identified,
    /// The rule's gains on the identified point, before the loop's own bounds.
    pub rule_gains: PidGains,
    /// The gains proposed, as the gains file's keys.
    pub proposed: Proposal,
    /// How the rule's gains became the proposal.
    pub notes: Vec<String>,
    /// The seed of the experiment's noise.
    pub seed: u64,
    /// The reel's speed-loop relay.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub speed_relay: Option<SpeedRelay>,
    /// The proposal flown (with `--check`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub check: Option<Check>,
}

fn round_sig(v: f64, digits: i32) -> f64 {
    if v == 0.0 || !v.is_finite() {
        return v;
    }
    let scale = 10f64.powi(digits - 1 - v.abs().log10().floor() as i32);
    (v * scale).round() / scale
}

/// Run the reel's relay experiment on the bench twin of `bench` (its rig, seed and spring)
/// with `gains`, and identify the tension loop's ultimate point.
pub fn reel_relay(
    bench: &LoadedScenario,
    gains: &Gains,
    cfg: &config::ReelRelayConfig,
    on: RelayLoop,
) -> Result<(RelaySpec, RelayRecord), AutotuneError> {
    let b = bench
        .scenario
        .reel_bench
        .as_ref()
        .ok_or(AutotuneError::Missing(
            "the bench scenario has no [reel_bench]",
        ))?;
    let rig = bench
        .rig
        .reel
        .as_ref()
        .ok_or(AutotuneError::Missing("the rig has no [reel]"))?;
    let g = gains
        .reel
        .as_ref()
        .ok_or(AutotuneError::Missing("the gains have no [reel]"))?;
    // The spring holds the set-point at the start, and the anchor never moves.
    let mut held = b.clone();
    held.step_from_n = cfg.setpoint_n;
    held.slack_at_s = f64::INFINITY;
    let seed =
        NoiseStream::for_stream(bench.scenario.seed, b.simulator, StreamKind::Reel).next_u64();
    let twin = ReelTwin::new(
        rig,
        b.initial_length_m,
        g.inner.setpoint_n,
        Box::new(SpringAnchor::from_bench(&held)) as Box<dyn crate::reel::twin::OuterLoad>,
        seed,
    );
    let mut reel = LockstepReel::new(twin, rig, g);
    let period_s = f64::from(rig.loop_period_ms) * 1e-3;
    let (amplitude_n, hysteresis) = match on {
        RelayLoop::Tension => (cfg.relay_amplitude_n, cfg.hysteresis_n),
        RelayLoop::Speed => (cfg.speed_relay_amplitude_n, cfg.speed_hysteresis_m_s),
    };
    let d_nm = amplitude_n * rig.drum_radius_m;
    let relay = TensionRelay {
        on,
        amplitude_nm: d_nm,
        hysteresis,
        max_excursion_n: cfg.max_excursion_n,
    };
    let hold = ReelSetpoint {
        mode: ReelMode::Tension,
        tension_n: cfg.setpoint_n,
        speed_m_s: 0.0,
    };
    reel.command(&hold)
        .map_err(|_| AutotuneError::Missing("the reel refused the tension set-point"))?;
    let mut record = RelayRecord::default();
    let steps = ((cfg.settle_s + cfg.relay_s) / period_s).round() as u64;
    let start_k = (cfg.settle_s / period_s).round() as u64;
    for k in 0..=steps {
        let t = k as f64 * period_s;
        if k == start_k {
            reel.controller_mut().start_relay(relay);
            if on == RelayLoop::Speed {
                // Speed mode at rest: the relay replaces the speed PI.
                let rest = ReelSetpoint {
                    mode: ReelMode::Speed,
                    ..hold
                };
                reel.command(&rest)
                    .map_err(|_| AutotuneError::Missing("the reel refused the speed set-point"))?;
            }
        }
        reel.advance_to(t);
        if k < start_k {
            continue;
        }
        if let RelayStatus::Aborted {
            tension_n,
            setpoint_n,
        } = reel.controller_mut().relay_status()
        {
            return Err(AutotuneError::Aborted(format!(
                "outer tension {tension_n:.3} N left {setpoint_n:.3} +- {:.3} N at {:.2} s of \
                 the relay; the reel is in its safe state (motors off, brake on)",
                cfg.max_excursion_n,
                t - cfg.settle_s
            )));
        }
        if let Some(step) = reel.last_step() {
            let rt = t - cfg.settle_s;
            let error = match on {
                RelayLoop::Tension => step.tension_setpoint_n - step.measurements.outer_tension_n,
                // Target 0 less the reel-in speed (minus the pay-out rate).
                RelayLoop::Speed => step.measurements.rate_m_s,
            };
            record.error.push((rt, error));
            record.actuator.push((rt, step.torque_nm[1]));
        }
    }
    if let RelayStatus::Running { clipped_steps, .. } = reel.controller_mut().relay_status() {
        if clipped_steps > 0 {
            return Err(AutotuneError::Aborted(format!(
                "the motor or speed-governor limits clipped the relay in {clipped_steps} steps: \
                 its amplitude was not {d_nm:.5} N m"
            )));
        }
    }
    reel.controller_mut().stop_relay();
    let spec = RelaySpec {
        amplitude: d_nm,
        hysteresis,
        periods: cfg.periods,
        max_spread_pct: cfg.max_spread_pct,
        sample_time_s: period_s,
    };
    Ok((spec, record))
}

/// The speed loop's PI from its relay: the rule's PI variant (the speed loop has no
/// derivative).
pub fn speed_gains(id: &Identified, rule: Rule) -> Result<PidGains, AutotuneError> {
    let pi = match rule {
        Rule::ZieglerNichols | Rule::ZieglerNicholsPi => Rule::ZieglerNicholsPi,
        Rule::TyreusLuyben | Rule::ConservativePi => Rule::ConservativePi,
    };
    Ok(pi.gains(id.ultimate_gain, id.ultimate_period_s)?)
}

/// The reel's proposal from the identified point: the rule, then the stiff-line bound.
pub fn reel_proposal(
    bench: &LoadedScenario,
    gains: &Gains,
    cfg: &config::ReelRelayConfig,
    id: &Identified,
    speed: &PidGains,
    rule: Rule,
) -> Result<(PidGains, Proposal, Vec<String>), AutotuneError> {
    let rig = bench
        .rig
        .reel
        .as_ref()
        .ok_or(AutotuneError::Missing("the rig has no [reel]"))?;
    let g = gains
        .reel
        .as_ref()
        .ok_or(AutotuneError::Missing("the gains have no [reel]"))?;
    let spring = bench
        .scenario
        .reel_bench
        .as_ref()
        .map(|b| b.spring_stiffness_n_per_m)
        .ok_or(AutotuneError::Missing(
            "the bench scenario has no [reel_bench]",
        ))?;
    let rule_gains = rule.gains(id.ultimate_gain, id.ultimate_period_s)?;
    let mut notes = Vec::new();
    let kp_max = cfg.loop_gain_limit * rig.drum_radius_m;
    let kp = if rule_gains.kp > kp_max {
        notes.push(format!(
            "kp {:.5} N m/N held to loop_gain_limit {} x drum radius {} m = {:.5} N m/N (the \
             stiff-line bound); ki and the derivative as the rule gives them (on a stiff line \
             the integral adds only ki x period / radius per period, and the drum damping \
             vanishes)",
            rule_gains.kp, cfg.loop_gain_limit, rig.drum_radius_m, kp_max
        ));
        kp_max
    } else {
        rule_gains.kp
    };
    let kd = rule_gains.kd;
    let damping = g.tension.drum_damping_nm_s_per_m + kd * spring;
    if kd > 0.0 {
        notes.push(format!(
            "the rule's derivative {kd:.6} N m s/N goes to the drum damping through the \
             bench spring ({spring} N/m): {:.5} + {kd:.6} x {spring} = {damping:.5} N m s/m; the \
             tension derivative stays off",
            g.tension.drum_damping_nm_s_per_m
        ));
    }
    notes.push(format!(
        "speed loop from its own relay, the rule's PI: kp {:.5} N m s/m, ki {:.5} N m/m",
        speed.kp, speed.ki
    ));
    let proposal = Proposal::Reel {
        speed_kp_nm_s_per_m: round_sig(speed.kp, 3),
        speed_ki_nm_per_m: round_sig(speed.ki, 3),
        kp_nm_per_n: round_sig(kp, 3),
        ki_nm_per_n_s: round_sig(rule_gains.ki, 3),
        kd_nm_s_per_n: 0.0,
        drum_damping_nm_s_per_m: round_sig(damping, 3),
    };
    Ok((rule_gains, proposal, notes))
}

/// `scenario` (single simulator) with its first simulator starting on its hold target, for
/// `duration_s`.
fn on_target(mut loaded: LoadedScenario, gains: &Gains, duration_s: f64) -> LoadedScenario {
    loaded.gains = gains.clone();
    loaded.scenario.duration_s = duration_s;
    if let Some(sim) = loaded.scenario.simulators.first_mut() {
        if let Some(target) = sim.reference.final_pose() {
            sim.initial = target;
        }
    }
    loaded
}

/// Run the attitude relay through the flight software on `scenario` with `gains`, and
/// identify the heading loop's ultimate point (around the closed rate loop).
pub fn attitude_relay(
    scenario: &LoadedScenario,
    gains: &Gains,
    cfg: &config::AttitudeRelaySettings,
) -> Result<(RelaySpec, RelayRecord), AutotuneError> {
    let loaded = on_target(scenario.clone(), gains, cfg.settle_s + cfg.relay_s + 1.0);
    // Attitude cycles are every other control cycle.
    let attitude_period_s = 2.0 * loaded.rig.cycle_s();
    let relay = AttitudeRelay::new(
        AttitudeRelayConfig {
            start_after_s: cfg.settle_s,
            duration_s: cfg.relay_s,
            amplitude_nm: cfg.relay_amplitude_nm,
            hysteresis_rad: cfg.hysteresis_rad,
            max_excursion_rad: cfg.max_excursion_deg.to_radians(),
            rate_damping_nm_s_per_rad: gains.attitude.kd_nm_s_per_rad,
            max_torque_nm: gains.attitude.max_torque_nm,
        },
        attitude_period_s,
    );
    let HeadingFlight {
        safe_mode, relay, ..
    } = fly_heading(&loaded, Some(relay))?;
    let relay = relay.ok_or(AutotuneError::Missing("the relay was not flown"))?;
    if relay.phase() == RelayPhase::Aborted || safe_mode.is_some() {
        return Err(AutotuneError::Aborted(format!(
            "the heading left its {} deg excursion or the simulator went safe ({}); SafeHold",
            cfg.max_excursion_deg,
            safe_mode.unwrap_or_else(|| "no reason".to_string())
        )));
    }
    let record = RelayRecord {
        error: relay
            .record()
            .iter()
            .map(|s| (s.time_s, s.error_rad))
            .collect(),
        actuator: relay
            .record()
            .iter()
            .map(|s| (s.time_s, s.torque_nm))
            .collect(),
    };
    let spec = RelaySpec {
        amplitude: cfg.relay_amplitude_nm,
        hysteresis: cfg.hysteresis_rad,
        periods: cfg.periods,
        max_spread_pct: cfg.max_spread_pct,
        sample_time_s: attitude_period_s,
    };
    Ok((spec, record))
}

/// The attitude proposal: the rule's kp and ki, and the damping the relay ran with plus the
/// rule's derivative.
pub fn attitude_proposal(
    rig: &testbed_config::Rig,
    gains: &Gains,
    cfg: &config::AttitudeRelaySettings,
    id: &Identified,
    rule: Rule,
) -> Result<(PidGains, Proposal, Vec<String>), AutotuneError> {
    let rule_gains = rule.gains(id.ultimate_gain, id.ultimate_period_s)?;
    let kd_in = gains.attitude.kd_nm_s_per_rad;
    let kd = kd_in + rule_gains.kd;
    let mut notes = vec![format!(
        "identified around the closed rate loop (kd {kd_in} N m s/rad kept in the relay): kd = \
         {kd_in} + the rule's {:.4} = {kd:.4} N m s/rad",
        rule_gains.kd
    )];
    // The saturated step: the switching line must be one the torque limit can follow.
    let alpha = gains.attitude.max_torque_nm
        / (firmware_host::control::CYCLES_PER_KIND * rig.body.inertia_kg_m2);
    let tau_min = (2.0 * cfg.design_step_deg.to_radians() / (3.0 * alpha)).sqrt();
    let (kp, ki) = if kd / rule_gains.kp < tau_min {
        let kp = kd / tau_min;
        notes.push(format!(
            "kp {:.3} N m/rad held to kd / {tau_min:.3} s = {kp:.3} N m/rad so that a \
             {} deg step, saturated at {:.3} rad/s^2, follows its switching line; ki scaled \
             with it (Ti kept)",
            rule_gains.kp, cfg.design_step_deg, alpha
        ));
        (kp, rule_gains.ki * kp / rule_gains.kp)
    } else {
        (rule_gains.kp, rule_gains.ki)
    };
    let proposal = Proposal::Attitude {
        kp_nm_per_rad: round_sig(kp, 3),
        ki_nm_per_rad_s: round_sig(ki, 3),
        kd_nm_s_per_rad: round_sig(kd, 3),
    };
    Ok((rule_gains, proposal, notes))
}

/// The gains file `text` with the proposal's keys replaced, every comment and the layout
/// kept (each value keeps its old value's trailing comment).
pub fn proposed_gains_text(
    text: &str,
    proposal: &Proposal,
    path: &Path,
) -> Result<String, AutotuneError> {
    let err = |reason: String| AutotuneError::GainsFile {
        path: path.to_path_buf(),
        reason,
    };
    let mut doc: toml_edit::DocumentMut = text.parse().map_err(|e| err(format!("{e}")))?;
    for (tables, key, value) in proposal.entries() {
        if !value.is_finite() {
            return Err(err(format!("{key} is not finite")));
        }
        let mut item: Option<&mut toml_edit::Item> = None;
        for t in tables {
            item = match item {
                None => doc.get_mut(t),
                Some(i) => i.get_mut(t),
            };
        }
        let table = item
            .and_then(|i| i.as_table_like_mut())
            .ok_or_else(|| err(format!("no [{}] table", tables.join("."))))?;
        // The value is replaced in place: the key keeps its own decor (the comment lines
        // above it) and the value its trailing comment.
        match table.get_mut(key).and_then(|i| i.as_value_mut()) {
            Some(old) => {
                let decor = old.decor().clone();
                *old = toml_edit::Value::from(value);
                *old.decor_mut() = decor;
            }
            None => {
                table.insert(key, toml_edit::value(value));
            }
        }
    }
    Ok(doc.to_string())
}

/// The reel bench (`reel-bench.toml`'s step, profile and slack) flown in process with `gains`.
pub fn reel_bench_figures(
    bench: &LoadedScenario,
    gains: &Gains,
    out_dir: &Path,
) -> Result<ReelFigures, AutotuneError> {
    let mut loaded = bench.clone();
    loaded.gains = gains.clone();
    let report = run_bench(&loaded, BenchTransport::InProcess, out_dir, &mut |_| {})
        .map_err(|e| AutotuneError::Bench(e.to_string()))?;
    report
        .per_simulator
        .first()
        .map(|(_, f)| *f)
        .ok_or(AutotuneError::Missing("the bench gave no figures"))
}

/// A heading step of `step_deg` from the hold target of `scenario`'s first simulator, flown
/// in lockstep with `gains` for `duration_s`: its figures (2 % band) and the true heading.
pub fn heading_step(
    scenario: &LoadedScenario,
    gains: &Gains,
    step_deg: f64,
    duration_s: f64,
) -> Result<(StepFigures, Vec<(f64, f64)>), AutotuneError> {
    let mut loaded = on_target(scenario.clone(), gains, duration_s);
    let sim: &mut ScenarioSimulator = loaded
        .scenario
        .simulators
        .first_mut()
        .ok_or(AutotuneError::Missing("the scenario has no simulator"))?;
    let from_deg = sim.initial.heading_deg;
    let mut target = sim.initial;
    target.heading_deg = from_deg + step_deg;
    sim.reference = testbed_config::Reference::Hold { target };
    let flight = fly_heading(&loaded, None)?;
    if let Some(reason) = flight.safe_mode {
        return Err(AutotuneError::Aborted(format!(
            "the heading step went safe: {reason}"
        )));
    }
    let series: Vec<(f64, f64)> = flight
        .headings
        .iter()
        .map(|&(t, h)| (t, h.to_degrees()))
        .collect();
    let figures = step_figures(&series, 0.0, from_deg, from_deg + step_deg, 2.0)
        .ok_or(AutotuneError::Missing("the heading step gave no figures"))?;
    Ok((figures, series))
}

/// What `sim-backend autotune` produced.
#[derive(Debug)]
pub struct AutotuneOutput {
    /// The report, as written to `autotune.json`.
    pub report: TuningReport,
    /// Files written.
    pub files: Vec<PathBuf>,
    /// The proposed gains file.
    pub proposed_gains: PathBuf,
}

/// Options of [`run_autotune`].
#[derive(Clone, Debug)]
pub struct AutotuneOptions {
    /// The loop.
    pub tuned_loop: TunedLoop,
    /// The gains file to start from.
    pub gains: PathBuf,
    /// The experiments' settings (configs/autotune.toml).
    pub config: PathBuf,
    /// The rule.
    pub rule: Rule,
    /// Output directory.
    pub out_dir: PathBuf,
    /// Override the experiment scenario's seed.
    pub seed: Option<u64>,
    /// Fly the proposal (the reel bench, or a 30 degree heading step) and report its figures.
    pub check: bool,
}

/// The reel's speed-loop relay in the report.
#[derive(Clone, Debug, Serialize)]
pub struct SpeedRelay {
    /// The relay and how its record was judged.
    pub relay: RelaySpec,
    /// The ultimate point (N m per m/s, s).
    pub identified: Identified,
    /// The rule's PI gains.
    pub rule_gains: PidGains,
}

/// The proposal flown: the reel bench's figures, or a heading step's.
#[derive(Clone, Debug, Serialize)]
#[serde(untagged)]
pub enum Check {
    /// The reel bench (reel-bench.toml) with the proposal.
    Reel(ReelFigures),
    /// A 30 degree heading step from the hold (station-keep's pose), 2 % band.
    Attitude(StepFigures),
}

/// Run the relay experiment for one loop, write `autotune.json`, the proposed gains file
/// (`gains-proposed.toml`) and the plots into `out_dir`.
pub fn run_autotune(opts: &AutotuneOptions) -> Result<AutotuneOutput, AutotuneError> {
    let cfg = AutotuneConfig::load(&opts.config)?;
    let (gains, gains_src) = testbed_config::load_gains(&opts.gains)?;
    let scenario_path = match opts.tuned_loop {
        TunedLoop::Reel => &cfg.reel.bench_scenario,
        TunedLoop::Attitude => &cfg.attitude.scenario,
    };
    let mut scenario = testbed_config::load_scenario(scenario_path)?;
    if let Some(seed) = opts.seed {
        scenario.scenario.seed = seed;
    }
    cfg.check_against(&opts.config, &scenario.rig, &gains)?;
    let out = &opts.out_dir;
    std::fs::create_dir_all(out).map_err(|e| AutotuneError::Output {
        path: out.clone(),
        reason: e.to_string(),
    })?;
    let write = |path: PathBuf, text: String| -> Result<PathBuf, AutotuneError> {
        std::fs::write(&path, text).map_err(|e| AutotuneError::Output {
            path: path.clone(),
            reason: e.to_string(),
        })?;
        Ok(path)
    };
    let mut files = Vec::new();
    let mut speed = None;
    if opts.tuned_loop == TunedLoop::Reel {
        let (spec, record) = reel_relay(&scenario, &gains, &cfg.reel, RelayLoop::Speed)?;
        files.push(write(out.join("relay_record_speed.csv"), record.csv())?);
        let id = identify(&record.error, &spec)?;
        speed = Some((spec, id, speed_gains(&id, opts.rule)?));
    }
    let (spec, record) = match opts.tuned_loop {
        TunedLoop::Reel => reel_relay(&scenario, &gains, &cfg.reel, RelayLoop::Tension)?,
        TunedLoop::Attitude => attitude_relay(&scenario, &gains, &cfg.attitude)?,
    };
    // The record first, so a refused identification can be looked at.
    files.push(write(out.join("relay_record.csv"), record.csv())?);
    let id = identify(&record.error, &spec)?;
    let (rule_gains, proposal, notes) = match (opts.tuned_loop, &speed) {
        (TunedLoop::Reel, Some((_, _, sg))) => {
            reel_proposal(&scenario, &gains, &cfg.reel, &id, sg, opts.rule)?
        }
        _ => attitude_proposal(&scenario.rig, &gains, &cfg.attitude, &id, opts.rule)?,
    };
    let report = TuningReport {
        tuned_loop: opts.tuned_loop,
        rule: opts.rule.name().to_string(),
        relay: spec,
        identified: id,
        rule_gains,
        proposed: proposal,
        notes,
        seed: scenario.scenario.seed,
        speed_relay: speed.map(|(spec, identified, gains)| SpeedRelay {
            relay: spec,
            identified,
            rule_gains: gains,
        }),
        check: None,
    };
    let mut report = report;
    if opts.check {
        let proposed = proposal.apply(&gains);
        report.check = Some(match opts.tuned_loop {
            TunedLoop::Reel => Check::Reel(reel_bench_figures(&scenario, &proposed, out)?),
            TunedLoop::Attitude => {
                Check::Attitude(heading_step(&scenario, &proposed, 30.0, 40.0)?.0)
            }
        });
    }
    let json = serde_json::to_string_pretty(&report).map_err(|e| AutotuneError::Output {
        path: out.join("autotune.json"),
        reason: e.to_string(),
    })?;
    files.push(write(out.join("autotune.json"), json + "\n")?);
    let proposed_text = proposed_gains_text(&gains_src.text, &proposal, &opts.gains)?;
    let proposed_gains = write(out.join("gains-proposed.toml"), proposed_text)?;
    // The proposal must load as any gains file does.
    testbed_config::load_gains(&proposed_gains)?;
    files.push(proposed_gains.clone());
    files.push(plot_relay(out, opts.tuned_loop, &record, &id)?);
    Ok(AutotuneOutput {
        report,
        files,
        proposed_gains,
    })
}

fn plot_relay(
    out: &Path,
    tuned_loop: TunedLoop,
    record: &RelayRecord,
    id: &Identified,
) -> Result<PathBuf, AutotuneError> {
    let (name, unit, scale, what) = match tuned_loop {
        TunedLoop::Reel => ("relay_reel.png", "N / N m x 100", 1.0, "tension error (N)"),
        TunedLoop::Attitude => (
            "relay_attitude.png",
            "deg / N m x 10",
            180.0 / std::f64::consts::PI,
            "heading error (deg)",
        ),
    };
    let path = out.join(name);
    let t: Vec<f64> = record.error.iter().map(|p| p.0).collect();
    let e: Vec<f64> = record.error.iter().map(|p| p.1).collect();
    let u: Vec<f64> = record.actuator.iter().map(|p| p.1).collect();
    let u_scale = match tuned_loop {
        TunedLoop::Reel => 100.0,
        TunedLoop::Attitude => 10.0,
    };
    let t_end = t.last().copied().unwrap_or(1.0).max(1e-3);
    let chart = Chart::new(format!(
        "relay on the {} loop: Ku {:.4}, Tu {:.3} s",
        match tuned_loop {
            TunedLoop::Reel => "tension",
            TunedLoop::Attitude => "attitude",
        },
        id.ultimate_gain,
        id.ultimate_period_s
    ))
    .x_label("time since the relay started (s)")
    .y_label(unit)
    .x_range(0.0, t_end)
    .include_zero()
    .lines([
        Line::time_series(what, BLUE, &t, &e, scale),
        Line::time_series("actuator (scaled)", RED, &t, &u, u_scale),
        Line::time_series("zero", BLACK, &[0.0, t_end], &[0.0, 0.0], 1.0),
    ])
    .legend(Some(LegendPosition::UpperRight));
    Figure::new((1200, 600))
        .panel(chart)
        .draw(&path)
        .map_err(|e| AutotuneError::Output {
            path: path.clone(),
            reason: e.reason,
        })?;
    Ok(path)
}
