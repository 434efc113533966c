//! The tuner's state and its keys: pure, driven by [`App::handle_key`] and [`App::pump`], so
//! the tests run it against a fake link without a terminal.

use super::link::{ParamRow, StepKind, StepReport, TraceSample, TuneError, TuneLink};
use crossterm::event::{KeyCode, KeyEvent, KeyEventKind, KeyModifiers};
use std::collections::VecDeque;

/// The loops whose parameters the tuner groups, in tab order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Loop {
    /// `POS_`: the position controller.
    Position,
    /// `ATT_`: the attitude controller.
    Attitude,
    /// `FRM_`: the formation law (Eq. 37-38).
    Formation,
    /// `TET_`: the tether outer loop (Eq. 39).
    Tether,
    /// `REEL_`: the reel's tension PID.
    Reel,
    /// `THR_`: the thruster mapping.
    Thrusters,
    /// `SAFE_`: the safety thresholds.
    Safety,
}

impl Loop {
    /// Every loop, in tab order.
    pub const ALL: [Loop; 7] = [
        Loop::Position,
        Loop::Attitude,
        Loop::Formation,
        Loop::Tether,
        Loop::Reel,
        Loop::Thrusters,
        Loop::Safety,
    ];

    /// The parameter-name prefix of the loop, `_` included.
    pub fn prefix(self) -> &'static str {
        match self {
            Loop::Position => "POS_",
            Loop::Attitude => "ATT_",
            Loop::Formation => "FRM_",
            Loop::Tether => "TET_",
            Loop::Reel => "REEL_",
            Loop::Thrusters => "THR_",
            Loop::Safety => "SAFE_",
        }
    }

    /// The tab's title.
    pub fn title(self) -> &'static str {
        match self {
            Loop::Position => "Position",
            Loop::Attitude => "Attitude",
            Loop::Formation => "Formation",
            Loop::Tether => "Tether",
            Loop::Reel => "Reel",
            Loop::Thrusters => "Thrusters",
            Loop::Safety => "Safety",
        }
    }

    /// The step test that exercises this loop; the thruster mapping and the safety
    /// thresholds have none.
    pub fn step_kind(self) -> Option<StepKind> {
        match self {
            Loop::Position | Loop::Formation => Some(StepKind::Position),
            Loop::Attitude => Some(StepKind::Heading),
            Loop::Tether | Loop::Reel => Some(StepKind::Tension),
            Loop::Thrusters | Loop::Safety => None,
        }
    }

    /// The loop a parameter belongs to, from its name's prefix.
    pub fn of(name: &str) -> Option<Loop> {
        Loop::ALL.into_iter().find(|l| name.starts_with(l.prefix()))
    }
}

/// A key, as the tuner reads it (from a crossterm event, or made up by a test).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Key {
    /// A printable character.
    Char(char),
    /// Enter.
    Enter,
    /// Escape.
    Esc,
    /// Backspace.
    Backspace,
    /// Arrow up.
    Up,
    /// Arrow down.
    Down,
    /// Arrow left.
    Left,
    /// Arrow right.
    Right,
    /// Tab.
    Tab,
    /// Shift-Tab.
    BackTab,
    /// Ctrl-C: quit from any mode.
    Interrupt,
}

impl Key {
    /// The tuner's key for a crossterm key event; `None` for releases and keys it ignores.
    pub fn from_event(event: &KeyEvent) -> Option<Key> {
        // Terminals with the kitty protocol report releases too; act on presses only.
        if event.kind == KeyEventKind::Release {
            return None;
        }
        let key = match event.code {
            KeyCode::Char('c') if event.modifiers.contains(KeyModifiers::CONTROL) => Key::Interrupt,
            KeyCode::Char(c) => Key::Char(c),
            KeyCode::Enter => Key::Enter,
            KeyCode::Esc => Key::Esc,
            KeyCode::Backspace => Key::Backspace,
            KeyCode::Up => Key::Up,
            KeyCode::Down => Key::Down,
            KeyCode::Left => Key::Left,
            KeyCode::Right => Key::Right,
            KeyCode::Tab => Key::Tab,
            KeyCode::BackTab => Key::BackTab,
            _ => return None,
        };
        Some(key)
    }
}

