//! The testbed's plot helpers: PNG figures on [plotters] with one look across the workspace.
//!
//! A [`Figure`] is one PNG: a size, an optional title and one or more [`Chart`] panels laid
//! out in a grid (stacked rows by default). A [`Chart`] is one set of axes: a caption, axis
//! labels, [`Line`]s with legend labels, optional marker lines, boxes and named rows, and
//! ranges that come from the data unless given. [`Figure::draw`] sets up the bitmap backend,
//! draws, writes the file and reports any failure as a [`PlotError`] naming the file.
//!
//! - Time series: [`Line::time_series`] zips times with values (scaled, e.g. m to mm).
//! - Trajectories: [`Line::xy`] and [`Chart::equal_aspect`], so a circle stays round.
//! - Gaps: a non-finite value breaks a line (no segment is drawn across it).
//! - Ranges: [`Range::of`] the finite data, [`Range::padded`] by a fraction with a floor for
//!   flat data; a chart can fit its y range to a subset ([`Chart::y_fit`]), include zero, or
//!   take fixed ranges.
//! - Anything else: [`draw_custom`] gives the backend set-up and error mapping around a
//!   closure that draws on the plotters drawing area, and [`draw_chart`] draws one chart into
//!   any area of it.
//!
//! ```no_run
//! use plot_kit::{Chart, Figure, Line, colours};
//! let t = [0.0, 1.0, 2.0, 3.0];
//! let err_m = [0.010, 0.004, f64::NAN, 0.001];
//! Figure::new((1200, 600))
//!     .panel(
//!         Chart::new("simulator 1: position error")
//!             .x_label("time (s)")
//!             .y_label("mm")
//!             .line(Line::time_series("error", colours::SERIES[0], &t, &err_m, 1e3)),
//!     )
//!     .draw(std::path::Path::new("out/error.png"))?;
//! # Ok::<(), plot_kit::PlotError>(())
//! ```
#![warn(missing_docs)]

use plotters::coord::Shift;
use plotters::prelude::*;
use std::fmt;
use std::path::{Path, PathBuf};

pub use plotters;
pub use plotters::style::RGBColor;

/// The bitmap drawing area every figure is drawn on.
pub type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

/// What a drawing closure returns: any plotters error, boxed.
pub type DrawResult = Result<(), Box<dyn std::error::Error>>;

/// Colours used across the testbed's plots.
pub mod colours {
    use plotters::style::RGBColor;

    /// Lines in order: blue, red, green, orange, purple, brown (matplotlib's tab10 start).
    pub const SERIES: [RGBColor; 6] = [
        RGBColor(31, 119, 180),
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
        RGBColor(255, 127, 14),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
    ];
    /// Reference lines, set-points and markers.
    pub const BLACK: RGBColor = RGBColor(0, 0, 0);
    /// Faint guides.
    pub const GREY: RGBColor = RGBColor(128, 128, 128);

    /// Colour `i` of [`SERIES`], wrapping round (simulator j, thruster k, ...).
    pub fn series(i: usize) -> RGBColor {
        SERIES[i % SERIES.len()]
    }
}

/// A figure that could not be drawn or written: which file, and why.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("drawing {}: {reason}", path.display())]
pub struct PlotError {
    /// The PNG being drawn.
    pub path: PathBuf,
    /// What plotters (or the file system) said.
    pub reason: String,
}

impl PlotError {
    /// A mapper for `map_err`: any displayable error becomes a `PlotError` for `path`.
    pub fn at<E: fmt::Display>(path: &Path) -> impl FnOnce(E) -> PlotError + '_ {
        move |e| PlotError {
            path: path.to_path_buf(),
            reason: e.to_string(),
        }
    }
}

/// A closed interval of one axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Range {
    /// Lower end.
    pub lo: f64,
    /// Upper end.
    pub hi: f64,
}

impl Range {
    /// `lo..hi` as given.
    pub fn new(lo: f64, hi: f64) -> Self {
        Range { lo, hi }
    }

