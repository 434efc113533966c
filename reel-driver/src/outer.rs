//! The reel's outer loop, SPEC Eq. 39, run by the on-board program every control cycle:
//! `f = f_d + K_L (L - L_d) + K_L' (L' - L_d')`, clamped to `[T_min, T_max]` and rate-limited.

use testbed_config::reel::{OuterLoopGains, ReelLimits};

/// The inputs of Eq. 39 for one cycle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OuterLoopInput {
    /// Equilibrium tension f_d (Eq. 40), N.
    pub desired_tension_n: f64,
    /// Measured tether length L, m.
    pub length_m: f64,
    /// Desired length L_d, m.
    pub desired_length_m: f64,
    /// Measured length rate L', m/s.
    pub rate_m_s: f64,
    /// Desired length rate L_d', m/s.
    pub desired_rate_m_s: f64,
}

/// The tension set-point for this cycle.
///
/// `previous_n` is the set-point sent last cycle (None on the first), `dt_s` the time since.
/// A non-finite input holds the previous set-point (or T_min on the first cycle) rather than
/// passing a NaN to the reel.
pub fn tension_setpoint(
    input: &OuterLoopInput,
    gains: &OuterLoopGains,
    limits: &ReelLimits,
    previous_n: Option<f64>,
    dt_s: f64,
) -> f64 {
    let raw = input.desired_tension_n
        + gains.k_l_n_per_m * (input.length_m - input.desired_length_m)
        + gains.k_l_rate_n_s_per_m * (input.rate_m_s - input.desired_rate_m_s);
    let clamp = |f: f64| f.clamp(limits.tension_min_n, limits.tension_max_n);
    let fallback = clamp(previous_n.unwrap_or(limits.tension_min_n));
    if !raw.is_finite() {
        return fallback;
    }
    let target = clamp(raw);
    match previous_n {
        Some(prev) if prev.is_finite() && dt_s.is_finite() && dt_s >= 0.0 => {
            let step = gains.rate_limit_n_per_s * dt_s;
            clamp(target.clamp(prev - step, prev + step))
        }
        _ => target,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> ReelLimits {
        ReelLimits {
            tension_min_n: 0.3,
            tension_max_n: 4.0,
            inner_tension_min_n: 0.2,
            slack_tension_n: 0.15,
            slack_time_ms: 50,
            over_tension_n: 5.0,
            over_tension_time_ms: 50,
            recovery_margin_n: 0.1,
            max_speed_m_s: 0.3,
        }
    }

    fn gains() -> OuterLoopGains {
        OuterLoopGains {
            k_l_n_per_m: 2.0,
            k_l_rate_n_s_per_m: 1.0,
            rate_limit_n_per_s: 5.0,
        }
    }

    fn input(f_d: f64, dl: f64, dr: f64) -> OuterLoopInput {
        OuterLoopInput {
            desired_tension_n: f_d,
            length_m: 2.0 + dl,
            desired_length_m: 2.0,
            rate_m_s: 0.1 + dr,
            desired_rate_m_s: 0.1,
        }
    }

    #[test]
    fn equation_39_inside_limits() {
        // 1.2 + 2 * 0.1 + 1 * (-0.05) = 1.35
        let f = tension_setpoint(&input(1.2, 0.1, -0.05), &gains(), &limits(), None, 0.06);
        assert!((f - 1.35).abs() < 1e-12, "{f}");
    }

    #[test]
    fn clamped_to_tmin_and_tmax() {
        let lo = tension_setpoint(&input(0.1, -1.0, 0.0), &gains(), &limits(), None, 0.06);
        assert_eq!(lo, 0.3);
        let hi = tension_setpoint(&input(3.9, 1.0, 0.0), &gains(), &limits(), None, 0.06);
        assert_eq!(hi, 4.0);
    }

    #[test]
    fn rate_limited_per_cycle() {
        // 5 N/s over 60 ms: at most 0.3 N per cycle.
        let mut f = 1.0;
        let mut seq = Vec::new();
        for _ in 0..4 {
            f = tension_setpoint(&input(3.0, 0.0, 0.0), &gains(), &limits(), Some(f), 0.06);
            seq.push(f);
        }
        let want = [1.3, 1.6, 1.9, 2.2];
        for (got, want) in seq.iter().zip(want) {
            assert!((got - want).abs() < 1e-12, "{seq:?}");
        }
    }

    #[test]
    fn nan_input_holds_previous() {
        let f = tension_setpoint(
            &input(f64::NAN, 0.0, 0.0),
            &gains(),
            &limits(),
            Some(1.7),
            0.06,
        );
        assert_eq!(f, 1.7);
        let f = tension_setpoint(&input(f64::NAN, 0.0, 0.0), &gains(), &limits(), None, 0.06);
        assert_eq!(f, 0.3);
    }
}