/// What the keys do now.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Mode {
    /// Moving through loops and parameters.
    Browse,
    /// Typing a new value for the selected parameter.
    EditValue {
        /// What was typed so far.
        input: String,
    },
    /// Typing the step amplitude of the loop's step kind.
    EditAmplitude {
        /// What was typed so far.
        input: String,
    },
    /// Asked to confirm saving the gains.
    ConfirmSave,
}

/// How the last message reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tone {
    /// Neutral information.
    Info,
    /// An action the simulator accepted.
    Ok,
    /// A refusal or a failure.
    Error,
}

/// A finished step test with the loop's gains it ran with.
#[derive(Debug, Clone, PartialEq)]
pub struct StepRecord {
    /// The simulator's figures.
    pub report: StepReport,
    /// The gains of the loop the step was started from, as they were at its start.
    pub gains: Vec<(String, f32)>,
}

/// A step test started and not reported yet.
#[derive(Debug, Clone, PartialEq)]
pub struct RunningStep {
    /// Its kind.
    pub kind: StepKind,
    /// The amplitude sent (already clamped).
    pub amplitude: f64,
    /// The gains of the loop it was started from.
    pub gains: Vec<(String, f32)>,
}

/// The latest two step tests of one kind.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StepPair {
    /// The newest.
    pub current: Option<StepRecord>,
    /// The one before it.
    pub previous: Option<StepRecord>,
}

const KINDS: [StepKind; 3] = [StepKind::Heading, StepKind::Position, StepKind::Tension];

fn kind_index(kind: StepKind) -> usize {
    match kind {
        StepKind::Heading => 0,
        StepKind::Position => 1,
        StepKind::Tension => 2,
    }
}

/// The tuner's whole state.
#[derive(Debug)]
pub struct App {
    pub(super) simulator: String,
    pub(super) params: Vec<ParamRow>,
    pub(super) loop_index: usize,
    pub(super) row: usize,
    pub(super) mode: Mode,
    pub(super) message: String,
    pub(super) tone: Tone,
    pub(super) amplitudes: [Option<f64>; 3],
    pub(super) bounds: [f64; 3],
    pub(super) running: Option<RunningStep>,
    pub(super) steps: [StepPair; 3],
    pub(super) traces: VecDeque<TraceSample>,
    pub(super) window_s: f64,
    pub(super) saved_to: Option<String>,
    pub(super) quit: bool,
}

/// The first amplitude offered for a step kind, as a fraction of the link's bound: small
/// enough that a first try with untuned gains stays well inside the safety limits.
const FIRST_AMPLITUDE_OF_BOUND: f64 = 0.5;

impl App {
    /// A tuner for `link`, its traces over the last `window_s` seconds; fetches the
    /// parameters (a failure shows on the status line and leaves the table empty).
    pub fn new<L: TuneLink>(link: &mut L, window_s: f64) -> App {
        let mut app = App {
            simulator: link.name(),
            params: Vec::new(),
            loop_index: 0,
            row: 0,
            mode: Mode::Browse,
            message: String::new(),
            tone: Tone::Info,
            amplitudes: [None; 3],
            bounds: KINDS.map(|k| link.step_bound(k)),
            running: None,
            steps: Default::default(),
            traces: VecDeque::new(),
            window_s: if window_s.is_finite() && window_s > 0.0 {
                window_s
            } else {
                30.0
            },
            saved_to: None,
            quit: false,
        };
        app.reload(link);
        app
    }

    /// The operator asked to quit.
    pub fn should_quit(&self) -> bool {
        self.quit
    }

    /// What the keys do now.
    pub fn mode(&self) -> &Mode {
        &self.mode
    }

