//! Real-time HIL: `sim-backend hil` serves the simulated rig in real time and flies the
//! unmodified `firmware-host fly` as its own process against it (docs/realtime-hil.md).
//!
//! Real time, real processes: these tests run in nextest's real-time group. They need the
//! `firmware-host` binary built next to this test's executable (`cargo build -p
//! firmware-host`, or nextest with `--workspace`, which builds every workspace binary).

mod rt_common;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use rt_common::{firmware, repo};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// `target/<profile>/vision`, the position-determination service (built by nextest with
/// `--workspace`, or `cargo build -p vision`).
fn vision_program() -> PathBuf {
    let path = firmware().with_file_name("vision");
    assert!(
        path.is_file(),
        "{} is missing: build it first (cargo build -p vision, or run nextest with \
         --workspace)",
        path.display()
    );
    path
}

/// `hil` with `fly` started `fly_after_s` after serve, so the program's clock is well apart
/// from serve's and the edges land at the right time only through the learnt epoch offset.
fn start_hil(out: &Path, duration_s: f64, fly_after_s: f64) -> Child {
    start_hil_of("station-keep", out, duration_s, fly_after_s)
}

fn start_hil_of(scenario: &str, out: &Path, duration_s: f64, fly_after_s: f64) -> Child {
    start_hil_with(scenario, out, duration_s, fly_after_s, &[])
}

/// The real-time priorities a three-simulator run takes on two shared cores: each program's
/// PWM and control threads above the reel loops (theirs and the served twins', rig.toml
/// [reel] loop_rt_priority), the plant below them.
const FORMATION_PRIORITIES: [&str; 6] = [
    "--pwm-priority",
    "70",
    "--control-priority",
    "60",
    "--plant-priority",
    "30",
];

