//! Thruster allocation against the fuel optimum, pair shift, impulse carry, minimum on-time
//! and saturation.

mod common;

use core::time::Duration;
use firmware_host::{Allocator, CycleKind, Wrench};
use minilp::{ComparisonOp, OptimizationDirection, Problem};
use nalgebra::Vector3;
use rig_api::THRUSTER_COUNT;
use rig_api::planar::SplitMix64;

fn allocator() -> Allocator {
    Allocator::new(&common::rig()).expect("shipped rig allocates")
}

/// Minimum total duty subject to B u = w, 0 <= u <= 1 (None if infeasible).
fn lp_optimum(alloc: &Allocator, w: &Vector3<f64>) -> Option<f64> {
    let b = alloc.effectiveness();
    let mut problem = Problem::new(OptimizationDirection::Minimize);
    let vars: Vec<_> = (0..THRUSTER_COUNT)
        .map(|_| problem.add_var(1.0, (0.0, 1.0)))
        .collect();
    for row in 0..3 {
        let terms: Vec<_> = vars
            .iter()
            .enumerate()
            .map(|(i, v)| (*v, b[(row, i)]))
            .collect();
        problem.add_constraint(terms.as_slice(), ComparisonOp::Eq, w[row]);
    }
    problem.solve().ok().map(|s| s.objective())
}

fn product(alloc: &Allocator, duty: &[f64; THRUSTER_COUNT]) -> Vector3<f64> {
    let mut v = Vector3::zeros();
    for (i, d) in duty.iter().enumerate() {
        v += alloc.effectiveness().column(i) * *d;
    }
    v
}

#[test]
fn each_thruster_alone_pushes_and_turns_the_way_its_geometry_says() {
    let alloc = allocator();
    let b = alloc.effectiveness();
    // (Fx, Fy, torque) signs for T1..T8 from the rig file's layout: T1/T2 push +x from the
    // back, T3/T4 push -x from the front, T5/T6 push +y from the right, T7/T8 -y from the left.
    let expected = [
        (1, 0, -1),
        (1, 0, 1),
        (-1, 0, 1),
        (-1, 0, -1),
        (0, 1, 1),
        (0, 1, -1),
        (0, -1, -1),
        (0, -1, 1),
    ];
    let sign = |v: f64| {
        if v > 1e-12 {
            1
        } else if v < -1e-12 {
            -1
        } else {
            0
        }
    };
    for (i, e) in expected.iter().enumerate() {
        let got = (sign(b[(0, i)]), sign(b[(1, i)]), sign(b[(2, i)]));
        assert_eq!(got, *e, "thruster T{}", i + 1);
        assert!(
            (b[(2, i)].abs() - 0.444).abs() < 1e-12,
            "each valve gives 0.444 N m"
        );
        assert!((b[(0, i)].hypot(b[(1, i)]) - 2.22).abs() < 1e-12);
    }
    let pairs: Vec<_> = alloc.opposed_pairs().collect();
    assert_eq!(pairs, vec![(0, 2), (1, 3), (4, 6), (5, 7)]);
}

#[test]
fn pair_shift_is_exact_non_negative_and_near_the_lp_fuel_optimum() {
    let alloc = allocator();
    let mut rng = SplitMix64::new(7);
    let mut worst = [1.0_f64; 3];
    let mut tested = [0usize; 3];
    for n in 0..3000 {
        let class = n % 3;
        let w = match class {
            0 => Vector3::new(rng.uniform_in(-4.4, 4.4), rng.uniform_in(-4.4, 4.4), 0.0),
            1 => Vector3::new(0.0, 0.0, rng.uniform_in(-0.88, 0.88)),
            _ => Vector3::new(
                rng.uniform_in(-3.0, 3.0),
                rng.uniform_in(-3.0, 3.0),
                rng.uniform_in(-0.6, 0.6),
            ),
        };
        let (duty, saturated) = alloc.solve_duty(&w);
        if saturated {
            continue;
        }
        let Some(optimum) = lp_optimum(&alloc, &w) else {
            continue;
        };
        assert!(duty.iter().all(|d| (0.0..=1.0).contains(d)), "{duty:?}");
        for (i, j) in alloc.opposed_pairs() {
            assert!(
                duty[i] == 0.0 || duty[j] == 0.0,
                "pair ({i},{j}) both firing"
            );
        }
        let err = (product(&alloc, &duty) - w).amax();
        assert!(err < 1e-9, "wrench error {err} for {w:?}");
        let total: f64 = duty.iter().sum();
        assert!(total >= optimum - 1e-9, "better than the optimum?");
        if optimum > 1e-6 {
            worst[class] = worst[class].max(total / optimum);
        }
        tested[class] += 1;
    }
    println!(
        "worst pair-shift / LP total on-time: position {:.4}, attitude {:.4}, mixed {:.4}",
        worst[0], worst[1], worst[2]
    );
    assert!(tested.iter().all(|&t| t > 300), "{tested:?}");
    // The demands the loop makes (force or torque alone): within a few per cent.
    assert!(worst[0] < 1.03 && worst[1] < 1.03, "{worst:?}");
    // Mixed demands (not flown by the alternating loop) stay within a modest margin.
    assert!(worst[2] < 1.5, "{worst:?}");
}

