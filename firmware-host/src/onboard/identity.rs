//! What configuration this simulator flies, as the ground station compares it before `arm`:
//! hashes of the parts the three simulators must share, and the per-simulator calibrations
//! they may not.
//!
//! Shared (docs/safety.md): the plan (the profile's header less its per-simulator fields, and
//! the structure's centre, tether length, rate and tension at every sample), the rig's
//! `[timing]` and `[safety]`, and the gains' `[formation]` and `[reel.outer]` (the tether
//! outer loop). Each hash is FNV-1a (32 bit) of the part's canonical JSON, so a file edited
//! only in its comments or key order hashes the same. Calibrations (per-thruster thrusts,
//! strain-gauge offsets) differ by design and are only reported.

use guidance::profile::Profile;
use serde::Serialize;
use std::path::Path;
use testbed_config::{Gains, Rig};

/// One shared part: its short name, hash and the base name of the file it came from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SharedPart {
    /// `plan`, `rig` or `gains`.
    pub name: &'static str,
    /// FNV-1a of its canonical JSON.
    pub hash: u32,
    /// The file's base name, cut to 24 bytes.
    pub file: String,
}

/// The identity reported to the ground station.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Identity {
    /// The shared parts, `plan` (formation runs only), `rig`, `gains`.
    pub shared: Vec<SharedPart>,
    /// Calibrations: `T1`..`T8` thrust, N; `gaugeA`..`gaugeC` offset, counts.
    pub calibration: Vec<(String, f32)>,
}

/// FNV-1a, 32 bit.
pub fn fnv1a32(bytes: &[u8]) -> u32 {
    let mut h: u32 = 0x811c_9dc5;
    for b in bytes {
        h ^= u32::from(*b);
        h = h.wrapping_mul(0x0100_0193);
    }
    h
}

fn hash_of<T: Serialize>(value: &T) -> u32 {
    // Serialising plain config structs cannot fail; an empty hash would still differ from a
    // real one.
    fnv1a32(&serde_json::to_vec(value).unwrap_or_default())
}

fn base_name(path: &Path) -> String {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let mut cut: String = name.chars().filter(|c| !c.is_whitespace()).collect();
    while cut.len() > 24 {
        cut.pop();
    }
    if cut.is_empty() { "-".into() } else { cut }
}

#[derive(Serialize)]
struct PlanPart<'a> {
    deployment: &'a str,
    scenario: &'a str,
    step_ms: u32,
    samples: Vec<[f64; 6]>,
}

/// The hash of the plan a profile belongs to: the same for every simulator's profile of one
/// plan, different for another plan.
pub fn plan_hash(profile: &Profile) -> u32 {
    let h = &profile.header;
    hash_of(&PlanPart {
        deployment: &h.deployment,
        scenario: &h.scenario,
        step_ms: h.step_ms,
        samples: profile
            .samples
            .iter()
            .map(|s| {
                [
                    s.t_s,
                    s.centre_m[0],
                    s.centre_m[1],
                    s.tether_length_m,
                    s.tether_rate_m_s,
                    s.tension_n,
                ]
            })
            .collect(),
    })
}

/// This simulator's identity from what it loaded.
pub fn identity(
    rig: &Rig,
    rig_file: &Path,
    gains: &Gains,
    gains_file: &Path,
    profile: Option<(&Profile, &Path)>,
) -> Identity {
    let mut shared = Vec::new();
    if let Some((p, file)) = profile {
        shared.push(SharedPart {
            name: "plan",
            hash: plan_hash(p),
            file: base_name(file),
        });
    }
    shared.push(SharedPart {
        name: "rig",
        hash: hash_of(&(&rig.timing, &rig.safety)),
        file: base_name(rig_file),
    });
    shared.push(SharedPart {
        name: "gains",
        hash: hash_of(&(&gains.formation, gains.reel.as_ref().map(|r| &r.outer))),
        file: base_name(gains_file),
    });
    let mut calibration: Vec<(String, f32)> = rig
        .thrusters
        .iter()
        .map(|t| (t.name.clone(), t.thrust_n as f32))
        .collect();
    if let Some(reel) = &rig.reel {
        for (name, g) in [
            ("gaugeA", &reel.gauge_a),
            ("gaugeB", &reel.gauge_b),
            ("gaugeC", &reel.gauge_c),
        ] {
            calibration.push((name.to_string(), g.offset_counts as f32));
        }
    }
    Identity {
        shared,
        calibration,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn configs() -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs")
    }

    #[test]
    fn shared_parts_change_with_shared_numbers_and_not_with_calibrations() {
        let (rig, _) = testbed_config::load_rig(&configs().join("rig.toml")).expect("rig");
        let (gains, _) = testbed_config::load_gains(&configs().join("gains.toml")).expect("gains");
        let base = identity(
            &rig,
            Path::new("rig.toml"),
            &gains,
            Path::new("gains.toml"),
            None,
        );
        let hashes = |i: &Identity| i.shared.iter().map(|p| p.hash).collect::<Vec<_>>();

        let mut calibrated = rig.clone();
        calibrated.thrusters[0].thrust_n *= 1.05;
        let same = identity(
            &calibrated,
            Path::new("rig.toml"),
            &gains,
            Path::new("gains.toml"),
            None,
        );
        assert_eq!(hashes(&base), hashes(&same), "a calibration is not shared");
        assert_ne!(base.calibration, same.calibration, "but it is reported");

        let mut other = gains.clone();
        if let Some(r) = other.reel.as_mut() {
            r.outer.k_l_n_per_m *= 2.0;
        }
        let differs = identity(
            &rig,
            Path::new("rig.toml"),
            &other,
            Path::new("g2.toml"),
            None,
        );
        assert_eq!(base.shared[0].hash, differs.shared[0].hash, "rig the same");
        assert_ne!(base.shared[1].hash, differs.shared[1].hash, "gains differ");
        assert_eq!(differs.shared[1].file, "g2.toml");

        let mut safety = rig.clone();
        safety.safety.fix_timeout_ms += 1.0;
        let differs = identity(
            &safety,
            Path::new("r.toml"),
            &gains,
            Path::new("g.toml"),
            None,
        );
        assert_ne!(
            base.shared[0].hash, differs.shared[0].hash,
            "safety is shared"
        );
    }
}
