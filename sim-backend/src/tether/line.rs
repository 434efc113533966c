//! One lumped-mass tether between a reel on one body and a tie point on another.
//!
//! The masses are stored from the far (tie) end to the reel end, so releasing a mass at the
//! reel is a push and absorbing one is a pop: nothing moves in memory and nothing allocates.
//!
//! Elements: the far element (tie point to mass 0, rest dL), the inner elements (rest dL),
//! and the reel element (last mass to the reel exit, rest `reel_rest_m`, which grows and
//! shrinks with the reel). With no masses the line is one massless element from tie to reel.

use super::solve::{BlockTridiagonal, Sym2};
use super::{Anchor, BodyLoad, LineParams, TetherError, cross, sub};

/// Tension, direction and Jacobians of one element.
#[derive(Clone, Copy, Debug, Default)]
struct ElementForce {
    /// Tension, N (0 when slack).
    tension_n: f64,
    /// Unit vector from the element's first point to its second.
    unit: [f64; 2],
    /// Stiffness block K (force on the second point changes by -K dx_second).
    stiffness: Sym2,
    /// Damping block D.
    damping: Sym2,
}

/// Tension-only spring-damper between `a` and `b` (SPEC Eq. 6-7).
#[inline]
fn element(
    p: &LineParams,
    rest_m: f64,
    rest_rate_m_s: f64,
    a: [f64; 2],
    va: [f64; 2],
    b: [f64; 2],
    vb: [f64; 2],
) -> ElementForce {
    let d = sub(b, a);
    // Lengths here are centimetres to metres: the plain root is exact enough and faster than
    // hypot, which guards against an overflow no line can reach.
    let len = (d[0] * d[0] + d[1] * d[1]).sqrt();
    let stretch = len - rest_m;
    if stretch <= 0.0 || len <= 0.0 {
        return ElementForce::default();
    }
    let unit = [d[0] / len, d[1] / len];
    let k = p.axial_stiffness_n / rest_m;
    let c = p.axial_damping_n_s / rest_m;
    let dv = sub(vb, va);
    // The dashpot acts on the stretch rate: the length rate less the rest length's (the
    // reel element's rest length grows and shrinks with the reel). A line cannot push:
    // damping while it shortens may cut the tension to zero, not below.
    let stretch_rate = unit[0] * dv[0] + unit[1] * dv[1] - rest_rate_m_s;
    let tension = (k * stretch + c * stretch_rate).max(0.0);
    if tension <= 0.0 {
        return ElementForce {
            unit,
            ..ElementForce::default()
        };
    }
    ElementForce {
        tension_n: tension,
        unit,
        // Axial stiffness along the line; the tension's geometric stiffness across it.
        stiffness: Sym2::axial_transverse(unit, k, tension / len),
        damping: Sym2::axial_transverse(unit, c, 0.0),
    }
}

/// Read-outs of one tether after a step.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TetherReadout {
    /// Tension of the element at the reel exit, the reel's outer tension, N.
    pub outer_tension_n: f64,
    /// Tension of the element at the tie point on the far simulator, N.
    pub far_tension_n: f64,
    /// Unstretched line between reel exit and tie point, m (the reel's deployed length).
    pub deployed_length_m: f64,
    /// Pay-out rate of the last step, m/s, positive paying out.
    pub rate_m_s: f64,
    /// Straight distance between reel exit and tie point now, m.
    pub span_m: f64,
    /// Lumped masses in the air.
    pub masses: usize,
    /// Elements that carry no tension now.
    pub slack_elements: usize,
    /// Change of outer tension per metre paid out while taut (E A over the deployed length;
    /// 0 while the reel element is slack), N/m: lets a reel model running on a finer step
    /// see the line's stiffness between two tether steps.
    pub outer_stiffness_n_per_m: f64,
    /// Change of outer tension per m/s of pay-out rate while taut, N s/m.
    pub outer_damping_n_s_per_m: f64,
    /// Rate at which the straight distance between reel exit and tie point grows, m/s (the
    /// bodies' motion along the line).
    pub span_rate_m_s: f64,
    /// Masses released since the start.
    pub releases: u64,
    /// Masses absorbed since the start.
    pub absorbs: u64,
    /// Integrator steps whose Newton iteration did not converge even after halving, so the
    /// linearised step was taken instead.
    pub unconverged_steps: u64,
}

