//! The package installed into a scratch Debian 12 root with `dpkg -i` inside a chroot: the
//! maintainer scripts run (the system user and its groups, the directories and their owners),
//! check-config passes there on the shipped configs with a key in place and fails on a broken
//! file and on a key readable by others, and an upgrade to a second build keeps a gains file
//! saved on the PC.
//!
//! Needs root (chroot, dpkg in the root) and mmdebstrap; it fails, never skips, without them
//! (scripts/setup.sh installs the tools; a machine without root cannot run it). The root is
//! made once by mmdebstrap and cached as a tarball under the target directory
//! (`scratch-root/`), so a later run only unpacks it.

mod common_deploy;

use common_deploy::{
    KEY, package, require_tools, root_tarball, run, target_dir, text, write_profiles,
};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Instant;

struct Root {
    _dir: tempfile::TempDir,
    path: PathBuf,
}

impl Root {
    fn unpack() -> Root {
        let dir = tempfile::tempdir_in(target_dir()).expect("tempdir");
        let path = dir.path().join("root");
        std::fs::create_dir(&path).expect("mkdir root");
        run(Command::new("tar")
            .arg("-C")
            .arg(&path)
            .arg("-xf")
            .arg(root_tarball()));
        Root { _dir: dir, path }
    }

    fn chroot(&self, args: &[&str]) -> Output {
        Command::new("chroot")
            .arg(&self.path)
            .args(args)
            .env("DEBIAN_FRONTEND", "noninteractive")
            .env("PATH", "/usr/sbin:/usr/bin:/sbin:/bin")
            .output()
            .expect("chroot")
    }

    /// Run in the root; panic with the output unless it exits 0.
    fn ok(&self, args: &[&str]) -> String {
        let out = self.chroot(args);
        assert!(
            out.status.success(),
            "{args:?} in the root failed ({}):\n{}",
            out.status,
            text(&out)
        );
        String::from_utf8_lossy(&out.stdout).trim().to_string()
    }

    fn file(&self, path: &str) -> PathBuf {
        self.path.join(path.trim_start_matches('/'))
    }

    fn install(&self, deb: &Path) {
        std::fs::copy(deb, self.file("/tmp/firmware-host.deb")).expect("copy the package");
        self.ok(&["dpkg", "-i", "--force-confold", "/tmp/firmware-host.deb"]);
    }

    fn check_config(&self, onboard: &str) -> Output {
        self.chroot(&[
            "runuser",
            "-u",
            "firmware-host",
            "--",
            "firmware-host",
            "check-config",
            "--onboard",
            onboard,
        ])
    }
}