#[test]
fn saturation_scales_down_and_keeps_the_direction() {
    let alloc = allocator();
    for w in [
        Vector3::new(40.0, 10.0, 0.0),
        Vector3::new(-3.0, 9.0, 0.0),
        Vector3::new(0.0, 0.0, -5.0),
        Vector3::new(6.0, -6.0, 1.0),
    ] {
        let (duty, saturated) = alloc.solve_duty(&w);
        assert!(saturated);
        let max = duty.iter().cloned().fold(0.0, f64::max);
        assert!((max - 1.0).abs() < 1e-12, "largest duty is full on");
        let got = product(&alloc, &duty);
        let cos = got.dot(&w) / (got.norm() * w.norm());
        assert!(
            (cos - 1.0).abs() < 1e-12,
            "direction changed: {got:?} vs {w:?}"
        );
        assert!(got.norm() < w.norm());
    }
}

#[test]
fn on_times_sit_on_the_pwm_grid_and_never_below_the_minimum() {
    let rig = common::rig();
    let mut alloc = allocator();
    let mut rng = SplitMix64::new(3);
    let min_on = Duration::from_millis(u64::from(rig.valves.min_on_time_ms));
    let grid = u128::from(rig.timing.pwm_resolution_ms) * 1_000_000;
    for cycle in 0..2000u64 {
        let kind = CycleKind::of_cycle(cycle);
        let demand = Wrench {
            fx_n: rng.uniform_in(-1.0, 1.0),
            fy_n: rng.uniform_in(-1.0, 1.0),
            torque_nm: rng.uniform_in(-0.2, 0.2),
        };
        let a = alloc.allocate(kind, &demand);
        for t in a.on_time {
            assert!(
                t.is_zero() || t >= min_on,
                "pulse {t:?} shorter than the minimum"
            );
            assert_eq!(t.as_nanos() % grid, 0, "{t:?} off the PWM grid");
            assert!(t <= alloc.cycle());
        }
        // No wrench leaks into the axes the cycle does not own.
        match kind {
            CycleKind::Position => assert!(a.delivered.torque_nm.abs() < 1e-12),
            CycleKind::Attitude => {
                assert!(a.delivered.fx_n.abs() < 1e-12 && a.delivered.fy_n.abs() < 1e-12)
            }
        }
    }
}