impl TetherReadout {
    /// The outer tension if the reel had paid out `length_m` at `rate_m_s` instead, with the
    /// rest of the line as it is now (first order; never negative), N.
    pub fn outer_tension_at(&self, length_m: f64, rate_m_s: f64) -> f64 {
        self.reel_end().outer_tension_after(0.0, length_m, rate_m_s)
    }

    /// The part a reel twin needs.
    pub fn reel_end(&self) -> ReelEnd {
        ReelEnd {
            outer_tension_n: self.outer_tension_n,
            deployed_length_m: self.deployed_length_m,
            rate_m_s: self.rate_m_s,
            outer_stiffness_n_per_m: self.outer_stiffness_n_per_m,
            outer_damping_n_s_per_m: self.outer_damping_n_s_per_m,
            span_rate_m_s: self.span_rate_m_s,
        }
    }
}

/// What a reel twin stepping finer than the tether needs of its line: the outer tension and
/// how it changes with the reel's length and rate and with the bodies' motion (the fields
/// as in [`TetherReadout`]). One element's worth of work, where a whole read-out visits
/// every element.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ReelEnd {
    /// Tension of the element at the reel exit, N.
    pub outer_tension_n: f64,
    /// Unstretched line between reel exit and tie point, m.
    pub deployed_length_m: f64,
    /// Pay-out rate of the last step, m/s, positive paying out.
    pub rate_m_s: f64,
    /// Change of outer tension per metre paid out while taut, N/m.
    pub outer_stiffness_n_per_m: f64,
    /// Change of outer tension per m/s of pay-out rate while taut, N s/m.
    pub outer_damping_n_s_per_m: f64,
    /// Rate at which the straight distance between reel exit and tie point grows, m/s.
    pub span_rate_m_s: f64,
}

impl ReelEnd {
    /// The outer tension `elapsed_s` after this read-out with the reel at `length_m` and
    /// `rate_m_s`, the bodies carried on along the line at `span_rate_m_s` (first order;
    /// never negative), N. Without the bodies' share a reel paying out between two tether
    /// steps sees the tension fall by what the pay-out takes and not rise by what the
    /// separating bodies give back, and its loop then holds the line high by half a step's
    /// worth.
    pub fn outer_tension_after(&self, elapsed_s: f64, length_m: f64, rate_m_s: f64) -> f64 {
        let stretch_gain_m = self.span_rate_m_s * elapsed_s.max(0.0);
        (self.outer_tension_n
            - self.outer_stiffness_n_per_m * (length_m - self.deployed_length_m - stretch_gain_m)
            - self.outer_damping_n_s_per_m * (rate_m_s - self.rate_m_s))
            .max(0.0)
    }
}

/// One tether.
#[derive(Clone, Debug)]
pub struct Tether {
    params: LineParams,
    position_m: Vec<[f64; 2]>,
    velocity_m_s: Vec<[f64; 2]>,
    reel_rest_m: f64,
    rate_m_s: f64,
    system: BlockTridiagonal,
    /// Tie point and reel exit at the end of the last step (position, velocity).
    far_end: ([f64; 2], [f64; 2]),
    reel_end: ([f64; 2], [f64; 2]),
    releases: u64,
    absorbs: u64,
    warned_full: bool,
    warned_empty: bool,
    /// The end elements' pulls at the end of the last step.
    pulls: [EndPull; 2],
    /// Scratch of the Newton iteration (sized once).
    start_position_m: Vec<[f64; 2]>,
    start_velocity_m_s: Vec<[f64; 2]>,
    delta_v: Vec<[f64; 2]>,
    first_delta_v: Vec<[f64; 2]>,
    /// Steps whose Newton iteration did not converge even halved (the linearised step was
    /// taken).
    unconverged_steps: u64,
}

