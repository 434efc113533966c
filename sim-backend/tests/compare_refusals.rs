//! `sim-backend compare` refuses logs that lack what the simulation needs, saying exactly
//! what, and touches nothing: no real time, the logs are written here as `fly` writes them
//! (its attachments, its metadata, cycle records of the same shape).

use sim_backend::compare::{CompareError, CompareOptions, compare, prepare};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use testbed_config::LoadedScenario;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn scenario_path() -> PathBuf {
    repo().join("configs/scenarios/floor-deploy-2.toml")
}

fn loaded() -> LoadedScenario {
    testbed_config::load_scenario(&scenario_path()).expect("floor-deploy-2 loads")
}

/// What one synthetic log is made of.
struct LogSpec {
    simulator: u8,
    /// The unix second in the file name.
    started_unix_s: u64,
    /// The rig file the on-board file names (the scenario is looked for beside it).
    rig_path: PathBuf,
    gains_text: String,
    attachments: Vec<&'static str>,
    cycles: usize,
}

impl LogSpec {
    fn new(simulator: u8) -> Self {
        LogSpec {
            simulator,
            started_unix_s: 1_700_000_000,
            rig_path: repo().join("configs/rig.toml"),
            gains_text: std::fs::read_to_string(repo().join("configs/gains.toml")).expect("gains"),
            attachments: vec!["onboard.toml", "rig.toml", "gains.toml", "profile.csv"],
            cycles: 20,
        }
    }
}

/// Write a flight log as `fly` names and fills it, into `dir/sim<N>/`.
fn write_log(dir: &Path, loaded: &LoadedScenario, spec: &LogSpec) -> PathBuf {
    let plan = guidance::plan::plan(loaded, None).expect("plan");
    let profile = plan
        .simulators
        .iter()
        .find(|s| s.header.simulator_id == spec.simulator)
        .expect("a profile");
    let log_dir = dir.join(format!("sim{}", spec.simulator));
    std::fs::create_dir_all(&log_dir).expect("log dir");
    let path = log_dir.join(format!(
        "flight-sim{}-{}.mcap",
        spec.simulator, spec.started_unix_s
    ));
    let mut log = flight_log::FlightLog::create(&path).expect("create");
    let rig_text = std::fs::read_to_string(repo().join("configs/rig.toml")).expect("rig");
    let onboard = format!(
        "simulator = {}\nrig = \"{}\"\ngains = \"gains.toml\"\n",
        spec.simulator,
        spec.rig_path.display()
    );
    let profile_text = guidance::profile::write_profile(&profile.header, &profile.samples);
    for name in &spec.attachments {
        let data = match *name {
            "onboard.toml" => onboard.clone(),
            "rig.toml" => rig_text.clone(),
            "gains.toml" => spec.gains_text.clone(),
            _ => profile_text.clone(),
        };
        log.attach(name, "text/plain", data.as_bytes())
            .expect("attach");
    }
    log.metadata(
        "onboard",
        BTreeMap::from([("simulator".to_string(), spec.simulator.to_string())]),
    )
    .expect("metadata");
    let topic = log
        .topic("/onboard/cycle", "CycleTelemetry", r#"{"type":"object"}"#)
        .expect("topic");
    for k in 0..spec.cycles {
        let t = 0.06 * (k + 1) as f64;
        let s = profile.samples[k.min(profile.samples.len() - 1)];
        let record = serde_json::json!({
            "time_s": t,
            "mode": "Running",
            "estimate": {"x_m": s.position_m[0], "y_m": s.position_m[1],
                         "heading_rad": s.heading_rad},
            "reference": {"x_m": s.position_m[0], "y_m": s.position_m[1],
                          "heading_rad": s.heading_rad},
            "delivered": {"fx_n": 0.1, "fy_n": 0.0},
            "reel_state": {"outer_tension_n": 1.0},
        });
        log.write(topic, (t * 1e9) as u64, &record).expect("write");
    }
    log.finish().expect("finish");
    path
}

fn options(inputs: Vec<PathBuf>, scenario: Option<PathBuf>, out: &Path) -> CompareOptions {
    CompareOptions {
        inputs,
        scenario,
        out: out.to_path_buf(),
        spread_seeds: vec![21, 22],
    }
}

/// Refused: the error, and nothing written or changed.
fn refused(opts: &CompareOptions, logs: &[PathBuf]) -> CompareError {
    let before: Vec<Vec<u8>> = logs
        .iter()
        .map(|p| std::fs::read(p).expect("log"))
        .collect();
    let err = compare(opts, &mut |_, _| {}).expect_err("compare should refuse");
    let after: Vec<Vec<u8>> = logs
        .iter()
        .map(|p| std::fs::read(p).expect("log"))
        .collect();
    assert_eq!(before, after, "a refused comparison changed a log");
    assert!(
        !opts.out.exists(),
        "a refused comparison wrote {}",
        opts.out.display()
    );
    eprintln!("refused: {err}");
    err
}

#[test]
fn a_whole_run_of_synthetic_logs_is_accepted_up_to_the_flight() {
    let dir = tempfile::tempdir().expect("tempdir");
    let l = loaded();
    for id in 1..=3 {
        write_log(dir.path(), &l, &LogSpec::new(id));
    }
    let opts = options(
        vec![dir.path().to_path_buf()],
        None,
        &dir.path().join("cmp"),
    );
    let (logs, scenario, _) = prepare(&opts).expect("the logs are one run's");
    assert_eq!(logs.len(), 3);
    assert!(
        scenario.ends_with("scenarios/floor-deploy-2.toml"),
        "found {}",
        scenario.display()
    );
}

#[test]
fn a_missing_simulator_log_is_named() {
    let dir = tempfile::tempdir().expect("tempdir");
    let l = loaded();
    let logs: Vec<PathBuf> = [1, 2]
        .iter()
        .map(|id| write_log(dir.path(), &l, &LogSpec::new(*id)))
        .collect();
    let opts = options(
        vec![dir.path().to_path_buf()],
        None,
        &dir.path().join("cmp"),
    );
    match refused(&opts, &logs) {
        CompareError::MissingSimulator { simulator, given } => {
            assert_eq!(simulator, 3);
            assert_eq!(given.len(), 2);
        }
        e => panic!("wrong refusal: {e}"),
    }
}

#[test]
fn no_scenario_given_and_none_beside_the_rig_is_refused_and_given_it_is_found() {
    let dir = tempfile::tempdir().expect("tempdir");
    let l = loaded();
    // The on-board files name a rig in a directory without scenarios/.
    let elsewhere = dir.path().join("elsewhere/rig.toml");
    let logs: Vec<PathBuf> = (1..=3)
        .map(|id| {
            let mut spec = LogSpec::new(id);
            spec.rig_path = elsewhere.clone();
            write_log(dir.path(), &l, &spec)
        })
        .collect();
    let opts = options(
        vec![dir.path().to_path_buf()],
        None,
        &dir.path().join("cmp"),
    );
    match refused(&opts, &logs) {
        CompareError::NoScenario { name, tried } => {
            assert_eq!(name, "floor-deploy-2");
            assert!(tried.iter().any(|p| p.starts_with(dir.path())), "{tried:?}");
        }
        e => panic!("wrong refusal: {e}"),
    }
    let given = options(
        vec![dir.path().to_path_buf()],
        Some(scenario_path()),
        &dir.path().join("cmp"),
    );
    prepare(&given).expect("with --scenario the same logs are accepted");
}

#[test]
fn logs_of_different_runs_are_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let l = loaded();
    let mut logs: Vec<PathBuf> = [1, 2]
        .iter()
        .map(|id| write_log(dir.path(), &l, &LogSpec::new(*id)))
        .collect();
    // Simulator 3's log from a run an hour later.
    let mut later = LogSpec::new(3);
    later.started_unix_s += 3600;
    logs.push(write_log(dir.path(), &l, &later));
    let opts = options(logs.clone(), None, &dir.path().join("cmp"));
    match refused(&opts, &logs) {
        CompareError::MixedRuns(why) => assert!(why.contains("3600 s apart"), "{why}"),
        e => panic!("wrong refusal: {e}"),
    }

    // ... or one that flew other gains.
    let other = tempfile::tempdir().expect("tempdir");
    let mut logs: Vec<PathBuf> = [1, 2]
        .iter()
        .map(|id| write_log(other.path(), &l, &LogSpec::new(*id)))
        .collect();
    let mut tuned = LogSpec::new(3);
    tuned.gains_text.push_str("\n# tuned\n");
    logs.push(write_log(other.path(), &l, &tuned));
    let opts = options(logs.clone(), None, &other.path().join("cmp"));
    match refused(&opts, &logs) {
        CompareError::MixedRuns(why) => assert!(why.contains("gains.toml"), "{why}"),
        e => panic!("wrong refusal: {e}"),
    }
}

