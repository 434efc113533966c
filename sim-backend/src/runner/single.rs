//! Simulators flying alone (a scenario without `[deployment]`): each follows its own
//! reference trajectory, judged from the scenario's `settle_s` on against that reference and
//! against its final target's tolerances.

use super::summary::SettleTracker;
use super::{FlownCycle, Judge, RunError, Setup, Tracking};
use crate::plant::BodyTruth;
use crate::tether::TetherReadout;
use crate::world::SimWorld;
use firmware_host::FlightSoftware;
use firmware_host::reference::ReferenceTrajectory;
use rig_api::planar::wrap_angle;
use testbed_config::LoadedScenario;

/// The free plant and each simulator's flight software on its reference.
pub(crate) fn setup(loaded: &LoadedScenario) -> Result<Setup<ReferenceJudge>, RunError> {
    let scenario = &loaded.scenario;
    let world = SimWorld::new(loaded)?;
    let mut crew = Vec::with_capacity(scenario.simulators.len());
    for sim in &scenario.simulators {
        let reference = ReferenceTrajectory::from_config(&sim.reference, &sim.initial);
        let fsw = FlightSoftware::new(
            &super::flight_rig(&loaded.rig),
            &loaded.gains,
            sim.id,
            reference,
        )
        .map_err(|source| RunError::Flight { id: sim.id, source })?;
        crew.push((sim.id, fsw, None));
    }
    Ok(Setup {
        world,
        crew,
        judge: ReferenceJudge::new(loaded),
    })
}

/// Judges each simulator against its reference trajectory.
pub(crate) struct ReferenceJudge {
    slots: Vec<Slot>,
    settle_s: f64,
    tol_pos_m: f64,
    tol_heading_rad: f64,
}

struct Slot {
    reference: ReferenceTrajectory,
    final_target: (f64, f64, f64),
    tracking: Tracking,
    settle: SettleTracker,
}

impl ReferenceJudge {
    /// A judge of every simulator of the scenario, in scenario order, against its reference.
    pub(crate) fn new(loaded: &LoadedScenario) -> Self {
        let scenario = &loaded.scenario;
        let slots = scenario
            .simulators
            .iter()
            .map(|sim| {
                // A drive has no end: judged against where it started.
                let target = sim.reference.final_pose().unwrap_or(sim.initial);
                Slot {
                    reference: ReferenceTrajectory::from_config(&sim.reference, &sim.initial),
                    final_target: (target.x_m, target.y_m, target.heading_deg.to_radians()),
                    tracking: Tracking::default(),
                    settle: SettleTracker::default(),
                }
            })
            .collect();
        ReferenceJudge {
            slots,
            settle_s: scenario.settle_s,
            tol_pos_m: scenario.tolerances.position_m,
            tol_heading_rad: scenario.tolerances.heading_deg.to_radians(),
        }
    }
}

impl Judge for ReferenceJudge {
    fn cycle(
        &mut self,
        slot: usize,
        t_s: f64,
        _flown: Option<&FlownCycle>,
        truth: &BodyTruth,
        _line: Option<&TetherReadout>,
    ) -> (f64, f64) {
        let Some(s) = self.slots.get_mut(slot) else {
            return (0.0, 0.0);
        };
        let r = s.reference.sample(t_s);
        let pos_err = (truth.x_m - r.x_m).hypot(truth.y_m - r.y_m);
        let heading_err = wrap_angle(truth.heading_rad - r.heading_rad);
        if t_s >= self.settle_s {
            s.tracking.pos_err.add(pos_err);
            s.tracking.heading_err.add(heading_err);
        }
        let (tx, ty, th) = s.final_target;
        let inside = (truth.x_m - tx).hypot(truth.y_m - ty) <= self.tol_pos_m
            && wrap_angle(truth.heading_rad - th).abs() <= self.tol_heading_rad;
        s.settle.update(t_s, inside);
        (pos_err, heading_err)
    }

    fn tracking(&self, slot: usize) -> Tracking {
        self.slots
            .get(slot)
            .map(|s| Tracking {
                target_reached_s: s.settle.since(),
                ..s.tracking.clone()
            })
            .unwrap_or_default()
    }
}