/// Newton iterations of a step at most; a taut line converges in two.
const NEWTON_MAX_ITERATIONS: usize = 8;
/// Times a step may be halved when its Newton iteration does not converge.
const MAX_SPLIT_DEPTH: u32 = 5;
/// Velocity correction below which the Newton iteration has converged, m/s.
const NEWTON_TOLERANCE_M_S: f64 = 1e-6;

/// An end element's pull on its body and where it acts.
#[derive(Clone, Copy, Debug, Default)]
struct EndPull {
    tension_n: f64,
    /// Direction of the pull on the body (from the attachment along the line).
    unit: [f64; 2],
    /// From the body centre to the attachment, m.
    lever_m: [f64; 2],
}

impl Tether {
    /// A straight line of `deployed_length_m` between the two anchors, moving with them as a
    /// rigid segment (each mass's velocity interpolated between the two ends).
    pub(crate) fn new(
        params: LineParams,
        far: &Anchor,
        reel: &Anchor,
        deployed_length_m: f64,
    ) -> Result<Self, TetherError> {
        if !(deployed_length_m.is_finite() && deployed_length_m > 0.0) {
            return Err(TetherError::BadLength(deployed_length_m));
        }
        let dl = params.element_length_m;
        // Masses such that the reel element sits in the middle of its band.
        let middle = 0.5 * (params.absorb_below_fraction + params.release_above_fraction - 1.0);
        let masses =
            ((deployed_length_m / dl - middle).floor().max(0.0) as usize).min(params.max_masses);
        let reel_rest_m = deployed_length_m - masses as f64 * dl;
        let mut line = Tether {
            position_m: Vec::with_capacity(params.max_masses),
            velocity_m_s: Vec::with_capacity(params.max_masses),
            system: BlockTridiagonal::with_capacity(params.max_masses),
            params,
            reel_rest_m,
            rate_m_s: 0.0,
            far_end: far.point_at(0.0),
            reel_end: reel.point_at(0.0),
            releases: 0,
            absorbs: 0,
            warned_full: false,
            warned_empty: false,
            pulls: [EndPull::default(); 2],
            start_position_m: Vec::with_capacity(params.max_masses),
            start_velocity_m_s: Vec::with_capacity(params.max_masses),
            delta_v: Vec::with_capacity(params.max_masses),
            first_delta_v: Vec::with_capacity(params.max_masses),
            unconverged_steps: 0,
        };
        let (fp, fv) = line.far_end;
        let (rp, rv) = line.reel_end;
        for i in 0..masses {
            let f = (i + 1) as f64 * dl / deployed_length_m;
            line.position_m
                .push([fp[0] + f * (rp[0] - fp[0]), fp[1] + f * (rp[1] - fp[1])]);
            line.velocity_m_s
                .push([fv[0] + f * (rv[0] - fv[0]), fv[1] + f * (rv[1] - fv[1])]);
        }
        line.pulls = line.end_pulls(far.centre_at(0.0), reel.centre_at(0.0));
        Ok(line)
    }

    /// The lumped masses' positions, far end first, m.
    pub fn positions_m(&self) -> &[[f64; 2]] {
        &self.position_m
    }

    /// The lumped masses' velocities, far end first, m/s.
    pub fn velocities_m_s(&self) -> &[[f64; 2]] {
        &self.velocity_m_s
    }

    /// Mass of each lumped mass, kg.
    pub fn mass_kg(&self) -> f64 {
        self.params.element_mass_kg
    }

    /// Rest length of the reel-side element, m.
    pub fn reel_element_rest_m(&self) -> f64 {
        self.reel_rest_m
    }

    /// The unstretched length between reel exit and tie point, m.
    pub fn deployed_length_m(&self) -> f64 {
        self.reel_rest_m + self.position_m.len() as f64 * self.params.element_length_m
    }

    /// Shortest rest length the reel element may have with no mass left to absorb, m.
    fn min_rest_m(&self) -> f64 {
        0.1 * self.params.absorb_below_fraction * self.params.element_length_m
    }

