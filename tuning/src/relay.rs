//! Astrom-Hagglund relay identification.
//!
//! In a relay experiment the controller is replaced by a relay: the actuator gets `bias + d`
//! while the error (set-point minus measurement) is positive and `bias - d` while it is
//! negative, with an optional hysteresis `eps` (the relay switches only once the error has
//! crossed `+-eps`). Most plants with enough phase lag then settle into a limit cycle whose
//! period is close to the ultimate period `Tu` (where the loop's phase is -180 degrees) and
//! whose amplitude `a` gives the ultimate gain by the describing function of the relay,
//!
//! ```text
//! Ku = 4 d / (pi a)                     (ideal relay)
//! Ku = 4 d / (pi sqrt(a^2 - eps^2))     (with hysteresis eps < a)
//! ```
//!
//! [`identify`] reads the record of such an experiment (time, error), finds the upward zero
//! crossings (interpolated between samples) about the oscillation's own mean, and averages
//! the period and half peak-to-peak amplitude over the last `periods` full periods. It refuses
//! a record whose oscillation has not converged: over those periods, the spread (standard
//! deviation over mean) of the periods and of the amplitudes, and their drift (the mean of the
//! later half against the earlier half's), must each stay within `max_spread_pct`. The
//! spread catches a noisy or irregular cycle, the drift one still growing or slowing.
//!
//! Units: `d` is in the actuator's unit and the error in the measurement's, so `Ku` is in
//! actuator unit per measurement unit, as the gains it leads to.

use serde::Serialize;

/// The relay of an experiment, and how its record is judged.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct RelaySpec {
    /// Relay amplitude d (actuator unit): the output is bias +- d.
    pub amplitude: f64,
    /// Hysteresis eps (measurement unit), 0 for an ideal relay.
    pub hysteresis: f64,
    /// Full periods at the end of the record to average over (at least 2).
    pub periods: usize,
    /// Largest spread (standard deviation) and drift (later half's mean less the earlier
    /// half's) of the periods, and of the amplitudes, over those periods, % of their mean.
    pub max_spread_pct: f64,
    /// The sample time of the loop the relay acts through, s (0 if continuous). The relay
    /// switches only at its samples, so an oscillation shorter than
    /// [`MIN_SAMPLES_PER_PERIOD`] samples says more about the sampling than about the plant.
    pub sample_time_s: f64,
}

/// Fewest loop samples per ultimate period for an identification to be accepted.
pub const MIN_SAMPLES_PER_PERIOD: f64 = 6.0;

/// The ultimate point found from a relay experiment.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Identified {
    /// Ultimate gain Ku (actuator unit per measurement unit).
    pub ultimate_gain: f64,
    /// Ultimate period Tu, s.
    pub ultimate_period_s: f64,
    /// Oscillation amplitude a (half peak-to-peak, measurement unit).
    pub amplitude: f64,
    /// Mean of the error over the periods used (measurement unit): a large one means the
    /// relay's bias was off.
    pub mean_error: f64,
    /// Full periods averaged.
    pub periods_used: usize,
    /// Spread (standard deviation) of those periods, % of their mean.
    pub period_spread_pct: f64,
    /// Spread (standard deviation) of their amplitudes, % of their mean.
    pub amplitude_spread_pct: f64,
    /// Drift of the periods: the later half's mean less the earlier half's, % of the mean.
    pub period_drift_pct: f64,
    /// Drift of the amplitudes, % of the mean.
    pub amplitude_drift_pct: f64,
}

/// Why a record gave no ultimate point.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum RelayError {
    /// The relay spec cannot be used.
    #[error("relay spec: {0}")]
    BadSpec(&'static str),
    /// Too few full periods in the record.
    #[error("{found} full periods in the record, {needed} needed")]
    TooFewPeriods {
        /// Full periods found.
        found: usize,
        /// Full periods needed.
        needed: usize,
    },
    /// The oscillation has not converged.
    #[error(
        "the oscillation has not converged: period spread {period_spread_pct:.1} % and drift \
         {period_drift_pct:.1} %, amplitude spread {amplitude_spread_pct:.1} % and drift \
         {amplitude_drift_pct:.1} % (limit {limit_pct:.1} %)"
    )]
    NotConverged {
        /// Spread of the periods, %.
        period_spread_pct: f64,
        /// Spread of the amplitudes, %.
        amplitude_spread_pct: f64,
        /// Drift of the periods, %.
        period_drift_pct: f64,
        /// Drift of the amplitudes, %.
        amplitude_drift_pct: f64,
        /// The limit, %.
        limit_pct: f64,
    },
    /// The amplitude is not above the hysteresis (or is zero).
    #[error("oscillation amplitude {amplitude} is not above the hysteresis {hysteresis}")]
    NoAmplitude {
        /// The amplitude found.
        amplitude: f64,
        /// The relay's hysteresis.
        hysteresis: f64,
    },
    /// The period is too short for the loop's sample time.
    #[error(
        "ultimate period {period_s:.3} s is under {MIN_SAMPLES_PER_PERIOD} samples of \
         {sample_time_s:.3} s"
    )]
    TooFast {
        /// The period found, s.
        period_s: f64,
        /// The loop's sample time, s.
        sample_time_s: f64,
    },
}

