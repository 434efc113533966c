//! Formation mode: the laws one simulator flies while it follows its slot of the virtual
//! structure (SPEC section 4).
//!
//! - position cycles, Eq. 37: a PD on the angle theta between the simulator and its slot, seen
//!   from the structure's centre, plus the profile's feed-forward, along the tangent; radial
//!   position is left to the tether, so no radial feedback is asked for;
//! - attitude cycles, Eq. 38: a PD on the heading and rate of the profile;
//! - both cycle kinds: the profile's radial feed-forward outward (`ff_radial_n`, nonzero only
//!   while the tension command is held above what the spin holds, as in a spin-up from rest),
//!   the same on every cycle, so the lines' pull is met by a steady push rather than by a
//!   pulse every other cycle (see [`radial_push_floor_n`]);
//! - every cycle, Eq. 39: the tension set-point of the reel, clamped to the reel's limits and
//!   rate-limited.
//!
//! The laws are pure functions; [`FormationMode`] holds them with the profile being flown and
//! the tether loop's memory, and gives the flight software one call per step of its cycle.
//! Everything is allocation-free per cycle; the profile is loaded and checked once, before
//! the software can arm.

use crate::control::floor_to_body;
use crate::cycle::{CYCLES_PER_KIND, CycleKind, Estimate, Wrench};
use crate::reference::RefState;
use crate::safety::Mode;
use guidance::profile::{Profile, ProfileSample};
use guidance::tracking::tangential_error;
use rig_api::planar::wrap_angle;
use rig_api::{ReelMode, ReelSetpoint, ReelState, Timestamp};
use serde::Serialize;
use testbed_config::{Gains, Rig};

/// Which configuration a formation run needs and did not find.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum MissingFormationConfig {
    /// gains.toml has no `[formation]` table.
    #[error("gains file has no [formation] table (Eq. 37 and 38 gains)")]
    FormationGains,
    /// gains.toml has no `[reel.outer]` table.
    #[error("gains file has no [reel] tables (Eq. 39 gains are [reel.outer])")]
    TetherGains,
    /// rig.toml has no `[reel]` section.
    #[error("rig file has no [reel] section (Eq. 39 needs its tension limits)")]
    Reel,
}

/// The gains of Eq. 37 and 38, copied from `gains.toml [formation]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FormationLaws {
    /// K_theta, N/rad.
    pub k_theta_n_per_rad: f64,
    /// K_theta', N s/rad.
    pub k_theta_rate_n_s_per_rad: f64,
    /// K_e, N m/rad.
    pub k_e_nm_per_rad: f64,
    /// K_w, N m s/rad.
    pub k_w_nm_s_per_rad: f64,
    /// Largest tangential force demand, N.
    pub max_tangential_force_n: f64,
    /// Largest torque demand, N m.
    pub max_torque_nm: f64,
}

impl FormationLaws {
    /// From the gains file's `[formation]` table.
    pub fn from_gains(gains: &Gains) -> Result<Self, MissingFormationConfig> {
        let f = gains
            .formation
            .as_ref()
            .ok_or(MissingFormationConfig::FormationGains)?;
        Ok(FormationLaws {
            k_theta_n_per_rad: f.k_theta_n_per_rad,
            k_theta_rate_n_s_per_rad: f.k_theta_rate_n_s_per_rad,
            k_e_nm_per_rad: f.k_e_nm_per_rad,
            k_w_nm_s_per_rad: f.k_w_nm_s_per_rad,
            max_tangential_force_n: f.max_tangential_force_n,
            max_torque_nm: f.max_torque_nm,
        })
    }
}

/// The thruster demand of Eq. 37 on one position cycle.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct TangentialDemand {
    /// theta, rad: positive when the slot is counter-clockwise of the simulator.
    pub theta_rad: f64,
    /// theta', rad/s.
    pub theta_rate_rad_s: f64,
    /// Signed force along the counter-clockwise tangent, N (feedback plus feed-forward,
    /// clamped).
    pub tangential_n: f64,
    /// The same force in the floor frame, N.
    pub force_floor_n: [f64; 2],
}

