//! The three tethers of the formation, as lumped masses on tension-only spring-dampers
//! (SPEC section 7; docs/tether-model.md).
//!
//! Tether j leaves simulator j at its reel exit and is tied to simulator k = j+1 (mod 3).
//! Each plant step the runner hands [`TetherSet::step`] the bodies' true states and the reels'
//! pay-out rates, and applies the returned [`BodyLoad`]s to the bodies for that step (force
//! and torque, plus any release or absorb impulse spread over the step). The reel twin reads
//! the outer tension and the line's stiffness from [`TetherSet::readout`].
//!
//! The line is stiff (E A / dL ~ 2e5 N/m on masses of 0.08 g), so the masses are integrated
//! by backward Euler, solved by Newton's method with one block-tridiagonal solve per
//! iteration (a taut line converges in two), stable at any stiffness and allocation-free.

mod line;
mod solve;

pub use line::{ReelEnd, Tether, TetherReadout};

pub use rig_api::planar::BodyKinematics;
use testbed_config::tether::TetherModel;

/// Why the tethers could not be built or stepped.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum TetherError {
    /// A model value is unusable.
    #[error("tether.{key}: {reason}")]
    Invalid {
        /// The key in `[tether]`.
        key: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// A deployed length is not a positive finite number.
    #[error("deployed length {0} m is not a positive length")]
    BadLength(f64),
    /// The step is not a positive finite duration of at most [`MAX_STEP_S`].
    #[error("step of {0} s refused: it must be positive and at most {MAX_STEP_S} s")]
    BadStep(f64),
    /// A body state or a reel rate is not finite.
    #[error("non-finite input refused: {0}")]
    NonFinite(&'static str),
    /// There are tethers 0, 1 and 2 only.
    #[error("no tether {0}: the formation has tethers 0, 1 and 2")]
    NoSuchTether(usize),
    /// The integration broke down; the tether set refuses further steps.
    #[error("tether integration failed: {0}")]
    Diverged(&'static str),
}

/// Longest step [`TetherSet::step`] accepts, s (it sub-steps inside; longer steps would
/// extrapolate the bodies too far).
pub const MAX_STEP_S: f64 = 0.1;

/// What the tethers do to one body over a step, floor frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BodyLoad {
    /// Mean force over the step, N.
    pub force_n: [f64; 2],
    /// Mean torque about the body centre over the step, N m.
    pub torque_nm: f64,
    /// Impulse of the step's release and absorb events, N s (apply as impulse / dt of extra
    /// force over the step).
    pub impulse_n_s: [f64; 2],
    /// Angular impulse of those events about the body centre, N m s.
    pub angular_impulse_nms: f64,
}

impl BodyLoad {
    /// The constant force (N) and torque (N m) that give this load over a step of `dt_s`,
    /// events included: what to hand the plant's external wrench.
    pub fn wrench_over(&self, dt_s: f64) -> ([f64; 2], f64) {
        (
            [
                self.force_n[0] + self.impulse_n_s[0] / dt_s,
                self.force_n[1] + self.impulse_n_s[1] / dt_s,
            ],
            self.torque_nm + self.angular_impulse_nms / dt_s,
        )
    }

    fn add_force(&mut self, force: [f64; 2], lever: [f64; 2], weight: f64) {
        self.force_n[0] += weight * force[0];
        self.force_n[1] += weight * force[1];
        self.torque_nm += weight * cross(lever, force);
    }

    /// The body takes back what a mass `m` gains moving from `before` to `after` (position,
    /// velocity), so the body plus the line keep their linear and angular momentum.
    fn add_transfer(
        &mut self,
        m: f64,
        before: ([f64; 2], [f64; 2]),
        after: ([f64; 2], [f64; 2]),
        centre: [f64; 2],
    ) {
        let j = [
            -m * (after.1[0] - before.1[0]),
            -m * (after.1[1] - before.1[1]),
        ];
        let gained_h = m * (cross(after.0, after.1) - cross(before.0, before.1));
        self.impulse_n_s[0] += j[0];
        self.impulse_n_s[1] += j[1];
        // The body's angular momentum about the origin changes by c x J + H.
        self.angular_impulse_nms += -gained_h - cross(centre, j);
    }

    fn add(&mut self, o: &BodyLoad) {
        self.force_n[0] += o.force_n[0];
        self.force_n[1] += o.force_n[1];
        self.torque_nm += o.torque_nm;
        self.impulse_n_s[0] += o.impulse_n_s[0];
        self.impulse_n_s[1] += o.impulse_n_s[1];
        self.angular_impulse_nms += o.angular_impulse_nms;
    }
}

/// A point fixed on a moving body.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Anchor {
    body: BodyKinematics,
    offset_body_m: [f64; 2],
}

