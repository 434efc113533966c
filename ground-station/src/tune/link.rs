//! What the tuner needs from a simulator: [`TuneLink`], and the data it carries.
//!
//! The tuner only ever calls the trait from its own thread, between two frames, so every
//! method is synchronous: an implementation over the MAVLink link pumps its socket with a
//! bounded timeout inside the call and returns. A call that blocks for long freezes the
//! screen, so keep each one under about 200 ms (the tuner polls at 10 Hz).

use std::fmt;

/// Why a link call failed. The tuner shows the message on its status line and carries on.
#[derive(Debug, thiserror::Error)]
pub enum TuneError {
    /// The simulator answered and refused: out of range, unknown parameter, not while armed...
    /// The reason is shown to the operator as is, so make it a sentence fragment they can act
    /// on ("POS_KP 9 above its maximum 5").
    #[error("refused: {0}")]
    Refused(String),
    /// The simulator did not answer within the link's timeout (after its retries).
    #[error("no answer from the simulator: {0}")]
    NoAnswer(String),
    /// The link itself failed (socket, signing, decoding).
    #[error("link: {0}")]
    Link(String),
    /// The terminal could not be set up, drawn on or read.
    #[error("terminal: {0}")]
    Terminal(#[from] std::io::Error),
}

/// One named parameter as the simulator holds it, with its unit and range from the
/// parameter table (the configs crate). The implementation fills every field; the tuner
/// only displays `unit`, `min` and `max` and relies on the simulator for the range check.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamRow {
    /// The MAVLink param id, at most 16 characters, e.g. `POS_KP`. Its prefix up to and
    /// including the first `_` names its loop (see [`super::Loop`]).
    pub name: String,
    /// The value now applied on the simulator.
    pub value: f32,
    /// The unit as printed, e.g. `N/m`, `N·s/m`, `N` or empty for a ratio.
    pub unit: String,
    /// The smallest value the simulator accepts.
    pub min: f32,
    /// The largest value the simulator accepts.
    pub max: f32,
}

/// The step tests a simulator can run; each belongs to the loops it exercises.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum StepKind {
    /// A step of the heading setpoint, rad (attitude loop).
    Heading,
    /// A step of the position setpoint along x, m (position and formation loops).
    Position,
    /// A step of the tension setpoint, N (tether outer loop and reel tension PID).
    Tension,
}

impl StepKind {
    /// The unit of the step's amplitude and of its steady-state error.
    pub fn unit(self) -> &'static str {
        match self {
            StepKind::Heading => "rad",
            StepKind::Position => "m",
            StepKind::Tension => "N",
        }
    }
}

impl fmt::Display for StepKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            StepKind::Heading => "heading",
            StepKind::Position => "position",
            StepKind::Tension => "tension",
        })
    }
}

/// One telemetry sample for the live traces.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceSample {
    /// Simulator time, s. Must not decrease from one sample to the next; the traces' window
    /// slides on it.
    pub time_s: f64,
    /// Distance from the position setpoint, m.
    pub position_error_m: f64,
    /// Heading setpoint minus heading, rad, wrapped to (-pi, pi].
    pub heading_error_rad: f64,
    /// Tether tension, N; `None` on a simulator without a reel.
    pub tension_n: Option<f64>,
    /// The tension command, N; `None` on a simulator without a reel.
    pub tension_cmd_n: Option<f64>,
    /// Total thrust of all thrusters, N.
    pub thrust_n: f64,
    /// The valves' mean duty, 0..1.
    pub valve_duty: f64,
    /// Air left in the tank, fraction 0..1.
    pub air_left: f64,
}

/// The figures of a finished step test, as the simulator measured them.
#[derive(Debug, Clone, PartialEq)]
pub struct StepReport {
    /// The step that was run.
    pub kind: StepKind,
    /// The amplitude applied (after the simulator's own bound), in `kind.unit()`.
    pub amplitude: f64,
    /// 10 % to 90 % rise time, s; `None` if the response never reached 90 %.
    pub rise_time_s: Option<f64>,
    /// Peak beyond the step, percent of the amplitude (0 when it never went past).
    pub overshoot_pct: f64,
    /// Time to stay within 2 % of the amplitude, s; `None` if it never settled.
    pub settling_time_s: Option<f64>,
    /// Setpoint minus response at the end of the test, in `kind.unit()`.
    pub steady_state_error: f64,
    /// Air spent during the test, fraction of a full tank.
    pub air_used: f64,
}

/// A simulator the tuner can read and tune.
///
/// Order of calls: [`TuneLink::params`] once at start (and on the reload key), then about
/// every 100 ms [`TuneLink::poll`] and [`TuneLink::step_report`]; the others when the
/// operator asks. Every call comes from one thread.
pub trait TuneLink {
    /// The simulator's name for the status line, e.g. `sim-1 (id 1)`.
    fn name(&self) -> String;

    /// Every parameter the simulator has, in any order (the tuner groups them by prefix and
    /// keeps the order within each loop). Unknown prefixes are kept out of the loops' tabs.
    fn params(&mut self) -> Result<Vec<ParamRow>, TuneError>;

    /// Set one parameter. On success return the value now applied, which may differ from
    /// the one asked (rounded by the simulator); the tuner shows it. A refusal is
    /// [`TuneError::Refused`] with the simulator's reason; the old value stays.
    fn set_param(&mut self, name: &str, value: f32) -> Result<f32, TuneError>;

    /// Write the simulator's applied gains to its gains file and return that file's path
    /// on the simulator (shown to the operator).
    fn save(&mut self) -> Result<String, TuneError>;

    /// The largest amplitude (absolute, in `kind.unit()`) the simulator allows for this step
    /// from its safety limits. The tuner clamps the operator's amplitude to it before
    /// [`TuneLink::start_step`]; the simulator still checks it.
    fn step_bound(&self, kind: StepKind) -> f64;

    /// Start a step test; return as soon as the simulator has accepted it. Its figures come
    /// later from [`TuneLink::step_report`]. A test already running, or a simulator not in a
    /// state to step, is [`TuneError::Refused`].
    fn start_step(&mut self, kind: StepKind, amplitude: f64) -> Result<(), TuneError>;

    /// The telemetry samples received since the previous call, oldest first; empty when
    /// none came. Must not block beyond draining what the socket already holds. The tuner
    /// draws at most a few thousand per window, so decimating to 10-50 Hz is fine.
    fn poll(&mut self) -> Vec<TraceSample>;

    /// The figures of the step test that finished since the previous call, once; `None`
    /// otherwise.
    fn step_report(&mut self) -> Option<StepReport>;
}