#[test]
fn a_log_without_cycles_or_without_its_profile_is_named() {
    let dir = tempfile::tempdir().expect("tempdir");
    let l = loaded();
    let mut logs: Vec<PathBuf> = [1, 3]
        .iter()
        .map(|id| write_log(dir.path(), &l, &LogSpec::new(*id)))
        .collect();
    let mut empty = LogSpec::new(2);
    empty.cycles = 0;
    logs.push(write_log(dir.path(), &l, &empty));
    let opts = options(
        vec![dir.path().to_path_buf()],
        None,
        &dir.path().join("cmp"),
    );
    match refused(&opts, &logs) {
        CompareError::NoCycles { simulator, .. } => assert_eq!(simulator, 2),
        e => panic!("wrong refusal: {e}"),
    }

    let other = tempfile::tempdir().expect("tempdir");
    let mut logs: Vec<PathBuf> = [2, 3]
        .iter()
        .map(|id| write_log(other.path(), &l, &LogSpec::new(*id)))
        .collect();
    let mut bare = LogSpec::new(1);
    bare.attachments.retain(|a| *a != "profile.csv");
    logs.push(write_log(other.path(), &l, &bare));
    let opts = options(
        vec![other.path().to_path_buf()],
        None,
        &other.path().join("cmp"),
    );
    match refused(&opts, &logs) {
        CompareError::MissingAttachment {
            simulator, name, ..
        } => {
            assert_eq!(simulator, 1);
            assert_eq!(name, "profile.csv");
        }
        e => panic!("wrong refusal: {e}"),
    }
}

#[test]
fn a_scenario_that_plans_other_profiles_is_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let l = loaded();
    let logs: Vec<PathBuf> = (1..=3)
        .map(|id| write_log(dir.path(), &l, &LogSpec::new(id)))
        .collect();
    // floor-deploy-1 flies the same rig and gains, but plans Deployment I.
    let opts = options(
        vec![dir.path().to_path_buf()],
        Some(repo().join("configs/scenarios/floor-deploy-1.toml")),
        &dir.path().join("cmp"),
    );
    match refused(&opts, &logs) {
        CompareError::ScenarioMismatch { reason, .. } => {
            assert!(reason.contains("profile"), "{reason}")
        }
        e => panic!("wrong refusal: {e}"),
    }
}