/// The relay's output sign for an error, with hysteresis: `previous` is the last output
/// (+1 or -1), kept until the error crosses `-eps` (from +1) or `+eps` (from -1).
pub fn relay_sign(error: f64, hysteresis: f64, previous: f64) -> f64 {
    if previous >= 0.0 {
        if error < -hysteresis { -1.0 } else { 1.0 }
    } else if error > hysteresis {
        1.0
    } else {
        -1.0
    }
}

/// The ultimate point from a relay experiment's record of `(time s, error)`.
pub fn identify(record: &[(f64, f64)], spec: &RelaySpec) -> Result<Identified, RelayError> {
    if !(spec.amplitude.is_finite() && spec.amplitude > 0.0) {
        return Err(RelayError::BadSpec("amplitude must be positive"));
    }
    if !(spec.hysteresis.is_finite() && spec.hysteresis >= 0.0) {
        return Err(RelayError::BadSpec("hysteresis must be zero or positive"));
    }
    if spec.periods < 2 {
        return Err(RelayError::BadSpec("at least 2 periods are averaged"));
    }
    if !(spec.max_spread_pct.is_finite() && spec.max_spread_pct > 0.0) {
        return Err(RelayError::BadSpec("max_spread_pct must be positive"));
    }
    if !(spec.sample_time_s.is_finite() && spec.sample_time_s >= 0.0) {
        return Err(RelayError::BadSpec(
            "sample_time_s must be zero or positive",
        ));
    }
    let record: Vec<(f64, f64)> = record
        .iter()
        .copied()
        .filter(|(t, y)| t.is_finite() && y.is_finite())
        .collect();
    // First about zero, then about the mean of the periods found (a biased relay or a load
    // shifts the oscillation's centre).
    let mut level = 0.0;
    let mut periods = last_periods(&record, level, spec.periods)?;
    for _ in 0..2 {
        let mean = window_mean(&record, periods[0].0, periods[periods.len() - 1].1);
        level = mean;
        periods = last_periods(&record, level, spec.periods)?;
    }
    let mut lengths = Vec::with_capacity(periods.len());
    let mut amplitudes = Vec::with_capacity(periods.len());
    for &(start, end) in &periods {
        lengths.push(end - start);
        let (lo, hi) = extremes(&record, start, end);
        amplitudes.push(0.5 * (hi - lo));
    }
    let mean_period = mean(&lengths);
    let amplitude = mean(&amplitudes);
    let period_spread_pct = spread_pct(&lengths);
    let amplitude_spread_pct = spread_pct(&amplitudes);
    let period_drift_pct = drift_pct(&lengths);
    let amplitude_drift_pct = drift_pct(&amplitudes);
    if [
        period_spread_pct,
        amplitude_spread_pct,
        period_drift_pct.abs(),
        amplitude_drift_pct.abs(),
    ]
    .iter()
    .any(|&x| x.is_nan() || x > spec.max_spread_pct)
    {
        return Err(RelayError::NotConverged {
            period_spread_pct,
            amplitude_spread_pct,
            period_drift_pct,
            amplitude_drift_pct,
            limit_pct: spec.max_spread_pct,
        });
    }
    if amplitude.is_nan() || amplitude <= spec.hysteresis {
        return Err(RelayError::NoAmplitude {
            amplitude,
            hysteresis: spec.hysteresis,
        });
    }
    if spec.sample_time_s > 0.0 && mean_period < MIN_SAMPLES_PER_PERIOD * spec.sample_time_s {
        return Err(RelayError::TooFast {
            period_s: mean_period,
            sample_time_s: spec.sample_time_s,
        });
    }
    let effective = (amplitude * amplitude - spec.hysteresis * spec.hysteresis).sqrt();
    Ok(Identified {
        ultimate_gain: 4.0 * spec.amplitude / (std::f64::consts::PI * effective),
        ultimate_period_s: mean_period,
        amplitude,
        mean_error: level,
        periods_used: periods.len(),
        period_spread_pct,
        amplitude_spread_pct,
        period_drift_pct,
        amplitude_drift_pct,
    })
}

