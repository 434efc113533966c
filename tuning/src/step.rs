//! Figures of a sampled step response.
//!
//! The samples need not be evenly spaced (telemetry at 10 Hz drops a sample now and then).
//! The response is normalised as `(value - from) / (to - from)`, so a negative step (to <
//! from) is handled like a positive one. Rise time, peak, overshoot and settling are taken on
//! a 3-sample running median of the values, so a single noisy or corrupted sample neither
//! starts the rise early nor re-opens the settling band; the steady-state error is the mean
//! of the raw values over the last 20 % of the samples after the step, minus the target.

use serde::Serialize;

/// The figures of one step response. Times are from the step, in seconds.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct StepFigures {
    /// 10 % to 90 % rise time; None if the response never reached 90 % of the step.
    pub rise_time_s: Option<f64>,
    /// Overshoot past the target in % of the step size (0 when it never passes the target).
    pub overshoot_pct: f64,
    /// Time after which the response stays within the settling band of the target; None if
    /// the last sample is still outside it.
    pub settling_time_s: Option<f64>,
    /// Mean of the last 20 % of the samples after the step, minus the target (signed, in the
    /// value's unit).
    pub steady_state_error: f64,
    /// The extreme value in the step's direction (in the value's unit).
    pub peak: f64,
}

/// The figures of the step from `from` to `to` at `step_at_s` in `samples` (time s, value).
/// `settle_band_pct` is the settling band's half-width in % of the step size (2 or 5 are
/// usual). Returns None when the step is empty (`from == to`, or not finite), the band is not
/// positive, or fewer than 3 samples fall at or after the step.
pub fn step_figures(
    samples: &[(f64, f64)],
    step_at_s: f64,
    from: f64,
    to: f64,
    settle_band_pct: f64,
) -> Option<StepFigures> {
    let size = to - from;
    if !size.is_finite() || size == 0.0 || settle_band_pct.is_nan() || settle_band_pct <= 0.0 {
        return None;
    }
    let after: Vec<(f64, f64)> = samples
        .iter()
        .copied()
        .filter(|&(t, v)| t >= step_at_s && t.is_finite() && v.is_finite())
        .collect();
    if after.len() < 3 {
        return None;
    }
    // Normalised, median-filtered response.
    let raw: Vec<f64> = after.iter().map(|&(_, v)| (v - from) / size).collect();
    let norm = median3(&raw);
    let times: Vec<f64> = after.iter().map(|&(t, _)| t - step_at_s).collect();

    let rise_time_s = crossing(&times, &norm, 0.1, 0)
        .and_then(|(t10, i10)| crossing(&times, &norm, 0.9, i10).map(|(t90, _)| t90 - t10));

    let peak_norm = norm.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let overshoot_pct = ((peak_norm - 1.0) * 100.0).max(0.0);
    let peak = from + size * peak_norm;

    let band = settle_band_pct / 100.0;
    let settling_time_s = match norm.iter().rposition(|v| (v - 1.0).abs() > band) {
        None => Some(0.0),
        Some(last_out) if last_out + 1 < norm.len() => Some(times[last_out + 1]),
        Some(_) => None,
    };

    let tail = (after.len() / 5).max(1);
    let tail_mean = after[after.len() - tail..]
        .iter()
        .map(|&(_, v)| v)
        .sum::<f64>()
        / tail as f64;
    Some(StepFigures {
        rise_time_s,
        overshoot_pct,
        settling_time_s,
        steady_state_error: tail_mean - to,
        peak,
    })
}

/// A running median of three (the ends kept as they are).
fn median3(v: &[f64]) -> Vec<f64> {
    let mut out = v.to_vec();
    for i in 1..v.len().saturating_sub(1) {
        let (a, b, c) = (v[i - 1], v[i], v[i + 1]);
        out[i] = a.max(b).min(a.min(b).max(c));
    }
    out
}

