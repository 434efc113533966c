//! The tuner's screen, drawn with ratatui from an [`App`].

use super::app::{App, Loop, Mode, StepRecord, Tone, fmt_value};
use super::link::TraceSample;
use ratatui::Frame;
use ratatui::Terminal;
use ratatui::backend::TestBackend;
use ratatui::buffer::Buffer;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::{
    Axis, Block, Borders, Chart, Dataset, GraphType, Paragraph, Row, Sparkline, Table, Tabs, Wrap,
};

/// Below this the screen shows only a notice: nothing useful fits.
const MIN_WIDTH: u16 = 40;
const MIN_HEIGHT: u16 = 12;
/// The charts need this much besides the side panels; narrower or lower, they are dropped.
const CHARTS_MIN_WIDTH: u16 = 96;
const CHARTS_MIN_HEIGHT: u16 = 26;
/// The parameter table and step panel's width when the charts are beside them.
const SIDE_WIDTH: u16 = 54;
/// The step panel's rows without the gains: borders, the amplitude line, the header and six
/// figures.
const STEP_PANEL_BASE_ROWS: usize = 10;
/// The parameter table's least height: borders, header and two rows.
const PARAMS_MIN_ROWS: u16 = 5;

/// Draw the whole screen.
pub fn draw(frame: &mut Frame, app: &App) {
    let area = frame.area();
    if area.width < MIN_WIDTH || area.height < MIN_HEIGHT {
        let text = format!(
            "groundctl tune: the terminal is {}x{}, it needs {MIN_WIDTH}x{MIN_HEIGHT}. q quits.",
            area.width, area.height
        );
        frame.render_widget(Paragraph::new(text).wrap(Wrap { trim: true }), area);
        return;
    }
    let [tabs, body, message, status, help] = Layout::vertical([
        Constraint::Length(3),
        Constraint::Min(0),
        Constraint::Length(1),
        Constraint::Length(1),
        Constraint::Length(1),
    ])
    .areas(area);
    draw_tabs(frame, app, tabs);
    if body.width >= CHARTS_MIN_WIDTH && area.height >= CHARTS_MIN_HEIGHT {
        let [charts, side] =
            Layout::horizontal([Constraint::Min(0), Constraint::Length(SIDE_WIDTH)]).areas(body);
        draw_charts(frame, app, charts);
        draw_side(frame, app, side);
    } else {
        draw_side(frame, app, body);
    }
    draw_message(frame, app, message);
    draw_status(frame, app, status);
    draw_help(frame, app, help);
}

fn draw_tabs(frame: &mut Frame, app: &App, area: Rect) {
    let titles = Loop::ALL.iter().map(|l| l.title());
    let tabs = Tabs::new(titles)
        .select(app.loop_index)
        .highlight_style(Style::new().add_modifier(Modifier::BOLD | Modifier::REVERSED))
        .block(
            Block::new()
                .borders(Borders::ALL)
                .title(format!(" groundctl tune · {} ", app.simulator)),
        );
    frame.render_widget(tabs, area);
}

fn draw_charts(frame: &mut Frame, app: &App, area: Rect) {
    let [pos, hdg, ten, thr, duty] = Layout::vertical([
        Constraint::Fill(1),
        Constraint::Fill(1),
        Constraint::Fill(1),
        Constraint::Fill(1),
        Constraint::Length(3),
    ])
    .areas(area);
    let traces = app.traces();
    let newest = traces.back().map_or(0.0, |s| s.time_s);
    let series = |f: &dyn Fn(&TraceSample) -> Option<f64>| -> Vec<(f64, f64)> {
        traces
            .iter()
            .filter_map(|s| f(s).map(|v| (s.time_s - newest, v)))
            .filter(|(_, v)| v.is_finite())
            .collect()
    };
    let window = app.window_s;

    let p = series(&|s| Some(s.position_error_m));
    trace_chart(
        frame,
        pos,
        "Position error",
        "m",
        window,
        &[("", Color::Cyan, &p)],
    );
    let h = series(&|s| Some(s.heading_error_rad));
    trace_chart(
        frame,
        hdg,
        "Heading error",
        "rad",
        window,
        &[("", Color::Yellow, &h)],
    );
    let t = series(&|s| s.tension_n);
    let c = series(&|s| s.tension_cmd_n);
    if t.is_empty() && c.is_empty() && !traces.is_empty() {
        let block = Block::new().borders(Borders::ALL).title(" Tension [N] ");
        frame.render_widget(
            Paragraph::new("no reel on this simulator").block(block),
            ten,
        );
    } else {
        trace_chart(
            frame,
            ten,
            "Tension",
            "N",
            window,
            &[("tension", Color::Green, &t), ("command", Color::Gray, &c)],
        );
    }
    let th = series(&|s| Some(s.thrust_n));
    trace_chart(
        frame,
        thr,
        "Thrust",
        "N",
        window,
        &[("", Color::Magenta, &th)],
    );
    draw_duty(frame, app, duty);
}

