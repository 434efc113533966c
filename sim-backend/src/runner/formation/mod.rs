//! The three-simulator tethered formation in lockstep (a scenario with `[deployment]`).
//!
//! The deployment is planned offline as the ground station does (`guidance::plan::plan`);
//! each simulator's flight software arms on its own profile (`FlightSoftware::formation`) and
//! flies it through its thrusters and its reel, whose twin pulls on the lumped-mass tether
//! tied to the plant. Every body starts on its slot moving as the profile's start says (with
//! the slow spin a spin-up starts from), the lines at their planned length, stretched to the
//! tension the reel first holds.
//!
//! The scenario's own deployment kind is flown for the figures, the log and `summary.json`;
//! with the statistical camera model the other kind is flown too, for the Deployment I versus
//! II comparison.

mod plots;

use super::record::Recorder;
use super::summary::{
    ErrorStats, FormationFigures, SimulatorSummary, Summary, THRUST_WINDOW_CYCLES,
};
use super::{FeedFactory, FlownCycle, Judge, RunError, Setup, Tracking};
use crate::plant::BodyTruth;
use crate::tether::TetherReadout;
use crate::world::ReelHosting;
use crate::world::{SimWorld, TieError};
use firmware_host::FlightSoftware;
use guidance::GuidanceError;
use guidance::profile::{Profile, ProfileSample};
use rig_api::planar::{footprint_reach_m, wrap_angle};
use rig_api::{ReelMode, ReelSetpoint};
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use testbed_config::LoadedScenario;
use testbed_config::deployment::DeploymentKind;

/// Why a deployment could not be planned or set up on the floor.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FormationError {
    /// The scenario has no `[deployment]`.
    #[error("the scenario has no [deployment]")]
    NoDeployment,
    /// A section the formation needs is missing from a file.
    #[error("{file} has no [{section}]")]
    MissingSection {
        /// The file ("rig.toml", "gains.toml").
        file: &'static str,
        /// The section.
        section: &'static str,
    },
    /// The plan's attachment points are not those of the rig's lines.
    #[error(
        "deployment.tether_out_attach_m / tether_in_attach_m differ from the rig's [tether] \
         out_attach_m / in_attach_m: the plan would not fit the lines"
    )]
    AttachMismatch,
    /// The planner refused the deployment.
    #[error("planning the deployment: {0}")]
    Plan(#[from] GuidanceError),
    /// The plan has no profile for a simulator of the deployment.
    #[error("the plan has no profile for simulator {0}")]
    NoProfile(u8),
    /// A simulator's profile is for another slot than the deployment puts it in.
    #[error("simulator {id} is in slot {slot} of the plan, expected {expected}")]
    WrongSlot {
        /// Simulator id.
        id: u8,
        /// Its slot in the plan.
        slot: u8,
        /// Its slot in the deployment.
        expected: usize,
    },
    /// A simulator of the deployment is not in the scenario.
    #[error("simulator {0} is not in the scenario")]
    NotInScenario(u8),
    /// A simulator's initial pose is further from its slot's start than the scenario's
    /// start-pose bound.
    #[error(
        "simulator {id} starts {off_m:.3} m and {turn_deg:.1} deg from its slot at \
         ({x_m:.4}, {y_m:.4}) m, {heading_deg:.2} deg, beyond the start-pose bound of \
         {tolerance_m} m and {tolerance_deg} deg ([deployment] start_pose_tolerance_m, \
         start_pose_tolerance_deg): set its initial pose closer to the plan's start"
    )]
    OffSlot {
        /// Simulator id.
        id: u8,
        /// Distance from the slot, m.
        off_m: f64,
        /// Heading off the slot's, deg.
        turn_deg: f64,
        /// The slot's start, m.
        x_m: f64,
        /// The slot's start, m.
        y_m: f64,
        /// The slot's start heading, deg.
        heading_deg: f64,
        /// The scenario's start-pose bound, m.
        tolerance_m: f64,
        /// The scenario's start-pose bound, deg.
        tolerance_deg: f64,
    },
    /// A line's starting span is more than the reel holds (or not positive).
    #[error(
        "tether {tether} would start {span_m:.3} m long, outside the reel's 0 .. {total_m} m \
         (rig.toml [reel] tether_total_length_m)"
    )]
    LineOffReel {
        /// Tether index (from slot `tether`).
        tether: usize,
        /// The span it would be laid at, m.
        span_m: f64,
        /// The reel's whole line, m.
        total_m: f64,
    },
    /// The profile's start motion could not be given to the body.
    #[error("simulator {0}: the profile's start motion is not usable")]
    StartMotion(u8),
    /// The lines could not be tied on.
    #[error(transparent)]
    Tie(#[from] TieError),
    /// A reel of a formation that starts at rest could not be given its start tension.
    #[error("tether {tether}'s reel refused its start tension: {reason}")]
    StartTension {
        /// The tether.
        tether: usize,
        /// The reel's reason.
        reason: String,
    },
}

