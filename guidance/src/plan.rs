//! The offline planner: a scenario's deployment turned into per-simulator profiles.

use crate::command::{
    DeploymentCommand, MomentumProfile, MomentumSchedule, SpinCommand, TensionProfile, spin_up,
};
use crate::desired::FormationGeometry;
use crate::error::GuidanceError;
use crate::profile::{PlannedRig, ProfileHeader, ProfileSample};
use crate::radius::RadiusProfile;
use crate::structure::BodyMass;
use crate::virtual_structure::{StructureGains, StructureState, StructureTarget, VirtualStructure};
use serde::Serialize;
use testbed_config::LoadedScenario;
use testbed_config::deployment::{Deployment, DeploymentKind};

/// Longest integration step of the structure dynamics, s; profile steps are split to it.
const MAX_INTEGRATION_STEP_S: f64 = 0.01;

/// Most samples in one profile: 24 h at 10 ms, about 1 GB of rows per simulator.
const MAX_SAMPLES: usize = 8_640_000;

/// Everything needed to evaluate a deployment, built from its configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Formation {
    /// Which command generation.
    pub kind: DeploymentKind,
    /// The radius command.
    pub radius: RadiusProfile,
    /// The spin command.
    pub command: DeploymentCommand,
    /// The structure's dynamics.
    pub structure: VirtualStructure,
    /// Where the bodies and tethers are.
    pub geometry: FormationGeometry,
    /// The rig the plan assumes (with the deployment's own body where it gives one).
    pub planned_rig: PlannedRig,
    /// The Deployment I profile (also used for H_all, F1, F2 whichever kind is flown).
    pub momentum: MomentumProfile,
    /// The Deployment II profile.
    pub tension: TensionProfile,
    /// Spin-up (from `spin_up_from_rad_s` to w_s) before the deployment, s (0: none).
    pub spin_up_s: f64,
    /// The spin the spin-up starts from, rad/s.
    pub spin_up_from_rad_s: f64,
    /// The spin the spin-up ends at, w_s, rad/s.
    pub spin_start_rad_s: f64,
    /// The lowest tension command, N: the larger of the scenario's `min_tension_command_n`
    /// and the reel's minimum; 0 without `min_tension_command_n` (the command is then the
    /// equilibrium tension alone, as before).
    pub tension_floor_n: f64,
}

impl Formation {
    /// Build from a deployment section and the rig; `kind` overrides the section's kind.
    pub fn new(
        d: &Deployment,
        rig: &testbed_config::Rig,
        kind: Option<DeploymentKind>,
    ) -> Result<Self, GuidanceError> {
        let kind = kind.unwrap_or(d.kind);
        let (mass, inertia) = match &d.body {
            Some(b) => (b.mass_kg, b.inertia_kg_m2),
            None => (rig.body.mass_kg, rig.body.inertia_kg_m2),
        };
        let body = BodyMass::new(mass, inertia)?;
        let s = &d.schedule;
        let radius = RadiusProfile::new(
            d.lambda_start * d.r0_m,
            d.lambda_end * d.r0_m,
            s.t1_s,
            s.t2_s,
            d.gamma,
        )?;
        let times = MomentumSchedule {
            t_sd_s: s.t_sd_s,
            t1_s: s.t1_s,
            t2_s: s.t2_s,
            t_ed_s: s.t_ed_s,
            t_sa_s: s.t_sa_s,
            t3_s: s.t3_s,
            t4_s: s.t4_s,
            t_ea_s: s.t_ea_s,
        };
        let momentum = MomentumProfile::new(
            radius,
            body,
            times,
            d.spin_start_rad_s,
            d.spin_end_rad_s,
            d.momentum_share_x,
        )?;
        let tension = TensionProfile::new(radius, body, d.spin_start_rad_s, d.spin_end_rad_s);
        let command = match kind {
            DeploymentKind::MomentumProfile => DeploymentCommand::Momentum(momentum),
            DeploymentKind::TensionProfile => DeploymentCommand::Tension(tension),
        };
        let g = &d.vs_gains;
        let mut planned_rig = PlannedRig::from_rig(rig);
        planned_rig.body_mass_kg = mass;
        planned_rig.body_inertia_kg_m2 = inertia;
        Ok(Self {
            kind,
            radius,
            command,
            structure: VirtualStructure {
                body,
                r0_m: d.r0_m,
                gains: StructureGains {
                    attitude_natural_frequency_rad_s: g.attitude_natural_frequency_rad_s,
                    attitude_damping_ratio: g.attitude_damping_ratio,
                    scale_natural_frequency_rad_s: g.scale_natural_frequency_rad_s,
                    scale_damping_ratio: g.scale_damping_ratio,
                },
            },
            geometry: FormationGeometry {
                r0_m: d.r0_m,
                centre_m: d.centre_m,
                body_heading_offset_rad: d.body_heading_offset_deg.to_radians(),
                tether_out_attach_m: d.tether_out_attach_m,
                tether_in_attach_m: d.tether_in_attach_m,
            },
            planned_rig,
            momentum,
            tension,
            spin_up_s: d.spin_up_s,
            spin_up_from_rad_s: d.spin_up_from_rad_s,
            spin_start_rad_s: d.spin_start_rad_s,
            tension_floor_n: d.min_tension_command_n.map_or(0.0, |t| {
                t.max(rig.reel.as_ref().map_or(0.0, |r| r.limits.tension_min_n))
            }),
        })
    }