impl Anchor {
    fn new(body: BodyKinematics, offset_body_m: [f64; 2]) -> Self {
        Anchor {
            body,
            offset_body_m,
        }
    }

    /// The body's centre `tau` seconds on, at its current velocity.
    fn centre_at(&self, tau: f64) -> [f64; 2] {
        self.body.coasted(tau).position_m
    }

    /// Position and velocity of the point `tau` seconds on, the body moving on at its
    /// current velocity and rate. (Extrapolating an estimated acceleration as well removes a
    /// false stretch rate of about 1e-4 m/s in a spinning line's end damper, but overshoots
    /// when a slack line snaps taut and feeds energy in; the plain extrapolation is kept.)
    fn point_at(&self, tau: f64) -> ([f64; 2], [f64; 2]) {
        self.body.coasted(tau).point(self.offset_body_m)
    }
}

/// The model's numbers in the units the integrator uses.
#[derive(Clone, Copy, Debug)]
pub(crate) struct LineParams {
    axial_stiffness_n: f64,
    axial_damping_n_s: f64,
    element_length_m: f64,
    element_mass_kg: f64,
    max_masses: usize,
    absorb_below_fraction: f64,
    release_above_fraction: f64,
    integration_step_s: f64,
}

impl LineParams {
    fn from_model(m: &TetherModel) -> Result<Self, TetherError> {
        let positive = |key: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(v)
            } else {
                Err(TetherError::Invalid {
                    key,
                    reason: format!("must be a positive number, got {v}"),
                })
            }
        };
        positive("linear_density_kg_per_m", m.linear_density_kg_per_m)?;
        positive("youngs_modulus_n_per_mm2", m.youngs_modulus_n_per_mm2)?;
        positive("cross_section_mm2", m.cross_section_mm2)?;
        positive("element_length_m", m.element_length_m)?;
        positive("integration_step_ms", m.integration_step_ms)?;
        positive("absorb_below_fraction", m.absorb_below_fraction)?;
        if !(m.axial_damping_n_s.is_finite() && m.axial_damping_n_s >= 0.0) {
            return Err(TetherError::Invalid {
                key: "axial_damping_n_s",
                reason: format!("must not be negative, got {}", m.axial_damping_n_s),
            });
        }
        if !(m.release_above_fraction > 1.0 + m.absorb_below_fraction
            && m.release_above_fraction.is_finite())
        {
            return Err(TetherError::Invalid {
                key: "release_above_fraction",
                reason: "must exceed 1 + absorb_below_fraction".to_string(),
            });
        }
        if m.max_masses_per_tether == 0 {
            return Err(TetherError::Invalid {
                key: "max_masses_per_tether",
                reason: "must be at least 1".to_string(),
            });
        }
        for (key, p) in [
            ("out_attach_m", m.out_attach_m),
            ("in_attach_m", m.in_attach_m),
        ] {
            if !p.iter().all(|v| v.is_finite()) {
                return Err(TetherError::Invalid {
                    key,
                    reason: "must be finite".to_string(),
                });
            }
        }
        Ok(LineParams {
            axial_stiffness_n: m.axial_stiffness_n(),
            axial_damping_n_s: m.axial_damping_n_s,
            element_length_m: m.element_length_m,
            element_mass_kg: m.element_mass_kg(),
            max_masses: m.max_masses_per_tether as usize,
            absorb_below_fraction: m.absorb_below_fraction,
            release_above_fraction: m.release_above_fraction,
            integration_step_s: m.integration_step_ms * 1e-3,
        })
    }
}