    /// The last message and its tone.
    pub fn message(&self) -> (&str, Tone) {
        (&self.message, self.tone)
    }

    /// The loop shown.
    pub fn current_loop(&self) -> Loop {
        Loop::ALL[self.loop_index]
    }

    /// The parameters of the loop shown, in the link's order.
    pub fn loop_params(&self) -> Vec<&ParamRow> {
        let l = self.current_loop();
        self.params
            .iter()
            .filter(|p| Loop::of(&p.name) == Some(l))
            .collect()
    }

    /// The selected parameter of the loop shown.
    pub fn selected_param(&self) -> Option<&ParamRow> {
        self.loop_params().get(self.row).copied()
    }

    /// The latest two step tests of `kind`.
    pub fn steps(&self, kind: StepKind) -> &StepPair {
        &self.steps[kind_index(kind)]
    }

    /// The step test running, if any.
    pub fn running_step(&self) -> Option<&RunningStep> {
        self.running.as_ref()
    }

    /// The amplitude the next step of `kind` will be sent with: the operator's, clamped to
    /// the link's bound (in magnitude, the sign kept).
    pub fn amplitude(&self, kind: StepKind) -> f64 {
        let bound = self.bound(kind);
        let asked = self.amplitudes[kind_index(kind)].unwrap_or(bound * FIRST_AMPLITUDE_OF_BOUND);
        asked.clamp(-bound, bound)
    }

    /// The link's bound on the amplitude of `kind` (0 if it reported none usable).
    pub fn bound(&self, kind: StepKind) -> f64 {
        let b = self.bounds[kind_index(kind)];
        if b.is_finite() && b > 0.0 { b } else { 0.0 }
    }

    /// The samples within the window, oldest first.
    pub fn traces(&self) -> &VecDeque<TraceSample> {
        &self.traces
    }

    fn say(&mut self, tone: Tone, text: impl Into<String>) {
        self.tone = tone;
        self.message = text.into();
    }

    /// Fetch the parameters again.
    pub fn reload<L: TuneLink>(&mut self, link: &mut L) {
        match link.params() {
            Ok(params) => {
                let n = params.len();
                self.params = params;
                self.row = self.row.min(self.loop_params().len().saturating_sub(1));
                self.say(Tone::Info, format!("{n} parameters read"));
            }
            Err(e) => self.say(Tone::Error, format!("parameters not read: {e}")),
        }
        // The bounds come from the simulator's safety limits, which a reload may have changed.
        self.bounds = KINDS.map(|k| link.step_bound(k));
    }

    /// Take the link's new samples and a finished step's figures; call at about 10 Hz.
    pub fn pump<L: TuneLink>(&mut self, link: &mut L) {
        for s in link.poll() {
            self.traces.push_back(s);
        }
        if let Some(newest) = self.traces.back().map(|s| s.time_s) {
            while self
                .traces
                .front()
                .is_some_and(|s| s.time_s < newest - self.window_s)
            {
                self.traces.pop_front();
            }
        }
        if let Some(report) = link.step_report() {
            self.record_step(report);
        }
    }

    fn record_step(&mut self, report: StepReport) {
        let gains = match self.running.take() {
            Some(run) if run.kind == report.kind => run.gains,
            // A step nobody started from here (another station): no gains to show with it.
            other => {
                self.running = other;
                Vec::new()
            }
        };
        let text = format!(
            "{} step done: overshoot {:.1} %, settling {}",
            report.kind,
            report.overshoot_pct,
            report
                .settling_time_s
                .map_or("never".to_string(), |t| format!("{t:.2} s"))
        );
        let pair = &mut self.steps[kind_index(report.kind)];
        pair.previous = pair.current.take();
        pair.current = Some(StepRecord { report, gains });
        self.say(Tone::Ok, text);
    }

