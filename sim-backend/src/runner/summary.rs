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
    pub formation: Option<FormationFigures>,
    /// Formation deployments only: the same figures for the other deployment kind, flown on
    /// the same floor for the Deployment I versus II comparison.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub formation_comparison: Option<FormationFigures>,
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
    pub impulse_n_s: f64,
    /// Gas used, kg.
    pub gas_used_kg: f64,
    /// Fraction of a full tank used.
    pub air_used_fraction: f64,
    /// Times the body touched a floor edge.
    pub floor_contacts: u32,
    /// Times the valve deadman closed the valves by itself.
    pub deadman_trips: u32,
    /// When the valve deadman first closed the bank, s (null if it never tripped).
    pub first_deadman_trip_s: Option<f64>,
    /// Valve open time commanded after the deadman first tripped, summed over the valves, s
    /// (null if it never tripped).
    pub valve_open_after_deadman_s: Option<f64>,
    /// Time from which the simulator stayed within the scenario's tolerances of its final
    /// target until the end, s (null if it never settled there).
    pub target_reached_s: Option<f64>,
    /// Why the on-board program went to its safe mode, if it did.
    pub safe_mode: Option<String>,
    /// When it entered SafeHold or Abort (valves closed), s.
    pub safe_mode_at_s: Option<f64>,
    /// When it began braking for a predicted floor-edge contact, s (null if it never did).
    pub braking_at_s: Option<f64>,
    /// Valve open time after the safe mode tripped, summed over the valves, s (must be 0).
    pub valve_open_in_safe_mode_s: Option<f64>,
    /// Camera fixes the estimator used and rejected.
    pub fixes_used: u64,
    /// Camera fixes rejected by the innovation gate.
    pub fixes_rejected: u64,
}

/// The `formation` object of `summary.json`.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct FormationFigures {
    /// "I" or "II".
    pub deployment: String,
    /// RMS of the true tangential angle error theta (Eq. 37) over the run, all simulators, rad.
    pub theta_err_rms_rad: f64,
    /// RMS of the true position error against the profile from the start to the end of the
    /// deployment (t_sd to t_ed), all simulators, m.
    pub pos_err_rms_m: f64,
    /// RMS of the true heading error against the profile over the run, rad.
    pub heading_err_rms_rad: f64,
    /// RMS of the true outer tension against the reel's tension set-point (Eq. 39) over the
    /// cycles the reels hold tension, all tethers, N.
    #[serde(rename = "tension_err_rms_N")]
    pub tension_err_rms_n: f64,
    /// RMS of the true outer tension against the profile's equilibrium tension f_d, N.
    #[serde(rename = "tension_err_vs_profile_rms_N")]
    pub tension_err_vs_profile_rms_n: f64,
    /// Largest thrust one simulator delivered from the start to the end of the deployment
    /// (t_sd to t_ea), as the mean force over a window of `THRUST_WINDOW_CYCLES` cycles, N.
    /// On/off thrusters deliver 0 or 2.22 N at any instant and position and attitude take
    /// turns, so a cycle's force says little; the window's mean is the paper's continuous
    /// thrust.
    #[serde(rename = "max_thrust_per_sim_N")]
    pub max_thrust_per_sim_n: f64,
    /// Largest force one simulator delivered in one cycle over the whole run, N.
    #[serde(rename = "peak_cycle_thrust_N")]
    pub peak_cycle_thrust_n: f64,
    /// Times a tether's end element went slack, all tethers.
    pub slack_events: u32,
    /// Slack events the reels' own tension loops detected.
    pub reel_slack_events: u32,
    /// Smallest true tension of any tether at either end (the reel's outer tension, the far
    /// end element's) at the end of any plant step, N, over the whole run from its first
    /// step; null without tethers. Compare with the reel's `tension_min_n`.
    #[serde(rename = "min_tension_N")]
    pub min_tension_n: Option<f64>,
    /// Smallest distance from a footprint (its rotating corners) to a floor edge, m.
    pub min_floor_margin_m: f64,
    /// Largest fraction of a tank one simulator used.
    pub air_used_fraction: f64,
    /// Largest spin radius a simulator reached, m.
    pub max_radius_m: f64,
    /// Final spin radius, mean of the three, m.
    pub final_radius_m: f64,
    /// Tether integration steps that were taken linearised (did not converge).
    pub unconverged_tether_steps: u64,
    /// Fewest lumped elements one tether had at a control cycle (masses + 1).
    pub tether_elements_min: usize,
    /// Most lumped elements one tether had at a control cycle (masses + 1).
    pub tether_elements_max: usize,
    /// The plant's floor slope (its truth, which the flight software never reads), floor
    /// x and y, mrad.
    pub floor_tilt_true_mrad: [f64; 2],
    /// The on-board estimate of the slope, mean of the three simulators' estimates from the
    /// start of the deployment (t_sd) to the end of the run, mrad.
    pub floor_tilt_est_mrad: [f64; 2],
    /// Each simulator's own estimate over the same time, in slot order, mrad.
    pub floor_tilt_est_per_sim_mrad: Vec<[f64; 2]>,
    /// |estimated - true| / |true| for the mean estimate (None on a level floor).
    pub floor_tilt_est_err_fraction: Option<f64>,
    /// |estimated - true| for the mean estimate, mrad.
    pub floor_tilt_est_err_mrad: f64,
}

/// Control cycles in the window over which `max_thrust_per_sim_N` averages the delivered
/// force: 20 cycles of 60 ms, 1.2 s, ten position cycles.
pub const THRUST_WINDOW_CYCLES: usize = 20;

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
