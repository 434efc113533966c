//! The terminal tuner against the in-memory simulator, drawn on ratatui's TestBackend.

use ground_station::tune::fake::{FakeLink, POLL_DT_S, STEP_DURATION_S};
use ground_station::tune::ui::render_text;
use ground_station::tune::{App, Key, Loop, Mode, StepKind, Tone};

fn start() -> (App, FakeLink) {
    let mut link = FakeLink::new();
    let mut app = App::new(&mut link, 30.0);
    // A few seconds of telemetry so the charts have something.
    for _ in 0..40 {
        app.pump(&mut link);
    }
    (app, link)
}

fn keys(app: &mut App, link: &mut FakeLink, keys: &[Key]) {
    for k in keys {
        app.handle_key(*k, link);
    }
}

fn type_str(app: &mut App, link: &mut FakeLink, s: &str) {
    for c in s.chars() {
        app.handle_key(Key::Char(c), link);
    }
}

/// Poll until the fake's step test has reported (bounded, so a lost report fails the test
/// rather than hanging it).
fn pump_until_report(app: &mut App, link: &mut FakeLink) {
    let polls = (STEP_DURATION_S / POLL_DT_S) as usize + 20;
    for _ in 0..polls {
        app.pump(link);
        if app.running_step().is_none() {
            return;
        }
    }
    panic!("the step test never reported");
}

fn line_with<'a>(screen: &'a str, needle: &str) -> &'a str {
    screen
        .lines()
        .find(|l| l.contains(needle))
        .unwrap_or_else(|| panic!("no line with {needle:?} in\n{screen}"))
}

/// The words after `label` on the last line that has it: the step panel is the lowest
/// panel on the right, below the parameter table.
fn step_row(screen: &str, label: &str) -> Vec<String> {
    let line = screen
        .lines()
        .rev()
        .find(|l| l.contains(label))
        .unwrap_or_else(|| panic!("no line with {label:?} in\n{screen}"));
    let at = line.find(label).expect("label found above");
    line[at + label.len()..]
        .split_whitespace()
        .take_while(|w| *w != "│")
        .map(str::to_string)
        .collect()
}

#[test]
fn the_screen_at_120x40_has_every_panel_and_the_loop_parameters_with_unit_and_range() {
    let (app, _link) = start();
    let screen = render_text(&app, 120, 40);
    assert_eq!(screen.lines().count(), 40);
    assert!(screen.lines().all(|l| l.chars().count() <= 120));
    for title in Loop::ALL.map(|l| l.title()) {
        assert!(screen.contains(title), "tab {title} missing:\n{screen}");
    }
    for panel in [
        "groundctl tune · sim-fake",
        "Position error [m]",
        "Heading error [rad]",
        "Tension [N]",
        "Thrust [N]",
        "Valve duty",
        "air left",
        "Parameters POS_*",
        "Step test: position",
        "current",
        "previous",
    ] {
        assert!(screen.contains(panel), "{panel:?} missing:\n{screen}");
    }
    // A parameter row: name, value, unit and range on one line.
    let kp = line_with(&screen, "POS_KP");
    for part in ["1.200", "N/m", "0 .. 5"] {
        assert!(kp.contains(part), "{part:?} not on {kp:?}");
    }
    assert!(line_with(&screen, "POS_KD").contains("N·s/m"));
    // Other loops' parameters are not in this table.
    assert!(!screen.contains("ATT_KP"));
    // The status line names the simulator and the telemetry time; the help line the keys.
    assert!(line_with(&screen, "telemetry t=").contains("sim-fake"));
    let help = screen.lines().last().unwrap_or_default();
    for k in ["s: step", "w: save", "q: quit", "a: amplitude"] {
        assert!(help.contains(k), "help {help:?} lacks {k:?}");
    }
}

#[test]
fn the_traces_keep_only_the_window() {
    let mut link = FakeLink::new();
    let mut app = App::new(&mut link, 30.0);
    for _ in 0..500 {
        app.pump(&mut link);
    }
    let t = app.traces();
    let (first, last) = (t.front().map(|s| s.time_s), t.back().map(|s| s.time_s));
    let span = last.unwrap_or(0.0) - first.unwrap_or(0.0);
    assert!(span <= 30.0 && span > 29.5, "span {span}");
}

#[test]
fn tabs_choose_the_loop_whose_parameters_are_shown() {
    let (mut app, mut link) = start();
    keys(&mut app, &mut link, &[Key::Right]);
    assert_eq!(app.current_loop(), Loop::Attitude);
    let screen = render_text(&app, 120, 40);
    assert!(screen.contains("Parameters ATT_*"));
    assert!(line_with(&screen, "ATT_KD").contains("N·m·s/rad"));
    assert!(screen.contains("Step test: heading"));
    keys(&mut app, &mut link, &[Key::Left, Key::Left]);
    assert_eq!(app.current_loop(), Loop::Safety);
    let screen = render_text(&app, 120, 40);
    assert!(screen.contains("the Safety loop has no step test"));
    keys(&mut app, &mut link, &[Key::Char('s')]);
    assert!(link.step_calls.is_empty(), "a safety-loop step was sent");
}

