//! Strain-gauge calibration: tare, a two-point scale against a known load, and a linearity
//! check over several loads going up and coming down. Results are written into the rig file
//! with `toml_edit`, so its comments and layout stay as they were.
//!
//! Samples come from [`sample_gauges`] through the tagged read of [`ModbusLink::read_inputs`],
//! so a late reply (the answer to an earlier request) never enters a reading: it is skipped
//! and counted, and sampling goes on until the reading has its fresh samples.

use crate::link::{LinkError, ModbusLink};
use crate::registers::Outputs;
use std::path::{Path, PathBuf};
use std::time::Duration;
use testbed_config::reel::GaugeCalibration;

/// Why a calibration step failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CalibrationError {
    /// Too few samples to average.
    #[error("need at least {needed} samples, got {got}")]
    TooFewSamples {
        /// Needed.
        needed: usize,
        /// Got.
        got: usize,
    },
    /// The reading moved too much to be a steady load.
    #[error("reading not steady: {std_counts:.1} counts standard deviation (limit {limit:.1})")]
    Unsteady {
        /// Measured spread.
        std_counts: f64,
        /// Allowed spread.
        limit: f64,
    },
    /// The load must be positive and finite.
    #[error("known load must be a positive number of newtons, got {0}")]
    BadLoad(f64),
    /// The loaded reading did not rise above the unloaded one.
    #[error(
        "loaded reading ({loaded:.1}) is not above the unloaded one ({zero:.1}): gauge wired backwards or load not hung"
    )]
    NoSensitivity {
        /// Unloaded mean, counts.
        zero: f64,
        /// Loaded mean, counts.
        loaded: f64,
    },
    /// A linearity check needs at least two different loads.
    #[error("linearity check needs at least two different loads")]
    TooFewLoads,
    /// Too many exchanges failed before the reading had its fresh samples.
    #[error(
        "the reel controller does not answer: {failures} failed exchanges ({late_replies} of them late replies, skipped) before {fresh} of {wanted} fresh samples; last: {last}"
    )]
    NoAnswer {
        /// Fresh samples collected.
        fresh: usize,
        /// Samples asked for.
        wanted: usize,
        /// Failed exchanges, late replies included.
        failures: usize,
        /// Late replies among them.
        late_replies: usize,
        /// The last failure.
        #[source]
        last: LinkError,
    },
    /// The rig file could not be read or written.
    #[error("{path}: {reason}")]
    File {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

/// Which gauge.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Gauge {
    /// Inner, spool side.
    A,
    /// Outer.
    B,
    /// Outer, exit pulley.
    C,
}

impl Gauge {
    /// All three, in register order.
    pub const ALL: [Gauge; 3] = [Gauge::A, Gauge::B, Gauge::C];

    /// Index in the input block.
    pub fn index(self) -> usize {
        match self {
            Gauge::A => 0,
            Gauge::B => 1,
            Gauge::C => 2,
        }
    }

    /// The rig file's table name under `[reel]`.
    pub fn key(self) -> &'static str {
        match self {
            Gauge::A => "gauge_a",
            Gauge::B => "gauge_b",
            Gauge::C => "gauge_c",
        }
    }
}

/// The mean and spread of a set of readings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reading {
    /// Mean, counts.
    pub mean_counts: f64,
    /// Standard deviation, counts.
    pub std_counts: f64,
    /// Number of samples.
    pub samples: usize,
}

/// Fewest samples averaged for one reading.
pub const MIN_SAMPLES: usize = 10;

/// How [`sample_gauges`] samples.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sampling {
    /// Fresh samples wanted.
    pub samples: usize,
    /// Time between samples (the loop period).
    pub period: Duration,
    /// Deadline of each exchange.
    pub timeout: Duration,
    /// Outputs written after each read (motors off, brake on), which also feed the
    /// controller's watchdog.
    pub safe: Outputs,
    /// Failed exchanges (late replies included) tolerated before giving up.
    pub max_failures: usize,
}

/// The fresh gauge samples of one reading, and what was skipped to collect them.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct GaugeSamples {
    /// Raw counts of gauges A, B and C, one per fresh sample.
    pub counts: [Vec<u16>; 3],
    /// Failed exchanges, reads and writes, late replies included.
    pub failures: usize,
    /// Late replies skipped (answers to earlier requests; none of their data is kept).
    pub late_replies: usize,
}

