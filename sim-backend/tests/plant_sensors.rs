//! Sensor models: gyro noise matches the angle random walk, quantisation shows, the turn-on
//! bias has its configured spread; camera fixes arrive the latency after capture, at the
//! frame rate, with the configured noise and dropout fraction.

mod plant_support;

use plant_support::{MS, equal_delays, pulse, quiet};
use rig_api::{PoseFix, Timestamp};
use sim_backend::plant::Plant;

fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (n - 1.0);
    (mean, var.sqrt())
}

#[test]
fn gyro_rate_noise_matches_the_angle_random_walk() {
    let l = quiet(2.5, 1.5, 0.0);
    let g = &l.rig.gyro;
    let mut world = Plant::new(&l).expect("world builds");
    let dt_s = 1.0 / g.sample_rate_hz;
    let mut rates = Vec::new();
    let mut last_counter = 0;
    let mut last_time = Timestamp::ZERO;
    for k in 1..=30_000_u64 {
        world.advance_to(Timestamp::from_secs_f64(k as f64 * dt_s));
        let s = world.take_gyro(1).expect("a sample every period");
        assert_eq!(s.counter, last_counter + 1, "no sample skipped");
        assert!(s.time > last_time);
        last_counter = s.counter;
        last_time = s.time;
        rates.push(s.rate_rad_s);
    }
    assert!(world.take_gyro(1).is_none(), "taken samples are gone");
    let (mean, std) = mean_std(&rates);
    // ARW in deg/sqrt(h) -> rad/sqrt(s), then per-sample rate noise sigma = ARW / sqrt(dt).
    let arw = g.angle_random_walk_deg_per_sqrt_h.to_radians() / 60.0;
    let want = arw / dt_s.sqrt();
    assert!(
        (std / want - 1.0).abs() < 0.03,
        "rate noise {std} rad/s vs {want}"
    );
    // The mean is the bias (turn-on plus a small walk), which is far below the noise.
    let bias = world.gyro_bias_rad_s(1).expect("sim");
    assert!((mean - bias).abs() < 5.0 * want / (rates.len() as f64).sqrt() + 1e-6);
}

#[test]
fn gyro_turn_on_bias_spread_matches_the_configuration() {
    let mut l = quiet(2.5, 1.5, 0.0);
    let sigma = l.rig.gyro.turn_on_bias_deg_per_h.to_radians() / 3600.0;
    let biases: Vec<f64> = (0..400_u64)
        .map(|seed| {
            l.scenario.seed = seed;
            Plant::new(&l)
                .expect("world builds")
                .gyro_bias_rad_s(1)
                .expect("sim")
        })
        .collect();
    let (mean, std) = mean_std(&biases);
    assert!(
        (std / sigma - 1.0).abs() < 0.15,
        "turn-on bias spread {std} vs {sigma}"
    );
    assert!(mean.abs() < 4.0 * sigma / 20.0);
}

#[test]
fn gyro_quantisation_is_visible_and_heading_keeps_the_remainder() {
    let mut l = quiet(2.5, 1.5, 0.0);
    equal_delays(&mut l);
    let g = &mut l.rig.gyro;
    g.angle_random_walk_deg_per_sqrt_h = 0.0;
    g.bias_walk_deg_per_h_per_sqrt_h = 0.0;
    g.turn_on_bias_deg_per_h = 0.0;
    g.rate_quantum_deg_s = 0.05;
    let q = g.rate_quantum_deg_s.to_radians();
    let mut world = Plant::new(&l).expect("world builds");
    // Spin up with the T1/T4 torque pair, then coast at a steady rate.
    world
        .apply_valves(1, &pulse(0, 0, &[0, 3], 60))
        .expect("ok");
    world.advance_to(Timestamp(100 * MS));
    world.take_gyro(1);
    let true_rate = world.truth(1).expect("sim").rate_rad_s;
    let mut distinct = Vec::new();
    for k in 1..=100_u64 {
        world.advance_to(Timestamp(100 * MS + k * 10 * MS));
        let s = world.take_gyro(1).expect("sample");
        let counts = s.rate_rad_s / q;
        assert!(
            (counts - counts.round()).abs() < 1e-9,
            "rate is a whole number of counts"
        );
        assert!((s.rate_rad_s - true_rate).abs() <= 0.5 * q + 1e-12);
        if !distinct.contains(&s.rate_rad_s.to_bits()) {
            distinct.push(s.rate_rad_s.to_bits());
        }
        let truth = world.truth(1).expect("sim").heading_rad;
        assert!(
            (s.heading_rad - truth).abs() < 1e-9,
            "heading is not quantised"
        );
    }
    assert!(
        (true_rate / q - (true_rate / q).round()).abs() > 0.01,
        "the true rate falls between counts, so quantisation shows"
    );
    assert_eq!(distinct.len(), 1, "a steady rate reads as one count value");
}

/// Step the world 1 ms at a time, recording each fix with the time it was first seen.
fn collect_fixes(world: &mut Plant, seconds: u64) -> Vec<(Timestamp, PoseFix)> {
    let mut seen = Vec::new();
    for k in 1..=seconds * 1000 {
        let now = Timestamp(k * MS);
        world.advance_to(now);
        while let Some(fix) = world.take_fix(1) {
            seen.push((now, fix));
        }
    }
    seen
}

