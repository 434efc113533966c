//! The formation's tethers and reels coupled into the plant: each plant step the reels run to
//! the end of the step against the line's outer tension, the tethers follow the reels'
//! lengths, and the tethers' pull acts on the bodies over the step.

use crate::reel::{LockstepReel, OuterLoad, ReelTwin};
use crate::tether::{BodyKinematics, BodyLoad, ReelEnd, TetherError, TetherReadout, TetherSet};
use reel_driver::controller::ControllerCounters;
use rig_api::{Reel, ReelMode, ReelSetpoint, ReelState};
use std::sync::{Arc, Mutex};
use testbed_config::reel::{ReelGains, ReelRig};
use testbed_config::tether::TetherModel;

/// The newest reel end of one tether and its plant time (s), shared with its reel twin's
/// outer load.
type SharedReadout = Arc<Mutex<(ReelEnd, f64)>>;

/// The reel end of a tether as the reel twin sees it: the tether's newest outer tension,
/// carried on to first order with the twin's own length and rate and the bodies' motion
/// between two tether steps.
#[derive(Debug)]
struct TetherEnd {
    readout: SharedReadout,
}

impl OuterLoad for TetherEnd {
    fn tension_n(&mut self, time_s: f64, length_m: f64, rate_m_s: f64) -> f64 {
        // Only the plant thread touches the lock, so it is never contended.
        match self.readout.lock() {
            Ok(r) => r.0.outer_tension_after(time_s - r.1, length_m, rate_m_s),
            Err(_) => 0.0,
        }
    }
}

/// Tethers, reels and their bookkeeping.
#[derive(Debug)]
pub(crate) struct TetherCoupling {
    /// Simulator ids by tether slot: tether j runs from slots[j] to slots[(j + 1) % 3].
    pub(crate) slots: [u8; 3],
    tethers: TetherSet,
    reels: [LockstepReel; 3],
    readouts: [SharedReadout; 3],
    /// When the next tether step is due, ns.
    pub(crate) next_step_ns: u64,
    /// Why the coupling stopped, once it has.
    pub(crate) failure: Option<String>,
    slack: [bool; 3],
    slack_events: [u32; 3],
    /// Longest joint step of the reels and the lines, s (the reel twin's step).
    substep_s: f64,
}

/// One body's wrench from the tethers for the coming step.
pub(crate) type SlotWrench = (u8, [f64; 2], f64);

impl TetherCoupling {
    pub(crate) fn new(
        model: &TetherModel,
        reel_rig: &ReelRig,
        reel_gains: &ReelGains,
        slots: [u8; 3],
        bodies: &[BodyKinematics; 3],
        lengths_m: [f64; 3],
        seed: u64,
    ) -> Result<Self, TetherError> {
        let substep_ms = model.integration_step_ms;
        if !(substep_ms.is_finite() && substep_ms > 0.0) {
            return Err(TetherError::Invalid {
                key: "tether.integration_step_ms",
                reason: format!("must be a positive step, got {substep_ms}"),
            });
        }
        let tethers = TetherSet::new(model, bodies, lengths_m)?;
        let readouts: [SharedReadout; 3] = std::array::from_fn(|j| {
            Arc::new(Mutex::new((tethers.reel_end(j).unwrap_or_default(), 0.0)))
        });
        let reels = std::array::from_fn(|j| {
            let load = Box::new(TetherEnd {
                readout: Arc::clone(&readouts[j]),
            });
            // Each reel's gauge noise has its own stream, apart from every plant stream.
            let twin = ReelTwin::new(
                reel_rig,
                lengths_m[j],
                reel_gains.inner.setpoint_n,
                load,
                seed ^ (0x7e7e_0000 + j as u64),
            );
            let mut reel = LockstepReel::new(twin, reel_rig, reel_gains);
            // Braked until the flight software commands it: the laid-out line keeps its
            // length instead of running free off an unpowered spool.
            let braked = ReelSetpoint {
                mode: ReelMode::Brake,
                tension_n: reel_rig.limits.tension_min_n,
                speed_m_s: 0.0,
            };
            if reel.command(&braked).is_err() {
                tracing::error!(tether = j, "reel refused the brake");
            }
            reel
        });
        Ok(TetherCoupling {
            slots,
            tethers,
            reels,
            readouts,
            next_step_ns: 0,
            failure: None,
            slack: [false; 3],
            slack_events: [0; 3],
            substep_s: substep_ms * 1e-3,
        })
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
    pub(crate) fn step(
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
            let moved: [BodyKinematics; 3] = std::array::from_fn(|j| {
                let b = bodies[j];
                BodyKinematics {
                    position_m: [
                        b.position_m[0] + b.velocity_m_s[0] * lead_s,
                        b.position_m[1] + b.velocity_m_s[1] * lead_s,
                    ],
                    heading_rad: b.heading_rad + b.rate_rad_s * lead_s,
                    ..b
                }
            });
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
            for j in 0..3 {
                if let Some(r) = self.tethers.reel_end(j) {
                    if let Ok(mut shared) = self.readouts[j].lock() {
                        *shared = (r, sub_end_s);
                    }
                }
            }
        }
        for j in 0..3 {
            if let Some(t) = self.tethers.tether(j) {
                let outer = self.readouts[j].lock().map_or(0.0, |r| r.0.outer_tension_n);
                let slack = outer <= 0.0 || t.far_tension_n() <= 0.0;
                if slack && !self.slack[j] {
                    self.slack_events[j] += 1;
                    tracing::warn!(tether = j, t_s = end_s, "tether went slack");
                }
                self.slack[j] = slack;
            }
        }
        Ok(std::array::from_fn(|j| {
            let (force, torque) = total[j];
            (self.slots[j], force, torque)
        }))
    }

    pub(crate) fn reel_mut(&mut self, j: usize) -> Option<&mut LockstepReel> {
        self.reels.get_mut(j)
    }

    pub(crate) fn reel(&self, j: usize) -> Option<&LockstepReel> {
        self.reels.get(j)
    }

    pub(crate) fn readout(&self, j: usize) -> Option<TetherReadout> {
        self.tethers.readout(j)
    }

    pub(crate) fn slack_events(&self, j: usize) -> u32 {
        self.slack_events.get(j).copied().unwrap_or(0)
    }

    pub(crate) fn energy_j(&self) -> f64 {
        self.tethers.energy_j()
    }
}

/// The plant's handle on one reel: commands and measurements as the flight software's
/// reel seam sees them.
pub(crate) fn command_reel(
    coupling: &mut TetherCoupling,
    j: usize,
    setpoint: &ReelSetpoint,
) -> bool {
    match coupling.reel_mut(j) {
        Some(reel) => reel.command(setpoint).is_ok(),
        None => false,
    }
}

/// The reel's newest measurement since the last call.
pub(crate) fn reel_state(coupling: &mut TetherCoupling, j: usize) -> Option<ReelState> {
    coupling.reel_mut(j)?.state().ok().flatten()
}

/// Slack and over-tension events the reel's own loop detected.
pub(crate) fn reel_counters(coupling: &TetherCoupling, j: usize) -> Option<ControllerCounters> {
    coupling.reel(j).map(LockstepReel::counters)
}
