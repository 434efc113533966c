//! The simulated rig around one on-board program: the gyro twin on a pseudo-terminal, the
//! reel's Modbus RTU twin on another, a ground station that sends ODOMETRY along the test
//! profile and answers TIMESYNC over UDP, a receiver of the valve channel, and the on-board
//! file that wires `fly` to them. Shared by the process tests and the allocation test.
#![allow(dead_code)]

use crate::common;
use firmware_host::hw::valve_channel::{MessageKind, ValveChannelReceiver, ValveMessage};
use ground_link::station::{GroundStation, GroundStationConfig, StationFix};
use nix::pty::openpty;
use nix::sys::termios::{SetArg, cfmakeraw, tcgetattr, tcsetattr};
use rig_api::{GyroSample, Timestamp};
use sim_backend::gyro_wire::GyroWire;
use sim_backend::reel::load::SpringAnchor;
use sim_backend::reel::slave::ServedTwin;
use sim_backend::reel::{OuterLoad, ReelTwin};
use std::io::Write;
use std::net::{SocketAddr, UdpSocket};
use std::os::fd::OwnedFd;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The ground station's clock runs this far ahead of the on-board clock's source.
pub const STATION_AHEAD_NS: i64 = 10_000_000_000;
/// The on-board system id and the ground station's.
const SIM_SYSTEM: u8 = 1;
const GROUND_SYSTEM: u8 = 255;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The gyro twin: 100 Hz messages of a constant spin rate on a pty's master side.
struct GyroTwin {
    path: PathBuf,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    _slave: OwnedFd,
}

impl GyroTwin {
    fn start(rate_rad_s: f64) -> GyroTwin {
        let pty = openpty(None, None).expect("openpty");
        for fd in [&pty.master, &pty.slave] {
            let mut t = tcgetattr(fd).expect("tcgetattr");
            cfmakeraw(&mut t);
            tcsetattr(fd, SetArg::TCSANOW, &t).expect("tcsetattr");
        }
        let path = nix::unistd::ttyname(&pty.slave).expect("ttyname");
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        // Non-blocking: with nobody reading, a full pty buffer drops messages (as a real gyro
        // talking to a closed port would) instead of hanging the twin.
        let flags = nix::fcntl::fcntl(&pty.master, nix::fcntl::FcntlArg::F_GETFL).expect("F_GETFL");
        let flags = nix::fcntl::OFlag::from_bits_truncate(flags) | nix::fcntl::OFlag::O_NONBLOCK;
        nix::fcntl::fcntl(&pty.master, nix::fcntl::FcntlArg::F_SETFL(flags)).expect("F_SETFL");
        let mut master = std::fs::File::from(pty.master);
        let priority = device_priority();
        let thread = std::thread::spawn(move || {
            // Punctual like the device it stands for (SCHED_FIFO where permitted).
            reel_driver::driver::set_realtime_priority(priority);
            let wire = GyroWire::new(30);
            let start = Instant::now();
            let mut counter = 0u32;
            while !flag.load(Ordering::Relaxed) {
                let sample = GyroSample {
                    time: Timestamp::ZERO,
                    rate_rad_s,
                    heading_rad: 0.0,
                    counter,
                };
                // Nobody reading yet fills the pty's buffer; that is the gyro's problem, not ours.
                let _ = master.write_all(&wire.frame(&sample));
                counter = counter.wrapping_add(1);
                let next = start + Duration::from_millis(10) * counter;
                std::thread::sleep(next.saturating_duration_since(Instant::now()));
            }
        });
        GyroTwin {
            path,
            stop,
            thread: Some(thread),
            _slave: pty.slave,
        }
    }
}