fn start_hil_with(
    scenario: &str,
    out: &Path,
    duration_s: f64,
    fly_after_s: f64,
    extra: &[&str],
) -> Child {
    Command::new(env!("CARGO_BIN_EXE_sim-backend"))
        .args(["--log", "warn", "hil"])
        .arg(repo().join(format!("configs/scenarios/{scenario}.toml")))
        .arg("--out")
        .arg(out)
        .arg("--firmware")
        .arg(firmware())
        .args(["--duration-s", &duration_s.to_string()])
        .args(["--fly-after-s", &fly_after_s.to_string()])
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

/// The fly process's pid, once hil has started it.
fn fly_pid(out: &Path) -> Pid {
    let path = out.join("fly-sim1.pid");
    let until = Instant::now() + Duration::from_secs(10);
    loop {
        if let Some(pid) = std::fs::read_to_string(&path)
            .ok()
            .and_then(|t| t.trim().parse::<i32>().ok())
        {
            return Pid::from_raw(pid);
        }
        assert!(Instant::now() < until, "no {}", path.display());
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

fn u(v: &Value) -> u64 {
    v.as_u64().unwrap_or(u64::MAX)
}

#[test]
fn station_keep_in_real_time_against_the_fly_process_holds_within_2_mm_and_2_mrad() {
    let dir = tempfile::tempdir().expect("tempdir");
    let hil = start_hil(dir.path(), 62.0, 2.0);
    let s = finish(hil, dir.path(), Duration::from_secs(120));
    let sim = &s["simulators"][0];
    let rt = &s["realtime"];
    let links = &rt["links"];
    let onboard = &rt["onboard"][0];
    eprintln!(
        "real-time station-keep: pos_err_rms {:.5} m (lockstep 0.00074), heading_err_rms {:.5} rad \
         (lockstep 0.0008); {} steps, {} late (max {:.2} ms); PWM edge lateness p50 {:.3} ms, \
         p99 {:.3} ms, max {:.3} ms; {} missed deadlines, largest cycle gap {:.1} ms; links {}",
        f(&sim["pos_err_rms_m"]),
        f(&sim["heading_err_rms_rad"]),
        rt["steps"],
        rt["late_steps"],
        f(&rt["max_step_lateness_ms"]),
        f(&onboard["edge_lateness_p50_ms"]),
        f(&onboard["edge_lateness_p99_ms"]),
        f(&onboard["edge_lateness_max_ms"]),
        onboard["missed_deadlines"],
        f(&onboard["max_cycle_gap_ms"]),
        links
    );
    assert!(f(&sim["pos_err_rms_m"]) <= 0.002, "{sim}");
    assert!(f(&sim["heading_err_rms_rad"]) <= 0.002, "{sim}");
    assert!(sim["safe_mode"].is_null(), "safe mode: {sim}");
    assert_eq!(u(&s["overruns"]), 0, "missed deadlines: {onboard}");
    assert!(u(&onboard["cycles"]) >= 900, "{onboard}");
    assert!(onboard["complete"].as_bool().unwrap_or(false), "{onboard}");
    for seam in ["gyro", "feed", "valve", "reel"] {
        assert_eq!(
            u(&onboard["seam_errors"][seam]),
            0,
            "seam {seam}: {onboard}"
        );
    }
    assert_eq!(u(&rt["watchdog_cuts"]), 0, "{rt}");
    // The run is signed (hil's default): the station refused nothing of the program's.
    for count in [
        "valve_malformed",
        "valve_seq_gaps",
        "valve_edges_late",
        "fix_send_errors",
        "gyro_write_drops",
        "gyro_write_errors",
        "station_refused_unsigned",
        "station_refused_bad_signature",
        "station_refused_replay",
    ] {
        assert_eq!(u(&links[count]), 0, "`{count}`: {links}");
    }
    assert!(u(&links["fixes_sent"]) > 1500, "{links}");
    assert!(u(&links["timesync_answered"]) > 1000, "{links}");
    assert!(u(&links["gyro_samples_sent"]) > 5000, "{links}");
    assert!(u(&links["heartbeats"]) > 900, "{links}");
}

/// The one cut of a run, checked: within 120 ms of the last heartbeat, no valve open after.
fn assert_cut_in_time(s: &Value) -> Value {
    let rt = &s["realtime"];
    assert!(u(&rt["watchdog_cuts"]) >= 1, "no valve-power cut: {rt}");
    let cut = rt["cuts"][0].clone();
    let after_ms = (f(&cut["cut_s"]) - f(&cut["last_heartbeat_s"])) * 1e3;
    eprintln!("valve power cut {after_ms:.1} ms after the last heartbeat: {cut}");
    assert!(
        after_ms <= 120.0,
        "cut {after_ms:.1} ms after the last heartbeat"
    );
    assert_eq!(f(&cut["valve_open_while_cut_s"]), 0.0, "{cut}");
    cut
}

#[test]
fn after_kill_9_of_fly_the_valve_power_is_cut_within_120_ms_and_no_valve_opens() {
    let dir = tempfile::tempdir().expect("tempdir");
    let hil = start_hil(dir.path(), 12.0, 0.0);
    let pid = fly_pid(dir.path());
    std::thread::sleep(Duration::from_secs(6));
    kill(pid, Signal::SIGKILL).expect("SIGKILL");
    let s = finish(hil, dir.path(), Duration::from_secs(60));
    let cut = assert_cut_in_time(&s);
    assert!(cut["restored_s"].is_null(), "power came back: {cut}");
    assert_eq!(u(&s["realtime"]["watchdog_cuts"]), 1);
}

/// SIGSTOP for a second, then SIGCONT: the summary of the run.
fn stopped_for_a_second() -> Value {
    let dir = tempfile::tempdir().expect("tempdir");
    let hil = start_hil(dir.path(), 12.0, 0.0);
    let pid = fly_pid(dir.path());
    std::thread::sleep(Duration::from_secs(6));
    kill(pid, Signal::SIGSTOP).expect("SIGSTOP");
    std::thread::sleep(Duration::from_secs(1));
    kill(pid, Signal::SIGCONT).expect("SIGCONT");
    finish(hil, dir.path(), Duration::from_secs(60))
}

#[test]
fn after_sigstop_for_a_second_the_valves_are_cut_within_120_ms_until_heartbeats_resume() {
    let s = stopped_for_a_second();
    let cut = assert_cut_in_time(&s);
    assert!(
        !cut["restored_s"].is_null(),
        "heartbeats never resumed: {cut}"
    );
    assert!(
        f(&cut["restored_s"]) - f(&cut["cut_s"]) >= 0.5,
        "power came back before the program resumed: {cut}"
    );
    eprintln!(
        "after SIGCONT the program reports: {}",
        s["realtime"]["onboard"][0]
    );
}

#[test]
fn after_sigstop_for_a_second_fly_resumes_safe_and_opens_no_valve() {
    let s = stopped_for_a_second();
    let cut = assert_cut_in_time(&s);
    let onboard = &s["realtime"]["onboard"][0];
    assert_eq!(
        u(&cut["openings_after_restore"]),
        0,
        "a valve opened after the program resumed: {cut}; on board: {onboard}"
    );
    assert!(!onboard["safe_mode"].is_null(), "no safe mode: {onboard}");
}

/// The shortened floor-deploy-2: the spin-up, the hold and the start of the deployment.
const DEPLOY_SHORT_S: f64 = 35.0;

#[test]
fn floor_deploy_2_shortened_with_three_fly_processes_tracks_as_lockstep_does() {
    // Lockstep first, same seed and duration, for the comparison.
    let mut loaded =
        testbed_config::load_scenario(&repo().join("configs/scenarios/floor-deploy-2.toml"))
            .expect("floor-deploy-2 loads");
    loaded.scenario.duration_s = DEPLOY_SHORT_S;
    let lockstep_dir = tempfile::tempdir().expect("tempdir");
    let lockstep = sim_backend::runner::run_scenario(&loaded, lockstep_dir.path(), &mut |_| {})
        .expect("the lockstep run");
    let want = lockstep
        .summary
        .formation
        .clone()
        .expect("lockstep formation figures");

    let dir = tempfile::tempdir().expect("tempdir");
    let hil = start_hil_with(
        "floor-deploy-2",
        dir.path(),
        DEPLOY_SHORT_S,
        0.0,
        &FORMATION_PRIORITIES,
    );
    let s = finish(hil, dir.path(), Duration::from_secs(120));
    let got = &s["formation"];
    let rt = &s["realtime"];
    let links = &rt["links"];
    eprintln!(
        "real-time floor-deploy-2 ({DEPLOY_SHORT_S} s): theta rms {:.5} rad (lockstep {:.5}), \
         position rms {:.5} m (lockstep {:.5}), tension against the set-point rms {:.4} N \
         (lockstep {:.4}), {} slack events; {} late steps (max {:.1} ms); links {links}; \
         on board {}",
        f(&got["theta_err_rms_rad"]),
        want.theta_err_rms_rad,
        f(&got["pos_err_rms_m"]),
        want.pos_err_rms_m,
        f(&got["tension_err_rms_N"]),
        want.tension_err_rms_n,
        got["slack_events"],
        rt["late_steps"],
        f(&rt["max_step_lateness_ms"]),
        rt["onboard"]
    );
    // A run judged on no flown cycle would have nothing to be wrong about.
    for key in ["theta_err_rms_rad", "pos_err_rms_m", "tension_err_rms_N"] {
        assert!(f(&got[key]) > 0.0, "`{key}` judged on no cycle: {got}");
    }
    // 1 mrad and 1 mm of slack so that a lockstep figure near zero does not demand zero.
    assert!(
        f(&got["theta_err_rms_rad"]) <= 1.5 * want.theta_err_rms_rad + 1e-3,
        "theta: {got}"
    );
    assert!(
        f(&got["pos_err_rms_m"]) <= 1.5 * want.pos_err_rms_m + 1e-3,
        "position: {got}"
    );
    assert!(f(&got["tension_err_rms_N"]) <= 0.03, "tension: {got}");
    assert_eq!(u(&got["slack_events"]), 0, "{got}");
    assert_eq!(u(&s["overruns"]), 0, "missed deadlines: {rt}");
    assert_eq!(u(&rt["watchdog_cuts"]), 0, "{rt}");
    // Three programs and the plant on two shared cores: an edge may reach serve a little
    // after the plant's lag (counted and reported, applied at once); no message is malformed
    // and no reel request corrupt.
    for count in [
        "valve_malformed",
        "fix_send_errors",
        "gyro_write_drops",
        "gyro_write_errors",
        "reel_bad_requests",
    ] {
        assert_eq!(u(&links[count]), 0, "`{count}`: {links}");
    }
    assert!(
        u(&links["valve_edges_late"]) * 10 <= u(&links["valve_messages"]),
        "more than one edge in ten reached serve after the plant's lag: {links}"
    );
    assert!(u(&links["reel_requests"]) > 1000, "{links}");
    let onboard = rt["onboard"].as_array().expect("three flight logs");
    assert_eq!(onboard.len(), 3);
    for o in onboard {
        assert!(o["safe_mode"].is_null(), "safe mode: {o}");
        assert!(o["complete"].as_bool().unwrap_or(false), "{o}");
        for seam in ["gyro", "feed", "valve", "reel"] {
            assert_eq!(u(&o["seam_errors"][seam]), 0, "seam {seam}: {o}");
        }
    }
    for sim in s["simulators"].as_array().expect("simulators") {
        assert_eq!(u(&sim["floor_contacts"]), 0, "{sim}");
    }
}

#[test]
fn station_keep_with_the_vision_service_in_the_loop_holds_within_3_mm_on_fixes_at_the_frame_rate() {
    let dir = tempfile::tempdir().expect("tempdir");
    let vision = vision_program();
    let hil = start_hil_with(
        "station-keep",
        dir.path(),
        62.0,
        2.0,
        // The renderer and vision share the two cores with the program: it runs SCHED_FIFO,
        // as on the rig, so their frames cannot delay its cycles.
        &[
            "--vision",
            "--vision-program",
            vision.to_str().expect("a UTF-8 path"),
            "--pwm-priority",
            "70",
            "--control-priority",
            "60",
        ],
    );
    let s = finish(hil, dir.path(), Duration::from_secs(120));
    let sim = &s["simulators"][0];
    let rt = &s["realtime"];
    let camera = &rt["camera"];
    let onboard = &rt["onboard"][0];
    let rate_hz = f(&camera["frame_rate_hz"]);
    let fixes_hz = f(&onboard["fixes_used"]) / 62.0;
    eprintln!(
        "station-keep with vision in the loop: pos_err_rms {:.5} m, heading_err_rms {:.5} rad; \
         camera {camera}; fixes used {:.1} Hz of {rate_hz} Hz; vision {}",
        f(&sim["pos_err_rms_m"]),
        f(&sim["heading_err_rms_rad"]),
        fixes_hz,
        rt["vision_exit"]
    );
    assert!(f(&sim["pos_err_rms_m"]) <= 0.003, "{sim}");
    assert!(sim["safe_mode"].is_null(), "safe mode: {sim}");
    assert_eq!(u(&s["overruns"]), 0, "missed deadlines: {onboard}");
    // Serve's own station sent nothing: every fix came from vision.
    assert_eq!(u(&rt["links"]["fixes_sent"]), 0, "{rt}");
    assert!(
        u(&camera["frames_sent"]) >= u(&camera["frames_captured"]) * 95 / 100,
        "frames not sent: {camera}"
    );
    // The fixes the program used came at the camera's frame rate (the first seconds, before
    // TIMESYNC converges and the tracker acquires, are part of the 62 s).
    assert!(
        fixes_hz >= 0.9 * rate_hz,
        "fixes at {fixes_hz:.1} Hz: {onboard}"
    );
    assert_eq!(
        rt["vision_exit"].as_str(),
        Some("exit status: 0"),
        "vision did not end with the stream: {rt}"
    );
}
