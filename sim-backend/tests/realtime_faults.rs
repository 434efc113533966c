//! Real-time fault injection: `sim-backend hil --faults <file>` flies station-keep (signed,
//! one `fly` process; floor-deploy-2 with three for the reel) and serve injects one fault
//! into the real transports, the process or the plant at plant time 4 s; the program must
//! latch its safe mode for the expected reason in time (docs/fault-injection.md), and the
//! operator must be told: the reason in the flight log, in the STATUSTEXT of the change, in
//! the ground station's view of the state and in its `groundctl status` near the end
//! (`realtime.station`, from groundctl's library listening to the command links).
//!
//! Real time, real processes: in nextest's real-time group. They need the test-profile
//! `firmware-host` next to this test's executable (`cargo build --profile test -p
//! firmware-host`).

mod rt_common;
use rt_common::{firmware, repo};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Plant time of every injection, s.
const AT_S: f64 = 4.0;
/// The flight, s of plant time.
const FLIGHT_S: f64 = 8.0;
/// One control cycle, s.
const CYCLE_S: f64 = 0.06;
/// Room on top of the timeout and the cycle for a loaded host (the program's timeout checks
/// run once per cycle, serve's plant steps trail by 5 ms, a late wake-up). Measured on a
/// 2-core machine: every detection fell on the cycle grid within timeout plus one cycle,
/// none used any of it (docs/fault-injection.md).
const SLACK_S: f64 = 0.04;

fn rig() -> testbed_config::Rig {
    testbed_config::load_scenario(&repo().join("configs/scenarios/station-keep.toml"))
        .expect("station-keep loads")
        .rig
}

/// Fly station-keep with `faults` (the TOML of a faults file) for `flight_s`; the summary
/// and the run directory.
fn fly_with(faults: &str, flight_s: f64) -> (Value, tempfile::TempDir) {
    fly_scenario("station-keep", faults, flight_s, &[])
}

/// The real-time priorities a three-simulator run takes on two shared cores (as
/// realtime_hil's formation test).
const FORMATION_PRIORITIES: [&str; 6] = [
    "--pwm-priority",
    "70",
    "--control-priority",
    "60",
    "--plant-priority",
    "30",
];

fn fly_scenario(
    scenario: &str,
    faults: &str,
    flight_s: f64,
    extra: &[&str],
) -> (Value, tempfile::TempDir) {
    fly_file(
        &repo().join(format!("configs/scenarios/{scenario}.toml")),
        faults,
        flight_s,
        extra,
    )
}