    /// The smallest range holding every finite value; `None` when there is none.
    ///
    /// ```
    /// use plot_kit::Range;
    /// assert_eq!(Range::of([3.0, f64::NAN, -1.0, 2.0]), Some(Range::new(-1.0, 3.0)));
    /// assert_eq!(Range::of([f64::INFINITY]), None);
    /// ```
    pub fn of(values: impl IntoIterator<Item = f64>) -> Option<Range> {
        values
            .into_iter()
            .filter(|v| v.is_finite())
            .fold(None, |r: Option<Range>, v| {
                Some(match r {
                    None => Range::new(v, v),
                    Some(r) => Range::new(r.lo.min(v), r.hi.max(v)),
                })
            })
    }

    /// Widened by `fraction` of its width at each end; a range narrower than 1e-12 is
    /// instead widened to `flat_half_width` either side of its middle, so flat data still
    /// gets an axis.
    ///
    /// ```
    /// use plot_kit::Range;
    /// assert_eq!(Range::new(0.0, 10.0).padded(0.05, 1.0), Range::new(-0.5, 10.5));
    /// assert_eq!(Range::new(2.0, 2.0).padded(0.05, 1.0), Range::new(1.0, 3.0));
    /// ```
    pub fn padded(self, fraction: f64, flat_half_width: f64) -> Range {
        let width = self.hi - self.lo;
        if width < 1e-12 {
            let c = (self.lo + self.hi) / 2.0;
            return Range::new(c - flat_half_width, c + flat_half_width);
        }
        Range::new(self.lo - width * fraction, self.hi + width * fraction)
    }

    /// Extended to hold `v`.
    pub fn including(self, v: f64) -> Range {
        Range::new(self.lo.min(v), self.hi.max(v))
    }

    /// hi - lo.
    pub fn width(self) -> f64 {
        self.hi - self.lo
    }

    /// The middle.
    pub fn centre(self) -> f64 {
        (self.lo + self.hi) / 2.0
    }
}

/// How a line is drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Stroke {
    /// A solid line this many pixels wide.
    Solid(u32),
    /// A dashed line: width, dash length and gap, px.
    Dashed {
        /// Line width, px.
        width: u32,
        /// Dash length, px.
        dash: u32,
        /// Gap between dashes, px.
        gap: u32,
    },
    /// A dot at every `every`-th point, filled, of this radius in px.
    Dots {
        /// Draw every n-th point.
        every: usize,
        /// Dot radius, px.
        radius: u32,
    },
}

/// One curve: label for the legend (none for an unlabelled guide), colour, stroke, points.
#[derive(Debug, Clone, PartialEq)]
pub struct Line {
    /// Legend label; `None` keeps the line out of the legend.
    pub label: Option<String>,
    /// Colour.
    pub colour: RGBColor,
    /// Opacity, 0 to 1.
    pub opacity: f64,
    /// How it is drawn.
    pub stroke: Stroke,
    /// The points in drawing order; a non-finite coordinate breaks the line there.
    pub points: Vec<(f64, f64)>,
}

impl Line {
    /// A labelled solid line, 1 px wide.
    pub fn new(
        label: impl Into<String>,
        colour: RGBColor,
        points: impl IntoIterator<Item = (f64, f64)>,
    ) -> Self {
        Line {
            label: Some(label.into()),
            ..Line::unlabelled(colour, points)
        }
    }

    /// A line kept out of the legend (a reference path, a guide).
    pub fn unlabelled(colour: RGBColor, points: impl IntoIterator<Item = (f64, f64)>) -> Self {
        Line {
            label: None,
            colour,
            opacity: 1.0,
            stroke: Stroke::Solid(1),
            points: points.into_iter().collect(),
        }
    }

