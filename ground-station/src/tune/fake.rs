//! [`FakeLink`]: a simulator in memory, for the tuner's tests and for trying the screen
//! without a rig. Not a model of the testbed: each step test is a unit-mass second-order
//! response whose stiffness and damping are the loop's KP and KD, so changing them changes
//! the figures the way an operator expects.

use super::link::{ParamRow, StepKind, StepReport, TraceSample, TuneError, TuneLink};

/// Simulated time one [`TuneLink::poll`] advances, s (the tuner polls at 10 Hz).
pub const POLL_DT_S: f64 = 0.1;
/// Samples per poll.
const SAMPLES_PER_POLL: usize = 5;
/// Integration substeps per sample.
const SUBSTEPS: usize = 20;
/// How long a step test lasts, s.
pub const STEP_DURATION_S: f64 = 15.0;
/// The tension the reel holds outside a tension step, N.
const TENSION_HOLD_N: f64 = 2.0;
/// Air spent per second at full valve duty, fraction of the tank.
const AIR_PER_S_AT_FULL_DUTY: f64 = 0.004;
/// The thrust at full valve duty, N.
const THRUST_MAX_N: f64 = 0.6;

fn row(name: &str, value: f32, unit: &str, min: f32, max: f32) -> ParamRow {
    ParamRow {
        name: name.to_string(),
        value,
        unit: unit.to_string(),
        min,
        max,
    }
}

/// The parameters the fake starts with: a few per loop.
pub fn default_params() -> Vec<ParamRow> {
    vec![
        row("POS_KP", 1.2, "N/m", 0.0, 5.0),
        row("POS_KI", 0.05, "N/(m·s)", 0.0, 1.0),
        row("POS_KD", 1.0, "N·s/m", 0.0, 5.0),
        row("ATT_KP", 0.8, "N·m/rad", 0.0, 4.0),
        row("ATT_KI", 0.0, "N·m/rad·s", 0.0, 1.0),
        row("ATT_KD", 0.6, "N·m·s/rad", 0.0, 2.0),
        row("FRM_K_REL", 0.5, "1/s", 0.0, 2.0),
        row("FRM_D_MIN", 0.8, "m", 0.3, 3.0),
        row("TET_KP", 0.3, "m/N", 0.0, 1.0),
        row("TET_T_REF", 2.0, "N", 0.5, 10.0),
        row("REEL_T_KP", 4.0, "1/s²", 0.0, 20.0),
        row("REEL_T_KI", 1.0, "1/s³", 0.0, 10.0),
        row("REEL_T_KD", 1.2, "1/s", 0.0, 10.0),
        row("THR_F_MAX", 0.6, "N", 0.1, 1.0),
        row("THR_DEADBAND", 0.02, "", 0.0, 0.2),
        row("SAFE_V_MAX", 0.3, "m/s", 0.05, 1.0),
        row("SAFE_AIR_MIN", 0.1, "", 0.0, 0.5),
    ]
}

#[derive(Debug, Clone)]
struct RunningStep {
    kind: StepKind,
    amplitude: f64,
    started_s: f64,
    kp: f64,
    kd: f64,
    /// Response (same unit as the amplitude) since the start.
    x: f64,
    v: f64,
    history: Vec<(f64, f64)>,
    air_at_start: f64,
}

/// A simulator in memory. Its fields are public so a test can set it up and see what the
/// tuner asked of it.
#[derive(Debug, Clone)]
pub struct FakeLink {
    /// Its name on the status line.
    pub name: String,
    /// Its parameters, with their ranges checked by `set_param`.
    pub params: Vec<ParamRow>,
    /// Every `set_param` call, accepted or not, in order.
    pub set_calls: Vec<(String, f32)>,
    /// Every `start_step` call, accepted or not, in order.
    pub step_calls: Vec<(StepKind, f64)>,
    /// How many times `save` was called.
    pub saves: usize,
    /// The path `save` returns.
    pub save_path: String,
    /// The bounds `step_bound` reports: heading rad, position m, tension N.
    pub bounds: [f64; 3],
    /// Whether it has a reel (otherwise its samples carry no tension).
    pub has_reel: bool,
    /// Air left, fraction.
    pub air_left: f64,
    /// When set, `set_param` applies the value rounded to a multiple of this, as a simulator
    /// storing a fixed-point gain would.
    pub quantum: Option<f32>,
    time_s: f64,
    step: Option<RunningStep>,
    report: Option<StepReport>,
}