/// What one flight of a deployment kind produced, for the plots.
#[derive(Debug)]
pub(crate) struct FormationFlight {
    pub figures: FormationFigures,
    pub traces: Vec<SlotTrace>,
}

/// One slot's recorded series, one point per control cycle.
#[derive(Clone, Debug, Default)]
pub(crate) struct SlotTrace {
    pub id: u8,
    pub t_s: Vec<f64>,
    pub x_m: Vec<f64>,
    pub y_m: Vec<f64>,
    pub ref_x_m: Vec<f64>,
    pub ref_y_m: Vec<f64>,
    pub theta_rad: Vec<f64>,
    pub pos_err_m: Vec<f64>,
    pub heading_err_rad: Vec<f64>,
    /// True outer tension of the tether this slot reels, N.
    pub tension_n: Vec<f64>,
    /// The reel's tension set-point (Eq. 39), N (NaN while not in tension mode).
    pub tension_cmd_n: Vec<f64>,
    /// The profile's equilibrium tension, N.
    pub tension_profile_n: Vec<f64>,
    /// Delivered thrust magnitude of the cycle, N.
    pub thrust_n: Vec<f64>,
    /// Distance from the centre, m.
    pub radius_m: Vec<f64>,
    /// The simulator's estimate of the floor's slope, floor x and y, mrad.
    pub tilt_est_x_mrad: Vec<f64>,
    pub tilt_est_y_mrad: Vec<f64>,
}

/// Deployed (unstretched) length that spans `span_m` at `tension_n`.
/// Distance from the out attachment of the body at `reel` (position m, heading rad) to the in
/// attachment of the body at `far`, m.
fn attach_span_m(
    reel: ([f64; 2], f64),
    far: ([f64; 2], f64),
    out_attach_m: [f64; 2],
    in_attach_m: [f64; 2],
) -> f64 {
    let point = |(p, h): ([f64; 2], f64), a: [f64; 2]| {
        let (s, c) = h.sin_cos();
        [p[0] + c * a[0] - s * a[1], p[1] + s * a[0] + c * a[1]]
    };
    let a = point(reel, out_attach_m);
    let b = point(far, in_attach_m);
    (a[0] - b[0]).hypot(a[1] - b[1])
}

fn unstretched_length_m(span_m: f64, tension_n: f64, axial_stiffness_n: f64) -> f64 {
    span_m / (1.0 + tension_n.max(0.0) / axial_stiffness_n)
}

/// A deployment's world on the floor: the bodies on their slots, the lines tied on, and each
/// slot's profile (slot j's simulator `slots[j]` reels out tether j).
pub(crate) struct PreparedDeployment {
    pub world: SimWorld,
    pub slots: [u8; 3],
    pub profiles: Vec<Profile>,
}

