//! The reel bench load: the tether end tied to an anchor through a spring. The anchor can move
//! toward the reel to make the tether go slack.

use crate::reel::twin::OuterLoad;
use testbed_config::reel::ReelBench;

/// An anchor behind a tension-only spring.
#[derive(Clone, Debug, PartialEq)]
pub struct SpringAnchor {
    stiffness_n_per_m: f64,
    damping_n_s_per_m: f64,
    /// Anchor distance less the spring's free length at the start, m.
    start_reach_m: f64,
    move_at_s: f64,
    speed_m_s: f64,
    travel_m: f64,
}

impl SpringAnchor {
    /// The bench's anchor, placed so the spring holds `bench.step_from_n` at the start.
    pub fn from_bench(bench: &ReelBench) -> Self {
        Self {
            stiffness_n_per_m: bench.spring_stiffness_n_per_m,
            damping_n_s_per_m: bench.spring_damping_n_s_per_m,
            start_reach_m: bench.initial_length_m
                + bench.step_from_n / bench.spring_stiffness_n_per_m,
            move_at_s: bench.slack_at_s,
            speed_m_s: bench.anchor_speed_m_s,
            travel_m: bench.anchor_travel_m,
        }
    }

    fn reach(&self, time_s: f64) -> (f64, f64) {
        let moving = time_s - self.move_at_s;
        if moving <= 0.0 {
            (self.start_reach_m, 0.0)
        } else if moving * self.speed_m_s < self.travel_m {
            (
                self.start_reach_m - moving * self.speed_m_s,
                -self.speed_m_s,
            )
        } else {
            (self.start_reach_m - self.travel_m, 0.0)
        }
    }
}

impl OuterLoad for SpringAnchor {
    fn tension_n(&mut self, time_s: f64, length_m: f64, rate_m_s: f64) -> f64 {
        let (reach, reach_rate) = self.reach(time_s);
        let stretch = reach - length_m;
        if stretch <= 0.0 {
            return 0.0;
        }
        (self.stiffness_n_per_m * stretch + self.damping_n_s_per_m * (reach_rate - rate_m_s))
            .max(0.0)
    }
}