/// Eq. 37 on the floor: `(K_theta theta + K_theta' theta' + 2 f_ff) t`, with `t` the
/// counter-clockwise tangent at the simulator's position about the profile's centre and f_ff
/// the profile's feed-forward (doubled because position cycles get every other cycle, as the
/// position controller's feed-forward is). `None` when the simulator or its slot sits on the
/// centre, where no angle is defined.
///
/// `floor_ff_n` is a floor-frame force added whole (the floor's slope cancelled, already
/// doubled): its radial part too, since the lines are internal to the formation and cannot
/// hold its centre against a slope; the three bodies' radial parts add up to half of it.
pub fn tangential_demand(
    laws: &FormationLaws,
    sample: &ProfileSample,
    position_m: [f64; 2],
    velocity_m_s: [f64; 2],
    floor_ff_n: [f64; 2],
) -> Option<TangentialDemand> {
    let e = tangential_error(
        sample.centre_m,
        position_m,
        velocity_m_s,
        sample.position_m,
        sample.velocity_m_s,
    )?;
    let limit = laws.max_tangential_force_n;
    let tangential_n = (laws.k_theta_n_per_rad * e.theta_rad
        + laws.k_theta_rate_n_s_per_rad * e.theta_rate_rad_s
        + CYCLES_PER_KIND * sample.ff_tangential_n)
        .clamp(-limit, limit);
    Some(TangentialDemand {
        theta_rad: e.theta_rad,
        theta_rate_rad_s: e.theta_rate_rad_s,
        tangential_n,
        force_floor_n: [
            tangential_n * e.tangent[0] + floor_ff_n[0],
            tangential_n * e.tangent[1] + floor_ff_n[1],
        ],
    })
}

/// The force that cancels the floor's estimated acceleration over a cycle pair, floor frame,
/// N: `-2 M a_floor` on a position cycle (position cycles get every other cycle).
pub fn floor_feed_forward_n(estimate: &Estimate, mass_kg: f64) -> [f64; 2] {
    let a = estimate.floor_accel_m_s2;
    [
        -CYCLES_PER_KIND * mass_kg * a[0],
        -CYCLES_PER_KIND * mass_kg * a[1],
    ]
}

/// The profile's outward radial feed-forward at `position_m`, floor frame, N: `ff_radial_n`
/// along the line from the profile's centre through the simulator. Zero when the profile
/// asks for none, and `None` on the centre, where no radial line is defined.
///
/// It is flown on both cycle kinds alike, as the lines' pull (sqrt(3) times the held
/// tension, inward) is there all the time: a push on position cycles only, twice as large,
/// also flew without slack but spent 8 % more air with more tension error
/// (docs/formation.md, "Spin-up from rest").
pub fn radial_push_floor_n(sample: &ProfileSample, position_m: [f64; 2]) -> Option<[f64; 2]> {
    if sample.ff_radial_n == 0.0 {
        return Some([0.0; 2]);
    }
    let r = [
        position_m[0] - sample.centre_m[0],
        position_m[1] - sample.centre_m[1],
    ];
    let dist = r[0].hypot(r[1]);
    (dist > 0.0).then(|| {
        let k = sample.ff_radial_n / dist;
        [k * r[0], k * r[1]]
    })
}

/// Eq. 38 on the floor: `-K_e e - K_w (w - w_d)`, e the heading error wrapped to (-pi, pi],
/// clamped to the torque limit. Returns (torque N m, heading error rad).
pub fn heading_torque(
    laws: &FormationLaws,
    sample: &ProfileSample,
    heading_rad: f64,
    rate_rad_s: f64,
) -> (f64, f64) {
    let error = wrap_angle(heading_rad - sample.heading_rad);
    let limit = laws.max_torque_nm;
    let torque = (-laws.k_e_nm_per_rad * error
        - laws.k_w_nm_s_per_rad * (rate_rad_s - sample.rate_rad_s))
        .clamp(-limit, limit);
    (torque, error)
}

/// The gains and limits of Eq. 39.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TetherLaw {
    /// K_L, N/m.
    pub k_l_n_per_m: f64,
    /// K_L', N s/m.
    pub k_l_rate_n_s_per_m: f64,
    /// Largest change of the set-point per second, N/s.
    pub rate_limit_n_per_s: f64,
    /// T_min, N (the reel's lowest tension set-point).
    pub tension_min_n: f64,
    /// T_max, N.
    pub tension_max_n: f64,
}

impl TetherLaw {
    /// From `gains.toml [reel.outer]` and the rig's `[reel.limits]`.
    pub fn from_config(rig: &Rig, gains: &Gains) -> Result<Self, MissingFormationConfig> {
        let outer = &gains
            .reel
            .as_ref()
            .ok_or(MissingFormationConfig::TetherGains)?
            .outer;
        let limits = &rig
            .reel
            .as_ref()
            .ok_or(MissingFormationConfig::Reel)?
            .limits;
        Ok(TetherLaw {
            k_l_n_per_m: outer.k_l_n_per_m,
            k_l_rate_n_s_per_m: outer.k_l_rate_n_s_per_m,
            rate_limit_n_per_s: outer.rate_limit_n_per_s,
            tension_min_n: limits.tension_min_n,
            tension_max_n: limits.tension_max_n,
        })
    }

    fn clamp(&self, f: f64) -> f64 {
        f.clamp(self.tension_min_n, self.tension_max_n)
    }

