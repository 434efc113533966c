//! The tethers wired to the simulated plant as the runner wires them: three simulators at
//! rest in a triangle on stretched lines, the plant integrating the bodies under the pull.

mod tether_support;

use rig_api::Timestamp;
use sim_backend::plant::Plant;
use sim_backend::tether::{BodyKinematics, TetherSet};
use std::path::PathBuf;
use tether_support::model;

#[test]
fn lines_pull_the_plant_bodies_together_and_keep_their_momentum() {
    let path =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/paper-orbit.toml");
    let mut loaded = testbed_config::load_scenario(&path).expect("scenario loads");
    loaded.rig.plant.linear_drag_n_per_m_s = 0.0;
    loaded.rig.plant.angular_drag_nm_per_rad_s = 0.0;
    loaded.rig.plant.floor_tilt_mrad = [0.0, 0.0];
    let (centre, d) = ([2.5, 1.5], 0.9);
    for (j, sim) in loaded.scenario.simulators.iter_mut().enumerate() {
        let angle = std::f64::consts::TAU * j as f64 / 3.0;
        sim.initial.x_m = centre[0] + d * angle.cos();
        sim.initial.y_m = centre[1] + d * angle.sin();
        sim.initial.heading_deg = angle.to_degrees();
    }
    let ids: Vec<u8> = loaded.scenario.simulators.iter().map(|s| s.id).collect();
    let mut world = Plant::new(&loaded).expect("world builds");
    let truth = |world: &Plant| -> [BodyKinematics; 3] {
        std::array::from_fn(|j| world.truth(ids[j]).expect("simulator").kinematics())
    };
    let m = model();
    let bodies = truth(&world);
    let span = {
        let b = |j: usize, a: [f64; 2]| {
            let (s, c) = bodies[j].heading_rad.sin_cos();
            [
                bodies[j].position_m[0] + c * a[0] - s * a[1],
                bodies[j].position_m[1] + s * a[0] + c * a[1],
            ]
        };
        let (p, q) = (b(0, m.out_attach_m), b(1, m.in_attach_m));
        (q[0] - p[0]).hypot(q[1] - p[1])
    };
    let length = span / (1.0 + 2.0 / m.axial_stiffness_n());
    let mut set = TetherSet::new(&m, &bodies, [length; 3]).expect("tethers build");
    let elastic_start = set.energy_j();
    let inertia = loaded.rig.body.inertia_kg_m2;
    let dt = 1e-3;
    let mass = loaded.rig.body.mass_kg;
    let mut max_momentum: f64 = 0.0;
    let mut min_radius = d;
    for step in 1..=3000_u64 {
        let bodies = truth(&world);
        let loads = set.step(dt, &bodies, [0.0; 3]).expect("steps");
        for (j, load) in loads.iter().enumerate() {
            let (f, tau) = load.wrench_over(dt);
            assert!(world.set_external_wrench(ids[j], f[0], f[1], tau));
        }
        world.advance_to(Timestamp(step * 1_000_000));
        let now = truth(&world);
        let p = now.iter().fold([0.0; 2], |acc, b| {
            [
                acc[0] + mass * b.velocity_m_s[0],
                acc[1] + mass * b.velocity_m_s[1],
            ]
        });
        max_momentum = max_momentum.max(p[0].hypot(p[1]));
        for b in &now {
            let r = (b.position_m[0] - centre[0]).hypot(b.position_m[1] - centre[1]);
            min_radius = min_radius.min(r);
        }
    }
    // The lines' 2 N stretch (0.2 mm) springs the bodies inward; once slack they coast.
    // Their kinetic energy is what the lines held, less what the dampers took.
    let kinetic: f64 = truth(&world)
        .iter()
        .map(|b| {
            let v = b.velocity_m_s;
            0.5 * mass * (v[0] * v[0] + v[1] * v[1]) + 0.5 * inertia * b.rate_rad_s.powi(2)
        })
        .sum();
    assert!(
        kinetic < elastic_start && kinetic > 0.3 * elastic_start,
        "bodies have {kinetic} J of the lines' {elastic_start} J"
    );
    assert!(
        min_radius < d - 0.003,
        "bodies moved in only to {min_radius} m"
    );
    // Internal forces: the bodies' total momentum stays at the line's own share, a few
    // grams' worth.
    assert!(
        max_momentum < 1e-3,
        "bodies' total momentum reached {max_momentum} N s"
    );
    for j in 0..3 {
        let r = set.readout(j).expect("tether");
        assert!(r.outer_tension_n.is_finite());
    }
}
