//! Lockstep flights for relay auto-tuning: the attitude relay through the flight software's
//! own cycle, and a heading step to judge the gains it proposes.

use super::single::{self, ReferenceJudge};
use super::{FlownCycle, Judge, RunError, Setup, Tracking, fly};
use crate::devices::Lockstep;
use crate::plant::BodyTruth;
use crate::tether::TetherReadout;
use firmware_host::experiment::AttitudeRelay;
use rig_api::PositionFeed;
use testbed_config::LoadedScenario;

/// The scenario's reference judge, recording the true heading of the first simulator every
/// cycle as well.
struct HeadingRecorder {
    inner: ReferenceJudge,
    headings: Vec<(f64, f64)>,
}

impl Judge for HeadingRecorder {
    fn cycle(
        &mut self,
        slot: usize,
        t_s: f64,
        flown: Option<&FlownCycle>,
        truth: &BodyTruth,
        line: Option<&TetherReadout>,
    ) -> (f64, f64) {
        if slot == 0 {
            self.headings.push((t_s, truth.heading_rad));
        }
        self.inner.cycle(slot, t_s, flown, truth, line)
    }

    fn tracking(&self, slot: usize) -> Tracking {
        self.inner.tracking(slot)
    }
}

/// What a single-simulator flight gave: the first simulator's true heading every cycle
/// (time s, rad, unwrapped), why it went safe (if it did), and its relay (if one flew).
#[derive(Debug)]
pub struct HeadingFlight {
    /// (time s, true heading rad, unwrapped), one per control cycle.
    pub headings: Vec<(f64, f64)>,
    /// The safe reason, `"Reason: description"`, if the simulator stopped.
    pub safe_mode: Option<String>,
    /// The relay experiment as it ended, if one was flown.
    pub relay: Option<AttitudeRelay>,
}

fn statistical(id: u8, lockstep: &Lockstep) -> Result<Box<dyn PositionFeed>, String> {
    Ok(Box::new(lockstep.feed(id)))
}

/// Fly a single-simulator scenario in lockstep, its first simulator carrying `relay` (if
/// given), and record its true heading.
pub fn fly_heading(
    loaded: &LoadedScenario,
    relay: Option<AttitudeRelay>,
) -> Result<HeadingFlight, RunError> {
    if loaded.scenario.deployment.is_some() || loaded.scenario.reel_bench.is_some() {
        return Err(RunError::Unsupported(
            "a heading flight needs a single-simulator scenario".to_string(),
        ));
    }
    let Setup {
        world,
        mut crew,
        judge,
    } = single::setup(loaded)?;
    if let (Some(relay), Some((_, fsw, _))) = (relay, crew.first_mut()) {
        *fsw.attitude_relay_mut() = Some(relay);
    }
    let setup = Setup {
        world,
        crew,
        judge: HeadingRecorder {
            inner: judge,
            headings: Vec::new(),
        },
    };
    let mut feeds = statistical;
    let mut flown = fly(loaded, setup, &mut feeds, None, &mut |_| {})?;
    let mut headings = std::mem::take(&mut flown.judge.headings);
    // Unwrap, so a step across +-pi reads as a step.
    for i in 1..headings.len() {
        let d = rig_api::planar::wrap_angle(headings[i].1 - headings[i - 1].1);
        headings[i].1 = headings[i - 1].1 + d;
    }
    let first = flown.flights.first_mut();
    Ok(HeadingFlight {
        headings,
        safe_mode: first.as_ref().and_then(|f| f.safe_reason.clone()),
        relay: first.and_then(|f| f.flight.flight_software_mut().attitude_relay_mut().take()),
    })
}