#[test]
fn a_typed_value_is_sent_on_enter_and_the_applied_value_shown() {
    let (mut app, mut link) = start();
    // Down to POS_KI, then type over it.
    keys(&mut app, &mut link, &[Key::Down, Key::Enter]);
    type_str(&mut app, &mut link, "0.25");
    assert_eq!(
        app.mode(),
        &Mode::EditValue {
            input: "0.25".into()
        }
    );
    assert!(render_text(&app, 120, 40).contains("POS_KI = 0.25_"));
    assert!(link.set_calls.is_empty(), "sent before Enter");
    keys(&mut app, &mut link, &[Key::Enter]);
    assert_eq!(link.set_calls, vec![("POS_KI".to_string(), 0.25)]);
    assert_eq!(link.value("POS_KI"), Some(0.25));
    assert_eq!(app.mode(), &Mode::Browse);
    let screen = render_text(&app, 120, 40);
    assert!(screen.contains("POS_KI = 0.250 applied"), "{screen}");
    assert!(line_with(&screen, "POS_KI ").contains("0.250"));
}

#[test]
fn a_value_the_simulator_rounds_is_shown_as_applied_beside_the_one_asked() {
    let (mut app, mut link) = start();
    link.quantum = Some(0.25);
    type_str(&mut app, &mut link, "1.4");
    keys(&mut app, &mut link, &[Key::Enter]);
    assert_eq!(link.value("POS_KP"), Some(1.5));
    let screen = render_text(&app, 120, 40);
    assert!(
        screen.contains("POS_KP = 1.500 applied (asked 1.4)"),
        "{screen}"
    );
    assert!(line_with(&screen, "POS_KP  ").contains("1.500"));
}

#[test]
fn a_digit_starts_the_edit_and_esc_cancels_it() {
    let (mut app, mut link) = start();
    type_str(&mut app, &mut link, "3");
    keys(&mut app, &mut link, &[Key::Backspace]);
    type_str(&mut app, &mut link, "4.5");
    keys(&mut app, &mut link, &[Key::Esc]);
    assert!(link.set_calls.is_empty());
    assert_eq!(link.value("POS_KP"), Some(1.2));
    assert!(render_text(&app, 120, 40).contains("edit cancelled"));
}

#[test]
fn an_out_of_range_value_shows_the_refusal_and_keeps_the_old_value() {
    let (mut app, mut link) = start();
    keys(&mut app, &mut link, &[Key::Enter]);
    type_str(&mut app, &mut link, "99");
    keys(&mut app, &mut link, &[Key::Enter]);
    assert_eq!(link.set_calls, vec![("POS_KP".to_string(), 99.0)]);
    assert_eq!(app.message().1, Tone::Error);
    let screen = render_text(&app, 120, 40);
    assert!(
        screen.contains("POS_KP 99 refused: out of range 0 .. 5"),
        "{screen}"
    );
    assert!(line_with(&screen, "POS_KP  ").contains("1.200"));
}

#[test]
fn text_that_is_not_a_number_is_not_sent() {
    let (mut app, mut link) = start();
    keys(&mut app, &mut link, &[Key::Enter]);
    type_str(&mut app, &mut link, "1-");
    keys(&mut app, &mut link, &[Key::Enter]);
    assert!(link.set_calls.is_empty());
    assert!(matches!(app.mode(), Mode::EditValue { .. }));
    assert!(render_text(&app, 120, 40).contains("'1-' is not a number"));
}

#[test]
fn a_step_is_sent_with_the_amplitude_clamped_to_the_bound() {
    let (mut app, mut link) = start();
    // The fake's position bound is 0.3 m; ask for 5 m.
    keys(&mut app, &mut link, &[Key::Char('a')]);
    type_str(&mut app, &mut link, "5");
    keys(&mut app, &mut link, &[Key::Enter]);
    assert!(render_text(&app, 120, 40).contains("clamped to 0.3 m"));
    keys(&mut app, &mut link, &[Key::Char('s')]);
    assert_eq!(link.step_calls, vec![(StepKind::Position, 0.3)]);
    assert!(link.stepping());
    let screen = render_text(&app, 120, 40);
    assert!(
        screen.contains("running: position step of 0.3 m"),
        "{screen}"
    );
    // A second step while one runs is not sent.
    keys(&mut app, &mut link, &[Key::Char('s')]);
    assert_eq!(link.step_calls.len(), 1);
    assert!(app.message().0.contains("still running"));
}

