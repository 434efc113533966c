//! `scripts/deploy.sh` against a scratch Debian root as its target, over ssh: an sshd inside
//! the root on 127.0.0.1:2222, and, for the service manager the root does not have,
//! `scripts/unit-runner.sh`, which reads the installed unit file and runs its ExecStartPre,
//! ExecStart and stop as systemd would (plugged in as `DEPLOY_START`). The target's on-board
//! file wires the deployed `fly` to the simulated rig of the process tests (`onboard_rig`: the
//! gyro and reel twins on pseudo-terminals, the valve-channel receiver, a signed ground
//! station), so the HEARTBEAT that groundctl status waits for is the program's own.
//!
//! A good deploy is seen by its HEARTBEAT; a deploy whose new set fails its check, and one
//! whose program never sends a HEARTBEAT to the station, roll back, and the previous version
//! then runs and sends HEARTBEATs; gains saved on the PC survive a deploy with `--keep-gains`.
//! The dry run prints every step without connecting.
//!
//! Needs root (chroot, mounts, dpkg in the root), mmdebstrap and sshd, like the scratch-root
//! test; it fails without them. Real processes on the real clock: nextest's real-time group.

mod common;
mod common_deploy;
mod onboard_rig;

use common_deploy::{
    KEY, bin_dir, package, repo, require_tools, root_tarball, run, target_dir, text,
};
use onboard_rig::{Rig, STATION_AHEAD_NS};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

const SSH_PORT: u16 = 2222;

fn key_bytes() -> [u8; 32] {
    let hex = KEY.trim();
    let mut key = [0u8; 32];
    for (i, b) in key.iter_mut().enumerate() {
        *b = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).expect("hex");
    }
    key
}

/// The scratch root with its mounts, sshd and runner; undone on drop.
struct Target {
    _dir: tempfile::TempDir,
    root: PathBuf,
    mounts: Vec<PathBuf>,
    client_key: PathBuf,
}

impl Target {
    fn chroot(&self, script: &str) -> Output {
        Command::new("chroot")
            .arg(&self.root)
            .args(["sh", "-c", script])
            .env("PATH", "/usr/sbin:/usr/bin:/sbin:/bin")
            .env("DEBIAN_FRONTEND", "noninteractive")
            .output()
            .expect("chroot")
    }

    fn ok(&self, script: &str) -> String {
        let out = self.chroot(script);
        assert!(out.status.success(), "{script}: {}", text(&out));
        String::from_utf8_lossy(&out.stdout).trim().to_string()
    }

    fn file(&self, p: &str) -> PathBuf {
        self.root.join(p.trim_start_matches('/'))
    }

    fn bind(&mut self, host: &Path) {
        let inside = self.file(&host.display().to_string());
        std::fs::create_dir_all(&inside).expect("mkdir the mount point");
        run(Command::new("mount").arg("--bind").arg(host).arg(&inside));
        self.mounts.push(inside);
    }

    fn start(rig_dir: &Path, first: &Path) -> Target {
        let dir = tempfile::tempdir_in(target_dir()).expect("tempdir");
        let root = dir.path().join("root");
        std::fs::create_dir(&root).expect("mkdir");
        let tar = root_tarball();
        run(Command::new("tar")
            .arg("-C")
            .arg(&root)
            .arg("-xf")
            .arg(&tar));
        let client_key = dir.path().join("id_ed25519");
        let mut target = Target {
            _dir: dir,
            root,
            mounts: Vec::new(),
            client_key,
        };
        target.bind(Path::new("/proc"));
        target.bind(Path::new("/dev/pts"));
        target.bind(rig_dir);

        // The PC after its bring-up: the package installed, the key provisioned.
        std::fs::copy(first, target.file("/tmp/first.deb")).expect("copy");
        target.ok("dpkg -i /tmp/first.deb");
        std::fs::write(target.file("/etc/firmware-host/link.key"), KEY).expect("key");
        target.ok(
            "chown firmware-host:firmware-host /etc/firmware-host/link.key && chmod 600 /etc/firmware-host/link.key",
        );
        std::fs::copy(
            repo().join("scripts/unit-runner.sh"),
            target.file("/usr/local/bin/unit-runner"),
        )
        .expect("copy the runner");

        // sshd on 127.0.0.1:2222 inside the root, with its own keys.
        run(Command::new("ssh-keygen")
            .args(["-q", "-t", "ed25519", "-N", "", "-f"])
            .arg(&target.client_key));
        std::fs::copy(
            target.client_key.with_extension("pub"),
            target.file("/etc/ssh/deploy_authorized_keys"),
        )
        .expect("authorized keys");
        std::fs::write(
            target.file("/etc/ssh/sshd_deploy_config"),
            format!(
                "Port {SSH_PORT}\nListenAddress 127.0.0.1\nHostKey /etc/ssh/deploy_host_key\n\
                 AuthorizedKeysFile /etc/ssh/deploy_authorized_keys\nPidFile /run/sshd-deploy.pid\n\
                 UsePAM no\nStrictModes no\nPermitRootLogin prohibit-password\n\
                 PasswordAuthentication no\n"
            ),
        )
        .expect("sshd config");
        target.ok(
            "ssh-keygen -q -t ed25519 -N '' -f /etc/ssh/deploy_host_key && mkdir -p /run/sshd && \
             /usr/sbin/sshd -f /etc/ssh/sshd_deploy_config",
        );
        target
    }
}

