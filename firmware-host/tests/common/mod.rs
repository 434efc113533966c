//! Shared helpers of the integration tests: the shipped rig and gains, the test formation
//! and its profile, a hand-stepped cycle clock. Seeded draws use `rig_api::planar::SplitMix64`.
#![allow(dead_code)]

use std::path::PathBuf;
use testbed_config::{Gains, Rig};

fn configs() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs")
}

/// The rig file the testbed ships with.
pub fn rig() -> Rig {
    testbed_config::load_rig(&configs().join("rig.toml"))
        .expect("rig.toml loads")
        .0
}

/// The gains file the testbed ships with.
pub fn gains() -> Gains {
    testbed_config::load_gains(&configs().join("gains.toml"))
        .expect("gains.toml loads")
        .0
}

/// Spin rate of the test formation, rad/s.
pub const SPIN_RAD_S: f64 = 0.2;
/// Radius of the test formation, m.
pub const RADIUS_M: f64 = 0.8;
/// Centre of the test formation on the floor, m.
pub const CENTRE_M: [f64; 2] = [2.5, 1.5];

/// Where slot 1 of the test formation is at `t_s`: polar angle, position, velocity.
pub fn slot_one(t_s: f64) -> (f64, [f64; 2], [f64; 2]) {
    let angle = SPIN_RAD_S * t_s;
    let (s, c) = angle.sin_cos();
    (
        angle,
        [CENTRE_M[0] + RADIUS_M * c, CENTRE_M[1] + RADIUS_M * s],
        [-SPIN_RAD_S * RADIUS_M * s, SPIN_RAD_S * RADIUS_M * c],
    )
}

/// The equilibrium tension of the test formation (Eq. 40 with d'' = 0), N.
pub fn test_tension_n() -> f64 {
    rig().body.mass_kg * SPIN_RAD_S * SPIN_RAD_S * RADIUS_M / 3f64.sqrt()
}

/// The profile text of simulator 1 in a rigid formation spinning counter-clockwise at
/// `SPIN_RAD_S` on a circle of `RADIUS_M` about `CENTRE_M`, for `duration_s`, with a
/// constant feed-forward `ff_n`.
pub fn circle_profile(duration_s: f64, ff_n: f64) -> String {
    use guidance::profile::{PlannedRig, ProfileHeader, ProfileSample, write_profile};
    let rig = rig();
    let step_ms = rig.timing.control_cycle_ms;
    let n = (duration_s * 1000.0 / f64::from(step_ms)).round() as usize + 1;
    let samples: Vec<ProfileSample> = (0..n)
        .map(|i| {
            let t_s = i as f64 * f64::from(step_ms) / 1000.0;
            let (angle, position_m, velocity_m_s) = slot_one(t_s);
            ProfileSample {
                t_s,
                position_m,
                velocity_m_s,
                heading_rad: angle,
                rate_rad_s: SPIN_RAD_S,
                centre_m: CENTRE_M,
                tether_length_m: 3f64.sqrt() * RADIUS_M,
                tether_rate_m_s: 0.0,
                tension_n: test_tension_n(),
                ff_tangential_n: ff_n,
                ff_radial_n: 0.0,
            }
        })
        .collect();
    let header = ProfileHeader {
        simulator_id: 1,
        slot: 1,
        next_simulator_id: 2,
        deployment: "II".into(),
        scenario: "circle-test".into(),
        step_ms,
        samples: n,
        rig: PlannedRig::from_rig(&rig),
    };
    write_profile(&header, &samples)
}

/// The test formation's profile, parsed.
pub fn circle(duration_s: f64, ff_n: f64) -> guidance::profile::Profile {
    guidance::profile::parse_profile(&circle_profile(duration_s, ff_n)).expect("profile parses")
}

/// The current time of a hand-stepped test, shared by the fake seams.
pub type Now = std::rc::Rc<std::cell::Cell<rig_api::Timestamp>>;

/// A cycle clock that jumps to each deadline at once (an overrun if the test already moved
/// time past it).
pub struct Clock(pub Now);

impl rig_api::CycleClock for Clock {
    fn now(&self) -> rig_api::Timestamp {
        self.0.get()
    }
    fn sleep_until(&mut self, deadline: rig_api::Timestamp) -> rig_api::Wake {
        let overrun = self.0.get() > deadline;
        self.0.set(self.0.get().max(deadline));
        rig_api::Wake {
            at: self.0.get(),
            overrun,
        }
    }
}
