//! A tether between two held bodies: straight at rest with the static tension E A strain,
//! slack with no tension at all, and the model's checks on load.

mod tether_support;

use sim_backend::tether::{BodyKinematics, single_tether};
use tether_support::{DT_S, at_rest, model, point_model};

#[test]
fn a_held_line_swung_round_settles_straight_at_the_static_tension() {
    let m = point_model();
    let ea = m.axial_stiffness_n();
    let span = 1.2;
    // 1.5 N of tension once straight: strain = T / EA.
    let length = span / (1.0 + 1.5 / ea);
    let far = at_rest(1.0, 1.0);
    let mut line = single_tether(&m, &far, &at_rest(1.0, 1.0 + span), length).expect("builds");
    // Swing the reel body a quarter turn round the far one in 1 s (the line taut all the
    // way), then hold it: the masses lag, whip and must settle back onto the straight line.
    let w = std::f64::consts::FRAC_PI_2;
    let mut peak_energy: f64 = 0.0;
    for i in 0..5000 {
        let t = i as f64 * DT_S;
        let (angle, rate) = if t < 1.0 {
            (std::f64::consts::FRAC_PI_2 - w * t, -w)
        } else {
            (0.0, 0.0)
        };
        let (s, c) = angle.sin_cos();
        let reel = BodyKinematics {
            position_m: [1.0 + span * c, 1.0 + span * s],
            velocity_m_s: [-span * s * rate, span * c * rate],
            heading_rad: 0.0,
            rate_rad_s: 0.0,
        };
        line.step(DT_S, &far, &reel, 0.0).expect("steps");
        peak_energy = peak_energy.max(line.tether().energy_j());
    }
    let r = line.tether().readout();
    let expected = ea * (span - length) / length;
    assert!(
        (r.outer_tension_n - expected).abs() < 1e-4 * expected,
        "outer tension {} N, static E A strain {} N",
        r.outer_tension_n,
        expected
    );
    assert!((r.far_tension_n - expected).abs() < 1e-4 * expected);
    assert_eq!(r.slack_elements, 0);
    assert!(r.masses >= 17, "{} masses on 1.2 m at 0.065 m", r.masses);
    // Straight along +x from the far body, spaced by their rest lengths stretched evenly.
    for (i, p) in line.tether().positions_m().iter().enumerate() {
        assert!(
            (p[1] - 1.0).abs() < 1e-6,
            "mass {i} is {} m off the line",
            p[1] - 1.0
        );
        let along = (i + 1) as f64 * m.element_length_m * (1.0 + expected / ea);
        assert!((p[0] - 1.0 - along).abs() < 1e-6, "mass {i} at x {}", p[0]);
    }
    // What is left of the whip: the static elastic energy only.
    let elastic = 0.5 * ea / length * (span - length).powi(2);
    let left = line.tether().energy_j();
    assert!(
        left < elastic * 1.001,
        "energy {left} J, elastic {elastic} J"
    );
    assert!(peak_energy > left, "the swing must have excited the line");
}

#[test]
fn a_slack_line_pulls_on_nothing() {
    let m = model();
    let far = at_rest(1.0, 1.0);
    let reel = at_rest(2.0, 1.0);
    // Tie point (0.75, 0.75), reel exit (1.75, 1.25): 1.118 m apart, the line 1.2 m.
    let mut line = single_tether(&m, &far, &reel, 1.2).expect("builds");
    for _ in 0..2000 {
        let loads = line.step(DT_S, &far, &reel, 0.05).expect("steps");
        for l in loads {
            assert_eq!(l.force_n, [0.0, 0.0]);
            assert_eq!(l.torque_nm, 0.0);
        }
    }
    let r = line.tether().readout();
    assert_eq!(r.outer_tension_n, 0.0);
    assert_eq!(r.far_tension_n, 0.0);
    assert_eq!(r.slack_elements, r.masses + 1);
    assert_eq!(r.outer_stiffness_n_per_m, 0.0);
    assert!((r.deployed_length_m - 1.3).abs() < 1e-9, "paid out 0.1 m");
}

