//! The gyro twin's bytes over a real pseudo-terminal: the plant's gyro samples, written as the
//! device's messages into the master side, read by the on-board gyro driver from the slave
//! side as it would read the real sensor.

use gyro_driver::{GyroConfig, GyroDriver};
use nix::pty::openpty;
use nix::sys::termios::{SetArg, cfmakeraw, tcgetattr, tcsetattr};
use rig_api::{Gyro, Timestamp};
use sim_backend::gyro_wire::GyroWire;
use sim_backend::plant::Plant;
use std::path::Path;
use std::time::{Duration, Instant};

#[test]
fn the_on_board_driver_reads_the_plants_gyro_samples_off_the_wire() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/station-keep.toml");
    let loaded = testbed_config::load_scenario(&path).expect("scenario loads");
    let mut plant = Plant::new(&loaded).expect("plant builds");
    // A steady torque, so the rate the samples carry changes from one to the next.
    assert!(plant.set_external_wrench(1, 0.0, 0.0, 0.2));

    let pty = openpty(None, None).expect("openpty");
    for fd in [&pty.master, &pty.slave] {
        let mut t = tcgetattr(fd).expect("tcgetattr");
        cfmakeraw(&mut t);
        tcsetattr(fd, SetArg::TCSANOW, &t).expect("tcsetattr");
    }
    let slave_path = nix::unistd::ttyname(&pty.slave).expect("ttyname");
    let mut master = std::fs::File::from(pty.master);
    let mut config = GyroConfig::new(&slave_path, 115_200);
    config.sample_rate_hz = loaded.rig.gyro.sample_rate_hz;
    let mut driver = GyroDriver::start(config, Instant::now()).expect("driver starts");
    // Opening the port flushes its input: wait until the driver has it open.
    let opened = Instant::now();
    while driver.stats().opens == 0 {
        assert!(
            opened.elapsed() < Duration::from_secs(5),
            "driver never opened the port"
        );
        std::thread::sleep(Duration::from_millis(5));
    }

    let wire = GyroWire::new(25);
    let mut delivered = 0;
    for k in 1..=150u64 {
        plant.advance_to(Timestamp(k * 10_000_000));
        let Some(sample) = plant.take_gyro(1) else {
            continue;
        };
        wire.write(&sample, &mut master).expect("write to the pty");
        let sent = Instant::now();
        let read = loop {
            match driver.latest().expect("gyro link up") {
                Some(s) => break s,
                None => {
                    assert!(
                        sent.elapsed() < Duration::from_secs(2),
                        "sample {k} never arrived"
                    );
                    std::thread::sleep(Duration::from_millis(1));
                }
            }
        };
        assert_eq!(read.counter, sample.counter % 128, "sample {k}");
        assert_eq!(
            read.rate_rad_s,
            f64::from(sample.rate_rad_s as f32),
            "sample {k}"
        );
        delivered += 1;
    }
    assert!(
        delivered >= 140,
        "only {delivered} samples went over the wire"
    );
    let stats = driver.stats();
    assert_eq!(stats.crc_errors, 0);
    assert_eq!(stats.bytes_discarded, 0);
    assert_eq!(stats.sequence_gaps, 0);
    drop(pty.slave);
}