    fn rest_of(&self, e: usize) -> f64 {
        if e == self.position_m.len() {
            self.reel_rest_m
        } else {
            self.params.element_length_m
        }
    }

    /// Endpoints of element `e` (0 = far element, `masses` = reel element).
    fn element_points(&self, e: usize) -> ([f64; 2], [f64; 2], [f64; 2], [f64; 2]) {
        let n = self.position_m.len();
        let (a, va) = if e == 0 {
            self.far_end
        } else {
            (self.position_m[e - 1], self.velocity_m_s[e - 1])
        };
        let (b, vb) = if e == n {
            self.reel_end
        } else {
            (self.position_m[e], self.velocity_m_s[e])
        };
        (a, va, b, vb)
    }

    fn element_force(&self, e: usize) -> ElementForce {
        let (a, va, b, vb) = self.element_points(e);
        let rest_rate = if e == self.position_m.len() {
            self.rate_m_s
        } else {
            0.0
        };
        element(&self.params, self.rest_of(e), rest_rate, a, va, b, vb)
    }

    /// Kinetic energy of the masses plus elastic energy of the elements, J.
    pub fn energy_j(&self) -> f64 {
        let m = self.params.element_mass_kg;
        let kinetic: f64 = self
            .velocity_m_s
            .iter()
            .map(|v| 0.5 * m * (v[0] * v[0] + v[1] * v[1]))
            .sum();
        let mut elastic = 0.0;
        for e in 0..=self.position_m.len() {
            let (a, _, b, _) = self.element_points(e);
            let d = sub(b, a);
            let rest = self.rest_of(e);
            let stretch = d[0].hypot(d[1]) - rest;
            if stretch > 0.0 {
                elastic += 0.5 * self.params.axial_stiffness_n / rest * stretch * stretch;
            }
        }
        kinetic + elastic
    }

    /// Linear momentum (N s) and angular momentum about the floor origin (N m s) of the
    /// masses in the air.
    pub fn momentum(&self) -> ([f64; 2], f64) {
        let m = self.params.element_mass_kg;
        let mut p = [0.0; 2];
        let mut h = 0.0;
        for (x, v) in self.position_m.iter().zip(&self.velocity_m_s) {
            p[0] += m * v[0];
            p[1] += m * v[1];
            h += m * cross(*x, *v);
        }
        (p, h)
    }

    /// Straight distance between reel exit and tie point, m, and its rate, m/s.
    fn span(&self) -> (f64, f64) {
        let span = sub(self.reel_end.0, self.far_end.0);
        let span_m = span[0].hypot(span[1]);
        let apart = sub(self.reel_end.1, self.far_end.1);
        let rate = if span_m > 0.0 {
            (span[0] * apart[0] + span[1] * apart[1]) / span_m
        } else {
            0.0
        };
        (span_m, rate)
    }

    /// The reel end now (see [`ReelEnd`]).
    pub fn reel_end_readout(&self) -> ReelEnd {
        let outer = self.element_force(self.position_m.len());
        let length = self.deployed_length_m();
        let taut = outer.tension_n > 0.0;
        let per_length = |v: f64| if taut { v / length } else { 0.0 };
        ReelEnd {
            outer_tension_n: outer.tension_n,
            deployed_length_m: length,
            rate_m_s: self.rate_m_s,
            outer_stiffness_n_per_m: per_length(self.params.axial_stiffness_n),
            outer_damping_n_s_per_m: per_length(self.params.axial_damping_n_s),
            span_rate_m_s: self.span().1,
        }
    }

    /// Tension of the element at the tie point on the far simulator now, N.
    pub fn far_tension_n(&self) -> f64 {
        self.element_force(0).tension_n
    }

