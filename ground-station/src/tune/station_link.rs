//! The tuner's link to a real simulator: the [`Station`]'s parameter client, its telemetry
//! as traces, and step tests timed here and measured from the telemetry (the same figures as
//! `groundctl step-test`).

use super::link::{ParamRow, StepKind, StepReport, TraceSample, TuneError, TuneLink};
use crate::params::ParamError;
use crate::station::Station;
use ground_link::OperatorCommand;
use ground_link::command::StepKind as WireStep;
use std::time::{Duration, Instant};
use testbed_config::params::find;

/// How long a step test records before its figures are computed, s.
const STEP_RECORD_S: [(StepKind, f64); 3] = [
    (StepKind::Heading, 15.0),
    (StepKind::Position, 15.0),
    (StepKind::Tension, 2.0),
];

/// The settling band of a step, % of its size.
const BAND_PCT: f64 = 5.0;

#[derive(Debug)]
struct RunningStep {
    kind: StepKind,
    amplitude: f64,
    from: f64,
    at: Instant,
    samples: Vec<(f64, f64)>,
    air_before: Option<f64>,
}

/// A simulator seen through the ground station.
#[derive(Debug)]
pub struct StationTuneLink<'a> {
    station: &'a mut Station,
    simulator: u8,
    timeout: Duration,
    bounds: [f64; 3],
    started: Instant,
    step: Option<RunningStep>,
    done: Option<StepReport>,
}

fn tune_error(e: ParamError) -> TuneError {
    match e {
        ParamError::Refused { reason, .. } => TuneError::Refused(reason),
        ParamError::NoAnswer { .. } => TuneError::NoAnswer(e.to_string()),
        ParamError::UnknownSimulator(_) => TuneError::Link(e.to_string()),
    }
}

impl<'a> StationTuneLink<'a> {
    /// Tune `simulator`; step bounds from the rig file the operator names (the simulator
    /// checks them again).
    pub fn new(station: &'a mut Station, simulator: u8, rig: &testbed_config::Rig) -> Self {
        station.greet(&[simulator]);
        let s = &rig.safety;
        StationTuneLink {
            station,
            simulator,
            timeout: Duration::from_secs(3),
            bounds: [
                s.step_heading_max_deg.to_radians(),
                s.step_position_max_m,
                s.step_tension_max_n,
            ],
            started: Instant::now(),
            step: None,
            done: None,
        }
    }

    fn watched(&self, kind: StepKind) -> Option<f64> {
        let s = self.station.latest(&[self.simulator]).into_iter().next()?;
        match kind {
            StepKind::Heading => s.heading_rad,
            StepKind::Position => s.x_m,
            StepKind::Tension => s.tension_n,
        }
    }
}