    /// `values[i] * scale` against `t[i]` (the shorter slice sets the length).
    ///
    /// ```
    /// use plot_kit::{Line, colours};
    /// let l = Line::time_series("error", colours::BLACK, &[0.0, 0.1], &[0.002, 0.001], 1e3);
    /// assert_eq!(l.points, vec![(0.0, 2.0), (0.1, 1.0)]);
    /// ```
    pub fn time_series(
        label: impl Into<String>,
        colour: RGBColor,
        t: &[f64],
        values: &[f64],
        scale: f64,
    ) -> Self {
        Line::new(
            label,
            colour,
            t.iter().zip(values).map(|(t, v)| (*t, v * scale)),
        )
    }

    /// `(x[i], y[i])`: a path on the floor.
    pub fn xy(label: impl Into<String>, colour: RGBColor, x: &[f64], y: &[f64]) -> Self {
        Line::new(label, colour, x.iter().copied().zip(y.iter().copied()))
    }

    /// Solid, `px` wide.
    pub fn width(mut self, px: u32) -> Self {
        self.stroke = Stroke::Solid(px);
        self
    }

    /// Dashed, 1 px wide, 6 px dashes with 4 px gaps.
    pub fn dashed(mut self) -> Self {
        self.stroke = Stroke::Dashed {
            width: 1,
            dash: 6,
            gap: 4,
        };
        self
    }

    /// Dots of `radius_px` at every `every`-th point.
    pub fn dots(mut self, every: usize, radius_px: u32) -> Self {
        self.stroke = Stroke::Dots {
            every: every.max(1),
            radius: radius_px,
        };
        self
    }

    /// Drawn at `opacity` (0 transparent, 1 opaque).
    pub fn faded(mut self, opacity: f64) -> Self {
        self.opacity = opacity.clamp(0.0, 1.0);
        self
    }

    /// The runs of finite points between gaps.
    ///
    /// ```
    /// use plot_kit::{Line, colours};
    /// let l = Line::unlabelled(colours::BLACK, [(0.0, 1.0), (1.0, f64::NAN), (2.0, 3.0), (3.0, 4.0)]);
    /// assert_eq!(l.segments(), vec![&[(0.0, 1.0)][..], &[(2.0, 3.0), (3.0, 4.0)][..]]);
    /// ```
    pub fn segments(&self) -> Vec<&[(f64, f64)]> {
        self.points
            .split(|(x, y)| !(x.is_finite() && y.is_finite()))
            .filter(|s| !s.is_empty())
            .collect()
    }

    fn style(&self, width: u32) -> ShapeStyle {
        ShapeStyle::from(self.colour.mix(self.opacity)).stroke_width(width)
    }
}

/// Where a chart's legend sits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LegendPosition {
    /// Top left corner.
    UpperLeft,
    /// Top right corner.
    UpperRight,
    /// Bottom left corner.
    LowerLeft,
    /// Bottom right corner.
    LowerRight,
    /// Middle of the right side.
    MiddleRight,
}

impl From<LegendPosition> for SeriesLabelPosition {
    fn from(p: LegendPosition) -> Self {
        match p {
            LegendPosition::UpperLeft => SeriesLabelPosition::UpperLeft,
            LegendPosition::UpperRight => SeriesLabelPosition::UpperRight,
            LegendPosition::LowerLeft => SeriesLabelPosition::LowerLeft,
            LegendPosition::LowerRight => SeriesLabelPosition::LowerRight,
            LegendPosition::MiddleRight => SeriesLabelPosition::MiddleRight,
        }
    }
}

/// Sizes and fonts. [`Style::default`] is a single full-figure chart; [`Style::panel`] suits
/// three or more stacked panels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Style {
    /// Font family of every text.
    pub font: &'static str,
    /// The figure title's size, px.
    pub title_px: u32,
    /// A chart caption's size, px.
    pub caption_px: u32,
    /// Margin round each chart, px.
    pub margin_px: u32,
    /// Height of the x-axis label area, px.
    pub x_label_area_px: u32,
    /// Width of the y-axis label area, px.
    pub y_label_area_px: u32,
    /// Length of a legend's line sample, px.
    pub legend_sample_px: i32,
    /// Fraction of the y range added above and below the data.
    pub y_pad: f64,
}