impl Drop for GyroTwin {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The real-time priority the simulated devices run at: the reel loop's, from the rig file.
fn device_priority() -> u8 {
    testbed_config::load_rig(&repo().join("configs/rig.toml"))
        .map(|(rig, _)| rig.reel.map_or(0, |r| r.loop_rt_priority))
        .unwrap_or(0)
}

/// The reel twin on the reel bench's spring anchor, served as a Modbus RTU slave on a pty.
fn reel_twin() -> ServedTwin {
    let loaded = testbed_config::load_scenario(&repo().join("configs/scenarios/reel-bench.toml"))
        .expect("reel-bench.toml loads");
    let rig = loaded.rig.reel.clone().expect("rig has a reel");
    let gains = loaded.gains.reel.clone().expect("gains have a reel");
    let bench = loaded.scenario.reel_bench.clone().expect("bench");
    let twin: ReelTwin = ReelTwin::new(
        &rig,
        bench.initial_length_m,
        gains.inner.setpoint_n,
        Box::new(SpringAnchor::from_bench(&bench)) as Box<dyn OuterLoad>,
        7,
    );
    // At the reel loop's own priority, as the reel tests serve it: a twin starved by the
    // other tests on a loaded machine would look like a reel that stopped answering.
    ServedTwin::start(twin, rig.link.slave_id, rig.loop_rt_priority).expect("served twin")
}

/// Every valve-channel message with the test host's receive time.
pub struct ValveLog {
    messages: Arc<Mutex<Vec<(Instant, ValveMessage)>>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl ValveLog {
    fn start(path: &Path) -> ValveLog {
        let mut receiver = ValveChannelReceiver::bind(path).expect("bind the valve channel");
        let messages = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let (out, flag) = (Arc::clone(&messages), Arc::clone(&stop));
        let thread = std::thread::spawn(move || {
            while !flag.load(Ordering::Relaxed) {
                if let Ok(Some(m)) = receiver.recv(Duration::from_millis(20)) {
                    out.lock().expect("lock").push((Instant::now(), m));
                }
            }
        });
        ValveLog {
            messages,
            stop,
            thread: Some(thread),
        }
    }

    pub fn snapshot(&self) -> Vec<(Instant, ValveMessage)> {
        self.messages.lock().expect("lock").clone()
    }

    pub fn wait_for(
        &self,
        timeout: Duration,
        what: impl Fn(&ValveMessage) -> bool,
    ) -> Option<(Instant, ValveMessage)> {
        let until = Instant::now() + timeout;
        while Instant::now() < until {
            if let Some(m) = self.snapshot().into_iter().find(|(_, m)| what(m)) {
                return Some(m);
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        None
    }
}

impl Drop for ValveLog {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Sends simulator 1 its fixes along the test profile at 30 Hz, stamped on the station clock.
struct FixSender {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl FixSender {
    fn start(station: Arc<GroundStation>, to: SocketAddr) -> FixSender {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let thread = std::thread::spawn(move || {
            let start = Instant::now();
            while !flag.load(Ordering::Relaxed) {
                let t_s = start.elapsed().as_secs_f64();
                let (angle, position_m, _) = common::slot_one(t_s);
                let fix = StationFix {
                    capture_time: station.now(),
                    x_m: position_m[0],
                    y_m: position_m[1],
                    heading_rad: angle,
                    sigma_pos_m: 0.001,
                    sigma_heading_rad: 0.005,
                };
                let _ = station.send_fix(to, &fix);
                std::thread::sleep(Duration::from_millis(33));
            }
        });
        FixSender {
            stop,
            thread: Some(thread),
        }
    }
}

impl Drop for FixSender {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The simulated rig around one `fly` process.
pub struct Rig {
    pub dir: tempfile::TempDir,
    _gyro: GyroTwin,
    pub reel: ServedTwin,
    pub station: Arc<GroundStation>,
    _fixes: FixSender,
    pub valves: ValveLog,
    pub onboard: PathBuf,
}

fn free_udp_port() -> SocketAddr {
    UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .expect("a free port")
}

impl Rig {
    pub fn start() -> Rig {
        Rig::start_with(None, STATION_AHEAD_NS)
    }

    /// A rig whose ground station signs with `signing` (its link id) and refuses unsigned
    /// messages, its clock `station_offset_ns` ahead of the rig's start.
    pub fn start_with(
        signing: Option<ground_link::signing::SigningSettings>,
        station_offset_ns: i64,
    ) -> Rig {
        let dir = tempfile::tempdir().expect("tempdir");
        let profile = dir.path().join("profile-sim1.csv");
        std::fs::write(
            &profile,
            common::circle_profile(120.0, common::test_tension_n()),
        )
        .expect("write the profile");
        let gyro = GyroTwin::start(common::SPIN_RAD_S);
        let reel = reel_twin();
        let epoch = Instant::now();
        let station = Arc::new(
            GroundStation::start(
                GroundStationConfig {
                    signing,
                    ..GroundStationConfig::new(
                        "127.0.0.1:0".parse().expect("address"),
                        GROUND_SYSTEM,
                        station_offset_ns,
                    )
                },
                epoch,
            )
            .expect("ground station"),
        );
        let bind = free_udp_port();
        let socket = dir.path().join("valves.sock");
        let valves = ValveLog::start(&socket);
        let fixes = FixSender::start(Arc::clone(&station), bind);
        let configs = repo().join("configs");
        let onboard = dir.path().join("sim1.toml");
        let text = format!(
            r#"simulator = 1
rig = "{rig}"
gains = "{gains}"
profile = "{profile}"
log_dir = "{logs}"
start = "at-epoch"
[valves.channel]
socket = "{socket}"
[heartbeat]
channel = true
[gyro]
port = "{gyro}"
baud_rate_bit_s = 921600
[reel]
port = "{reel}"
[ground_link]
bind = "{bind}"
ground_station = "{station}"
system_id = {SIM_SYSTEM}
component_id = 1
ground_system_id = {GROUND_SYSTEM}
ground_component_id = 197
timesync_interval_ms = 50
fix_queue = 32
[realtime]
control_priority = 0
pwm_priority = 0
lock_memory = false
"#,
            rig = configs.join("rig.toml").display(),
            gains = configs.join("gains.toml").display(),
            profile = profile.display(),
            logs = dir.path().join("logs").display(),
            socket = socket.display(),
            gyro = gyro.path.display(),
            reel = reel.port_path().display(),
            station = station.local_addr(),
        );
        std::fs::write(&onboard, text).expect("write the on-board file");
        Rig {
            dir,
            _gyro: gyro,
            reel,
            station,
            _fixes: fixes,
            valves,
            onboard,
        }
    }

    pub fn fly(&self) -> Child {
        self.fly_with(&[])
    }

    /// `fly` with more arguments after `--onboard <file>`.
    pub fn fly_with(&self, args: &[&str]) -> Child {
        Command::new(env!("CARGO_BIN_EXE_firmware-host"))
            .args(["fly", "--onboard"])
            .arg(&self.onboard)
            .args(args)
            .env("RUST_LOG", "info")
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(self.dir.path().join("fly.log")).expect("log file"))
            .spawn()
            .expect("start firmware-host fly")
    }

    pub fn stderr(&self) -> String {
        std::fs::read_to_string(self.dir.path().join("fly.log")).unwrap_or_default()
    }

    /// The flight log the run wrote.
    pub fn mcap(&self) -> PathBuf {
        let logs = self.dir.path().join("logs");
        std::fs::read_dir(&logs)
            .expect("the log directory exists")
            .filter_map(|e| e.ok().map(|e| e.path()))
            .find(|p| p.extension().is_some_and(|x| x == "mcap"))
            .unwrap_or_else(|| panic!("no MCAP in {}", logs.display()))
    }

    /// Wait for the first opened valve (the loop is Active), or fail with the program's log.
    pub fn wait_active(&self, child: &mut Child) -> Instant {
        let opened = self.valves.wait_for(Duration::from_secs(15), |m| {
            m.kind == MessageKind::Edge && m.mask != 0
        });
        match opened {
            Some((at, _)) => at,
            None => {
                let _ = child.kill();
                panic!(
                    "no valve opened within 15 s (not Active); fly's log:\n{}",
                    self.stderr()
                );
            }
        }
    }
}

pub fn wait_exit(child: &mut Child, timeout: Duration) -> std::process::ExitStatus {
    let until = Instant::now() + timeout;
    loop {
        if let Some(status) = child.try_wait().expect("try_wait") {
            return status;
        }
        if Instant::now() > until {
            let _ = child.kill();
            panic!("fly did not exit within {timeout:?}");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}