/// The last `n` full periods, as (start, end) times of consecutive upward crossings of
/// `level`.
fn last_periods(
    record: &[(f64, f64)],
    level: f64,
    n: usize,
) -> Result<Vec<(f64, f64)>, RelayError> {
    let ups: Vec<f64> = record
        .windows(2)
        .filter(|w| w[0].1 < level && w[1].1 >= level)
        .map(|w| {
            let ((t0, y0), (t1, y1)) = (w[0], w[1]);
            t0 + (level - y0) / (y1 - y0) * (t1 - t0)
        })
        .collect();
    let found = ups.len().saturating_sub(1);
    if found < n {
        return Err(RelayError::TooFewPeriods { found, needed: n });
    }
    Ok(ups[ups.len() - n - 1..]
        .windows(2)
        .map(|w| (w[0], w[1]))
        .collect())
}

fn window_mean(record: &[(f64, f64)], start: f64, end: f64) -> f64 {
    // Trapezoidal, so unevenly spaced samples weigh by the time they cover.
    let mut area = 0.0;
    let mut span = 0.0;
    for w in record.windows(2) {
        let ((t0, y0), (t1, y1)) = (w[0], w[1]);
        let (a, b) = (t0.max(start), t1.min(end));
        if b > a {
            area += 0.5 * (y0 + y1) * (b - a);
            span += b - a;
        }
    }
    if span > 0.0 { area / span } else { 0.0 }
}

/// The lowest and highest value between `start` and `end`, each refined by a parabola
/// through the extreme sample and its neighbours (a coarsely sampled peak is missed by up to
/// `1 - cos(pi / samples per period)` otherwise).
fn extremes(record: &[(f64, f64)], start: f64, end: f64) -> (f64, f64) {
    let idx: Vec<usize> = (0..record.len())
        .filter(|&i| record[i].0 >= start && record[i].0 <= end)
        .collect();
    let (Some(&first), Some(&last)) = (idx.first(), idx.last()) else {
        return (0.0, 0.0);
    };
    let mut lo_i = first;
    let mut hi_i = first;
    for i in first..=last {
        if record[i].1 < record[lo_i].1 {
            lo_i = i;
        }
        if record[i].1 > record[hi_i].1 {
            hi_i = i;
        }
    }
    (refine(record, lo_i), refine(record, hi_i))
}

