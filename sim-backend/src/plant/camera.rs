//! The camera-fix model: fixes captured at the frame rate, delivered on board a fixed latency
//! later, with Gaussian position and heading noise and random dropouts.

use crate::noise::NoiseStream;
use rig_api::planar::wrap_angle_from_minus_pi;
use rig_api::{PoseFix, Timestamp};
use std::collections::VecDeque;
use testbed_config::CameraFixModel;

/// Arrived fixes kept when nobody takes them, beyond those in flight; the oldest go first.
const UNTAKEN_FIXES_KEPT: usize = 64;
/// Bound on the fixes in flight kept, whatever latency and rate say, so memory stays bounded
/// (about two minutes of latency at 30 Hz).
const IN_FLIGHT_KEPT_MAX: usize = 4096;

#[derive(Clone, Copy, Debug)]
struct InFlight {
    arrival_ns: u64,
    fix: PoseFix,
}

/// One simulator's stream of camera fixes.
#[derive(Clone, Debug)]
pub(crate) struct CameraFixSource {
    rng: NoiseStream,
    simulator: u8,
    rate_hz: f64,
    next_index: u64,
    pub next_capture_ns: u64,
    latency_ns: u64,
    sigma_pos_m: f64,
    sigma_heading_rad: f64,
    dropout_probability: f64,
    queue: VecDeque<InFlight>,
    capacity: usize,
    pub captured: u64,
    pub dropped: u64,
    pub overflowed: u64,
}

impl CameraFixSource {
    pub fn new(model: &CameraFixModel, rng: NoiseStream, simulator: u8) -> Self {
        let latency_ns = (model.latency_ms * 1e6).round() as u64;
        // Every fix in flight plus a margin of arrived ones nobody has taken yet.
        let in_flight =
            ((model.latency_ms * 1e-3 * model.rate_hz).ceil() as usize + 1).min(IN_FLIGHT_KEPT_MAX);
        let capacity = in_flight + UNTAKEN_FIXES_KEPT;
        CameraFixSource {
            rng,
            simulator,
            rate_hz: model.rate_hz,
            next_index: 0,
            next_capture_ns: 0,
            latency_ns,
            sigma_pos_m: model.position_noise_m,
            sigma_heading_rad: model.heading_noise_deg.to_radians(),
            dropout_probability: model.dropout_probability,
            queue: VecDeque::with_capacity(capacity),
            capacity,
            captured: 0,
            dropped: 0,
            overflowed: 0,
        }
    }

    /// Capture the frame due now from the true pose at this instant.
    pub fn capture(&mut self, now_ns: u64, x_m: f64, y_m: f64, heading_rad: f64) {
        // Draw every number whether or not the fix is lost, so the stream advances identically.
        let lost = self.rng.bernoulli(self.dropout_probability);
        let nx = self.rng.normal(self.sigma_pos_m);
        let ny = self.rng.normal(self.sigma_pos_m);
        let nh = self.rng.normal(self.sigma_heading_rad);
        self.captured += 1;
        self.next_index += 1;
        self.next_capture_ns = (self.next_index as f64 * 1e9 / self.rate_hz).round() as u64;
        if lost {
            self.dropped += 1;
            return;
        }
        if self.queue.len() == self.capacity {
            self.queue.pop_front();
            self.overflowed += 1;
        }
        self.queue.push_back(InFlight {
            arrival_ns: now_ns.saturating_add(self.latency_ns),
            fix: PoseFix {
                simulator: self.simulator,
                capture_time: Timestamp(now_ns),
                x_m: x_m + nx,
                y_m: y_m + ny,
                // In [-pi, pi), as a vision system reports heading.
                heading_rad: wrap_angle_from_minus_pi(heading_rad + nh),
                sigma_pos_m: self.sigma_pos_m,
                sigma_heading_rad: self.sigma_heading_rad,
            },
        });
    }

    /// The oldest fix that has arrived by `now`.
    pub fn take(&mut self, now_ns: u64) -> Option<PoseFix> {
        match self.queue.front() {
            Some(f) if f.arrival_ns <= now_ns => self.queue.pop_front().map(|f| f.fix),
            _ => None,
        }
    }
}
