//! The live parameters end to end (docs/parameters.md): a real-time HIL run of the unmodified
//! `fly` program, its parameters listed, set and saved over the signed MAVLink parameter
//! protocol with groundctl's library; out-of-range, unknown and unsigned sets refused; a
//! doubled attitude kp seen in a step test; the saved gains file diffed line by line and flown
//! again. Real time, real processes: in nextest's real-time group.

mod rt_common;
use ground_link::command::{StepKind, encode_message};
use ground_link::params::param_id;
use ground_station::params::ParamError;
use ground_station::{Station, StationConfig};
use mavlink::MavHeader;
use mavlink::dialects::common::{MavMessage, MavParamType, PARAM_SET_DATA};
use rt_common::{PRIORITIES, firmware, repo};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The station-keep scenario with its own copies of the rig and gains files, so that a save
/// writes into the test's directory, never the repository's.
fn scenario_copy(dir: &Path) -> PathBuf {
    let scenarios = dir.join("scenarios");
    std::fs::create_dir_all(&scenarios).expect("mkdir");
    for file in ["rig.toml", "gains.toml"] {
        std::fs::copy(repo().join("configs").join(file), dir.join(file)).expect("copy");
    }
    let scenario = scenarios.join("station-keep.toml");
    std::fs::copy(
        repo().join("configs/scenarios/station-keep.toml"),
        &scenario,
    )
    .expect("copy");
    scenario
}

fn hil(scenario: &Path, out: &Path, duration_s: f64) -> Child {
    Command::new(env!("CARGO_BIN_EXE_sim-backend"))
        .args(["--log", "warn", "hil"])
        .arg(scenario)
        .arg("--out")
        .arg(out)
        .arg("--firmware")
        .arg(firmware())
        .args(["--duration-s", &duration_s.to_string()])
        .args(PRIORITIES)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(out.join("hil.log")).expect("hil log"))
        .spawn()
        .expect("start sim-backend hil")
}

