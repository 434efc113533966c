//! A relay on the outer tension loop, for Astrom-Hagglund auto-tuning (docs/tuning.md).
//!
//! While a relay runs in tension mode, motor B's torque is the tension loop's own
//! feed-forward (`(T_set - T_inner_set) x drum radius` less the drum damping on the measured
//! rate) plus or minus the relay amplitude, by the sign of the tension error (set-point minus
//! measured outer tension) with a hysteresis against the gauges' noise. The PID is kept
//! preloaded on the feed-forward, so the loop resumes without a jump when the relay stops.
//! Motor A, the set-point limits, the speed governor and the slack and over-tension
//! reactions work as in a normal tension step.
//!
//! On the speed loop ([`RelayLoop::Speed`], in speed mode) motor B's torque is the measured
//! load (`(T - T_inner_set) x drum radius`, the speed loop's own feed-forward) plus or minus
//! the amplitude by the sign of the speed error (target minus reel-in speed).
//!
//! A tension that leaves the set-point (on the speed loop: the tension at the relay's start)
//! by more than the allowed excursion aborts the experiment into the reel's safe state:
//! motors off, brake on, until the relay is stopped.

/// The loop a relay replaces.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RelayLoop {
    /// The outer tension PID (tension mode).
    Tension,
    /// The speed PI (speed mode).
    Speed,
}

/// A relay experiment on the tension loop.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TensionRelay {
    /// The loop the relay replaces.
    pub on: RelayLoop,
    /// Relay amplitude d on motor B's torque, N m.
    pub amplitude_nm: f64,
    /// Hysteresis on the loop's error: N (tension) or m/s (speed).
    pub hysteresis: f64,
    /// Largest allowed |tension - set-point|, N; beyond it the experiment aborts.
    pub max_excursion_n: f64,
}

/// Where a relay experiment stands.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RelayStatus {
    /// No relay: the PID runs.
    Off,
    /// The relay runs; `sign` is its output's (+1 reels in harder, -1 eases).
    Running {
        /// The relay's side.
        sign: f64,
        /// Steps whose relay torque the motor or speed-governor limits clipped (the relay's
        /// amplitude was then not the one asked: keep it inside the governor's
        /// `speed.kp x limits.max_speed_m_s`).
        clipped_steps: u32,
    },
    /// The tension left its allowed band: motors off and brake on until the relay is stopped.
    Aborted {
        /// The outer tension that aborted it, N.
        tension_n: f64,
        /// The set-point it was held about, N.
        setpoint_n: f64,
    },
}

/// The relay in a controller.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct RelayState {
    pub(crate) spec: TensionRelay,
    pub(crate) status: RelayStatus,
    /// The tension the excursion is judged about on the speed loop (the first step's).
    pub(crate) reference_n: Option<f64>,
}

impl RelayState {
    pub(crate) fn new(spec: TensionRelay) -> Self {
        RelayState {
            spec,
            status: RelayStatus::Running {
                sign: 1.0,
                clipped_steps: 0,
            },
            reference_n: None,
        }
    }

    pub(crate) fn aborted(&self) -> bool {
        matches!(self.status, RelayStatus::Aborted { .. })
    }

    /// Motor B's torque for this step about the feed-forward `ff_nm`, within `min ..= max`,
    /// by the sign of `error` (the loop's), or None if the tension is outside the allowed
    /// excursion about `setpoint_n` (the relay is then aborted).
    pub(crate) fn torque(
        &mut self,
        error: f64,
        (setpoint_n, tension_n): (f64, f64),
        ff_nm: f64,
        (min, max): (f64, f64),
    ) -> Option<f64> {
        let RelayStatus::Running {
            sign,
            mut clipped_steps,
        } = self.status
        else {
            return None;
        };
        let excursion = setpoint_n - tension_n;
        if !error.is_finite()
            || !excursion.is_finite()
            || excursion.abs() > self.spec.max_excursion_n
        {
            self.status = RelayStatus::Aborted {
                tension_n,
                setpoint_n,
            };
            return None;
        }
        // A positive error (tension low, or reeling in too slowly) reels in harder: motor B's
        // torque is reel-in positive.
        let h = self.spec.hysteresis;
        let sign = if sign >= 0.0 {
            if error < -h { -1.0 } else { 1.0 }
        } else if error > h {
            1.0
        } else {
            -1.0
        };
        let wanted = ff_nm + sign * self.spec.amplitude_nm;
        let torque = wanted.clamp(min, max);
        if torque != wanted {
            clipped_steps += 1;
        }
        self.status = RelayStatus::Running {
            sign,
            clipped_steps,
        };
        Some(torque)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn relay() -> RelayState {
        RelayState::new(TensionRelay {
            on: RelayLoop::Tension,
            amplitude_nm: 0.01,
            hysteresis: 0.05,
            max_excursion_n: 1.0,
        })
    }

    #[test]
    fn switches_by_the_error_with_hysteresis_about_the_feed_forward() {
        let mut r = relay();
        let limits = (-1.0, 1.0);
        // Starts reeling in harder; stays so inside the hysteresis.
        assert_eq!(r.torque(-0.04, (1.5, 1.54), 0.02, limits), Some(0.03));
        // Past -eps (tension high): eases.
        assert_eq!(r.torque(-0.06, (1.5, 1.56), 0.02, limits), Some(0.01));
        assert_eq!(r.torque(0.04, (1.5, 1.46), 0.02, limits), Some(0.01));
        assert_eq!(r.torque(0.06, (1.5, 1.44), 0.02, limits), Some(0.03));
        assert!(matches!(
            r.status,
            RelayStatus::Running {
                clipped_steps: 0,
                ..
            }
        ));
    }

    #[test]
    fn clipping_is_counted_and_an_excursion_aborts() {
        let mut r = relay();
        assert_eq!(r.torque(0.1, (1.5, 1.4), 0.02, (-1.0, 0.025)), Some(0.025));
        assert!(matches!(
            r.status,
            RelayStatus::Running {
                clipped_steps: 1,
                ..
            }
        ));
        assert_eq!(r.torque(1.2, (1.5, 0.3), 0.02, (-1.0, 1.0)), None);
        assert!(r.aborted());
        // Aborted stays aborted.
        assert_eq!(r.torque(0.0, (1.5, 1.5), 0.02, (-1.0, 1.0)), None);
    }
}