    /// Eq. 39, `f = f_d + K_L (L - L_d) + K_L' (L' - L_d')`, clamped to [T_min, T_max] and
    /// moved from `previous_n` (last cycle's set-point) by at most `rate_limit dt_s`.
    ///
    /// `measured` is the reel's (length m, rate m/s); without a measurement only f_d is used.
    /// A non-finite result holds the previous set-point (T_min on the first), so a NaN never
    /// reaches the reel.
    pub fn setpoint(
        &self,
        sample: &ProfileSample,
        measured: Option<(f64, f64)>,
        previous_n: Option<f64>,
        dt_s: f64,
    ) -> f64 {
        let feedback = measured.map_or(0.0, |(length_m, rate_m_s)| {
            self.k_l_n_per_m * (length_m - sample.tether_length_m)
                + self.k_l_rate_n_s_per_m * (rate_m_s - sample.tether_rate_m_s)
        });
        let raw = sample.tension_n + feedback;
        let previous = previous_n.filter(|p| p.is_finite()).map(|p| self.clamp(p));
        if !raw.is_finite() {
            return previous.unwrap_or(self.tension_min_n);
        }
        let target = self.clamp(raw);
        match previous {
            Some(prev) if dt_s.is_finite() && dt_s >= 0.0 => {
                let step = self.rate_limit_n_per_s * dt_s;
                self.clamp(target.clamp(prev - step, prev + step))
            }
            _ => target,
        }
    }
}

/// What formation mode did on one cycle, for telemetry.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct FormationTelemetry {
    /// theta of Eq. 37 at the cycle time, rad (0 when undefined).
    pub theta_rad: f64,
    /// theta', rad/s.
    pub theta_rate_rad_s: f64,
    /// Heading error of Eq. 38, rad.
    pub heading_error_rad: f64,
    /// The profile's feed-forward tangential force, N (per cycle pair, before doubling).
    pub ff_tangential_n: f64,
    /// The profile's equilibrium tension f_d, N.
    pub desired_tension_n: f64,
    /// The profile's tether length L_d, m.
    pub desired_length_m: f64,
    /// The profile's tether rate L_d', m/s.
    pub desired_rate_m_s: f64,
    /// The structure's centre, m.
    pub centre_m: [f64; 2],
    /// False when the simulator or its slot sat on the centre and no angle was defined.
    pub angle_defined: bool,
}

/// A reel set-point in a mode that carries no tension or speed.
fn reel_hold(mode: ReelMode) -> ReelSetpoint {
    ReelSetpoint {
        mode,
        tension_n: 0.0,
        speed_m_s: 0.0,
    }
}

/// The net inward pull of the two tethers on a body of a symmetric triangle, N: each pulls
/// at 30 degrees from the radial line (SPEC Eq. 40), so together sqrt(3) times one tension.
/// The measured tension of this body's tether stands for both; without a measurement, the
/// tension the reel was told to hold; a reel not in Tension mode with no measurement, none.
fn tether_pull_n(state: Option<&ReelState>, setpoint: Option<&ReelSetpoint>) -> f64 {
    let tension_n = match (state, setpoint) {
        (Some(s), _) => s.outer_tension_n.max(0.0),
        (None, Some(sp)) if sp.mode == ReelMode::Tension => sp.tension_n,
        _ => 0.0,
    };
    3f64.sqrt() * tension_n
}

/// Formation mode's view of one cycle: the profile sample at the cycle time, the wrench its
/// law asks for and what the laws saw.
#[derive(Clone, Copy, Debug)]
pub(crate) struct FormationCycle {
    /// The profile at the cycle time.
    pub sample: ProfileSample,
    /// Eq. 37 (position cycles) or Eq. 38 (attitude cycles) in the body frame; `None`
    /// without an estimate.
    pub demand: Option<Wrench>,
    /// The demand carries a force on attitude cycles too (the profile's radial
    /// feed-forward): the allocator must not mask it.
    pub force_every_cycle: bool,
    /// For telemetry.
    pub seen: FormationTelemetry,
}

impl FormationCycle {
    /// The profile sample as the cycle's reference.
    pub fn reference(&self) -> RefState {
        let s = &self.sample;
        RefState {
            x_m: s.position_m[0],
            y_m: s.position_m[1],
            heading_rad: s.heading_rad,
            vx_m_s: s.velocity_m_s[0],
            vy_m_s: s.velocity_m_s[1],
            rate_rad_s: s.rate_rad_s,
            ..RefState::default()
        }
    }
}