fn wait_for(mut hil: Child, timeout: Duration) {
    let until = Instant::now() + timeout;
    loop {
        if let Some(status) = hil.try_wait().expect("try_wait") {
            assert!(status.success(), "hil failed: {status}");
            return;
        }
        if Instant::now() > until {
            let _ = hil.kill();
            panic!("hil did not finish within {timeout:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

const T: Duration = Duration::from_secs(3);

#[test]
fn parameters_are_listed_set_refused_stepped_and_saved_on_a_running_program() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scenario = scenario_copy(dir.path());
    let out = dir.path().join("run");
    std::fs::create_dir_all(&out).expect("mkdir");
    let run = hil(&scenario, &out, 50.0);
    let station_file = out.join("ground-station.toml");
    let until = Instant::now() + Duration::from_secs(20);
    while !station_file.is_file() && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(50));
    }
    let config = StationConfig::load(&station_file).expect("station file");
    let sim_address = config.simulator(1).expect("simulator 1").address;
    let mut station = Station::connect(config).expect("up");
    // The program settles on its hold from a 5 cm, 3 degree offset.
    std::thread::sleep(Duration::from_secs(10));

    let list = station.param_list(1, T).expect("the list");
    let names: Vec<&str> = list.iter().map(|p| p.name.as_str()).collect();
    println!("{} parameters: {names:?}", list.len());
    assert!(names.contains(&"ATT_KP") && names.contains(&"SAFE_FIX_TO_MS"));
    // The shipped files have every section, so every parameter is served.
    assert_eq!(list.len(), testbed_config::params::PARAMS.len());
    assert!(
        list.iter()
            .enumerate()
            .all(|(i, p)| usize::from(p.index) == i)
    );
    let kp = station.param_get(1, "ATT_KP", T).expect("ATT_KP");
    assert_eq!(kp.value, 10.0);

    // Refused: out of range, unknown, unsigned.
    match station.param_set(1, "ATT_KP", 1000.0, T) {
        Err(ParamError::Refused { reason, .. }) => {
            println!("out of range: {reason}");
            assert_eq!(reason, "1000 > max 100");
        }
        other => panic!("an out-of-range set was not refused: {other:?}"),
    }
    match station.param_set(1, "NO_SUCH_PARAM", 1.0, T) {
        Err(ParamError::Refused { reason, .. }) => assert_eq!(reason, "unknown parameter"),
        other => panic!("an unknown name was not refused: {other:?}"),
    }
    let unsigned = std::net::UdpSocket::bind("127.0.0.1:0").expect("socket");
    let mut bytes = Vec::new();
    let set = MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: 1.0,
        target_system: 1,
        target_component: 0,
        param_id: param_id("ATT_KP").into(),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    });
    let header = MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    };
    encode_message(&mut bytes, None, header, &set).expect("encode");
    for _ in 0..3 {
        unsigned.send_to(&bytes, sim_address).expect("send");
    }
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(
        station.param_get(1, "ATT_KP", T).expect("ATT_KP").value,
        10.0,
        "an unsigned set changed nothing"
    );

    // A step before and after doubling kp (kd as it is): the doubled gain rises faster.
    let before = station
        .step_test(1, StepKind::Heading, 0.3, Duration::from_secs(8), 5.0)
        .expect("step before");
    let applied = station.param_set(1, "ATT_KP", 20.0, T).expect("set ATT_KP");
    assert_eq!(applied.value, 20.0);
    let after = station
        .step_test(1, StepKind::Heading, -0.3, Duration::from_secs(8), 5.0)
        .expect("step after");
    let rise = |r: &ground_station::params::StepReport| {
        r.figures
            .as_ref()
            .and_then(|f| f.rise_time_s)
            .expect("a rise time")
    };
    println!(
        "heading step 0.3 rad: rise {:.2} s at kp 10, {:.2} s at kp 20; before {:?}, after {:?}",
        rise(&before),
        rise(&after),
        before.figures,
        after.figures
    );
    assert!(
        rise(&after) < 0.9 * rise(&before),
        "doubling kp did not shorten the rise: {} s -> {} s",
        rise(&before),
        rise(&after)
    );
    // A step beyond the rig's bound is refused on board.
    let too_far = station.step_test(1, StepKind::Heading, 1.5, Duration::from_secs(1), 5.0);
    assert!(
        matches!(too_far, Err(ParamError::Refused { .. })),
        "{too_far:?}"
    );

    // The save writes the test's copy: only the kp line changes, every comment stays.
    let original = std::fs::read_to_string(repo().join("configs/gains.toml")).expect("read");
    let report = station.params_save(1, T * 2).expect("save");
    println!("saved: {report}");
    let saved = std::fs::read_to_string(dir.path().join("gains.toml")).expect("read");
    let changed: Vec<(&str, &str)> = original
        .lines()
        .zip(saved.lines())
        .filter(|(a, b)| a != b)
        .collect();
    assert_eq!(original.lines().count(), saved.lines().count());
    assert_eq!(changed.len(), 1, "{changed:?}");
    assert!(
        changed[0].0.starts_with("kp_nm_per_rad = 10.0")
            && changed[0].1.starts_with("kp_nm_per_rad = 20.0"),
        "{changed:?}"
    );
    assert_eq!(
        changed[0].0.split_once('#').map(|c| c.1),
        changed[0].1.split_once('#').map(|c| c.1),
        "the line's comment is kept"
    );
    let history = std::fs::read_to_string(dir.path().join("gains.toml.history")).expect("history");
    assert!(
        history.contains("attitude.kp_nm_per_rad\", old = 10.0, new = 20.0"),
        "{history}"
    );
    // `gains pull`: the saved file's values into a repository copy, comments kept, as a diff.
    let repo_copy = dir.path().join("repo-gains.toml");
    std::fs::write(&repo_copy, &original).expect("write");
    let (saved_path, pulled, diff) = ground_station::gains::pull(
        &mut station,
        1,
        &repo_copy,
        &dir.path().join("rig.toml"),
        T * 4,
    )
    .expect("pull");
    println!("pulled {saved_path}:\n{diff}");
    assert_eq!(pulled, saved, "the pulled text is the saved file's");
    assert!(
        diff.contains("-kp_nm_per_rad = 10.0") && diff.contains("+kp_nm_per_rad = 20.0"),
        "{diff}"
    );
    let files = station.param_files(1, T).expect("the files a save writes");
    assert!(
        files.contains(
            &dir.path()
                .join("gains.toml")
                .canonicalize()
                .expect("path")
                .display()
                .to_string()
        ),
        "{files}"
    );
    drop(station);
    wait_for(run, Duration::from_secs(90));

    // The flight log: the set applied between two cycles, with its old and new value.
    let fly = std::fs::read_to_string(out.join("fly-sim1.log")).unwrap_or_default();
    let applied: Vec<&str> = fly
        .lines()
        .filter(|l| l.contains("parameter ATT_KP set"))
        .collect();
    println!("{applied:?}");
    assert_eq!(applied.len(), 1, "one set applied: {applied:?}");
    assert!(
        applied[0].contains("10 -> 20") && applied[0].contains("cycle"),
        "{}",
        applied[0]
    );

    // A restart flies with the saved file.
    let (gains, _) = testbed_config::load_gains(&dir.path().join("gains.toml")).expect("loads");
    assert_eq!(gains.attitude.kp_nm_per_rad, 20.0);
    let again = dir.path().join("again");
    let status = Command::new(env!("CARGO_BIN_EXE_sim-backend"))
        .args(["--log", "warn", "run"])
        .arg(&scenario)
        .arg("--out")
        .arg(&again)
        .arg("--quiet")
        .status()
        .expect("run");
    assert!(
        status.success(),
        "the lockstep run with the saved gains failed"
    );
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(again.join("summary.json")).expect("summary"),
    )
    .expect("JSON");
    for sim in summary["simulators"].as_array().expect("simulators") {
        assert!(sim["safe_mode"].is_null(), "{sim}");
    }
}