    /// The read-outs now.
    pub fn readout(&self) -> TetherReadout {
        let n = self.position_m.len();
        let end = self.reel_end_readout();
        let slack = (0..=n)
            .filter(|&e| self.element_force(e).tension_n <= 0.0)
            .count();
        TetherReadout {
            outer_tension_n: end.outer_tension_n,
            far_tension_n: self.far_tension_n(),
            deployed_length_m: end.deployed_length_m,
            rate_m_s: end.rate_m_s,
            span_m: self.span().0,
            masses: n,
            slack_elements: slack,
            outer_stiffness_n_per_m: end.outer_stiffness_n_per_m,
            outer_damping_n_s_per_m: end.outer_damping_n_s_per_m,
            span_rate_m_s: end.span_rate_m_s,
            releases: self.releases,
            absorbs: self.absorbs,
            unconverged_steps: self.unconverged_steps,
        }
    }

    /// The pull of the end elements on the far body and on the reel body now, with their
    /// lever arms from the given body centres.
    fn end_pulls(&self, far_centre: [f64; 2], reel_centre: [f64; 2]) -> [EndPull; 2] {
        let n = self.position_m.len();
        let far_el = self.element_force(0);
        let reel_el = self.element_force(n);
        [
            EndPull {
                tension_n: far_el.tension_n,
                unit: far_el.unit,
                lever_m: sub(self.far_end.0, far_centre),
            },
            EndPull {
                tension_n: reel_el.tension_n,
                unit: [-reel_el.unit[0], -reel_el.unit[1]],
                lever_m: sub(self.reel_end.0, reel_centre),
            },
        ]
    }

    /// Set the deployed length at once (to follow the reel's own count of it), releasing
    /// or absorbing masses as needed; returns the reel body's event impulses.
    pub(crate) fn set_deployed_length(
        &mut self,
        length_m: f64,
        far: &Anchor,
        reel: &Anchor,
    ) -> Result<BodyLoad, TetherError> {
        if !(length_m.is_finite() && length_m > 0.0) {
            return Err(TetherError::BadLength(length_m));
        }
        self.far_end = far.point_at(0.0);
        self.reel_end = reel.point_at(0.0);
        let masses = self.position_m.len() as f64;
        // Unclamped: the absorb loop takes it back into its band (and clamps it only when
        // no mass is left to absorb).
        self.reel_rest_m = length_m - masses * self.params.element_length_m;
        let mut load = BodyLoad::default();
        self.handle_events(reel, 0.0, &mut load);
        self.pulls = self.end_pulls(far.centre_at(0.0), reel.centre_at(0.0));
        Ok(load)
    }

    /// Advance `dt_s` with the reel paying out at `rate_m_s`; the anchors are the bodies at
    /// the start of the step, moved on at their current rates. Returns the loads on the far
    /// body and on the reel body, averaged over the step, with the impulses of any release or
    /// absorb events.
    pub(crate) fn step(
        &mut self,
        dt_s: f64,
        far: &Anchor,
        reel: &Anchor,
        rate_m_s: f64,
    ) -> Result<[BodyLoad; 2], TetherError> {
        let substeps = (dt_s / self.params.integration_step_s).ceil().max(1.0) as usize;
        let h = dt_s / substeps as f64;
        self.rate_m_s = rate_m_s;
        let mut loads = [BodyLoad::default(); 2];
        for i in 1..=substeps {
            let tau = h * i as f64;
            // Never a zero rest length: the element's stiffness is E A over it.
            self.reel_rest_m = (self.reel_rest_m + rate_m_s * h).max(self.min_rest_m());
            self.advance_masses(tau - h, h, far, reel, 0)?;
            self.handle_events(reel, tau, &mut loads[1]);
            // Each end's pull acts over the substep with its tension at the end of the
            // substep (the implicit choice, which damps the stiff coupling to the body) along
            // the mean of its directions at the two ends of the substep: the end direction
            // alone would point a spinning line's pull a little behind the body and brake it.
            let w = h / dt_s;
            let pulls = self.end_pulls(far.centre_at(tau), reel.centre_at(tau));
            for (load, (old, new)) in loads.iter_mut().zip(self.pulls.iter().zip(&pulls)) {
                let mean = [old.unit[0] + new.unit[0], old.unit[1] + new.unit[1]];
                let norm = mean[0].hypot(mean[1]);
                let unit = if norm > 1e-12 {
                    [mean[0] / norm, mean[1] / norm]
                } else {
                    new.unit
                };
                let lever = [
                    0.5 * (old.lever_m[0] + new.lever_m[0]),
                    0.5 * (old.lever_m[1] + new.lever_m[1]),
                ];
                load.add_force([new.tension_n * unit[0], new.tension_n * unit[1]], lever, w);
            }
            self.pulls = pulls;
        }
        Ok(loads)
    }