/// Formation mode as flown: the checked profile, the laws, and the tether loop's state.
#[derive(Debug)]
pub(crate) struct FormationMode {
    profile: Profile,
    laws: FormationLaws,
    tether: TetherLaw,
    /// A step test's offset on the tension command, N (Eq. 39's own command, and its rate
    /// limit's memory, go on without it); cleared when the run stops.
    tension_step_n: f64,
    /// The set-point sent last cycle in Tension mode (the rate limit's memory).
    last_tension_n: Option<f64>,
    /// The newest reel measurement accepted.
    reel_state: Option<ReelState>,
    /// The newest measurement if it is no older than the reel timeout at the cycle time;
    /// what the laws use (an older one counts as none).
    usable_reel: Option<ReelState>,
    /// A measurement handed over since the last cycle.
    fresh_reel: Option<ReelState>,
    /// `safety.reel_timeout_ms`, ns.
    reel_timeout_ns: u64,
    /// The body's mass, kg (the floor's estimated acceleration fed forward as a force).
    mass_kg: f64,
}

/// The reel's fault bits changed with a new measurement.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct FaultChange {
    /// The bits now.
    pub faults: u16,
    /// Bits that appeared.
    pub set: u16,
    /// Bits that cleared.
    pub cleared: u16,
}

impl FormationMode {
    /// Fly `profile` (already checked for this simulator and rig) with these laws; a reel
    /// measurement older than `reel_timeout_ns` at the cycle time counts as none.
    pub fn new(
        profile: Profile,
        laws: FormationLaws,
        tether: TetherLaw,
        reel_timeout_ns: u64,
        mass_kg: f64,
    ) -> Self {
        FormationMode {
            mass_kg,
            profile,
            laws,
            tether,
            tension_step_n: 0.0,
            last_tension_n: None,
            reel_state: None,
            usable_reel: None,
            fresh_reel: None,
            reel_timeout_ns,
        }
    }

    /// New laws and tether gains from the next cycle on (a live parameter set); the
    /// tension command's rate-limit memory carries over, so the command does not jump.
    pub fn retune(&mut self, laws: FormationLaws, tether: TetherLaw, reel_timeout_ns: u64) {
        self.laws = laws;
        self.tether = tether;
        self.reel_timeout_ns = reel_timeout_ns;
    }

    /// A tension step test: the command steps by `step_n` on top of earlier steps, if the
    /// total stays within `max_step_n` and the stepped command within `range_n`. `false` if
    /// refused (the offset unchanged).
    pub fn step_tension(&mut self, step_n: f64, max_step_n: f64, range_n: (f64, f64)) -> bool {
        let total = self.tension_step_n + step_n;
        let Some(command) = self.last_tension_n else {
            return false;
        };
        let stepped = command + total;
        if !total.is_finite()
            || total.abs() > max_step_n
            || stepped <= range_n.0
            || stepped >= range_n.1
        {
            return false;
        }
        self.tension_step_n = total;
        true
    }

    /// The profile being flown.
    pub fn profile(&self) -> &Profile {
        &self.profile
    }

    /// Hand over a (finite) reel measurement, used from the next cycle on.
    pub fn on_reel_state(&mut self, state: ReelState) {
        self.fresh_reel = Some(state);
    }

    /// Take the measurement handed over since the last cycle, if any, as the newest, and
    /// judge its age at the cycle time `now`. Returns how the fault bits changed, if they did
    /// (a first measurement is compared with a healthy reel).
    pub fn take_reel_state(&mut self, now: Timestamp) -> Option<FaultChange> {
        let mut change = None;
        if let Some(state) = self.fresh_reel.take() {
            let before = self.reel_state.map_or(0, |r| r.faults);
            if state.faults != before {
                change = Some(FaultChange {
                    faults: state.faults,
                    set: state.faults & !before,
                    cleared: before & !state.faults,
                });
            }
            self.reel_state = Some(state);
        }
        let timeout = self.reel_timeout_ns;
        self.usable_reel = self
            .reel_state
            .filter(|r| now.saturating_since(r.time).as_nanos() <= u128::from(timeout));
        change
    }

    /// The newest reel measurement, however old.
    pub fn reel_state(&self) -> Option<ReelState> {
        self.reel_state
    }

