//! The simulated world: the plant, and what is tied to it.
//!
//! [`SimWorld`] is the [`Plant`] (bodies, valves, sensors on one clock) plus, for a formation,
//! the [`TetheredFormation`]: three lumped-mass lines with a reel twin and its tension loop at
//! each reel end, pulling on the bodies through the plant's [`crate::plant::ExternalLoads`].
//! The plant knows nothing of tethers and the tether model knows only the kinematics of the
//! points it is tied to; this layer joins them.

mod tethered;

pub use tethered::{ReelHosting, ServedFormationError, TetherEnd, TetheredFormation};

use crate::plant::{Plant, PlantError};
use crate::tether::TetherError;
use rig_api::Timestamp;
use testbed_config::LoadedScenario;
use testbed_config::reel::{ReelGains, ReelRig};
use testbed_config::tether::TetherModel;

/// Why the formation's lines could not be tied on.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TieError {
    /// A simulator named by a slot is not in the scenario.
    #[error("deployment.simulator_ids: simulator {0} is not in the scenario")]
    UnknownSimulator(u8),
    /// The tether model refused the lines.
    #[error("tying the tethers on: {0}")]
    Tether(#[from] TetherError),
    /// A served reel could not start.
    #[error("tying the tethers on: {0}")]
    Served(#[from] ServedFormationError),
}

/// The plant and, once tied on, the formation's tethers and reels, on the plant's clock.
#[derive(Debug)]
pub struct SimWorld {
    plant: Plant,
    formation: Option<Box<TetheredFormation>>,
}

impl SimWorld {
    /// The free plant of a scenario, nothing tied on.
    pub fn new(loaded: &LoadedScenario) -> Result<Self, PlantError> {
        Ok(SimWorld::from_plant(Plant::new(loaded)?))
    }

    /// A world around an existing plant.
    pub fn from_plant(plant: Plant) -> Self {
        SimWorld {
            plant,
            formation: None,
        }
    }

    /// The plant: bodies, valves, sensors.
    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// The plant, to command valves, read sensors or push a body. Advancing time goes through
    /// [`SimWorld::advance_to`], so that whatever is tied on steps with it.
    pub fn plant_mut(&mut self) -> &mut Plant {
        &mut self.plant
    }

    /// The formation's tethers and reels, once tied on.
    pub fn formation(&self) -> Option<&TetheredFormation> {
        self.formation.as_deref()
    }

    /// The formation's tethers and reels, to command a reel.
    pub fn formation_mut(&mut self) -> Option<&mut TetheredFormation> {
        self.formation.as_deref_mut()
    }

    /// The simulated time now.
    pub fn now(&self) -> Timestamp {
        self.plant.now()
    }

    /// Integrate the plant, and the lines tied to it, up to `t`.
    pub fn advance_to(&mut self, t: Timestamp) {
        match self.formation.as_deref_mut() {
            Some(formation) => self.plant.advance_with(t, formation),
            None => self.plant.advance_to(t),
        }
    }

    /// Tie the formation's three tethers on (see [`TetheredFormation::new`]), from the
    /// bodies' present states. From now on every plant step steps the reels and the lines.
    /// `hosting` says whether the reels' tension loops run in process or on the simulators'
    /// programs over served Modbus links.
    #[allow(clippy::too_many_arguments)]
    pub fn attach_tethers(
        &mut self,
        model: &TetherModel,
        reel_rig: &ReelRig,
        reel_gains: &ReelGains,
        slots: [u8; 3],
        lengths_m: [f64; 3],
        seed: u64,
        hosting: ReelHosting,
    ) -> Result<(), TieError> {
        let mut bodies = [Default::default(); 3];
        for (b, id) in bodies.iter_mut().zip(slots) {
            *b = self
                .plant
                .truth(id)
                .ok_or(TieError::UnknownSimulator(id))?
                .kinematics();
        }
        let formation = match hosting {
            ReelHosting::InProcess => TetheredFormation::new(
                model, reel_rig, reel_gains, slots, &bodies, lengths_m, seed,
            )?,
            ReelHosting::Served { rt_priority } => TetheredFormation::served(
                model,
                reel_rig,
                reel_gains,
                slots,
                &bodies,
                lengths_m,
                seed,
                rt_priority,
            )?,
        };
        self.formation = Some(Box::new(formation));
        Ok(())
    }
}