/// The Python with pymavlink that scripts/setup.sh installs under target/.
fn pymavlink_python() -> PathBuf {
    let python = std::env::var_os("PYMAVLINK_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo().join("target/pymavlink/bin/python3"));
    assert!(
        python.is_file(),
        "{} is missing: run scripts/setup.sh (or set PYMAVLINK_PYTHON)",
        python.display()
    );
    python
}

#[test]
fn pymavlink_lists_sets_and_is_refused_like_any_ground_station() {
    let python = pymavlink_python();
    let dir = tempfile::tempdir().expect("tempdir");
    let scenario = scenario_copy(dir.path());
    let out = dir.path().join("run");
    std::fs::create_dir_all(&out).expect("mkdir");
    let run = hil(&scenario, &out, 20.0);
    let station_file = out.join("ground-station.toml");
    let until = Instant::now() + Duration::from_secs(20);
    while !station_file.is_file() && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_secs(4));
    let result = Command::new(python)
        .arg(repo().join("scripts/pymavlink_params.py"))
        .arg(&station_file)
        .args(["1", "ATT_KP", "15", "--bad", "1000"])
        .output()
        .expect("run the pymavlink script");
    let stdout = String::from_utf8_lossy(&result.stdout);
    println!("{stdout}{}", String::from_utf8_lossy(&result.stderr));
    wait_for(run, Duration::from_secs(60));
    let answer: serde_json::Value = serde_json::from_str(stdout.trim()).expect("one JSON line");
    assert!(result.status.success(), "{answer}");
    assert_eq!(answer["listed"], answer["count"]);
    assert_eq!(answer["set"], 15.0);
    assert_eq!(answer["refusal"], "refused ATT_KP: 1000 > max 100");
    assert_eq!(answer["after_refusal"], 15.0);
    // And the program applied it: its log has the set from pymavlink.
    let fly = std::fs::read_to_string(out.join("fly-sim1.log")).unwrap_or_default();
    assert!(
        fly.contains("parameter ATT_KP set: 10 -> 15"),
        "not in the flight log"
    );
}
