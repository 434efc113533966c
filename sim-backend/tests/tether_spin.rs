//! Three bodies spinning in a triangle on tethers at their equilibrium tension (SPEC Eq. 40)
//! keep their radius, and the energy of bodies plus lines does not grow.

mod tether_support;

use sim_backend::tether::TetherSet;
use tether_support::{DT_S, kinematics, model, point_model, spinning_triangle};

const MASS_KG: f64 = 42.0;
const INERTIA_KG_M2: f64 = 2.3;

/// Deployed length that holds `tension_n` across `span_m`.
fn length_for(span_m: f64, tension_n: f64, ea_n: f64) -> f64 {
    span_m / (1.0 + tension_n / ea_n)
}

struct Run {
    max_radius_error_m: f64,
    max_rate_error_rad_s: f64,
    energy_start_j: f64,
    /// Of which in the lines, J.
    line_energy_start_j: f64,
    energy_max_j: f64,
    energy_end_j: f64,
    tension_n: [f64; 3],
}

fn spin(
    model: &testbed_config::tether::TetherModel,
    d_m: f64,
    w: f64,
    tension_n: f64,
    seconds: f64,
) -> Run {
    let centre = [2.5, 1.5];
    let mut bodies = spinning_triangle(centre, d_m, w, MASS_KG, INERTIA_KG_M2);
    // Each tether spans the out attachment of body j to the in attachment of body j+1.
    let span = {
        let (a, _) = bodies[0].point(model.out_attach_m);
        let (b, _) = bodies[1].point(model.in_attach_m);
        (b[0] - a[0]).hypot(b[1] - a[1])
    };
    let length = length_for(span, tension_n, model.axial_stiffness_n());
    let mut set = TetherSet::new(model, &kinematics(&bodies), [length; 3]).expect("builds");
    let energy = |bodies: &[tether_support::Body; 3], set: &TetherSet| {
        bodies.iter().map(|b| b.kinetic_energy()).sum::<f64>() + set.energy_j()
    };
    let energy_start_j = energy(&bodies, &set);
    let mut run = Run {
        max_radius_error_m: 0.0,
        max_rate_error_rad_s: 0.0,
        energy_start_j,
        line_energy_start_j: set.energy_j(),
        energy_max_j: energy_start_j,
        energy_end_j: 0.0,
        tension_n: [0.0; 3],
    };
    let steps = (seconds / DT_S).round() as usize;
    for _ in 0..steps {
        let loads = set
            .step(DT_S, &kinematics(&bodies), [0.0; 3])
            .expect("steps");
        for (b, l) in bodies.iter_mut().zip(&loads) {
            b.advance(l, DT_S);
            let p = b.state.position_m;
            let r = (p[0] - centre[0]).hypot(p[1] - centre[1]);
            run.max_radius_error_m = run.max_radius_error_m.max((r - d_m).abs());
            run.max_rate_error_rad_s = run.max_rate_error_rad_s.max((b.state.rate_rad_s - w).abs());
        }
        let e = energy(&bodies, &set);
        run.energy_max_j = run.energy_max_j.max(e);
    }
    run.energy_end_j = energy(&bodies, &set);
    for (j, t) in run.tension_n.iter_mut().enumerate() {
        *t = set.readout(j).expect("tether").outer_tension_n;
    }
    run
}

/// Bodies plus lines neither gained nor lost more than `fraction` of the lines' own energy
/// at the start.
fn assert_energy_within(run: &Run, fraction: f64) {
    let allowed = fraction * run.line_energy_start_j;
    assert!(
        run.energy_max_j <= run.energy_start_j + allowed,
        "energy grew to {} J from {} J ({} J in the lines)",
        run.energy_max_j,
        run.energy_start_j,
        run.line_energy_start_j
    );
    assert!(
        run.energy_end_j >= run.energy_start_j - allowed,
        "lost too much: {} J of {} J ({} J in the lines)",
        run.energy_end_j,
        run.energy_start_j,
        run.line_energy_start_j
    );
}

#[test]
fn point_bodies_on_equilibrium_tethers_keep_their_radius() {
    let (d, w) = (0.9, 0.3);
    let f = MASS_KG * w * w * d / 3f64.sqrt();
    let run = spin(&point_model(), d, w, f, 30.0);
    assert!(
        run.max_radius_error_m < 1e-3,
        "radius off by {} m",
        run.max_radius_error_m
    );
    for t in run.tension_n {
        assert!(
            (t - f).abs() < 0.02 * f,
            "tension {t} N, Eq. 40 gives {f} N"
        );
    }
    // Energy is conserved but for the line's damping: it does not grow, and little goes.
    // Both bounds are on the lines' own energy, 1 % of it (measured: 0.1 % gained at most,
    // 0.4 % lost), since the bodies hold a hundred times more.
    assert_energy_within(&run, 0.01);
}

#[test]
fn bodies_tied_at_their_corners_keep_their_radius_and_heading_rate() {
    // Corner attachments: the lines no longer point at the centres, so the tension that holds
    // the radius is Eq. 40's over the cosine of the line's angle to the chord, and the two
    // lines' torques on each body cancel by symmetry.
    let m = model();
    let (d, w) = (0.9, 0.3);
    let bodies = spinning_triangle([0.0, 0.0], d, w, MASS_KG, INERTIA_KG_M2);
    let (a, _) = bodies[0].point(m.out_attach_m);
    let (b, _) = bodies[1].point(m.in_attach_m);
    let u = [(b[0] - a[0]), (b[1] - a[1])];
    let n = u[0].hypot(u[1]);
    // Inward radial of body 0 is -x: the two lines give 2 T (u . -x) / |u| inward.
    let inward = -u[0] / n;
    let f = MASS_KG * w * w * d / (2.0 * inward);
    let run = spin(&m, d, w, f, 30.0);
    assert!(
        run.max_radius_error_m < 1e-3,
        "radius off by {} m",
        run.max_radius_error_m
    );
    assert!(
        run.max_rate_error_rad_s < 1e-3,
        "heading rate off by {} rad/s",
        run.max_rate_error_rad_s
    );
    assert_energy_within(&run, 0.01);
}

#[test]
fn a_jolted_formation_loses_energy_and_does_not_blow_up() {
    // Tethers 0.1 % short of the span at the start (15 N on 2 N): a strong radial jolt. The line's damping
    // must take the breathing mode's energy out, and nothing may grow.
    let (d, w) = (0.9, 0.3);
    let f = MASS_KG * w * w * d / 3f64.sqrt();
    let m = point_model();
    let strained = f + 0.001 * m.axial_stiffness_n();
    let run = spin(&m, d, w, strained, 20.0);
    // The line snaps slack and taut a few times at first; a step that catches an element
    // going taut may gain a little (0.06 % of the lines' energy measured), after which
    // damping wins.
    assert!(
        run.energy_max_j <= run.energy_start_j + 0.01 * run.line_energy_start_j,
        "energy grew: {} > {} ({} in the lines)",
        run.energy_max_j,
        run.energy_start_j,
        run.line_energy_start_j
    );
    // Most of the jolt's elastic energy has gone into the line's damper after 20 s.
    assert!(
        run.energy_end_j < run.energy_start_j - 0.5 * run.line_energy_start_j,
        "the jolt's energy was not damped: {} of {} ({} in the lines)",
        run.energy_end_j,
        run.energy_start_j,
        run.line_energy_start_j
    );
    assert!(
        run.max_radius_error_m < 0.05,
        "radius swung {} m",
        run.max_radius_error_m
    );
}
