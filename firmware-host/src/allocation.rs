//! Thruster mapping and PWM: from a demanded wrench to one cycle's valve on-times.
//!
//! One pass per cycle, no allocation:
//! 1. the active axes of the demand plus the impulse carried from the last cycle of the same
//!    kind, divided by the cycle time;
//! 2. the minimum-norm duty `u = B+ w` (the pseudo-inverse is computed once at start-up);
//! 3. for each opposed pair (columns with `b_i = -b_j`, or anti-parallel `b_j = -c b_i` when
//!    calibrated thrusts differ) the smaller duty is subtracted from both (scaled by c), a
//!    null-space move that keeps the wrench exact and makes the duties non-negative;
//! 4. if the largest duty exceeds 1 every duty is scaled down, which keeps the direction;
//! 5. on-time `u T` on the PWM grid, pulses shorter than the minimum on-time dropped;
//! 6. what quantisation lost (in wrench space, active axes) is carried to the next cycle of
//!    the same kind. Saturation losses are not carried: the controller sees them as error.

use crate::cycle::{CycleKind, Wrench};
use core::time::Duration;
use nalgebra::{SMatrix, Vector3};
use rig_api::THRUSTER_COUNT;
use testbed_config::Rig;

/// The 3 x 8 effectiveness matrix: column i is thruster i's [Fx, Fy, torque] at full thrust.
pub type Effectiveness = SMatrix<f64, 3, THRUSTER_COUNT>;

/// Why the thruster layout cannot be used.
#[derive(Debug, thiserror::Error, PartialEq)]
#[non_exhaustive]
pub enum AllocationError {
    /// The rig file lists the wrong number of thrusters.
    #[error("the rig has {found} thrusters, the valve bank drives {THRUSTER_COUNT}")]
    ThrusterCount {
        /// Thrusters in the rig file.
        found: usize,
    },
    /// The thrusters cannot produce every planar wrench.
    #[error("the thruster layout cannot produce every planar force and torque")]
    RankDeficient,
    /// Timing values that make PWM impossible.
    #[error("invalid PWM timing: {0}")]
    Timing(&'static str),
}

/// One cycle's allocation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Allocation {
    /// Valve on-times, by thruster.
    pub on_time: [Duration; THRUSTER_COUNT],
    /// The wrench solved for: demand plus carried impulse, active axes, body frame.
    pub requested: Wrench,
    /// The wrench the quantised on-times deliver (average over the cycle).
    pub delivered: Wrench,
    /// True if the demand exceeded what the valves can give and was scaled down.
    pub saturated: bool,
    /// The wrench the body gets from those on-times after the valves' delays (each pulse
    /// gives thrust for its on-time plus close delay less open delay): what the estimator
    /// predicts with (docs/formation.md, "Floor tilt").
    pub effective: Wrench,
}

/// The thruster allocator of one simulator.
#[derive(Clone, Debug)]
pub struct Allocator {
    effectiveness: Effectiveness,
    pseudo_inverse: SMatrix<f64, THRUSTER_COUNT, 3>,
    partner: [Option<usize>; THRUSTER_COUNT],
    /// For a pair (i, j): |b_j| / |b_i|, so that b_j = -ratio b_i (1 for equal valves).
    pair_ratio: [f64; THRUSTER_COUNT],
    cycle_ns: u64,
    resolution_ns: u64,
    min_on_ns: u64,
    /// Per valve, its open and close delays, ns: a pulse thrusts from its opening plus the
    /// open delay until its closing plus the close delay.
    delays_ns: [(f64, f64); THRUSTER_COUNT],
    /// Per valve, whether the last cycle left it open at its end (a pulse over the whole
    /// cycle): a pulse at the start of the next one continues it without a new open delay.
    open_at_end: [bool; THRUSTER_COUNT],
    /// Whether the impulse the valves' delays take from each pulse is carried into the next
    /// cycles of its kind, as the rounding is (see [`Allocator::carry_valve_losses`]).
    carry_valve_losses: bool,
    carried_impulse: [Vector3<f64>; 2],
}

fn to_vector(w: &Wrench) -> Vector3<f64> {
    Vector3::new(w.fx_n, w.fy_n, w.torque_nm)
}