#[test]
fn a_negative_amplitude_keeps_its_sign_when_clamped() {
    let (mut app, mut link) = start();
    keys(&mut app, &mut link, &[Key::Right, Key::Char('a')]);
    type_str(&mut app, &mut link, "-2");
    keys(&mut app, &mut link, &[Key::Enter, Key::Char('s')]);
    assert_eq!(link.step_calls, vec![(StepKind::Heading, -0.5)]);
}

#[test]
fn the_step_figures_appear_beside_the_previous_steps() {
    let (mut app, mut link) = start();
    keys(&mut app, &mut link, &[Key::Char('s')]);
    pump_until_report(&mut app, &mut link);
    let first = app
        .steps(StepKind::Position)
        .current
        .clone()
        .expect("first step recorded");
    let screen = render_text(&app, 120, 40);
    let overshoot = step_row(&screen, "overshoot %");
    assert_eq!(overshoot[0], format!("{:.1}", first.report.overshoot_pct));
    assert_eq!(overshoot[1], "-", "no previous step yet: {screen}");

    // Stiffer damping, a second step: the figures move, the first ones go to "previous".
    keys(&mut app, &mut link, &[Key::Down, Key::Down, Key::Enter]);
    type_str(&mut app, &mut link, "2.5");
    keys(&mut app, &mut link, &[Key::Enter, Key::Char('s')]);
    pump_until_report(&mut app, &mut link);
    let pair = app.steps(StepKind::Position);
    let second = pair.current.clone().expect("second step recorded");
    assert_eq!(pair.previous.as_ref(), Some(&first));
    assert!(second.report.overshoot_pct < first.report.overshoot_pct);

    let screen = render_text(&app, 120, 40);
    let head = line_with(&screen, "previous");
    assert!(head.find("current") < head.find("previous"));
    let overshoot = step_row(&screen, "overshoot %");
    assert_eq!(
        overshoot,
        vec![
            format!("{:.1}", second.report.overshoot_pct),
            format!("{:.1}", first.report.overshoot_pct)
        ],
        "{screen}"
    );
    assert_eq!(step_row(&screen, "amplitude m")[..2], ["0.150", "0.150"]);
    // The gains each step ran with, current then previous.
    assert_eq!(step_row(&screen, "POS_KD")[..2], ["2.500", "1.000"]);
    assert!(screen.contains("position step done"));
}

#[test]
fn save_asks_first_and_shows_the_path() {
    let (mut app, mut link) = start();
    keys(&mut app, &mut link, &[Key::Char('w')]);
    assert_eq!(app.mode(), &Mode::ConfirmSave);
    assert_eq!(link.saves, 0, "saved before the confirmation");
    assert!(render_text(&app, 120, 40).contains("y: save"));
    keys(&mut app, &mut link, &[Key::Char('n')]);
    assert_eq!(link.saves, 0);
    assert!(app.message().0.contains("not saved"));

    keys(&mut app, &mut link, &[Key::Char('w'), Key::Char('y')]);
    assert_eq!(link.saves, 1);
    let screen = render_text(&app, 120, 40);
    assert!(
        screen.contains("gains saved to /var/lib/testbed/gains/sim-fake.toml"),
        "{screen}"
    );
    assert!(screen.contains("saved: /var/lib/testbed/gains/sim-fake.toml"));
}

#[test]
fn q_and_ctrl_c_quit_but_q_in_an_edit_does_not() {
    let (mut app, mut link) = start();
    keys(&mut app, &mut link, &[Key::Enter, Key::Char('q')]);
    assert!(!app.should_quit());
    keys(&mut app, &mut link, &[Key::Interrupt]);
    assert!(app.should_quit());
    let (mut app, mut link) = start();
    keys(&mut app, &mut link, &[Key::Char('q')]);
    assert!(app.should_quit());
}

#[test]
fn a_simulator_without_a_reel_says_so_in_the_tension_chart() {
    let mut link = FakeLink::new();
    link.has_reel = false;
    let mut app = App::new(&mut link, 30.0);
    app.pump(&mut link);
    assert!(render_text(&app, 120, 40).contains("no reel on this simulator"));
}

#[test]
fn smaller_terminals_drop_the_charts_then_show_a_notice() {
    let (app, _link) = start();
    let screen = render_text(&app, 80, 24);
    assert!(!screen.contains("Position error"));
    assert!(line_with(&screen, "POS_KP").contains("1.200"));
    assert!(screen.contains("Step test: position"));
    assert!(screen.contains("q: quit") || screen.contains("q:"));
    let screen = render_text(&app, 30, 8);
    assert!(screen.contains("needs 40x12"), "{screen}");
    // Odd sizes draw without panicking.
    for (w, h) in [(1, 1), (40, 12), (96, 26), (200, 60), (120, 13)] {
        render_text(&app, w, h);
    }
}