/// One trace of a chart: its legend name (empty: none), colour and points (x s from now).
type Series<'a> = (&'a str, Color, &'a [(f64, f64)]);

/// One chart of the sliding window: x from -window to 0 s (now), y fitted to the data.
fn trace_chart(
    frame: &mut Frame,
    area: Rect,
    title: &str,
    unit: &str,
    window_s: f64,
    sets: &[Series],
) {
    let now = sets
        .first()
        .and_then(|(_, _, d)| d.last())
        .map_or("-".to_string(), |(_, v)| format!("{v:.3}"));
    let block = Block::new()
        .borders(Borders::ALL)
        .title(format!(" {title} [{unit}]  now {now} "));
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for (_, _, data) in sets {
        for (_, v) in data.iter() {
            lo = lo.min(*v);
            hi = hi.max(*v);
        }
    }
    if !lo.is_finite() || !hi.is_finite() {
        (lo, hi) = (-1.0, 1.0);
    }
    // A flat trace still needs a band to be drawn in; otherwise leave a margin above and below.
    let pad = if hi - lo < 1e-9 {
        lo.abs().max(1.0) * 0.1
    } else {
        (hi - lo) * 0.1
    };
    let (lo, hi) = (lo - pad, hi + pad);
    // Enough decimals that the three labels differ.
    let digits = (1.0 - (hi - lo).log10().floor()).clamp(0.0, 6.0) as usize;
    let datasets = sets
        .iter()
        .map(|(name, color, data)| {
            let d = Dataset::default()
                .marker(Marker::Braille)
                .graph_type(GraphType::Line)
                .style(Style::new().fg(*color))
                .data(data);
            if name.is_empty() { d } else { d.name(*name) }
        })
        .collect();
    let chart = Chart::new(datasets)
        .block(block)
        .x_axis(Axis::default().bounds([-window_s, 0.0]).labels([
            format!("-{window_s:.0} s"),
            format!("-{:.0} s", window_s / 2.0),
            "now".to_string(),
        ]))
        .y_axis(Axis::default().bounds([lo, hi]).labels([
            fmt_fig(lo, digits),
            fmt_fig((lo + hi) / 2.0, digits),
            fmt_fig(hi, digits),
        ]));
    frame.render_widget(chart, area);
}

fn draw_duty(frame: &mut Frame, app: &App, area: Rect) {
    let last = app.traces().back();
    let title = match last {
        Some(s) => format!(
            " Valve duty {:.0} %  ·  air left {:.0} % ",
            s.valve_duty * 100.0,
            s.air_left * 100.0
        ),
        None => " Valve duty  ·  air left ".to_string(),
    };
    // One bar per column, the newest at the right edge.
    let width = usize::from(area.width.saturating_sub(2));
    let duty: Vec<u64> = app
        .traces()
        .iter()
        .map(|s| (s.valve_duty.clamp(0.0, 1.0) * 100.0).round() as u64)
        .collect();
    let start = duty.len().saturating_sub(width);
    let spark = Sparkline::default()
        .block(Block::new().borders(Borders::ALL).title(title))
        .max(100)
        .style(Style::new().fg(Color::Blue))
        .data(&duty[start..]);
    frame.render_widget(spark, area);
}

fn draw_side(frame: &mut Frame, app: &App, area: Rect) {
    // The step panel gets the rows it needs (its figures and the gains of the last two
    // steps); the parameter table the rest, but never fewer than a few rows.
    let gains = app.current_loop().step_kind().map_or(0, |k| {
        let pair = app.steps(k);
        [pair.current.as_ref(), pair.previous.as_ref()]
            .into_iter()
            .flatten()
            .map(|r| r.gains.len())
            .max()
            .unwrap_or(0)
    });
    let wanted = u16::try_from(STEP_PANEL_BASE_ROWS + gains).unwrap_or(u16::MAX);
    let step_height = wanted.min(area.height.saturating_sub(PARAMS_MIN_ROWS));
    let [params, steps] = Layout::vertical([
        Constraint::Min(PARAMS_MIN_ROWS),
        Constraint::Length(step_height),
    ])
    .areas(area);
    draw_params(frame, app, params);
    draw_steps(frame, app, steps);
}