impl GaugeSamples {
    /// The readings of the three gauges, each refused if its spread exceeds `max_std_counts`.
    pub fn readings(&self, max_std_counts: f64) -> Result<[Reading; 3], CalibrationError> {
        Ok([
            reading(&self.counts[0], max_std_counts)?,
            reading(&self.counts[1], max_std_counts)?,
            reading(&self.counts[2], max_std_counts)?,
        ])
    }
}

/// Sample the three gauges until `sampling.samples` fresh samples are in, one per period,
/// writing the safe outputs after each read. Every sample comes from a tagged read that
/// answered its own request; late replies and other failures are skipped and counted, and
/// more than `sampling.max_failures` of them end the reading with
/// [`CalibrationError::NoAnswer`].
pub async fn sample_gauges(
    link: &mut ModbusLink,
    sampling: &Sampling,
) -> Result<GaugeSamples, CalibrationError> {
    let mut out = GaugeSamples::default();
    for c in &mut out.counts {
        c.reserve(sampling.samples);
    }
    while out.counts[0].len() < sampling.samples {
        let read = link.read_inputs(sampling.timeout).await;
        let written = link.write_outputs(&sampling.safe, sampling.timeout).await;
        let failures = match (read, written) {
            (Ok(inputs), Ok(())) => {
                for (c, &g) in out.counts.iter_mut().zip(&inputs.gauge_counts) {
                    c.push(g);
                }
                Vec::new()
            }
            // A fresh sample is kept even if the write after it failed.
            (Ok(inputs), Err(w)) => {
                for (c, &g) in out.counts.iter_mut().zip(&inputs.gauge_counts) {
                    c.push(g);
                }
                vec![w]
            }
            (Err(r), Ok(())) => vec![r],
            (Err(r), Err(w)) => vec![r, w],
        };
        for e in failures {
            out.failures += 1;
            if e.is_late_reply() {
                out.late_replies += 1;
                tracing::debug!(error = %e, "late reply skipped");
            } else {
                tracing::debug!(error = %e, "exchange failed");
            }
            if out.failures > sampling.max_failures {
                return Err(CalibrationError::NoAnswer {
                    fresh: out.counts[0].len(),
                    wanted: sampling.samples,
                    failures: out.failures,
                    late_replies: out.late_replies,
                    last: e,
                });
            }
        }
        tokio::time::sleep(sampling.period).await;
    }
    Ok(out)
}

/// Average `samples`, refusing a reading whose spread exceeds `max_std_counts`.
pub fn reading(samples: &[u16], max_std_counts: f64) -> Result<Reading, CalibrationError> {
    if samples.len() < MIN_SAMPLES {
        return Err(CalibrationError::TooFewSamples {
            needed: MIN_SAMPLES,
            got: samples.len(),
        });
    }
    let n = samples.len() as f64;
    let mean = samples.iter().map(|&s| f64::from(s)).sum::<f64>() / n;
    let var = samples
        .iter()
        .map(|&s| (f64::from(s) - mean).powi(2))
        .sum::<f64>()
        / (n - 1.0);
    let std = var.sqrt();
    if std > max_std_counts {
        return Err(CalibrationError::Unsteady {
            std_counts: std,
            limit: max_std_counts,
        });
    }
    Ok(Reading {
        mean_counts: mean,
        std_counts: std,
        samples: samples.len(),
    })
}

/// Tare: the unloaded reading becomes the offset; the scale is kept.
pub fn tare(unloaded: &Reading, current: &GaugeCalibration) -> GaugeCalibration {
    GaugeCalibration {
        offset_counts: unloaded.mean_counts,
        scale_counts_per_n: current.scale_counts_per_n,
    }
}

/// Two-point calibration from an unloaded reading and one with `load_n` hung on the tether.
pub fn two_point(
    unloaded: &Reading,
    loaded: &Reading,
    load_n: f64,
) -> Result<GaugeCalibration, CalibrationError> {
    if !load_n.is_finite() || load_n <= 0.0 {
        return Err(CalibrationError::BadLoad(load_n));
    }
    let rise = loaded.mean_counts - unloaded.mean_counts;
    if rise <= 0.0 {
        return Err(CalibrationError::NoSensitivity {
            zero: unloaded.mean_counts,
            loaded: loaded.mean_counts,
        });
    }
    Ok(GaugeCalibration {
        offset_counts: unloaded.mean_counts,
        scale_counts_per_n: rise / load_n,
    })
}