/// Plan the deployment as `kind`, put the bodies on their slots moving as the profiles start
/// and tie the lines on, their reels' loops hosted as `hosting` says.
pub(crate) fn prepare_deployment(
    loaded: &LoadedScenario,
    kind: DeploymentKind,
    hosting: ReelHosting,
) -> Result<PreparedDeployment, RunError> {
    let scenario = &loaded.scenario;
    let rig = &loaded.rig;
    let deployment = scenario
        .deployment
        .as_ref()
        .ok_or(FormationError::NoDeployment)?;
    let missing = |file, section| FormationError::MissingSection { file, section };
    let model = rig.tether.as_ref().ok_or(missing("rig.toml", "tether"))?;
    let reel_rig = rig.reel.as_ref().ok_or(missing("rig.toml", "reel"))?;
    let reel_gains = loaded
        .gains
        .reel
        .as_ref()
        .ok_or(missing("gains.toml", "reel"))?;
    if deployment.tether_out_attach_m != model.out_attach_m
        || deployment.tether_in_attach_m != model.in_attach_m
    {
        return Err(FormationError::AttachMismatch.into());
    }
    let plan = guidance::plan::plan(loaded, Some(kind)).map_err(FormationError::Plan)?;
    let slots = deployment.simulator_ids;
    let mut profiles: Vec<Profile> = Vec::with_capacity(3);
    for (j, id) in slots.iter().enumerate() {
        let sp = plan
            .simulators
            .iter()
            .find(|s| s.header.simulator_id == *id)
            .ok_or(FormationError::NoProfile(*id))?;
        if usize::from(sp.header.slot) != j + 1 {
            return Err(FormationError::WrongSlot {
                id: *id,
                slot: sp.header.slot,
                expected: j + 1,
            }
            .into());
        }
        profiles.push(Profile {
            header: sp.header.clone(),
            samples: sp.samples.clone(),
        });
    }

    let mut world = SimWorld::new(loaded)?;
    let ea = model.youngs_modulus_n_per_mm2 * model.cross_section_mm2;
    let tolerance_m = deployment.start_pose_tolerance_m;
    let tolerance_rad = deployment.start_pose_tolerance_deg.to_radians();
    let mut starts: Vec<ProfileSample> = Vec::with_capacity(3);
    let mut actual = [([0.0; 2], 0.0); 3];
    for (j, (id, profile)) in slots.iter().zip(&profiles).enumerate() {
        let start: ProfileSample = profile.sample_at(0.0);
        let truth = world
            .plant()
            .truth(*id)
            .ok_or(FormationError::NotInScenario(*id))?;
        let off = (truth.x_m - start.position_m[0]).hypot(truth.y_m - start.position_m[1]);
        let turn = wrap_angle(truth.heading_rad - start.heading_rad).abs();
        // The scenario's initial poses are the slots the plan starts on, within the
        // scenario's start-pose bound ([deployment] start_pose_tolerance_m and _deg).
        if off > tolerance_m || turn > tolerance_rad {
            return Err(FormationError::OffSlot {
                id: *id,
                off_m: off,
                turn_deg: turn.to_degrees(),
                x_m: start.position_m[0],
                y_m: start.position_m[1],
                heading_deg: start.heading_rad.to_degrees(),
                tolerance_m,
                tolerance_deg: deployment.start_pose_tolerance_deg,
            }
            .into());
        }
        actual[j] = ([truth.x_m, truth.y_m], truth.heading_rad);
        // A body off its slot moves with the structure as if it were fixed to it: the slot's
        // velocity plus the spin's about the offset, so the lines between the bodies neither
        // stretch nor go slack at the start (they are stiff: micrometres of stretch at the
        // laid tension).
        let (dx, dy) = (
            truth.x_m - start.position_m[0],
            truth.y_m - start.position_m[1],
        );
        if !world.plant_mut().set_body_motion(
            *id,
            start.velocity_m_s[0] - start.rate_rad_s * dy,
            start.velocity_m_s[1] + start.rate_rad_s * dx,
            start.rate_rad_s,
        ) {
            return Err(FormationError::StartMotion(*id).into());
        }
        starts.push(start);
    }
    let mut lengths = [0.0; 3];
    let mut laid_tensions_n = [0.0; 3];
    for (j, start) in starts.iter().enumerate() {
        // Tether j runs from slot j's out attachment to slot j+1's in attachment. Laid at
        // the distance the bodies actually start at: the plan's length, corrected by how much
        // further apart the attachment points are than on the plan.
        let k = (j + 1) % 3;
        let planned = attach_span_m(
            (starts[j].position_m, starts[j].heading_rad),
            (starts[k].position_m, starts[k].heading_rad),
            model.out_attach_m,
            model.in_attach_m,
        );
        let real = attach_span_m(actual[j], actual[k], model.out_attach_m, model.in_attach_m);
        let span_m = start.tether_length_m + (real - planned);
        if !(span_m > 0.0 && span_m <= reel_rig.tether_total_length_m) {
            return Err(FormationError::LineOffReel {
                tether: j,
                span_m,
                total_m: reel_rig.tether_total_length_m,
            }
            .into());
        }
        // At the tension the reel will first hold: the profile's, never below the reel's
        // minimum set-point.
        let laid_tension_n = start.tension_n.max(reel_rig.limits.tension_min_n);
        laid_tensions_n[j] = laid_tension_n;
        lengths[j] = unstretched_length_m(span_m, laid_tension_n, ea);
    }
    world
        .attach_tethers(
            model,
            reel_rig,
            reel_gains,
            slots,
            lengths,
            scenario.seed,
            hosting,
        )
        .map_err(FormationError::Tie)?;
    // A formation at rest (its profile pushes the bodies out from the first sample: the spin
    // holds none of the lines' tension) starts with its reels' tension loops holding the laid
    // tension, as the flight software's first cycle commands them (FormationMode::
    // reel_setpoint). A braked reel held the laid length until that cycle, 60 ms in, and the
    // lines, pulling the free bodies in, went slack in 27 ms. In real-time HIL the reels are
    // the simulators' programs' to command.
    let at_rest = starts.iter().any(ProfileSample::pushes_out);
    if at_rest && matches!(hosting, ReelHosting::InProcess) {
        if let Some(f) = world.formation_mut() {
            for (j, tension_n) in laid_tensions_n.iter().enumerate() {
                let setpoint = ReelSetpoint {
                    mode: ReelMode::Tension,
                    tension_n: *tension_n,
                    speed_m_s: 0.0,
                };
                f.command_reel(j, &setpoint)
                    .map_err(|e| FormationError::StartTension {
                        tether: j,
                        reason: e.to_string(),
                    })?;
            }
        }
    }
    Ok(PreparedDeployment {
        world,
        slots,
        profiles,
    })
}

