//! timing.png: per phase, the loop's and cyclictest's wake-up latency histograms on a
//! log count axis.

use crate::hist::Histogram;
use plot_kit::plotters::prelude::*;
use plot_kit::{PlotError, colours, draw_custom};
use std::path::Path;

/// One panel: a phase name and its two histograms.
#[derive(Debug)]
pub struct Panel<'a> {
    /// Caption.
    pub title: String,
    /// The flight loop's histogram.
    pub flight_loop: &'a Histogram,
    /// cyclictest's histogram.
    pub cyclictest: &'a Histogram,
}

/// Display bins per decade of latency: the 1 µs bins summed into log-spaced bars, so the
/// body (tens of µs) and the tail (ms) are both visible on the log latency axis.
const BARS_PER_DECADE: f64 = 40.0;
/// The latency axis starts here, µs (wake-ups under 1 µs go in the first bar).
const X_MIN_US: f64 = 1.0;

/// The 1 µs bins of `hist` summed into log-spaced bars: `(from µs, to µs, count)`.
fn log_bars(hist: &Histogram) -> Vec<(f64, f64, u64)> {
    let mut bars: Vec<(f64, f64, u64)> = Vec::new();
    for (us, count) in hist.nonzero() {
        let x = (us as f64).max(X_MIN_US);
        let k = (x.log10() * BARS_PER_DECADE).floor();
        let lo = 10f64.powf(k / BARS_PER_DECADE);
        let hi = 10f64.powf((k + 1.0) / BARS_PER_DECADE);
        match bars.last_mut() {
            Some(last) if last.0 == lo => last.2 += count,
            _ => bars.push((lo, hi, count)),
        }
    }
    bars
}

/// Draw the panels side by side: log latency axis, log count axis, the overflow as one bar
/// just past the histogram limit.
pub fn draw(path: &Path, panels: &[Panel<'_>]) -> Result<(), PlotError> {
    let limit = panels
        .iter()
        .flat_map(|p| [p.flight_loop, p.cyclictest])
        .map(|h| h.limit_us())
        .max()
        .unwrap_or(1000) as f64;
    let x_max = limit * 1.5;
    let y_max = panels
        .iter()
        .flat_map(|p| [p.flight_loop, p.cyclictest])
        .flat_map(|h| log_bars(h).into_iter().map(|b| b.2).chain([h.overflow()]))
        .max()
        .unwrap_or(1)
        .max(1) as f64;
    let width = 700 * panels.len().max(1) as u32;
    draw_custom(path, (width, 520), |root| {
        let areas = root.split_evenly((1, panels.len().max(1)));
        for (area, panel) in areas.iter().zip(panels) {
            let mut chart = ChartBuilder::on(area)
                .caption(&panel.title, ("sans-serif", 20))
                .margin(12)
                .x_label_area_size(40)
                .y_label_area_size(60)
                .build_cartesian_2d(
                    (X_MIN_US..x_max).log_scale(),
                    (0.5f64..y_max * 3.0).log_scale(),
                )?;
            chart
                .configure_mesh()
                .light_line_style(WHITE)
                .y_label_formatter(&|v| format!("{v:.0}"))
                .x_label_formatter(&|v| format!("{v:.0}"))
                .x_desc(format!(
                    "wake-up latency (µs, log; {} bars per decade; past {limit:.0} µs: overflow)",
                    BARS_PER_DECADE
                ))
                .y_desc("wake-ups (log)")
                .draw()?;
            let sides = [
                ("flight loop", panel.flight_loop, colours::SERIES[0]),
                ("cyclictest", panel.cyclictest, colours::SERIES[1]),
            ];
            for (name, hist, colour) in sides {
                let s = hist.summary();
                let label = format!(
                    "{name}: p50 {} p99 {} max {} µs{}",
                    s.p50_us,
                    s.p99_us,
                    s.max_us,
                    if s.overflow > 0 {
                        format!(", {} past {} µs", s.overflow, hist.limit_us())
                    } else {
                        String::new()
                    }
                );
                let fill = colour.mix(0.45).filled();
                let mut bars = log_bars(hist);
                if hist.overflow() > 0 {
                    bars.push((limit * 1.05, limit * 1.4, hist.overflow()));
                }
                chart
                    .draw_series(
                        bars.into_iter()
                            .map(|(lo, hi, c)| Rectangle::new([(lo, 0.5), (hi, c as f64)], fill)),
                    )?
                    .label(label)
                    .legend(move |(x, y)| {
                        Rectangle::new([(x, y - 5), (x + 14, y + 5)], colour.mix(0.6).filled())
                    });
            }
            chart.draw_series(std::iter::once(PathElement::new(
                vec![(limit, 0.5), (limit, y_max * 3.0)],
                colours::GREY,
            )))?;
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .draw()?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_a_png() {
        let dir = std::env::temp_dir().join(format!("timing-bench-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let mut a = Histogram::new(200);
        let mut b = Histogram::new(200);
        for k in 0..500u64 {
            a.record_ns(30_000 + (k % 17) * 1000);
            b.record_ns(28_000 + (k % 13) * 1000);
        }
        a.record_ns(900_000);
        let path = dir.join("timing.png");
        let panels = [Panel {
            title: "idle".into(),
            flight_loop: &a,
            cyclictest: &b,
        }];
        draw(&path, &panels).expect("drawn");
        let bars = log_bars(&a);
        // The 900 µs wake-up is past the 200 µs limit: overflow, not a bar.
        assert_eq!(bars.iter().map(|b| b.2).sum::<u64>(), 500);
        assert!(bars.windows(2).all(|w| w[0].1 <= w[1].0 + 1e-9));
        let bytes = std::fs::read(&path).expect("written");
        assert_eq!(&bytes[..4], b"\x89PNG");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
