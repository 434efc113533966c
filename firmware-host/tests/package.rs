//! The Debian package of `scripts/package.sh`, made from this build's binaries: its files,
//! its conffiles, its control fields and maintainer scripts, and its unit template, which
//! passes `systemd-analyze verify`.

mod common_deploy;

use common_deploy::{package, require_tools, run, text};
use std::process::Command;
use std::time::Instant;

#[test]
fn the_package_holds_the_programs_the_unit_the_rule_and_the_configs_as_conffiles() {
    require_tools(&["dpkg-deb", "strip", "systemd-analyze"]);
    let out = tempfile::tempdir().expect("tempdir");
    let (deb, seconds) = package(out.path(), 1);
    eprintln!("package.sh from built binaries: {seconds:.1} s");
    let listing = text(&run(Command::new("dpkg-deb").arg("-c").arg(&deb)));
    for file in [
        "./usr/bin/firmware-host",
        "./usr/bin/groundctl",
        "./lib/systemd/system/firmware-host@.service",
        "./lib/udev/rules.d/60-firmware-host.rules",
        "./etc/firmware-host/rig.toml",
        "./etc/firmware-host/gains.toml",
        "./etc/firmware-host/onboard/sim1.toml",
        "./etc/firmware-host/onboard/sim2.toml",
        "./etc/firmware-host/onboard/sim3.toml",
        "./usr/share/doc/firmware-host/deploy.md",
    ] {
        let line = listing
            .lines()
            .find(|l| l.ends_with(file))
            .unwrap_or_else(|| panic!("no {file} in\n{listing}"));
        assert!(line.contains("root/root"), "{file} owned by root: {line}");
    }
    assert!(
        !listing.contains("link.key"),
        "the key is never packaged:\n{listing}"
    );

    let info = text(&run(Command::new("dpkg-deb").arg("-I").arg(&deb)));
    for field in [
        "Package: firmware-host",
        "Version: 0.1.0-1",
        "Depends: libc6 (>= 2.36), libgcc-s1, passwd",
        "postinst",
        "prerm",
        "postrm",
        "conffiles",
    ] {
        assert!(info.contains(field), "no {field:?} in\n{info}");
    }
    let conffiles = text(&run(Command::new("dpkg-deb")
        .arg("-I")
        .arg(&deb)
        .arg("conffiles")));
    let mut listed: Vec<&str> = conffiles.lines().collect();
    listed.sort_unstable();
    assert_eq!(
        listed,
        [
            "/etc/firmware-host/gains.toml",
            "/etc/firmware-host/onboard/sim1.toml",
            "/etc/firmware-host/onboard/sim2.toml",
            "/etc/firmware-host/onboard/sim3.toml",
            "/etc/firmware-host/rig.toml",
        ]
    );
    let postinst = text(&run(Command::new("dpkg-deb")
        .arg("-I")
        .arg(&deb)
        .arg("postinst")));
    for what in ["useradd --system", "dialout,gpio", "groupadd --system gpio"] {
        assert!(postinst.contains(what), "postinst: no {what:?}");
    }

    // The unit, from the package, as systemd reads it.
    let root = tempfile::tempdir().expect("tempdir");
    run(Command::new("dpkg-deb")
        .arg("-x")
        .arg(&deb)
        .arg(root.path()));
    let unit_path = root
        .path()
        .join("lib/systemd/system/firmware-host@.service");
    let unit = std::fs::read_to_string(&unit_path).expect("the unit");
    for line in [
        "User=firmware-host",
        "ExecStartPre=/usr/bin/firmware-host check-config --onboard /etc/firmware-host/onboard/%i.toml --devices",
        "ExecStart=/usr/bin/firmware-host fly --onboard /etc/firmware-host/onboard/%i.toml",
        "Restart=on-failure",
        "RestartPreventExitStatus=1 2",
        "StartLimitBurst=3",
        "KillSignal=SIGTERM",
        "TimeoutStopSec=5s",
        "LimitRTPRIO=90",
        "LimitMEMLOCK=infinity",
        "CPUAffinity=1",
    ] {
        assert!(
            unit.lines().any(|l| l == line),
            "the unit has no line {line:?}"
        );
    }
    // systemd-analyze verify checks the executables on the host's file system: the unit's
    // binaries are the package's, at the same path under the extracted root.
    let verify_dir = tempfile::tempdir().expect("tempdir");
    let rewritten = unit.replace(
        "/usr/bin/firmware-host",
        &root
            .path()
            .join("usr/bin/firmware-host")
            .display()
            .to_string(),
    );
    let instance = verify_dir.path().join("firmware-host@.service");
    std::fs::write(&instance, rewritten).expect("write the unit");
    let start = Instant::now();
    let verify = Command::new("systemd-analyze")
        .arg("verify")
        .arg("--man=no")
        .arg(format!(
            "{}",
            verify_dir
                .path()
                .join("firmware-host@sim2.service")
                .display()
        ))
        .env("SYSTEMD_LOG_LEVEL", "notice")
        .output()
        .expect("systemd-analyze");
    // The instance name is resolved against the template beside it.
    let verify_text = text(&verify);
    eprintln!(
        "systemd-analyze verify: {:.1} s\n{verify_text}",
        start.elapsed().as_secs_f64()
    );
    assert!(verify.status.success(), "{verify_text}");
    let relevant: Vec<&str> = verify_text
        .lines()
        .filter(|l| l.contains("firmware-host"))
        .collect();
    assert!(relevant.is_empty(), "systemd-analyze verify: {relevant:?}");
}