fn fly_file(
    scenario: &Path,
    faults: &str,
    flight_s: f64,
    extra: &[&str],
) -> (Value, tempfile::TempDir) {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path();
    let faults_file = out.join("faults.toml");
    std::fs::write(&faults_file, faults).expect("faults file");
    let mut hil = Command::new(env!("CARGO_BIN_EXE_sim-backend"))
        .args(["--log", "warn", "hil"])
        .arg(scenario)
        .arg("--out")
        .arg(out)
        .arg("--firmware")
        .arg(firmware())
        .args(["--duration-s", &flight_s.to_string()])
        .arg("--faults")
        .arg(&faults_file)
        .args(extra)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(out.join("hil.log")).expect("hil log"))
        .spawn()
        .expect("start sim-backend hil");
    let until = Instant::now() + Duration::from_secs(60);
    let status = loop {
        if let Some(status) = hil.try_wait().expect("try_wait") {
            break status;
        }
        if Instant::now() > until {
            let _ = hil.kill();
            panic!("hil did not finish within 60 s");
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
    (serde_json::from_str(&text).expect("JSON"), dir)
}

fn one_fault(kind: &str, for_s: Option<f64>) -> String {
    let mut t = format!("[[faults]]\nsimulator = 1\nat_s = {AT_S}\nkind = \"{kind}\"\n");
    if let Some(d) = for_s {
        t += &format!("for_s = {d}\n");
    }
    t
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

/// The run's one fault record, checked injected on time; printed.
fn the_fault(s: &Value, kind: &str) -> Value {
    the_fault_on(s, kind, 0)
}

fn the_fault_on(s: &Value, kind: &str, onboard: usize) -> Value {
    let faults = s["realtime"]["faults"].as_array().expect("realtime.faults");
    assert_eq!(faults.len(), 1, "{faults:?}");
    let r = faults[0].clone();
    assert_eq!(r["kind"], kind, "{r}");
    assert!(r["error"].is_null(), "not injected: {r}");
    let late_s = f(&r["injected_at_s"]) - AT_S;
    assert!(
        (0.0..=0.01).contains(&late_s),
        "injected {late_s} s after at_s: {r}"
    );
    assert!(!r["onboard_at_s"].is_null(), "no on-board time: {r}");
    let d = &r["detection"];
    eprintln!(
        "{kind}: injected at {:.4} s (on board {:.4} s), undone at {}; safe after {} ({} / {}), \
         valves closed for good after {}, watchdog cut after {}; onboard {}",
        f(&r["injected_at_s"]),
        f(&r["onboard_at_s"]),
        r["undone_at_s"],
        ms(&d["detected_after_s"]),
        d["mode"],
        d["reason"],
        ms(&d["valves_closed_after_s"]),
        ms(&d["watchdog_cut_after_s"]),
        s["realtime"]["onboard"][onboard]
    );
    r
}

/// What the operator is told of simulator `id`'s stop for `reason`: the STATUSTEXT of the
/// change (`Running->SafeHold: <reason>`), the state the station saw change with that
/// reason, and its `groundctl status` near the end naming it.
fn assert_operator_told(s: &Value, id: u64, reason: &str) {
    let station = &s["realtime"]["station"];
    assert!(station["error"].is_null(), "the station: {station}");
    let of_id = |list: &str| -> Vec<Value> {
        station[list]
            .as_array()
            .map(|a| a.iter().filter(|e| e["simulator"] == id).cloned().collect())
            .unwrap_or_default()
    };
    let texts: Vec<String> = of_id("texts")
        .iter()
        .filter_map(|t| t["text"].as_str().map(str::to_string))
        .collect();
    assert!(
        texts
            .iter()
            .any(|t| t.contains("->SafeHold: ") && t.ends_with(reason)
                || t.contains("->Abort: ") && t.ends_with(reason)),
        "no STATUSTEXT from simulator {id} names {reason}: {texts:?}"
    );
    let states = of_id("states");
    assert!(
        states
            .iter()
            .any(|st| st["reason_name"] == reason && st["state"] != "running"),
        "the station never saw simulator {id} stop for {reason}: {states:?}"
    );
    let status = of_id("status");
    let status = status.first().expect("a status of the simulator");
    assert_eq!(status["reason_name"], reason, "groundctl status: {status}");
    assert!(
        matches!(status["state"].as_str(), Some("safe-hold" | "abort")),
        "groundctl status: {status}"
    );
    eprintln!(
        "simulator {id} told: {:?}; groundctl status {} ({})",
        texts.iter().find(|t| t.ends_with(reason)),
        status["state"],
        status["reason_name"]
    );
}

fn ms(v: &Value) -> String {
    v.as_f64()
        .map_or("-".into(), |s| format!("{:.1} ms", s * 1e3))
}

/// The program latched safe with `reason` within `bound_s` of the injection, and its valves
/// stayed closed from then on.
fn assert_safe_within(r: &Value, reason: &str, bound_s: f64) -> f64 {
    let d = &r["detection"];
    let after_s = f(&d["detected_after_s"]);
    assert!(
        after_s.is_finite(),
        "the program never left its flying mode: {r}"
    );
    assert_eq!(d["reason"], reason, "{r}");
    assert!(
        after_s <= bound_s,
        "safe {:.1} ms after the fault, bound {:.1} ms: {r}",
        after_s * 1e3,
        bound_s * 1e3
    );
    let closed_s = f(&d["valves_closed_after_s"]);
    assert!(
        closed_s <= after_s + 1e-9,
        "valves not closed for good once safe: {r}"
    );
    after_s
}

/// The run's first valve-power cut, checked made the watchdog's timeout after the last
/// heartbeat (serve checks at every 1 ms step; 5 ms for a late step) with no valve open
/// while cut.
fn the_cut(s: &Value) -> Value {
    let cut = s["realtime"]["cuts"][0].clone();
    let watchdog_s = rig().valves.watchdog_timeout_ms * 1e-3;
    let after_heartbeat_s = f(&cut["cut_s"]) - f(&cut["last_heartbeat_s"]);
    eprintln!(
        "valve power cut {:.1} ms after the last heartbeat: {cut}",
        after_heartbeat_s * 1e3
    );
    assert!(
        (watchdog_s - 1e-6..=watchdog_s + 0.005).contains(&after_heartbeat_s),
        "cut {:.1} ms after the last heartbeat, timeout {:.1} ms: {cut}",
        after_heartbeat_s * 1e3,
        watchdog_s * 1e3
    );
    assert_eq!(f(&cut["valve_open_while_cut_s"]), 0.0, "{cut}");
    cut
}

fn gyro_bound_s() -> f64 {
    rig().safety.gyro_timeout_ms * 1e-3 + CYCLE_S + SLACK_S
}

fn fix_bound_s() -> f64 {
    rig().safety.fix_timeout_ms * 1e-3 + CYCLE_S + SLACK_S
}

#[test]
fn gyro_pty_close_latches_stale_gyro_within_the_gyro_timeout_and_a_cycle() {
    let (s, _dir) = fly_with(&one_fault("gyro-pty-close", None), FLIGHT_S);
    let r = the_fault(&s, "gyro-pty-close");
    assert_safe_within(&r, "StaleGyro", gyro_bound_s());
    assert_operator_told(&s, 1, "StaleGyro");
}

#[test]
fn gyro_garble_latches_stale_gyro_within_the_gyro_timeout_and_a_cycle() {
    let (s, _dir) = fly_with(&one_fault("gyro-garble", Some(2.0)), FLIGHT_S);
    let r = the_fault(&s, "gyro-garble");
    assert!(
        (f(&r["undone_at_s"]) - (AT_S + 2.0)).abs() < 0.01,
        "not undone on time: {r}"
    );
    assert_safe_within(&r, "StaleGyro", gyro_bound_s());
    // Safe is latched: the clean bytes after the fault do not bring it back.
    let onboard = &s["realtime"]["onboard"][0];
    assert_eq!(onboard["safe_mode"], "\"StaleGyro\"", "{onboard}");
    assert_operator_told(&s, 1, "StaleGyro");
}

#[test]
fn fixes_stop_latches_stale_fix_within_the_fix_timeout_and_a_cycle() {
    let (s, _dir) = fly_with(&one_fault("fixes-stop", None), FLIGHT_S);
    let r = the_fault(&s, "camera-loss");
    assert_safe_within(&r, "StaleFix", fix_bound_s());
    assert_operator_told(&s, 1, "StaleFix");
}

#[test]
fn frozen_pose_is_not_detected_the_frozen_fix_looks_fresh() {
    let (s, _dir) = fly_with(&one_fault("fixes-freeze", None), FLIGHT_S);
    let r = the_fault(&s, "frozen-pose");
    // The known exception: every fix is re-stamped as new, so the fix timeout never trips,
    // and every fix is the same pose, so the innovation gate passes it. Nothing on board
    // says the pose is frozen.
    let sim = &s["simulators"][0];
    let off_m = f(&r["truth_off_frozen_pose_m"]);
    eprintln!(
        "frozen-pose: at the end the body was {:.1} mm from the frozen pose",
        off_m * 1e3
    );
    assert!(r["detection"]["detected_after_s"].is_null(), "{r}");
    assert!(sim["safe_mode"].is_null(), "{sim}");
    // Pinned to the frozen pose, the program pushes the body on towards its target and never
    // sees it move: measured 109 mm off in 4 s (a live fix stays within a few mm).
    assert!(off_m > 0.02, "the body stayed at the frozen pose: {r}");
    assert!(
        s["realtime"]["links"]["fixes_sent"].as_u64().unwrap_or(0) > 200,
        "frozen fixes are still sent: {}",
        s["realtime"]["links"]
    );
}

/// Every record on `topic` in simulator 1's flight log, in order.
fn records(dir: &Path, topic: &str) -> Vec<Value> {
    let log_dir = dir.join("sim1");
    let mcap = std::fs::read_dir(&log_dir)
        .expect("sim1 log dir")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| p.extension().is_some_and(|x| x == "mcap"))
        .expect("a flight log");
    let bytes = std::fs::read(mcap).expect("flight log");
    let (messages, _) = flight_log::read_messages_lenient(&bytes);
    messages
        .iter()
        .filter(|m| m.topic == topic)
        .filter_map(|m| serde_json::from_slice(&m.data).ok())
        .collect()
}

/// The last `/status/ground_link` record of simulator 1's flight log.
fn ground_link_status(dir: &Path) -> Value {
    records(dir, "/status/ground_link")
        .pop()
        .expect("a /status/ground_link record")
}

#[test]
fn datagram_corrupt_is_refused_on_board_and_latches_stale_fix() {
    let (s, dir) = fly_with(&one_fault("datagram-corrupt", None), FLIGHT_S);
    let r = the_fault(&s, "datagram-corrupt");
    assert_safe_within(&r, "StaleFix", fix_bound_s());
    assert_operator_told(&s, 1, "StaleFix");
    let relay = &s["realtime"]["relays"][0];
    assert!(relay["corrupted"].as_u64().unwrap_or(0) > 20, "{relay}");
    let status = ground_link_status(dir.path());
    eprintln!("relay {relay}; on board /status/ground_link {status}");
    let link = &status["link"];
    let refused = link["refused_parse"].as_u64().unwrap_or(0)
        + link["refused_bad_signature"].as_u64().unwrap_or(0);
    assert!(
        refused > 20,
        "the corrupted datagrams were not refused on board: {status}"
    );
}

#[test]
fn ground_link_drop_latches_stale_fix_within_the_fix_timeout_and_a_cycle() {
    let (s, _dir) = fly_with(&one_fault("ground-link-drop", None), FLIGHT_S);
    let r = the_fault(&s, "ground-link-drop");
    assert_safe_within(&r, "StaleFix", fix_bound_s());
    assert_operator_told(&s, 1, "StaleFix");
    let relay = &s["realtime"]["relays"][0];
    eprintln!("relay {relay}");
    // Both ways: the fixes down, the program's TIMESYNC requests up.
    assert!(relay["dropped_down"].as_u64().unwrap_or(0) > 20, "{relay}");
    assert!(relay["dropped_up"].as_u64().unwrap_or(0) > 20, "{relay}");
}

#[test]
fn sigstop_cuts_the_valves_by_the_watchdog_and_the_program_resumes_loop_stalled() {
    let stop_s = 1.0;
    let (s, _dir) = fly_with(&one_fault("sigstop", Some(stop_s)), FLIGHT_S);
    let r = the_fault(&s, "sigstop");
    assert!(
        (f(&r["undone_at_s"]) - (AT_S + stop_s)).abs() < 0.01,
        "SIGCONT not on time: {r}"
    );
    let watchdog_s = rig().valves.watchdog_timeout_ms * 1e-3;
    let d = &r["detection"];
    // Stopped, it sends no heartbeat: the board's watchdog cuts the valves meanwhile.
    let cut_s = f(&d["watchdog_cut_after_s"]);
    assert!(cut_s <= watchdog_s + SLACK_S, "cut after {cut_s} s: {r}");
    let cut = the_cut(&s);
    assert_eq!(cut["openings_after_restore"], 0, "{cut}");
    // Resumed, its first cycle sees the stall and latches safe.
    let after_s = assert_safe_within(&r, "LoopStalled", stop_s + CYCLE_S + SLACK_S);
    assert!(after_s >= stop_s - 0.01, "safe before SIGCONT? {r}");
    assert_operator_told(&s, 1, "LoopStalled");
}

#[test]
fn kill9_cuts_the_valves_by_the_watchdog_within_its_timeout() {
    let (s, _dir) = fly_with(&one_fault("kill9", None), FLIGHT_S);
    let r = the_fault(&s, "kill9");
    let watchdog_s = rig().valves.watchdog_timeout_ms * 1e-3;
    let cut_s = f(&r["detection"]["watchdog_cut_after_s"]);
    assert!(
        cut_s <= watchdog_s + SLACK_S,
        "cut {:.1} ms after the kill: {r}",
        cut_s * 1e3
    );
    let rt = &s["realtime"];
    assert_eq!(rt["watchdog_cuts"], 1, "{rt}");
    let cut = the_cut(&s);
    assert!(cut["restored_s"].is_null(), "{cut}");
    // Nothing flew after the kill (the log, never closed, may end before it: its unflushed
    // tail is lost).
    let ends = f(&r["detection"]["log_ends_after_s"]);
    assert!(
        ends.is_nan() || ends <= CYCLE_S + 0.01,
        "cycles logged after SIGKILL: {r}"
    );
    assert!(
        rt["onboard"][0]["exit"]
            .as_str()
            .unwrap_or("")
            .contains("9"),
        "{}",
        rt["onboard"][0]
    );
}

#[test]
fn gyro_freeze_latches_stale_gyro_within_the_gyro_timeout_and_a_cycle() {
    let (s, _dir) = fly_with(&one_fault("gyro-freeze", None), FLIGHT_S);
    let r = the_fault(&s, "gyro-freeze");
    // The frozen messages still arrive: the driver drops them by their counter, so the last
    // live sample ages as if the gyro were silent.
    assert!(
        s["realtime"]["links"]["gyro_samples_sent"]
            .as_u64()
            .unwrap_or(0)
            > 700,
        "frozen messages are still sent: {}",
        s["realtime"]["links"]
    );
    assert_safe_within(&r, "StaleGyro", gyro_bound_s());
    assert_operator_told(&s, 1, "StaleGyro");
}

#[test]
fn ground_heartbeat_drop_latches_ground_link_lost_within_its_timeout_and_a_cycle() {
    let timeout_s = rig().safety.ground_heartbeat_timeout_ms * 1e-3;
    // The status is taken 1.5 s before the end: after the detection.
    let (s, _dir) = fly_with(
        &one_fault("ground-heartbeat-drop", None),
        AT_S + timeout_s + 2.5,
    );
    let r = the_fault(&s, "ground-heartbeat-drop");
    let after_s = assert_safe_within(&r, "GroundLinkLost", timeout_s + CYCLE_S + SLACK_S);
    // The last heartbeat came at most one station period (1 s) before the drop.
    assert!(
        after_s >= timeout_s - 1.0 - CYCLE_S,
        "lost {after_s} s after the drop, timeout {timeout_s} s: {r}"
    );
    let relay = &s["realtime"]["relays"][0];
    eprintln!("relay {relay}");
    assert!(
        relay["heartbeats_dropped"].as_u64().unwrap_or(0) >= 2,
        "{relay}"
    );
    // Only the heartbeats: the fixes went on (else it would be StaleFix).
    assert_eq!(relay["dropped_down"], 0, "{relay}");
    assert_operator_told(&s, 1, "GroundLinkLost");
}

#[test]
fn a_starved_program_latches_overrun_streak_after_the_streak_and_a_cycle() {
    let safety = rig().safety;
    let (s, _dir) = fly_with(&one_fault("starve", Some(2.0)), FLIGHT_S);
    let r = the_fault(&s, "starve");
    let bound_s = f64::from(safety.overrun_streak + 1) * CYCLE_S + SLACK_S;
    let after_s = assert_safe_within(&r, "OverrunStreak", bound_s);
    // A streak, not one late cycle: at least the streak less the cycle the stops began in.
    assert!(
        after_s >= f64::from(safety.overrun_streak - 1) * CYCLE_S - 0.005,
        "held {after_s} s after the starving began: {r}"
    );
    let onboard = &s["realtime"]["onboard"][0];
    eprintln!(
        "starve: wake-up late p99 {} ms, max {} ms, largest gap {} ms",
        onboard["wake_late_p99_ms"], onboard["wake_late_max_ms"], onboard["max_cycle_gap_ms"]
    );
    // Late, never stalled: the gaps stay a cycle long.
    assert!(
        f(&onboard["wake_late_max_ms"]) > safety.late_cycle_ms,
        "{onboard}"
    );
    assert!(
        f(&onboard["max_cycle_gap_ms"]) < safety.loop_stall_ms,
        "{onboard}"
    );
    assert_operator_told(&s, 1, "OverrunStreak");
}

/// A tank nearly empty at the start (a rig file whose tank pressure is 0.05 MPa, 5 g of air):
/// the program's estimate of the air left (valves and bearings) falls below the reserve
/// within seconds, and the next cycle holds (a cycle judges the air its start left).
#[test]
fn air_below_the_reserve_holds_on_the_cycle_the_estimate_crosses_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let rig_text = std::fs::read_to_string(repo().join("configs/rig.toml")).expect("rig.toml");
    let pressure = regex_free_replace(&rig_text, "tank_pressure_mpa = ", "0.05");
    let rig_file = dir.path().join("rig.toml");
    std::fs::write(&rig_file, pressure).expect("write the rig");
    let scenario_file = scenario_with_rig("station-keep", &rig_file, dir.path());
    let (s, run) = fly_file(&scenario_file, "", FLIGHT_S, &[]);
    let reserve = rig().safety.air_reserve_fraction;
    let log = cycles(run.path());
    let crossing = log
        .iter()
        .position(|c| f(&c["air_left_fraction"]) < reserve)
        .expect("the estimate fell below the reserve");
    let c = &log[crossing];
    eprintln!(
        "air: below {reserve} at {:.2} s ({:.4} left), mode {} ({})",
        f(&c["time_s"]),
        f(&c["air_left_fraction"]),
        c["mode"],
        c["safe_reason"]
    );
    assert_eq!(c["mode"], "Running", "held before the crossing: {c}");
    let held = &log[crossing + 1];
    assert_eq!(held["mode"], "SafeHold", "{held}");
    assert_eq!(held["safe_reason"], "AirLow", "{held}");
    // Valves closed from that cycle on.
    for later in &log[crossing + 1..] {
        let open = later["valves"]["on_time"].as_array().is_some_and(|v| {
            v.iter().any(|d| {
                d["nanos"].as_u64().unwrap_or(0) > 0 || d["secs"].as_u64().unwrap_or(0) > 0
            })
        });
        assert!(!open, "a valve open after AirLow: {later}");
    }
    assert_operator_told(&s, 1, "AirLow");
}

