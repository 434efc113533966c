//! Simulated backends of the hardware seams, for lockstep runs.
//!
//! [`Lockstep`] owns one [`SimWorld`] shared by every device handle it gives out: the clock
//! advances the world to each deadline, the valves feed the plant, the gyro and the position
//! feed read its sensor models. Everything runs on one thread, so the sharing is an
//! `Rc<RefCell<_>>`; no borrow is held across calls, and a handle that finds the world busy
//! reports an error (or, for the clock, logs it) instead of panicking.

use crate::plant::SimWorld;
use rig_api::{
    CycleClock, FeedError, Gyro, GyroSample, PoseFix, PositionFeed, SensorError, Timestamp,
    ValveBank, ValveCommand, ValveError, Wake,
};
use std::cell::{Ref, RefCell, RefMut};
use std::rc::Rc;

type Shared = Rc<RefCell<SimWorld>>;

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

    /// Read the world. Panics if a device call is borrowing it mutably at the same time,
    /// which single-threaded lockstep code cannot do between calls.
    pub fn world(&self) -> Ref<'_, SimWorld> {
        self.world.borrow()
    }

    /// Change the world (inject a disturbance, read sensors directly). Same borrowing rule as
    /// [`Lockstep::world`].
    pub fn world_mut(&self) -> RefMut<'_, SimWorld> {
        self.world.borrow_mut()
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
        w.apply_valves(self.simulator, command)
    }

    fn close_all(&mut self, reason: &str) -> Result<(), ValveError> {
        let mut w = self
            .world
            .try_borrow_mut()
            .map_err(|_| ValveError::Write("simulated world is borrowed".into()))?;
        w.close_valves(self.simulator, reason);
        Ok(())
    }
}

impl Drop for SimValves {
    fn drop(&mut self) {
        match self.world.try_borrow_mut() {
            Ok(mut w) => w.close_valves(self.simulator, "valve bank dropped"),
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
        Ok(w.take_gyro(self.simulator))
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
        Ok(w.take_fix(self.simulator))
    }
}
