//! `firmware-host check-config` on the shipped on-board sets (configs/onboard/sim1..3.toml with
//! configs/rig.toml and gains.toml, the planner's floor-deploy-2 profiles and a key in place),
//! on a broken file, and on key files with the wrong permissions.
//!
//! The shipped on-board files name two absolute paths of the installed PC
//! (`/var/lib/firmware-host/profile-sim<N>.csv` and `/etc/firmware-host/link.key`); the test
//! copies the set into a temporary directory in the installed layout and points those two
//! lines into it. Nothing else of the files is changed.

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const KEY: &str = "00112233445566778899aabbccddeeff00112233445566778899aabbccddeeff\n";

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The installed layout (`<dir>/rig.toml`, `<dir>/gains.toml`, `<dir>/onboard/sim<N>.toml`,
/// `<dir>/profile-sim<N>.csv`, `<dir>/link.key` mode 0600) in a temporary directory.
struct Set {
    dir: tempfile::TempDir,
}

impl Set {
    fn new() -> Set {
        let dir = tempfile::tempdir().expect("tempdir");
        let configs = repo().join("configs");
        for f in ["rig.toml", "gains.toml"] {
            std::fs::copy(configs.join(f), dir.path().join(f)).expect("copy");
        }
        std::fs::create_dir(dir.path().join("onboard")).expect("mkdir");
        let loaded = testbed_config::load_scenario(&configs.join("scenarios/floor-deploy-2.toml"))
            .expect("the floor-deploy-2 scenario");
        let plan = guidance::plan::plan(&loaded, None).expect("the plan");
        for s in &plan.simulators {
            let path = dir
                .path()
                .join(format!("profile-sim{}.csv", s.header.simulator_id));
            std::fs::write(
                path,
                guidance::profile::write_profile(&s.header, &s.samples),
            )
            .expect("write the profile");
        }
        for n in 1..=3 {
            let text = std::fs::read_to_string(configs.join(format!("onboard/sim{n}.toml")))
                .expect("read the on-board file");
            let text = text
                .replace(
                    "/var/lib/firmware-host/",
                    &format!("{}/", dir.path().display()),
                )
                .replace(
                    "/etc/firmware-host/link.key",
                    &dir.path().join("link.key").display().to_string(),
                );
            std::fs::write(dir.path().join(format!("onboard/sim{n}.toml")), text)
                .expect("write the on-board file");
        }
        let set = Set { dir };
        std::fs::write(set.key(), KEY).expect("write the key");
        set.chmod_key(0o600);
        set
    }

    fn key(&self) -> PathBuf {
        self.dir.path().join("link.key")
    }

    fn onboard(&self, n: u8) -> PathBuf {
        self.dir.path().join(format!("onboard/sim{n}.toml"))
    }

    fn chmod_key(&self, mode: u32) {
        std::fs::set_permissions(self.key(), std::fs::Permissions::from_mode(mode)).expect("chmod");
    }
}

fn check_config(onboard: &Path, extra: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_firmware-host"))
        .arg("check-config")
        .arg("--onboard")
        .arg(onboard)
        .args(extra)
        .output()
        .expect("run firmware-host check-config")
}

fn text(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

#[test]
fn the_shipped_sets_pass_with_a_key_in_place() {
    let set = Set::new();
    for n in 1..=3 {
        let out = check_config(&set.onboard(n), &[]);
        let t = text(&out);
        assert_eq!(out.status.code(), Some(0), "sim{n}:\n{t}");
        for what in [
            "on-board file valid",
            "rig file valid",
            "gains file valid",
            "signing key valid",
            "the profile passes the arm check",
        ] {
            assert!(t.contains(what), "sim{n}: no `{what}` in\n{t}");
        }
    }
    // A 0400 key is as good as a 0600 one.
    set.chmod_key(0o400);
    let out = check_config(&set.onboard(2), &[]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out));
}

#[test]
fn a_broken_file_fails_naming_the_file_and_the_key() {
    let set = Set::new();
    // A gains value out of range.
    let gains = set.dir.path().join("gains.toml");
    let g = std::fs::read_to_string(&gains).expect("read gains");
    let broken = toml_edit_kp(&g);
    std::fs::write(&gains, broken).expect("write gains");
    let out = check_config(&set.onboard(1), &[]);
    let t = text(&out);
    assert_eq!(out.status.code(), Some(1), "{t}");
    assert!(
        t.contains(&gains.display().to_string()) && t.contains("attitude.kp_nm_per_rad"),
        "the file and the key are named:\n{t}"
    );

    // An unknown key in the on-board file.
    let set = Set::new();
    let onboard = set.onboard(3);
    let o = std::fs::read_to_string(&onboard).expect("read");
    std::fs::write(
        &onboard,
        o.replace(
            "lock_memory = true",
            "lock_memory = true\nlock_memroy = true",
        ),
    )
    .expect("write");
    let out = check_config(&onboard, &[]);
    let t = text(&out);
    assert_eq!(out.status.code(), Some(1), "{t}");
    assert!(
        t.contains(&onboard.display().to_string()) && t.contains("realtime.lock_memroy"),
        "the file and the key are named:\n{t}"
    );

    // A profile that is not there.
    let set = Set::new();
    let profile = set.dir.path().join("profile-sim2.csv");
    std::fs::remove_file(&profile).expect("rm");
    let out = check_config(&set.onboard(2), &[]);
    let t = text(&out);
    assert_eq!(out.status.code(), Some(1), "{t}");
    assert!(
        t.contains(&profile.display().to_string()) && t.contains("`profile`"),
        "{t}"
    );
}

/// The gains file with `[attitude] kp_nm_per_rad` made negative.
fn toml_edit_kp(text: &str) -> String {
    let line = text
        .lines()
        .find(|l| l.starts_with("kp_nm_per_rad"))
        .expect("the gains file has [attitude] kp_nm_per_rad");
    text.replacen(line, "kp_nm_per_rad = -1.0", 1)
}

#[test]
fn a_key_readable_by_others_or_owned_by_another_user_is_refused() {
    let set = Set::new();
    let key = set.key().display().to_string();
    for mode in [0o644, 0o640, 0o604, 0o660] {
        set.chmod_key(mode);
        let out = check_config(&set.onboard(1), &[]);
        let t = text(&out);
        assert_eq!(out.status.code(), Some(1), "mode {mode:o}:\n{t}");
        assert!(
            t.contains(&key) && t.contains(&format!("mode {mode:04o}")),
            "mode {mode:o}: the key file and its mode are named:\n{t}"
        );
    }
    set.chmod_key(0o600);
    // Owned by this user, but the program is to run as another.
    let me = nix::unistd::geteuid().as_raw();
    let other = (me + 4242).to_string();
    let out = check_config(&set.onboard(1), &["--key-owner", &other]);
    let t = text(&out);
    assert_eq!(out.status.code(), Some(1), "{t}");
    assert!(t.contains(&key) && t.contains("owned by uid"), "{t}");
    let out = check_config(&set.onboard(1), &["--key-owner", &me.to_string()]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out));
    // A key that is not 64 hex digits.
    std::fs::write(set.key(), "0011\n").expect("write");
    let out = check_config(&set.onboard(1), &[]);
    let t = text(&out);
    assert_eq!(out.status.code(), Some(1), "{t}");
    assert!(t.contains(&key), "{t}");
}

