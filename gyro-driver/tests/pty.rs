//! The driver over a real pseudo-terminal: the test writes the device's bytes into the master
//! side at 100 Hz and the driver opens the slave side by its path, like a serial port.

use gyro_driver::frame::{GyroFrame, encode, status};
use gyro_driver::{GyroConfig, GyroDriver, GyroStats};
use nix::pty::openpty;
use nix::sys::termios::{SetArg, cfmakeraw, tcgetattr, tcsetattr};
use rig_api::{Gyro, GyroSample, SensorError};
use std::io::Write;
use std::os::fd::OwnedFd;
use std::path::PathBuf;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

struct Pty {
    master: OwnedFd,
    /// Held open by the test so the line never hangs up from the slave side.
    _slave: OwnedFd,
    path: PathBuf,
}

fn open_pty() -> Pty {
    let pty = openpty(None, None).expect("openpty");
    for fd in [&pty.master, &pty.slave] {
        let mut t = tcgetattr(fd).expect("tcgetattr");
        cfmakeraw(&mut t);
        tcsetattr(fd, SetArg::TCSANOW, &t).expect("tcsetattr");
    }
    let path = nix::unistd::ttyname(&pty.slave).expect("ttyname");
    Pty {
        master: pty.master,
        _slave: pty.slave,
        path,
    }
}

fn frame(seq: u8, rate_z: f32) -> GyroFrame {
    GyroFrame {
        rate_rad_s: [0.01, -0.02, rate_z],
        accel_g: [0.0, 0.0, 1.0],
        status: status::ALL_VALID,
        sequence: seq % 128,
        temperature_c: 28,
    }
}

/// What the fake device writes.
enum Step {
    /// One message, then wait for the next 10 ms slot.
    Frame(GyroFrame),
    /// Raw bytes, no wait.
    Raw(Vec<u8>),
    /// Send nothing for this long.
    Pause(Duration),
}

/// Write `script` into the master at 100 Hz; returns the master when done (so the caller
/// chooses whether it closes).
fn device(master: OwnedFd, script: Vec<Step>) -> JoinHandle<OwnedFd> {
    std::thread::spawn(move || {
        let mut file = std::fs::File::from(master);
        let period = Duration::from_millis(10);
        let mut next = Instant::now();
        for step in script {
            match step {
                Step::Frame(f) => {
                    file.write_all(&encode(&f)).expect("write frame");
                    next += period;
                    if let Some(d) = next.checked_duration_since(Instant::now()) {
                        std::thread::sleep(d);
                    }
                }
                Step::Raw(bytes) => file.write_all(&bytes).expect("write bytes"),
                Step::Pause(d) => {
                    std::thread::sleep(d);
                    next = Instant::now();
                }
            }
        }
        OwnedFd::from(file)
    })
}

fn config(path: PathBuf) -> GyroConfig {
    let mut c = GyroConfig::new(path, 115_200);
    c.read_timeout = Duration::from_millis(5);
    c.stale_after = Duration::from_millis(150);
    c.frozen_frames = 5;
    c.reopen_interval = Duration::from_millis(50);
    c
}

/// Start the driver and wait until it has opened the port (opening flushes the input, so
/// the device must not talk before).
fn start(path: PathBuf) -> GyroDriver {
    let d = GyroDriver::start(config(path), Instant::now()).expect("start");
    let until = Instant::now() + Duration::from_secs(2);
    while d.stats().opens == 0 && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(1));
    }
    assert_eq!(d.stats().opens, 1, "the driver did not open the pty");
    d
}

