//! `summary.json`: the figures a run is judged by.
//!
//! Acceptance checks and later tools read this file, so field names are a contract: add
//! fields freely, rename none. Errors are measured against the scenario's reference from the
//! scenario's `settle_s` on.

use serde::Serialize;

/// The whole run.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    /// Scenario name.
    pub scenario: String,
    /// Seed of every random process.
    pub seed: u64,
    /// Simulated time, s.
    pub sim_time_s: f64,
    /// Host time spent in the simulation loop only, s (the one field that differs between
    /// repeated runs).
    pub wall_time_s: f64,
    /// `sim_time_s / wall_time_s`.
    pub speedup: f64,
    /// Control cycles run (per simulator).
    pub cycles: u64,
    /// Cycles whose deadline had passed when the loop slept (always 0 in lockstep).
    pub overruns: u64,
    /// One entry per simulator.
    pub simulators: Vec<SimulatorSummary>,
    /// Formation deployments only: the figures of the flown deployment.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub formation: Option<super::formation::FormationFigures>,
    /// Formation deployments only: the same figures for the other deployment kind, flown on
    /// the same floor for the Deployment I versus II comparison.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub formation_comparison: Option<super::formation::FormationFigures>,
}

/// One simulator's figures.
#[derive(Clone, Debug, Serialize)]
pub struct SimulatorSummary {
    /// Simulator id.
    pub id: u8,
    /// RMS position error after settling, m.
    pub pos_err_rms_m: f64,
    /// Largest position error after settling, m.
    pub pos_err_max_m: f64,
    /// RMS heading error after settling, rad.
    pub heading_err_rms_rad: f64,
    /// Largest heading error after settling, rad.
    pub heading_err_max_rad: f64,
    /// Position error at the end, m.
    pub final_pos_err_m: f64,
    /// Heading error at the end, rad.
    pub final_heading_err_rad: f64,
    /// Valve open time summed over the eight valves, s.
    pub valve_open_s: f64,
    /// Impulse the thrusters delivered, N s.
    #[serde(rename = "impulse_Ns")]
    pub impulse_ns: f64,
    /// Gas used, kg.
    pub gas_used_kg: f64,
    /// Fraction of a full tank used.
    pub air_used_fraction: f64,
    /// Times the body touched a floor edge.
    pub floor_contacts: u32,
    /// Times the valve deadman closed the valves by itself.
    pub deadman_trips: u32,
    /// Time from which the simulator stayed within the scenario's tolerances of its final
    /// target until the end, s (null if it never settled there).
    pub target_reached_s: Option<f64>,
    /// Why the on-board program went to its safe mode, if it did.
    pub safe_mode: Option<String>,
    /// When it went to its safe mode, s.
    pub safe_mode_at_s: Option<f64>,
    /// Valve open time after the safe mode tripped, summed over the valves, s (must be 0).
    pub valve_open_in_safe_mode_s: Option<f64>,
    /// Camera fixes the estimator used and rejected.
    pub fixes_used: u64,
    /// Camera fixes rejected by the innovation gate.
    pub fixes_rejected: u64,
}

/// Error statistics accumulated over a run.
#[derive(Clone, Debug, Default)]
pub(crate) struct ErrorStats {
    count: u64,
    sum_sq: f64,
    max: f64,
    pub last: f64,
}

impl ErrorStats {
    pub fn add(&mut self, err: f64) {
        let err = err.abs();
        self.count += 1;
        self.sum_sq += err * err;
        self.max = self.max.max(err);
        self.last = err;
    }

    pub fn rms(&self) -> f64 {
        if self.count == 0 {
            0.0
        } else {
            (self.sum_sq / self.count as f64).sqrt()
        }
    }

    pub fn max(&self) -> f64 {
        self.max
    }
}

/// Tracks when a simulator last entered the tolerance band around its final target.
#[derive(Clone, Debug, Default)]
pub(crate) struct SettleTracker {
    inside_since: Option<f64>,
}

impl SettleTracker {
    pub fn update(&mut self, t_s: f64, inside: bool) {
        match (inside, self.inside_since) {
            (true, None) => self.inside_since = Some(t_s),
            (false, _) => self.inside_since = None,
            (true, Some(_)) => {}
        }
    }

    pub fn since(&self) -> Option<f64> {
        self.inside_since
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rms_and_max() {
        let mut s = ErrorStats::default();
        for e in [3.0, -4.0] {
            s.add(e);
        }
        assert!((s.rms() - (12.5f64).sqrt()).abs() < 1e-12);
        assert_eq!(s.max(), 4.0);
        assert_eq!(s.last, 4.0);
    }

    #[test]
    fn settle_tracker_resets_on_leaving() {
        let mut t = SettleTracker::default();
        t.update(1.0, true);
        t.update(2.0, false);
        t.update(3.0, true);
        t.update(4.0, true);
        assert_eq!(t.since(), Some(3.0));
    }
}
