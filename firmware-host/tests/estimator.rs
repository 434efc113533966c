//! The estimator: convergence, latency compensation with the commanded-acceleration history,
//! outlier rejection and gyro bias.

mod common;

use firmware_host::estimator::{Estimator, FixRejection};
use rig_api::{PoseFix, Timestamp};

const CYCLE_NS: u64 = 60_000_000;
const FIX_PERIOD_NS: u64 = 33_333_333;
const LATENCY_NS: u64 = 50_000_000;

fn fix(t: Timestamp, x: f64, y: f64, heading: f64) -> PoseFix {
    PoseFix {
        simulator: 1,
        capture_time: t,
        x_m: x,
        y_m: y,
        heading_rad: heading,
        sigma_pos_m: 0.001,
        sigma_heading_rad: 0.005,
    }
}

/// Piecewise-constant acceleration per cycle, integrated exactly: the truth of the tests.
struct Truth {
    x: f64,
    v: f64,
    t: f64,
}

impl Truth {
    fn advance(&mut self, to: f64, accel: impl Fn(f64) -> f64, step: f64) {
        while self.t < to - 1e-12 {
            let k = (self.t / step + 1e-9).floor();
            let next = ((k + 1.0) * step).min(to);
            let a = accel(self.t);
            let dt = next - self.t;
            self.x += self.v * dt + 0.5 * a * dt * dt;
            self.v += a * dt;
            self.t = next;
        }
    }
}

/// Per cycle: time, estimated x and vx, true x and vx.
type Track = Vec<(Timestamp, f64, f64, f64, f64)>;

/// Run cycles with fixes arriving `LATENCY_NS` after capture; returns the estimator and the
/// truth history sampled per cycle.
fn fly(cycles: u64, accel: impl Fn(f64) -> f64 + Copy, record_history: bool) -> (Estimator, Track) {
    let gains = common::gains();
    let mut est = Estimator::new(&gains.estimator);
    let truth_at = |t: f64| {
        let mut tr = Truth {
            x: 1.0,
            v: 0.02,
            t: 0.0,
        };
        tr.advance(t, accel, CYCLE_NS as f64 * 1e-9);
        (tr.x, tr.v)
    };
    let mut next_capture = 0u64;
    let mut out = Vec::new();
    for k in 1..=cycles {
        let now = Timestamp(k * CYCLE_NS);
        while next_capture + LATENCY_NS <= now.0 {
            let t = Timestamp(next_capture);
            let (x, _) = truth_at(t.as_secs_f64());
            est.apply_fix(&fix(t, x, 0.5, 0.0))
                .expect("clean fix accepted");
            next_capture += FIX_PERIOD_NS;
        }
        est.propagate_heading(now, Some(0.0));
        let e = est.estimate_at(now).expect("initialised");
        let (x, v) = truth_at(now.as_secs_f64());
        out.push((now, e.x_m, e.vx_m_s, x, v));
        let a = if record_history {
            accel(now.as_secs_f64())
        } else {
            0.0
        };
        est.record_accel(now, Timestamp(now.0 + CYCLE_NS), [a, 0.0]);
    }
    (est, out)
}

/// A re-arm restarts the integrated parts: the velocity's uncertainty goes back to its
/// initial value, so the first fixes after a hold set it; the position is kept.
#[test]
fn a_restart_reopens_the_velocity_and_keeps_the_position() {
    let gains = common::gains();
    let (mut est, track) = fly(300, |_| 0.0, true);
    let &(now, x, _, _, _) = track.last().expect("ran");
    let converged = est.velocity_sigma_m_s().expect("initialised");
    let initial = gains.estimator.initial_velocity_sigma_m_s;
    assert!(
        converged.iter().all(|s| *s < 0.5 * initial),
        "converged {converged:?}, initial {initial}"
    );
    est.restart_integrators();
    let reopened = est.velocity_sigma_m_s().expect("still initialised");
    for s in reopened {
        assert!((s - initial).abs() < 1e-12, "{reopened:?} vs {initial}");
    }
    let after = est.estimate_at(now).expect("an estimate on every cycle");
    assert!(
        (after.x_m - x).abs() < 1e-9,
        "position kept: {} vs {x}",
        after.x_m
    );
}

#[test]
fn converges_on_noiseless_fixes_at_constant_velocity() {
    let (_, track) = fly(300, |_| 0.0, true);
    let &(_, x, v, tx, tv) = track.last().expect("ran");
    assert!((x - tx).abs() < 2e-4, "position {x} vs {tx}");
    assert!((v - tv).abs() < 2e-3, "velocity {v} vs {tv}");
}