    /// The structure's command at `t_s`: the spin-up, then the deployment's.
    pub fn command_at(&self, t_s: f64) -> Result<SpinCommand, GuidanceError> {
        if t_s < self.spin_up_s {
            Ok(spin_up(
                &self.structure.body,
                self.radius.start_radius_m(),
                self.spin_up_from_rad_s,
                self.spin_start_rad_s,
                self.spin_up_s,
                t_s,
            ))
        } else {
            self.command.sample(t_s)
        }
    }

    /// The tension command for an equilibrium tension `equilibrium_n`, and the outward
    /// thrust per body that balances the excess: `(max(floor, f_eq), sqrt(3) (command -
    /// f_eq))`, N. Each body's two lines pull at 30 degrees from its radial line, so a command
    /// above what the spin holds pulls it in by sqrt(3) times the excess.
    ///
    /// ```
    /// # use guidance::plan::Formation;
    /// // At rest (f_eq = 0) with a 0.5 N floor: 0.5 N, and 0.866 N of push outward.
    /// let (t, push) = Formation::held_tension(0.5, 0.0);
    /// assert_eq!(t, 0.5);
    /// assert!((push - 0.5 * 3f64.sqrt()).abs() < 1e-12);
    /// // Spinning fast enough: the equilibrium, no push.
    /// assert_eq!(Formation::held_tension(0.5, 1.6), (1.6, 0.0));
    /// ```
    pub fn held_tension(floor_n: f64, equilibrium_n: f64) -> (f64, f64) {
        if equilibrium_n >= floor_n {
            (equilibrium_n, 0.0)
        } else {
            (floor_n, 3f64.sqrt() * (floor_n - equilibrium_n))
        }
    }

    /// The structure's target at `t_s`.
    pub fn target(&self, t_s: f64) -> Result<StructureTarget, GuidanceError> {
        let cmd: SpinCommand = self.command_at(t_s)?;
        Ok(StructureTarget::from_command(&cmd, self.structure.r0_m))
    }
}

/// One instant of the structure as planned, for plots and the summary.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TracePoint {
    /// Time, s.
    pub t_s: f64,
    /// Spin radius d, m.
    pub radius_m: f64,
    /// Spin rate w_vs, rad/s.
    pub spin_rad_s: f64,
    /// Angular momentum I_vs w_vs, N m s.
    pub momentum_nms: f64,
    /// Tension command of every tether (Eq. 40 on the structure's motion), N.
    pub tension_n: f64,
    /// Feed-forward tangential thrust per simulator, N.
    pub ff_per_body_n: f64,
    /// Feed-forward radial (outward) thrust per simulator, N: 0 unless the tension command
    /// is held above the equilibrium.
    pub ff_radial_per_body_n: f64,
}