/// `text` with the value after the first `key` replaced by `value` (to the end of its line
/// or its comment).
fn regex_free_replace(text: &str, key: &str, value: &str) -> String {
    let at = text.find(key).expect("the key is in the file") + key.len();
    let end = text[at..]
        .find(|c: char| c.is_whitespace())
        .map_or(text.len(), |e| at + e);
    format!("{}{value}{}", &text[..at], &text[end..])
}

/// Every `/onboard/cycle` record of simulator 1's flight log.
fn cycles(dir: &Path) -> Vec<Value> {
    records(dir, "/onboard/cycle")
}

#[test]
fn air_empty_leaves_the_thrusters_without_thrust_though_the_valves_open() {
    let (s, _dir) = fly_with(&one_fault("air-empty", None), FLIGHT_S);
    let r = the_fault(&s, "air-empty");
    eprintln!(
        "air-empty: impulse after {} N s, valve open time after {} s",
        r["impulse_after_n_s"], r["valve_open_after_s"]
    );
    assert_eq!(f(&r["impulse_after_n_s"]), 0.0, "{r}");
    // The program, which has no pressure sensor, goes on commanding its valves.
    assert!(f(&r["valve_open_after_s"]) > 0.0, "{r}");
}

#[test]
fn formation_reel_pty_close_latches_reel_lost_within_the_reel_timeout_and_a_cycle() {
    formation_reel_fault("reel-pty-close", None);
}