/// Plan the deployment as `kind`, put the bodies on their slots moving as the profiles start,
/// tie the lines on, and arm each simulator's flight software on its profile.
fn setup(
    loaded: &LoadedScenario,
    kind: DeploymentKind,
) -> Result<Setup<DeploymentJudge>, RunError> {
    let rig = &loaded.rig;
    let PreparedDeployment {
        world,
        slots,
        profiles,
    } = prepare_deployment(loaded, kind, ReelHosting::InProcess)?;

    let mut crew = Vec::with_capacity(3);
    let flight_rig = super::flight_rig(rig);
    for (j, (id, profile)) in slots.iter().zip(&profiles).enumerate() {
        let fsw = FlightSoftware::formation(&flight_rig, &loaded.gains, *id, profile.clone())
            .map_err(|source| RunError::Flight { id: *id, source })?;
        // Simulator slots[j] reels out tether j.
        crew.push((*id, fsw, Some(j)));
    }
    let judge = DeploymentJudge::new(loaded, kind, slots, profiles);
    Ok(Setup { world, crew, judge })
}

/// Judges a deployment against each slot's profile: the paper's tracking figures (Eq. 37's
/// theta, position during deployment), tension against the reel's command and the profile,
/// thrust, the floor's margin, and the lines' state.
pub(crate) struct DeploymentJudge {
    kind: DeploymentKind,
    profiles: Vec<Profile>,
    centre_m: [f64; 2],
    deploying_s: (f64, f64),
    thrusting_s: (f64, f64),
    floor_m: (f64, f64),
    half_size_m: f64,
    traces: Vec<SlotTrace>,
    tracking: Vec<Tracking>,
    theta: ErrorStats,
    pos_deploying: ErrorStats,
    heading: ErrorStats,
    tension_cmd: ErrorStats,
    tension_profile: ErrorStats,
    max_thrust_n: f64,
    peak_cycle_thrust_n: f64,
    /// The last THRUST_WINDOW_CYCLES delivered forces of each simulator, and their sum.
    thrust_windows: Vec<VecDeque<[f64; 2]>>,
    thrust_sums: [[f64; 2]; 3],
    min_margin_m: f64,
    elements_min: usize,
    elements_max: usize,
    max_radius_m: f64,
    /// The plant's slope, mrad (truth, for the figures only).
    tilt_true_mrad: [f64; 2],
    /// Per slot: the sum of the tilt estimates from t_sd on, and their count.
    tilt_sums: [([f64; 2], u64); 3],
}

