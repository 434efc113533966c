//! The reel seam's lockstep backend behaves like the driver behind `rig_api::Reel`.

mod reel_support;

use reel_support::bench_twin;
use rig_api::{Reel, ReelMode, ReelSetpoint};
use sim_backend::reel::LockstepReel;

#[test]
fn lockstep_reel_holds_the_commanded_tension_and_stops_on_command() {
    let (rig, gains, bench, twin) = bench_twin(11);
    let mut reel = LockstepReel::new(twin, &rig, &gains);
    reel.command(&ReelSetpoint {
        mode: ReelMode::Tension,
        tension_n: 1.5,
        speed_m_s: 0.0,
    })
    .expect("command");
    // 60 ms control cycles for 3 s.
    for k in 1..=50 {
        reel.advance_to(f64::from(k) * 0.06);
    }
    let state = reel.state().expect("state").expect("a fresh state");
    assert!((state.outer_tension_n - 1.5).abs() < 0.02, "{state:?}");
    assert!((reel.truth().outer_tension_n - 1.5).abs() < 0.02);
    assert!(reel.truth().inner_tension_n > rig.limits.inner_tension_min_n);
    assert_eq!(
        reel.state().expect("state"),
        None,
        "no new state without a step"
    );
    // Raising the tension reeled in (1.5 - 0.5) N / k of tether against the spring.
    let stretch = (1.5 - bench.step_from_n) / bench.spring_stiffness_n_per_m;
    assert!(
        (state.length_m - (bench.initial_length_m - stretch)).abs() < 5e-3,
        "{state:?}"
    );

    reel.command(&ReelSetpoint {
        mode: ReelMode::Brake,
        tension_n: 1.5,
        speed_m_s: 0.0,
    })
    .expect("command");
    // The line is at rest on the bench spring: the controlled stop ends once it has stayed at
    // rest for the rest time, and the brake engages then, not before.
    let rest_s = f64::from(rig.brake.rest_time_ms) * 1e-3;
    reel.advance_to(3.0 + rest_s - 0.02);
    let out = reel.last_step().expect("step").outputs;
    assert!(!out.brake && out.enable != 0, "{out:?}");
    reel.advance_to(3.0 + rest_s + 0.02);
    let out = reel.last_step().expect("step").outputs;
    assert_eq!(out.enable, 0);
    assert!(out.brake);
}