    /// Sample the profile at `t_s` and evaluate the cycle's law: Eq. 37 on position cycles,
    /// Eq. 38 on attitude cycles.
    pub fn cycle(&self, kind: CycleKind, t_s: f64, estimate: Option<&Estimate>) -> FormationCycle {
        let sample = self.profile.sample_at(t_s);
        let mut seen = FormationTelemetry {
            ff_tangential_n: sample.ff_tangential_n,
            desired_tension_n: sample.tension_n,
            desired_length_m: sample.tether_length_m,
            desired_rate_m_s: sample.tether_rate_m_s,
            centre_m: sample.centre_m,
            ..FormationTelemetry::default()
        };
        let Some(est) = estimate else {
            return FormationCycle {
                sample,
                demand: None,
                force_every_cycle: false,
                seen,
            };
        };
        let tangential = tangential_demand(
            &self.laws,
            &sample,
            [est.x_m, est.y_m],
            [est.vx_m_s, est.vy_m_s],
            floor_feed_forward_n(est, self.mass_kg),
        );
        if let Some(d) = &tangential {
            seen.theta_rad = d.theta_rad;
            seen.theta_rate_rad_s = d.theta_rate_rad_s;
            seen.angle_defined = true;
        }
        let (torque, heading_error) =
            heading_torque(&self.laws, &sample, est.heading_rad, est.rate_rad_s);
        seen.heading_error_rad = heading_error;
        // On the centre no tangent or radial line exists: no thrust rather than a guessed
        // direction.
        let radial = radial_push_floor_n(&sample, [est.x_m, est.y_m]).unwrap_or([0.0; 2]);
        let force_every_cycle = radial != [0.0; 2];
        let demand = match kind {
            CycleKind::Position => {
                let tangent = tangential.map_or([0.0; 2], |d| d.force_floor_n);
                let floor = [tangent[0] + radial[0], tangent[1] + radial[1]];
                let [fx_n, fy_n] = floor_to_body(floor, est.heading_rad);
                Wrench::force(fx_n, fy_n)
            }
            CycleKind::Attitude => {
                let [fx_n, fy_n] = floor_to_body(radial, est.heading_rad);
                Wrench {
                    fx_n,
                    fy_n,
                    torque_nm: torque,
                }
            }
        };
        FormationCycle {
            sample,
            demand: Some(demand),
            force_every_cycle,
            seen,
        }
    }

    /// This cycle's reel set-point in `mode`: until the run starts, hold the laid-out length
    /// (or, where the profile asks for a radial push, its tension: see below), track Eq. 39
    /// while running, brake once braking, held or aborted (a braked reel keeps the
    /// triangle's sides, so the spinning formation stays taut as one body).
    ///
    /// A profile whose tension command is above what its spin holds (`ff_radial_n` > 0, a
    /// formation at rest) holds the command's tension from the first cycle instead of the
    /// length: nothing holds the bodies apart before the thrusters may push, and a length
    /// hold on the floor's stiff lines (6 um of stretch at 0.3 N, under one encoder count)
    /// went slack within 30 ms as the lines pulled the bodies in. In tension mode the drum
    /// takes the line in instead, and the bodies creep inward (about 0.1 mm before the
    /// first fix starts the run).
    pub fn reel_setpoint(&mut self, mode: Mode, sample: &ProfileSample, dt_s: f64) -> ReelSetpoint {
        match mode {
            Mode::Boot | Mode::Standby | Mode::Armed => {
                self.last_tension_n = None;
                self.tension_step_n = 0.0;
                if sample.pushes_out() && sample.tension_n.is_finite() {
                    ReelSetpoint {
                        mode: ReelMode::Tension,
                        tension_n: self.tether.clamp(sample.tension_n),
                        speed_m_s: 0.0,
                    }
                } else {
                    reel_hold(ReelMode::LengthHold)
                }
            }
            Mode::Running => {
                let measured = self.usable_reel.map(|r| (r.length_m, r.rate_m_s));
                // The first active cycle starts from the measured tension (bumpless).
                let previous = self
                    .last_tension_n
                    .or(self.usable_reel.map(|r| r.outer_tension_n));
                let tension_n = self.tether.setpoint(sample, measured, previous, dt_s);
                self.last_tension_n = Some(tension_n);
                ReelSetpoint {
                    mode: ReelMode::Tension,
                    tension_n: tension_n + self.tension_step_n,
                    speed_m_s: 0.0,
                }
            }
            Mode::Braking | Mode::SafeHold | Mode::Abort => self.on_safe(),
        }
    }

    /// The run stopped: forget the rate limit's memory and brake the reel.
    pub fn on_safe(&mut self) -> ReelSetpoint {
        self.last_tension_n = None;
        self.tension_step_n = 0.0;
        reel_hold(ReelMode::Brake)
    }