    /// One backward Euler step of the masses with the anchors already at the end of the
    /// step, solved by Newton's method from the drift prediction x + h v: each iteration
    /// solves (M + h D + h^2 K) d = h f(x, v) - M dv at the current iterate. Re-evaluating
    /// which elements are taut matters: a mass between a taut and a slack element would
    /// otherwise be flung far past its neighbour within one step.
    fn advance_masses(
        &mut self,
        t0: f64,
        h: f64,
        far: &Anchor,
        reel: &Anchor,
        split_depth: u32,
    ) -> Result<(), TetherError> {
        self.far_end = far.point_at(t0 + h);
        self.reel_end = reel.point_at(t0 + h);
        let n = self.position_m.len();
        if n == 0 {
            return Ok(());
        }
        self.start_position_m.clear();
        self.start_position_m.extend_from_slice(&self.position_m);
        self.start_velocity_m_s.clear();
        self.start_velocity_m_s
            .extend_from_slice(&self.velocity_m_s);
        self.delta_v.clear();
        self.delta_v.resize(n, [0.0; 2]);
        let mass = self.params.element_mass_kg;
        let mut converged = false;
        for iteration in 0..NEWTON_MAX_ITERATIONS {
            self.apply_delta_v(h);
            self.system.reset(n);
            for (d, (r, dv)) in self
                .system
                .diag
                .iter_mut()
                .zip(self.system.rhs.iter_mut().zip(&self.delta_v))
            {
                *d = Sym2::diagonal(mass);
                *r = [-mass * dv[0], -mass * dv[1]];
            }
            for e in 0..=n {
                let f = self.element_force(e);
                if f.tension_n <= 0.0 {
                    continue;
                }
                let mut block = f.damping.scaled(h);
                block.add(&f.stiffness.scaled(h * h));
                let pull = [h * f.tension_n * f.unit[0], h * f.tension_n * f.unit[1]];
                // Element e joins mass e-1 (its first point, pulled toward the second) and
                // mass e.
                if e > 0 {
                    self.system.diag[e - 1].add(&block);
                    let r = &mut self.system.rhs[e - 1];
                    r[0] += pull[0];
                    r[1] += pull[1];
                }
                if e < n {
                    self.system.diag[e].add(&block);
                    let r = &mut self.system.rhs[e];
                    r[0] -= pull[0];
                    r[1] -= pull[1];
                }
                if e > 0 && e < n {
                    self.system.upper[e - 1].sub(&block);
                }
            }
            if !self.system.solve() {
                return Err(TetherError::Diverged("singular step matrix"));
            }
            let mut largest: f64 = 0.0;
            for (dv, d) in self.delta_v.iter_mut().zip(&self.system.rhs) {
                dv[0] += d[0];
                dv[1] += d[1];
                largest = largest.max(d[0].abs()).max(d[1].abs());
            }
            if !largest.is_finite() {
                return Err(TetherError::Diverged("a mass's state is not finite"));
            }
            if iteration == 0 {
                self.first_delta_v.clear();
                self.first_delta_v.extend_from_slice(&self.delta_v);
            }
            if largest < NEWTON_TOLERANCE_M_S && iteration > 0 {
                converged = true;
                break;
            }
        }
        if !converged {
            if split_depth < MAX_SPLIT_DEPTH {
                // Newton cycles between which elements are taut when a slack line snaps:
                // go back to the start and take the step in two halves.
                self.position_m.clear();
                self.position_m.extend_from_slice(&self.start_position_m);
                self.velocity_m_s.clear();
                self.velocity_m_s
                    .extend_from_slice(&self.start_velocity_m_s);
                let half = 0.5 * h;
                self.advance_masses(t0, half, far, reel, split_depth + 1)?;
                return self.advance_masses(t0 + half, half, far, reel, split_depth + 1);
            }
            // The first linearised step is always a damped, bounded answer.
            self.delta_v.clear();
            self.delta_v.extend_from_slice(&self.first_delta_v);
            self.unconverged_steps += 1;
        }
        self.apply_delta_v(h);
        Ok(())
    }