fn to_wrench(v: &Vector3<f64>) -> Wrench {
    Wrench {
        fx_n: v[0],
        fy_n: v[1],
        torque_nm: v[2],
    }
}

/// The axes a cycle kind may act on: force on position cycles, torque on attitude cycles,
/// and force on attitude cycles too when `force_every_cycle` (a steady force such as a
/// formation's radial feed-forward, flown on both kinds).
fn active_axes(kind: CycleKind, force_every_cycle: bool) -> Vector3<f64> {
    match kind {
        CycleKind::Position => Vector3::new(1.0, 1.0, 0.0),
        CycleKind::Attitude if force_every_cycle => Vector3::new(1.0, 1.0, 1.0),
        CycleKind::Attitude => Vector3::new(0.0, 0.0, 1.0),
    }
}

impl Allocator {
    /// Build B, its pseudo-inverse and the opposed pairs from the rig's thrusters and timing.
    pub fn new(rig: &Rig) -> Result<Self, AllocationError> {
        if rig.thrusters.len() != THRUSTER_COUNT {
            return Err(AllocationError::ThrusterCount {
                found: rig.thrusters.len(),
            });
        }
        let mut effectiveness = Effectiveness::zeros();
        for (i, t) in rig.thrusters.iter().enumerate() {
            let [dx, dy] = t.unit_direction();
            effectiveness[(0, i)] = t.thrust_n * dx;
            effectiveness[(1, i)] = t.thrust_n * dy;
            effectiveness[(2, i)] = t.thrust_n * t.lever_m();
        }
        let cycle_ns = u64::from(rig.timing.control_cycle_ms) * 1_000_000;
        let resolution_ns = u64::from(rig.timing.pwm_resolution_ms) * 1_000_000;
        let min_on_ns = u64::from(rig.valves.min_on_time_ms) * 1_000_000;
        let mut allocator = Self::from_parts(effectiveness, cycle_ns, resolution_ns, min_on_ns)?;
        for (d, t) in allocator.delays_ns.iter_mut().zip(&rig.thrusters) {
            let ns = |ms: f64| {
                if ms.is_finite() {
                    ms.max(0.0) * 1e6
                } else {
                    0.0
                }
            };
            *d = (ns(t.open_delay_ms), ns(t.close_delay_ms));
        }
        Ok(allocator)
    }

    /// Build from an effectiveness matrix and timing in nanoseconds.
    pub fn from_parts(
        effectiveness: Effectiveness,
        cycle_ns: u64,
        resolution_ns: u64,
        min_on_ns: u64,
    ) -> Result<Self, AllocationError> {
        if cycle_ns == 0 {
            return Err(AllocationError::Timing("the control cycle is zero"));
        }
        if resolution_ns == 0 || resolution_ns > cycle_ns {
            return Err(AllocationError::Timing(
                "the PWM resolution must be between zero and one cycle",
            ));
        }
        if min_on_ns > cycle_ns {
            return Err(AllocationError::Timing(
                "the minimum on-time is longer than a cycle",
            ));
        }
        if !effectiveness.iter().all(|v| v.is_finite()) {
            return Err(AllocationError::RankDeficient);
        }
        let pseudo_inverse = effectiveness
            .pseudo_inverse(1e-12)
            .map_err(|_| AllocationError::RankDeficient)?;
        // Full row rank means B B+ = I: every planar wrench is reachable.
        let identity = effectiveness * pseudo_inverse;
        if (identity - nalgebra::Matrix3::identity()).amax() > 1e-9 {
            return Err(AllocationError::RankDeficient);
        }
        // Opposed pairs: anti-parallel columns, b_j = -c b_i with c > 0. Calibrated valves
        // differ by 10-15 %, so c is kept rather than demanding b_i = -b_j exactly.
        let mut partner = [None; THRUSTER_COUNT];
        let mut pair_ratio = [1.0; THRUSTER_COUNT];
        for i in 0..THRUSTER_COUNT {
            for j in (i + 1)..THRUSTER_COUNT {
                let (bi, bj) = (effectiveness.column(i), effectiveness.column(j));
                let (ni, nj) = (bi.norm(), bj.norm());
                if ni == 0.0 || nj == 0.0 {
                    continue;
                }
                let ratio = nj / ni;
                let opposed = (bj + bi * ratio).amax() <= 1e-9 * nj;
                if opposed && partner[i].is_none() && partner[j].is_none() {
                    partner[i] = Some(j);
                    partner[j] = Some(i);
                    pair_ratio[i] = ratio;
                }
            }
        }
        Ok(Allocator {
            effectiveness,
            pseudo_inverse,
            partner,
            pair_ratio,
            cycle_ns,
            resolution_ns,
            min_on_ns,
            delays_ns: [(0.0, 0.0); THRUSTER_COUNT],
            open_at_end: [false; THRUSTER_COUNT],
            carry_valve_losses: false,
            carried_impulse: [Vector3::zeros(); 2],
        })
    }