impl Default for FakeLink {
    fn default() -> Self {
        FakeLink::new()
    }
}

impl FakeLink {
    /// A simulator `sim-fake` with [`default_params`], a reel, and bounds of 0.5 rad, 0.3 m
    /// and 1.5 N.
    pub fn new() -> FakeLink {
        FakeLink {
            name: "sim-fake".to_string(),
            params: default_params(),
            set_calls: Vec::new(),
            step_calls: Vec::new(),
            saves: 0,
            save_path: "/var/lib/testbed/gains/sim-fake.toml".to_string(),
            bounds: [0.5, 0.3, 1.5],
            has_reel: true,
            air_left: 0.9,
            quantum: None,
            time_s: 0.0,
            step: None,
            report: None,
        }
    }

    /// The value of a parameter, if it exists.
    pub fn value(&self, name: &str) -> Option<f32> {
        self.params.iter().find(|p| p.name == name).map(|p| p.value)
    }

    /// Whether a step test is running.
    pub fn stepping(&self) -> bool {
        self.step.is_some()
    }

    fn gain(&self, name: &str, default: f64) -> f64 {
        self.value(name).map_or(default, f64::from)
    }

    fn sample(&mut self) -> TraceSample {
        let dt = POLL_DT_S / SAMPLES_PER_POLL as f64;
        self.time_s += dt;
        let t = self.time_s;
        // A small wiggle so the traces look alive outside a step.
        let wiggle = 0.002 * (0.7 * t).sin();
        let (mut pos, mut hdg, mut ten, mut cmd) = (wiggle, wiggle, TENSION_HOLD_N, TENSION_HOLD_N);
        let mut thrust = 0.02;
        if let Some(s) = &mut self.step {
            let h = dt / SUBSTEPS as f64;
            let mut force = 0.0;
            for _ in 0..SUBSTEPS {
                force = s.kp * (s.amplitude - s.x) - s.kd * s.v;
                // Semi-implicit Euler: stable for any gains the ranges allow at this step.
                s.v += force * h;
                s.x += s.v * h;
            }
            s.history.push((t - s.started_s, s.x));
            let error = s.amplitude - s.x;
            match s.kind {
                StepKind::Position => pos = error,
                StepKind::Heading => hdg = error,
                StepKind::Tension => {
                    cmd = TENSION_HOLD_N + s.amplitude;
                    ten = TENSION_HOLD_N + s.x;
                }
            }
            if s.kind != StepKind::Tension {
                thrust += force.abs().min(THRUST_MAX_N);
            }
        }
        let duty = (thrust / THRUST_MAX_N).clamp(0.0, 1.0);
        self.air_left = (self.air_left - duty * AIR_PER_S_AT_FULL_DUTY * dt).max(0.0);
        TraceSample {
            time_s: t,
            position_error_m: pos,
            heading_error_rad: hdg,
            tension_n: self.has_reel.then_some(ten),
            tension_cmd_n: self.has_reel.then_some(cmd),
            thrust_n: thrust,
            valve_duty: duty,
            air_left: self.air_left,
        }
    }

    fn finish_step(&mut self) {
        let Some(s) = self.step.take() else {
            return;
        };
        self.report = Some(figures(&s, self.air_left));
    }
}

