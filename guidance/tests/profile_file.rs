//! The profile file: written by the planner, read back exactly, and refused with a clear
//! error when it does not fit the simulator or the rig.

use guidance::plan::plan;
use guidance::profile::{ProfileError, load_profile, parse_profile, write_profile};
use std::path::{Path, PathBuf};

fn configs() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs")
}

/// A floor-sized deployment: the paper-orbit file with a formation that fits the floor.
fn floor_scenario(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(configs().join("scenarios/paper-orbit.toml")).expect("read");
    let text = text
        .replace(
            "rig = \"../rig.toml\"",
            &format!("rig = {:?}", configs().join("rig.toml")),
        )
        .replace(
            "gains = \"../gains.toml\"",
            &format!("gains = {:?}", configs().join("gains.toml")),
        )
        .replace("duration_s = 1000.0", "duration_s = 120.0")
        .replace("centre_m = [0.0, 0.0]", "centre_m = [2.5, 1.5]")
        .replace("r0_m = 1.0 ", "r0_m = 0.6 ")
        .replace("lambda_end = 20.0", "lambda_end = 1.5")
        .replace("spin_start_rad_s = 0.2", "spin_start_rad_s = 0.3")
        .replace("spin_end_rad_s = 0.04", "spin_end_rad_s = 0.15")
        .replace("mass_kg = 50.0", "mass_kg = 42.0")
        .replace("inertia_kg_m2 = 2.083", "inertia_kg_m2 = 2.3")
        .replace("t_sd_s = 10.0", "t_sd_s = 5.0")
        .replace("t1_s = 15.0", "t1_s = 10.0")
        .replace("t2_s = 615.0", "t2_s = 70.0")
        .replace("t_ed_s = 715.0", "t_ed_s = 80.0")
        .replace("t_sa_s = 725.0", "t_sa_s = 85.0")
        .replace("t3_s = 775.0", "t3_s = 90.0")
        .replace("t4_s = 875.0", "t4_s = 95.0")
        .replace("t_ea_s = 925.0", "t_ea_s = 100.0");
    let path = dir.join("floor.toml");
    std::fs::write(&path, text).expect("write");
    path
}

fn floor_rig() -> testbed_config::Rig {
    testbed_config::load_rig(&configs().join("rig.toml"))
        .expect("rig")
        .0
}

fn floor_profile_text(dir: &Path, slot: usize) -> String {
    let loaded = testbed_config::load_scenario(&floor_scenario(dir)).expect("scenario loads");
    let p = plan(&loaded, None).expect("plans");
    write_profile(&p.simulators[slot].header, &p.simulators[slot].samples)
}

#[test]
fn a_written_profile_reads_back_bit_for_bit_and_passes_its_checks() {
    let dir = tempfile::tempdir().expect("tempdir");
    let loaded = testbed_config::load_scenario(&floor_scenario(dir.path())).expect("loads");
    let p = plan(&loaded, None).expect("plans");
    let sim = &p.simulators[1];
    let text = write_profile(&sim.header, &sim.samples);
    let file = dir.path().join("profile-sim2.csv");
    std::fs::write(&file, &text).expect("write");
    let back = load_profile(&file, 2, &floor_rig()).expect("loads and checks");
    assert_eq!(back.header, sim.header);
    assert_eq!(back.samples, sim.samples);
    assert_eq!(back.header.next_simulator_id, 3);
    // Interpolation halfway between two samples, and held past the ends.
    let (a, b) = (back.samples[100], back.samples[101]);
    let mid = back.sample_at((a.t_s + b.t_s) / 2.0);
    assert!((mid.position_m[0] - (a.position_m[0] + b.position_m[0]) / 2.0).abs() < 1e-12);
    assert!((mid.tension_n - (a.tension_n + b.tension_n) / 2.0).abs() < 1e-12);
    assert_eq!(back.sample_at(-1.0), back.samples[0]);
    assert_eq!(back.sample_at(1e6), *back.samples.last().expect("rows"));
    assert_eq!(back.sample_at(a.t_s), a);
}