/// The first time at or after index `from` where `y` reaches `level` (interpolated between
/// samples), with the index of the sample at which it did.
fn crossing(t: &[f64], y: &[f64], level: f64, from: usize) -> Option<(f64, usize)> {
    for i in from..y.len() {
        if y[i] >= level {
            if i == 0 || i == from || y[i - 1] >= level {
                return Some((t[i], i));
            }
            let frac = (level - y[i - 1]) / (y[i] - y[i - 1]);
            return Some((t[i - 1] + frac * (t[i] - t[i - 1]), i));
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A second-order step response with damping ratio zeta and natural frequency wn.
    fn second_order(zeta: f64, wn: f64, t: f64) -> f64 {
        let wd = wn * (1.0 - zeta * zeta).sqrt();
        let phi = (zeta / (1.0 - zeta * zeta).sqrt()).atan();
        1.0 - (-zeta * wn * t).exp() * (wd * t).cos()
            - (-zeta * wn * t).exp() * phi.tan() * (wd * t).sin()
    }

    fn record(from: f64, to: f64, step_at: f64, dt: f64, end: f64, noise: f64) -> Vec<(f64, f64)> {
        // A fixed pseudo-random sequence keeps the test deterministic.
        let mut state: u64 = 0x2545_F491_4F6C_DD1D;
        let mut out = Vec::new();
        let mut t = 0.0;
        while t <= end {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let n = ((state >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 2.0 * noise;
            let y = if t < step_at {
                0.0
            } else {
                second_order(0.5, 2.0, t - step_at)
            };
            out.push((t, from + (to - from) * y + n));
            t += dt;
        }
        out
    }

    #[test]
    fn clean_second_order() {
        let s = record(0.0, 1.0, 1.0, 0.001, 15.0, 0.0);
        let f = step_figures(&s, 1.0, 0.0, 1.0, 2.0).expect("figures");
        // zeta 0.5: overshoot exp(-pi zeta / sqrt(1 - zeta^2)) = 16.3 %.
        assert!((f.overshoot_pct - 16.3).abs() < 0.2, "{f:?}");
        // 2 % settling about 4 / (zeta wn) = 4 s (the envelope rule); the exact figure is
        // a little under.
        let ts = f.settling_time_s.expect("settles");
        assert!(ts > 3.0 && ts < 4.2, "{f:?}");
        // 10-90 % rise for zeta 0.5, wn 2: about 0.82 s.
        let tr = f.rise_time_s.expect("rises");
        assert!((tr - 0.82).abs() < 0.05, "{f:?}");
        assert!(f.steady_state_error.abs() < 1e-3, "{f:?}");
        assert!((f.peak - 1.163).abs() < 0.003, "{f:?}");
    }

    #[test]
    fn negative_step_gives_the_same_figures() {
        let up = step_figures(&record(0.5, 2.0, 1.0, 0.1, 15.0, 0.0), 1.0, 0.5, 2.0, 2.0);
        let down = step_figures(&record(2.0, 0.5, 1.0, 0.1, 15.0, 0.0), 1.0, 2.0, 0.5, 2.0);
        let (up, down) = (up.expect("up"), down.expect("down"));
        assert!((up.overshoot_pct - down.overshoot_pct).abs() < 1e-9);
        assert_eq!(up.settling_time_s, down.settling_time_s);
        assert_eq!(up.rise_time_s, down.rise_time_s);
        // The peak of a downward step is below the target.
        assert!(down.peak < 0.5 && up.peak > 2.0, "{up:?} {down:?}");
    }

    #[test]
    fn noisy_telemetry_at_10_hz() {
        // 10 Hz, noise +-1 % of the step, a 5 % settling band.
        let s = record(0.0, 30.0, 2.0, 0.1, 20.0, 0.3);
        let f = step_figures(&s, 2.0, 0.0, 30.0, 5.0).expect("figures");
        assert!((f.overshoot_pct - 16.3).abs() < 2.0, "{f:?}");
        let ts = f.settling_time_s.expect("settles");
        assert!(ts > 2.0 && ts < 4.5, "{f:?}");
        assert!(f.steady_state_error.abs() < 0.15, "{f:?}");
        // A single wild sample late in the record does not undo the settling.
        let mut spiky = s.clone();
        let n = spiky.len();
        spiky[n - 10].1 += 10.0;
        let g = step_figures(&spiky, 2.0, 0.0, 30.0, 5.0).expect("figures");
        assert_eq!(g.settling_time_s, f.settling_time_s);
    }

    #[test]
    fn unsettled_and_degenerate() {
        // Still ringing at the end: no settling time.
        let s = record(0.0, 1.0, 0.0, 0.01, 2.0, 0.0);
        let f = step_figures(&s, 0.0, 0.0, 1.0, 2.0).expect("figures");
        assert_eq!(f.settling_time_s, None);
        assert!(step_figures(&s, 0.0, 1.0, 1.0, 2.0).is_none());
        assert!(step_figures(&s, 5.0, 0.0, 1.0, 2.0).is_none());
        assert!(step_figures(&s, 0.0, 0.0, 1.0, 0.0).is_none());
    }
}