impl TuneLink for StationTuneLink<'_> {
    fn name(&self) -> String {
        format!("sim {}", self.simulator)
    }

    fn params(&mut self) -> Result<Vec<ParamRow>, TuneError> {
        let list = self
            .station
            .param_list(self.simulator, self.timeout)
            .map_err(tune_error)?;
        Ok(list
            .into_iter()
            .map(|p| {
                let spec = find(&p.name).map(|(_, s)| s);
                ParamRow {
                    unit: spec.map_or(String::new(), |s| s.unit.to_string()),
                    min: spec.map_or(f32::MIN, |s| s.min as f32),
                    max: spec.map_or(f32::MAX, |s| s.max as f32),
                    name: p.name,
                    value: p.value,
                }
            })
            .collect())
    }

    fn set_param(&mut self, name: &str, value: f32) -> Result<f32, TuneError> {
        self.station
            .param_set(self.simulator, name, value, self.timeout)
            .map(|p| p.value)
            .map_err(tune_error)
    }

    fn save(&mut self) -> Result<String, TuneError> {
        self.station
            .params_save(self.simulator, self.timeout)
            .map_err(tune_error)
    }

    fn step_bound(&self, kind: StepKind) -> f64 {
        match kind {
            StepKind::Heading => self.bounds[0],
            StepKind::Position => self.bounds[1],
            StepKind::Tension => self.bounds[2],
        }
    }

    fn start_step(&mut self, kind: StepKind, amplitude: f64) -> Result<(), TuneError> {
        if self.step.is_some() {
            return Err(TuneError::Refused("a step test is running".into()));
        }
        let from = self
            .watched(kind)
            .ok_or_else(|| TuneError::NoAnswer("no telemetry to step from".into()))?;
        let wire = match kind {
            StepKind::Heading => WireStep::Heading,
            StepKind::Position => WireStep::PositionX,
            StepKind::Tension => WireStep::Tension,
        };
        let command = OperatorCommand::StepTest {
            kind: wire,
            amplitude_micro: (amplitude * 1e6).round() as i32,
        };
        let answer = self.station.command(&[self.simulator], command);
        match answer.first().map(|r| &r.answer) {
            Some(crate::station::Answer::Accepted) => {}
            Some(other) => return Err(TuneError::Refused(other.describe())),
            None => return Err(TuneError::NoAnswer("the step command".into())),
        }
        let air_before = self
            .station
            .latest(&[self.simulator])
            .first()
            .and_then(|s| s.air_left_percent);
        self.step = Some(RunningStep {
            kind,
            amplitude,
            from,
            at: Instant::now(),
            samples: vec![(0.0, from)],
            air_before,
        });
        Ok(())
    }

    fn poll(&mut self) -> Vec<TraceSample> {
        self.station.pump(Duration::from_millis(20));
        let Some(s) = self.station.latest(&[self.simulator]).into_iter().next() else {
            return Vec::new();
        };
        let (Some(x), Some(y), Some(h)) = (s.x_m, s.y_m, s.heading_rad) else {
            return Vec::new();
        };
        let [rx, ry, rh] = s.reference;
        let position_error_m = match (rx, ry) {
            (Some(rx), Some(ry)) => (rx - x).hypot(ry - y),
            _ => 0.0,
        };
        let heading_error_rad = rh.map_or(0.0, |rh| {
            let e = (rh - h).rem_euclid(std::f64::consts::TAU);
            if e > std::f64::consts::PI {
                e - std::f64::consts::TAU
            } else {
                e
            }
        });
        let now = Instant::now();
        if let Some(step) = self.step.as_mut() {
            let value = match step.kind {
                StepKind::Heading => Some(h),
                StepKind::Position => Some(x),
                StepKind::Tension => s.tension_n,
            };
            if let Some(v) = value {
                step.samples
                    .push((now.saturating_duration_since(step.at).as_secs_f64(), v));
            }
            let record_s = STEP_RECORD_S
                .iter()
                .find(|(k, _)| *k == step.kind)
                .map_or(15.0, |(_, s)| *s);
            if now.saturating_duration_since(step.at).as_secs_f64() >= record_s {
                let to = step.from + step.amplitude;
                let figures =
                    tuning::step::step_figures(&step.samples, 0.0, step.from, to, BAND_PCT);
                let air_used = step
                    .air_before
                    .zip(s.air_left_percent)
                    .map_or(0.0, |(b, a)| (b - a) / 100.0);
                self.done = Some(StepReport {
                    kind: step.kind,
                    amplitude: step.amplitude,
                    rise_time_s: figures.as_ref().and_then(|f| f.rise_time_s),
                    overshoot_pct: figures.as_ref().map_or(f64::NAN, |f| f.overshoot_pct),
                    settling_time_s: figures.as_ref().and_then(|f| f.settling_time_s),
                    steady_state_error: figures.as_ref().map_or(f64::NAN, |f| f.steady_state_error),
                    air_used,
                });
                self.step = None;
            }
        }
        vec![TraceSample {
            time_s: now.saturating_duration_since(self.started).as_secs_f64(),
            position_error_m,
            heading_error_rad,
            tension_n: s.tension_n,
            tension_cmd_n: s.tension_cmd_n,
            thrust_n: s.thrust_n.unwrap_or(0.0),
            valve_duty: s.valve_duty.unwrap_or(0.0),
            air_left: s.air_left_percent.map_or(0.0, |p| p / 100.0),
        }]
    }

    fn step_report(&mut self) -> Option<StepReport> {
        self.done.take()
    }
}