/// The formation's three tethers.
#[derive(Clone, Debug)]
pub struct TetherSet {
    lines: [Tether; 3],
    out_attach_m: [f64; 2],
    in_attach_m: [f64; 2],
    failed: bool,
}

impl TetherSet {
    /// Three straight tethers of the given deployed lengths between the bodies (in slot
    /// order: tether j from body j to body j+1 mod 3), moving with them.
    pub fn new(
        model: &TetherModel,
        bodies: &[BodyKinematics; 3],
        deployed_lengths_m: [f64; 3],
    ) -> Result<Self, TetherError> {
        let params = LineParams::from_model(model)?;
        if !bodies.iter().all(BodyKinematics::is_finite) {
            return Err(TetherError::NonFinite("initial body state"));
        }
        let anchor = |j: usize| {
            (
                Anchor::new(bodies[(j + 1) % 3], model.in_attach_m),
                Anchor::new(bodies[j], model.out_attach_m),
            )
        };
        let make = |j: usize| {
            let (far, reel) = anchor(j);
            Tether::new(params, &far, &reel, deployed_lengths_m[j])
        };
        Ok(TetherSet {
            lines: [make(0)?, make(1)?, make(2)?],
            out_attach_m: model.out_attach_m,
            in_attach_m: model.in_attach_m,
            failed: false,
        })
    }

    /// Advance every tether by `dt_s` (the plant's step) with the bodies as they are at the
    /// start of the step and the reels paying out at `reel_rates_m_s` (positive out). Returns
    /// what the tethers do to each body over the step.
    ///
    /// Bad input is refused and changes nothing. If the integration breaks down the error is
    /// logged, and this and every later step fail: the run must stop.
    pub fn step(
        &mut self,
        dt_s: f64,
        bodies: &[BodyKinematics; 3],
        reel_rates_m_s: [f64; 3],
    ) -> Result<[BodyLoad; 3], TetherError> {
        if self.failed {
            return Err(TetherError::Diverged("an earlier step failed"));
        }
        if !(dt_s.is_finite() && dt_s > 0.0 && dt_s <= MAX_STEP_S) {
            return Err(TetherError::BadStep(dt_s));
        }
        if !bodies.iter().all(BodyKinematics::is_finite) {
            return Err(TetherError::NonFinite("body state"));
        }
        if !reel_rates_m_s.iter().all(|r| r.is_finite()) {
            return Err(TetherError::NonFinite("reel rate"));
        }
        let mut loads = [BodyLoad::default(); 3];
        for (j, line) in self.lines.iter_mut().enumerate() {
            let k = (j + 1) % 3;
            let far = Anchor::new(bodies[k], self.in_attach_m);
            let reel = Anchor::new(bodies[j], self.out_attach_m);
            match line.step(dt_s, &far, &reel, reel_rates_m_s[j]) {
                Ok([on_far, on_reel]) => {
                    loads[k].add(&on_far);
                    loads[j].add(&on_reel);
                }
                Err(e) => {
                    self.failed = true;
                    tracing::error!(tether = j, error = %e, "tether integration failed");
                    return Err(e);
                }
            }
        }
        Ok(loads)
    }

    /// Set tether j's deployed length at once, to follow the reel's own count of it (its
    /// encoder), releasing or absorbing masses as needed. Returns the event impulses on the
    /// reel body j: apply them over the next step like a step's loads.
    pub fn set_deployed_length(
        &mut self,
        j: usize,
        length_m: f64,
        bodies: &[BodyKinematics; 3],
    ) -> Result<BodyLoad, TetherError> {
        if !bodies.iter().all(BodyKinematics::is_finite) {
            return Err(TetherError::NonFinite("body state"));
        }
        let (out_attach_m, in_attach_m) = (self.out_attach_m, self.in_attach_m);
        let line = self.lines.get_mut(j).ok_or(TetherError::NoSuchTether(j))?;
        let far = Anchor::new(bodies[(j + 1) % 3], in_attach_m);
        let reel = Anchor::new(bodies[j % 3], out_attach_m);
        line.set_deployed_length(length_m, &far, &reel)
    }