#[test]
fn formation_reel_garble_latches_reel_lost_within_the_reel_timeout_and_a_cycle() {
    formation_reel_fault("reel-garble", Some(2.0));
}

#[test]
fn formation_reel_fault_bit_latches_reel_fault_within_a_reel_read_and_a_cycle() {
    let reel = rig().reel.expect("the rig has a reel");
    let bound_s = f64::from(reel.loop_period_ms) * 1e-3 + CYCLE_S + SLACK_S;
    formation_fault(
        &one_fault("reel-fault", Some(2.0)),
        "reel-fault",
        "ReelFault",
        bound_s,
    );
}

/// A drifted outer gauge (8 N high) on simulator 1's reel. With the shipped 1 s grace the
/// reel's own over-tension pay-out runs first and its spool hits its current limit: ReelFault
/// (measured 260 ms). With a rig whose `tension_grace_ms` is 100, the tension trigger is
/// what stops it, within that grace and a cycle.
#[test]
fn formation_gauge_offset_latches_tension_out_of_limits_after_the_grace_and_a_cycle() {
    let grace_ms = 100.0;
    let dir = tempfile::tempdir().expect("tempdir");
    let rig_text = std::fs::read_to_string(repo().join("configs/rig.toml")).expect("rig.toml");
    let rig_file = dir.path().join("rig.toml");
    let rig_text = regex_free_replace(&rig_text, "tension_grace_ms = ", &format!("{grace_ms}"));
    std::fs::write(&rig_file, rig_text).expect("write the rig");
    let scenario = scenario_with_rig("floor-deploy-2", &rig_file, dir.path());
    let fault = format!("{}offset_n = 8.0\n", one_fault("gauge-offset", None));
    let (s, _run) = fly_file(&scenario, &fault, FLIGHT_S, &FORMATION_PRIORITIES);
    let r = the_fault_on(&s, "gauge-offset", onboard_index(&s, 1));
    let after_s = assert_safe_within(
        &r,
        "TensionOutOfLimits",
        grace_ms * 1e-3 + CYCLE_S + SLACK_S,
    );
    assert!(
        after_s >= grace_ms * 1e-3 - 0.005,
        "out of limits before the grace: {r}"
    );
    assert_operator_told(&s, 1, "TensionOutOfLimits");
}

