//! The planner on the paper's orbit case (section V) against numbers worked out by hand
//! from the equations (SPEC section 6).
//!
//! The case: three 50 kg bodies with I = 2.083 kg m^2, r0 = 1 m, lambda 1 -> 20 (so
//! d_s = 1 m, d_e = 20 m), w_s = 0.2 rad/s, w_e = 0.04 rad/s, t1 = 15 s, t2 = 615 s,
//! gamma = 0.8, X = 1, [t_sd .. t_ea] = [10, 15, 615, 715, 725, 775, 875, 925] s.
//!
//! Two modelling choices decide the numbers, and are checked here:
//! - Eq. 40 uses the radius of the body centres, d = lambda r0, not of the tether
//!   attachments. The attachments at the inner corners (-0.25, +-0.25) m shorten each tether
//!   but do not change its tension: body j's two tethers are mirror images about its radial
//!   line, so their torques on the body cancel and their net pull is still sqrt(3) T inward.
//!   With d_s = 1 m, T_s = 50 * 0.2^2 * 1 / sqrt(3) = 2 / sqrt(3) = 1.1547 N, the paper's
//!   "about 1.15 N"; no other d_s gives it.
//! - The structure's inertia is Eq. 27 with the bodies' own inertia, I_vs(d) = 3 (2.083 +
//!   50 d^2): I_vs(1) = 156.249 kg m^2, I_vs(20) = 60006.249 kg m^2.

use guidance::plan::{Plan, plan};
use std::path::Path;
use testbed_config::deployment::DeploymentKind;

const SQRT_3: f64 = 1.732_050_807_568_877_2;

fn paper(kind: DeploymentKind) -> Plan {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/paper-orbit.toml");
    let loaded = testbed_config::load_scenario(&path).expect("paper-orbit.toml loads");
    plan(&loaded, Some(kind)).expect("the paper's case plans")
}

fn close(what: &str, got: f64, want: f64, tol: f64) {
    assert!(
        (got - want).abs() <= tol,
        "{what}: got {got}, hand value {want} (tolerance {tol})"
    );
}

/// The trace point at time `t_s` (the profile step is 60 ms, so every multiple of 3 s is on it).
fn at(plan: &Plan, t_s: f64) -> guidance::plan::TracePoint {
    let i = (t_s / plan.summary.step_s).round() as usize;
    let p = plan.trace[i];
    close("grid time", p.t_s, t_s, 1e-9);
    p
}

#[test]
fn deployment_two_tension_runs_from_1_15_to_0_92_newton_along_a_half_cosine() {
    let p = paper(DeploymentKind::TensionProfile);
    // T_s = M w_s^2 d_s / sqrt(3) = 50 * 0.04 * 1 / sqrt(3) = 2 / sqrt(3).
    let t_s = 2.0 / SQRT_3;
    // T_e = M w_e^2 d_e / sqrt(3) = 50 * 0.0016 * 20 / sqrt(3) = 1.6 / sqrt(3).
    let t_e = 1.6 / SQRT_3;
    close("T_s", t_s, 1.1547, 1e-4);
    close("T_e", t_e, 0.9238, 1e-4);
    close("plan.json T_s", p.summary.t_s_n, t_s, 1e-12);
    close("plan.json T_e", p.summary.t_e_n, t_e, 1e-12);
    // The command the simulators receive is Eq. 40 on the structure's motion; along
    // Deployment II it must reproduce Eq. 54: T_s up to t1, T_e from t2, and the mean
    // (T_s + T_e) / 2 = 1.8 / sqrt(3) at the midpoint, where the cosine is zero and the
    // radius is in its constant-rate part (d'' = 0).
    close("tension at 0 s", at(&p, 0.0).tension_n, t_s, 1e-9);
    close("tension at t1", at(&p, 15.0).tension_n, t_s, 1e-6);
    close(
        "tension at midpoint",
        at(&p, 315.0).tension_n,
        1.8 / SQRT_3,
        1e-6,
    );
    close("tension at t2", at(&p, 615.0).tension_n, t_e, 1e-6);
    close("tension at 900 s", at(&p, 900.0).tension_n, t_e, 1e-6);
    // A half cosine never leaves [T_e, T_s].
    close("tension max", p.summary.tension_max_n, t_s, 1e-6);
    close("tension min", p.summary.tension_min_n, t_e, 1e-6);
}

