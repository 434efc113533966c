//! `groundctl tune`: a terminal tuner for one simulator's loops.
//!
//! It shows the live traces (position and heading error, tension against its command,
//! thrust, valve duty and air left) over a sliding window, the parameters of one loop at a
//! time with their unit and range, and the figures of the last two step tests side by side;
//! the operator edits a parameter, runs a step test of the loop's kind and saves the gains.
//!
//! - [`TuneLink`]: what the tuner needs from a simulator; the station implements it over the
//!   MAVLink link, [`fake::FakeLink`] in memory for tests;
//! - [`App`]: the state and the keys, pure (no terminal);
//! - [`ui::draw`]: the screen; [`ui::render_text`] draws it on a test terminal as text;
//! - [`run`]: the terminal loop.
//!
//! `docs/tuner.md` describes the screen and the keys.

pub mod app;
pub mod fake;
pub mod link;
pub mod station_link;
pub mod ui;

pub use app::{App, Key, Loop, Mode, StepPair, StepRecord, Tone};
pub use link::{ParamRow, StepKind, StepReport, TraceSample, TuneError, TuneLink};
pub use station_link::StationTuneLink;

use crossterm::event::{self, Event};
use crossterm::terminal::{
    EnterAlternateScreen, LeaveAlternateScreen, disable_raw_mode, enable_raw_mode,
};
use crossterm::{cursor, execute};
use ratatui::Terminal;
use ratatui::backend::CrosstermBackend;
use std::io::{Stdout, stdout};
use std::sync::Once;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// How [`run`] behaves.
#[derive(Debug, Clone)]
pub struct TuneOptions {
    /// The traces' sliding window, s.
    pub window_s: f64,
    /// How often the link is polled and the screen redrawn when no key comes.
    pub period: Duration,
}

impl Default for TuneOptions {
    fn default() -> Self {
        TuneOptions {
            window_s: 30.0,
            period: Duration::from_millis(100),
        }
    }
}

/// Run the tuner on this terminal until the operator quits.
///
/// The terminal is put in raw mode on the alternate screen and given back as it was on
/// every way out: a normal quit, an error (returned), or a panic (the panic hook restores it
/// before the message is printed, so the message is readable).
pub fn run<L: TuneLink>(mut link: L, options: &TuneOptions) -> Result<(), TuneError> {
    let mut screen = Screen::enter()?;
    let mut app = App::new(&mut link, options.window_s);
    let period = options.period.max(Duration::from_millis(10));
    loop {
        app.pump(&mut link);
        screen.terminal.draw(|f| ui::draw(f, &app))?;
        if app.should_quit() {
            return Ok(());
        }
        // Wait for a key until the next tick; redraw at once after one so typing feels direct.
        let deadline = Instant::now() + period;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() || !event::poll(left)? {
                break;
            }
            match event::read()? {
                Event::Key(k) => {
                    if let Some(key) = Key::from_event(&k) {
                        app.handle_key(key, &mut link);
                        break;
                    }
                }
                Event::Resize(..) => break,
                _ => {}
            }
        }
    }
}

/// True while this process has the terminal in raw mode on the alternate screen.
static ACTIVE: AtomicBool = AtomicBool::new(false);

/// Give the terminal back; does nothing when it was not taken (or was given back already).
fn restore_terminal() {
    if ACTIVE.swap(false, Ordering::SeqCst) {
        // Nothing useful can be done if restoring fails: the process is leaving the screen.
        let _ = disable_raw_mode();
        let _ = execute!(stdout(), LeaveAlternateScreen, cursor::Show);
    }
}

/// The terminal while the tuner owns it; dropping it restores the terminal.
struct Screen {
    terminal: Terminal<CrosstermBackend<Stdout>>,
}

impl Screen {
    fn enter() -> Result<Screen, TuneError> {
        static HOOK: Once = Once::new();
        HOOK.call_once(|| {
            let previous = std::panic::take_hook();
            std::panic::set_hook(Box::new(move |info| {
                restore_terminal();
                previous(info);
            }));
        });
        enable_raw_mode()?;
        ACTIVE.store(true, Ordering::SeqCst);
        // From here a failure must still give the terminal back.
        let entered = execute!(stdout(), EnterAlternateScreen)
            .and_then(|()| Terminal::new(CrosstermBackend::new(stdout())));
        match entered {
            Ok(terminal) => Ok(Screen { terminal }),
            Err(e) => {
                restore_terminal();
                Err(e.into())
            }
        }
    }
}

impl Drop for Screen {
    fn drop(&mut self) {
        restore_terminal();
    }
}

impl std::fmt::Debug for Screen {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Screen")
    }
}