impl Default for Style {
    fn default() -> Self {
        Style {
            font: "sans-serif",
            title_px: 24,
            caption_px: 22,
            margin_px: 12,
            x_label_area_px: 36,
            y_label_area_px: 64,
            legend_sample_px: 20,
            y_pad: 0.05,
        }
    }
}

impl Style {
    /// Tighter margins and a smaller caption, for stacked panels.
    pub fn panel() -> Self {
        Style {
            caption_px: 18,
            margin_px: 8,
            x_label_area_px: 30,
            legend_sample_px: 16,
            ..Style::default()
        }
    }
}

/// Filled boxes in data coordinates: `[(x0, y0), (x1, y1)]` corners, one colour.
#[derive(Debug, Clone, PartialEq)]
pub struct Boxes {
    /// Fill colour.
    pub colour: RGBColor,
    /// Opposite corners of each box.
    pub corners: Vec<[(f64, f64); 2]>,
}

/// One set of axes.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Chart {
    caption: String,
    x_label: String,
    y_label: String,
    lines: Vec<Line>,
    boxes: Vec<Boxes>,
    vlines: Vec<(f64, RGBColor)>,
    x_range: Option<Range>,
    y_range: Option<Range>,
    y_fit: Option<Range>,
    include_zero: bool,
    equal_aspect: bool,
    row_names: Option<Vec<String>>,
    legend: Option<LegendPosition>,
}

impl Chart {
    /// A chart with this caption, ranges from its data, and the legend at the upper right.
    pub fn new(caption: impl Into<String>) -> Self {
        Chart {
            caption: caption.into(),
            legend: Some(LegendPosition::UpperRight),
            ..Chart::default()
        }
    }

    /// The x axis label ("time (s)").
    pub fn x_label(mut self, label: impl Into<String>) -> Self {
        self.x_label = label.into();
        self
    }

    /// The y axis label (a unit: "mm").
    pub fn y_label(mut self, label: impl Into<String>) -> Self {
        self.y_label = label.into();
        self
    }

    /// Add a line.
    pub fn line(mut self, line: Line) -> Self {
        self.lines.push(line);
        self
    }

    /// Add lines.
    pub fn lines(mut self, lines: impl IntoIterator<Item = Line>) -> Self {
        self.lines.extend(lines);
        self
    }

    /// Add filled boxes (on-time bars, event spans).
    pub fn boxes(mut self, boxes: Boxes) -> Self {
        self.boxes.push(boxes);
        self
    }

    /// A faint vertical marker line at `x` across the whole y range (a settling time).
    pub fn vline(mut self, x: f64, colour: RGBColor) -> Self {
        self.vlines.push((x, colour));
        self
    }

    /// A fixed x range instead of the data's.
    pub fn x_range(mut self, lo: f64, hi: f64) -> Self {
        self.x_range = Some(Range::new(lo, hi));
        self
    }

    /// A fixed y range instead of the data's (no padding).
    pub fn y_range(mut self, lo: f64, hi: f64) -> Self {
        self.y_range = Some(Range::new(lo, hi));
        self
    }

    /// Fit the y range to these values (padded) rather than to every line: e.g. only the
    /// settled part, so an initial transient does not flatten the plot. Ignored when no
    /// value is finite.
    pub fn y_fit(mut self, values: impl IntoIterator<Item = f64>) -> Self {
        self.y_fit = Range::of(values);
        self
    }

    /// Keep zero inside the y range.
    pub fn include_zero(mut self) -> Self {
        self.include_zero = true;
        self
    }

    /// Same scale on both axes: the ranges are widened about their middles until a metre is
    /// as long in x as in y on this chart's plotting area.
    pub fn equal_aspect(mut self) -> Self {
        self.equal_aspect = true;
        self
    }

    /// One named row per entry, from the bottom: y runs 0..n and each name labels the middle
    /// of its row (row i spans i..i+1). For per-thruster or per-valve timelines.
    pub fn rows(mut self, names: impl IntoIterator<Item = impl Into<String>>) -> Self {
        let names: Vec<String> = names.into_iter().map(Into::into).collect();
        self.y_range = Some(Range::new(0.0, names.len().max(1) as f64));
        self.row_names = Some(names);
        self
    }