    /// Act on one key.
    pub fn handle_key<L: TuneLink>(&mut self, key: Key, link: &mut L) {
        if key == Key::Interrupt {
            self.quit = true;
            return;
        }
        match std::mem::replace(&mut self.mode, Mode::Browse) {
            Mode::Browse => self.browse_key(key, link),
            Mode::EditValue { input } => self.edit_value_key(key, input, link),
            Mode::EditAmplitude { input } => self.edit_amplitude_key(key, input),
            Mode::ConfirmSave => self.confirm_save_key(key, link),
        }
    }

    fn browse_key<L: TuneLink>(&mut self, key: Key, link: &mut L) {
        let n_loops = Loop::ALL.len();
        match key {
            Key::Right | Key::Tab | Key::Char('l') => {
                self.select_loop((self.loop_index + 1) % n_loops)
            }
            Key::Left | Key::BackTab | Key::Char('h') => {
                self.select_loop((self.loop_index + n_loops - 1) % n_loops)
            }
            Key::Down | Key::Char('j') => {
                let n = self.loop_params().len();
                if n > 0 {
                    self.row = (self.row + 1) % n;
                }
            }
            Key::Up | Key::Char('k') => {
                let n = self.loop_params().len();
                if n > 0 {
                    self.row = (self.row + n - 1) % n;
                }
            }
            Key::Enter | Key::Char('e') => self.begin_edit(String::new()),
            // Typing a number starts editing the selected value with it.
            Key::Char(c) if c.is_ascii_digit() || c == '-' || c == '.' => {
                self.begin_edit(c.to_string())
            }
            Key::Char('a') => match self.current_loop().step_kind() {
                Some(_) => {
                    self.mode = Mode::EditAmplitude {
                        input: String::new(),
                    }
                }
                None => self.no_step_here(),
            },
            Key::Char('s') => self.start_step(link),
            Key::Char('w') => {
                self.mode = Mode::ConfirmSave;
                self.say(
                    Tone::Info,
                    format!(
                        "save the applied gains on {}? y: save, any other key: no",
                        self.simulator
                    ),
                );
            }
            Key::Char('r') => self.reload(link),
            Key::Char('q') => self.quit = true,
            _ => {}
        }
    }

    fn select_loop(&mut self, index: usize) {
        self.loop_index = index;
        self.row = 0;
    }

    fn no_step_here(&mut self) {
        let l = self.current_loop();
        self.say(
            Tone::Info,
            format!("the {} loop has no step test", l.title()),
        );
    }

    fn begin_edit(&mut self, input: String) {
        if self.selected_param().is_some() {
            self.mode = Mode::EditValue { input };
        } else {
            self.say(Tone::Info, "no parameter to edit in this loop");
        }
    }

    /// Edits a number being typed; true when the key was one of its keys.
    fn edit_number(input: &mut String, key: Key) -> bool {
        match key {
            Key::Char(c) if c.is_ascii_digit() || matches!(c, '.' | '-' | '+' | 'e' | 'E') => {
                // Param values are short; a runaway key repeat must not grow the line forever.
                if input.len() < 24 {
                    input.push(c);
                }
                true
            }
            Key::Backspace => {
                input.pop();
                true
            }
            _ => false,
        }
    }

    fn edit_value_key<L: TuneLink>(&mut self, key: Key, mut input: String, link: &mut L) {
        if Self::edit_number(&mut input, key) {
            self.mode = Mode::EditValue { input };
            return;
        }
        match key {
            Key::Esc => self.say(Tone::Info, "edit cancelled"),
            Key::Enter => {
                let Some(name) = self.selected_param().map(|p| p.name.clone()) else {
                    return;
                };
                match input.trim().parse::<f32>() {
                    Ok(v) if v.is_finite() => self.send_value(link, &name, v),
                    _ => {
                        self.say(Tone::Error, format!("'{input}' is not a number"));
                        self.mode = Mode::EditValue { input };
                    }
                }
            }
            // Any other key leaves the line as it is.
            _ => self.mode = Mode::EditValue { input },
        }
    }