impl Drop for Target {
    fn drop(&mut self) {
        let _ = self.chroot("/usr/local/bin/unit-runner stop firmware-host@sim1");
        if let Ok(pid) = std::fs::read_to_string(self.file("/run/sshd-deploy.pid")) {
            if let Ok(pid) = pid.trim().parse::<i32>() {
                let _ = nix::sys::signal::kill(
                    nix::unistd::Pid::from_raw(pid),
                    nix::sys::signal::Signal::SIGTERM,
                );
            }
        }
        std::thread::sleep(Duration::from_millis(200));
        for m in self.mounts.iter().rev() {
            let _ = Command::new("umount").arg("-l").arg(m).status();
        }
    }
}

/// A configuration set for deploy.sh: the repository's rig and gains, and an on-board file
/// for simulator 1 on the test rig's devices, its command link on `command_port`.
fn config_set(dir: &Path, rig: &Rig, command_port: u16) -> PathBuf {
    std::fs::create_dir_all(dir.join("onboard")).expect("mkdir");
    for f in ["rig.toml", "gains.toml"] {
        std::fs::copy(repo().join("configs").join(f), dir.join(f)).expect("copy");
    }
    let text = std::fs::read_to_string(&rig.onboard).expect("the rig's on-board file");
    let mut out = String::new();
    for line in text.lines() {
        let line = if line.starts_with("rig = ") {
            "rig = \"../rig.toml\"".to_string()
        } else if line.starts_with("gains = ") {
            "gains = \"../gains.toml\"".to_string()
        } else if line.starts_with("profile = ") {
            "profile = \"/var/lib/firmware-host/profile-sim1.csv\"".to_string()
        } else if line.starts_with("log_dir = ") {
            "log_dir = \"/var/log/firmware-host\"".to_string()
        } else if line.starts_with("start = ") {
            "start = \"operator\"".to_string()
        } else if line == "[realtime]" {
            format!(
                "[ground_link.signing]\nkey_file = \"/etc/firmware-host/link.key\"\nlink_id = 1\n\
                 [command_link]\nbind = \"127.0.0.1:{command_port}\"\nwatch_ground_heartbeat = false\n\
                 [realtime]"
            )
        } else {
            line.to_string()
        };
        out.push_str(&line);
        out.push('\n');
    }
    std::fs::write(dir.join("onboard/sim1.toml"), out).expect("write");
    dir.to_path_buf()
}

fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

struct Deploy<'a> {
    target: &'a Target,
    station: PathBuf,
    profile: PathBuf,
}