fn refine(record: &[(f64, f64)], i: usize) -> f64 {
    if i == 0 || i + 1 >= record.len() {
        return record[i].1;
    }
    let (y0, y1, y2) = (record[i - 1].1, record[i].1, record[i + 1].1);
    let curvature = y0 - 2.0 * y1 + y2;
    if curvature == 0.0 {
        return y1;
    }
    // Evenly spaced samples assumed for the refinement; the offset is at most half a sample.
    let offset = (0.5 * (y0 - y2) / curvature).clamp(-0.5, 0.5);
    y1 - 0.25 * (y0 - y2) * offset
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// Standard deviation over mean, %.
fn spread_pct(v: &[f64]) -> f64 {
    let m = mean(v);
    let var = v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / v.len().max(1) as f64;
    if m.abs() > 0.0 {
        100.0 * var.sqrt() / m.abs()
    } else {
        f64::INFINITY
    }
}

/// The later half's mean less the earlier half's, over the mean, %.
fn drift_pct(v: &[f64]) -> f64 {
    let m = mean(v);
    let half = v.len() / 2;
    if half == 0 || m == 0.0 {
        return 0.0;
    }
    100.0 * (mean(&v[v.len() - half..]) - mean(&v[..half])) / m.abs()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::VecDeque;

    /// A plant `K e^{-L s} / (tau s + 1)^n` stepped at `dt` (exact discretisation of each
    /// lag under a held input).
    struct LagChain {
        gain: f64,
        alpha: f64,
        states: Vec<f64>,
        delay: VecDeque<f64>,
    }

    impl LagChain {
        fn new(gain: f64, tau_s: f64, order: usize, delay_s: f64, dt: f64) -> Self {
            let n = (delay_s / dt).round() as usize;
            LagChain {
                gain,
                alpha: 1.0 - (-dt / tau_s).exp(),
                states: vec![0.0; order],
                delay: std::iter::repeat_n(0.0, n).collect(),
            }
        }

        fn step(&mut self, u: f64) -> f64 {
            self.delay.push_back(u);
            let mut x = self.delay.pop_front().unwrap_or(u) * self.gain;
            for s in &mut self.states {
                *s += self.alpha * (x - *s);
                x = *s;
            }
            x
        }
    }

    /// The ultimate point of `K e^{-L s} / (tau s + 1)^n`: phase -n atan(w tau) - w L = -pi.
    fn ultimate(gain: f64, tau: f64, order: usize, delay: f64) -> (f64, f64) {
        let phase = |w: f64| order as f64 * (w * tau).atan() + w * delay - std::f64::consts::PI;
        let (mut lo, mut hi) = (1e-6, 1e3);
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if phase(mid) > 0.0 { hi = mid } else { lo = mid }
        }
        let w = 0.5 * (lo + hi);
        let magnitude = gain / (1.0 + (w * tau).powi(2)).powf(order as f64 / 2.0);
        (1.0 / magnitude, 2.0 * std::f64::consts::PI / w)
    }

    /// Run a relay of amplitude d (hysteresis eps) on the plant about set-point 0, sampled
    /// every `sample` steps of dt; returns the record of the error.
    fn relay_run(
        plant: &mut LagChain,
        d: f64,
        eps: f64,
        dt: f64,
        sample: usize,
        end_s: f64,
    ) -> Vec<(f64, f64)> {
        let mut y = 0.0;
        let mut sign = 1.0;
        let mut u = d;
        let mut record = Vec::new();
        let steps = (end_s / dt) as usize;
        for k in 0..steps {
            if k % sample == 0 {
                let error = 0.0 - y;
                sign = relay_sign(error, eps, sign);
                u = sign * d;
                record.push((k as f64 * dt, error));
            }
            y = plant.step(u);
        }
        record
    }

    fn spec(d: f64, eps: f64, sample_time_s: f64) -> RelaySpec {
        RelaySpec {
            amplitude: d,
            hysteresis: eps,
            periods: 5,
            max_spread_pct: 2.0,
            sample_time_s,
        }
    }

    #[test]
    fn third_order_lag_with_delay_within_5_pct() {
        let (gain, tau, order, delay) = (2.0, 1.0, 3, 0.3);
        let (ku, tu) = ultimate(gain, tau, order, delay);
        let dt = 1e-3;
        let mut plant = LagChain::new(gain, tau, order, delay, dt);
        let record = relay_run(&mut plant, 0.5, 0.0, dt, 10, 80.0);
        let id = identify(&record, &spec(0.5, 0.0, 0.01)).expect("identified");
        let (gain_err, period_err) = (id.ultimate_gain / ku - 1.0, id.ultimate_period_s / tu - 1.0);
        assert!(
            gain_err.abs() < 0.05,
            "Ku {} against {ku}: {id:?}",
            id.ultimate_gain
        );
        assert!(
            period_err.abs() < 0.05,
            "Tu {} against {tu}: {id:?}",
            id.ultimate_period_s
        );
    }

    #[test]
    fn hysteresis_is_corrected() {
        // A hysteresis about 1 % of the amplitude (what gauge noise needs): the oscillation
        // grows and slows a little, and the corrected Ku stays within 5 % of the true one. A
        // wide hysteresis moves the oscillation off the -180 degree point (by asin(eps / a)),
        // which the correction does not undo: keep eps small against a.
        let (gain, tau, order, delay) = (2.0, 1.0, 3, 0.3);
        let (ku, tu) = ultimate(gain, tau, order, delay);
        let dt = 1e-3;
        let mut plant = LagChain::new(gain, tau, order, delay, dt);
        let (d, eps) = (0.5, 0.004);
        let record = relay_run(&mut plant, d, eps, dt, 10, 80.0);
        let id = identify(&record, &spec(d, eps, 0.01)).expect("identified");
        assert!((id.ultimate_gain / ku - 1.0).abs() < 0.05, "{id:?} Ku {ku}");
        assert!(
            (id.ultimate_period_s / tu - 1.0).abs() < 0.1,
            "{id:?} Tu {tu}"
        );
        assert!(id.amplitude > 3.0 * eps, "{id:?}");
    }

    /// `1 / (s (J s + b)) e^{-L s}`: a damped double integrator with a delay, the shape of
    /// the attitude loop with its rate damping, its ultimate point where
    /// `atan(w J / b) + w L = pi / 2`. Here the relay's square wave comes out of the plant as
    /// parabolic arcs, not a sine, and the describing function is known to be less exact: the
    /// relay oscillates about 7 % slower than the ultimate frequency and Ku comes out about
    /// 10 % low (on the safe side: the rules' gains come out lower). The bound is 12 %.
    #[test]
    fn damped_double_integrator_with_delay_within_12_pct() {
        let (j, b, delay) = (2.3, 1.1, 0.1);
        let phase = |w: f64| (w * j / b).atan() + w * delay - std::f64::consts::FRAC_PI_2;
        let (mut lo, mut hi) = (1e-6, 1e3);
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if phase(mid) > 0.0 { hi = mid } else { lo = mid }
        }
        let w = 0.5 * (lo + hi);
        let (ku, tu) = (
            w * (j * j * w * w + b * b).sqrt(),
            2.0 * std::f64::consts::PI / w,
        );
        let dt = 1e-3;
        let n = (delay / dt).round() as usize;
        let mut line: VecDeque<f64> = std::iter::repeat_n(0.0, n).collect();
        let (mut x, mut v) = (0.0_f64, 0.0_f64);
        let d = 0.3;
        let mut sign = 1.0;
        let mut record = Vec::new();
        for k in 0..(60.0 / dt) as usize {
            let error = 0.0 - x;
            sign = relay_sign(error, 0.0, sign);
            if k % 10 == 0 {
                record.push((k as f64 * dt, error));
            }
            line.push_back(sign * d);
            let u = line.pop_front().unwrap_or(0.0);
            v += dt * (u - b * v) / j;
            x += dt * v;
        }
        let id = identify(&record, &spec(d, 0.0, 0.0)).expect("identified");
        assert!((id.ultimate_gain / ku - 1.0).abs() < 0.12, "{id:?} Ku {ku}");
        assert!(id.ultimate_gain < ku, "{id:?} Ku {ku}");
        assert!(
            (id.ultimate_period_s / tu - 1.0).abs() < 0.12,
            "{id:?} Tu {tu}"
        );
    }

    #[test]
    fn a_record_still_growing_is_refused() {
        // The first periods of the relay, before the limit cycle has formed.
        let dt = 1e-3;
        let mut plant = LagChain::new(2.0, 1.0, 3, 0.3, dt);
        let record = relay_run(&mut plant, 0.5, 0.0, dt, 10, 80.0);
        let early: Vec<(f64, f64)> = record.iter().copied().filter(|r| r.0 < 12.0).collect();
        let strict = RelaySpec {
            periods: 3,
            max_spread_pct: 0.5,
            ..spec(0.5, 0.0, 0.01)
        };
        match identify(&early, &strict) {
            Err(RelayError::NotConverged { .. }) | Err(RelayError::TooFewPeriods { .. }) => {}
            other => panic!("expected a refusal, got {other:?}"),
        }
        assert!(matches!(
            identify(&record[..100], &spec(0.5, 0.0, 0.01)),
            Err(RelayError::TooFewPeriods { .. })
        ));
        assert!(matches!(
            identify(&record, &spec(0.0, 0.0, 0.01)),
            Err(RelayError::BadSpec(_))
        ));
        // Sampled too coarsely for its period.
        assert!(matches!(
            identify(&record, &spec(0.5, 0.0, 1.0)),
            Err(RelayError::TooFast { .. })
        ));
    }

    #[test]
    fn relay_sign_keeps_its_side_inside_the_hysteresis() {
        assert_eq!(relay_sign(0.01, 0.05, -1.0), -1.0);
        assert_eq!(relay_sign(0.06, 0.05, -1.0), 1.0);
        assert_eq!(relay_sign(-0.01, 0.05, 1.0), 1.0);
        assert_eq!(relay_sign(-0.06, 0.05, 1.0), -1.0);
        assert_eq!(relay_sign(-0.01, 0.0, 1.0), -1.0);
    }
}