/// A floor-frame acceleration as the slope that gives it, mrad.
fn accel_to_mrad(a_m_s2: f64) -> f64 {
    a_m_s2 / crate::plant::STANDARD_GRAVITY_M_S2 * 1e3
}

impl DeploymentJudge {
    pub(crate) fn new(
        loaded: &LoadedScenario,
        kind: DeploymentKind,
        slots: [u8; 3],
        profiles: Vec<Profile>,
    ) -> Self {
        let rig = &loaded.rig;
        let (centre_m, deploying_s, thrusting_s) = match &loaded.scenario.deployment {
            Some(d) => (
                d.centre_m,
                (d.schedule.t_sd_s, d.schedule.t_ed_s),
                (d.schedule.t_sd_s, d.schedule.t_ea_s),
            ),
            None => ([0.0; 2], (0.0, 0.0), (0.0, 0.0)),
        };
        DeploymentJudge {
            kind,
            profiles,
            centre_m,
            deploying_s,
            thrusting_s,
            floor_m: (rig.floor.length_x_m, rig.floor.width_y_m),
            half_size_m: rig.body.half_size_m,
            traces: slots
                .iter()
                .map(|id| SlotTrace {
                    id: *id,
                    ..SlotTrace::default()
                })
                .collect(),
            tracking: vec![Tracking::default(); 3],
            theta: ErrorStats::default(),
            pos_deploying: ErrorStats::default(),
            heading: ErrorStats::default(),
            tension_cmd: ErrorStats::default(),
            tension_profile: ErrorStats::default(),
            max_thrust_n: 0.0,
            peak_cycle_thrust_n: 0.0,
            thrust_windows: vec![VecDeque::with_capacity(THRUST_WINDOW_CYCLES + 1); 3],
            thrust_sums: [[0.0; 2]; 3],
            min_margin_m: f64::INFINITY,
            elements_min: usize::MAX,
            elements_max: 0,
            max_radius_m: 0.0,
            tilt_true_mrad: rig.plant.floor_tilt_mrad,
            tilt_sums: [([0.0; 2], 0); 3],
        }
    }

    /// Each slot's mean tilt estimate from t_sd on, and the mean of the three, mrad.
    fn tilt_estimates(&self) -> (Vec<[f64; 2]>, [f64; 2]) {
        let per: Vec<[f64; 2]> = self
            .tilt_sums
            .iter()
            .map(|(sum, n)| {
                let n = (*n).max(1) as f64;
                [accel_to_mrad(sum[0] / n), accel_to_mrad(sum[1] / n)]
            })
            .collect();
        let k = per.len().max(1) as f64;
        let mean = [
            per.iter().map(|p| p[0]).sum::<f64>() / k,
            per.iter().map(|p| p[1]).sum::<f64>() / k,
        ];
        (per, mean)
    }