    /// The read-outs of tether j (0, 1 or 2), or None for another index.
    pub fn readout(&self, j: usize) -> Option<TetherReadout> {
        self.lines.get(j).map(Tether::readout)
    }

    /// Tether j's reel end (what its reel twin needs; one element's work), or None.
    pub fn reel_end(&self, j: usize) -> Option<ReelEnd> {
        self.lines.get(j).map(Tether::reel_end_readout)
    }

    /// Tether j itself (its masses, energy and momentum), or None for another index.
    pub fn tether(&self, j: usize) -> Option<&Tether> {
        self.lines.get(j)
    }

    /// Energy of all three lines (kinetic of the masses plus elastic), J.
    pub fn energy_j(&self) -> f64 {
        self.lines.iter().map(Tether::energy_j).sum()
    }
}

/// Build a single tether between two bodies, for tests and the bench: `far` is the body
/// the line is tied to (at `model.in_attach_m`), `reel` the one whose reel pays it out (at
/// `model.out_attach_m`).
pub fn single_tether(
    model: &TetherModel,
    far: &BodyKinematics,
    reel: &BodyKinematics,
    deployed_length_m: f64,
) -> Result<SingleTether, TetherError> {
    let params = LineParams::from_model(model)?;
    if !(far.is_finite() && reel.is_finite()) {
        return Err(TetherError::NonFinite("initial body state"));
    }
    let far_anchor = Anchor::new(*far, model.in_attach_m);
    let reel_anchor = Anchor::new(*reel, model.out_attach_m);
    Ok(SingleTether {
        line: Tether::new(params, &far_anchor, &reel_anchor, deployed_length_m)?,
        out_attach_m: model.out_attach_m,
        in_attach_m: model.in_attach_m,
    })
}

/// One tether between two bodies.
#[derive(Clone, Debug)]
pub struct SingleTether {
    line: Tether,
    out_attach_m: [f64; 2],
    in_attach_m: [f64; 2],
}

impl SingleTether {
    /// Advance `dt_s`; returns the loads on the far body and on the reel body.
    pub fn step(
        &mut self,
        dt_s: f64,
        far: &BodyKinematics,
        reel: &BodyKinematics,
        rate_m_s: f64,
    ) -> Result<[BodyLoad; 2], TetherError> {
        if !(dt_s.is_finite() && dt_s > 0.0 && dt_s <= MAX_STEP_S) {
            return Err(TetherError::BadStep(dt_s));
        }
        if !(far.is_finite() && reel.is_finite()) {
            return Err(TetherError::NonFinite("body state"));
        }
        if !rate_m_s.is_finite() {
            return Err(TetherError::NonFinite("reel rate"));
        }
        let far = Anchor::new(*far, self.in_attach_m);
        let reel = Anchor::new(*reel, self.out_attach_m);
        self.line.step(dt_s, &far, &reel, rate_m_s)
    }

    /// Set the deployed length at once; returns the reel body's event impulses.
    pub fn set_deployed_length(
        &mut self,
        length_m: f64,
        far: &BodyKinematics,
        reel: &BodyKinematics,
    ) -> Result<BodyLoad, TetherError> {
        if !(far.is_finite() && reel.is_finite()) {
            return Err(TetherError::NonFinite("body state"));
        }
        let far = Anchor::new(*far, self.in_attach_m);
        let reel = Anchor::new(*reel, self.out_attach_m);
        self.line.set_deployed_length(length_m, &far, &reel)
    }

    /// The line.
    pub fn tether(&self) -> &Tether {
        &self.line
    }
}

#[inline]
pub(crate) fn sub(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] - b[0], a[1] - b[1]]
}

#[inline]
pub(crate) fn cross(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}
