//! A discrete PID for the tension loops.
//!
//! - The integral is stored as the running sum of `Ki e dt`, so a change of `Ki` never moves
//!   the output; a change of `Kp` is made bumpless by moving the old and new proportional
//!   terms' difference into the integral.
//! - The derivative acts on the measurement, not the error, so a set-point step gives no kick;
//!   it goes through a first-order filter (backward Euler, time constant `derivative_filter_s`).
//! - Back-calculation anti-windup: the integral is pulled toward the value that would have kept
//!   the output inside its limits, with tracking time constant `tracking_s`.
//! - Output limits and an output rate limit are applied every step.
//!
//! The output at step k is `ff + Kp e_k + I_k + D_k`, where `I_k` sums `Ki e dt` up to step
//! k-1 (forward Euler), so a step sequence can be checked by hand.

/// PID gains, in whatever units the loop uses (the reel: N m per N).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PidGains {
    /// Proportional gain.
    pub kp: f64,
    /// Integral gain, per second.
    pub ki: f64,
    /// Derivative gain, seconds.
    pub kd: f64,
    /// Derivative filter time constant, s (0 = unfiltered).
    pub derivative_filter_s: f64,
    /// Back-calculation tracking time constant, s.
    pub tracking_s: f64,
}

/// Limits applied to one step's output.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OutputLimits {
    /// Lowest output.
    pub min: f64,
    /// Highest output.
    pub max: f64,
    /// Largest change per second (infinite for none).
    pub rate_per_s: f64,
}

/// The controller's memory.
#[derive(Clone, Debug, PartialEq)]
pub struct Pid {
    gains: PidGains,
    integral: f64,
    derivative: f64,
    last_measurement: Option<f64>,
    last_error: f64,
    last_output: f64,
}

impl Pid {
    /// A controller at rest with zero output.
    pub fn new(gains: PidGains) -> Self {
        Self {
            gains,
            integral: 0.0,
            derivative: 0.0,
            last_measurement: None,
            last_error: 0.0,
            last_output: 0.0,
        }
    }

    /// The gains in use.
    pub fn gains(&self) -> PidGains {
        self.gains
    }

    /// The stored integral term (sum of `Ki e dt` plus anti-windup corrections).
    pub fn integral(&self) -> f64 {
        self.integral
    }

    /// The last output.
    pub fn last_output(&self) -> f64 {
        self.last_output
    }

    /// Change gains without a jump in the output: the proportional term's change at the last
    /// error moves into the integral (the derivative's change is small and filtered, and is
    /// moved too).
    pub fn set_gains(&mut self, gains: PidGains) {
        self.integral += (self.gains.kp - gains.kp) * self.last_error
            + (self.gains.kd - gains.kd) * self.derivative;
        self.gains = gains;
    }

    /// Take over from another loop: the next output continues from `output` given the
    /// current feed-forward, set-point and measurement (bumpless mode change).
    pub fn preload(&mut self, output: f64, feedforward: f64, setpoint: f64, measurement: f64) {
        let error = setpoint - measurement;
        self.derivative = 0.0;
        self.last_measurement = Some(measurement);
        self.last_error = error;
        self.integral = output - feedforward - self.gains.kp * error;
        self.last_output = output;
    }