#[test]
fn camera_fixes_arrive_latency_after_capture_at_the_frame_rate() {
    let l = quiet(2.5, 1.5, 20.0);
    let cam = &l.rig.camera;
    let latency_ns = (cam.latency_ms * 1e6).round() as u64;
    let mut world = Plant::new(&l).expect("world builds");
    let seen = collect_fixes(&mut world, 60);
    let period_s = 1.0 / cam.rate_hz;
    for (arrived, fix) in &seen {
        let due = fix.capture_time.as_nanos() + latency_ns;
        assert!(arrived.as_nanos() >= due, "a fix is never early");
        assert!(
            arrived.as_nanos() < due + MS,
            "and is taken the first step it is there"
        );
        let frame = fix.capture_time.as_secs_f64() / period_s;
        assert!(
            (frame - frame.round()).abs() < 1e-6,
            "captured on a frame time"
        );
        assert_eq!(fix.sigma_pos_m, cam.position_noise_m);
        assert!((fix.sigma_heading_rad - cam.heading_noise_deg.to_radians()).abs() < 1e-15);
    }
    let stats = world.sensor_stats(1).expect("sim");
    assert_eq!(
        stats.fixes_captured,
        60 * cam.rate_hz as u64 + 1,
        "frames 0..=1800"
    );
    // Frames still in flight at the end are neither seen nor dropped.
    let in_flight = stats.fixes_captured - stats.fixes_dropped - seen.len() as u64;
    assert!(in_flight <= (cam.latency_ms * 1e-3 * cam.rate_hz).ceil() as u64);
    for pair in seen.windows(2) {
        assert!(
            pair[0].1.capture_time < pair[1].1.capture_time,
            "oldest first"
        );
    }
}

#[test]
fn camera_noise_and_dropouts_match_the_configuration() {
    let mut l = quiet(2.5, 1.5, 179.5);
    l.rig.camera.dropout_probability = 0.2;
    let cam = l.rig.camera.clone();
    let mut world = Plant::new(&l).expect("world builds");
    let seen = collect_fixes(&mut world, 600);
    let truth = world.truth(1).expect("sim");
    let dx: Vec<f64> = seen.iter().map(|(_, f)| f.x_m - truth.x_m).collect();
    let dy: Vec<f64> = seen.iter().map(|(_, f)| f.y_m - truth.y_m).collect();
    let dh: Vec<f64> = seen
        .iter()
        .map(|(_, f)| {
            // Heading is reported wrapped to [-pi, pi): compare modulo a turn.
            let d = f.heading_rad - truth.heading_rad;
            (d + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
        })
        .collect();
    for (name, v, sigma) in [
        ("x", &dx, cam.position_noise_m),
        ("y", &dy, cam.position_noise_m),
        ("heading", &dh, cam.heading_noise_deg.to_radians()),
    ] {
        let (mean, std) = mean_std(v);
        assert!(
            (std / sigma - 1.0).abs() < 0.04,
            "{name} noise {std} vs {sigma}"
        );
        assert!(
            mean.abs() < 4.0 * sigma / (v.len() as f64).sqrt(),
            "{name} bias {mean}"
        );
    }
    assert!(
        seen.iter()
            .all(|(_, f)| (-std::f64::consts::PI..std::f64::consts::PI).contains(&f.heading_rad))
    );
    let stats = world.sensor_stats(1).expect("sim");
    let n = stats.fixes_captured as f64;
    let p = cam.dropout_probability;
    let sd = (n * p * (1.0 - p)).sqrt();
    assert!(
        (stats.fixes_dropped as f64 - n * p).abs() < 4.0 * sd,
        "{} of {n} dropped, expected {}",
        stats.fixes_dropped,
        n * p
    );
}

#[test]
fn gyro_heading_drifts_as_bias_times_time_plus_the_angle_random_walk() {
    let mut l = quiet(2.5, 1.5, 10.0);
    l.rig.gyro.rate_quantum_deg_s = 0.0;
    let arw = l.rig.gyro.angle_random_walk_deg_per_sqrt_h.to_radians() / 60.0;
    let t_s = 100.0;
    // Remove each run's own bias ramp (known from the truth) and look at what is left.
    let residuals: Vec<f64> = (0..300_u64)
        .map(|seed| {
            l.scenario.seed = seed;
            let mut world = Plant::new(&l).expect("world builds");
            let bias0 = world.gyro_bias_rad_s(1).expect("sim");
            world.advance_to(Timestamp::from_secs_f64(t_s));
            let g = world.take_gyro(1).expect("sample");
            let truth = world.truth(1).expect("sim").heading_rad;
            g.heading_rad - truth - bias0 * t_s
        })
        .collect();
    let (mean, std) = mean_std(&residuals);
    // The bias walk adds far less than the ARW over 100 s, so the spread is ARW * sqrt(t).
    let want = arw * t_s.sqrt();
    assert!(
        (std / want - 1.0).abs() < 0.15,
        "heading walk {std} rad vs {want}"
    );
    assert!(mean.abs() < 4.0 * want / (residuals.len() as f64).sqrt());
}
