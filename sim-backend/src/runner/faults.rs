//! Fault injection between the simulated devices and the flight software.
//!
//! Each wrapper passes its device through untouched until the scenario's fault time, then
//! fails the way the real one does: a dead position server sends nothing, or keeps resending
//! its last fix with that fix's old capture time; a dead gyro goes silent. The flight software
//! must notice from the data alone and end in its safe mode with the valves closed.

use super::RunError;
use crate::devices::SimClock;
use rig_api::{
    CycleClock, FeedError, Gyro, GyroSample, PoseFix, PositionFeed, SensorError, Timestamp,
};
use testbed_config::{Fault, FaultKind, FaultRunner, LoadedScenario};

/// Refuse, before anything runs, the faults only real time can inject (and any `for_s`):
/// one line per fault, naming its key.
pub(crate) fn check_lockstep(loaded: &LoadedScenario) -> Result<(), RunError> {
    let problems = loaded.scenario.faults_unsupported_in(FaultRunner::Lockstep);
    if problems.is_empty() {
        return Ok(());
    }
    Err(RunError::Unsupported(format!(
        "scenario `{}`: {}",
        loaded.scenario.name,
        problems.join("; ")
    )))
}

/// When each kind of fault starts for one simulator.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct FaultPlan {
    pub camera_loss: Option<Timestamp>,
    pub frozen_pose: Option<Timestamp>,
    pub gyro_loss: Option<Timestamp>,
    pub loop_stall: Option<Timestamp>,
}

impl FaultPlan {
    pub fn for_simulator(faults: &[Fault], id: u8) -> Self {
        let mut plan = FaultPlan::default();
        for f in faults.iter().filter(|f| f.simulator == id) {
            let at = Some(Timestamp::from_secs_f64(f.at_s));
            let slot = match f.kind {
                FaultKind::CameraLoss => &mut plan.camera_loss,
                FaultKind::FrozenPose => &mut plan.frozen_pose,
                FaultKind::GyroLoss => &mut plan.gyro_loss,
                FaultKind::LoopStall => &mut plan.loop_stall,
                // Refused by `check_lockstep` before the run.
                _ => continue,
            };
            // The earliest fault of a kind wins.
            *slot = match *slot {
                Some(t) => at.map(|a| a.min(t)),
                None => at,
            };
        }
        plan
    }
}

fn started(at: Option<Timestamp>, clock: &SimClock) -> bool {
    at.is_some_and(|t| clock.now() >= t)
}

/// The position feed, with camera loss and a frozen pose.
pub(crate) struct FaultyFeed<P> {
    inner: P,
    clock: SimClock,
    plan: FaultPlan,
    last: Option<PoseFix>,
    resent_at: Option<Timestamp>,
}

impl<P> FaultyFeed<P> {
    pub fn new(inner: P, clock: SimClock, plan: FaultPlan) -> Self {
        FaultyFeed {
            inner,
            clock,
            plan,
            last: None,
            resent_at: None,
        }
    }
}

impl<P: PositionFeed> PositionFeed for FaultyFeed<P> {
    fn next_fix(&mut self) -> Result<Option<PoseFix>, FeedError> {
        let fix = self.inner.next_fix()?;
        if started(self.plan.camera_loss, &self.clock) {
            return Ok(None);
        }
        if started(self.plan.frozen_pose, &self.clock) {
            // Once per call burst: the stuck server repeats its last message.
            let now = self.clock.now();
            if self.resent_at == Some(now) {
                return Ok(None);
            }
            self.resent_at = Some(now);
            return Ok(self.last);
        }
        if fix.is_some() {
            self.last = fix;
        }
        Ok(fix)
    }
}

/// The gyro, with gyro loss.
pub(crate) struct FaultyGyro<G> {
    inner: G,
    clock: SimClock,
    plan: FaultPlan,
}

impl<G> FaultyGyro<G> {
    pub fn new(inner: G, clock: SimClock, plan: FaultPlan) -> Self {
        FaultyGyro { inner, clock, plan }
    }
}

impl<G: Gyro> Gyro for FaultyGyro<G> {
    fn latest(&mut self) -> Result<Option<GyroSample>, SensorError> {
        let sample = self.inner.latest()?;
        if started(self.plan.gyro_loss, &self.clock) {
            return Ok(None);
        }
        Ok(sample)
    }
}
