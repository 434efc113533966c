//! Real-time HIL with the operator (docs/safety.md): three `fly` processes launched seconds
//! apart start their profiles together on `groundctl start --at`; a formation reacts as one
//! when the operator holds one of its simulators; a body driven toward a wall brakes to rest
//! short of it. Real time, real processes: in nextest's real-time group, taking every thread.

mod rt_common;
use ground_link::command::OperatorCommand;
use ground_station::{Answer, Station, StationConfig};
use rt_common::{PRIORITIES, firmware, repo};
use serde_json::Value;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn hil(scenario: &str, out: &Path, duration_s: f64, extra: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_sim-backend"))
        .args(["--log", "warn", "hil"])
        .arg(repo().join(format!("configs/scenarios/{scenario}.toml")))
        .arg("--out")
        .arg(out)
        .arg("--firmware")
        .arg(firmware())
        .args(["--duration-s", &duration_s.to_string()])
        .args(PRIORITIES)
        .args(extra)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(out.join("hil.log")).expect("hil log"))
        .spawn()
        .expect("start sim-backend hil")
}

fn finish(mut hil: Child, out: &Path, timeout: Duration) -> Value {
    let until = Instant::now() + timeout;
    let status = loop {
        if let Some(status) = hil.try_wait().expect("try_wait") {
            break status;
        }
        if Instant::now() > until {
            let _ = hil.kill();
            panic!("hil did not finish within {timeout:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let log = |name: &str| std::fs::read_to_string(out.join(name)).unwrap_or_default();
    assert!(
        status.success(),
        "hil failed ({status}):\n{}\nfly:\n{}",
        log("hil.log"),
        [1, 2, 3]
            .map(|id| log(&format!("fly-sim{id}.log")))
            .join("\n")
    );
    let text = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
    serde_json::from_str(&text).expect("summary.json is JSON")
}

/// The plant time at which simulator `id` first entered `mode`, and its reason.
fn entered(summary: &Value, id: u64, mode: &str) -> Option<(f64, String)> {
    let onboard = summary["realtime"]["onboard"].as_array()?;
    let sim = onboard.iter().find(|o| o["simulator"] == id)?;
    let change = sim["mode_changes"]
        .as_array()?
        .iter()
        .find(|c| c["mode"] == mode)?;
    Some((
        change["plant_s"].as_f64()?,
        change["reason"].as_str().unwrap_or("").to_string(),
    ))
}

#[test]
fn three_programs_launched_apart_start_together_on_groundctl_start_at() {
    let dir = tempfile::tempdir().expect("tempdir");
    let run = hil(
        "three-hold",
        dir.path(),
        18.0,
        &["--operator", "--stagger-s", "2", "--start-in-s", "3"],
    );
    let summary = finish(run, dir.path(), Duration::from_secs(90));
    let rt = &summary["realtime"];
    let operator = &rt["operator"];
    assert!(operator["error"].is_null(), "operator: {operator}");
    let at = operator["start_at_plant_s"]
        .as_f64()
        .expect("start instant");
    let starts = rt["profile_starts"].as_array().expect("profile starts");
    assert_eq!(starts.len(), 3, "{starts:?}");
    let spread_ms = rt["profile_start_spread_ms"].as_f64().expect("spread");
    println!("start instant {at:.3} s; profile starts {starts:?}; spread {spread_ms:.1} ms");
    for s in starts {
        let plant = s["plant_s"].as_f64().expect("plant time");
        // Each starts on its own grid's first cycle at or after the instant.
        assert!(
            plant >= at - 0.005 && plant < at + 0.065,
            "simulator {} started at {plant} s for an instant at {at} s",
            s["simulator"]
        );
    }
    assert!(spread_ms < 60.0, "profile starts {spread_ms} ms apart");
    // Launched 2 s apart: each program's clock is seconds off the others'.
    let onboard: Vec<f64> = starts
        .iter()
        .filter_map(|s| s["onboard_s"].as_f64())
        .collect();
    for (k, a) in onboard.iter().enumerate() {
        for b in &onboard[k + 1..] {
            assert!((a - b).abs() > 1.5, "clocks only {} s apart", (a - b).abs());
        }
    }
    for sim in summary["simulators"].as_array().expect("simulators") {
        assert!(sim["safe_mode"].is_null(), "{sim}");
    }
}

#[test]
fn a_formation_holds_as_one_when_the_operator_holds_one_of_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let run = hil("floor-deploy-2", dir.path(), 24.0, &[]);
    let station_file = dir.path().join("ground-station.toml");
    let until = Instant::now() + Duration::from_secs(20);
    while !station_file.is_file() && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(50));
    }
    let mut station =
        Station::connect(StationConfig::load(&station_file).expect("station file")).expect("up");
    // The programs start about 2 s after the launch; hold simulator 2 ten seconds in.
    std::thread::sleep(Duration::from_secs(12));
    let held = station.command(&[2], OperatorCommand::Hold);
    assert_eq!(held[0].answer, Answer::Accepted, "{held:?}");
    let summary = finish(run, dir.path(), Duration::from_secs(120));
    let (t_hold, why) = entered(&summary, 2, "SafeHold").expect("simulator 2 held");
    assert_eq!(why, "OperatorHold");
    for id in [1, 3] {
        let (t, why) = entered(&summary, id, "SafeHold").expect("the peers hold too");
        println!(
            "simulator {id} held {:.1} ms after simulator 2 ({why})",
            (t - t_hold) * 1e3
        );
        assert_eq!(why, "PeerStopped");
        assert!(
            t >= t_hold && t <= t_hold + 0.120,
            "simulator {id} held at {t} s, 2 at {t_hold} s"
        );
    }
    // No line goes slack once the reels are told to brake (simulator 2's first, at its hold),
    // through their stops and after. Serve logs each line that goes slack with its plant time;
    // a line it cannot read counts as after.
    let log = std::fs::read_to_string(dir.path().join("hil.log")).unwrap_or_default();
    let slack: Vec<&str> = log.lines().filter(|l| l.contains("went slack")).collect();
    let after_brake: Vec<&str> = slack
        .iter()
        .copied()
        .filter(|l| log_field(l, "t_s").is_none_or(|t| t >= t_hold))
        .collect();
    let events = summary["formation"]["slack_events"].as_u64();
    println!(
        "slack events {events:?} in the run, {} after the brake: {after_brake:?}",
        after_brake.len()
    );
    assert_eq!(
        events,
        Some(slack.len() as u64),
        "the summary's count is the log's: {slack:?}"
    );
    assert!(
        after_brake.is_empty(),
        "slack after the brake: {after_brake:?}"
    );
    // And every reel did brake, after bringing its line to rest (reel-driver logs it).
    for id in [1, 2, 3] {
        let fly = std::fs::read_to_string(dir.path().join(format!("fly-sim{id}.log")))
            .unwrap_or_default();
        let stop_s: Vec<f64> = fly
            .lines()
            .filter(|l| l.contains("brake engaged"))
            .filter_map(|l| log_field(l, "stop_s"))
            .collect();
        println!("simulator {id}'s reel braked after a stop of {stop_s:?} s");
        assert_eq!(stop_s.len(), 1, "simulator {id}: {stop_s:?}");
    }
}

