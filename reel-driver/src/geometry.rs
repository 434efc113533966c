//! Spool geometry: tether length from the encoder, with the spool radius growing as it winds.
//!
//! The radius grows linearly with the wound length, r(w) = r0 + g w (a level-wound spool,
//! averaged over a layer). Winding dθ turns adds dw = r dθ, so from w0 at θ = 0,
//! w(θ) = w0 + (r(w0)/g) (exp(g θ) - 1), which tends to w0 + r(w0) θ as g -> 0.

use testbed_config::reel::ReelRig;

/// Tether wound on the spool at a spool angle (rad, positive winding in), m.
pub fn wound_length_m(rig: &ReelRig, spool_angle_rad: f64) -> f64 {
    let g = rig.spool_growth_m_per_m;
    let r_start = spool_radius_m(rig, rig.wound_at_zero_count_m);
    let x = g * spool_angle_rad;
    let added = if x.abs() < 1e-9 {
        r_start * spool_angle_rad
    } else {
        r_start / g * x.exp_m1()
    };
    (rig.wound_at_zero_count_m + added).max(0.0)
}

/// Spool radius with `wound_m` of tether on it, m.
pub fn spool_radius_m(rig: &ReelRig, wound_m: f64) -> f64 {
    rig.spool_core_radius_m + rig.spool_growth_m_per_m * wound_m.max(0.0)
}

/// Spool angle for an encoder count, rad.
pub fn spool_angle_rad(rig: &ReelRig, count: i32) -> f64 {
    f64::from(count) * std::f64::consts::TAU / rig.encoder_counts_per_rev
}

/// Deployed length for an encoder count, m.
pub fn deployed_length_m(rig: &ReelRig, count: i32) -> f64 {
    rig.tether_total_length_m - wound_length_m(rig, spool_angle_rad(rig, count))
}
