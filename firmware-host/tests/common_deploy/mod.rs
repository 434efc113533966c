//! What the package, scratch-root and deploy tests share: the binaries, `scripts/package.sh`
//! on them, the planner's profiles, and a command runner that says what failed.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Instant;

pub const KEY: &str = "00112233445566778899aabbccddeeff00112233445566778899aabbccddeeff\n";

pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .canonicalize()
        .expect("the repository")
}

/// `target/<profile>`: firmware-host is this test's own binary; groundctl is built beside it
/// (`cargo build -p ground-station`, or nextest with `--workspace`).
pub fn bin_dir() -> PathBuf {
    let dir = Path::new(env!("CARGO_BIN_EXE_firmware-host"))
        .parent()
        .expect("the binary's directory")
        .to_path_buf();
    assert!(
        dir.join("groundctl").is_file(),
        "{} is missing: build it first (cargo build -p ground-station, or run nextest with \
         --workspace)",
        dir.join("groundctl").display()
    );
    dir
}

/// Run a command; panic with its output unless it exits 0.
pub fn run(cmd: &mut Command) -> Output {
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("cannot run {cmd:?}: {e}"));
    assert!(
        out.status.success(),
        "{cmd:?} failed ({}):\n{}{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

pub fn text(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// Build the package from this build's binaries into `out` with Debian revision `revision`;
/// returns the .deb and how long it took.
pub fn package(out: &Path, revision: u32) -> (PathBuf, f64) {
    let start = Instant::now();
    let result = run(Command::new(repo().join("scripts/package.sh"))
        .arg("--bin-dir")
        .arg(bin_dir())
        .arg("--out")
        .arg(out)
        .arg("--revision")
        .arg(revision.to_string()));
    let stdout = String::from_utf8_lossy(&result.stdout);
    let deb = PathBuf::from(
        stdout
            .lines()
            .last()
            .expect("package.sh prints the .deb")
            .trim(),
    );
    assert!(deb.is_file(), "{} was not made", deb.display());
    (deb, start.elapsed().as_secs_f64())
}

/// The planner's floor-deploy-2 profiles, `profile-sim<N>.csv`, written into `dir`.
pub fn write_profiles(dir: &Path) {
    let loaded =
        testbed_config::load_scenario(&repo().join("configs/scenarios/floor-deploy-2.toml"))
            .expect("the floor-deploy-2 scenario");
    let plan = guidance::plan::plan(&loaded, None).expect("the plan");
    for s in &plan.simulators {
        std::fs::write(
            dir.join(format!("profile-sim{}.csv", s.header.simulator_id)),
            guidance::profile::write_profile(&s.header, &s.samples),
        )
        .expect("write the profile");
    }
}

/// Every tool the test needs is installed, or the test fails naming it (never skips).
pub fn require_tools(tools: &[&str]) {
    let missing: Vec<&str> = tools
        .iter()
        .copied()
        .filter(|t| {
            !Command::new("sh")
                .arg("-c")
                .arg(format!("command -v {t}"))
                .output()
                .is_ok_and(|o| o.status.success())
        })
        .collect();
    assert!(
        missing.is_empty(),
        "missing {missing:?}: run scripts/setup.sh (it installs them)"
    );
}

/// The target directory (`target/`, or `CARGO_TARGET_DIR`).
pub fn target_dir() -> PathBuf {
    bin_dir()
        .parent()
        .expect("the target directory")
        .to_path_buf()
}

/// The packages the scratch root has beyond `--variant=apt`: useradd (passwd), sshd for the
/// deploy test, ps.
pub const INCLUDE: &str = "passwd,openssh-server,procps";

/// The cached bookworm root tarball under `target/scratch-root/`, made by mmdebstrap on
/// first use (written beside and renamed, so two tests never see half a tarball).
pub fn root_tarball() -> PathBuf {
    let dir = target_dir().join("scratch-root");
    std::fs::create_dir_all(&dir).expect("mkdir scratch-root");
    let tar = dir.join(format!("bookworm-{}.tar", INCLUDE.replace(',', "+")));
    // Two test binaries may want the root at once (nextest runs them side by side): one makes
    // it while the other waits on the lock, then finds it made. Two mmdebstraps at once fail.
    let lock_file = std::fs::File::create(dir.join("make.lock")).expect("the lock file");
    // SAFETY: flock on an open file descriptor we own; it is released when the file closes.
    let locked = unsafe { libc::flock(std::os::fd::AsRawFd::as_raw_fd(&lock_file), libc::LOCK_EX) };
    assert_eq!(locked, 0, "flock {}", dir.join("make.lock").display());
    if !tar.is_file() {
        let partial = dir.join(format!("partial-{}.tar", std::process::id()));
        let start = Instant::now();
        let mmdebstrap = || {
            let mut cmd = Command::new("mmdebstrap");
            cmd.args(["--variant=apt", "--mode=root", "--quiet"])
                .arg(format!("--include={INCLUDE}"))
                .arg("bookworm")
                .arg(&partial);
            cmd
        };
        // On a fresh machine the downloads from the mirror have failed now and then ("apt
        // download failed"), twice in a row once, and the same command then worked: up to
        // four tries, waiting a little longer before each.
        const TRIES: u32 = 4;
        for attempt in 1..TRIES {
            let out = mmdebstrap().output();
            if out.as_ref().is_ok_and(|o| o.status.success()) {
                break;
            }
            eprintln!("mmdebstrap failed (try {attempt} of {TRIES}: {out:?}); trying again");
            let _ = std::fs::remove_file(&partial);
            std::thread::sleep(std::time::Duration::from_secs(10 * u64::from(attempt)));
        }
        if !partial.is_file() {
            run(&mut mmdebstrap());
        }
        std::fs::rename(&partial, &tar).expect("rename the tarball");
        eprintln!(
            "mmdebstrap made {} in {:.1} s",
            tar.display(),
            start.elapsed().as_secs_f64()
        );
    }
    tar
}
