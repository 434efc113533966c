//! State estimation: heading and gyro bias from gyro rate plus camera heading, and position
//! and velocity from delayed, timestamped camera fixes.
//!
//! Camera fixes reach the simulator about 50 ms after capture. The position filter therefore
//! keeps its state at the capture time of the last accepted fix; a new fix is fused at its own
//! capture time (after predicting to it with the accelerations the thrusters were commanded
//! to give in between), and the estimate the controllers fly on is that state predicted to
//! the cycle time. A short, fixed-size history of the commanded acceleration per cycle makes
//! this possible without allocation.
//!
//! Each floor axis also carries a constant-acceleration state: what acts on the body besides
//! the thrust and tether pull it was told of (docs/formation.md, "Floor tilt"). On the air
//! bearings that is the floor's slope, a force fixed in the floor frame; the position filter
//! estimates it as a slow random walk, and the laws feed it forward.

use crate::cycle::Estimate;
use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};
use rig_api::planar::wrap_angle;
use rig_api::{PoseFix, Timestamp};
use testbed_config::EstimatorGains;

/// Cycles of commanded acceleration and heading kept for delayed fixes (about 2 s at 60 ms,
/// far more than the camera latency or the fix timeout).
pub const HISTORY_CYCLES: usize = 32;

/// A fixed-capacity ring buffer, oldest entry first.
#[derive(Clone, Debug)]
struct Ring<T: Copy, const N: usize> {
    entries: [T; N],
    len: usize,
    next: usize,
}

impl<T: Copy, const N: usize> Ring<T, N> {
    fn new(fill: T) -> Self {
        Ring {
            entries: [fill; N],
            len: 0,
            next: 0,
        }
    }

    fn push(&mut self, value: T) {
        self.entries[self.next] = value;
        self.next = (self.next + 1) % N;
        self.len = (self.len + 1).min(N);
    }

    /// Entries oldest first.
    fn iter(&self) -> impl Iterator<Item = &T> + '_ {
        let first = (self.next + N - self.len) % N;
        (0..self.len).map(move |k| &self.entries[(first + k) % N])
    }

    fn iter_mut(&mut self) -> impl Iterator<Item = &mut T> + '_ {
        self.entries.iter_mut()
    }
}

/// The commanded floor-frame acceleration over one cycle.
#[derive(Clone, Copy, Debug, PartialEq)]
struct AccelSegment {
    start: Timestamp,
    end: Timestamp,
    accel_m_s2: [f64; 2],
}

/// Why a fix was not used.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FixRejection {
    /// Captured no later than the last accepted fix (replayed, duplicated or frozen feed).
    NotNewer,
    /// Further from the prediction than the innovation gate allows.
    Outlier,
    /// The fix's own uncertainty is not a positive finite number.
    BadSigma,
}

/// Seconds as nanoseconds; negative or non-finite is zero.
fn secs_to_ns(s: f64) -> u64 {
    if s.is_finite() && s > 0.0 {
        (s * 1e9).round() as u64
    } else {
        0
    }
}

/// Filter on one floor axis: [position, velocity, unmodelled acceleration]. The
/// acceleration the body was told of is known input; the third state is what acts besides
/// (the floor's slope), a random walk.
#[derive(Clone, Copy, Debug, PartialEq)]
struct AxisFilter {
    state: Vector3<f64>,
    covariance: Matrix3<f64>,
}

impl AxisFilter {
    fn step(&mut self, dt: f64, accel: f64, accel_psd: f64, floor_psd: f64) {
        let f = Matrix3::new(1.0, dt, 0.5 * dt * dt, 0.0, 1.0, dt, 0.0, 0.0, 1.0);
        let a = accel + self.state[2];
        self.state = Vector3::new(
            self.state[0] + self.state[1] * dt + 0.5 * a * dt * dt,
            self.state[1] + a * dt,
            self.state[2],
        );
        let (d2, d3) = (dt * dt, dt * dt * dt);
        let (d4, d5) = (d2 * d2, d3 * d2);
        // White acceleration noise on the velocity, white jerk on the floor's acceleration.
        let q_accel =
            Matrix3::new(d3 / 3.0, d2 / 2.0, 0.0, d2 / 2.0, dt, 0.0, 0.0, 0.0, 0.0) * accel_psd;
        let q_floor = Matrix3::new(
            d5 / 20.0,
            d4 / 8.0,
            d3 / 6.0,
            d4 / 8.0,
            d3 / 3.0,
            d2 / 2.0,
            d3 / 6.0,
            d2 / 2.0,
            dt,
        ) * floor_psd;
        self.covariance = f * self.covariance * f.transpose() + q_accel + q_floor;
    }
}