/// One point of a linearity check.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinearityPoint {
    /// Known load, N.
    pub load_n: f64,
    /// Mean reading, counts.
    pub mean_counts: f64,
    /// True while loads go up, false coming down.
    pub loading: bool,
}

/// The verdict of a linearity check.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinearityReport {
    /// Least-squares offset, counts.
    pub fit_offset_counts: f64,
    /// Least-squares sensitivity, counts/N.
    pub fit_scale_counts_per_n: f64,
    /// Largest distance of a point from the fitted line, % of full scale.
    pub nonlinearity_pct_fs: f64,
    /// Largest loading/unloading difference at one load, % of full scale.
    pub hysteresis_pct_fs: f64,
    /// Largest error of the calibration in use against the known loads, N.
    pub max_error_n: f64,
}

/// Fit a line through the points and measure how far they stray from it.
pub fn linearity(
    points: &[LinearityPoint],
    calibration: &GaugeCalibration,
) -> Result<LinearityReport, CalibrationError> {
    let n = points.len() as f64;
    if points.len() < 2 {
        return Err(CalibrationError::TooFewLoads);
    }
    if let Some(bad) = points
        .iter()
        .find(|p| !p.load_n.is_finite() || p.load_n < 0.0)
    {
        return Err(CalibrationError::BadLoad(bad.load_n));
    }
    let mx = points.iter().map(|p| p.load_n).sum::<f64>() / n;
    let my = points.iter().map(|p| p.mean_counts).sum::<f64>() / n;
    let sxx: f64 = points.iter().map(|p| (p.load_n - mx).powi(2)).sum();
    if sxx < 1e-12 {
        return Err(CalibrationError::TooFewLoads);
    }
    let sxy: f64 = points
        .iter()
        .map(|p| (p.load_n - mx) * (p.mean_counts - my))
        .sum();
    let scale = sxy / sxx;
    let offset = my - scale * mx;
    let full_scale_n = points.iter().map(|p| p.load_n).fold(0.0, f64::max);
    let fs_counts = (scale * full_scale_n).abs().max(1e-12);
    let nonlinearity = points
        .iter()
        .map(|p| (p.mean_counts - (offset + scale * p.load_n)).abs())
        .fold(0.0, f64::max);
    let mut hysteresis: f64 = 0.0;
    for up in points.iter().filter(|p| p.loading) {
        for down in points
            .iter()
            .filter(|p| !p.loading && (p.load_n - up.load_n).abs() < 1e-9)
        {
            hysteresis = hysteresis.max((up.mean_counts - down.mean_counts).abs());
        }
    }
    let max_error = points
        .iter()
        .map(|p| (calibration.tension_n(p.mean_counts) - p.load_n).abs())
        .fold(0.0, f64::max);
    Ok(LinearityReport {
        fit_offset_counts: offset,
        fit_scale_counts_per_n: scale,
        nonlinearity_pct_fs: 100.0 * nonlinearity / fs_counts,
        hysteresis_pct_fs: 100.0 * hysteresis / fs_counts,
        max_error_n: max_error,
    })
}

/// Write one gauge's calibration into `[reel.gauge_x]` of the rig file, keeping every comment
/// and the layout of the rest of the file.
pub fn write_calibration(
    rig_file: &Path,
    gauge: Gauge,
    calibration: &GaugeCalibration,
) -> Result<(), CalibrationError> {
    let file_error = |reason: String| CalibrationError::File {
        path: rig_file.to_path_buf(),
        reason,
    };
    let text = std::fs::read_to_string(rig_file).map_err(|e| file_error(e.to_string()))?;
    let updated = with_calibration(&text, gauge, calibration).map_err(file_error)?;
    // Write beside and rename, so a crash never leaves half a rig file.
    let tmp = rig_file.with_extension("toml.tmp");
    std::fs::write(&tmp, updated).map_err(|e| file_error(e.to_string()))?;
    std::fs::rename(&tmp, rig_file).map_err(|e| file_error(e.to_string()))
}