/// Rise (10-90 %), overshoot, settling (2 %) and steady-state error of a recorded response.
fn figures(s: &RunningStep, air_left: f64) -> StepReport {
    let a = s.amplitude;
    // Normalised so that 1 is the setpoint whatever the sign of the step.
    let norm: Vec<(f64, f64)> = s.history.iter().map(|&(t, x)| (t, x / a)).collect();
    let first = |level: f64| norm.iter().find(|(_, y)| *y >= level).map(|(t, _)| *t);
    let rise_time_s = match (first(0.1), first(0.9)) {
        (Some(t10), Some(t90)) => Some(t90 - t10),
        _ => None,
    };
    let peak = norm
        .iter()
        .map(|(_, y)| *y)
        .fold(f64::NEG_INFINITY, f64::max);
    let overshoot_pct = ((peak - 1.0) * 100.0).max(0.0);
    let last_out = norm.iter().rposition(|(_, y)| (y - 1.0).abs() > 0.02);
    let settling_time_s = match last_out {
        None => norm.first().map(|(t, _)| *t),
        Some(i) => norm.get(i + 1).map(|(t, _)| *t),
    };
    let end = s.history.last().map_or(0.0, |(_, x)| *x);
    StepReport {
        kind: s.kind,
        amplitude: a,
        rise_time_s,
        overshoot_pct,
        settling_time_s,
        steady_state_error: a - end,
        air_used: (s.air_at_start - air_left).max(0.0),
    }
}

fn bound_index(kind: StepKind) -> usize {
    match kind {
        StepKind::Heading => 0,
        StepKind::Position => 1,
        StepKind::Tension => 2,
    }
}

impl TuneLink for FakeLink {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn params(&mut self) -> Result<Vec<ParamRow>, TuneError> {
        Ok(self.params.clone())
    }

    fn set_param(&mut self, name: &str, value: f32) -> Result<f32, TuneError> {
        self.set_calls.push((name.to_string(), value));
        let Some(p) = self.params.iter_mut().find(|p| p.name == name) else {
            return Err(TuneError::Refused(format!("no parameter {name}")));
        };
        if !(p.min..=p.max).contains(&value) {
            return Err(TuneError::Refused(format!(
                "out of range {} .. {}",
                p.min, p.max
            )));
        }
        p.value = match self.quantum {
            Some(q) if q > 0.0 => (value / q).round() * q,
            _ => value,
        };
        Ok(p.value)
    }

    fn save(&mut self) -> Result<String, TuneError> {
        self.saves += 1;
        Ok(self.save_path.clone())
    }

    fn step_bound(&self, kind: StepKind) -> f64 {
        self.bounds[bound_index(kind)]
    }

    fn start_step(&mut self, kind: StepKind, amplitude: f64) -> Result<(), TuneError> {
        self.step_calls.push((kind, amplitude));
        if self.step.is_some() {
            return Err(TuneError::Refused("a step test is running".to_string()));
        }
        let bound = self.step_bound(kind);
        // NaN fails both comparisons and is refused with the rest.
        let inside = amplitude.abs() <= bound && amplitude != 0.0;
        if !inside {
            return Err(TuneError::Refused(format!(
                "amplitude {amplitude} outside the safety bound ±{bound}"
            )));
        }
        let (kp, kd) = match kind {
            StepKind::Position => (self.gain("POS_KP", 1.0), self.gain("POS_KD", 1.0)),
            StepKind::Heading => (self.gain("ATT_KP", 1.0), self.gain("ATT_KD", 1.0)),
            StepKind::Tension => (self.gain("REEL_T_KP", 1.0), self.gain("REEL_T_KD", 1.0)),
        };
        self.step = Some(RunningStep {
            kind,
            amplitude,
            started_s: self.time_s,
            kp,
            kd,
            x: 0.0,
            v: 0.0,
            history: Vec::new(),
            air_at_start: self.air_left,
        });
        Ok(())
    }

    fn poll(&mut self) -> Vec<TraceSample> {
        let samples = (0..SAMPLES_PER_POLL).map(|_| self.sample()).collect();
        if self
            .step
            .as_ref()
            .is_some_and(|s| self.time_s - s.started_s >= STEP_DURATION_S)
        {
            self.finish_step();
        }
        samples
    }

    fn step_report(&mut self) -> Option<StepReport> {
        self.report.take()
    }
}