    /// Where the legend sits; `None` draws no legend.
    pub fn legend(mut self, position: Option<LegendPosition>) -> Self {
        self.legend = position;
        self
    }

    /// The ranges this chart is drawn with, on a plotting area `plot_px` pixels wide and
    /// high (which only matters with [`Chart::equal_aspect`]).
    ///
    /// ```
    /// use plot_kit::{Chart, Line, Range, Style, colours};
    /// let c = Chart::new("").line(Line::new("a", colours::BLACK, [(0.0, 0.0), (10.0, 2.0)]));
    /// let (x, y) = c.ranges((100, 100), &Style::default());
    /// assert_eq!(x, Range::new(0.0, 10.0));
    /// assert!((y.lo + 0.1).abs() < 1e-12 && (y.hi - 2.1).abs() < 1e-12);
    /// let (x, y) = c.equal_aspect().ranges((200, 100), &Style::default());
    /// assert!((x.width() - 2.0 * y.width()).abs() < 1e-9 && x.width() >= 10.0);
    /// ```
    pub fn ranges(&self, plot_px: (u32, u32), style: &Style) -> (Range, Range) {
        let points = || self.lines.iter().flat_map(|l| l.points.iter());
        let box_points = || {
            self.boxes
                .iter()
                .flat_map(|b| b.corners.iter().flat_map(|c| c.iter()))
        };
        let mut x = self.x_range.unwrap_or_else(|| {
            let r = Range::of(points().chain(box_points()).map(|p| p.0))
                .unwrap_or(Range::new(0.0, 1.0));
            if r.width() < 1e-12 {
                Range::new(r.lo, r.lo + 1.0)
            } else {
                r
            }
        });
        let mut y = self.y_range.unwrap_or_else(|| {
            let data = self
                .y_fit
                .or_else(|| Range::of(points().chain(box_points()).map(|p| p.1)));
            let mut r = match data {
                Some(r) => r.padded(style.y_pad, 1.0),
                None => Range::new(0.0, 1.0),
            };
            if self.include_zero {
                r = r.including(0.0);
            }
            r
        });
        if self.equal_aspect && plot_px.0 > 0 && plot_px.1 > 0 {
            let aspect = f64::from(plot_px.0) / f64::from(plot_px.1);
            let half_y = (y.width() / 2.0).max(x.width() / 2.0 / aspect);
            let half_x = half_y * aspect;
            x = Range::new(x.centre() - half_x, x.centre() + half_x);
            y = Range::new(y.centre() - half_y, y.centre() + half_y);
        }
        (x, y)
    }
}

/// The plotting area left inside `area_px` once the caption, label areas and margins are
/// taken off: what [`Chart::equal_aspect`] keeps square.
fn plot_area_px(area_px: (u32, u32), style: &Style, captioned: bool) -> (u32, u32) {
    let caption = if captioned { style.caption_px + 10 } else { 0 };
    (
        area_px
            .0
            .saturating_sub(2 * style.margin_px + style.y_label_area_px),
        area_px
            .1
            .saturating_sub(2 * style.margin_px + style.x_label_area_px + caption),
    )
}