/// The rig file's text with one gauge's calibration replaced.
pub fn with_calibration(
    text: &str,
    gauge: Gauge,
    calibration: &GaugeCalibration,
) -> Result<String, String> {
    let mut doc: toml_edit::DocumentMut = text.parse().map_err(|e| format!("{e}"))?;
    let table = doc
        .get_mut("reel")
        .and_then(|r| r.get_mut(gauge.key()))
        .and_then(|g| g.as_table_like_mut())
        .ok_or_else(|| format!("no [reel.{}] table", gauge.key()))?;
    for (key, value) in [
        ("offset_counts", calibration.offset_counts),
        ("scale_counts_per_n", calibration.scale_counts_per_n),
    ] {
        if !value.is_finite() {
            return Err(format!("{key} is not a finite number"));
        }
        // Round to a sensible resolution for the file; keep the old value's comment.
        let rounded = (value * 1000.0).round() / 1000.0;
        let decor = table
            .get(key)
            .and_then(|item| item.as_value())
            .map(|v| v.decor().clone());
        let mut new_value = toml_edit::Value::from(rounded);
        if let Some(decor) = decor {
            *new_value.decor_mut() = decor;
        }
        table.insert(key, toml_edit::Item::Value(new_value));
    }
    Ok(doc.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn steady(mean: u16) -> Vec<u16> {
        (0..50).map(|i| mean + (i % 3) as u16).collect()
    }

    #[test]
    fn two_point_recovers_scale_and_offset() {
        let zero = reading(&steady(2000), 5.0).expect("steady");
        let loaded = reading(&steady(6000), 5.0).expect("steady");
        let cal = two_point(&zero, &loaded, 2.0).expect("calibrates");
        assert!((cal.offset_counts - 2001.0).abs() < 0.1);
        assert!((cal.scale_counts_per_n - 2000.0).abs() < 0.1);
        assert!(two_point(&loaded, &zero, 2.0).is_err());
        assert!(two_point(&zero, &loaded, 0.0).is_err());
    }

    #[test]
    fn unsteady_or_short_readings_are_refused() {
        let wild: Vec<u16> = (0..50)
            .map(|i| if i % 2 == 0 { 1000 } else { 3000 })
            .collect();
        assert!(matches!(
            reading(&wild, 5.0),
            Err(CalibrationError::Unsteady { .. })
        ));
        assert!(matches!(
            reading(&[1, 2], 5.0),
            Err(CalibrationError::TooFewSamples { .. })
        ));
    }

    #[test]
    fn linearity_finds_bow_and_hysteresis() {
        let cal = GaugeCalibration {
            offset_counts: 2000.0,
            scale_counts_per_n: 1000.0,
        };
        // Up 0..4 N on a straight line; coming down reads 20 counts high at 2 N.
        let mut pts: Vec<LinearityPoint> = [0.0, 1.0, 2.0, 3.0, 4.0]
            .iter()
            .map(|&l| LinearityPoint {
                load_n: l,
                mean_counts: 2000.0 + 1000.0 * l,
                loading: true,
            })
            .collect();
        pts.push(LinearityPoint {
            load_n: 2.0,
            mean_counts: 4020.0,
            loading: false,
        });
        let r = linearity(&pts, &cal).expect("fits");
        assert!((r.hysteresis_pct_fs - 0.5).abs() < 1e-9, "{r:?}"); // 20 of 4000 counts
        assert!((r.max_error_n - 0.02).abs() < 1e-9);
        assert!(r.nonlinearity_pct_fs > 0.0 && r.nonlinearity_pct_fs < 0.5);
        assert!(linearity(&pts[..1], &cal).is_err());
    }

    #[test]
    fn writing_keeps_comments_and_other_values() {
        let text = "# rig\n[reel]\nloop_period_ms = 10 # fast\n\n[reel.gauge_b]   # outer\noffset_counts = 2000.0 # tared at start-up\nscale_counts_per_n = 2000.0\n\n[reel.gauge_c]\noffset_counts = 1.0\nscale_counts_per_n = 1.0\n";
        let cal = GaugeCalibration {
            offset_counts: 2012.5,
            scale_counts_per_n: 1987.25,
        };
        let out = with_calibration(text, Gauge::B, &cal).expect("writes");
        assert!(out.contains("# rig"));
        assert!(out.contains("loop_period_ms = 10 # fast"));
        assert!(out.contains("[reel.gauge_b]   # outer"));
        assert!(
            out.contains("offset_counts = 2012.5 # tared at start-up"),
            "{out}"
        );
        assert!(out.contains("scale_counts_per_n = 1987.25"));
        // gauge C untouched
        assert!(out.contains("[reel.gauge_c]\noffset_counts = 1.0"));
        assert!(with_calibration(text, Gauge::A, &cal).is_err());
    }
}
