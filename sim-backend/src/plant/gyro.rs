//! The fibre-optic gyro model: angle random walk, bias random walk, turn-on bias and the
//! quantised rate output, sampled at the sensor's own rate.

use crate::noise::NoiseStream;
use rig_api::{GyroSample, Timestamp};
use testbed_config::GyroModel;

const SECONDS_PER_HOUR: f64 = 3600.0;
const SQRT_SECONDS_PER_HOUR: f64 = 60.0;

/// One simulator's gyro.
#[derive(Clone, Debug)]
pub(crate) struct GyroSensor {
    rng: NoiseStream,
    rate_hz: f64,
    /// Index of the next sample; sample k is taken at k / rate.
    next_index: u64,
    pub next_sample_ns: u64,
    counter: u32,
    /// Current rate bias, rad/s (turn-on value plus its random walk).
    bias_rad_s: f64,
    /// Angle noise per sqrt(s), rad/sqrt(s).
    arw_rad_per_sqrt_s: f64,
    /// Bias walk per sqrt(s), rad/s/sqrt(s).
    bias_walk_rad_s_per_sqrt_s: f64,
    quantum_rad_s: f64,
    /// True heading at the previous sample, rad.
    last_true_heading_rad: f64,
    last_sample_ns: u64,
    /// The sensor's integrated heading, rad (aligned with the truth at power-up).
    heading_out_rad: f64,
    latest: Option<GyroSample>,
    samples: u64,
}

impl GyroSensor {
    pub fn new(model: &GyroModel, mut rng: NoiseStream, initial_heading_rad: f64) -> Self {
        let turn_on_sigma_rad_s = model.turn_on_bias_deg_per_h.to_radians() / SECONDS_PER_HOUR;
        let bias_rad_s = rng.normal(turn_on_sigma_rad_s);
        let mut gyro = GyroSensor {
            rng,
            rate_hz: model.sample_rate_hz,
            next_index: 1,
            next_sample_ns: 0,
            counter: 0,
            bias_rad_s,
            arw_rad_per_sqrt_s: model.angle_random_walk_deg_per_sqrt_h.to_radians()
                / SQRT_SECONDS_PER_HOUR,
            bias_walk_rad_s_per_sqrt_s: model.bias_walk_deg_per_h_per_sqrt_h.to_radians()
                / SECONDS_PER_HOUR
                / SQRT_SECONDS_PER_HOUR,
            quantum_rad_s: model.rate_quantum_deg_s.to_radians(),
            last_true_heading_rad: initial_heading_rad,
            last_sample_ns: 0,
            heading_out_rad: initial_heading_rad,
            latest: None,
            samples: 0,
        };
        gyro.next_sample_ns = gyro.sample_time_ns(1);
        gyro
    }

    fn sample_time_ns(&self, index: u64) -> u64 {
        (index as f64 * 1e9 / self.rate_hz).round() as u64
    }

    /// Take the sample due now from the true heading at this instant.
    ///
    /// The sensor integrates the true rate internally, so the angle it reports over a sample
    /// interval is the true heading change plus bias times the interval plus angle noise with
    /// standard deviation ARW * sqrt(interval); the rate output is that angle over the interval,
    /// quantised. The heading output accumulates the unquantised angle (real sensors carry the
    /// quantisation remainder).
    pub fn sample(&mut self, now_ns: u64, true_heading_rad: f64) {
        let dt_s = (now_ns - self.last_sample_ns) as f64 * 1e-9;
        let angle_noise_rad = self.rng.normal(self.arw_rad_per_sqrt_s * dt_s.sqrt());
        let bias_step_rad_s = self
            .rng
            .normal(self.bias_walk_rad_s_per_sqrt_s * dt_s.sqrt());
        let delta_rad = true_heading_rad - self.last_true_heading_rad
            + self.bias_rad_s * dt_s
            + angle_noise_rad;
        self.bias_rad_s += bias_step_rad_s;
        self.heading_out_rad += delta_rad;
        let raw_rate_rad_s = if dt_s > 0.0 { delta_rad / dt_s } else { 0.0 };
        let rate_rad_s = if self.quantum_rad_s > 0.0 {
            (raw_rate_rad_s / self.quantum_rad_s).round() * self.quantum_rad_s
        } else {
            raw_rate_rad_s
        };
        self.counter = self.counter.wrapping_add(1);
        self.latest = Some(GyroSample {
            time: Timestamp(now_ns),
            counter: self.counter,
            rate_rad_s,
            heading_rad: self.heading_out_rad,
        });
        self.samples += 1;
        self.last_true_heading_rad = true_heading_rad;
        self.last_sample_ns = now_ns;
        self.next_index += 1;
        self.next_sample_ns = self.sample_time_ns(self.next_index);
    }

    /// The newest sample since the last call.
    pub fn take(&mut self) -> Option<GyroSample> {
        self.latest.take()
    }

    /// The rate bias now, rad/s (truth, for tests and logs).
    pub fn bias_rad_s(&self) -> f64 {
        self.bias_rad_s
    }

    /// Samples produced so far.
    pub fn samples(&self) -> u64 {
        self.samples
    }
}
