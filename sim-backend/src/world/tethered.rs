//! The formation's tethers and reels, pulling on the plant's bodies: each plant step the
//! reels run to the end of the step against the line's outer tension, the tethers follow the
//! reels' lengths, and the tethers' pull acts on the bodies over the step.

use crate::plant::{ExternalLoads, ExternalWrench, LoadsFailed};
use crate::reel::slave::{ServedTwin, SlaveError, SlaveStats, TwinClock};
use crate::reel::{LockstepReel, OuterLoad, ReelTwin, TwinTruth};
use crate::tether::{BodyKinematics, BodyLoad, ReelEnd, TetherError, TetherReadout, TetherSet};
use reel_driver::controller::ControllerCounters;
use rig_api::{Reel, ReelError, ReelMode, ReelSetpoint, ReelState};
use std::path::Path;
use std::sync::{Arc, Mutex, MutexGuard};
use testbed_config::reel::{ReelGains, ReelRig};
use testbed_config::tether::TetherModel;

/// The reel end of a tether as its reel twin sees it: the tether's newest reel-end read-out
/// and its plant time, carried on to first order with the twin's own length and rate and the
/// bodies' motion between two tether steps. The formation updates it after every sub-step.
#[derive(Debug)]
pub struct TetherEnd {
    latest: ReelEnd,
    at_s: f64,
}

impl OuterLoad for TetherEnd {
    fn tension_n(&mut self, time_s: f64, length_m: f64, rate_m_s: f64) -> f64 {
        self.latest
            .outer_tension_after(time_s - self.at_s, length_m, rate_m_s)
    }
}

/// Where each reel's tension loop runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReelHosting {
    /// In process, stepped with the plant (lockstep): the twin and the real tension-loop step.
    InProcess,
    /// On the simulator's own program: the twin is served as a Modbus RTU slave on a
    /// pseudo-terminal (real-time HIL), its clock the plant's; the serving thread runs at
    /// `rt_priority` (SCHED_FIFO, 0 for the normal scheduler).
    Served {
        /// The serving threads' priority.
        rt_priority: u8,
    },
}

