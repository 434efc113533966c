//! How fast the three tethers integrate: a spinning triangle of 42 kg simulators on 1 m of
//! radius, the rig's element length (about 60 masses a tether here), the reels paying out
//! and in slowly, 60 s of simulated time at the plant's 1 ms step. Prints the median of several runs in ms per
//! simulated second, and the masses, events and unconverged steps seen.
//!
//! `cargo bench -p sim-backend --bench tether`

use sim_backend::tether::{BodyKinematics, TetherSet};
use std::path::Path;
use std::time::Instant;

const DT_S: f64 = 1e-3;
const SIMULATED_S: f64 = 60.0;
const MASS_KG: f64 = 42.0;
const INERTIA_KG_M2: f64 = 2.3;

fn advance(b: &mut BodyKinematics, force: [f64; 2], torque: f64) {
    for ((x, v), f) in b.position_m.iter_mut().zip(&mut b.velocity_m_s).zip(force) {
        let a = f / MASS_KG;
        *x += *v * DT_S + 0.5 * a * DT_S * DT_S;
        *v += a * DT_S;
    }
    let alpha = torque / INERTIA_KG_M2;
    b.heading_rad += b.rate_rad_s * DT_S + 0.5 * alpha * DT_S * DT_S;
    b.rate_rad_s += alpha * DT_S;
}

fn main() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/rig.toml");
    let model = match testbed_config::load_rig(&path) {
        Ok((rig, _)) => match rig.tether {
            Some(t) => t,
            None => {
                eprintln!("rig.toml has no [tether]");
                std::process::exit(1);
            }
        },
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    };
    let (d, w) = (1.0, 0.3);
    let start: [BodyKinematics; 3] = std::array::from_fn(|j| {
        let angle = std::f64::consts::TAU * j as f64 / 3.0;
        let (s, c) = angle.sin_cos();
        BodyKinematics {
            position_m: [2.5 + d * c, 1.5 + d * s],
            velocity_m_s: [-w * d * s, w * d * c],
            heading_rad: angle,
            rate_rad_s: w,
        }
    });
    let point = |b: &BodyKinematics, a: [f64; 2]| {
        let (s, c) = b.heading_rad.sin_cos();
        [
            b.position_m[0] + c * a[0] - s * a[1],
            b.position_m[1] + s * a[0] + c * a[1],
        ]
    };
    let (p, q) = (
        point(&start[0], model.out_attach_m),
        point(&start[1], model.in_attach_m),
    );
    let span = (q[0] - p[0]).hypot(q[1] - p[1]);
    let tension = MASS_KG * w * w * d / 3f64.sqrt();
    let length = span / (1.0 + tension / model.axial_stiffness_n());

    let mut times = Vec::new();
    let mut summary = String::new();
    for _ in 0..5 {
        let mut bodies = start;
        let Ok(mut set) = TetherSet::new(&model, &bodies, [length; 3]) else {
            eprintln!("the tethers did not build");
            std::process::exit(1);
        };
        let masses_at_start = set.readout(0).map_or(0, |r| r.masses);
        let steps = (SIMULATED_S / DT_S).round() as usize;
        let began = Instant::now();
        for i in 0..steps {
            let t = i as f64 * DT_S;
            // +-0.1 m of pay-out on a 20 s period: masses are released and absorbed.
            let rate = 0.03 * (std::f64::consts::TAU * t / 20.0).sin();
            let loads = match set.step(DT_S, &bodies, [rate; 3]) {
                Ok(l) => l,
                Err(e) => {
                    eprintln!("step {i}: {e}");
                    std::process::exit(1);
                }
            };
            for (b, l) in bodies.iter_mut().zip(&loads) {
                let (f, tau) = l.wrench_over(DT_S);
                advance(b, f, tau);
            }
        }
        times.push(began.elapsed().as_secs_f64());
        let r: Vec<_> = (0..3).filter_map(|j| set.readout(j)).collect();
        summary = format!(
            "masses per tether at start {masses_at_start}, events {}, unconverged steps {}, \
             outer tension {:.3} N (Eq. 40: {tension:.3} N)",
            r.iter().map(|r| r.releases + r.absorbs).sum::<u64>(),
            r.iter().map(|r| r.unconverged_steps).sum::<u64>(),
            r[0].outer_tension_n,
        );
    }
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    println!(
        "tethers, 3 x lumped lines, {SIMULATED_S} s at 1 ms: median {:.1} ms ({:.2} ms per \
         simulated second, {:.0}x real time) over {} runs",
        median * 1e3,
        median * 1e3 / SIMULATED_S,
        SIMULATED_S / median,
        times.len()
    );
    println!("{summary}");
}