/// The numbers of `plan.json`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PlanSummary {
    /// "I" or "II".
    pub deployment: String,
    /// H_all = I_vs(d_e) w_e - I_vs(d_s) w_s, N m s.
    #[serde(rename = "H_all_Nms")]
    pub h_all_nms: f64,
    /// Deployment I: F1 of Eq. 50. Deployment II: the time mean of the total tangential
    /// thrust over [t1, t2]. N.
    #[serde(rename = "F1_N")]
    pub f1_n: f64,
    /// Deployment I: F2 of Eq. 51. Deployment II: 0 (the spin is reached at t2). N.
    #[serde(rename = "F2_N")]
    pub f2_n: f64,
    /// Tension at the start spin, M w_s^2 d_s / sqrt(3), N.
    #[serde(rename = "T_s_N")]
    pub t_s_n: f64,
    /// Tension at the end spin, M w_e^2 d_e / sqrt(3), N.
    #[serde(rename = "T_e_N")]
    pub t_e_n: f64,
    /// Largest |feed-forward tangential thrust| of one simulator, N.
    #[serde(rename = "max_ff_thrust_per_sim_N")]
    pub max_ff_thrust_per_sim_n: f64,
    /// Smallest tension command, N.
    #[serde(rename = "tension_min_N")]
    pub tension_min_n: f64,
    /// Largest tension command, N.
    #[serde(rename = "tension_max_N")]
    pub tension_max_n: f64,
    /// Profile step, s.
    pub step_s: f64,
    /// Samples per profile.
    pub samples: usize,
}

/// One simulator's profile.
#[derive(Clone, Debug, PartialEq)]
pub struct SimulatorPlan {
    /// Its header.
    pub header: ProfileHeader,
    /// Its rows.
    pub samples: Vec<ProfileSample>,
}

/// A planned deployment.
#[derive(Clone, Debug, PartialEq)]
pub struct Plan {
    /// The formation it was planned from.
    pub formation: Formation,
    /// The structure over time, one point per profile step.
    pub trace: Vec<TracePoint>,
    /// The three profiles, by slot.
    pub simulators: Vec<SimulatorPlan>,
    /// The numbers of plan.json.
    pub summary: PlanSummary,
}