    /// Rebuild from a retuned rig (thrusts, minimum on-time), keeping the impulse carried
    /// between cycles, so a thrust change does not drop or repeat a pulse. On an error the
    /// allocator is left as it was.
    pub fn retune(&mut self, rig: &Rig) -> Result<(), AllocationError> {
        let carried = self.carried_impulse;
        *self = Allocator::new(rig)?;
        self.carried_impulse = carried;
        Ok(())
    }

    /// The effectiveness matrix B.
    pub fn effectiveness(&self) -> &Effectiveness {
        &self.effectiveness
    }

    /// The opposed pairs found in B, each once, lower index first.
    pub fn opposed_pairs(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        self.partner
            .iter()
            .enumerate()
            .filter_map(|(i, p)| p.filter(|&j| j > i).map(|j| (i, j)))
    }

    /// The control cycle.
    pub fn cycle(&self) -> Duration {
        Duration::from_nanos(self.cycle_ns)
    }

    /// Duties in [0, 1] for a wrench: minimum-norm solution, pair shift, saturation scaling.
    /// Returns the duties and whether they were scaled down.
    pub fn solve_duty(&self, wrench: &Vector3<f64>) -> ([f64; THRUSTER_COUNT], bool) {
        let solution = self.pseudo_inverse * wrench;
        let mut duty = [0.0; THRUSTER_COUNT];
        for (d, s) in duty.iter_mut().zip(solution.iter()) {
            *d = *s;
        }
        for i in 0..THRUSTER_COUNT {
            if let Some(j) = self.partner[i].filter(|&j| j > i) {
                // u_i b_i + u_j b_j = (u_i - c u_j) b_i: moving u_i by s and u_j by s / c
                // keeps the wrench; the smaller side goes to zero.
                let c = self.pair_ratio[i];
                let shift = duty[i].min(c * duty[j]);
                duty[i] -= shift;
                duty[j] -= shift / c;
            }
        }
        // A thruster without an opposite cannot pull: clamp (the wrench is then inexact, which
        // only happens for layouts without full pairs).
        for d in duty.iter_mut() {
            *d = d.max(0.0);
        }
        let largest = duty.iter().fold(0.0_f64, |m, d| m.max(*d));
        let saturated = largest > 1.0;
        if saturated {
            for d in duty.iter_mut() {
                *d /= largest;
            }
        }
        (duty, saturated)
    }

    /// The average wrench a set of on-times gives over one cycle.
    pub fn wrench_of(&self, on_time: &[Duration; THRUSTER_COUNT]) -> Wrench {
        let mut duty = SMatrix::<f64, THRUSTER_COUNT, 1>::zeros();
        for (i, t) in on_time.iter().enumerate() {
            duty[i] = t.as_nanos() as f64 / self.cycle_ns as f64;
        }
        to_wrench(&(self.effectiveness * duty))
    }

    /// Allocate one cycle's demand (only the axes of `kind` are used).
    pub fn allocate(&mut self, kind: CycleKind, demand: &Wrench) -> Allocation {
        self.allocate_on(kind, demand, false)
    }