#[test]
fn delayed_fixes_are_predicted_to_now_with_the_commanded_acceleration() {
    // Thrust on from 10 s: 0.05 m/s^2 on alternate cycles (the position cycles).
    let accel = |t: f64| {
        let k = (t / 0.06 + 1e-9).floor() as u64;
        if t >= 10.0 && k % 2 == 0 { 0.05 } else { 0.0 }
    };
    let (_, with_history) = fly(250, accel, true);
    let (_, without) = fly(250, accel, false);
    let worst = |track: &[(Timestamp, f64, f64, f64, f64)]| {
        track
            .iter()
            .filter(|s| s.0.as_secs_f64() > 10.5)
            .map(|s| (s.1 - s.3).abs())
            .fold(0.0, f64::max)
    };
    let (good, bad) = (worst(&with_history), worst(&without));
    println!(
        "worst position error while accelerating: with history {good:.2e} m, without {bad:.2e} m"
    );
    assert!(
        good < 2e-4,
        "with the history the prediction matches the truth: {good}"
    );
    assert!(
        bad > 5.0 * good,
        "ignoring the history is visibly worse: {bad} vs {good}"
    );
}

#[test]
fn an_outlier_fix_is_rejected_and_leaves_the_estimate_alone() {
    let (mut est, track) = fly(100, |_| 0.0, true);
    let now = track.last().expect("ran").0;
    let before = est.estimate_at(now).expect("initialised");
    let later = Timestamp(now.0 - 10_000_000);
    let wild = fix(later, before.x_m + 0.3, 0.5, 0.0);
    assert_eq!(est.apply_fix(&wild), Err(FixRejection::Outlier));
    let turned = fix(later, before.x_m, 0.5, 0.5);
    assert_eq!(est.apply_fix(&turned), Err(FixRejection::Outlier));
    assert_eq!(est.estimate_at(now), Some(before));
    // A replayed fix (not newer than the last accepted) is refused too.
    let last = est.last_fix_time().expect("fixes accepted");
    assert_eq!(
        est.apply_fix(&fix(last, before.x_m, 0.5, 0.0)),
        Err(FixRejection::NotNewer)
    );
    let mut bad_sigma = fix(later, before.x_m, 0.5, 0.0);
    bad_sigma.sigma_pos_m = 0.0;
    assert_eq!(est.apply_fix(&bad_sigma), Err(FixRejection::BadSigma));
}

#[test]
fn gyro_bias_is_learned_from_camera_heading() {
    let gains = common::gains();
    let mut est = Estimator::new(&gains.estimator);
    let bias = 0.002; // rad/s: the gyro reads this while the body does not turn
    let mut next_capture = 0u64;
    for k in 1..=1000u64 {
        let now = Timestamp(k * CYCLE_NS);
        while next_capture + LATENCY_NS <= now.0 {
            est.apply_fix(&fix(Timestamp(next_capture), 1.0, 1.0, 0.3))
                .expect("clean fix");
            next_capture += FIX_PERIOD_NS;
        }
        est.propagate_heading(now, Some(bias));
    }
    let e = est
        .estimate_at(Timestamp(1000 * CYCLE_NS))
        .expect("initialised");
    assert!(
        (e.gyro_bias_rad_s - bias).abs() < 2e-4,
        "bias {}",
        e.gyro_bias_rad_s
    );
    assert!(e.rate_rad_s.abs() < 2e-4, "rate {}", e.rate_rad_s);
    assert!(
        (e.heading_rad - 0.3).abs() < 2e-3,
        "heading {}",
        e.heading_rad
    );
}

/// An acceleration nobody told the filter of (the floor's slope, 1.5 mm/s^2 along x) is held
/// at zero for `floor_accel_hold_s` after the first fix, then learned.
#[test]
fn the_floor_state_is_held_for_its_first_seconds_then_reads_the_slope() {
    let slope = 0.0015;
    let hold_s = common::gains().estimator.floor_accel_hold_s;
    assert!(hold_s > 1.0, "the shipped gains hold the state: {hold_s}");
    let held_cycles = ((hold_s - 0.5) / (CYCLE_NS as f64 * 1e-9)) as u64;
    let (est, _) = fly(held_cycles, |_| slope, false);
    let now = Timestamp(held_cycles * CYCLE_NS);
    let e = est.estimate_at(now).expect("initialised");
    assert_eq!(e.floor_accel_m_s2, [0.0, 0.0], "held: {e:?}");
    let cycles = ((hold_s + 60.0) / (CYCLE_NS as f64 * 1e-9)) as u64;
    let (est, _) = fly(cycles, |_| slope, false);
    let e = est
        .estimate_at(Timestamp(cycles * CYCLE_NS))
        .expect("initialised");
    assert!(
        // A slow state (so that what turns with the formation averages out of it): 88 % of
        // the slope a minute after the hold.
        e.floor_accel_m_s2[0] > 0.8 * slope
            && e.floor_accel_m_s2[0] < 1.05 * slope
            && e.floor_accel_m_s2[1].abs() < 1e-5,
        "learned: {:?}",
        e.floor_accel_m_s2
    );
}