/// Plan a scenario's deployment over its whole duration; `kind` overrides the file's kind.
pub fn plan(loaded: &LoadedScenario, kind: Option<DeploymentKind>) -> Result<Plan, GuidanceError> {
    let scenario = &loaded.scenario;
    let d = scenario
        .deployment
        .as_ref()
        .ok_or(GuidanceError::NoDeployment)?;
    for id in d.simulator_ids {
        if !scenario.simulators.iter().any(|s| s.id == id) {
            return Err(GuidanceError::UnknownSimulator { id });
        }
    }
    let formation = Formation::new(d, &loaded.rig, kind)?;
    let step_ms = d.profile_step_ms;
    if step_ms == 0 || step_ms > loaded.rig.timing.control_cycle_ms {
        return Err(GuidanceError::BadParameter {
            name: "profile_step_ms",
            value: f64::from(step_ms),
            reason: "must be between 1 and the control cycle",
        });
    }
    let step_s = f64::from(step_ms) / 1000.0;
    let steps = (scenario.duration_s / step_s).floor();
    if !(steps.is_finite() && steps < MAX_SAMPLES as f64) {
        return Err(GuidanceError::BadParameter {
            name: "duration_s",
            value: scenario.duration_s,
            reason: "gives more profile samples than a simulator can hold",
        });
    }
    let count = steps as usize + 1;
    let substeps = (step_s / MAX_INTEGRATION_STEP_S).ceil().max(1.0) as usize;
    let dt = step_s / substeps as f64;

    let vs = formation.structure;
    let mut state: StructureState =
        VirtualStructure::state_on(&formation.target(0.0)?, d.initial_phase_deg.to_radians());
    let mut trace = Vec::with_capacity(count);
    let mut rows: [Vec<ProfileSample>; 3] = std::array::from_fn(|_| Vec::with_capacity(count));
    for i in 0..count {
        let t = i as f64 * step_s;
        let rates = vs.rates(&state, &formation.target(t)?);
        let radius = state.scale * vs.r0_m;
        let equilibrium = formation
            .geometry
            .tension(&vs.body, &state, rates.scale_accel);
        let (tension, ff_radial) = Formation::held_tension(formation.tension_floor_n, equilibrium);
        let ff = rates.torque_nm / (3.0 * radius);
        if !(tension.is_finite() && ff.is_finite() && ff_radial.is_finite()) {
            return Err(GuidanceError::NotFinite {
                t_s: t,
                what: "tension or thrust",
            });
        }
        trace.push(TracePoint {
            t_s: t,
            radius_m: radius,
            spin_rad_s: state.spin_rad_s,
            momentum_nms: vs.body.structure_inertia(radius) * state.spin_rad_s,
            tension_n: tension,
            ff_per_body_n: ff,
            ff_radial_per_body_n: ff_radial,
        });
        for (slot, out) in rows.iter_mut().enumerate() {
            let m = formation.geometry.desired(&state, slot);
            out.push(ProfileSample {
                t_s: t,
                position_m: m.position_m,
                velocity_m_s: m.velocity_m_s,
                heading_rad: m.heading_rad,
                rate_rad_s: m.rate_rad_s,
                centre_m: formation.geometry.centre_m,
                tether_length_m: m.tether_length_m,
                tether_rate_m_s: m.tether_rate_m_s,
                tension_n: tension,
                ff_tangential_n: ff,
                ff_radial_n: ff_radial,
            });
        }
        for k in 0..substeps {
            state = vs.step(&state, t + k as f64 * dt, dt, |tt| formation.target(tt))?;
        }
    }

    let summary = summarise(&formation, &trace, step_s, d);
    let simulators = rows
        .into_iter()
        .enumerate()
        .map(|(slot, samples)| SimulatorPlan {
            header: ProfileHeader {
                simulator_id: d.simulator_ids[slot],
                slot: slot as u8 + 1,
                next_simulator_id: d.simulator_ids[(slot + 1) % 3],
                deployment: formation.kind.label().to_string(),
                scenario: scenario.name.clone(),
                step_ms,
                samples: samples.len(),
                rig: formation.planned_rig,
            },
            samples,
        })
        .collect();
    Ok(Plan {
        formation,
        trace,
        simulators,
        summary,
    })
}

fn summarise(
    formation: &Formation,
    trace: &[TracePoint],
    step_s: f64,
    d: &Deployment,
) -> PlanSummary {
    let (radius, body) = (&formation.radius, formation.structure.body);
    let (f1, f2) = match formation.kind {
        DeploymentKind::MomentumProfile => (
            formation.momentum.during_force_n(),
            formation.momentum.after_force_n(),
        ),
        DeploymentKind::TensionProfile => {
            let during: Vec<f64> = trace
                .iter()
                .filter(|p| p.t_s >= radius.t1_s() && p.t_s <= radius.t2_s())
                .map(|p| 3.0 * p.ff_per_body_n)
                .collect();
            let mean = if during.is_empty() {
                0.0
            } else {
                during.iter().sum::<f64>() / during.len() as f64
            };
            (mean, 0.0)
        }
    };
    let fold = |f: fn(f64, f64) -> f64, init: f64, g: fn(&TracePoint) -> f64| {
        trace.iter().map(g).fold(init, f)
    };
    PlanSummary {
        deployment: formation.kind.label().to_string(),
        h_all_nms: formation.momentum.momentum_change_nms(),
        f1_n: f1,
        f2_n: f2,
        t_s_n: body.equilibrium_tension(d.spin_start_rad_s, radius.start_radius_m(), 0.0),
        t_e_n: body.equilibrium_tension(d.spin_end_rad_s, radius.end_radius_m(), 0.0),
        max_ff_thrust_per_sim_n: fold(f64::max, 0.0, |p| p.ff_per_body_n.abs()),
        tension_min_n: fold(f64::min, f64::INFINITY, |p| p.tension_n),
        tension_max_n: fold(f64::max, f64::NEG_INFINITY, |p| p.tension_n),
        step_s,
        samples: trace.len(),
    }
}