fn draw_params(frame: &mut Frame, app: &App, area: Rect) {
    let l = app.current_loop();
    let rows: Vec<Row> = app
        .loop_params()
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let selected = i == app.row;
            let value = match (&app.mode, selected) {
                (Mode::EditValue { input }, true) => format!("{input}_"),
                _ => fmt_value(p.value),
            };
            let row = Row::new([
                p.name.clone(),
                value,
                p.unit.clone(),
                format!("{} .. {}", fmt_bound(p.min), fmt_bound(p.max)),
            ]);
            if selected {
                row.style(Style::new().add_modifier(Modifier::REVERSED))
            } else {
                row
            }
        })
        .collect();
    let empty = rows.is_empty();
    let mut block = Block::new()
        .borders(Borders::ALL)
        .title(format!(" Parameters {}* ", l.prefix()));
    if let Some(path) = &app.saved_to {
        block = block.title_bottom(format!(" saved: {path} "));
    }
    if empty {
        frame.render_widget(
            Paragraph::new(format!("no {}* parameters on this simulator", l.prefix())).block(block),
            area,
        );
        return;
    }
    // Keep the selected row visible when the table is taller than its box.
    let visible = usize::from(area.height.saturating_sub(3)).max(1);
    let skip = (app.row + 1).saturating_sub(visible);
    let table = Table::new(
        rows.into_iter().skip(skip),
        [
            Constraint::Length(16),
            Constraint::Length(10),
            Constraint::Length(10),
            Constraint::Min(10),
        ],
    )
    .header(
        Row::new(["name", "value", "unit", "range"])
            .style(Style::new().add_modifier(Modifier::BOLD)),
    )
    .block(block);
    frame.render_widget(table, area);
}

/// A range's end: the shortest text that reads back as the same f32 ("0", "5", "0.05").
fn fmt_bound(v: f32) -> String {
    let short = format!("{v}");
    if short.len() <= 8 {
        short
    } else {
        fmt_value(v)
    }
}

/// A figure with `digits` decimals, without the minus of a value that rounds to zero.
fn fmt_fig(v: f64, digits: usize) -> String {
    let s = format!("{v:.digits$}");
    match s.strip_prefix('-') {
        Some(rest) if rest.chars().all(|c| c == '0' || c == '.') => rest.to_string(),
        _ => s,
    }
}

fn fmt_opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("never".to_string(), |v| fmt_fig(v, digits))
}

fn figures(r: Option<&StepRecord>) -> [String; 6] {
    match r {
        Some(StepRecord { report, .. }) => [
            fmt_fig(report.amplitude, 3),
            fmt_opt(report.rise_time_s, 2),
            fmt_fig(report.overshoot_pct, 1),
            fmt_opt(report.settling_time_s, 2),
            fmt_fig(report.steady_state_error, 4),
            fmt_fig(report.air_used * 100.0, 2),
        ],
        None => std::array::from_fn(|_| "-".to_string()),
    }
}

fn draw_steps(frame: &mut Frame, app: &App, area: Rect) {
    let l = app.current_loop();
    let Some(kind) = l.step_kind() else {
        let block = Block::new().borders(Borders::ALL).title(" Step test ");
        frame.render_widget(
            Paragraph::new(format!("the {} loop has no step test", l.title())).block(block),
            area,
        );
        return;
    };
    let unit = kind.unit();
    let block = Block::new().borders(Borders::ALL).title(format!(
        " Step test: {kind}  (bound ±{:.3} {unit}) ",
        app.bound(kind)
    ));
    let inner = block.inner(area);
    frame.render_widget(block, area);
    let [head, table_area] =
        Layout::vertical([Constraint::Length(1), Constraint::Min(0)]).areas(inner);

    let head_line = match (&app.mode, app.running_step()) {
        (Mode::EditAmplitude { input }, _) => Line::from(vec![
            Span::raw("amplitude: "),
            Span::styled(
                format!("{input}_"),
                Style::new().add_modifier(Modifier::REVERSED),
            ),
            Span::raw(format!(" {unit}")),
        ]),
        (_, Some(run)) if run.kind == kind => Line::from(Span::styled(
            format!("running: {kind} step of {} {unit}...", run.amplitude),
            Style::new().fg(Color::Yellow),
        )),
        _ => Line::from(format!("next amplitude {:.3} {unit}", app.amplitude(kind))),
    };
    frame.render_widget(Paragraph::new(head_line), head);

    let pair = app.steps(kind);
    let cur = figures(pair.current.as_ref());
    let prev = figures(pair.previous.as_ref());
    let labels = [
        format!("amplitude {unit}"),
        "rise time s".to_string(),
        "overshoot %".to_string(),
        "settling s".to_string(),
        format!("ss error {unit}"),
        "air used %".to_string(),
    ];
    let mut rows: Vec<Row> = labels
        .into_iter()
        .zip(cur)
        .zip(prev)
        .map(|((label, c), p)| Row::new([label, c, p]))
        .collect();
    // The gains each step ran with, so a change in the figures can be read against them.
    let gains_of = |r: Option<&StepRecord>, name: &str| {
        r.and_then(|r| r.gains.iter().find(|(n, _)| n == name))
            .map_or("-".to_string(), |(_, v)| fmt_value(*v))
    };
    let mut names: Vec<&str> = Vec::new();
    for r in [pair.current.as_ref(), pair.previous.as_ref()]
        .into_iter()
        .flatten()
    {
        for (n, _) in &r.gains {
            if !names.contains(&n.as_str()) {
                names.push(n);
            }
        }
    }
    for n in names {
        rows.push(
            Row::new([
                n.to_string(),
                gains_of(pair.current.as_ref(), n),
                gains_of(pair.previous.as_ref(), n),
            ])
            .style(Style::new().fg(Color::DarkGray)),
        );
    }
    let table = Table::new(
        rows,
        [
            Constraint::Length(16),
            Constraint::Length(12),
            Constraint::Length(12),
        ],
    )
    .header(Row::new(["", "current", "previous"]).style(Style::new().add_modifier(Modifier::BOLD)));
    frame.render_widget(table, table_area);
}