#[test]
fn the_package_installs_checks_and_upgrades_in_a_scratch_debian_root() {
    assert!(
        nix::unistd::geteuid().is_root(),
        "this test needs root (chroot, dpkg in the scratch root); it cannot run without it"
    );
    require_tools(&["mmdebstrap", "chroot", "tar", "dpkg-deb", "strip"]);
    let all = Instant::now();
    let debs = tempfile::tempdir_in(target_dir()).expect("tempdir");
    let (first, t_first) = package(&debs.path().join("1"), 1);
    let (second, t_second) = package(&debs.path().join("2"), 2);
    let t = Instant::now();
    let root = Root::unpack();
    let t_unpack = t.elapsed().as_secs_f64();

    // The install: maintainer scripts, system user, groups, directories.
    let t = Instant::now();
    root.install(&first);
    let t_install = t.elapsed().as_secs_f64();
    let passwd = root.ok(&["getent", "passwd", "firmware-host"]);
    assert!(
        passwd.ends_with(":/var/lib/firmware-host:/usr/sbin/nologin"),
        "{passwd}"
    );
    let uid: u32 = passwd
        .split(':')
        .nth(2)
        .and_then(|u| u.parse().ok())
        .expect("a uid");
    assert!(uid < 1000, "a system user: uid {uid}");
    let groups = root.ok(&["id", "-nG", "firmware-host"]);
    for g in ["firmware-host", "dialout", "gpio"] {
        assert!(groups.split(' ').any(|x| x == g), "groups: {groups}");
    }
    for (path, want) in [
        ("/etc/firmware-host", "root:firmware-host 2775"),
        ("/etc/firmware-host/onboard", "root:root 755"),
        ("/etc/firmware-host/gains.toml", "root:root 644"),
        ("/var/log/firmware-host", "firmware-host:firmware-host 750"),
        ("/var/lib/firmware-host", "root:firmware-host 755"),
        ("/usr/bin/firmware-host", "root:root 755"),
    ] {
        assert_eq!(root.ok(&["stat", "-c", "%U:%G %a", path]), want, "{path}");
    }
    let conffiles = root.ok(&["dpkg-query", "-W", "-f=${Conffiles}", "firmware-host"]);
    for f in [
        "gains.toml",
        "rig.toml",
        "onboard/sim1.toml",
        "onboard/sim3.toml",
    ] {
        assert!(
            conffiles.contains(&format!("/etc/firmware-host/{f} ")),
            "{conffiles}"
        );
    }
    let version = root.ok(&["firmware-host", "--version"]);
    assert!(
        version.starts_with("firmware-host 0.1.0 (") && version.ends_with(')'),
        "{version}"
    );

    // The key, as an operator provisions it, and the profiles, as deploy copies them.
    std::fs::write(root.file("/etc/firmware-host/link.key"), KEY).expect("write the key");
    root.ok(&[
        "chown",
        "firmware-host:firmware-host",
        "/etc/firmware-host/link.key",
    ]);
    root.ok(&["chmod", "600", "/etc/firmware-host/link.key"]);
    write_profiles(&root.file("/var/lib/firmware-host"));
    let t = Instant::now();
    for n in 1..=3 {
        let out = root.check_config(&format!("/etc/firmware-host/onboard/sim{n}.toml"));
        assert_eq!(out.status.code(), Some(0), "sim{n}:\n{}", text(&out));
    }
    let t_check = t.elapsed().as_secs_f64() / 3.0;

    // A key readable by others, and one owned by root, are refused.
    root.ok(&["chmod", "644", "/etc/firmware-host/link.key"]);
    let out = root.check_config("/etc/firmware-host/onboard/sim2.toml");
    let t_out = text(&out);
    assert_eq!(out.status.code(), Some(1), "{t_out}");
    assert!(
        t_out.contains("/etc/firmware-host/link.key") && t_out.contains("mode 0644"),
        "{t_out}"
    );
    root.ok(&["chmod", "600", "/etc/firmware-host/link.key"]);
    root.ok(&["chown", "root:root", "/etc/firmware-host/link.key"]);
    let out = root.chroot(&[
        "firmware-host",
        "check-config",
        "--onboard",
        "/etc/firmware-host/onboard/sim2.toml",
        "--key-owner",
        "firmware-host",
    ]);
    assert_eq!(out.status.code(), Some(1), "{}", text(&out));
    assert!(text(&out).contains("owned by uid 0"), "{}", text(&out));
    root.ok(&[
        "chown",
        "firmware-host:firmware-host",
        "/etc/firmware-host/link.key",
    ]);

    // A broken on-board file beside the shipped ones.
    let sim2 = std::fs::read_to_string(root.file("/etc/firmware-host/onboard/sim2.toml"))
        .expect("read sim2");
    std::fs::write(
        root.file("/etc/firmware-host/onboard/broken.toml"),
        sim2.replace("baud_rate_bit_s = 921600", "baud_rate_bit_s = 0"),
    )
    .expect("write");
    let out = root.check_config("/etc/firmware-host/onboard/broken.toml");
    let t_out = text(&out);
    assert_eq!(out.status.code(), Some(1), "{t_out}");
    assert!(
        t_out.contains("/etc/firmware-host/onboard/broken.toml")
            && t_out.contains("gyro.baud_rate_bit_s"),
        "{t_out}"
    );
    std::fs::remove_file(root.file("/etc/firmware-host/onboard/broken.toml")).expect("rm");

    // Gains saved on the PC by the service user, as the program saves them: a sibling
    // written and renamed over the file, the old values appended to gains.toml.history.
    root.ok(&[
        "runuser",
        "-u",
        "firmware-host",
        "--",
        "sh",
        "-c",
        "cd /etc/firmware-host && sed 's/^kp_nm_per_rad = 10.0 /kp_nm_per_rad = 12.5 /' gains.toml > .gains.toml.new \
         && mv .gains.toml.new gains.toml && echo '[[save]]' >> gains.toml.history",
    ]);
    let saved = std::fs::read_to_string(root.file("/etc/firmware-host/gains.toml")).expect("read");
    assert!(
        saved.contains("kp_nm_per_rad = 12.5 "),
        "the save changed the file"
    );

    // The upgrade to the second build keeps it.
    let t = Instant::now();
    root.install(&second);
    let t_upgrade = t.elapsed().as_secs_f64();
    assert_eq!(
        root.ok(&["dpkg-query", "-W", "-f=${Version}", "firmware-host"]),
        "0.1.0-2"
    );
    let after = std::fs::read_to_string(root.file("/etc/firmware-host/gains.toml")).expect("read");
    assert_eq!(after, saved, "the upgrade kept the saved gains");
    assert!(root.file("/etc/firmware-host/gains.toml.history").is_file());
    assert!(
        !root.file("/etc/firmware-host/gains.toml.dpkg-new").exists()
            && !root
                .file("/etc/firmware-host/gains.toml.dpkg-dist")
                .exists(),
        "nothing left beside it"
    );
    let rig = std::fs::read(root.file("/etc/firmware-host/rig.toml")).expect("read");
    assert_eq!(
        rig,
        std::fs::read(common_deploy::repo().join("configs/rig.toml")).expect("read"),
        "an unmodified conffile is the package's"
    );
    let out = root.check_config("/etc/firmware-host/onboard/sim1.toml");
    assert_eq!(out.status.code(), Some(0), "{}", text(&out));
    assert!(
        text(&out).contains("/etc/firmware-host/gains.toml: gains file valid"),
        "{}",
        text(&out)
    );
    eprintln!(
        "package {t_first:.1} s and {t_second:.1} s; unpack the root {t_unpack:.1} s; \
         dpkg -i {t_install:.1} s; check-config {t_check:.2} s each; upgrade {t_upgrade:.1} s; \
         whole test {:.1} s",
        all.elapsed().as_secs_f64()
    );
}