    /// Smallest distance from a footprint (its rotating corners) to a floor edge, m.
    fn floor_margin_m(&self, truth: &BodyTruth) -> f64 {
        let reach = footprint_reach_m(self.half_size_m, truth.heading_rad);
        let (length, width) = self.floor_m;
        (truth.x_m - reach)
            .min(length - truth.x_m - reach)
            .min(truth.y_m - reach)
            .min(width - truth.y_m - reach)
    }

    /// The formation's figures over the flight, with the lines' counts from `world` and the
    /// air used from the simulators' summaries.
    pub(crate) fn figures(
        &self,
        world: &SimWorld,
        simulators: &[SimulatorSummary],
    ) -> FormationFigures {
        let formation = world.formation();
        if let Some(reason) = formation.and_then(|f| f.failure()) {
            tracing::error!(%reason, "the tethers failed during the run");
        }
        let per_tether =
            |f: &dyn Fn(usize) -> Option<u64>| -> u64 { (0..3).map(|j| f(j).unwrap_or(0)).sum() };
        let slack_events = per_tether(&|j| formation.map(|f| u64::from(f.slack_events(j))));
        let reel_slack_events = per_tether(&|j| {
            formation
                .and_then(|f| f.reel_counters(j))
                .map(|c| u64::from(c.slack_events))
        });
        let min_tension_n =
            formation.and_then(|f| (0..3).filter_map(|j| f.min_tension_n(j)).reduce(f64::min));
        let unconverged_tether_steps = per_tether(&|j| {
            formation
                .and_then(|f| f.tether_readout(j))
                .map(|r| r.unconverged_steps)
        });
        let final_radius_m = self
            .traces
            .iter()
            .map(|t| t.radius_m.last().copied().unwrap_or(0.0))
            .sum::<f64>()
            / 3.0;
        let (tilt_per_sim, tilt_est) = self.tilt_estimates();
        let truth = self.tilt_true_mrad;
        let tilt_err = (tilt_est[0] - truth[0]).hypot(tilt_est[1] - truth[1]);
        let truth_norm = truth[0].hypot(truth[1]);
        FormationFigures {
            floor_tilt_true_mrad: truth,
            floor_tilt_est_mrad: tilt_est,
            floor_tilt_est_per_sim_mrad: tilt_per_sim,
            floor_tilt_est_err_fraction: (truth_norm > 0.0).then(|| tilt_err / truth_norm),
            floor_tilt_est_err_mrad: tilt_err,
            deployment: self.kind.label().to_string(),
            theta_err_rms_rad: self.theta.rms(),
            pos_err_rms_m: self.pos_deploying.rms(),
            heading_err_rms_rad: self.heading.rms(),
            tension_err_rms_n: self.tension_cmd.rms(),
            tension_err_vs_profile_rms_n: self.tension_profile.rms(),
            max_thrust_per_sim_n: self.max_thrust_n,
            peak_cycle_thrust_n: self.peak_cycle_thrust_n,
            slack_events: u32::try_from(slack_events).unwrap_or(u32::MAX),
            reel_slack_events: u32::try_from(reel_slack_events).unwrap_or(u32::MAX),
            min_tension_n,
            min_floor_margin_m: self.min_margin_m,
            air_used_fraction: simulators
                .iter()
                .map(|s| s.air_used_fraction)
                .fold(0.0, f64::max),
            max_radius_m: self.max_radius_m,
            final_radius_m,
            unconverged_tether_steps,
            tether_elements_min: if self.elements_max == 0 {
                0
            } else {
                self.elements_min
            },
            tether_elements_max: self.elements_max,
        }
    }
}