#[test]
fn deployment_one_with_x_1_needs_an_almost_constant_0_11_newton_per_spacecraft() {
    let p = paper(DeploymentKind::MomentumProfile);
    // H_all = I_vs(20) w_e - I_vs(1) w_s = 60006.249 * 0.04 - 156.249 * 0.2
    //       = 2400.24996 - 31.2498 = 2369.00016 N m s.
    let h_all = 2369.00016;
    close("H_all", p.summary.h_all_nms, h_all, 1e-9);
    // F1 integrates the torque shape of Eq. 52 over [t_sd, t_ed] to H1 = X H_all:
    //   ramp up:   F1 d_s (t1 - t_sd) / 2       = F1 * 1 * 5 / 2    = 2.5 F1
    //   deploy:    F1 * integral of d over [t1, t2]. d' is symmetric about the midpoint, so
    //              d - d_mid is odd about it and the integral is (d_s + d_e)/2 (t2 - t1)
    //              = 10.5 * 600 = 6300 (times F1)
    //   ramp down: F1 d_e (t_ed - t2) / 2       = F1 * 20 * 100 / 2 = 1000 F1
    // so F1 = 2369.00016 / 7302.5 = 0.3244095 N in total.
    let f1 = h_all / 7302.5;
    close("F1", p.summary.f1_n, f1, 1e-9);
    close("F2 (X = 1)", p.summary.f2_n, 0.0, 1e-12);
    // Three bodies at radius d each push F1 / 3 tangentially: torque 3 (F1/3) d = F1 d.
    let per_body = f1 / 3.0;
    close("F1 / 3", per_body, 0.1081, 1e-4);
    for t in [15.0, 99.0, 315.0, 501.0, 612.0] {
        close(
            &format!("thrust at {t} s"),
            at(&p, t).ff_per_body_n,
            per_body,
            1e-6,
        );
    }
    let during: Vec<f64> = p
        .trace
        .iter()
        .filter(|q| (15.0..=615.0).contains(&q.t_s))
        .map(|q| q.ff_per_body_n)
        .collect();
    let spread = during.iter().cloned().fold(f64::MIN, f64::max)
        - during.iter().cloned().fold(f64::MAX, f64::min);
    assert!(
        spread < 1e-6,
        "thrust during deployment varies by {spread} N"
    );
    close(
        "peak thrust",
        p.summary.max_ff_thrust_per_sim_n,
        per_body,
        1e-6,
    );
    // And the momentum ends where it must: H(t_ed) = H_s + H_all.
    close("H after t_ed", at(&p, 810.0).momentum_nms, 2400.24996, 1e-6);
    close("spin after t_ed", at(&p, 810.0).spin_rad_s, 0.04, 1e-9);
}

#[test]
fn deployment_two_peak_thrust_is_larger_and_matches_the_hand_value_at_the_midpoint() {
    let one = paper(DeploymentKind::MomentumProfile);
    let two = paper(DeploymentKind::TensionProfile);
    assert!(
        two.summary.max_ff_thrust_per_sim_n > 2.0 * one.summary.max_ff_thrust_per_sim_n,
        "Deployment II peak {} N should exceed Deployment I's {} N",
        two.summary.max_ff_thrust_per_sim_n,
        one.summary.max_ff_thrust_per_sim_n
    );
    // At the midpoint t = 315 s: a = 2 (d_e - d_s) / ((t2 - t1)(1 + gamma)) = 38 / 1080
    // = 0.0351852 m/s, d = 10.5 m, d'' = d''' = 0, f = 1.8 / sqrt(3), and
    // f' = (T_e - T_s) pi / (2 * 600) = -(0.4 / sqrt(3)) pi / 1200 = -6.0460e-4 N/s.
    // Eq. 53: w = sqrt(sqrt(3) f / (M d)) = sqrt(1.8 / 525) = 0.0585540 rad/s.
    // Differentiating w^2 = sqrt(3) f / (M d):
    //   w' = sqrt(3) (f' d - f d') / (M d^2) / (2 w) = -1.15139e-4 rad/s^2.
    // H' = I_vs' w + I_vs w' with I_vs = 3 (2.083 + 50 * 10.5^2) = 16543.749 and
    // I_vs' = 6 * 50 * 10.5 * a = 110.8333, so per body H' / (3 d) = 0.145553 N.
    let a = 38.0 / 1080.0;
    let d = 10.5;
    let f = 1.8 / SQRT_3;
    let f_rate = -(0.4 / SQRT_3) * std::f64::consts::PI / 1200.0;
    let w = (SQRT_3 * f / (50.0 * d)).sqrt();
    let w_rate = SQRT_3 * (f_rate * d - f * a) / (50.0 * d * d) / (2.0 * w);
    let torque = 6.0 * 50.0 * d * a * w + 3.0 * (2.083 + 50.0 * d * d) * w_rate;
    close("hand value", torque / (3.0 * d), 0.145553, 1e-6);
    let mid = at(&two, 315.0);
    close("radius at midpoint", mid.radius_m, d, 1e-6);
    close("spin at midpoint", mid.spin_rad_s, w, 1e-9);
    close(
        "thrust at midpoint",
        mid.ff_per_body_n,
        torque / (3.0 * d),
        1e-6,
    );
}