/// The number after `key=` in a log line (the log may be coloured).
fn log_field(line: &str, key: &str) -> Option<f64> {
    let mut plain = String::with_capacity(line.len());
    let mut escape = false;
    for c in line.chars() {
        match (escape, c) {
            (false, '\u{1b}') => escape = true,
            (false, c) => plain.push(c),
            (true, 'm') => escape = false,
            (true, _) => {}
        }
    }
    let (_, rest) = plain.split_once(&format!(" {key}="))?;
    rest.split(|c: char| c.is_whitespace() || c == ',')
        .next()?
        .parse()
        .ok()
}

#[test]
fn a_body_driven_toward_a_wall_in_real_time_brakes_and_rests_short_of_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let run = hil("wall-approach", dir.path(), 22.0, &[]);
    let summary = finish(run, dir.path(), Duration::from_secs(90));
    let (t_brake, why) = entered(&summary, 1, "Braking").expect("braking began");
    assert_eq!(why, "NearFloorEdge");
    let (t_hold, why) = entered(&summary, 1, "SafeHold").expect("then held");
    assert_eq!(why, "NearFloorEdge");
    let sim = &summary["simulators"][0];
    println!(
        "braking at {t_brake:.2} s, held at {t_hold:.2} s; {} floor contacts",
        sim["floor_contacts"]
    );
    assert!(t_hold > t_brake);
    assert_eq!(sim["floor_contacts"], Value::from(0), "no floor contact");
}