/// Draw `chart` into `area` (a whole figure or one panel of it).
pub fn draw_chart<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    chart: &Chart,
    style: &Style,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let (x, y) = chart.ranges(
        plot_area_px(area.dim_in_pixel(), style, !chart.caption.is_empty()),
        style,
    );
    let mut builder = ChartBuilder::on(area);
    if !chart.caption.is_empty() {
        builder.caption(&chart.caption, (style.font, style.caption_px));
    }
    let mut c = builder
        .margin(style.margin_px)
        .x_label_area_size(style.x_label_area_px)
        .y_label_area_size(style.y_label_area_px)
        .build_cartesian_2d(x.lo..x.hi, y.lo..y.hi)?;
    let row_label = |v: &f64| -> String {
        // Labels at the middle of each row only.
        let names = chart.row_names.as_deref().unwrap_or_default();
        if (v.fract() - 0.5).abs() > 1e-6 || *v < 0.0 {
            return String::new();
        }
        names.get(v.floor() as usize).cloned().unwrap_or_default()
    };
    let mut mesh = c.configure_mesh();
    mesh.x_desc(chart.x_label.as_str())
        .y_desc(chart.y_label.as_str());
    if let Some(names) = &chart.row_names {
        // Half-row steps, so each name can sit at the middle of its row.
        mesh.y_labels(2 * names.len() + 1)
            .y_label_formatter(&row_label);
    }
    mesh.draw()?;
    for b in &chart.boxes {
        let colour = b.colour;
        c.draw_series(
            b.corners
                .iter()
                .map(|corners| Rectangle::new(*corners, colour.filled())),
        )?;
    }
    for &(vx, colour) in &chart.vlines {
        c.draw_series(LineSeries::new(
            [(vx, y.lo), (vx, y.hi)],
            ShapeStyle::from(colour.mix(0.4)).stroke_width(1),
        ))?;
    }
    let mut labelled = false;
    for line in &chart.lines {
        let mut first = true;
        for segment in line.segments() {
            let points = segment.iter().copied();
            let annotation = match line.stroke {
                Stroke::Solid(w) => c.draw_series(LineSeries::new(points, line.style(w)))?,
                Stroke::Dashed { width, dash, gap } => {
                    c.draw_series(DashedLineSeries::new(points, dash, gap, line.style(width)))?
                }
                Stroke::Dots { every, radius } => {
                    let fill = line.colour.mix(line.opacity).filled();
                    c.draw_series(
                        points
                            .step_by(every)
                            .map(move |p| Circle::new(p, radius, fill)),
                    )?
                }
            };
            if let (true, Some(label)) = (first, &line.label) {
                let legend_style = match line.stroke {
                    Stroke::Solid(w) | Stroke::Dashed { width: w, .. } => line.style(w),
                    Stroke::Dots { .. } => line.style(2),
                };
                let len = style.legend_sample_px;
                annotation
                    .label(label.as_str())
                    .legend(move |(x, y)| PathElement::new([(x, y), (x + len, y)], legend_style));
                labelled = true;
            }
            first = false;
        }
    }
    if let (true, Some(position)) = (labelled, chart.legend) {
        c.configure_series_labels()
            .position(position.into())
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
    }
    Ok(())
}

/// One PNG: a size, an optional title, and its panels in a grid.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    size: (u32, u32),
    title: Option<String>,
    style: Style,
    panels: Vec<Chart>,
    columns: usize,
}

impl Figure {
    /// An empty figure of `size` pixels (width, height), default style, one column.
    pub fn new(size: (u32, u32)) -> Self {
        Figure {
            size,
            title: None,
            style: Style::default(),
            panels: Vec::new(),
            columns: 1,
        }
    }

    /// A title above every panel.
    pub fn title(mut self, title: impl Into<String>) -> Self {
        self.title = Some(title.into());
        self
    }

    /// The sizes and fonts.
    pub fn style(mut self, style: Style) -> Self {
        self.style = style;
        self
    }

    /// Add a panel; panels fill the grid row by row.
    pub fn panel(mut self, chart: Chart) -> Self {
        self.panels.push(chart);
        self
    }

    /// Add panels.
    pub fn panels(mut self, charts: impl IntoIterator<Item = Chart>) -> Self {
        self.panels.extend(charts);
        self
    }

    /// Lay the panels out in `columns` columns (rows as many as needed).
    pub fn columns(mut self, columns: usize) -> Self {
        self.columns = columns.max(1);
        self
    }

    /// Draw and write the PNG at `path` (its directory must exist).
    pub fn draw(&self, path: &Path) -> Result<(), PlotError> {
        draw_custom(path, self.size, |root| {
            let area = match &self.title {
                Some(t) => root.titled(t, (self.style.font, self.style.title_px))?,
                None => root.clone(),
            };
            let rows = self.panels.len().div_ceil(self.columns).max(1);
            let areas = area.split_evenly((rows, self.columns));
            for (a, chart) in areas.iter().zip(&self.panels) {
                draw_chart(a, chart, &self.style)?;
            }
            Ok(())
        })
    }
}