fn draw_message(frame: &mut Frame, app: &App, area: Rect) {
    let (text, tone) = app.message();
    let line = match &app.mode {
        Mode::EditValue { input } => {
            let name = app.selected_param().map_or("", |p| p.name.as_str());
            // A complaint about what was typed stays beside the line being edited.
            let complaint = if tone == Tone::Error { text } else { "" };
            format!("{name} = {input}_   (Enter: send, Esc: cancel)   {complaint}")
        }
        _ => text.to_string(),
    };
    let style = match (tone, &app.mode) {
        (Tone::Info | Tone::Ok, Mode::EditValue { .. }) => Style::new(),
        (Tone::Ok, _) => Style::new().fg(Color::Green),
        (Tone::Error, _) => Style::new().fg(Color::Red).add_modifier(Modifier::BOLD),
        (Tone::Info, _) => Style::new(),
    };
    frame.render_widget(Paragraph::new(line).style(style), area);
}

fn draw_status(frame: &mut Frame, app: &App, area: Rect) {
    let telemetry = match app.traces().back() {
        Some(s) => format!("telemetry t={:.1} s", s.time_s),
        None => "no telemetry yet".to_string(),
    };
    let step = match app.running_step() {
        Some(r) => format!("{} step running", r.kind),
        None => "no step running".to_string(),
    };
    let text = format!(" {} │ {telemetry} │ {step} ", app.simulator);
    frame.render_widget(
        Paragraph::new(text).style(Style::new().bg(Color::DarkGray).fg(Color::White)),
        area,
    );
}

fn draw_help(frame: &mut Frame, app: &App, area: Rect) {
    // The short form fits 80 columns.
    let wide = area.width >= 100;
    let text = match (&app.mode, wide) {
        (Mode::Browse, true) => {
            "←/→ loop  ↑/↓ parameter  Enter or digits: edit  a: amplitude  s: step  w: save  r: reload  q: quit"
        }
        (Mode::Browse, false) => {
            "←→ loop ↑↓ param Enter: edit a: amplitude s: step w: save r: reload q: quit"
        }
        (Mode::EditValue { .. } | Mode::EditAmplitude { .. }, _) => {
            "type a number  Backspace: erase  Enter: send  Esc: cancel  Ctrl-C: quit"
        }
        (Mode::ConfirmSave, _) => "y: save the gains on the simulator  any other key: cancel",
    };
    frame.render_widget(
        Paragraph::new(text).style(Style::new().fg(Color::Cyan)),
        area,
    );
}

/// The screen as plain text, one line per row with trailing blanks trimmed: the buffer's
/// symbols without their colours. For tests and for the docs' captured screens.
pub fn buffer_text(buffer: &Buffer) -> String {
    let width = usize::from(buffer.area.width).max(1);
    buffer
        .content()
        .chunks(width)
        .map(|row| {
            let line: String = row.iter().map(|c| c.symbol()).collect();
            line.trim_end().to_string()
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// Draw `app` on a `width` x `height` test terminal and return the screen as text.
pub fn render_text(app: &App, width: u16, height: u16) -> String {
    let mut terminal = match Terminal::new(TestBackend::new(width, height)) {
        Ok(t) => t,
        // TestBackend cannot fail to be created; keep the signature simple all the same.
        Err(e) => return format!("test terminal: {e}"),
    };
    if let Err(e) = terminal.draw(|f| draw(f, app)) {
        return format!("draw: {e}");
    }
    buffer_text(terminal.backend().buffer())
}