/// Position and velocity state at the capture time of the last accepted fix.
#[derive(Clone, Copy, Debug, PartialEq)]
struct PositionState {
    time: Timestamp,
    axes: [AxisFilter; 2],
}

/// Heading and gyro bias.
#[derive(Clone, Debug)]
struct HeadingState {
    time: Timestamp,
    heading_rad: f64,
    bias_rad_s: f64,
    last_rate_rad_s: f64,
    covariance: Matrix2<f64>,
    history: Ring<(Timestamp, f64), HISTORY_CYCLES>,
}

impl HeadingState {
    /// The heading estimate at an earlier (or slightly later) time `t`.
    fn heading_at(&self, t: Timestamp) -> f64 {
        if t >= self.time {
            return self.heading_rad
                + (self.last_rate_rad_s - self.bias_rad_s) * t.secs_since(self.time);
        }
        let mut before: Option<(Timestamp, f64)> = None;
        for &(time, heading) in self.history.iter() {
            if time >= t {
                return match before {
                    Some((t0, h0)) => {
                        let span = time.secs_since(t0);
                        if span > 0.0 {
                            h0 + (heading - h0) * t.secs_since(t0) / span
                        } else {
                            heading
                        }
                    }
                    None => heading,
                };
            }
            before = Some((time, heading));
        }
        self.heading_rad
    }
}

/// The on-board estimator.
#[derive(Clone, Debug)]
pub struct Estimator {
    position: Option<PositionState>,
    heading: Option<HeadingState>,
    accel: Ring<AccelSegment, HISTORY_CYCLES>,
    accel_psd: f64,
    floor_psd: f64,
    rate_psd: f64,
    bias_psd: f64,
    gate_sigma: f64,
    initial_velocity_var: f64,
    initial_floor_var: f64,
    initial_bias_var: f64,
    /// The velocity the position filter starts from on its first fix, m/s.
    start_velocity_m_s: [f64; 2],
    /// How long after the first fix the floor state is held at zero, ns.
    floor_hold_ns: u64,
    /// When the floor state is let go (the first fix's time plus the hold), once started.
    floor_released_at: Option<Timestamp>,
}

impl Estimator {
    /// A fresh estimator; it starts on the first fix.
    pub fn new(gains: &EstimatorGains) -> Self {
        Estimator {
            position: None,
            heading: None,
            accel: Ring::new(AccelSegment {
                start: Timestamp::ZERO,
                end: Timestamp::ZERO,
                accel_m_s2: [0.0; 2],
            }),
            accel_psd: gains.accel_noise_m_s2_per_sqrt_hz.powi(2),
            floor_psd: gains.floor_accel_walk_m_s2_per_sqrt_s.powi(2),
            rate_psd: gains.gyro_rate_noise_rad_s_per_sqrt_hz.powi(2),
            bias_psd: gains.gyro_bias_walk_rad_s_per_sqrt_s.powi(2),
            gate_sigma: gains.innovation_gate_sigma,
            initial_velocity_var: gains.initial_velocity_sigma_m_s.powi(2),
            initial_floor_var: gains.initial_floor_accel_sigma_m_s2.powi(2),
            initial_bias_var: gains.initial_gyro_bias_sigma_rad_s.powi(2),
            start_velocity_m_s: [0.0; 2],
            floor_hold_ns: secs_to_ns(gains.floor_accel_hold_s),
            floor_released_at: None,
        }
    }

    /// Drop the floor-acceleration state: it stays at zero with no uncertainty, and the filter
    /// is the constant-velocity one. For the single-simulator modes, whose position integral
    /// removes a floor-fixed force and which feed no estimate of it forward.
    pub fn without_floor_state(mut self) -> Self {
        self.floor_psd = 0.0;
        self.initial_floor_var = 0.0;
        self
    }

    /// Restart the integrated parts for a re-arm: the velocity's uncertainty goes back to
    /// its initial value (so the next fixes, not the coast through a hold, set it) and the
    /// history of commanded accelerations from before the hold is forgotten. Position and
    /// heading are kept, so there is an estimate on every cycle; so are the gyro bias, a
    /// property of the sensor rather than of the flight, and the floor's acceleration, a
    /// property of the floor.
    pub fn restart_integrators(&mut self) {
        let var = self.initial_velocity_var;
        if let Some(p) = self.position.as_mut() {
            for axis in &mut p.axes {
                for k in [0, 2] {
                    axis.covariance[(k, 1)] = 0.0;
                    axis.covariance[(1, k)] = 0.0;
                }
                axis.covariance[(1, 1)] = axis.covariance[(1, 1)].max(var);
            }
        }
        for segment in self.accel.iter_mut() {
            segment.accel_m_s2 = [0.0; 2];
        }
    }