    /// Allocate one cycle's demand; with `force_every_cycle` an attitude cycle flies the
    /// demand's force as well as its torque (a position cycle never flies torque).
    pub fn allocate_on(
        &mut self,
        kind: CycleKind,
        demand: &Wrench,
        force_every_cycle: bool,
    ) -> Allocation {
        let axes = active_axes(kind, force_every_cycle);
        let cycle_s = self.cycle_ns as f64 * 1e-9;
        let requested =
            to_vector(demand).component_mul(&axes) + self.carried_impulse[kind.index()] / cycle_s;
        let (duty, saturated) = self.solve_duty(&requested);

        let mut on_time = [Duration::ZERO; THRUSTER_COUNT];
        let mut delivered_duty = SMatrix::<f64, THRUSTER_COUNT, 1>::zeros();
        let mut solved_duty = SMatrix::<f64, THRUSTER_COUNT, 1>::zeros();
        let mut effective_duty = SMatrix::<f64, THRUSTER_COUNT, 1>::zeros();
        for i in 0..THRUSTER_COUNT {
            solved_duty[i] = duty[i];
            let steps = (duty[i] * self.cycle_ns as f64 / self.resolution_ns as f64).round();
            let on_ns = ((steps.max(0.0) as u64) * self.resolution_ns).min(self.cycle_ns);
            let on_ns = if on_ns < self.min_on_ns { 0 } else { on_ns };
            on_time[i] = Duration::from_nanos(on_ns);
            delivered_duty[i] = on_ns as f64 / self.cycle_ns as f64;
            effective_duty[i] = self.thrusting_ns(i, on_ns) / self.cycle_ns as f64;
            self.open_at_end[i] = on_ns >= self.cycle_ns;
        }
        let delivered = self.effectiveness * delivered_duty;
        let effective = self.effectiveness * effective_duty;
        let achievable = self.effectiveness * solved_duty;
        let given = if self.carry_valve_losses {
            &effective
        } else {
            &delivered
        };
        self.carried_impulse[kind.index()] = (achievable - given).component_mul(&axes) * cycle_s;
        Allocation {
            on_time,
            requested: to_wrench(&requested),
            delivered: to_wrench(&delivered),
            saturated,
            effective: to_wrench(&effective),
        }
    }

    /// Carry what the valves' delays take from each pulse (its open delay less its close
    /// delay) into the next cycles of its kind, as the rounding to the PWM grid and the
    /// minimum on-time are: over a few cycles the body then gets the impulse it was asked for,
    /// not 2 ms short of every pulse. A formation's feed-forward of the floor's slope is a
    /// small steady force flown in minimum pulses, which the delays cut by a quarter
    /// (docs/formation.md, "Floor tilt").
    pub fn carry_valve_losses(&mut self, on: bool) {
        self.carry_valve_losses = on;
    }

    /// How long valve `i` thrusts in this cycle for an on-time of `on_ns` from the cycle's
    /// start, ns. A fresh pulse starts thrusting its open delay late; one that continues
    /// last cycle's (the valve stayed open over the boundary, as the plant's valves do) does
    /// not. A pulse that closes inside the cycle thrusts on for its close delay; one held to
    /// the cycle's end gets that tail in the cycle it closes in.
    fn thrusting_ns(&self, i: usize, on_ns: u64) -> f64 {
        let (open, close) = self.delays_ns[i];
        let cycle = self.cycle_ns as f64;
        let continues = self.open_at_end[i];
        if on_ns == 0 {
            return if continues { close.min(cycle) } else { 0.0 };
        }
        let start = if continues { 0.0 } else { open };
        let end = if on_ns >= self.cycle_ns {
            cycle
        } else {
            on_ns as f64 + close
        };
        // A pulse shorter than its delays' difference gives none; the tail past the cycle's
        // end is the next cycle's time but this pulse's thrust, so it is counted here.
        (end - start).max(0.0)
    }

    /// Forget the carried impulse (after a stop, so old demands are not flown later).
    pub fn reset_carry(&mut self) {
        self.open_at_end = [false; THRUSTER_COUNT];
        self.carried_impulse = [Vector3::zeros(); 2];
    }

    /// The impulse carried into the next cycle of `kind`, N s / N m s.
    pub fn carried_impulse(&self, kind: CycleKind) -> Wrench {
        to_wrench(&self.carried_impulse[kind.index()])
    }
}