impl Judge for DeploymentJudge {
    fn cycle(
        &mut self,
        slot: usize,
        t_s: f64,
        flown: Option<&FlownCycle>,
        truth: &BodyTruth,
        line: Option<&TetherReadout>,
    ) -> (f64, f64) {
        // With every loop stalled there is no cycle to judge: the deployment's figures are
        // about the flown cycles.
        let (Some(flown), Some(profile)) = (flown, self.profiles.get(slot)) else {
            return (0.0, 0.0);
        };
        let want = profile.sample_at(t_s);
        let pos_err = (truth.x_m - want.position_m[0]).hypot(truth.y_m - want.position_m[1]);
        let heading_err = wrap_angle(truth.heading_rad - want.heading_rad);
        let centre = self.centre_m;
        let angle_of = |x: f64, y: f64| (y - centre[1]).atan2(x - centre[0]);
        let theta_err = wrap_angle(
            angle_of(want.position_m[0], want.position_m[1]) - angle_of(truth.x_m, truth.y_m),
        );
        let radius = (truth.x_m - centre[0]).hypot(truth.y_m - centre[1]);
        if let Some(r) = line {
            self.elements_min = self.elements_min.min(r.masses + 1);
            self.elements_max = self.elements_max.max(r.masses + 1);
        }
        let line = line.cloned().unwrap_or_default();
        let [fx_n, fy_n] = flown.delivered_force_n;
        let thrust = fx_n.hypot(fy_n);
        let cmd = flown.tension_setpoint_n.unwrap_or(f64::NAN);

        self.theta.add(theta_err);
        self.heading.add(heading_err);
        self.tracking[slot].pos_err.add(pos_err);
        self.tracking[slot].heading_err.add(heading_err);
        if (self.deploying_s.0..=self.deploying_s.1).contains(&t_s) {
            self.pos_deploying.add(pos_err);
        }
        let tilt = flown.floor_accel_m_s2;
        if t_s >= self.deploying_s.0 {
            if let Some((sum, n)) = self.tilt_sums.get_mut(slot) {
                sum[0] += tilt[0];
                sum[1] += tilt[1];
                *n += 1;
            }
        }
        if cmd.is_finite() {
            self.tension_cmd.add(line.outer_tension_n - cmd);
        }
        self.tension_profile
            .add(line.outer_tension_n - want.tension_n);
        self.peak_cycle_thrust_n = self.peak_cycle_thrust_n.max(thrust);
        let force = flown.delivered_force_n;
        let window = &mut self.thrust_windows[slot];
        let sum = &mut self.thrust_sums[slot];
        window.push_back(force);
        sum[0] += force[0];
        sum[1] += force[1];
        if window.len() > THRUST_WINDOW_CYCLES {
            if let Some(old) = window.pop_front() {
                sum[0] -= old[0];
                sum[1] -= old[1];
            }
        }
        if window.len() == THRUST_WINDOW_CYCLES
            && (self.thrusting_s.0..=self.thrusting_s.1).contains(&t_s)
        {
            let n = THRUST_WINDOW_CYCLES as f64;
            self.max_thrust_n = self.max_thrust_n.max((sum[0] / n).hypot(sum[1] / n));
        }
        self.max_radius_m = self.max_radius_m.max(radius);
        self.min_margin_m = self.min_margin_m.min(self.floor_margin_m(truth));

        let tr = &mut self.traces[slot];
        tr.t_s.push(t_s);
        tr.x_m.push(truth.x_m);
        tr.y_m.push(truth.y_m);
        tr.ref_x_m.push(want.position_m[0]);
        tr.ref_y_m.push(want.position_m[1]);
        tr.theta_rad.push(theta_err);
        tr.pos_err_m.push(pos_err);
        tr.heading_err_rad.push(heading_err);
        tr.tension_n.push(line.outer_tension_n);
        tr.tension_cmd_n.push(cmd);
        tr.tension_profile_n.push(want.tension_n);
        tr.thrust_n.push(thrust);
        tr.radius_m.push(radius);
        tr.tilt_est_x_mrad.push(accel_to_mrad(tilt[0]));
        tr.tilt_est_y_mrad.push(accel_to_mrad(tilt[1]));
        (pos_err, heading_err)
    }

