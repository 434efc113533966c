//! The fault schedule's schema and who refuses what, without flying (fast): a faults file
//! parses and is validated against the scenario, the lockstep runner refuses the real-time
//! kinds and `serve` those it cannot inject, each naming the key (docs/fault-injection.md).

use sim_backend::serve::{Serve, ServeOptions};
use std::path::{Path, PathBuf};
use testbed_config::{Fault, FaultKind, LoadedScenario};

fn configs() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs")
}

fn station_keep() -> LoadedScenario {
    testbed_config::load_scenario(&configs().join("scenarios/station-keep.toml"))
        .expect("station-keep loads")
}

fn faults_file(text: &str) -> Result<Vec<Fault>, testbed_config::ConfigError> {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("faults.toml");
    std::fs::write(&path, text).expect("write");
    testbed_config::load_faults(&path, &station_keep().scenario)
}

fn options(dir: &Path) -> ServeOptions {
    ServeOptions {
        dir: dir.to_path_buf(),
        duration_s: Some(1.0),
        control_priority: 0,
        pwm_priority: 0,
        reel_priority: None,
        plant_priority: 0,
        vision: None,
        plant_thrust_scale: None,
        signed: false,
        operator: false,
        start_at: None,
    }
}

#[test]
fn every_kind_parses_by_its_name_and_the_fix_kinds_by_their_other_names() {
    for kind in FaultKind::ALL {
        let for_s = if kind.undoable() { "for_s = 1.0\n" } else { "" };
        let offset = if kind == FaultKind::GaugeOffset {
            "offset_n = 8.0\n"
        } else {
            ""
        };
        let faults = faults_file(&format!(
            "[[faults]]\nsimulator = 1\nat_s = 4.0\nkind = \"{kind}\"\n{for_s}{offset}"
        ))
        .unwrap_or_else(|e| panic!("{kind}: {e}"));
        assert_eq!(faults[0].kind, kind);
    }
    let faults = faults_file(
        "[[faults]]\nsimulator = 1\nat_s = 1.0\nkind = \"fixes-stop\"\n\
         [[faults]]\nsimulator = 1\nat_s = 2.0\nkind = \"fixes-freeze\"\nfor_s = 0.5\n",
    )
    .expect("loads");
    assert_eq!(faults[0].kind, FaultKind::CameraLoss);
    assert_eq!(faults[1].kind, FaultKind::FrozenPose);
    assert_eq!(faults[1].for_s, Some(0.5));
}

#[test]
fn a_faults_file_is_validated_naming_the_key() {
    let problems = |text: &str| -> Vec<String> {
        match faults_file(text) {
            Ok(f) => panic!("accepted: {f:?}"),
            Err(e) => e.problems().iter().map(|p| p.key.clone()).collect(),
        }
    };
    assert_eq!(
        problems("[[faults]]\nsimulator = 1\nat_s = 4.0\nkind = \"sigstop\"\n"),
        ["faults[0].for_s"],
        "sigstop needs for_s"
    );
    assert_eq!(
        problems("[[faults]]\nsimulator = 1\nat_s = 4.0\nkind = \"kill9\"\nfor_s = 1.0\n"),
        ["faults[0].for_s"],
        "kill9 cannot be undone"
    );
    assert_eq!(
        problems("[[faults]]\nsimulator = 1\nat_s = 4.0\nkind = \"gyro-garble\"\nfor_s = 0.0\n"),
        ["faults[0].for_s"]
    );
    assert_eq!(
        problems("[[faults]]\nsimulator = 2\nat_s = -1.0\nkind = \"air-empty\"\n"),
        ["faults[0].at_s", "faults[0].simulator"]
    );
    assert_eq!(
        problems("[[faults]]\nsimulator = 1\nat_s = 4.0\nkind = \"gauge-offset\"\n"),
        ["faults[0].offset_n"],
        "gauge-offset needs offset_n"
    );
    assert_eq!(
        problems(
            "[[faults]]\nsimulator = 1\nat_s = 4.0\nkind = \"gauge-offset\"\noffset_n = nan\n"
        ),
        ["faults[0].offset_n"]
    );
    assert_eq!(
        problems("[[faults]]\nsimulator = 1\nat_s = 4.0\nkind = \"gyro-loss\"\noffset_n = 1.0\n"),
        ["faults[0].offset_n"],
        "only gauge-offset takes offset_n"
    );
    let err = faults_file("[[faults]]\nsimulator = 1\nat_s = 4.0\nkind = \"gyro-melt\"\n")
        .expect_err("an unknown kind");
    assert!(err.to_string().contains("faults[0].kind"), "{err}");
}

#[test]
fn lockstep_refuses_a_real_time_kind_naming_the_key() {
    let mut loaded = station_keep();
    loaded.scenario.faults = vec![
        Fault {
            simulator: 1,
            at_s: 1.0,
            kind: FaultKind::GyroLoss,
            for_s: None,
            offset_n: None,
        },
        Fault {
            simulator: 1,
            at_s: 2.0,
            kind: FaultKind::DatagramCorrupt,
            for_s: None,
            offset_n: None,
        },
    ];
    let dir = tempfile::tempdir().expect("tempdir");
    let err = match sim_backend::runner::run_scenario(&loaded, dir.path(), &mut |_| {}) {
        Ok(_) => panic!("lockstep flew a datagram-corrupt"),
        Err(e) => e.to_string(),
    };
    assert!(
        err.contains("`faults[1].kind`") && err.contains("datagram-corrupt"),
        "{err}"
    );
    assert!(!err.contains("faults[0]"), "{err}");
}

#[test]
fn serve_refuses_loop_stall_and_the_process_kinds_without_hil_naming_the_key() {
    let mut loaded = station_keep();
    loaded.scenario.faults = vec![
        Fault {
            simulator: 1,
            at_s: 1.0,
            kind: FaultKind::LoopStall,
            for_s: None,
            offset_n: None,
        },
        Fault {
            simulator: 1,
            at_s: 2.0,
            kind: FaultKind::Kill9,
            for_s: None,
            offset_n: None,
        },
        Fault {
            simulator: 1,
            at_s: 2.0,
            kind: FaultKind::GyroPtyClose,
            for_s: None,
            offset_n: None,
        },
        Fault {
            simulator: 1,
            at_s: 2.0,
            kind: FaultKind::ReelPtyClose,
            for_s: None,
            offset_n: None,
        },
        Fault {
            simulator: 1,
            at_s: 2.0,
            kind: FaultKind::ReelGarble,
            for_s: Some(1.0),
            offset_n: None,
        },
    ];
    let dir = tempfile::tempdir().expect("tempdir");
    let err = Serve::prepare(&loaded, options(dir.path()))
        .expect_err("serve cannot stall an outside loop or find a pid")
        .to_string();
    assert!(
        err.contains("`faults[0].kind`") && err.contains("loop-stall"),
        "{err}"
    );
    assert!(
        err.contains("`faults[1].kind`") && err.contains("hil"),
        "{err}"
    );
    assert!(!err.contains("faults[2]"), "{err}");
    assert!(
        err.contains("`faults[3].kind`") && err.contains("formation"),
        "{err}"
    );
    assert!(
        err.contains("`faults[4].kind`") && err.contains("reel-garble"),
        "{err}"
    );
    // With the pids, kill9 is accepted.
    loaded.scenario.faults.truncate(3);
    loaded.scenario.faults.remove(0);
    Serve::prepare_with_processes(&loaded, options(dir.path()), Some(Default::default()))
        .expect("hil's serve takes kill9");
}