#[test]
fn formation_gauge_offset_with_the_shipped_grace_is_stopped_by_the_reel_fault_first() {
    let fault = format!("{}offset_n = 8.0\n", one_fault("gauge-offset", None));
    let grace_s = rig().safety.tension_grace_ms * 1e-3;
    let (_s, r) = formation_fault(&fault, "gauge-offset", "ReelFault", grace_s);
    eprintln!("gauge-offset with the shipped grace: {r}");
}

/// `name`'s scenario file copied into `dir` with its rig file replaced by `rig_file` (its
/// gains still the repository's).
fn scenario_with_rig(name: &str, rig_file: &Path, dir: &Path) -> PathBuf {
    let scenario = std::fs::read_to_string(repo().join(format!("configs/scenarios/{name}.toml")))
        .expect("the scenario")
        .replace("rig = \"../rig.toml\"", &format!("rig = {rig_file:?}"))
        .replace(
            "gains = \"../gains.toml\"",
            &format!("gains = {:?}", repo().join("configs/gains.toml")),
        );
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, scenario).expect("write the scenario");
    path
}

/// The index of simulator `id`'s flight log in the summary.
fn onboard_index(s: &Value, id: u64) -> usize {
    s["realtime"]["onboard"]
        .as_array()
        .and_then(|a| a.iter().position(|o| o["simulator"] == id))
        .expect("the simulator's flight log")
}

