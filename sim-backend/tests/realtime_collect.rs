//! `groundctl collect <run-id>` on a real-time HIL run: three `fly` processes started by the
//! operator (`hil --operator`, which starts the run with a fresh run id as `groundctl start
//! --at` does), then the run's three flight logs, the vision log and the station's own log
//! gathered by run id into one folder, and the manifest checked against the files. Real
//! time, real processes: in nextest's real-time group, taking every thread.

mod rt_common;

use rt_common::{built, repo};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn sha256_hex(path: &Path) -> String {
    let out = Command::new("sha256sum")
        .arg(path)
        .output()
        .expect("sha256sum");
    String::from_utf8_lossy(&out.stdout)
        .split_whitespace()
        .next()
        .unwrap_or_default()
        .to_string()
}

#[test]
fn collect_gathers_a_hil_runs_logs_by_run_id_with_a_manifest_that_matches_the_files() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("run");
    std::fs::create_dir(&out).expect("mkdir");
    let start = Instant::now();
    let mut hil = Command::new(env!("CARGO_BIN_EXE_sim-backend"))
        .args(["--log", "warn", "hil"])
        .arg(repo().join("configs/scenarios/three-hold.toml"))
        .arg("--out")
        .arg(&out)
        .arg("--firmware")
        .arg(built("firmware-host"))
        .args([
            "--duration-s",
            "10",
            "--operator",
            "--stagger-s",
            "0.5",
            "--start-in-s",
            "2",
        ])
        .args([
            "--pwm-priority",
            "70",
            "--control-priority",
            "60",
            "--plant-priority",
            "30",
        ])
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(out.join("hil.log")).expect("hil log"))
        .spawn()
        .expect("start sim-backend hil");
    let until = Instant::now() + Duration::from_secs(90);
    let status = loop {
        if let Some(s) = hil.try_wait().expect("try_wait") {
            break s;
        }
        if Instant::now() > until {
            let _ = hil.kill();
            panic!("hil did not finish within 90 s");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(
        status.success(),
        "hil failed: {}",
        std::fs::read_to_string(out.join("hil.log")).unwrap_or_default()
    );
    let t_hil = start.elapsed().as_secs_f64();
    let summary: Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("summary.json")).expect("summary.json"),
    )
    .expect("JSON");
    let run_id = summary["realtime"]["operator"]["run_id"]
        .as_u64()
        .expect("the operator's run id");
    // A vision log as the vision service leaves it beside the run (this run has no camera in
    // the loop; `hil --vision` writes the same file).
    std::fs::write(out.join("vision.log"), "vision: tracking 3 markers\n").expect("write");

    let folder = dir.path().join("collected");
    let t = Instant::now();
    let collect = Command::new(built("groundctl"))
        .arg("--config")
        .arg(out.join("ground-station.toml"))
        .arg("collect")
        .arg(run_id.to_string())
        .arg("--out")
        .arg(&folder)
        .output()
        .expect("groundctl collect");
    let t_collect = t.elapsed().as_secs_f64();
    assert!(
        collect.status.success(),
        "{}{}",
        String::from_utf8_lossy(&collect.stdout),
        String::from_utf8_lossy(&collect.stderr)
    );
    let manifest: Value = serde_json::from_str(
        &std::fs::read_to_string(folder.join("manifest.json")).expect("manifest.json"),
    )
    .expect("JSON");
    assert_eq!(manifest["run_id"].as_u64(), Some(run_id));
    let files = manifest["files"].as_array().expect("files");
    let mut sims = Vec::new();
    for f in files {
        let name = f["file"].as_str().expect("name");
        let path = folder.join(name);
        let meta = std::fs::metadata(&path).unwrap_or_else(|_| panic!("{name} is in the folder"));
        assert_eq!(f["size"].as_u64(), Some(meta.len()), "{name}: size");
        assert_eq!(
            f["sha256"].as_str(),
            Some(sha256_hex(&path).as_str()),
            "{name}: sha256"
        );
        let source = PathBuf::from(f["source"].as_str().expect("source"));
        assert_eq!(
            std::fs::read(&source).expect("the source"),
            std::fs::read(&path).expect("the copy"),
            "{name} is a copy of {}",
            source.display()
        );
        if f["kind"] == "flight log" {
            let sim = f["simulator"].as_u64().expect("simulator");
            assert!(
                source.starts_with(out.join(format!("sim{sim}"))),
                "{source:?}"
            );
            sims.push(sim);
        }
    }
    sims.sort_unstable();
    assert_eq!(
        sims,
        [1, 2, 3],
        "the three on-board flight logs: {manifest}"
    );
    for kind in ["vision log", "station log"] {
        assert!(
            files.iter().any(|f| f["kind"] == kind),
            "no {kind}: {manifest}"
        );
    }
    let station_log =
        std::fs::read_to_string(folder.join("groundctl.jsonl")).expect("the station log");
    assert!(
        station_log.contains(&format!("\"run_id\":{run_id}")),
        "the station log records the run's start"
    );
    // Another run id: nothing carries it.
    let none = Command::new(built("groundctl"))
        .arg("--config")
        .arg(out.join("ground-station.toml"))
        .arg("collect")
        .arg((run_id + 1000).to_string())
        .arg("--out")
        .arg(dir.path().join("none"))
        .output()
        .expect("groundctl collect");
    assert_eq!(none.status.code(), Some(4));
    println!("hil {t_hil:.1} s, collect {t_collect:.2} s");
}