#[test]
fn profiles_carry_the_structure_with_corner_attachments() {
    let p = paper(DeploymentKind::TensionProfile);
    let s1 = &p.simulators[0].samples;
    let s2 = &p.simulators[1].samples;
    // Slot 1 starts on the x axis at d_s = 1 m, moving at w_s d_s = 0.2 m/s along +y.
    close("x1(0)", s1[0].position_m[0], 1.0, 1e-12);
    close("y1(0)", s1[0].position_m[1], 0.0, 1e-12);
    close("vy1(0)", s1[0].velocity_m_s[1], 0.2, 1e-12);
    // Slot 2 sits 120 degrees ahead.
    close("x2(0)", s2[0].position_m[0], -0.5, 1e-12);
    close("y2(0)", s2[0].position_m[1], 0.75_f64.sqrt(), 1e-12);
    // The tether runs between the inner corners: by the mirror symmetry about the bisector,
    // L = 2 ((d - 0.25) sin 60 - 0.25 cos 60) = sqrt(3) (d - 0.25) - 0.25.
    close(
        "L at d_s",
        s1[0].tether_length_m,
        SQRT_3 * 0.75 - 0.25,
        1e-9,
    );
    let end = s1.last().expect("samples");
    close("L at d_e", end.tether_length_m, SQRT_3 * 19.75 - 0.25, 1e-6);
    // In the constant-rate part L' = sqrt(3) d' = sqrt(3) a.
    let mid = &s1[(315.0_f64 / 0.06).round() as usize];
    close(
        "L' at midpoint",
        mid.tether_rate_m_s,
        SQRT_3 * 38.0 / 1080.0,
        1e-9,
    );
    // Every sample of every simulator carries the same tension command and thrust.
    for (a, b) in s1.iter().zip(s2) {
        assert_eq!(a.tension_n, b.tension_n);
        assert_eq!(a.ff_tangential_n, b.ff_tangential_n);
    }
}

#[test]
fn the_plan_is_bit_for_bit_repeatable() {
    let a = paper(DeploymentKind::TensionProfile);
    let b = paper(DeploymentKind::TensionProfile);
    let text = |p: &Plan| {
        guidance::profile::write_profile(&p.simulators[2].header, &p.simulators[2].samples)
    };
    assert_eq!(text(&a), text(&b));
}

/// The paper's case with the momentum share X and gamma changed.
fn paper_with(x: f64, gamma: f64) -> Plan {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/paper-orbit.toml");
    let mut loaded = testbed_config::load_scenario(&path).expect("paper-orbit.toml loads");
    let d = loaded.scenario.deployment.as_mut().expect("deployment");
    d.momentum_share_x = x;
    d.gamma = gamma;
    plan(&loaded, Some(DeploymentKind::MomentumProfile)).expect("plans")
}

#[test]
fn deployment_one_behaves_as_the_paper_reports_across_x_and_gamma() {
    // X = 0: no torque during deployment, so w = H_s / I_vs(d) collapses as d grows and the
    // tension of Eq. 40 is near zero over the constant-rate part (75 s .. 555 s): below a
    // tenth of T_s from 90 s on (at 90 s, d = 2.58 m, w = 31.25 / 1006 = 0.031 rad/s and
    // f = 50 * 0.031^2 * 2.58 / sqrt(3) = 0.072 N).
    let none = paper_with(0.0, 0.8);
    let hold: Vec<f64> = none
        .trace
        .iter()
        .filter(|p| (90.0..=540.0).contains(&p.t_s))
        .map(|p| p.tension_n.abs())
        .collect();
    let worst = hold.iter().cloned().fold(0.0, f64::max);
    assert!(
        worst < 0.1 * 2.0 / SQRT_3,
        "X = 0 tension reaches {worst} N during deployment"
    );
    // X = 2: twice the momentum during deployment, taken back after: F2 = -H_all / (d_e *
    // (50/2 + 100 + 50/2)) = -2369.00016 / 3000 N, a reverse thrust.
    let twice = paper_with(2.0, 0.8);
    assert!((twice.summary.f2_n + 2369.00016 / 3000.0).abs() < 1e-9);
    assert!(at(&twice, 825.0).ff_per_body_n < 0.0);
    // Tension varies widely across X = 0 .. 2 (the paper: about 0 to 4 N).
    assert!(
        twice.summary.tension_max_n > 3.0,
        "{}",
        twice.summary.tension_max_n
    );
    // Smaller gamma: shorter ramps, sharper tension rise at the start.
    let sharp = paper_with(1.0, 0.2);
    let smooth = paper_with(1.0, 0.8);
    assert!(sharp.summary.tension_max_n > smooth.summary.tension_max_n);
}

#[test]
fn a_deployment_naming_a_simulator_the_scenario_lacks_is_refused() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/paper-orbit.toml");
    let mut loaded = testbed_config::load_scenario(&path).expect("paper-orbit.toml loads");
    let d = loaded.scenario.deployment.as_mut().expect("deployment");
    d.simulator_ids = [1, 2, 4];
    let e = plan(&loaded, None).expect_err("refused");
    assert_eq!(e, guidance::GuidanceError::UnknownSimulator { id: 4 });
    // A step longer than the 60 ms control cycle is refused too.
    let d = loaded.scenario.deployment.as_mut().expect("deployment");
    d.simulator_ids = [1, 2, 3];
    d.profile_step_ms = 100;
    assert!(matches!(
        plan(&loaded, None),
        Err(guidance::GuidanceError::BadParameter {
            name: "profile_step_ms",
            ..
        })
    ));
}