    fn send_value<L: TuneLink>(&mut self, link: &mut L, name: &str, value: f32) {
        match link.set_param(name, value) {
            Ok(applied) => {
                if let Some(p) = self.params.iter_mut().find(|p| p.name == name) {
                    p.value = applied;
                }
                let asked = if applied == value {
                    String::new()
                } else {
                    format!(" (asked {value})")
                };
                self.say(
                    Tone::Ok,
                    format!("{name} = {} applied{asked}", fmt_value(applied)),
                );
            }
            Err(TuneError::Refused(reason)) => {
                self.say(Tone::Error, format!("{name} {value} refused: {reason}"))
            }
            Err(e) => self.say(Tone::Error, format!("{name} not set: {e}")),
        }
    }

    fn edit_amplitude_key(&mut self, key: Key, mut input: String) {
        if Self::edit_number(&mut input, key) {
            self.mode = Mode::EditAmplitude { input };
            return;
        }
        let Some(kind) = self.current_loop().step_kind() else {
            return;
        };
        match key {
            Key::Esc => self.say(Tone::Info, "amplitude unchanged"),
            Key::Enter => match input.trim().parse::<f64>() {
                Ok(a) if a.is_finite() => {
                    self.amplitudes[kind_index(kind)] = Some(a);
                    let used = self.amplitude(kind);
                    let unit = kind.unit();
                    if used == a {
                        self.say(Tone::Info, format!("{kind} step amplitude {a} {unit}"));
                    } else {
                        self.say(
                            Tone::Info,
                            format!(
                                "{kind} step amplitude {a} {unit} clamped to {used} {unit} (the simulator's bound)"
                            ),
                        );
                    }
                }
                _ => {
                    self.say(Tone::Error, format!("'{input}' is not a number"));
                    self.mode = Mode::EditAmplitude { input };
                }
            },
            _ => self.mode = Mode::EditAmplitude { input },
        }
    }

    fn start_step<L: TuneLink>(&mut self, link: &mut L) {
        let Some(kind) = self.current_loop().step_kind() else {
            self.no_step_here();
            return;
        };
        if let Some(run) = &self.running {
            let text = format!("a {} step test is still running", run.kind);
            self.say(Tone::Error, text);
            return;
        }
        // The bound may have changed on the simulator since the last reload.
        self.bounds[kind_index(kind)] = link.step_bound(kind);
        let amplitude = self.amplitude(kind);
        if amplitude == 0.0 {
            self.say(
                Tone::Error,
                format!(
                    "no {kind} step: amplitude 0 (bound {} {})",
                    self.bound(kind),
                    kind.unit()
                ),
            );
            return;
        }
        match link.start_step(kind, amplitude) {
            Ok(()) => {
                let gains = self
                    .loop_params()
                    .iter()
                    .map(|p| (p.name.clone(), p.value))
                    .collect();
                self.running = Some(RunningStep {
                    kind,
                    amplitude,
                    gains,
                });
                self.say(
                    Tone::Ok,
                    format!("{kind} step of {amplitude} {} started", kind.unit()),
                );
            }
            Err(e) => self.say(Tone::Error, format!("{kind} step not started: {e}")),
        }
    }

    fn confirm_save_key<L: TuneLink>(&mut self, key: Key, link: &mut L) {
        if !matches!(key, Key::Char('y' | 'Y')) {
            self.say(Tone::Info, "not saved");
            return;
        }
        match link.save() {
            Ok(path) => {
                self.say(
                    Tone::Ok,
                    format!("gains saved to {path} on {}", self.simulator),
                );
                self.saved_to = Some(path);
            }
            Err(e) => self.say(Tone::Error, format!("not saved: {e}")),
        }
    }
}

/// A parameter value as the table shows it: 4 significant-ish digits, exponent when tiny
/// or huge so the column keeps its width.
pub fn fmt_value(v: f32) -> String {
    let a = v.abs();
    if a != 0.0 && !(1e-3..1e5).contains(&a) {
        format!("{v:.3e}")
    } else {
        format!("{v:.3}")
    }
}
