//! The reel seam's lockstep backend: the twin and the real tension-loop step, advanced by the
//! simulation clock, behind [`rig_api::Reel`]. The bench uses it in process; a lockstep
//! flight run can use it with the plant's tether as the [`OuterLoad`](crate::reel::OuterLoad).

use crate::reel::twin::{OuterLoad, ReelTwin, TwinTruth};
use reel_driver::controller::{ControllerCounters, ReelController, StepResult};
use rig_api::{Reel, ReelError, ReelMode, ReelSetpoint, ReelState, Timestamp};
use testbed_config::reel::{ReelGains, ReelRig};

/// The twin with its tension loop, stepped in lockstep.
#[derive(Debug)]
pub struct LockstepReel<L: OuterLoad = Box<dyn OuterLoad>> {
    twin: ReelTwin<L>,
    controller: ReelController,
    setpoint: ReelSetpoint,
    period_s: f64,
    steps: u64,
    latest: Option<ReelState>,
    last_step: Option<StepResult>,
}

impl<L: OuterLoad> LockstepReel<L> {
    /// Wrap `twin`; the loop starts in [`ReelMode::Stop`] until commanded.
    pub fn new(twin: ReelTwin<L>, rig: &ReelRig, gains: &ReelGains) -> Self {
        Self {
            twin,
            controller: ReelController::new(rig, gains),
            setpoint: ReelSetpoint {
                mode: ReelMode::Stop,
                tension_n: rig.limits.tension_min_n,
                speed_m_s: 0.0,
            },
            period_s: f64::from(rig.loop_period_ms) * 1e-3,
            steps: 0,
            latest: None,
            last_step: None,
        }
    }

    /// Run every loop period up to `time_s` (inputs read, step, outputs written, twin
    /// advanced), exactly as the driver does over the wire.
    pub fn advance_to(&mut self, time_s: f64) {
        loop {
            let t = self.steps as f64 * self.period_s;
            if t > time_s + 1e-12 {
                break;
            }
            self.twin.advance_to(t);
            self.twin.heard_master();
            let inputs = self.twin.read_inputs();
            let step = self.controller.step(&inputs, &self.setpoint, self.period_s);
            if let Err(e) = self.twin.write_holding(0, &step.outputs.encode()) {
                tracing::error!(error = %e, "reel twin refused the loop's outputs");
            }
            let m = step.measurements;
            self.latest = Some(ReelState {
                time: Timestamp::from_secs_f64(t),
                outer_tension_n: m.outer_tension_n,
                inner_tension_n: m.inner_tension_n,
                length_m: m.length_m,
                rate_m_s: m.rate_m_s,
                faults: m.faults,
            });
            self.last_step = Some(step);
            self.steps += 1;
        }
        self.twin.advance_to(time_s);
    }

    /// The twin (truth, recording).
    pub fn twin_mut(&mut self) -> &mut ReelTwin<L> {
        &mut self.twin
    }

    /// The true state now.
    pub fn truth(&self) -> TwinTruth {
        self.twin.truth()
    }

    /// The tension loop (a relay experiment is started on it, for auto-tuning).
    pub fn controller_mut(&mut self) -> &mut ReelController {
        &mut self.controller
    }

    /// Slack and over-tension events so far.
    pub fn counters(&self) -> ControllerCounters {
        self.controller.counters()
    }

    /// The newest loop step.
    pub fn last_step(&self) -> Option<StepResult> {
        self.last_step
    }
}

impl<L: OuterLoad> Reel for LockstepReel<L> {
    fn command(&mut self, setpoint: &ReelSetpoint) -> Result<(), ReelError> {
        self.setpoint = *setpoint;
        Ok(())
    }

    fn state(&mut self) -> Result<Option<ReelState>, ReelError> {
        Ok(self.latest.take())
    }
}
