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

/// The highest non-empty bin of either histogram, plus a margin, µs.
fn x_limit(panels: &[Panel<'_>]) -> u64 {
    let top = panels
        .iter()
        .flat_map(|p| [p.flight_loop, p.cyclictest])
        .filter_map(|h| h.nonzero().last().map(|(us, _)| *us))
        .max()
        .unwrap_or(100);
    (top + top / 10 + 5).max(20)
}

/// Draw the panels side by side, one shared latency axis.
pub fn draw(path: &Path, panels: &[Panel<'_>]) -> Result<(), PlotError> {
    let x_max = x_limit(panels);
    let y_max = panels
        .iter()
        .flat_map(|p| [p.flight_loop, p.cyclictest])
        .flat_map(|h| h.bins().iter().copied().chain([h.overflow()]))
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
                .build_cartesian_2d(0f64..x_max as f64, (0.5f64..y_max * 2.0).log_scale())?;
            chart
                .configure_mesh()
                .light_line_style(WHITE)
                .y_label_formatter(&|v| format!("{v:.0}"))
                .x_label_formatter(&|v| format!("{v:.0}"))
                .x_desc("wake-up latency (µs, 1 µs bins)")
                .y_desc("count (log)")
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
                chart
                    .draw_series(hist.nonzero().into_iter().map(|(us, c)| {
                        Rectangle::new([(us as f64, 0.5), (us as f64 + 1.0, c as f64)], fill)
                    }))?
                    .label(label)
                    .legend(move |(x, y)| {
                        Rectangle::new([(x, y - 5), (x + 14, y + 5)], colour.mix(0.6).filled())
                    });
            }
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
        let bytes = std::fs::read(&path).expect("written");
        assert_eq!(&bytes[..4], b"\x89PNG");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