    /// Start the position filter's velocity from `v` (floor frame, m/s) instead of rest on
    /// the first fix: a formation whose profile starts turning says how its bodies move
    /// (with the initial velocity uncertainty still about it). Non-finite values are ignored.
    pub fn set_start_velocity(&mut self, v_m_s: [f64; 2]) {
        if v_m_s.iter().all(|v| v.is_finite()) {
            self.start_velocity_m_s = v_m_s;
        }
    }

    /// Whether a fix has started both filters.
    pub fn is_initialised(&self) -> bool {
        self.position.is_some() && self.heading.is_some()
    }

    /// Record the floor-frame acceleration the thrusters were commanded to give over
    /// `[start, end)`.
    pub fn record_accel(&mut self, start: Timestamp, end: Timestamp, accel_m_s2: [f64; 2]) {
        self.accel.push(AccelSegment {
            start,
            end,
            accel_m_s2,
        });
    }

    /// Predict a position state from its time to `to` through the acceleration history
    /// (stretches the history does not cover are flown with zero acceleration).
    fn predict(&self, mut state: PositionState, to: Timestamp) -> PositionState {
        let mut cursor = state.time;
        let advance =
            |state: &mut PositionState, from: Timestamp, until: Timestamp, a: [f64; 2]| {
                let dt = until.secs_since(from);
                if dt > 0.0 {
                    for (axis, filter) in state.axes.iter_mut().enumerate() {
                        filter.step(dt, a[axis], self.accel_psd, self.floor_psd);
                    }
                }
            };
        for segment in self.accel.iter() {
            if segment.end <= cursor {
                continue;
            }
            if segment.start >= to {
                break;
            }
            if segment.start > cursor {
                advance(&mut state, cursor, segment.start, [0.0; 2]);
                cursor = segment.start;
            }
            let until = segment.end.min(to);
            advance(&mut state, cursor, until, segment.accel_m_s2);
            cursor = until;
        }
        if cursor < to {
            advance(&mut state, cursor, to, [0.0; 2]);
        }
        state.time = to.max(state.time);
        state
    }

    /// Advance the heading filter to `now` with the newest gyro rate (`None`: no gyro yet).
    pub fn propagate_heading(&mut self, now: Timestamp, rate_rad_s: Option<f64>) {
        let (rate_psd, bias_psd) = (self.rate_psd, self.bias_psd);
        let Some(h) = self.heading.as_mut() else {
            return;
        };
        if let Some(rate) = rate_rad_s {
            h.last_rate_rad_s = rate;
        }
        let dt = now.secs_since(h.time);
        if dt <= 0.0 {
            return;
        }
        h.heading_rad += (h.last_rate_rad_s - h.bias_rad_s) * dt;
        let f = Matrix2::new(1.0, -dt, 0.0, 1.0);
        let q = Matrix2::new(rate_psd * dt, 0.0, 0.0, bias_psd * dt);
        h.covariance = f * h.covariance * f.transpose() + q;
        h.time = now;
        h.history.push((now, h.heading_rad));
    }