#[test]
fn the_pull_acts_at_the_attachments_with_its_torque() {
    // Reel body at the origin facing +x with its reel exit at (-0.25, 0.25); the far body 2 m
    // away along +y, tied at its (-0.25, -0.25). Both at rest: the line runs straight up.
    let m = model();
    let reel = at_rest(0.0, 0.0);
    let far = at_rest(0.0, 2.0);
    let span = 2.0 - 0.5;
    let length = span / (1.0 + 1.0 / m.axial_stiffness_n());
    let mut line = single_tether(&m, &far, &reel, length).expect("builds");
    let [on_far, on_reel] = line.step(DT_S, &far, &reel, 0.0).expect("steps");
    assert!(
        (on_reel.force_n[1] - 1.0).abs() < 1e-6,
        "{:?}",
        on_reel.force_n
    );
    assert!(on_reel.force_n[0].abs() < 1e-9);
    assert!(
        (on_far.force_n[1] + 1.0).abs() < 1e-6,
        "{:?}",
        on_far.force_n
    );
    // r x f: the reel exit is at x = -0.25, pulled along +y: torque -0.25 N m.
    assert!(
        (on_reel.torque_nm + 0.25).abs() < 1e-6,
        "{}",
        on_reel.torque_nm
    );
    // The far tie point at x = -0.25 pulled along -y: torque +0.25 N m.
    assert!(
        (on_far.torque_nm - 0.25).abs() < 1e-6,
        "{}",
        on_far.torque_nm
    );
}

#[test]
fn bad_input_is_refused_and_changes_nothing() {
    let m = point_model();
    let far = at_rest(0.0, 0.0);
    let reel = at_rest(1.0, 0.0);
    let mut line = single_tether(&m, &far, &reel, 0.999).expect("builds");
    line.step(DT_S, &far, &reel, 0.0).expect("steps");
    let before = line.tether().positions_m().to_vec();
    let mut nan = reel;
    nan.velocity_m_s[0] = f64::NAN;
    assert!(line.step(DT_S, &far, &nan, 0.0).is_err());
    assert!(line.step(DT_S, &far, &reel, f64::INFINITY).is_err());
    assert!(line.step(-DT_S, &far, &reel, 0.0).is_err());
    assert!(line.step(f64::NAN, &far, &reel, 0.0).is_err());
    assert!(line.set_deployed_length(-1.0, &far, &reel).is_err());
    assert_eq!(line.tether().positions_m(), before.as_slice());
    assert!(single_tether(&m, &far, &reel, 0.0).is_err());
    let mut bad = m.clone();
    bad.element_length_m = f64::NAN;
    assert!(single_tether(&bad, &far, &reel, 1.0).is_err());
}

#[test]
fn the_rig_file_tether_is_checked_on_load() {
    let path = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs/rig.toml");
    let text = std::fs::read_to_string(&path).expect("reads");
    let dir = tempfile::tempdir().expect("temp dir");
    for (good, bad, key) in [
        (
            "element_length_m = 0.0175",
            "element_length_m = -0.065",
            "tether.element_length_m",
        ),
        (
            "release_above_fraction = 1.5",
            "release_above_fraction = 1.1",
            "tether.release_above_fraction",
        ),
        (
            "cross_section_mm2 = 1.33",
            "cross_section_mm2 = 0.0",
            "tether.cross_section_mm2",
        ),
    ] {
        assert!(text.contains(good), "rig.toml has `{good}`");
        let broken = dir.path().join("rig.toml");
        std::fs::write(&broken, text.replace(good, bad)).expect("writes");
        let err = testbed_config::load_rig(&broken)
            .expect_err("refused")
            .to_string();
        assert!(err.contains(key), "error names {key}: {err}");
    }
}