    fn tracking(&self, slot: usize) -> Tracking {
        self.tracking.get(slot).cloned().unwrap_or_default()
    }
}

/// One flight of `kind` through the pipeline, with its summary figures.
fn fly_kind(
    loaded: &LoadedScenario,
    kind: DeploymentKind,
    make_feed: FeedFactory<'_>,
    recorder: Option<&mut Recorder>,
    progress: &mut dyn FnMut(f64),
    end_when_stopped: bool,
) -> Result<(FormationFlight, super::Flown<DeploymentJudge>), RunError> {
    let flown = super::fly_until(
        loaded,
        setup(loaded, kind)?,
        make_feed,
        recorder,
        progress,
        end_when_stopped,
    )?;
    let simulators = flown.simulators(loaded);
    let figures = {
        let world = flown.lockstep.world()?;
        flown.judge.figures(&world, &simulators)
    };
    let traces = flown.judge.traces.clone();
    Ok((FormationFlight { figures, traces }, flown))
}

/// The run's figures as [`run`] makes them, flown without a recorder or plots.
pub(crate) fn summarise(
    loaded: &LoadedScenario,
    make_feed: FeedFactory<'_>,
    compare: bool,
    end_when_stopped: bool,
    progress: &mut dyn FnMut(f64),
) -> Result<Summary, RunError> {
    let (own, other) = own_and_other_kind(loaded)?;
    let (main, flown) = fly_kind(loaded, own, make_feed, None, progress, end_when_stopped)?;
    let comparison = if compare {
        Some(fly_kind(loaded, other, make_feed, None, progress, end_when_stopped)?.0)
    } else {
        None
    };
    Ok(flown.summary(loaded, Some(main.figures), comparison.map(|c| c.figures)))
}

/// The scenario's deployment kind and the other one, flown for the comparison.
fn own_and_other_kind(
    loaded: &LoadedScenario,
) -> Result<(DeploymentKind, DeploymentKind), FormationError> {
    let deployment = loaded
        .scenario
        .deployment
        .as_ref()
        .ok_or(FormationError::NoDeployment)?;
    let other = match deployment.kind {
        DeploymentKind::MomentumProfile => DeploymentKind::TensionProfile,
        DeploymentKind::TensionProfile => DeploymentKind::MomentumProfile,
    };
    Ok((deployment.kind, other))
}

/// Fly the scenario's own deployment kind (recorded into `recorder`, judged in the summary)
/// and, if `compare`, the other kind for the comparison; draw the plots. Returns the summary
/// and the plots written.
pub(crate) fn run(
    loaded: &LoadedScenario,
    out_dir: &Path,
    recorder: &mut Recorder,
    make_feed: FeedFactory<'_>,
    compare: bool,
    progress: &mut dyn FnMut(f64),
) -> Result<(Summary, Vec<PathBuf>), RunError> {
    let (own, other) = own_and_other_kind(loaded)?;
    let share = if compare { 0.5 } else { 1.0 };
    let (main, flown) = fly_kind(
        loaded,
        own,
        make_feed,
        Some(recorder),
        &mut |f| progress(share * f),
        false,
    )?;
    let comparison = if compare {
        let (flight, _) = fly_kind(
            loaded,
            other,
            make_feed,
            None,
            &mut |f| progress(0.5 + 0.5 * f),
            false,
        )?;
        Some(flight)
    } else {
        None
    };
    let summary = flown.summary(
        loaded,
        Some(main.figures.clone()),
        comparison.as_ref().map(|c| c.figures.clone()),
    );
    let files = plots::draw_all(out_dir, loaded, &main, comparison.as_ref())?;
    Ok((summary, files))
}