/// The same drive, the fixes stopped a second before the healthy run brakes (in lockstep,
/// the same plan) and the fix timeout stretched to 3 s by a rig file of the test's: the
/// estimate is not stale yet, but its newest fix is older than `safety.brake_fix_age_ms`,
/// so the monitor does not brake on it: the valves close (SafeHold, NearFloorEdge).
#[test]
fn a_body_toward_a_wall_without_fresh_fixes_closes_its_valves_in_real_time_instead() {
    let dir = tempfile::tempdir().expect("tempdir");
    let lockstep_out = dir.path().join("lockstep");
    let ran = Command::new(env!("CARGO_BIN_EXE_sim-backend"))
        .args(["--log", "warn", "run"])
        .arg(repo().join("configs/scenarios/wall-approach.toml"))
        .arg("--out")
        .arg(&lockstep_out)
        .arg("--quiet")
        .status()
        .expect("sim-backend run");
    assert!(ran.success());
    let healthy: Value = serde_json::from_str(
        &std::fs::read_to_string(lockstep_out.join("summary.json")).expect("lockstep summary"),
    )
    .expect("JSON");
    let t_brake = healthy["simulators"][0]["braking_at_s"]
        .as_f64()
        .expect("the healthy drive brakes");

    let rig_text = std::fs::read_to_string(repo().join("configs/rig.toml")).expect("rig.toml");
    let key = "fix_timeout_ms = ";
    let at = rig_text.find(key).expect("fix_timeout_ms") + key.len();
    let end = at + rig_text[at..].find(' ').expect("a comment after the value");
    let rig_file = dir.path().join("rig.toml");
    std::fs::write(
        &rig_file,
        format!("{}3000.0{}", &rig_text[..at], &rig_text[end..]),
    )
    .expect("write the rig");
    let scenario = std::fs::read_to_string(repo().join("configs/scenarios/wall-approach.toml"))
        .expect("wall-approach")
        .replace("rig = \"../rig.toml\"", &format!("rig = {rig_file:?}"))
        .replace(
            "gains = \"../gains.toml\"",
            &format!("gains = {:?}", repo().join("configs/gains.toml")),
        );
    let scenario_file = dir.path().join("wall-approach.toml");
    std::fs::write(&scenario_file, scenario).expect("write the scenario");
    let faults = dir.path().join("faults.toml");
    std::fs::write(
        &faults,
        format!(
            "[[faults]]\nsimulator = 1\nat_s = {:.3}\nkind = \"fixes-stop\"\n",
            t_brake - 1.0
        ),
    )
    .expect("faults file");
    let out = dir.path().join("rt");
    std::fs::create_dir_all(&out).expect("run dir");
    let run = Command::new(env!("CARGO_BIN_EXE_sim-backend"))
        .args(["--log", "warn", "hil"])
        .arg(&scenario_file)
        .arg("--out")
        .arg(&out)
        .arg("--firmware")
        .arg(firmware())
        .args(["--duration-s", &format!("{:.1}", t_brake + 3.0)])
        .arg("--faults")
        .arg(&faults)
        .args(PRIORITIES)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(out.join("hil.log")).expect("hil log"))
        .spawn()
        .expect("start sim-backend hil");
    let summary = finish(run, &out, Duration::from_secs(90));
    assert!(
        entered(&summary, 1, "Braking").is_none(),
        "braked on a stale estimate: {:?}",
        summary["realtime"]["onboard"][0]["mode_changes"]
    );
    let (t_hold, why) = entered(&summary, 1, "SafeHold").expect("held");
    println!(
        "healthy run brakes at {t_brake:.2} s (lockstep); fixes stopped 1 s before; held at {t_hold:.2} s ({why})"
    );
    assert_eq!(why, "NearFloorEdge");
    assert!(
        (t_brake - 1.0..t_brake + 1.0).contains(&t_hold),
        "held at {t_hold} s, the healthy run braked at {t_brake} s"
    );
    let detection = &summary["realtime"]["faults"][0]["detection"];
    assert!(
        detection["valves_closed_after_s"]
            .as_f64()
            .unwrap_or(f64::NAN)
            <= detection["detected_after_s"].as_f64().unwrap_or(f64::NAN) + 1e-9,
        "valves not closed for good once held: {detection}"
    );
}