    /// Fuse one camera fix at its capture time. Position and heading are accepted or
    /// rejected together.
    pub fn apply_fix(&mut self, fix: &PoseFix) -> Result<(), FixRejection> {
        let sigma_ok = |s: f64| s.is_finite() && s > 0.0;
        if !sigma_ok(fix.sigma_pos_m) || !sigma_ok(fix.sigma_heading_rad) {
            return Err(FixRejection::BadSigma);
        }
        let pos_var = fix.sigma_pos_m.powi(2);
        let heading_var = fix.sigma_heading_rad.powi(2);
        let (Some(position), Some(heading)) = (self.position, self.heading.as_ref()) else {
            self.start(fix);
            return Ok(());
        };
        if fix.capture_time <= position.time {
            return Err(FixRejection::NotNewer);
        }
        let gate_sq = self.gate_sigma * self.gate_sigma;

        let mut predicted = self.predict(position, fix.capture_time);
        let measured = [fix.x_m, fix.y_m];
        let mut distance_sq = 0.0;
        for (axis, filter) in predicted.axes.iter().enumerate() {
            let innovation = measured[axis] - filter.state[0];
            distance_sq += innovation * innovation / (filter.covariance[(0, 0)] + pos_var);
        }
        let heading_innovation = wrap_angle(fix.heading_rad - heading.heading_at(fix.capture_time));
        let heading_s = heading.covariance[(0, 0)] + heading_var;
        if distance_sq > gate_sq || heading_innovation * heading_innovation > gate_sq * heading_s {
            return Err(FixRejection::Outlier);
        }

        // Until the floor state is let go it stays at zero with its initial uncertainty: the
        // fixes correct position and velocity only.
        let held = self
            .floor_released_at
            .is_some_and(|at| fix.capture_time.0 < at.0);
        let initial_floor_var = self.initial_floor_var;
        let hold = |f: &mut AxisFilter| {
            for k in 0..2 {
                f.covariance[(k, 2)] = 0.0;
                f.covariance[(2, k)] = 0.0;
            }
            f.covariance[(2, 2)] = initial_floor_var;
            f.state[2] = 0.0;
        };
        for (axis, filter) in predicted.axes.iter_mut().enumerate() {
            if held {
                hold(filter);
            }
            let p = filter.covariance;
            let s = p[(0, 0)] + pos_var;
            let gain = Vector3::new(p[(0, 0)], p[(1, 0)], p[(2, 0)]) / s;
            filter.state += gain * (measured[axis] - filter.state[0]);
            let i_kh = Matrix3::new(
                1.0 - gain[0],
                0.0,
                0.0,
                -gain[1],
                1.0,
                0.0,
                -gain[2],
                0.0,
                1.0,
            );
            filter.covariance = i_kh * p;
            if held {
                hold(filter);
            }
        }
        self.position = Some(predicted);

        if let Some(h) = self.heading.as_mut() {
            let p = h.covariance;
            let gain = Vector2::new(p[(0, 0)], p[(1, 0)]) / heading_s;
            let correction = gain[0] * heading_innovation;
            h.heading_rad += correction;
            h.bias_rad_s += gain[1] * heading_innovation;
            let i_kh = Matrix2::new(1.0 - gain[0], 0.0, -gain[1], 1.0);
            h.covariance = i_kh * p;
            // The stored past headings move with the estimate, so the next delayed fix is
            // compared with the corrected history.
            for entry in h.history.iter_mut() {
                entry.1 += correction;
            }
        }
        Ok(())
    }

    fn start(&mut self, fix: &PoseFix) {
        let axis = |p: f64, v: f64| AxisFilter {
            state: Vector3::new(p, v, 0.0),
            covariance: Matrix3::from_diagonal(&Vector3::new(
                fix.sigma_pos_m.powi(2),
                self.initial_velocity_var,
                self.initial_floor_var,
            )),
        };
        self.floor_released_at = Some(Timestamp(
            fix.capture_time.0.saturating_add(self.floor_hold_ns),
        ));
        self.position = Some(PositionState {
            time: fix.capture_time,
            axes: [
                axis(fix.x_m, self.start_velocity_m_s[0]),
                axis(fix.y_m, self.start_velocity_m_s[1]),
            ],
        });
        let mut history = Ring::new((Timestamp::ZERO, 0.0));
        history.push((fix.capture_time, fix.heading_rad));
        self.heading = Some(HeadingState {
            time: fix.capture_time,
            heading_rad: fix.heading_rad,
            bias_rad_s: 0.0,
            last_rate_rad_s: 0.0,
            covariance: Matrix2::new(
                fix.sigma_heading_rad.powi(2),
                0.0,
                0.0,
                self.initial_bias_var,
            ),
            history,
        });
    }

    /// One-sigma velocity uncertainty per floor axis at the newest fix, m/s.
    pub fn velocity_sigma_m_s(&self) -> Option<[f64; 2]> {
        self.position
            .map(|p| p.axes.map(|a| a.covariance[(1, 1)].max(0.0).sqrt()))
    }

    /// One-sigma uncertainty of the floor's acceleration per floor axis, m/s^2.
    pub fn floor_accel_sigma_m_s2(&self) -> Option<[f64; 2]> {
        self.position
            .map(|p| p.axes.map(|a| a.covariance[(2, 2)].max(0.0).sqrt()))
    }

    /// Capture time of the newest accepted fix.
    pub fn last_fix_time(&self) -> Option<Timestamp> {
        self.position.map(|p| p.time)
    }

    /// The estimate predicted to `now`, once a fix has started the filters.
    pub fn estimate_at(&self, now: Timestamp) -> Option<Estimate> {
        let position = self.predict(self.position?, now);
        let heading = self.heading.as_ref()?;
        let [x, y] = position.axes;
        Some(Estimate {
            x_m: x.state[0],
            y_m: y.state[0],
            vx_m_s: x.state[1],
            vy_m_s: y.state[1],
            heading_rad: wrap_angle(heading.heading_at(now)),
            rate_rad_s: heading.last_rate_rad_s - heading.bias_rad_s,
            gyro_bias_rad_s: heading.bias_rad_s,
            floor_accel_m_s2: [x.state[2], y.state[2]],
            pos_sigma_m: x.covariance[(0, 0)].max(y.covariance[(0, 0)]).sqrt(),
        })
    }
}
