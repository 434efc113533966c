//! The same campaign through a single-node Slurm cluster on this machine and locally gives
//! the same run table, byte for byte (the wall times are kept apart).
//!
//! The test starts munged, slurmctld and slurmd with scripts/slurm-local.sh (Debian's
//! slurm-wlm and munge, as root; scripts/setup.sh installs them), submits a 20-run campaign
//! with `sim-backend campaign slurm` as a 4-task array job with a dependent collect job, waits
//! for the collected table, and stops the daemons again.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Stops the cluster however the test ends.
struct Cluster {
    dir: PathBuf,
}

impl Cluster {
    fn start(dir: &Path) -> Cluster {
        let o = Command::new(repo().join("scripts/slurm-local.sh"))
            .arg("start")
            .arg(dir)
            .output()
            .expect("slurm-local.sh runs");
        assert!(
            o.status.success(),
            "the local Slurm cluster did not start (root, slurm-wlm and munge needed: \
             scripts/setup.sh): {}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        );
        Cluster {
            dir: dir.to_path_buf(),
        }
    }

    fn conf(&self) -> PathBuf {
        self.dir.join("slurm.conf")
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let _ = Command::new(repo().join("scripts/slurm-local.sh"))
            .arg("stop")
            .arg(&self.dir)
            .status();
    }
}

#[test]
fn the_same_campaign_through_slurm_gives_the_same_table_as_locally() {
    if std::env::var("CAMPAIGN_SLURM_TEST").as_deref() == Ok("skip") {
        eprintln!("CAMPAIGN_SLURM_TEST=skip: not run");
        return;
    }
    let dir = tempfile::tempdir().expect("temp dir");
    let shipped = repo().join("configs/campaigns/floor-deploy-2-robustness.toml");
    let text = std::fs::read_to_string(&shipped)
        .expect("campaign")
        .replace("runs = 200", "runs = 20")
        .replace(
            "scenario = \"../scenarios/",
            &format!(
                "scenario = \"{}",
                repo().join("configs/scenarios/").display()
            ),
        );
    let file = dir.path().join("robustness-20.toml");
    std::fs::write(&file, text).expect("write campaign");

    let cluster = Cluster::start(&dir.path().join("slurm"));
    let slurm_out = dir.path().join("slurm-out");
    let o = Command::new(env!("CARGO_BIN_EXE_sim-backend"))
        .args(["campaign", "slurm"])
        .arg(&file)
        .arg("--out")
        .arg(&slurm_out)
        .args(["--shards", "4"])
        .env("SLURM_CONF", cluster.conf())
        .env("TESTBED_LOG", "off")
        .output()
        .expect("campaign slurm runs");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(stdout.contains("submitted array job"), "{stdout}");
    let script =
        std::fs::read_to_string(slurm_out.join("slurm/shard.sbatch")).expect("array script");
    assert!(script.contains("#SBATCH --array=0-3"), "{script}");
    let collect =
        std::fs::read_to_string(slurm_out.join("slurm/collect.sbatch")).expect("collect script");
    assert!(collect.contains("campaign collect"), "{collect}");

    // The dependent collect job writes the report last.
    let started = Instant::now();
    let report = slurm_out.join("report.md");
    while !report.exists() {
        assert!(
            started.elapsed() < Duration::from_secs(900),
            "no collected report after 15 min; squeue: {}",
            String::from_utf8_lossy(
                &Command::new("squeue")
                    .env("SLURM_CONF", cluster.conf())
                    .output()
                    .map(|o| o.stdout)
                    .unwrap_or_default()
            )
        );
        std::thread::sleep(Duration::from_millis(500));
    }
    let parts: Vec<_> = std::fs::read_dir(slurm_out.join("rows"))
        .expect("rows")
        .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().to_string()))
        .collect();
    assert_eq!(parts.len(), 4, "one part file per array task: {parts:?}");
    let through_slurm = std::fs::read_to_string(slurm_out.join("runs.csv")).expect("runs.csv");
    drop(cluster);

    let local_out = dir.path().join("local-out");
    let o = Command::new(env!("CARGO_BIN_EXE_sim-backend"))
        .args(["campaign", "run"])
        .arg(&file)
        .arg("--out")
        .arg(&local_out)
        .args(["--jobs", "2", "--quiet"])
        .env("TESTBED_LOG", "off")
        .output()
        .expect("campaign run runs");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let local = std::fs::read_to_string(local_out.join("runs.csv")).expect("runs.csv");
    assert_eq!(through_slurm.lines().count(), 21);
    assert_eq!(
        through_slurm, local,
        "the Slurm table differs from the local one"
    );
}