fn refused(text: &str, id: u8) -> ProfileError {
    let profile = parse_profile(text);
    match profile {
        Err(e) => e,
        Ok(p) => p.check_for(id, &floor_rig()).expect_err("must be refused"),
    }
}

/// Replace the `n`-th data row (0-based) with `row`.
fn with_row(text: &str, n: usize, row: &str) -> String {
    let header_lines = text.lines().take_while(|l| !l.starts_with("t_s,")).count() + 1;
    text.lines()
        .enumerate()
        .map(|(i, l)| {
            if i == header_lines + n {
                row.to_string()
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n")
}

fn row(text: &str, n: usize) -> Vec<String> {
    let header_lines = text.lines().take_while(|l| !l.starts_with("t_s,")).count() + 1;
    let line = text.lines().nth(header_lines + n).expect("row");
    line.split(',').map(str::to_string).collect()
}

#[test]
fn a_bad_profile_is_refused_with_a_reason() {
    let dir = tempfile::tempdir().expect("tempdir");
    let good = floor_profile_text(dir.path(), 0);
    assert!(
        parse_profile(&good)
            .expect("parses")
            .check_for(1, &floor_rig())
            .is_ok()
    );

    // Another simulator's file.
    let e = refused(&good, 2);
    assert!(
        matches!(
            e,
            ProfileError::WrongSimulator {
                expected: 2,
                found: 1
            }
        ),
        "{e}"
    );

    // Time going backwards on data row 5 (file line 15 + 1 + 5 + 1).
    let mut r = row(&good, 5);
    r[0] = "0.1".to_string();
    let e = refused(&with_row(&good, 5, &r.join(",")), 1);
    assert!(e.to_string().contains("does not increase"), "{e}");
    assert!(e.to_string().starts_with("line 21:"), "{e}");

    // Off the fixed step.
    let mut r = row(&good, 5);
    r[0] = "0.31".to_string();
    let e = refused(&with_row(&good, 5, &r.join(",")), 1);
    assert!(e.to_string().contains("off the 60 ms grid"), "{e}");

    // A value that is not finite, and one that is not a number.
    for bad in ["NaN", "inf", "1.0x"] {
        let mut r = row(&good, 7);
        r[3] = bad.to_string();
        let e = refused(&with_row(&good, 7, &r.join(",")), 1);
        assert!(
            matches!(e, ProfileError::Row { line: 23, .. }),
            "{bad}: {e}"
        );
    }

    // A short row.
    let r = row(&good, 3);
    let e = refused(&with_row(&good, 3, &r[..13].join(",")), 1);
    assert!(
        e.to_string().contains("expected 14 columns, found 13"),
        "{e}"
    );
    // A version-1 file (13 columns, no `ff_radial_n`) is refused by its first line.
    let e = refused(
        &good.replacen("# formation-profile 2", "# formation-profile 1", 1),
        1,
    );
    assert!(matches!(e, ProfileError::Header { line: 1, .. }), "{e}");

    // A negative tension command.
    let mut r = row(&good, 9);
    r[11] = "-0.5".to_string();
    let e = refused(&with_row(&good, 9, &r.join(",")), 1);
    assert!(e.to_string().contains("negative"), "{e}");

    // A tension command above the reel's limit (4 N in rig.toml).
    let mut r = row(&good, 9);
    r[11] = "4.5".to_string();
    let e = refused(&with_row(&good, 9, &r.join(",")), 1);
    assert!(e.to_string().contains("outside the reel's"), "{e}");

    // A desired position inside the safety margin of the x = 0 edge (half size 0.3 m plus
    // 0.05 m margin).
    let mut r = row(&good, 9);
    r[1] = "0.32".to_string();
    let e = refused(&with_row(&good, 9, &r.join(",")), 1);
    assert!(e.to_string().contains("off the 5 m x 3 m floor"), "{e}");

    // Planned for a heavier body.
    let e = refused(
        &good.replace("# rig.body_mass_kg = 42", "# rig.body_mass_kg = 50"),
        1,
    );
    assert!(
        matches!(&e, ProfileError::RigMismatch(m) if m.contains("body_mass_kg")),
        "{e}"
    );

    // Planned for another control cycle.
    let e = refused(
        &good.replace("# rig.control_cycle_ms = 60", "# rig.control_cycle_ms = 50"),
        1,
    );
    assert!(
        matches!(&e, ProfileError::RigMismatch(m) if m.contains("control_cycle_ms")),
        "{e}"
    );

    // A header key missing, and a wrong first line.
    let e = refused(&good.replace("# step_ms = 60\n", ""), 1);
    assert!(e.to_string().contains("missing `step_ms`"), "{e}");
    let e = refused(
        &good.replacen("# formation-profile 2", "# formation-profile 9", 1),
        1,
    );
    assert!(matches!(e, ProfileError::Header { line: 1, .. }), "{e}");

    // Truncated: fewer rows than the header says.
    let cut: String = good.lines().take(40).map(|l| format!("{l}\n")).collect();
    let e = refused(&cut, 1);
    assert!(
        matches!(e, ProfileError::SampleCount { found: 25, .. }),
        "{e}"
    );

    // A file that does not exist.
    let e = load_profile(&dir.path().join("missing.csv"), 1, &floor_rig()).expect_err("refused");
    assert!(matches!(e, ProfileError::Read { .. }), "{e}");
}

#[test]
fn the_orbit_profiles_are_refused_on_the_floor() {
    let loaded = testbed_config::load_scenario(&configs().join("scenarios/paper-orbit.toml"))
        .expect("loads");
    let p = plan(&loaded, None).expect("plans");
    let s = &p.simulators[0];
    let text = write_profile(&s.header, &s.samples);
    let e = refused(&text, 1);
    // The paper's spacecraft weigh 50 kg, the rig's simulators 42 kg.
    assert!(
        matches!(&e, ProfileError::RigMismatch(m) if m.contains("body_mass_kg")),
        "{e}"
    );
    // Even with the mass made to match, a 40 m formation is off the 5 m x 3 m floor.
    let e = refused(
        &text
            .replace("# rig.body_mass_kg = 50", "# rig.body_mass_kg = 42")
            .replace(
                "# rig.body_inertia_kg_m2 = 2.083",
                "# rig.body_inertia_kg_m2 = 2.3",
            ),
        1,
    );
    assert!(e.to_string().contains("off the 5 m x 3 m floor"), "{e}");
}

#[test]
fn a_bad_deployment_section_is_refused_on_load_naming_the_key() {
    let dir = tempfile::tempdir().expect("tempdir");
    let good = std::fs::read_to_string(floor_scenario(dir.path())).expect("read");
    let cases = [
        ("t3_s = 90.0", "t3_s = 80.0", "deployment.schedule.t3_s"),
        ("gamma = 0.8", "gamma = 1.0", "deployment.gamma"),
        // A spin-up longer than the time before the deployment's torque starts, and one
        // from faster than the spin it should reach.
        (
            "gamma = 0.8",
            "gamma = 0.8\nspin_up_s = 1000.0",
            "deployment.spin_up_s",
        ),
        (
            "gamma = 0.8",
            "gamma = 0.8\nspin_up_from_rad_s = 5.0",
            "deployment.spin_up_from_rad_s",
        ),
        (
            "simulator_ids = [1, 2, 3]",
            "simulator_ids = [1, 2, 2]",
            "deployment.simulator_ids",
        ),
        ("r0_m = 0.6 ", "r0_m = -0.6 ", "deployment.r0_m"),
        (
            "attitude_damping_ratio = 1.0",
            "attitude_damping_ratio = 0.0",
            "deployment.vs_gains.attitude_damping_ratio",
        ),
    ];
    for (from, to, key) in cases {
        assert!(good.contains(from), "{from}");
        let path = dir.path().join("bad.toml");
        std::fs::write(&path, good.replace(from, to)).expect("write");
        let e = testbed_config::load_scenario(&path).expect_err("refused");
        assert!(e.problems().iter().any(|p| p.key == key), "{to}: {e}");
    }
    // An unknown key is a parse error.
    let path = dir.path().join("bad.toml");
    std::fs::write(
        &path,
        good.replace("gamma = 0.8", "gamma = 0.8\ngama = 0.8"),
    )
    .expect("write");
    assert!(testbed_config::load_scenario(&path).is_err());
}