impl Deploy<'_> {
    fn run(&self, deb: &Path, configs: &Path) -> (Output, f64) {
        self.run_with(deb, configs, &[])
    }

    fn run_with(&self, deb: &Path, configs: &Path, extra: &[&str]) -> (Output, f64) {
        let start = Instant::now();
        let out = Command::new(repo().join("scripts/deploy.sh"))
            .args(extra)
            .args(["--ssh", "root@127.0.0.1", "--port", &SSH_PORT.to_string()])
            .arg("--identity")
            .arg(&self.target.client_key)
            .arg("--deb")
            .arg(deb)
            .arg("--configs")
            .arg(configs)
            .arg("--profile")
            .arg(&self.profile)
            .arg("--station")
            .arg(&self.station)
            .args(["--heartbeat-s", "10", "sim1"])
            .env(
                "DEPLOY_SSH_OPTS",
                "-o StrictHostKeyChecking=no -o UserKnownHostsFile=/dev/null -o LogLevel=ERROR",
            )
            .env("DEPLOY_START", "unit-runner restart firmware-host@sim1")
            .env("GROUNDCTL", bin_dir().join("groundctl"))
            .output()
            .expect("deploy.sh");
        (out, start.elapsed().as_secs_f64())
    }

    /// groundctl status of simulator 1 sees its HEARTBEAT.
    fn heartbeat(&self) -> bool {
        Command::new(bin_dir().join("groundctl"))
            .arg("--config")
            .arg(&self.station)
            .args(["--sim", "1", "status"])
            .output()
            .is_ok_and(|o| o.status.success())
    }
}