#[test]
fn devices_are_opened_with_devices() {
    // No GPIO chip, gyro or reel here: the check names each missing device and exits 3.
    let set = Set::new();
    let out = check_config(&set.onboard(1), &["--devices", "--wait-ms", "200"]);
    let t = text(&out);
    assert_eq!(out.status.code(), Some(3), "{t}");
    assert!(
        t.contains("`valves`") && t.contains("`gyro.port`") && t.contains("/dev/gpiochip0"),
        "{t}"
    );
}

#[test]
fn version_names_the_commit() {
    let out = Command::new(env!("CARGO_BIN_EXE_firmware-host"))
        .arg("--version")
        .output()
        .expect("firmware-host --version");
    let line = String::from_utf8_lossy(&out.stdout).trim().to_string();
    let hash = line
        .strip_prefix(concat!("firmware-host ", env!("CARGO_PKG_VERSION"), " ("))
        .and_then(|r| r.strip_suffix(')'))
        .unwrap_or_else(|| panic!("{line}"));
    assert_eq!(hash, firmware_host::GIT_HASH);
    let commit = hash.strip_suffix("-dirty").unwrap_or(hash);
    assert!(
        commit == "unknown" || (commit.len() == 7 && commit.chars().all(|c| c.is_ascii_hexdigit())),
        "{line}"
    );
    let git = Command::new("git")
        .args(["rev-parse", "--short=7", "HEAD"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output();
    if let Some(git) = git.ok().filter(|g| g.status.success()) {
        assert_eq!(
            commit,
            String::from_utf8_lossy(&git.stdout).trim(),
            "{line}"
        );
    }
}
