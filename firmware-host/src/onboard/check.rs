//! `firmware-host check-onboard`: print the wiring an on-board file describes and open every
//! device it names, without opening a valve. The valve lines are requested and driven low,
//! the heartbeat is opened but not toggled, the reel is read with its motors off, and the
//! ground link asks the ground station for the time.

use super::config::OnboardConfig;
use super::fly::{self, FlyError};
use crate::hw::clock::MonotonicEpoch;
use crate::hw::realtime;
use core::time::Duration;
use rig_api::{Gyro, PositionFeed, Reel};
use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;

/// One device's result.
#[derive(Debug)]
pub struct DeviceCheck {
    /// What was checked.
    pub device: String,
    /// What was found, or why it failed.
    pub outcome: Result<String, String>,
}

/// The wiring and every device's result.
#[derive(Debug)]
pub struct CheckReport {
    /// The wiring, one line per device.
    pub wiring: String,
    /// Every device, in the order opened.
    pub devices: Vec<DeviceCheck>,
}

impl CheckReport {
    /// Whether every device opened.
    pub fn all_ok(&self) -> bool {
        self.devices.iter().all(|d| d.outcome.is_ok())
    }
}

fn wiring(c: &OnboardConfig) -> String {
    let mut w = String::new();
    let _ = writeln!(w, "simulator {}", c.simulator);
    let _ = writeln!(w, "  rig      {}", c.rig.display());
    let _ = writeln!(w, "  gains    {}", c.gains.display());
    match (&c.profile, &c.reference) {
        (Some(p), _) => {
            let _ = writeln!(w, "  profile  {}", p.display());
        }
        (None, Some(r)) => {
            let _ = writeln!(w, "  flies    {:?} from {:?}", r.motion, r.initial);
        }
        (None, None) => {}
    }
    let _ = writeln!(w, "  log dir  {}", c.log_dir.display());
    if let Some(g) = &c.valves.gpio {
        let _ = writeln!(
            w,
            "  valves   GPIO {} lines {:?}{}",
            g.chip_path.display(),
            g.line_offsets,
            if g.active_low { " (active low)" } else { "" }
        );
    }
    if let Some(ch) = &c.valves.channel {
        let _ = writeln!(w, "  valves   valve channel {}", ch.socket.display());
    }
    match (&c.heartbeat.gpio, c.heartbeat.channel) {
        (Some(h), _) => {
            let _ = writeln!(
                w,
                "  heartbeat GPIO {} line {}",
                h.chip_path.display(),
                h.line_offset
            );
        }
        (None, true) => {
            let _ = writeln!(w, "  heartbeat on the valve channel");
        }
        _ => {}
    }
    let _ = writeln!(
        w,
        "  gyro     {} at {} bit/s",
        c.gyro.port.display(),
        c.gyro.baud_rate_bit_s
    );
    match &c.reel {
        Some(r) => {
            let _ = writeln!(
                w,
                "  reel     {} (baud rate and slave id from rig [reel.link])",
                r.port.display()
            );
        }
        None => {
            let _ = writeln!(w, "  reel     none");
        }
    }
    let g = &c.ground_link;
    let _ = writeln!(
        w,
        "  ground   bind {} -> station {} (system {} component {}; fixes from {}/{}; TIMESYNC every {} ms)",
        g.bind,
        g.ground_station,
        g.system_id,
        g.component_id,
        g.ground_system_id,
        g.ground_component_id,
        g.timesync_interval_ms
    );
    match &g.signing {
        Some(sg) => {
            let _ = writeln!(
                w,
                "  signing  MAVLink 2, key {}, link id {}",
                sg.key_file.display(),
                sg.link_id
            );
        }
        None => {
            let _ = writeln!(w, "  signing  none: the ground link is unsigned");
        }
    }
    match &c.command_link {
        Some(cl) => {
            let peers: Vec<String> = cl
                .peers
                .iter()
                .map(|p| format!("{}@{}", p.id, p.address))
                .collect();
            let _ = writeln!(
                w,
                "  command  bind {} (start: {:?}); telemetry to {:?}; peers [{}]; ground heartbeat watched: {}",
                cl.bind,
                c.start,
                cl.telemetry_to,
                peers.join(", "),
                cl.watch_ground_heartbeat
            );
        }
        None => {
            let _ = writeln!(
                w,
                "  command  none (start: {:?}): no operator commands",
                c.start
            );
        }
    }
    let r = &c.realtime;
    let _ = writeln!(
        w,
        "  realtime control FIFO {} / PWM FIFO {}, cpu {:?}, lock memory {}",
        r.control_priority, r.pwm_priority, r.cpu, r.lock_memory
    );
    w
}

