//! The commanded motion of one simulator: a held pose or a minimum-jerk slew.

use rig_api::planar::wrap_angle;
use serde::Serialize;
use testbed_config::{Pose, Reference};

/// The reference at one instant, floor frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct RefState {
    /// Position x, m.
    pub x_m: f64,
    /// Position y, m.
    pub y_m: f64,
    /// Heading, rad (not wrapped: a slew may turn through more than pi).
    pub heading_rad: f64,
    /// Velocity x, m/s.
    pub vx_m_s: f64,
    /// Velocity y, m/s.
    pub vy_m_s: f64,
    /// Angular rate, rad/s.
    pub rate_rad_s: f64,
    /// Acceleration x, m/s^2.
    pub ax_m_s2: f64,
    /// Acceleration y, m/s^2.
    pub ay_m_s2: f64,
    /// Angular acceleration, rad/s^2.
    pub alpha_rad_s2: f64,
}

/// A reference trajectory built once from a scenario, sampled every cycle without allocating.
#[derive(Clone, Debug, PartialEq)]
pub struct ReferenceTrajectory {
    from: [f64; 3],
    to: [f64; 3],
    start_s: f64,
    duration_s: f64,
    /// A drive: the velocity reached after the ramp (`duration_s` is then the ramp).
    drive_m_s: Option<[f64; 2]>,
}

impl ReferenceTrajectory {
    /// From a scenario's reference and the simulator's initial pose.
    ///
    /// A slew turns the short way round from the initial heading to the target heading.
    pub fn from_config(reference: &Reference, initial: &Pose) -> Self {
        let pose = |p: &Pose| [p.x_m, p.y_m, p.heading_deg.to_radians()];
        match reference {
            Reference::Hold { target } => ReferenceTrajectory {
                from: pose(target),
                to: pose(target),
                start_s: 0.0,
                duration_s: 0.0,
                drive_m_s: None,
            },
            Reference::Drive(d) => ReferenceTrajectory {
                from: pose(initial),
                to: pose(initial),
                start_s: d.start_s,
                duration_s: d.ramp_s,
                drive_m_s: Some(d.velocity_m_s),
            },
            Reference::Slew(slew) => {
                let from = pose(initial);
                let mut to = pose(&slew.target);
                to[2] = from[2] + wrap_angle(to[2] - from[2]);
                ReferenceTrajectory {
                    from,
                    to,
                    start_s: slew.start_s,
                    duration_s: slew.duration_s,
                    drive_m_s: None,
                }
            }
        }
    }

    /// A constant pose (heading in rad).
    pub fn hold(x_m: f64, y_m: f64, heading_rad: f64) -> Self {
        ReferenceTrajectory {
            from: [x_m, y_m, heading_rad],
            to: [x_m, y_m, heading_rad],
            start_s: 0.0,
            duration_s: 0.0,
            drive_m_s: None,
        }
    }

    /// A minimum-jerk slew from `from` to `to` (x m, y m, heading rad; turning the short
    /// way) starting at `start_s` and lasting `duration_s`, then a hold.
    pub fn slew_between(from: [f64; 3], to: [f64; 3], start_s: f64, duration_s: f64) -> Self {
        let mut to = to;
        to[2] = from[2] + wrap_angle(to[2] - from[2]);
        ReferenceTrajectory {
            from,
            to,
            start_s,
            duration_s: duration_s.max(0.0),
            drive_m_s: None,
        }
    }

    /// The pose the reference ends in (x m, y m, heading rad); a drive has none.
    pub fn final_pose(&self) -> Option<[f64; 3]> {
        match self.drive_m_s {
            Some(_) => None,
            None => Some(self.to),
        }
    }

    /// A drive: rest until `start_s`, a minimum-jerk ramp of the velocity over `duration_s`,
    /// then the constant velocity; the heading is held.
    fn sample_drive(&self, v: [f64; 2], t_s: f64) -> RefState {
        let ramp = self.duration_s.max(1e-9);
        let tau = ((t_s - self.start_s) / ramp).max(0.0);
        // Speed fraction s(tau), its integral S(tau) and derivative, on the ramp.
        let (s, integral, ds) = if tau >= 1.0 {
            (1.0, 0.5 + (tau - 1.0), 0.0)
        } else {
            let t2 = tau * tau;
            let t3 = t2 * tau;
            (
                t3 * (10.0 - 15.0 * tau + 6.0 * t2),
                t2 * t2 * (2.5 - 3.0 * tau + t2),
                30.0 * t2 * (1.0 - 2.0 * tau + t2) / ramp,
            )
        };
        RefState {
            x_m: self.from[0] + v[0] * ramp * integral,
            y_m: self.from[1] + v[1] * ramp * integral,
            heading_rad: self.from[2],
            vx_m_s: v[0] * s,
            vy_m_s: v[1] * s,
            rate_rad_s: 0.0,
            ax_m_s2: v[0] * ds,
            ay_m_s2: v[1] * ds,
            alpha_rad_s2: 0.0,
        }
    }