    /// The tethers' pull on the body in the floor frame, N, along the slot's inward radial
    /// line (Eq. 40 for a symmetric triangle), from the newest measurement or else `setpoint`;
    /// `None` on the centre or when the pull is not finite.
    ///
    /// The direction is the slot's, not the body's bearing from the profile's centre: the lines
    /// run to the neighbours, so a formation displaced as a whole (the floor's slope pushes it
    /// downhill) keeps its lines' directions. Taken from the body's own bearing, such a
    /// displacement dc read as a pull error of M a = P dc / 2r fixed in the floor frame
    /// (P the pull, r the radius), which the floor-acceleration state took for slope: 20 %
    /// too much on floor-deploy-2.
    pub fn tether_force_floor_n(
        &self,
        sample: &ProfileSample,
        setpoint: Option<&ReelSetpoint>,
    ) -> Option<[f64; 2]> {
        let pull = tether_pull_n(self.usable_reel.as_ref(), setpoint);
        let r = [
            sample.position_m[0] - sample.centre_m[0],
            sample.position_m[1] - sample.centre_m[1],
        ];
        let dist = r[0].hypot(r[1]);
        (dist > 0.0 && pull.is_finite()).then(|| [-(pull * r[0] / dist), -(pull * r[1] / dist)])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn laws() -> FormationLaws {
        FormationLaws {
            k_theta_n_per_rad: 30.0,
            k_theta_rate_n_s_per_rad: 80.0,
            k_e_nm_per_rad: 10.0,
            k_w_nm_s_per_rad: 11.0,
            max_tangential_force_n: 4.44,
            max_torque_nm: 0.888,
        }
    }

    fn tether() -> TetherLaw {
        TetherLaw {
            k_l_n_per_m: 2.0,
            k_l_rate_n_s_per_m: 1.0,
            rate_limit_n_per_s: 5.0,
            tension_min_n: 0.3,
            tension_max_n: 4.0,
        }
    }

    /// A slot on a circle of radius 1 m about (2.5, 1.5), at polar angle `angle`, spinning
    /// counter-clockwise at `w`.
    fn slot(angle: f64, w: f64) -> ProfileSample {
        let (s, c) = angle.sin_cos();
        ProfileSample {
            position_m: [2.5 + c, 1.5 + s],
            velocity_m_s: [-w * s, w * c],
            heading_rad: angle,
            rate_rad_s: w,
            centre_m: [2.5, 1.5],
            tether_length_m: 3f64.sqrt(),
            tether_rate_m_s: 0.0,
            tension_n: 1.0,
            ..ProfileSample::default()
        }
    }

    #[test]
    fn a_simulator_lagging_its_slot_in_a_ccw_spin_is_pushed_ccw() {
        // Slot at 90 deg (straight above the centre), simulator 0.05 rad behind it, both
        // moving with the spin: the push is along the CCW tangent at the simulator, which
        // there points mostly along floor -x.
        let w = 0.3;
        let slot = slot(std::f64::consts::FRAC_PI_2, w);
        let behind = std::f64::consts::FRAC_PI_2 - 0.05;
        let (s, c) = behind.sin_cos();
        let d = tangential_demand(
            &laws(),
            &slot,
            [2.5 + c, 1.5 + s],
            [-w * s, w * c],
            [0.0; 2],
        )
        .expect("defined");
        assert!((d.theta_rad - 0.05).abs() < 1e-12, "{d:?}");
        assert!(d.theta_rate_rad_s.abs() < 1e-12);
        assert!((d.tangential_n - 30.0 * 0.05).abs() < 1e-12);
        let ccw_tangent = [-s, c];
        assert!((d.force_floor_n[0] - 1.5 * ccw_tangent[0]).abs() < 1e-12);
        assert!((d.force_floor_n[1] - 1.5 * ccw_tangent[1]).abs() < 1e-12);
        assert!(
            d.force_floor_n[0] < 0.0,
            "CCW at the top of the circle is -x"
        );
        // No radial thrust: the force is perpendicular to the radius.
        let radial = d.force_floor_n[0] * c + d.force_floor_n[1] * s;
        assert!(radial.abs() < 1e-12, "{radial}");

        // Ahead of the slot: pushed back, clockwise.
        let ahead = std::f64::consts::FRAC_PI_2 + 0.05;
        let (s, c) = ahead.sin_cos();
        let d = tangential_demand(
            &laws(),
            &slot,
            [2.5 + c, 1.5 + s],
            [-w * s, w * c],
            [0.0; 2],
        )
        .expect("defined");
        assert!(d.theta_rad < 0.0 && d.tangential_n < 0.0, "{d:?}");
    }

    #[test]
    fn radial_offset_gets_no_thrust_and_slow_spin_gets_rate_feedback() {
        let slot = slot(0.0, 0.3);
        // Same angle, 0.2 m further out, at rest: theta = 0, theta' = w_slot - 0.
        let d =
            tangential_demand(&laws(), &slot, [3.7, 1.5], [0.0, 0.0], [0.0; 2]).expect("defined");
        assert!(d.theta_rad.abs() < 1e-12);
        assert!((d.theta_rate_rad_s - 0.3).abs() < 1e-12);
        // 80 * 0.3 = 24 N, clamped.
        assert_eq!(d.tangential_n, 4.44, "clamped to max_tangential_force_n");
        assert!(d.force_floor_n[0].abs() < 1e-12 && d.force_floor_n[1] > 0.0);
    }

    #[test]
    fn feed_forward_is_doubled_along_the_ccw_tangent_and_undefined_at_the_centre() {
        let mut on_slot = slot(0.0, 0.3);
        on_slot.ff_tangential_n = 0.11;
        let d = tangential_demand(
            &laws(),
            &on_slot,
            on_slot.position_m,
            on_slot.velocity_m_s,
            [0.0; 2],
        )
        .expect("defined");
        assert!(d.theta_rad.abs() < 1e-12 && d.theta_rate_rad_s.abs() < 1e-12);
        assert!((d.tangential_n - 2.0 * 0.11).abs() < 1e-12, "{d:?}");
        assert!(d.force_floor_n[0].abs() < 1e-12);
        assert!((d.force_floor_n[1] - 0.22).abs() < 1e-12);
        // Spin-down feed-forward pushes clockwise.
        on_slot.ff_tangential_n = -0.05;
        let d = tangential_demand(
            &laws(),
            &on_slot,
            on_slot.position_m,
            on_slot.velocity_m_s,
            [0.0; 2],
        )
        .expect("defined");
        assert!((d.force_floor_n[1] + 0.1).abs() < 1e-12);
        assert!(tangential_demand(&laws(), &on_slot, [2.5, 1.5], [0.0, 0.0], [0.0; 2]).is_none());
    }

    #[test]
    fn heading_pd_turns_towards_the_profile_and_damps_the_rate() {
        let sample = slot(0.0, 0.3);
        // 0.05 rad clockwise of the desired heading, spinning with it: CCW torque -K_e e.
        let (tau, e) = heading_torque(&laws(), &sample, -0.05, 0.3);
        assert!(
            (e + 0.05).abs() < 1e-12 && (tau - 0.5).abs() < 1e-12,
            "{e} {tau}"
        );
        // 10 * 0.1 = 1 N m is more than two thrusters give.
        assert_eq!(heading_torque(&laws(), &sample, -0.1, 0.3).0, 0.888);
        let (tau, _) = heading_torque(&laws(), &sample, 0.0, 0.35);
        assert!((tau + 11.0 * 0.05).abs() < 1e-12, "{tau}");
        // Across the +-pi seam the short way round: -3.1 rad is 0.083 rad counter-clockwise
        // of 3.1 rad, so the torque turns it back clockwise.
        let mut back = sample;
        back.heading_rad = 3.1;
        let (tau, e) = heading_torque(&laws(), &back, -3.1, 0.3);
        assert!(e > 0.0 && e < 0.1 && tau < 0.0, "{e} {tau}");
        // The profile's heading is continuous; many turns later it is still the short way.
        back.heading_rad = 3.1 + 20.0 * std::f64::consts::PI;
        let (_, e2) = heading_torque(&laws(), &back, -3.1, 0.3);
        assert!((e2 - e).abs() < 1e-9);
    }

    #[test]
    fn equation_39_adds_length_and_rate_feedback() {
        let mut s = slot(0.0, 0.3);
        s.tension_n = 1.2;
        s.tether_length_m = 2.0;
        s.tether_rate_m_s = 0.1;
        // 1.2 + 2 * (2.1 - 2.0) + 1 * (0.05 - 0.1) = 1.35
        let f = tether().setpoint(&s, Some((2.1, 0.05)), None, 0.06);
        assert!((f - 1.35).abs() < 1e-12, "{f}");
        // Tether longer than wanted: more tension pulls it in; shorter: less.
        assert!(tether().setpoint(&s, Some((1.9, 0.1)), None, 0.06) < 1.2);
        assert_eq!(tether().setpoint(&s, None, None, 0.06), 1.2);
    }

    #[test]
    fn equation_39_is_clamped_to_the_reel_limits() {
        let mut s = slot(0.0, 0.3);
        s.tether_length_m = 2.0;
        s.tension_n = 0.1;
        assert_eq!(tether().setpoint(&s, Some((1.0, 0.0)), None, 0.06), 0.3);
        s.tension_n = 3.9;
        assert_eq!(tether().setpoint(&s, Some((3.0, 0.0)), None, 0.06), 4.0);
        // A previous set-point outside the limits is brought inside, not trusted.
        s.tension_n = 1.0;
        assert_eq!(
            tether().setpoint(&s, Some((2.0, 0.0)), Some(9.0), 0.06),
            3.7
        );
    }

    #[test]
    fn equation_39_is_rate_limited_and_never_passes_nan() {
        let mut s = slot(0.0, 0.3);
        s.tension_n = 3.0;
        // 5 N/s over 60 ms: 0.3 N per cycle.
        let mut f = 1.0;
        let mut seq = [0.0; 4];
        for v in &mut seq {
            f = tether().setpoint(&s, None, Some(f), 0.06);
            *v = f;
        }
        for (got, want) in seq.iter().zip([1.3, 1.6, 1.9, 2.2]) {
            assert!((got - want).abs() < 1e-12, "{seq:?}");
        }
        let down = tether().setpoint(&slot(0.0, 0.3), None, Some(2.2), 0.06);
        assert!(
            (down - 1.9).abs() < 1e-12,
            "falls as fast as it rises: {down}"
        );
        s.tension_n = f64::NAN;
        assert_eq!(tether().setpoint(&s, None, Some(1.7), 0.06), 1.7);
        assert_eq!(tether().setpoint(&s, None, None, 0.06), 0.3);
        s.tension_n = 1.0;
        assert_eq!(
            tether().setpoint(&s, Some((f64::INFINITY, 0.0)), Some(1.1), 0.06),
            1.1
        );
    }

    #[test]
    fn the_radial_push_points_outward_from_the_centre_and_is_zero_when_not_asked() {
        let mut s = slot(0.0, 0.0);
        assert_eq!(radial_push_floor_n(&s, [3.0, 1.5]), Some([0.0, 0.0]));
        s.ff_radial_n = 1.2;
        // Above the centre (2.5, 1.5): straight up, the full push.
        let up = radial_push_floor_n(&s, [2.5, 2.1]).expect("defined");
        assert!(up[0].abs() < 1e-12 && (up[1] - 1.2).abs() < 1e-12, "{up:?}");
        // Down-left at 45 degrees: along (-1, -1) / sqrt(2), whatever the distance.
        let dl = radial_push_floor_n(&s, [2.0, 1.0]).expect("defined");
        let k = 1.2 / 2f64.sqrt();
        assert!(
            (dl[0] + k).abs() < 1e-12 && (dl[1] + k).abs() < 1e-12,
            "{dl:?}"
        );
        assert_eq!(radial_push_floor_n(&s, [2.5, 1.5]), None);
    }

    fn mode_on(ff_radial_n: f64) -> (FormationMode, ProfileSample) {
        let mut s = slot(0.0, 0.0);
        s.ff_radial_n = ff_radial_n;
        s.tension_n = 0.7;
        let profile = Profile {
            header: guidance::profile::ProfileHeader {
                simulator_id: 1,
                slot: 1,
                next_simulator_id: 2,
                deployment: "II".to_string(),
                scenario: "test".to_string(),
                step_ms: 60,
                samples: 1,
                rig: guidance::profile::PlannedRig {
                    control_cycle_ms: 60,
                    body_mass_kg: 42.0,
                    body_inertia_kg_m2: 2.3,
                    floor_length_x_m: 5.0,
                    floor_width_y_m: 3.0,
                    body_half_size_m: 0.3,
                },
            },
            samples: vec![s],
        };
        (
            FormationMode::new(profile, laws(), tether(), 1_000_000_000, 42.0),
            s,
        )
    }

    #[test]
    fn a_profile_that_pushes_out_flies_the_push_on_both_cycle_kinds() {
        let (mode, s) = mode_on(1.2);
        let est = Estimate {
            x_m: s.position_m[0],
            y_m: s.position_m[1],
            heading_rad: std::f64::consts::FRAC_PI_2,
            ..Estimate::default()
        };
        for kind in [CycleKind::Position, CycleKind::Attitude] {
            let c = mode.cycle(kind, 0.0, Some(&est));
            assert!(c.force_every_cycle, "{kind:?}");
            let w = c.demand.expect("a demand");
            // Slot at +x of the centre, heading +y: outward is the body's -y.
            assert!(
                w.fx_n.abs() < 1e-9 && (w.fy_n + 1.2).abs() < 1e-9,
                "{kind:?} {w:?}"
            );
        }
        let (still, _) = mode_on(0.0);
        let c = still.cycle(CycleKind::Attitude, 0.0, Some(&est));
        assert!(!c.force_every_cycle);
        let w = c.demand.expect("a demand");
        assert_eq!((w.fx_n, w.fy_n), (0.0, 0.0));
    }

    #[test]
    fn before_the_run_the_reel_holds_tension_where_the_profile_pushes_out_else_length() {
        let (mut mode, s) = mode_on(1.2);
        for m in [Mode::Boot, Mode::Standby, Mode::Armed] {
            let sp = mode.reel_setpoint(m, &s, 0.06);
            assert_eq!((sp.mode, sp.tension_n), (ReelMode::Tension, 0.7), "{m:?}");
        }
        let (mut spinning, s) = mode_on(0.0);
        let sp = spinning.reel_setpoint(Mode::Armed, &s, 0.06);
        assert_eq!(sp.mode, ReelMode::LengthHold);
        // A held or aborted run still brakes.
        assert_eq!(
            mode.reel_setpoint(Mode::SafeHold, &s, 0.06).mode,
            ReelMode::Brake
        );
    }
}