    /// One step: returns the limited output.
    pub fn update(
        &mut self,
        setpoint: f64,
        measurement: f64,
        feedforward: f64,
        dt_s: f64,
        limits: OutputLimits,
    ) -> f64 {
        if !dt_s.is_finite() || dt_s <= 0.0 || !setpoint.is_finite() || !measurement.is_finite() {
            // Nothing sound to compute from: hold the last output, inside the limits.
            self.last_output = self
                .last_output
                .clamp(limits.min, limits.max.max(limits.min));
            return self.last_output;
        }
        let g = self.gains;
        let error = setpoint - measurement;
        let raw_rate = match self.last_measurement {
            Some(prev) => -(measurement - prev) / dt_s,
            None => 0.0,
        };
        let alpha = dt_s / (g.derivative_filter_s.max(0.0) + dt_s);
        self.derivative += alpha * (raw_rate - self.derivative);

        let unlimited = feedforward + g.kp * error + self.integral + g.kd * self.derivative;
        let max = limits.max.max(limits.min);
        let mut output = unlimited.clamp(limits.min, max);
        if limits.rate_per_s.is_finite() && limits.rate_per_s >= 0.0 {
            let step = limits.rate_per_s * dt_s;
            output = output.clamp(self.last_output - step, self.last_output + step);
        }
        let tracking = if g.tracking_s > 0.0 {
            dt_s / g.tracking_s
        } else {
            0.0
        };
        self.integral += g.ki * error * dt_s + tracking * (output - unlimited);
        self.last_measurement = Some(measurement);
        self.last_error = error;
        self.last_output = output;
        output
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const OPEN: OutputLimits = OutputLimits {
        min: -1e9,
        max: 1e9,
        rate_per_s: f64::INFINITY,
    };

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn exact_step_sequence_pi() {
        // kp 2, ki 1, dt 0.1, set-point 1, measurement 0 held: e = 1 each step.
        // I_k = 0.1 k, so the outputs are 2.0, 2.1, 2.2, 2.3.
        let mut pid = Pid::new(PidGains {
            kp: 2.0,
            ki: 1.0,
            kd: 0.0,
            derivative_filter_s: 0.0,
            tracking_s: 0.1,
        });
        let outs: Vec<f64> = (0..4)
            .map(|_| pid.update(1.0, 0.0, 0.0, 0.1, OPEN))
            .collect();
        for (k, out) in outs.iter().enumerate() {
            assert!(close(*out, 2.0 + 0.1 * k as f64), "step {k}: {out}");
        }
        assert!(close(pid.integral(), 0.4));
    }

    #[test]
    fn exact_step_sequence_with_filtered_derivative_and_feedforward() {
        // kd 0.5, filter 0.1 s, dt 0.1 -> alpha 0.5. Measurement 0, 1, 1, 1; set-point 1.
        // Raw rate: 0, -10, 0, 0; filtered: 0, -5, -2.5, -1.25. ff = 0.25, kp = 1, ki = 0.
        let mut pid = Pid::new(PidGains {
            kp: 1.0,
            ki: 0.0,
            kd: 0.5,
            derivative_filter_s: 0.1,
            tracking_s: 1.0,
        });
        let ys = [0.0, 1.0, 1.0, 1.0];
        let expected = [1.25, 0.25 - 2.5, 0.25 - 1.25, 0.25 - 0.625];
        for (y, want) in ys.iter().zip(expected) {
            let out = pid.update(1.0, *y, 0.25, 0.1, OPEN);
            assert!(close(out, want), "got {out}, want {want}");
        }
    }

    #[test]
    fn no_derivative_kick_on_setpoint_step() {
        let gains = PidGains {
            kp: 0.0,
            ki: 0.0,
            kd: 10.0,
            derivative_filter_s: 0.01,
            tracking_s: 1.0,
        };
        let mut pid = Pid::new(gains);
        pid.update(0.5, 0.5, 0.0, 0.01, OPEN);
        // The set-point jumps; the measurement does not move: the derivative term stays zero.
        let out = pid.update(2.0, 0.5, 0.0, 0.01, OPEN);
        assert_eq!(out, 0.0);
        // The measurement moves up: the derivative opposes it.
        let out = pid.update(2.0, 0.6, 0.0, 0.01, OPEN);
        assert!(
            out < -1.0,
            "derivative on measurement must oppose a rise, got {out}"
        );
    }

    #[test]
    fn recovers_from_windup_after_saturation() {
        let gains = PidGains {
            kp: 1.0,
            ki: 5.0,
            kd: 0.0,
            derivative_filter_s: 0.0,
            tracking_s: 0.05,
        };
        let limits = OutputLimits {
            min: -1.0,
            max: 1.0,
            rate_per_s: f64::INFINITY,
        };
        let mut with_aw = Pid::new(gains);
        let mut without_aw = Pid::new(PidGains {
            tracking_s: 0.0,
            ..gains
        });
        // 5 s saturated by a large error.
        for _ in 0..500 {
            with_aw.update(10.0, 0.0, 0.0, 0.01, limits);
            without_aw.update(10.0, 0.0, 0.0, 0.01, limits);
        }
        // Back-calculation keeps the integral near the limit minus the P term: ~ 1 - 10.
        assert!(with_aw.integral() < 0.0, "integral {}", with_aw.integral());
        assert!(without_aw.integral() > 200.0);
        // Error reverses: the protected loop leaves saturation at once, the other stays stuck.
        let a = with_aw.update(0.0, 0.5, 0.0, 0.01, limits);
        let b = without_aw.update(0.0, 0.5, 0.0, 0.01, limits);
        assert!(
            a < 1.0,
            "anti-windup loop must leave the limit immediately, got {a}"
        );
        assert_eq!(b, 1.0);
        let mut steps = 0;
        while with_aw.update(0.0, 0.5, 0.0, 0.01, limits) > -0.4 && steps < 1000 {
            steps += 1;
        }
        assert!(steps < 100, "took {steps} steps to recover");
    }

    #[test]
    fn gain_change_is_bumpless() {
        let mut pid = Pid::new(PidGains {
            kp: 1.0,
            ki: 2.0,
            kd: 0.1,
            derivative_filter_s: 0.02,
            tracking_s: 0.1,
        });
        let mut y = 0.0;
        let mut last = 0.0;
        for _ in 0..50 {
            last = pid.update(1.0, y, 0.0, 0.01, OPEN);
            y += 0.005;
        }
        pid.set_gains(PidGains {
            kp: 4.0,
            ki: 8.0,
            kd: 0.3,
            derivative_filter_s: 0.02,
            tracking_s: 0.1,
        });
        let next = pid.update(1.0, y, 0.0, 0.01, OPEN);
        // Without the transfer the jump would be 3 * e ~ 2.2; with it, only the one step's
        // normal change remains.
        assert!((next - last).abs() < 0.05, "jump {}", next - last);
    }

    #[test]
    fn rate_limit_and_preload() {
        let mut pid = Pid::new(PidGains {
            kp: 100.0,
            ki: 0.0,
            kd: 0.0,
            derivative_filter_s: 0.0,
            tracking_s: 0.1,
        });
        let limits = OutputLimits {
            min: -10.0,
            max: 10.0,
            rate_per_s: 2.0,
        };
        assert!(close(pid.update(1.0, 0.0, 0.0, 0.01, limits), 0.02));
        assert!(close(pid.update(1.0, 0.0, 0.0, 0.01, limits), 0.04));
        pid.preload(3.0, 1.0, 2.0, 2.0);
        assert!(close(pid.update(2.0, 2.0, 1.0, 0.01, OPEN), 3.0));
    }

    #[test]
    fn bad_numbers_hold_the_output() {
        let mut pid = Pid::new(PidGains {
            kp: 1.0,
            ki: 1.0,
            kd: 0.0,
            derivative_filter_s: 0.0,
            tracking_s: 0.1,
        });
        let first = pid.update(1.0, 0.0, 0.0, 0.01, OPEN);
        assert_eq!(pid.update(1.0, f64::NAN, 0.0, 0.01, OPEN), first);
        assert_eq!(pid.update(1.0, 0.0, 0.0, 0.0, OPEN), first);
    }
}
