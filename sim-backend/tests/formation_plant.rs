//! The formation's tethers and reels inside the plant: three simulators spinning on lines at
//! their equilibrium tension (Eq. 40, with the rig's corner attachments) keep their radius and
//! spin with no thruster firing, and the reels read the line's tension.

use rig_api::Timestamp;
use sim_backend::world::SimWorld;
use std::path::PathBuf;

const CENTRE_M: [f64; 2] = [2.5, 1.5];
const RADIUS_M: f64 = 0.9;
const SPIN_RAD_S: f64 = 0.3;

fn scenario() -> testbed_config::LoadedScenario {
    let path =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/paper-orbit.toml");
    let mut loaded = testbed_config::load_scenario(&path).expect("scenario loads");
    // Without drag and tilt nothing but the lines acts: the spin must then hold by itself.
    loaded.rig.plant.linear_drag_n_per_m_s = 0.0;
    loaded.rig.plant.angular_drag_nm_per_rad_s = 0.0;
    loaded.rig.plant.floor_tilt_mrad = [0.0, 0.0];
    for (j, sim) in loaded.scenario.simulators.iter_mut().enumerate() {
        let angle = std::f64::consts::TAU * j as f64 / 3.0;
        sim.initial.x_m = CENTRE_M[0] + RADIUS_M * angle.cos();
        sim.initial.y_m = CENTRE_M[1] + RADIUS_M * angle.sin();
        sim.initial.heading_deg = angle.to_degrees();
    }
    loaded
}

#[test]
fn three_simulators_at_equilibrium_tension_spin_and_hold_their_radius_without_thrust() {
    let loaded = scenario();
    let rig = &loaded.rig;
    let model = rig.tether.clone().expect("rig has [tether]");
    let reel_rig = rig.reel.clone().expect("rig has [reel]");
    let reel_gains = loaded.gains.reel.clone().expect("gains have [reel]");
    let ids: Vec<u8> = loaded.scenario.simulators.iter().map(|s| s.id).collect();
    let slots = [ids[0], ids[1], ids[2]];
    let mut world = SimWorld::new(&loaded).expect("world builds");

    // The reel exit on one body and the tie point on the next are mirror images about the
    // bisector between them, so each line runs parallel to the triangle's side, 30 deg off
    // the inward radial: two lines give the centripetal M w^2 d at Eq. 40's
    // T = M w^2 d / sqrt(3), whatever the attachments.
    let mass = rig.body.mass_kg;
    let tension = mass * SPIN_RAD_S * SPIN_RAD_S * RADIUS_M / 3f64.sqrt();
    let attach = |angle: f64, a: [f64; 2]| {
        let (s, c) = angle.sin_cos();
        [
            CENTRE_M[0] + RADIUS_M * c + c * a[0] - s * a[1],
            CENTRE_M[1] + RADIUS_M * s + s * a[0] + c * a[1],
        ]
    };
    let (p, q) = (
        attach(0.0, model.out_attach_m),
        attach(std::f64::consts::TAU / 3.0, model.in_attach_m),
    );
    let span = (q[0] - p[0]).hypot(q[1] - p[1]);
    let ea = model.youngs_modulus_n_per_mm2 * model.cross_section_mm2;
    let length = span / (1.0 + tension / ea);

    for (j, id) in slots.iter().enumerate() {
        let angle = std::f64::consts::TAU * j as f64 / 3.0;
        let (s, c) = angle.sin_cos();
        let v = SPIN_RAD_S * RADIUS_M;
        assert!(
            world
                .plant_mut()
                .set_body_motion(*id, -v * s, v * c, SPIN_RAD_S)
        );
    }
    world
        .attach_tethers(
            &model,
            &reel_rig,
            &reel_gains,
            slots,
            [length; 3],
            7,
            sim_backend::world::ReelHosting::InProcess,
        )
        .expect("tethers attach");

    let mut worst_radius_m: f64 = 0.0;
    let mut worst_tension_rel: f64 = 0.0;
    let steps = 20_000u64; // 20 s, three quarters of a turn at 0.3 rad/s
    for k in 1..=steps {
        world.advance_to(Timestamp(k * 1_000_000));
        if k % 100 != 0 {
            continue;
        }
        for (j, id) in slots.iter().enumerate() {
            let t = world.plant().truth(*id).expect("simulator");
            let r = (t.x_m - CENTRE_M[0]).hypot(t.y_m - CENTRE_M[1]);
            worst_radius_m = worst_radius_m.max((r - RADIUS_M).abs());
            let line = world
                .formation()
                .and_then(|f| f.tether_readout(j))
                .expect("tether");
            // Past the first second the lines' own release transient has died away.
            if k > 1000 {
                worst_tension_rel =
                    worst_tension_rel.max((line.outer_tension_n - tension).abs() / tension);
            }
        }
    }
    let formation = world.formation().expect("tethers tied on");
    assert!(formation.failure().is_none());
    assert!(
        worst_radius_m < 0.001,
        "radius wandered {worst_radius_m} m from {RADIUS_M} m"
    );
    assert!(
        worst_tension_rel < 0.02,
        "tension strayed {:.1} % from the equilibrium {tension:.3} N",
        worst_tension_rel * 100.0
    );
    for (j, id) in slots.iter().enumerate() {
        let t = world.plant().truth(*id).expect("simulator");
        assert!(
            (t.rate_rad_s - SPIN_RAD_S).abs() < 0.01 * SPIN_RAD_S,
            "simulator {id} turns at {} rad/s",
            t.rate_rad_s
        );
        assert_eq!(formation.slack_events(j), 0);
        assert_eq!(world.plant().stats(*id).expect("stats").impulse_n_s, 0.0);
        // The reel's gauges see the line: its measured outer tension is near the truth.
        let reel = formation.reel_truth(j).expect("reel");
        assert!(
            (reel.outer_tension_n - tension).abs() < 0.05 * tension,
            "reel {j} outer tension {} N",
            reel.outer_tension_n
        );
        assert!(
            (reel.length_m - length).abs() < 0.01,
            "reel {j} length moved"
        );
    }
}

#[test]
fn a_world_without_tethers_reports_none() {
    let loaded = scenario();
    let world = SimWorld::new(&loaded).expect("world builds");
    assert!(world.formation().is_none());
}