/// One reel end: the twin with its loop in process, or the twin served to a program.
#[derive(Debug)]
enum FormationReel {
    InProcess(Box<LockstepReel<TetherEnd>>),
    Served {
        slave: ServedTwin<TetherEnd>,
        twin: Arc<Mutex<ReelTwin<TetherEnd>>>,
    },
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl FormationReel {
    fn advance_to(&mut self, time_s: f64) {
        match self {
            FormationReel::InProcess(r) => r.advance_to(time_s),
            FormationReel::Served { twin, .. } => lock(twin).advance_to(time_s),
        }
    }

    fn truth(&self) -> TwinTruth {
        match self {
            FormationReel::InProcess(r) => r.truth(),
            FormationReel::Served { twin, .. } => lock(twin).truth(),
        }
    }

    fn set_load(&mut self, end: TetherEnd) {
        match self {
            FormationReel::InProcess(r) => *r.twin_mut().load_mut() = end,
            FormationReel::Served { twin, .. } => *lock(twin).load_mut() = end,
        }
    }

    fn outer_tension_n(&mut self) -> f64 {
        match self {
            FormationReel::InProcess(r) => r.twin_mut().load_mut().latest.outer_tension_n,
            FormationReel::Served { twin, .. } => lock(twin).load_mut().latest.outer_tension_n,
        }
    }
}

/// The three tethers with a reel twin and its tension loop at each reel end.
#[derive(Debug)]
pub struct TetheredFormation {
    /// Simulator ids by tether slot: tether j runs from slots[j] to slots[(j + 1) % 3].
    slots: [u8; 3],
    tethers: TetherSet,
    reels: [FormationReel; 3],
    /// Why the lines stopped, once they have.
    failure: Option<TetherError>,
    slack: [bool; 3],
    slack_events: [u32; 3],
    /// Smallest true tension at either end of each tether, N, at the end of every plant
    /// step so far (infinite before the first).
    min_tension_n: [f64; 3],
    /// Longest joint step of the reels and the lines, s (the reel twin's step).
    substep_s: f64,
}

/// The three lines laid out straight, and the joint sub-step of the reels and lines, s.
fn lines(
    model: &TetherModel,
    bodies: &[BodyKinematics; 3],
    lengths_m: [f64; 3],
) -> Result<(TetherSet, f64), TetherError> {
    let substep_ms = model.integration_step_ms;
    if !(substep_ms.is_finite() && substep_ms > 0.0) {
        return Err(TetherError::Invalid {
            key: "tether.integration_step_ms",
            reason: format!("must be a positive step, got {substep_ms}"),
        });
    }
    Ok((TetherSet::new(model, bodies, lengths_m)?, substep_ms * 1e-3))
}

/// A reel twin at each line's reel end, at rest with the line's length laid out.
fn reel_twins(
    tethers: &TetherSet,
    reel_rig: &ReelRig,
    reel_gains: &ReelGains,
    lengths_m: [f64; 3],
    seed: u64,
) -> [ReelTwin<TetherEnd>; 3] {
    std::array::from_fn(|j| {
        let load = TetherEnd {
            latest: tethers.reel_end(j).unwrap_or_default(),
            at_s: 0.0,
        };
        // Each reel's gauge noise has its own stream, apart from every plant stream.
        ReelTwin::new(
            reel_rig,
            lengths_m[j],
            reel_gains.inner.setpoint_n,
            load,
            seed ^ (0x7e7e_0000 + j as u64),
        )
    })
}

/// Why served reels could not be tied on.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ServedFormationError {
    /// The tether model refused the lines.
    #[error(transparent)]
    Tether(#[from] TetherError),
    /// A reel's Modbus slave could not start.
    #[error("serving a reel: {0}")]
    Slave(#[from] SlaveError),
}

/// One body's wrench from the tethers for the coming step: force (N, floor frame), torque
/// (N m), by tether slot.
type SlotWrench = ([f64; 2], f64);

impl TetheredFormation {
    /// Tie the three lines on: tether j runs from the reel of `slots[j]` to the tie point on
    /// `slots[(j + 1) % 3]` with `lengths_m[j]` deployed, straight and moving with `bodies`
    /// (by slot), and a reel twin with its tension loop at each reel end (stopped, brake on,
    /// until commanded).
    pub fn new(
        model: &TetherModel,
        reel_rig: &ReelRig,
        reel_gains: &ReelGains,
        slots: [u8; 3],
        bodies: &[BodyKinematics; 3],
        lengths_m: [f64; 3],
        seed: u64,
    ) -> Result<Self, TetherError> {
        let (tethers, substep_s) = lines(model, bodies, lengths_m)?;
        let twins = reel_twins(&tethers, reel_rig, reel_gains, lengths_m, seed);
        let reels = twins.map(|twin| {
            let mut reel = LockstepReel::new(twin, reel_rig, reel_gains);
            // Braked until the flight software commands it: the laid-out line keeps its
            // length instead of running free off an unpowered spool.
            let braked = ReelSetpoint {
                mode: ReelMode::Brake,
                tension_n: reel_rig.limits.tension_min_n,
                speed_m_s: 0.0,
            };
            if reel.command(&braked).is_err() {
                tracing::error!("reel refused the brake");
            }
            FormationReel::InProcess(Box::new(reel))
        });
        Ok(Self::tied(slots, tethers, reels, substep_s))
    }

    /// As [`TetheredFormation::new`], with each reel twin served as Modbus RTU slave
    /// `slave_id` on a pseudo-terminal of its own for the simulator's program to run the
    /// tension loop over ([`ReelHosting::Served`]). The twins power up as the controller does,
    /// brake on and motors off, until the program writes its outputs.
    #[allow(clippy::too_many_arguments)]
    pub fn served(
        model: &TetherModel,
        reel_rig: &ReelRig,
        reel_gains: &ReelGains,
        slots: [u8; 3],
        bodies: &[BodyKinematics; 3],
        lengths_m: [f64; 3],
        seed: u64,
        rt_priority: u8,
    ) -> Result<Self, ServedFormationError> {
        let (tethers, substep_s) = lines(model, bodies, lengths_m)?;
        let [a, b, c] = reel_twins(&tethers, reel_rig, reel_gains, lengths_m, seed).map(|twin| {
            ServedTwin::start_with_clock(
                twin,
                reel_rig.link.slave_id,
                rt_priority,
                TwinClock::Owner,
            )
            .map(|slave| {
                let twin = slave.shared();
                FormationReel::Served { slave, twin }
            })
        });
        Ok(Self::tied(slots, tethers, [a?, b?, c?], substep_s))
    }

    fn tied(slots: [u8; 3], tethers: TetherSet, reels: [FormationReel; 3], substep_s: f64) -> Self {
        TetheredFormation {
            slots,
            tethers,
            reels,
            failure: None,
            slack: [false; 3],
            slack_events: [0; 3],
            min_tension_n: [f64::INFINITY; 3],
            substep_s,
        }
    }

    /// The pseudo-terminal tether j's served reel answers on (None for a reel in process).
    pub fn reel_port(&self, tether: usize) -> Option<&Path> {
        match self.reels.get(tether)? {
            FormationReel::Served { slave, .. } => Some(slave.port_path()),
            FormationReel::InProcess(_) => None,
        }
    }

    /// Hang up tether j's served reel's pty (a fault; [`ServedTwin::hang_up`]). False for a
    /// reel in process or no such tether.
    pub fn hang_up_reel(&mut self, tether: usize) -> bool {
        match self.reels.get_mut(tether) {
            Some(FormationReel::Served { slave, .. }) => {
                slave.hang_up();
                true
            }
            _ => false,
        }
    }

    /// Corrupt every reply of tether j's served reel from now on, or stop (a fault;
    /// [`ServedTwin::set_garble`]). False for a reel in process or no such tether.
    pub fn garble_reel(&mut self, tether: usize, on: bool) -> bool {
        match self.reels.get(tether) {
            Some(FormationReel::Served { slave, .. }) => {
                slave.set_garble(on);
                true
            }
            _ => false,
        }
    }

    /// Make tether j's served reel report its drive-supply fault bit, or stop (a fault).
    /// False for a reel in process or no such tether.
    pub fn force_reel_fault(&mut self, tether: usize, on: bool) -> bool {
        match self.reels.get(tether) {
            Some(FormationReel::Served { twin, .. }) => {
                lock(twin).force_supply_fault(on);
                true
            }
            _ => false,
        }
    }

    /// Make tether j's served reel's outer gauges read `error_n` off (0: none; a fault).
    /// False for a reel in process or no such tether.
    pub fn offset_outer_gauges(&mut self, tether: usize, error_n: f64) -> bool {
        match self.reels.get(tether) {
            Some(FormationReel::Served { twin, .. }) => {
                lock(twin).set_outer_gauge_error(error_n);
                true
            }
            _ => false,
        }
    }

    /// What tether j's served reel has seen on its link (None for a reel in process).
    pub fn reel_link_stats(&self, tether: usize) -> Option<SlaveStats> {
        match self.reels.get(tether)? {
            FormationReel::Served { slave, .. } => Some(slave.stats()),
            FormationReel::InProcess(_) => None,
        }
    }

    /// The tethers and reels over one plant step of `dt_s` ending at `end_s`, from the bodies
    /// at its start. Returns the mean wrench on each body over the step, or the reason the
    /// integration stopped.
    ///
    /// The reels and the lines advance together in sub-steps no longer than the tether's
    /// integration step. Within one, each reel twin runs on its own finer step against the
    /// line's read-out carried on to first order in the drum's length and rate and in the
    /// bodies' motion along the line (`ReelEnd::outer_tension_after`); without the
    /// bodies' share a reel paying out saw its tension low by half a step's stretch and held
    /// the line 0.15 N high at 1 ms steps. Between sub-steps the bodies are carried on at
    /// their velocity and rate.
    fn step_lines(
        &mut self,
        end_s: f64,
        dt_s: f64,
        bodies: &[BodyKinematics; 3],
    ) -> Result<[SlotWrench; 3], TetherError> {
        let substeps = (dt_s / self.substep_s).ceil().max(1.0);
        let h = dt_s / substeps;
        let start_s = end_s - dt_s;
        let mut total = [([0.0; 2], 0.0); 3];
        for i in 0..substeps as u32 {
            let lead_s = f64::from(i) * h;
            let moved: [BodyKinematics; 3] = std::array::from_fn(|j| bodies[j].coasted(lead_s));
            let sub_end_s = start_s + lead_s + h;
            let mut rates = [0.0; 3];
            for (j, reel) in self.reels.iter_mut().enumerate() {
                reel.advance_to(sub_end_s);
                let deployed = self
                    .tethers
                    .tether(j)
                    .map_or(0.0, |t| t.deployed_length_m());
                // The line pays out exactly what the reel's drum did over the sub-step.
                rates[j] = (reel.truth().length_m - deployed) / h;
            }
            let loads: [BodyLoad; 3] = self.tethers.step(h, &moved, rates)?;
            for (sum, load) in total.iter_mut().zip(&loads) {
                let (force, torque) = load.wrench_over(h);
                sum.0[0] += force[0] / substeps;
                sum.0[1] += force[1] / substeps;
                sum.1 += torque / substeps;
            }
            for (j, reel) in self.reels.iter_mut().enumerate() {
                if let Some(r) = self.tethers.reel_end(j) {
                    reel.set_load(TetherEnd {
                        latest: r,
                        at_s: sub_end_s,
                    });
                }
            }
        }
        for (j, reel) in self.reels.iter_mut().enumerate() {
            if let Some(t) = self.tethers.tether(j) {
                let outer = reel.outer_tension_n();
                let far = t.far_tension_n();
                self.min_tension_n[j] = self.min_tension_n[j].min(outer).min(far);
                let slack = outer <= 0.0 || far <= 0.0;
                if slack && !self.slack[j] {
                    self.slack_events[j] += 1;
                    tracing::warn!(tether = j, t_s = end_s, "tether went slack");
                }
                self.slack[j] = slack;
            }
        }
        Ok(total)
    }

    /// The simulator ids by tether slot: tether j runs from `slots()[j]` to `slots()[(j + 1) % 3]`.
    pub fn slots(&self) -> [u8; 3] {
        self.slots
    }

    /// Hand tether j's reel a set-point.
    pub fn command_reel(
        &mut self,
        tether: usize,
        setpoint: &ReelSetpoint,
    ) -> Result<(), ReelError> {
        match self.reels.get_mut(tether) {
            Some(FormationReel::InProcess(reel)) => reel.command(setpoint),
            Some(FormationReel::Served { .. }) => Err(ReelError::Controller(format!(
                "tether {tether}'s reel is served: its program commands it over the link"
            ))),
            None => Err(ReelError::Controller(format!(
                "no reel on tether {tether}: the formation has tethers 0, 1 and 2"
            ))),
        }
    }

    /// Tether j's reel measurement since the last call, as the reel loop reported it.
    pub fn take_reel_state(&mut self, tether: usize) -> Result<Option<ReelState>, ReelError> {
        match self.reels.get_mut(tether) {
            Some(FormationReel::InProcess(reel)) => reel.state(),
            Some(FormationReel::Served { .. }) | None => Ok(None),
        }
    }

    /// Tether j's reel, its true state (tension, length, rate).
    pub fn reel_truth(&self, tether: usize) -> Option<TwinTruth> {
        self.reels.get(tether).map(FormationReel::truth)
    }

    /// Slack and over-tension events tether j's reel loop detected (None for a served reel:
    /// its loop runs on the simulator's program, which logs them).
    pub fn reel_counters(&self, tether: usize) -> Option<ControllerCounters> {
        match self.reels.get(tether)? {
            FormationReel::InProcess(reel) => Some(reel.counters()),
            FormationReel::Served { .. } => None,
        }
    }

    /// Tether j's newest read-out (tensions, deployed length, masses, slack elements).
    pub fn tether_readout(&self, tether: usize) -> Option<TetherReadout> {
        self.tethers.readout(tether)
    }

    /// Times tether j's end elements went from taut to slack.
    pub fn slack_events(&self, tether: usize) -> u32 {
        self.slack_events.get(tether).copied().unwrap_or(0)
    }

    /// The smallest true tension tether j had at either end (the reel's outer tension, the
    /// far end element's), N, over the plant steps so far; `None` before the first or for no
    /// such tether. Checked where slack is: at the end of every plant step.
    pub fn min_tension_n(&self, tether: usize) -> Option<f64> {
        self.min_tension_n
            .get(tether)
            .copied()
            .filter(|t| t.is_finite())
    }

    /// Energy in the three lines, J.
    pub fn energy_j(&self) -> f64 {
        self.tethers.energy_j()
    }

    /// Why the lines stopped, if their integration failed.
    pub fn failure(&self) -> Option<&TetherError> {
        self.failure.as_ref()
    }
}

impl ExternalLoads for TetheredFormation {
    fn step(
        &mut self,
        end_s: f64,
        dt_s: f64,
        bodies: &[(u8, BodyKinematics)],
        wrenches: &mut [ExternalWrench],
    ) -> Result<(), LoadsFailed> {
        const FAILED: LoadsFailed = LoadsFailed {
            what: "the tethers",
        };
        if self.failure.is_some() {
            return Err(FAILED);
        }
        let index_of = |id: u8| bodies.iter().position(|(b, _)| *b == id);
        let mut by_slot = [BodyKinematics::default(); 3];
        for (b, id) in by_slot.iter_mut().zip(self.slots) {
            if let Some(i) = index_of(id) {
                *b = bodies[i].1;
            }
        }
        match self.step_lines(end_s, dt_s, &by_slot) {
            Ok(per_slot) => {
                for ((force_n, torque_nm), id) in per_slot.into_iter().zip(self.slots) {
                    if let Some(w) = index_of(id).and_then(|i| wrenches.get_mut(i)) {
                        *w = ExternalWrench { force_n, torque_nm };
                    }
                }
                Ok(())
            }
            Err(e) => {
                tracing::error!(error = %e, t_s = end_s - dt_s, "tether integration stopped");
                self.failure = Some(e);
                Err(FAILED)
            }
        }
    }
}