#[test]
fn deploy_sees_a_heartbeat_and_rolls_back_a_failed_check_and_a_silent_program() {
    assert!(
        nix::unistd::geteuid().is_root(),
        "this test needs root (chroot, mounts, dpkg in the scratch root)"
    );
    require_tools(&[
        "mmdebstrap",
        "chroot",
        "ssh",
        "ssh-keygen",
        "mount",
        "dpkg-deb",
    ]);
    let all = Instant::now();
    let signing = ground_link::signing::SigningSettings {
        key: ground_link::signing::LinkKey::from_bytes(key_bytes()),
        link_id: 9,
    };
    let rig = Rig::start_with(Some(signing), STATION_AHEAD_NS);
    // The deployed program runs as the service user: let it reach the rig's devices.
    use std::os::unix::fs::PermissionsExt;
    let open = |p: &Path, mode: u32| {
        let real = std::fs::canonicalize(p).expect("canonicalize");
        std::fs::set_permissions(&real, std::fs::Permissions::from_mode(mode)).expect("chmod");
    };
    let rig_dir = rig.onboard.parent().expect("rig dir").to_path_buf();
    open(&rig_dir, 0o755);
    let rig_text = std::fs::read_to_string(&rig.onboard).expect("read");
    for line in rig_text.lines() {
        for key in ["port = \"", "socket = \""] {
            if let Some(rest) = line.strip_prefix(key) {
                open(Path::new(rest.trim_end_matches('"')), 0o666);
            }
        }
    }
    let work = tempfile::tempdir_in(target_dir()).expect("tempdir");
    let (first, _) = package(&work.path().join("deb1"), 1);
    let (second, _) = package(&work.path().join("deb2"), 2);
    let (third, _) = package(&work.path().join("deb3"), 3);
    let target = Target::start(&rig_dir, &first);

    let command_port = free_udp_port();
    let station = work.path().join("ground-station.toml");
    let key = work.path().join("link.key");
    std::fs::write(&key, KEY).expect("key");
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).expect("chmod");
    std::fs::write(
        &station,
        format!(
            "bind = \"127.0.0.1:0\"\nsystem_id = 255\ncomponent_id = 190\nkey_file = \"{}\"\n\
             link_id = 3\nack_timeout_ms = 300\nretries = 3\nstatus_timeout_ms = 1500\n\
             log_file = \"{}\"\n[[simulators]]\nid = 1\naddress = \"127.0.0.1:{command_port}\"\n",
            key.display(),
            work.path().join("groundctl.jsonl").display()
        ),
    )
    .expect("station config");
    let deploy = Deploy {
        target: &target,
        station,
        profile: rig_dir.join("profile-sim1.csv"),
    };

    // 1. A good deploy: installed, started, its HEARTBEAT seen.
    let good = config_set(&work.path().join("good"), &rig, command_port);
    let (out, t_good) = deploy.run(&first, &good);
    let log = text(&out);
    assert_eq!(out.status.code(), Some(0), "{log}");
    assert!(log.contains("HEARTBEAT seen"), "{log}");
    assert!(deploy.heartbeat(), "a HEARTBEAT after the deploy");

    // 2. A new version whose set fails its check (a gains value out of range): rolled back.
    let broken = config_set(&work.path().join("broken"), &rig, command_port);
    let gains = std::fs::read_to_string(broken.join("gains.toml")).expect("read");
    std::fs::write(
        broken.join("gains.toml"),
        gains.replacen("kp_nm_per_rad = 10.0", "kp_nm_per_rad = -1.0", 1),
    )
    .expect("write");
    let (out, t_check) = deploy.run(&second, &broken);
    let log = text(&out);
    assert_eq!(out.status.code(), Some(1), "{log}");
    assert!(
        log.contains("FAILED at step 5") && log.contains("attitude.kp_nm_per_rad"),
        "{log}"
    );
    assert!(
        log.contains("ROLLED BACK to the previous version 0.1.0-1"),
        "{log}"
    );
    assert_eq!(
        target.ok("dpkg-query -W -f='${Version}' firmware-host"),
        "0.1.0-1"
    );
    let installed =
        std::fs::read_to_string(target.file("/etc/firmware-host/gains.toml")).expect("read");
    assert!(
        installed.contains("kp_nm_per_rad = 10.0"),
        "the gains were restored"
    );
    assert!(deploy.heartbeat(), "the previous version sends HEARTBEATs");

    // 3. A new version that never sends a HEARTBEAT to the station (its command link on
    // another port): rolled back.
    let silent = config_set(&work.path().join("silent"), &rig, free_udp_port());
    let (out, t_silent) = deploy.run(&third, &silent);
    let log = text(&out);
    assert_eq!(out.status.code(), Some(1), "{log}");
    assert!(log.contains("FAILED at step 7"), "{log}");
    assert!(
        log.contains("ROLLED BACK to the previous version 0.1.0-1"),
        "{log}"
    );
    assert_eq!(
        target.ok("dpkg-query -W -f='${Version}' firmware-host"),
        "0.1.0-1"
    );
    assert!(deploy.heartbeat(), "the previous version sends HEARTBEATs");
    let running = target.ok("ps -o user:20=,args= -C firmware-host");
    assert!(
        running.contains("firmware-host fly --onboard /etc/firmware-host/onboard/sim1.toml")
            && running.starts_with("firmware-host "),
        "fly runs as the service user: {running}"
    );

    // 4. Gains saved on the PC survive a deploy with --keep-gains.
    target.ok(
        "cd /etc/firmware-host && runuser -u firmware-host -- sh -c \
         \"sed 's/^kp_nm_per_rad = 10.0 /kp_nm_per_rad = 12.5 /' gains.toml > .g && mv .g gains.toml\"",
    );
    let (out, t_keep) = deploy.run_with(&second, &good, &["--keep-gains"]);
    let log = text(&out);
    assert_eq!(out.status.code(), Some(0), "{log}");
    let kept = std::fs::read_to_string(target.file("/etc/firmware-host/gains.toml")).expect("read");
    assert!(
        kept.contains("kp_nm_per_rad = 12.5 "),
        "the saved gains were kept"
    );
    assert_eq!(
        target.ok("dpkg-query -W -f='${Version}' firmware-host"),
        "0.1.0-2"
    );
    assert!(deploy.heartbeat(), "the new version sends HEARTBEATs");
    eprintln!("deploy --keep-gains over saved gains: {t_keep:.1} s");
    eprintln!(
        "deploy: good {t_good:.1} s, failed check and rollback {t_check:.1} s, silent and \
         rollback {t_silent:.1} s; whole test {:.1} s",
        all.elapsed().as_secs_f64()
    );
}

#[test]
fn the_dry_run_prints_every_step_and_does_nothing() {
    // An ssh target that does not exist: a dry run never connects.
    let out = Command::new(repo().join("scripts/deploy.sh"))
        .args(["--dry-run", "--ssh", "root@sim2.invalid", "sim2"])
        .env_remove("DEPLOY_START")
        .output()
        .expect("deploy.sh --dry-run");
    let log = text(&out);
    assert_eq!(out.status.code(), Some(0), "{log}");
    for step in 1..=8 {
        assert!(
            log.contains(&format!("step {step}: ")),
            "no step {step}:\n{log}"
        );
    }
    for what in [
        "scripts/package.sh",
        "dpkg -i --force-confold",
        "runuser -u firmware-host -- firmware-host check-config --onboard /etc/firmware-host/onboard/sim2.toml",
        "systemctl restart firmware-host@sim2",
        "--sim 2 status",
        "would reinstall",
    ] {
        assert!(log.contains(what), "no {what:?} in:\n{log}");
    }
    assert!(!log.contains("FAILED"), "{log}");
}