fn record(devices: &mut Vec<DeviceCheck>, device: &str, outcome: Result<String, String>) {
    devices.push(DeviceCheck {
        device: device.into(),
        outcome,
    });
}

/// Check the on-board file at `path`: load it and the files it names, then open every device.
/// `wait` is how long to wait for the gyro, reel and ground station to answer.
pub fn check_onboard(path: &Path, wait: Duration) -> Result<CheckReport, FlyError> {
    let onboard = OnboardConfig::load(path)?;
    let mut devices = Vec::new();
    let wiring = wiring(&onboard);
    let (epoch, instant) = MonotonicEpoch::now_with_instant();

    // The valves first, driven low; the heartbeat opened, not toggled.
    match fly::open_outputs(&onboard, epoch) {
        Ok(outputs) => {
            let unheard = outputs
                .channel
                .as_ref()
                .map(|c| c.stats())
                .filter(|s| s.dropped() > 0);
            let outcome = match unheard {
                Some(s) => Err(format!(
                    "no valve board listens on the valve channel ({} message(s) dropped)",
                    s.dropped()
                )),
                None => Ok("outputs open, every valve driven closed; heartbeat output open".into()),
            };
            record(&mut devices, "valves", outcome);
        }
        Err(e) => record(&mut devices, "valves", Err(e.to_string())),
    }
    let loaded = match fly::load(path, onboard.clone()) {
        Ok(l) => {
            record(
                &mut devices,
                "files",
                Ok("rig, gains and profile load; the profile passes the arm check".into()),
            );
            Some(l)
        }
        Err(e) => {
            record(&mut devices, "files", Err(e.to_string()));
            None
        }
    };
    match std::fs::create_dir_all(&onboard.log_dir).and_then(|()| {
        let probe = onboard.log_dir.join(".check-onboard");
        std::fs::write(&probe, b"")?;
        std::fs::remove_file(&probe)
    }) {
        Ok(()) => record(&mut devices, "log dir", Ok("writable".into())),
        Err(e) => record(
            &mut devices,
            "log dir",
            Err(format!("{}: {e}", onboard.log_dir.display())),
        ),
    }

    // Without a rig file, the driver's defaults for a 100 Hz device.
    let gyro_config = match &loaded {
        Some(l) => fly::gyro_config(&onboard, &l.rig.gyro),
        None => gyro_driver::GyroConfig::new(&onboard.gyro.port, onboard.gyro.baud_rate_bit_s),
    };
    match gyro_driver::GyroDriver::start(gyro_config, instant) {
        Ok(mut gyro) => {
            let until = Instant::now() + wait;
            let mut sample = None;
            while sample.is_none() && Instant::now() < until {
                sample = gyro.latest().ok().flatten();
                std::thread::sleep(Duration::from_millis(10));
            }
            let stats = gyro.stats();
            let outcome = match sample {
                Some(s) => Ok(format!(
                    "samples arrive: rate {:+.5} rad/s; {} frames, {} CRC errors, {} sequence gaps",
                    s.rate_rad_s, stats.frames, stats.crc_errors, stats.sequence_gaps
                )),
                None => Err(format!(
                    "no valid message within {wait:?} ({} frames, {} CRC errors, link down {})",
                    stats.frames, stats.crc_errors, stats.link_down
                )),
            };
            record(&mut devices, "gyro", outcome);
        }
        Err(e) => record(&mut devices, "gyro", Err(e.to_string())),
    }

    if onboard.reel.is_some() && loaded.is_none() {
        record(
            &mut devices,
            "reel",
            Err("not checked: its settings are in the rig file, which did not load".into()),
        );
    }
    if let (Some(port), Some(l)) = (&onboard.reel, &loaded) {
        match (l.rig.reel.as_ref(), l.gains.reel.as_ref()) {
            (Some(reel_rig), Some(reel_gains)) => {
                // The loop starts in Stop (motors off); its last request is motors off, brake on.
                match reel_driver::ReelDriver::spawn(&port.port, reel_rig, reel_gains, instant) {
                    Ok(mut reel) => {
                        let until = Instant::now() + wait;
                        let mut state = None;
                        while state.is_none() && Instant::now() < until {
                            state = reel.state().ok().flatten();
                            std::thread::sleep(Duration::from_millis(10));
                        }
                        let stats = reel.stats();
                        let outcome = match state {
                            Some(s) => Ok(format!(
                                "answers: outer tension {:.3} N, length {:.3} m, faults {:#06x}; {} timeouts",
                                s.outer_tension_n, s.length_m, s.faults, stats.timeouts
                            )),
                            None => Err(format!(
                                "no reply within {wait:?} ({} timeouts, {} corrupt replies)",
                                stats.timeouts, stats.corrupt_replies
                            )),
                        };
                        reel.shutdown();
                        record(&mut devices, "reel", outcome);
                    }
                    Err(e) => record(&mut devices, "reel", Err(e.to_string())),
                }
            }
            _ => record(
                &mut devices,
                "reel",
                Err("the rig or gains file has no reel section".into()),
            ),
        }
    }

    let signing = match fly::link_signing(&onboard) {
        Ok(s) => s,
        Err(e) => {
            record(&mut devices, "signing key", Err(e.to_string()));
            None
        }
    };
    let signed = signing.is_some();
    match ground_link::GroundLink::start_signed(fly::ground_link_config(&onboard), signing, instant)
    {
        Ok((link, mut feed)) => {
            let until = Instant::now() + wait;
            while Instant::now() < until && !link.timesync().converged {
                std::thread::sleep(Duration::from_millis(20));
            }
            let mut fixes = 0;
            while let Ok(Some(_)) = feed.next_fix() {
                fixes += 1;
            }
            let health = link.timesync();
            let outcome = if health.converged {
                Ok(format!(
                    "ground station answers TIMESYNC: offset {:.3} s, round trip {:.2} ms; {fixes} fixes",
                    health.offset_ns.unwrap_or(0) as f64 * 1e-9,
                    health.rtt_ns.unwrap_or(0) as f64 * 1e-6
                ))
            } else {
                let refused = link.stats();
                Err(format!(
                    "bound, but the ground station did not answer TIMESYNC within {wait:?}{}",
                    if signed {
                        format!(
                            " (refused: {} unsigned, {} signed with another key, {} replayed)",
                            refused.refused_unsigned,
                            refused.refused_bad_signature,
                            refused.refused_replay
                        )
                    } else {
                        String::new()
                    }
                ))
            };
            link.stop();
            record(&mut devices, "ground link", outcome);
        }
        Err(e) => record(&mut devices, "ground link", Err(e.to_string())),
    }

    let grant = realtime::apply_process(&onboard.control_realtime());
    let granted = format!(
        "FIFO {:?}, cpu {:?}, memory locked {}",
        grant.fifo_priority, grant.cpu, grant.memory_locked
    );
    record(
        &mut devices,
        "real time",
        if grant.refused.is_empty() {
            Ok(granted)
        } else {
            Err(format!("{granted}; refused: {}", grant.refused.join("; ")))
        },
    );
    Ok(CheckReport { wiring, devices })
}