    /// The masses at the end of a step of `h` from the step's start with the velocity change
    /// `delta_v` (backward Euler: the new velocity carries the position).
    fn apply_delta_v(&mut self, h: f64) {
        let start = self.start_position_m.iter().zip(&self.start_velocity_m_s);
        let state = self.position_m.iter_mut().zip(self.velocity_m_s.iter_mut());
        for (((x0, v0), dv), (x, v)) in start.zip(&self.delta_v).zip(state) {
            *v = [v0[0] + dv[0], v0[1] + dv[1]];
            *x = [x0[0] + h * v[0], x0[1] + h * v[1]];
        }
    }

    /// Release or absorb masses while the reel element is outside its band (SPEC Eq. 8-10),
    /// conserving linear and angular momentum: what the air gains the reel body loses, as an
    /// impulse at its centre and an angular impulse about it.
    fn handle_events(&mut self, reel: &Anchor, tau: f64, load: &mut BodyLoad) {
        let p = self.params;
        let dl = p.element_length_m;
        let m = p.element_mass_kg;
        let (exit, exit_v) = self.reel_end;
        let centre = reel.centre_at(tau);
        while self.reel_rest_m > p.release_above_fraction * dl {
            if self.position_m.len() >= p.max_masses {
                if !self.warned_full {
                    self.warned_full = true;
                    tracing::warn!(
                        masses = p.max_masses,
                        "tether paid out past its set-aside masses; the reel element lengthens"
                    );
                }
                break;
            }
            let (last, last_v) = match (self.position_m.last(), self.velocity_m_s.last()) {
                (Some(x), Some(v)) => (*x, *v),
                _ => self.far_end,
            };
            // The new mass sits dL (rest) from the last one toward the reel exit, so both
            // elements keep the strain the reel element had; the material leaves the exit at
            // the exit's velocity plus the pay-out rate along the line.
            let f = dl / self.reel_rest_m;
            let out = sub(last, exit);
            let out_len = out[0].hypot(out[1]);
            let along = if out_len > 0.0 {
                [out[0] / out_len, out[1] / out_len]
            } else {
                [0.0; 2]
            };
            let material_v = [
                exit_v[0] + self.rate_m_s * along[0],
                exit_v[1] + self.rate_m_s * along[1],
            ];
            let x = [
                last[0] + f * (exit[0] - last[0]),
                last[1] + f * (exit[1] - last[1]),
            ];
            let v = [
                last_v[0] + f * (material_v[0] - last_v[0]),
                last_v[1] + f * (material_v[1] - last_v[1]),
            ];
            self.position_m.push(x);
            self.velocity_m_s.push(v);
            self.reel_rest_m -= dl;
            self.releases += 1;
            // Before: the mass rode on the reel at the exit. After: it flies at (x, v).
            load.add_transfer(m, (exit, exit_v), (x, v), centre);
        }
        while self.reel_rest_m < p.absorb_below_fraction * dl {
            let (Some(x), Some(v)) = (self.position_m.pop(), self.velocity_m_s.pop()) else {
                if !self.warned_empty {
                    self.warned_empty = true;
                    tracing::warn!(
                        rest_m = self.reel_rest_m,
                        "tether reeled in to its last element"
                    );
                }
                self.reel_rest_m = self.reel_rest_m.max(self.min_rest_m());
                break;
            };
            self.reel_rest_m += dl;
            self.absorbs += 1;
            // The mass hits the reel and rides on with the exit point (a plastic collision).
            load.add_transfer(m, (x, v), (exit, exit_v), centre);
        }
    }
}