/// Poll `latest` every 2 ms until `done` says stop or `timeout` passes.
fn poll(
    driver: &mut GyroDriver,
    timeout: Duration,
    mut done: impl FnMut(&Result<Option<GyroSample>, SensorError>, &GyroStats) -> bool,
) -> bool {
    let until = Instant::now() + timeout;
    while Instant::now() < until {
        let r = driver.latest();
        if done(&r, &driver.stats()) {
            return true;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    false
}

#[test]
fn fresh_samples_at_100_hz_then_hang_up() {
    let pty = open_pty();
    let mut driver = start(pty.path.clone());
    let script = (0..100u32)
        .map(|i| Step::Frame(frame((i % 128) as u8, 0.5)))
        .collect();
    let dev = device(pty.master, script);

    let mut samples: Vec<GyroSample> = Vec::new();
    poll(&mut driver, Duration::from_secs(3), |r, s| {
        if let Ok(Some(sample)) = r {
            samples.push(*sample);
        }
        s.frames == 100
    });
    // The device thread closes the master: the driver's side hangs up.
    drop(dev.join().expect("device thread"));
    // Whatever sample was still waiting.
    if let Ok(Some(s)) = driver.latest() {
        samples.push(s);
    }

    let s = driver.stats();
    assert_eq!(s.frames, 100, "{s:?}");
    assert_eq!(s.crc_errors, 0, "{s:?}");
    assert_eq!(s.bytes_discarded, 0, "{s:?}");
    assert_eq!(s.sequence_gaps, 0, "{s:?}");
    assert_eq!(s.stale_periods, 0, "{s:?}");
    assert_eq!(s.link_downs, 0, "{s:?}");
    // Polled every 2 ms against a 10 ms message period, most messages come out, each once.
    assert!(samples.len() > 50, "only {} samples", samples.len());
    for w in samples.windows(2) {
        assert!(w[1].counter > w[0].counter, "{:?} then {:?}", w[0], w[1]);
        assert!(w[1].time > w[0].time);
    }
    let last = samples.last().expect("a sample");
    assert_eq!(last.counter, 99);
    assert!((last.rate_rad_s - 0.5).abs() < 1e-9);
    // 99 steps of 10 ms at 0.5 rad/s after the first message.
    assert!(
        (last.heading_rad - 0.495).abs() < 1e-6,
        "{}",
        last.heading_rad
    );

    let mut reason = String::new();
    let down = poll(&mut driver, Duration::from_secs(2), |r, _| {
        if let Err(SensorError::LinkDown(why)) = r {
            reason = why.clone();
            true
        } else {
            false
        }
    });
    assert!(down, "no link down after the hang-up: {:?}", driver.stats());
    assert!(
        reason.contains("hung up") || reason.contains("error"),
        "{reason}"
    );
    // The reader keeps trying to reopen the path.
    let retried = poll(&mut driver, Duration::from_secs(2), |_, s| {
        s.reopen_attempts >= 2
    });
    let s = driver.stats();
    assert!(retried, "{s:?}");
    assert_eq!(s.link_downs, 1, "{s:?}");
    assert!(s.link_down, "{s:?}");
    drop(driver);
}

#[test]
fn stall_counts_a_stale_period_and_samples_resume() {
    let pty = open_pty();
    let mut driver = start(pty.path.clone());
    let mut script: Vec<Step> = (0..30).map(|i| Step::Frame(frame(i, 0.1))).collect();
    script.push(Step::Pause(Duration::from_millis(600)));
    script.extend((30..60).map(|i| Step::Frame(frame(i, 0.1))));
    let dev = device(pty.master, script);

    let mut saw_stale = false;
    let mut after_stale: Vec<GyroSample> = Vec::new();
    poll(&mut driver, Duration::from_secs(4), |r, s| {
        if s.stale {
            saw_stale = true;
        }
        if let (true, Ok(Some(sample))) = (saw_stale, r) {
            after_stale.push(*sample);
        }
        s.frames == 60
    });
    let master = dev.join().expect("device thread");
    let s = driver.stats();
    assert!(saw_stale, "{s:?}");
    assert_eq!(s.stale_periods, 1, "{s:?}");
    assert!(!s.stale, "{s:?}");
    assert_eq!(s.frames, 60, "{s:?}");
    assert_eq!(s.link_downs, 0, "{s:?}");
    assert_eq!(
        s.crc_errors + s.bytes_discarded + s.sequence_gaps,
        0,
        "{s:?}"
    );
    assert!(
        after_stale.iter().any(|x| x.counter >= 30),
        "no samples after the stall: {after_stale:?}"
    );
    drop(driver);
    drop(master);
}

#[test]
fn frozen_counter_reports_a_dead_gyro_until_it_moves() {
    let pty = open_pty();
    let mut driver = start(pty.path.clone());
    let mut script: Vec<Step> = (0..20).map(|i| Step::Frame(frame(i, 0.0))).collect();
    script.extend((0..30).map(|_| Step::Frame(frame(20, 0.0))));
    script.extend((21..40).map(|i| Step::Frame(frame(i, 0.0))));
    let dev = device(pty.master, script);

    let mut reason = None;
    let mut ok_after_dead = false;
    poll(&mut driver, Duration::from_secs(4), |r, s| {
        match r {
            Err(SensorError::LinkDown(why)) => reason = Some(why.clone()),
            Ok(Some(sample)) if reason.is_some() && sample.counter > 20 => ok_after_dead = true,
            _ => {}
        }
        s.frames == 69 && ok_after_dead
    });
    let master = dev.join().expect("device thread");
    let s = driver.stats();
    let reason = reason.expect("latest never reported the frozen counter");
    assert!(reason.contains("frozen at 20"), "{reason}");
    assert_eq!(s.frozen_events, 1, "{s:?}");
    assert!(ok_after_dead, "{s:?}");
    assert!(!s.dead, "{s:?}");
    assert_eq!(s.link_downs, 0, "{s:?}");
    assert_eq!(s.sequence_gaps, 0, "{s:?}");
    drop(driver);
    drop(master);
}

#[test]
fn garbage_and_a_corrupt_frame_on_the_wire() {
    let pty = open_pty();
    let mut driver = start(pty.path.clone());
    let mut script = vec![Step::Raw(vec![0x55, 0xFE, 0x00, 0x81, 0xFF])];
    script.extend((0..10).map(|i| Step::Frame(frame(i, 0.2))));
    let mut bad = encode(&frame(10, 0.2));
    bad[14] ^= 0x10;
    script.push(Step::Raw(bad.to_vec()));
    script.extend((11..20).map(|i| Step::Frame(frame(i, 0.2))));
    let dev = device(pty.master, script);
    let mut last = None;
    poll(&mut driver, Duration::from_secs(3), |r, s| {
        if let Ok(Some(x)) = r {
            last = Some(*x);
        }
        s.frames == 19 && last.is_some_and(|x: GyroSample| x.counter == 19)
    });
    let master = dev.join().expect("device thread");
    let s = driver.stats();
    assert_eq!(s.frames, 19, "{s:?}");
    assert_eq!(s.crc_errors, 1, "{s:?}");
    assert_eq!(s.bytes_discarded, 5 + 36, "{s:?}");
    // The corrupt message's counter is missing: one gap of one message.
    assert_eq!((s.sequence_gaps, s.missed_frames), (1, 1), "{s:?}");
    assert_eq!(last.map(|x| x.counter), Some(19));
    drop(driver);
    drop(master);
}

#[test]
fn missing_port_is_link_down_and_retried() {
    let mut c = config(PathBuf::from("/dev/this-gyro-does-not-exist"));
    c.reopen_interval = Duration::from_millis(20);
    let mut driver = GyroDriver::start(c, Instant::now()).expect("start");
    let retried = poll(&mut driver, Duration::from_secs(2), |_, s| {
        s.reopen_attempts >= 3
    });
    let s = driver.stats();
    assert!(retried, "{s:?}");
    assert_eq!(s.link_downs, 1, "{s:?}");
    assert_eq!(s.reopens, 0, "{s:?}");
    match driver.latest() {
        Err(SensorError::LinkDown(why)) => assert!(why.contains("this-gyro"), "{why}"),
        other => panic!("expected link down, got {other:?}"),
    }
}

/// A line that hangs up and comes back: the driver's port is a symlink (as udev names a
/// USB serial adapter), first to one pty, which closes, then to a new one. The hang-up is
/// counted as a link down, the driver reopens the path on its own, and samples resume.
#[test]
fn a_port_that_closes_and_comes_back_is_reopened() {
    let dir = tempfile::tempdir().expect("tempdir");
    let link = dir.path().join("gyro");
    let first = open_pty();
    std::os::unix::fs::symlink(&first.path, &link).expect("symlink");
    let mut driver = start(link.clone());
    let script = (0..30u32)
        .map(|i| Step::Frame(frame(i as u8, 0.2)))
        .collect();
    let master = device(first.master, script).join().expect("first device");
    // The device goes away: both sides of its pty close.
    drop(master);
    drop(first._slave);
    let down = poll(&mut driver, Duration::from_secs(2), |r, s| {
        s.link_downs >= 1 && matches!(r, Err(SensorError::LinkDown(_)))
    });
    assert!(down, "the hang-up was not reported: {:?}", driver.stats());

    // It comes back on a new pty under the same name.
    let second = open_pty();
    std::fs::remove_file(&link).expect("remove the old link");
    std::os::unix::fs::symlink(&second.path, &link).expect("symlink again");
    let reopened = poll(&mut driver, Duration::from_secs(3), |_, s| s.reopens >= 1);
    assert!(reopened, "not reopened: {:?}", driver.stats());
    let script = (30..80u32)
        .map(|i| Step::Frame(frame(i as u8, 0.2)))
        .collect();
    let dev = device(second.master, script);
    let mut fresh = 0;
    poll(&mut driver, Duration::from_secs(3), |r, _| {
        if let Ok(Some(sample)) = r {
            assert!(
                sample.counter >= 30,
                "a sample from before the hang-up: {sample:?}"
            );
            fresh += 1;
        }
        fresh >= 20
    });
    let s = driver.stats();
    assert!(fresh >= 20, "{fresh} samples after the reopen; {s:?}");
    assert!(!s.link_down, "{s:?}");
    assert!(s.link_downs >= 1 && s.reopens >= 1, "{s:?}");
    drop(driver);
    drop(dev.join().expect("second device"));
}