/// A white `size` bitmap for `path`, handed to `draw`, then written: the set-up and error
/// mapping for a plot the [`Figure`] model does not cover.
pub fn draw_custom(
    path: &Path,
    size: (u32, u32),
    draw: impl FnOnce(&Area<'_>) -> DrawResult,
) -> Result<(), PlotError> {
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(PlotError::at(path))?;
    draw(&root).map_err(PlotError::at(path))?;
    root.present().map_err(PlotError::at(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_a_two_panel_png_with_gaps_and_an_equal_aspect_trajectory() {
        let dir = tempfile::tempdir().expect("temp dir");
        let t: Vec<f64> = (0..200).map(|k| f64::from(k) * 0.05).collect();
        let mut v: Vec<f64> = t.iter().map(|t| (t * 2.0).sin()).collect();
        v[50] = f64::NAN;
        let ring: Vec<(f64, f64)> = t.iter().map(|t| (t.cos(), t.sin())).collect();
        let path = dir.path().join("figure.png");
        Figure::new((640, 480))
            .title("plot-kit self-test")
            .style(Style::panel())
            .panel(
                Chart::new("time series")
                    .x_label("time (s)")
                    .y_label("m")
                    .line(Line::time_series("sin", colours::series(0), &t, &v, 1.0).width(2))
                    .line(Line::new("zero", colours::BLACK, [(0.0, 0.0), (10.0, 0.0)]).dashed())
                    .vline(2.0, colours::BLACK)
                    .include_zero(),
            )
            .panel(
                Chart::new("trajectory")
                    .equal_aspect()
                    .line(Line::new("ring", colours::series(1), ring.clone()))
                    .line(
                        Line::unlabelled(colours::series(2), ring)
                            .dots(10, 2)
                            .faded(0.5),
                    ),
            )
            .panel(
                Chart::new("rows")
                    .rows(["a", "b"])
                    .boxes(Boxes {
                        colour: colours::series(3),
                        corners: vec![[(0.0, 0.05), (1.0, 0.95)], [(2.0, 1.05), (3.0, 1.5)]],
                    })
                    .legend(None),
            )
            .columns(2)
            .draw(&path)
            .expect("drawn");
        let bytes = std::fs::read(&path).expect("written");
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        assert!(bytes.len() > 1000, "{} bytes", bytes.len());
    }

    #[test]
    fn a_failure_names_the_file() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("no such dir").join("x.png");
        let e = Figure::new((100, 100))
            .panel(Chart::new("x"))
            .draw(&path)
            .expect_err("directory is missing");
        assert_eq!(e.path, path);
        assert!(!e.reason.is_empty());
    }

    #[test]
    fn ranges_fit_the_chosen_values_and_flat_data_gets_an_axis() {
        let style = Style::default();
        let c = Chart::new("")
            .line(Line::new(
                "a",
                colours::BLACK,
                [(0.0, 100.0), (1.0, 2.0), (2.0, 4.0)],
            ))
            .y_fit([2.0, 4.0]);
        let (x, y) = c.ranges((100, 100), &style);
        assert_eq!(x, Range::new(0.0, 2.0));
        assert!((y.lo - 1.9).abs() < 1e-12 && (y.hi - 4.1).abs() < 1e-12);
        let flat = Chart::new("").line(Line::new("a", colours::BLACK, [(3.0, 5.0)]));
        let (x, y) = flat.ranges((100, 100), &style);
        assert_eq!((x, y), (Range::new(3.0, 4.0), Range::new(4.0, 6.0)));
        let empty = Chart::new("").include_zero();
        assert_eq!(
            empty.ranges((100, 100), &style),
            (Range::new(0.0, 1.0), Range::new(0.0, 1.0))
        );
    }
}
