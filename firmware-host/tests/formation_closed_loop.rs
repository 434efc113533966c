//! Formation mode in closed loop on one simulator: a rigid body on the floor, held on its
//! circle by an ideal tether (a radial spring-damper to the structure's centre that carries
//! the centripetal load), flown by the thrusters the software commands. It starts behind its
//! slot and turned away from the profile's heading; Eq. 37 and 38 must bring it onto the slot
//! and hold it there.

mod common;

use common::{CENTRE_M, RADIUS_M, SPIN_RAD_S, slot_one};
use firmware_host::control::body_to_floor;
use firmware_host::{FlightSoftware, Mode};
use rig_api::planar::wrap_angle;
use rig_api::{GyroSample, PoseFix, ReelState, Timestamp};

const CYCLE_NS: u64 = 60_000_000;
/// Plant integration steps per control cycle.
const SUBSTEPS: u32 = 60;
/// The ideal tether's radial stiffness and damping (stiff against the thrust, well damped).
const TETHER_STIFFNESS_N_PER_M: f64 = 400.0;
const TETHER_DAMPING_N_S_PER_M: f64 = 120.0;

struct Body {
    p: [f64; 2],
    v: [f64; 2],
    heading: f64,
    rate: f64,
}

/// The ideal tether's pull toward the centre, N: the equilibrium load plus a spring-damper on
/// the radius.
fn tether_pull_n(body: &Body, mass: f64) -> f64 {
    let r = [body.p[0] - CENTRE_M[0], body.p[1] - CENTRE_M[1]];
    let dist = r[0].hypot(r[1]);
    let radial_speed = (body.v[0] * r[0] + body.v[1] * r[1]) / dist;
    (mass * SPIN_RAD_S * SPIN_RAD_S * RADIUS_M
        + TETHER_STIFFNESS_N_PER_M * (dist - RADIUS_M)
        + TETHER_DAMPING_N_S_PER_M * radial_speed)
        .max(0.0)
}

#[test]
fn a_simulator_behind_its_slot_catches_up_and_holds_it() {
    // The plant below gives the body the force the valve schedule commands: valves that
    // open and close alike, so the software's model of their delays agrees with it.
    let mut rig = common::rig();
    for t in &mut rig.thrusters {
        t.close_delay_ms = t.open_delay_ms;
    }
    let mass = rig.body.mass_kg;
    let inertia = rig.body.inertia_kg_m2;
    let mut fsw = FlightSoftware::formation(&rig, &common::gains(), 1, common::circle(90.0, 0.0))
        .expect("arms");

    // 0.1 rad (8 cm) behind the slot, 20 deg off its heading, moving with the spin.
    let start = -0.1f64;
    let (s, c) = start.sin_cos();
    let mut body = Body {
        p: [CENTRE_M[0] + RADIUS_M * c, CENTRE_M[1] + RADIUS_M * s],
        v: [-SPIN_RAD_S * RADIUS_M * s, SPIN_RAD_S * RADIUS_M * c],
        heading: start - 20f64.to_radians(),
        rate: SPIN_RAD_S,
    };

    let (mut late_sq, mut late_n, mut late_heading_max) = (0.0, 0, 0.0f64);
    let mut theta_at_20_s = f64::NAN;
    let cycles = 80_000_000_000 / CYCLE_NS; // 80 s
    for cycle in 0..cycles {
        let now = Timestamp(cycle * CYCLE_NS);
        fsw.on_gyro(GyroSample {
            time: now,
            counter: cycle as u32,
            rate_rad_s: body.rate,
            heading_rad: body.heading,
        });
        fsw.on_fix(PoseFix {
            simulator: 1,
            capture_time: now,
            x_m: body.p[0],
            y_m: body.p[1],
            heading_rad: body.heading,
            sigma_pos_m: 0.001,
            sigma_heading_rad: 0.005,
        });
        // The reel, as the software sees it: the profile's length (the ideal tether carries
        // the load) and the tension that pulls the body, measured every cycle so the reel
        // timeout stays quiet. The software takes the measured tension for the lines' pull
        // (sqrt(3) of it toward the centre, Eq. 40), so the measurement is the pull this
        // plant gives, not the tension it was told.
        let sample = fsw
            .profile()
            .expect("formation")
            .sample_at(now.as_secs_f64());
        fsw.on_reel_state(ReelState {
            time: now,
            outer_tension_n: tether_pull_n(&body, mass) / 3f64.sqrt(),
            inner_tension_n: 0.5,
            length_m: sample.tether_length_m,
            rate_m_s: sample.tether_rate_m_s,
            faults: 0,
        });
        let t = fsw.run_cycle(cycle, now, false);
        assert_eq!(t.mode, Mode::Running, "cycle {cycle}: {:?}", t.safe_reason);
        let force = body_to_floor([t.delivered.fx_n, t.delivered.fy_n], body.heading);
        let torque = t.delivered.torque_nm;

        let dt = CYCLE_NS as f64 * 1e-9 / f64::from(SUBSTEPS);
        for _ in 0..SUBSTEPS {
            let r = [body.p[0] - CENTRE_M[0], body.p[1] - CENTRE_M[1]];
            let dist = r[0].hypot(r[1]);
            let unit = [r[0] / dist, r[1] / dist];
            let pull = tether_pull_n(&body, mass);
            for k in 0..2 {
                body.v[k] += (force[k] - pull * unit[k]) / mass * dt;
                body.p[k] += body.v[k] * dt;
            }
            body.rate += torque / inertia * dt;
            body.heading += body.rate * dt;
        }

        // The plant has been stepped to the end of the cycle.
        let t_s = (now.as_nanos() + CYCLE_NS) as f64 * 1e-9;
        let (slot_angle, _, _) = slot_one(t_s);
        let angle = (body.p[1] - CENTRE_M[1]).atan2(body.p[0] - CENTRE_M[0]);
        let theta = wrap_angle(slot_angle - angle);
        if cycle == 20_000_000_000 / CYCLE_NS {
            theta_at_20_s = theta;
        }
        if t_s >= 40.0 {
            late_sq += theta * theta;
            late_n += 1;
            let heading_err = wrap_angle(body.heading - slot_angle);
            late_heading_max = late_heading_max.max(heading_err.abs());
        }
    }
    let late_rms = (late_sq / f64::from(late_n)).sqrt();
    eprintln!(
        "theta at 20 s {theta_at_20_s:.2e} rad, rms over 40-80 s {late_rms:.2e} rad, \
         max heading error over 40-80 s {late_heading_max:.2e} rad"
    );
    assert!(theta_at_20_s.abs() < 0.005, "caught up: {theta_at_20_s}");
    // Without the tethers' pull in the estimator's model the filter lags the circle and
    // theta settles near 9e-4 rad; with it, under a third of that.
    assert!(late_rms < 5e-4, "held the slot: theta rms {late_rms} rad");
    assert!(
        late_heading_max < 0.5f64.to_radians(),
        "held the heading: {late_heading_max} rad"
    );
}