#[test]
fn demands_below_the_minimum_impulse_bit_are_delivered_on_average() {
    let mut alloc = allocator();
    let cycle_s = alloc.cycle().as_secs_f64();
    // 0.1 N along x and 0.01 N m: each far below one 8 ms pulse per cycle.
    let demand = Wrench {
        fx_n: 0.1,
        fy_n: -0.03,
        torque_nm: 0.01,
    };
    let (mut force_impulse, mut torque_impulse, mut demanded_t) = ([0.0; 2], 0.0, 0.0);
    let mut pulses = 0;
    let cycles = 2000u64;
    for cycle in 0..cycles {
        let kind = CycleKind::of_cycle(cycle);
        let a = alloc.allocate(kind, &demand);
        pulses += a.on_time.iter().filter(|t| !t.is_zero()).count();
        match kind {
            CycleKind::Position => {
                force_impulse[0] += a.delivered.fx_n * cycle_s;
                force_impulse[1] += a.delivered.fy_n * cycle_s;
            }
            CycleKind::Attitude => {
                torque_impulse += a.delivered.torque_nm * cycle_s;
                demanded_t += demand.torque_nm * cycle_s;
            }
        }
    }
    let position_cycles = (cycles / 2) as f64;
    let want = [
        demand.fx_n * cycle_s * position_cycles,
        demand.fy_n * cycle_s * position_cycles,
    ];
    // One minimum impulse bit of a pair along x: 2 x 2.22 N x 8 ms.
    let bit = 2.0 * 2.22 * 0.008;
    for axis in 0..2 {
        assert!(
            (force_impulse[axis] - want[axis]).abs() < 2.0 * bit,
            "axis {axis}: delivered {} N s, wanted {} N s",
            force_impulse[axis],
            want[axis]
        );
    }
    let torque_bit = 2.0 * 0.444 * 0.008;
    assert!(
        (torque_impulse - demanded_t).abs() < 2.0 * torque_bit,
        "{torque_impulse} vs {demanded_t}"
    );
    assert!(pulses > 0, "the carry must eventually fire");
    // Without the carry nothing would ever fire: every single demand is below the bit.
    let (duty, _) = alloc.solve_duty(&Vector3::new(demand.fx_n, 0.0, 0.0));
    assert!(duty.iter().all(|d| d * cycle_s < 0.008));
}

#[test]
fn valves_of_different_thrust_still_pair_and_allocate_exactly() {
    let mut rig = common::rig();
    let calibrated = [2.33, 2.06, 2.22, 2.40, 2.11, 2.26, 2.00, 2.35];
    for (t, thrust) in rig.thrusters.iter_mut().zip(calibrated) {
        t.thrust_n = thrust;
    }
    let alloc = Allocator::new(&rig).expect("allocates");
    assert_eq!(alloc.opposed_pairs().count(), 4);
    let mut rng = SplitMix64::new(11);
    for n in 0..500 {
        let w = if n % 2 == 0 {
            Vector3::new(rng.uniform_in(-4.0, 4.0), rng.uniform_in(-4.0, 4.0), 0.0)
        } else {
            Vector3::new(0.0, 0.0, rng.uniform_in(-0.8, 0.8))
        };
        let (duty, saturated) = alloc.solve_duty(&w);
        if saturated {
            continue;
        }
        assert!(duty.iter().all(|d| *d >= 0.0), "{duty:?}");
        assert!((product(&alloc, &duty) - w).amax() < 1e-9, "{w:?}");
        if let Some(optimum) = lp_optimum(&alloc, &w) {
            let total: f64 = duty.iter().sum();
            assert!(total <= optimum * 1.15 + 1e-9, "{total} vs {optimum}");
        }
    }
}

#[test]
fn a_layout_that_cannot_turn_is_refused() {
    let mut rig = common::rig();
    for t in rig.thrusters.iter_mut() {
        t.position_m = [0.0, 0.0];
    }
    assert!(Allocator::new(&rig).is_err());
    rig.thrusters.pop();
    assert!(Allocator::new(&rig).is_err());
}

#[test]
fn with_the_valves_losses_carried_the_thrust_after_their_delays_is_what_was_asked() {
    // The shipped valves open 5.5-6.5 ms late and close 3.5-4.5 ms late: an 8 ms pulse
    // thrusts for about 6 ms. A small steady force (a slope's feed-forward) flies in such
    // pulses.
    let demand = Wrench {
        fx_n: 0.15,
        fy_n: -0.1,
        torque_nm: 0.0,
    };
    let fly = |carry: bool| {
        let mut alloc = allocator();
        alloc.carry_valve_losses(carry);
        let cycle_s = alloc.cycle().as_secs_f64();
        let (mut given, mut want) = ([0.0; 2], [0.0; 2]);
        for cycle in 0..2000u64 {
            let kind = CycleKind::of_cycle(cycle);
            let a = alloc.allocate(kind, &demand);
            if kind == CycleKind::Position {
                given[0] += a.effective.fx_n * cycle_s;
                given[1] += a.effective.fy_n * cycle_s;
                want[0] += demand.fx_n * cycle_s;
                want[1] += demand.fy_n * cycle_s;
            }
        }
        [given[0] / want[0], given[1] / want[1]]
    };
    let short = fly(false);
    let carried = fly(true);
    for axis in 0..2 {
        assert!(
            short[axis] < 0.85,
            "axis {axis}: the delays take their share: {short:?}"
        );
        assert!(
            (carried[axis] - 1.0).abs() < 0.02,
            "axis {axis}: carried, the body gets what was asked: {carried:?}"
        );
    }
}