#[test]
fn the_outer_tension_read_out_predicts_a_small_pay_out() {
    // The reel twin steps finer than the tether: it reads the line's stiffness to see the
    // tension change with its own pay-out between two tether steps.
    let m = point_model();
    let ea = m.axial_stiffness_n();
    let far = at_rest(1.0, 1.0);
    let reel = at_rest(2.0, 1.0);
    let length = 1.0 / (1.0 + 2.0 / ea);
    let mut line = single_tether(&m, &far, &reel, length).expect("builds");
    for _ in 0..200 {
        line.step(DT_S, &far, &reel, 0.0).expect("steps");
    }
    let before = line.tether().readout();
    let paid_out = 2e-5;
    let predicted = before.outer_tension_at(before.deployed_length_m + paid_out, 0.0);
    line.set_deployed_length(before.deployed_length_m + paid_out, &far, &reel)
        .expect("sets");
    for _ in 0..500 {
        line.step(DT_S, &far, &reel, 0.0).expect("steps");
    }
    let after = line.tether().readout().outer_tension_n;
    let drop = before.outer_tension_n - after;
    assert!(
        drop > 0.2,
        "paying out 20 um must drop the tension by about 0.26 N, got {drop}"
    );
    assert!(
        (predicted - after).abs() < 0.01 * drop,
        "predicted {predicted} N, settled at {after} N"
    );
    // Paying out faster than the line can follow makes the damper give way too.
    assert!(before.outer_tension_at(before.deployed_length_m, 0.01) < before.outer_tension_n);
    assert_eq!(
        before.outer_tension_at(before.deployed_length_m + 1.0, 0.0),
        0.0
    );
}

#[test]
fn the_reel_end_carries_the_tension_on_with_the_bodies_moving_apart() {
    // Between two tether steps the reel twin sees the line through its reel end: the
    // bodies separating along the line stretch it by span rate x elapsed time.
    let m = point_model();
    let ea = m.axial_stiffness_n();
    let far = at_rest(1.0, 1.0);
    let mut reel = at_rest(2.0, 1.0);
    let length = 1.0 / (1.0 + 2.0 / ea);
    let mut line = single_tether(&m, &far, &reel, length).expect("builds");
    for _ in 0..200 {
        line.step(DT_S, &far, &reel, 0.0).expect("steps");
    }
    // The reel body drifts away at 1 mm/s along the line.
    let speed = 1e-3;
    reel.velocity_m_s = [speed, 0.0];
    for _ in 0..50 {
        line.step(DT_S, &far, &reel, 0.0).expect("steps");
        reel.position_m[0] += speed * DT_S;
    }
    let before = line.tether().readout();
    assert!(
        (before.span_rate_m_s - speed).abs() < 1e-9,
        "span rate {}",
        before.span_rate_m_s
    );
    let ahead_s = 0.01;
    let predicted = before
        .reel_end()
        .outer_tension_after(ahead_s, before.deployed_length_m, 0.0);
    let steps = (ahead_s / DT_S).round() as usize;
    for _ in 0..steps {
        line.step(DT_S, &far, &reel, 0.0).expect("steps");
        reel.position_m[0] += speed * DT_S;
    }
    let after = line.tether().readout().outer_tension_n;
    let rise = after - before.outer_tension_n;
    // E A / L x 1 mm/s x 10 ms: about 0.13 N.
    assert!(
        rise > 0.1,
        "the separating bodies must stretch the line, rise {rise} N"
    );
    assert!(
        (predicted - after).abs() < 0.05 * rise,
        "predicted {predicted} N, reached {after} N (rise {rise} N)"
    );
    // Without the bodies' share the prediction would miss the whole rise.
    let stale = before
        .reel_end()
        .outer_tension_after(0.0, before.deployed_length_m, 0.0);
    assert!((stale - after).abs() > 0.9 * rise);
}
