//! Simulated backends of the hardware seams, for lockstep runs.
//!
//! [`Lockstep`] owns one [`SimWorld`] shared by every device handle it gives out: the clock
//! advances the world to each deadline, the valves feed the plant, the gyro and the position
//! feed read its sensor models, the reel drives its tether's reel twin. Everything runs on
//! one thread, so the sharing is an `Rc<RefCell<_>>`. Every borrow is tried, never forced: a
//! handle that finds the world busy reports an error (or, for the clock, logs it), and
//! [`Lockstep::world`] returns [`WorldBusy`], so no access can panic.

use crate::world::SimWorld;
use rig_api::{
    CycleClock, FeedError, Gyro, GyroSample, PoseFix, PositionFeed, Reel, ReelError, ReelSetpoint,
    ReelState, SensorError, Timestamp, ValveBank, ValveCommand, ValveError, Wake,
};
use std::cell::{Ref, RefCell, RefMut};
use std::rc::Rc;

type Shared = Rc<RefCell<SimWorld>>;

/// The world was already borrowed by another access in progress (a device call inside a
/// [`Lockstep::world_mut`] guard, for instance).
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[error("the simulated world is in use by another access")]
pub struct WorldBusy;

/// One simulated rig in lockstep: hands out the seam backends that share its world.
#[derive(Debug, Clone)]
pub struct Lockstep {
    world: Shared,
}

impl Lockstep {
    /// Wrap a world.
    pub fn new(world: SimWorld) -> Self {
        Lockstep {
            world: Rc::new(RefCell::new(world)),
        }
    }

    /// The cycle clock: sleeping advances the world.
    pub fn clock(&self) -> SimClock {
        SimClock {
            world: Rc::clone(&self.world),
        }
    }

    /// A simulator's valve bank.
    pub fn valves(&self, simulator: u8) -> SimValves {
        SimValves {
            world: Rc::clone(&self.world),
            simulator,
        }
    }

    /// A simulator's gyro.
    pub fn gyro(&self, simulator: u8) -> SimGyro {
        SimGyro {
            world: Rc::clone(&self.world),
            simulator,
        }
    }

    /// A simulator's position feed.
    pub fn feed(&self, simulator: u8) -> SimFeed {
        SimFeed {
            world: Rc::clone(&self.world),
            simulator,
        }
    }

    /// A simulator's reel seam: the reel twin of tether `tether` (the one this simulator
    /// reels out), or no reel at all for a simulator flying alone.
    pub fn reel(&self, tether: Option<usize>) -> SimReel {
        SimReel {
            world: Rc::clone(&self.world),
            tether,
        }
    }

    /// Read the world; [`WorldBusy`] while a [`Lockstep::world_mut`] guard is held.
    pub fn world(&self) -> Result<Ref<'_, SimWorld>, WorldBusy> {
        self.world.try_borrow().map_err(|_| WorldBusy)
    }

    /// Change the world (inject a disturbance, read sensors directly); [`WorldBusy`] while any
    /// other guard is held.
    pub fn world_mut(&self) -> Result<RefMut<'_, SimWorld>, WorldBusy> {
        self.world.try_borrow_mut().map_err(|_| WorldBusy)
    }
}

/// The lockstep cycle clock: `sleep_until` integrates the world to the deadline and returns
/// at once, so the loop never overruns unless it asks for a deadline already past.
#[derive(Debug)]
pub struct SimClock {
    world: Shared,
}

impl CycleClock for SimClock {
    fn now(&self) -> Timestamp {
        match self.world.try_borrow() {
            Ok(w) => w.now(),
            Err(_) => {
                tracing::error!("simulated clock read while the world is being changed");
                Timestamp::ZERO
            }
        }
    }