#[test]
fn a_valve_held_open_over_the_cycle_boundary_loses_its_open_delay_once() {
    let rig = common::rig();
    let delays_s = |i: usize| {
        (
            rig.thrusters[i].open_delay_ms * 1e-3,
            rig.thrusters[i].close_delay_ms * 1e-3,
        )
    };
    let ((open0, close0), (open1, close1)) = (delays_s(0), delays_s(1));
    let thrust = rig.thrusters[0].thrust_n;
    let mut alloc = allocator();
    let cycle_s = alloc.cycle().as_secs_f64();
    // T1 and T2 together push +x with their full thrust: both open for the whole cycle.
    let full = Wrench {
        fx_n: 2.0 * thrust,
        fy_n: 0.0,
        torque_nm: 0.0,
    };
    let first = alloc.allocate(CycleKind::Position, &full);
    assert_eq!(first.on_time[0], alloc.cycle(), "{first:?}");
    assert_eq!(first.on_time[1], alloc.cycle(), "{first:?}");
    // Fresh pulses over the whole cycle: thrust from each valve's open delay on.
    let want = thrust * ((cycle_s - open0) + (cycle_s - open1)) / cycle_s;
    assert!((first.effective.fx_n - want).abs() < 1e-9, "{first:?}");
    // Held open into the next cycle: the whole of it.
    let second = alloc.allocate(CycleKind::Position, &full);
    assert!(
        (second.effective.fx_n - 2.0 * thrust).abs() < 1e-9,
        "{second:?}"
    );
    // Closed at the start of the one after: each valve's close delay of thrust.
    let third = alloc.allocate(CycleKind::Position, &Wrench::default());
    assert!(third.on_time.iter().all(|t| t.is_zero()));
    let tail = thrust * (close0 + close1) / cycle_s;
    assert!((third.effective.fx_n - tail).abs() < 1e-9, "{third:?}");
}

#[test]
fn an_attitude_cycle_flies_force_only_when_asked_to_every_cycle() {
    // A steady push (a formation's radial feed-forward) with a torque on an attitude cycle.
    let demand = Wrench {
        fx_n: 1.2,
        fy_n: 0.0,
        torque_nm: 0.1,
    };
    let mut masked = allocator();
    let a = masked.allocate(CycleKind::Attitude, &demand);
    assert_eq!((a.requested.fx_n, a.requested.fy_n), (0.0, 0.0), "{a:?}");
    assert!(a.delivered.fx_n.abs() < 1e-9, "{a:?}");

    let mut every = allocator();
    let a = every.allocate_on(CycleKind::Attitude, &demand, true);
    assert_eq!(a.requested.fx_n, 1.2, "{a:?}");
    // Within the 1 ms PWM grid of the 60 ms cycle (2.22 N / 60 per step), and what the grid
    // lost, on every axis, is carried to the next attitude cycle.
    assert!((a.delivered.fx_n - 1.2).abs() < 0.04, "{a:?}");
    assert!(a.delivered.fy_n.abs() < 0.04, "{a:?}");
    assert!(a.delivered.torque_nm > 0.0, "{a:?}");
    let carried = every.carried_impulse(CycleKind::Attitude);
    let cycle_s = 0.06;
    assert!(
        (a.delivered.fx_n + carried.fx_n / cycle_s - 1.2).abs() < 1e-9,
        "{carried:?}"
    );
    assert!(
        (a.delivered.torque_nm + carried.torque_nm / cycle_s - 0.1).abs() < 1e-9,
        "{carried:?}"
    );
    // A position cycle never flies torque, asked or not.
    let p = every.allocate_on(CycleKind::Position, &demand, true);
    assert_eq!(p.requested.torque_nm, 0.0, "{p:?}");
}