/// Fly floor-deploy-2 with `kind` on simulator 1's reel at 4 s: ReelLost in time.
fn formation_reel_fault(kind: &str, for_s: Option<f64>) {
    let bound_s = rig().safety.reel_timeout_ms * 1e-3 + CYCLE_S + SLACK_S;
    formation_fault(&one_fault(kind, for_s), kind, "ReelLost", bound_s);
}

/// Fly floor-deploy-2 with `faults` (one on simulator 1 at 4 s): `reason` within `bound_s`,
/// the operator told, the others held with it.
fn formation_fault(faults: &str, kind: &str, reason: &str, bound_s: f64) -> (Value, Value) {
    let (s, _dir) = fly_scenario("floor-deploy-2", faults, FLIGHT_S, &FORMATION_PRIORITIES);
    let onboard = s["realtime"]["onboard"]
        .as_array()
        .expect("three flight logs");
    let index = onboard
        .iter()
        .position(|o| o["simulator"] == 1)
        .expect("simulator 1's log");
    let r = the_fault_on(&s, kind, index);
    assert_safe_within(&r, reason, bound_s);
    assert_operator_told(&s, 1, reason);
    let others: Vec<String> = onboard
        .iter()
        .map(|o| format!("simulator {}: safe mode {}", o["simulator"], o["safe_mode"]))
        .collect();
    eprintln!(
        "{kind} on simulator 1: {}; served reels {} requests, {} bad",
        others.join("; "),
        s["realtime"]["links"]["reel_requests"],
        s["realtime"]["links"]["reel_bad_requests"]
    );
    (s, r)
}