    fn sleep_until(&mut self, deadline: Timestamp) -> Wake {
        match self.world.try_borrow_mut() {
            Ok(mut w) => {
                let overrun = deadline < w.now();
                w.advance_to(deadline);
                Wake {
                    at: w.now(),
                    overrun,
                }
            }
            Err(_) => {
                tracing::error!("simulated clock could not advance: the world is borrowed");
                Wake {
                    at: deadline,
                    overrun: true,
                }
            }
        }
    }
}

/// A simulator's valve bank in the plant. The plant closes each pulse at start + on-time by
/// itself, and the deadman closes everything when schedules stop; dropping the bank closes
/// every valve too.
#[derive(Debug)]
pub struct SimValves {
    world: Shared,
    simulator: u8,
}

impl ValveBank for SimValves {
    fn apply(&mut self, command: &ValveCommand) -> Result<(), ValveError> {
        let mut w = self
            .world
            .try_borrow_mut()
            .map_err(|_| ValveError::Write("simulated world is borrowed".into()))?;
        w.plant_mut().apply_valves(self.simulator, command)
    }

    fn close_all(&mut self, reason: &str) -> Result<(), ValveError> {
        let mut w = self
            .world
            .try_borrow_mut()
            .map_err(|_| ValveError::Write("simulated world is borrowed".into()))?;
        w.plant_mut().close_valves(self.simulator, reason);
        Ok(())
    }
}

impl Drop for SimValves {
    fn drop(&mut self) {
        match self.world.try_borrow_mut() {
            Ok(mut w) => w
                .plant_mut()
                .close_valves(self.simulator, "valve bank dropped"),
            Err(_) => tracing::error!(
                simulator = self.simulator,
                "valve bank dropped while the world was borrowed; the deadman will close it"
            ),
        }
    }
}

/// A simulator's gyro: the newest model sample since the last call.
#[derive(Debug)]
pub struct SimGyro {
    world: Shared,
    simulator: u8,
}

impl Gyro for SimGyro {
    fn latest(&mut self) -> Result<Option<GyroSample>, SensorError> {
        let mut w = self
            .world
            .try_borrow_mut()
            .map_err(|_| SensorError::LinkDown("simulated world is borrowed".into()))?;
        Ok(w.plant_mut().take_gyro(self.simulator))
    }
}

/// A simulator's position feed: camera fixes that have arrived, oldest first.
#[derive(Debug)]
pub struct SimFeed {
    world: Shared,
    simulator: u8,
}

impl PositionFeed for SimFeed {
    fn next_fix(&mut self) -> Result<Option<PoseFix>, FeedError> {
        let mut w = self
            .world
            .try_borrow_mut()
            .map_err(|_| FeedError::LinkDown("simulated world is borrowed".into()))?;
        Ok(w.plant_mut().take_fix(self.simulator))
    }
}

/// A simulator's reel seam in the formation: its tether's reel twin and tension loop, stepped
/// with the plant. A simulator with no tether has no reel: commands are accepted and nothing
/// is measured, as with no reel fitted.
#[derive(Debug)]
pub struct SimReel {
    world: Shared,
    tether: Option<usize>,
}

impl Reel for SimReel {
    fn command(&mut self, setpoint: &ReelSetpoint) -> Result<(), ReelError> {
        let Some(tether) = self.tether else {
            return Ok(());
        };
        let mut w = self
            .world
            .try_borrow_mut()
            .map_err(|_| ReelError::LinkDown("simulated world is borrowed".into()))?;
        match w.formation_mut() {
            Some(f) => f.command_reel(tether, setpoint),
            None => Err(ReelError::Controller(format!(
                "no tethers in the simulated rig for tether {tether}"
            ))),
        }
    }

    fn state(&mut self) -> Result<Option<ReelState>, ReelError> {
        let Some(tether) = self.tether else {
            return Ok(None);
        };
        let mut w = self
            .world
            .try_borrow_mut()
            .map_err(|_| ReelError::LinkDown("simulated world is borrowed".into()))?;
        match w.formation_mut() {
            Some(f) => f.take_reel_state(tether),
            None => Ok(None),
        }
    }
}