    /// The reference at `t_s` seconds since the run's epoch.
    pub fn sample(&self, t_s: f64) -> RefState {
        if let Some(v) = self.drive_m_s {
            return self.sample_drive(v, t_s);
        }
        // Minimum-jerk blend s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5: zero velocity and
        // acceleration at both ends, so the feed-forward never jumps.
        let (s, ds, dds) = if self.duration_s > 0.0 && t_s > self.start_s {
            let tau = ((t_s - self.start_s) / self.duration_s).min(1.0);
            if tau >= 1.0 {
                (1.0, 0.0, 0.0)
            } else {
                let t2 = tau * tau;
                let t3 = t2 * tau;
                let d = self.duration_s;
                (
                    t3 * (10.0 - 15.0 * tau + 6.0 * t2),
                    30.0 * t2 * (1.0 - 2.0 * tau + t2) / d,
                    60.0 * tau * (1.0 - 3.0 * tau + 2.0 * t2) / (d * d),
                )
            }
        } else if self.duration_s > 0.0 {
            (0.0, 0.0, 0.0)
        } else {
            (1.0, 0.0, 0.0)
        };
        let delta = [
            self.to[0] - self.from[0],
            self.to[1] - self.from[1],
            self.to[2] - self.from[2],
        ];
        RefState {
            x_m: self.from[0] + s * delta[0],
            y_m: self.from[1] + s * delta[1],
            heading_rad: self.from[2] + s * delta[2],
            vx_m_s: ds * delta[0],
            vy_m_s: ds * delta[1],
            rate_rad_s: ds * delta[2],
            ax_m_s2: dds * delta[0],
            ay_m_s2: dds * delta[1],
            alpha_rad_s2: dds * delta[2],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use testbed_config::SlewReference;

    fn slew() -> ReferenceTrajectory {
        let initial = Pose {
            x_m: 2.0,
            y_m: 1.5,
            heading_deg: 0.0,
        };
        let reference = Reference::Slew(SlewReference {
            start_s: 2.0,
            duration_s: 20.0,
            target: Pose {
                x_m: 3.0,
                y_m: 1.5,
                heading_deg: 90.0,
            },
        });
        ReferenceTrajectory::from_config(&reference, &initial)
    }

    #[test]
    fn slew_starts_and_ends_at_rest_and_peaks_mid_way() {
        let r = slew();
        let a = r.sample(0.0);
        assert_eq!((a.x_m, a.vx_m_s, a.ax_m_s2), (2.0, 0.0, 0.0));
        let mid = r.sample(12.0);
        assert!((mid.x_m - 2.5).abs() < 1e-12);
        // Peak speed of a minimum-jerk move is 1.875 L / T.
        assert!((mid.vx_m_s - 1.875 / 20.0).abs() < 1e-12);
        assert!((mid.rate_rad_s - 1.875 * std::f64::consts::FRAC_PI_2 / 20.0).abs() < 1e-12);
        let end = r.sample(30.0);
        assert_eq!((end.x_m, end.vx_m_s), (3.0, 0.0));
        assert!((end.heading_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    }

    #[test]
    fn slew_derivatives_are_consistent() {
        let r = slew();
        let h = 1e-5;
        for t in [3.0, 7.5, 12.0, 19.0] {
            let (a, b, m) = (r.sample(t - h), r.sample(t + h), r.sample(t));
            assert!(((b.x_m - a.x_m) / (2.0 * h) - m.vx_m_s).abs() < 1e-8);
            assert!(((b.vx_m_s - a.vx_m_s) / (2.0 * h) - m.ax_m_s2).abs() < 1e-8);
            assert!(((b.rate_rad_s - a.rate_rad_s) / (2.0 * h) - m.alpha_rad_s2).abs() < 1e-8);
        }
    }

    #[test]
    fn hold_is_constant_and_slew_turns_the_short_way() {
        let hold = ReferenceTrajectory::from_config(
            &Reference::Hold {
                target: Pose {
                    x_m: 2.5,
                    y_m: 1.5,
                    heading_deg: 10.0,
                },
            },
            &Pose {
                x_m: 0.0,
                y_m: 0.0,
                heading_deg: 0.0,
            },
        );
        assert_eq!(hold.sample(0.0), hold.sample(100.0));
        assert!((hold.sample(5.0).heading_rad - 10f64.to_radians()).abs() < 1e-12);

        let turn = ReferenceTrajectory::from_config(
            &Reference::Slew(SlewReference {
                start_s: 0.0,
                duration_s: 10.0,
                target: Pose {
                    x_m: 1.0,
                    y_m: 1.0,
                    heading_deg: -170.0,
                },
            }),
            &Pose {
                x_m: 1.0,
                y_m: 1.0,
                heading_deg: 170.0,
            },
        );
        let end = turn.sample(10.0).heading_rad;
        assert!((end - 190f64.to_radians()).abs() < 1e-9, "{end}");
    }
}
