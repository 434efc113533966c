//! `firmware-host`: the on-board program of one air-bearing simulator.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use core::time::Duration;
use firmware_host::hw::clock::{MonotonicClock, MonotonicEpoch};
use firmware_host::hw::gpio::GpioValveBank;
use firmware_host::hw::pwm::PwmTiming;
use firmware_host::onboard::OnboardConfig;
use firmware_host::onboard::signals;
use firmware_host::{FlightSoftware, ReferenceTrajectory};
use rig_api::{CycleClock, THRUSTER_COUNT, ValveBank, ValveCommand};
use std::path::PathBuf;

/// The on-board flight software of one air-bearing simulator of the formation-flying testbed.
///
/// `fly` is the on-board program: the 60 ms control loop on the simulator's real drivers (the
/// fibre-optic gyro on RS-232C, position fixes as MAVLink ODOMETRY from the ground station's
/// vision service, the reel on RS-485, the valves on GPIO or, in HIL, on the valve channel).
/// `check-onboard` checks a PC's wiring first. The other commands check configuration files
/// and test the valves at rig bring-up.
#[derive(Debug, Parser)]
#[command(name = "firmware-host", version = firmware_host::VERSION, about, long_about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Fly this simulator: the on-board program.
    ///
    /// Requests every valve low first, arms on the profile the on-board file names (or holds
    /// or slews on its `[reference]`), takes SCHED_FIFO, locked memory and the CPU affinity
    /// where permitted (saying once what it could not get), starts the drivers and flies
    /// until SIGINT or SIGTERM. Every stop
    /// closes every valve, brakes the reel and completes the flight log (an MCAP file in the
    /// on-board file's log_dir).
    ///
    /// Exit codes: 0 stopped by SIGINT or SIGTERM; 1 could not start (configuration, device,
    /// permission; nothing was flown); 3 a thread panicked (valves closed, log completed);
    /// 4 the flight log could not be completed (valves closed).
    Fly {
        /// The on-board file of this PC (`configs/onboard/sim<N>.toml`).
        #[arg(long)]
        onboard: PathBuf,
        /// Start the flight (on-board time zero, which the formation profile counts from) at
        /// this Unix time on the wall clock, s, e.g. 1765782000.5, so that every simulator's
        /// `fly`, on clocks kept together by NTP or PTP, starts the profile at the same
        /// instant. Refused if already past or more than an hour ahead.
        #[arg(long, value_name = "UNIX_S")]
        start_at: Option<f64>,
    },
    /// Print the wiring an on-board file describes and open every device it names without
    /// opening a valve: valve lines driven low, heartbeat opened, gyro messages read, reel
    /// read with motors off, ground station asked for the time, log directory written.
    /// Exits 1 if any device fails.
    CheckOnboard {
        /// The on-board file.
        onboard: PathBuf,
        /// How long to wait for the gyro, reel and ground station to answer, ms.
        #[arg(long, default_value_t = 2000)]
        wait_ms: u64,
    },
    /// Validate a complete on-board set before a start: the on-board file, the rig and gains
    /// files, the profile (with the arm check) or `[reference]`, and the signing key (64 hex
    /// digits, owned by the user the program runs as, mode 0600 or 0400: refused if group or
    /// others may read it). Every problem names its file, its key and the reason. With
    /// `--devices` it also opens every device the on-board file names, as `check-onboard`
    /// does, without opening a valve (the systemd unit runs it so, as ExecStartPre).
    ///
    /// Exit codes: 0 the set is valid (with --devices: and every device opened); 1 a file or
    /// the key is invalid; 2 usage error; 3 the files are valid but a device failed. A silent
    /// ground station and a refused real-time setting are printed as notes and do not fail
    /// the check (`fly` starts without them).
    CheckConfig {
        /// The on-board file (e.g. /etc/firmware-host/onboard/sim2.toml).
        #[arg(long)]
        onboard: PathBuf,
        /// Also open every device the on-board file names (valves driven low, heartbeat,
        /// gyro, reel, ground link, log directory).
        #[arg(long)]
        devices: bool,
        /// With --devices: how long to wait for the gyro, reel and ground station, ms.
        #[arg(long, default_value_t = 2000)]
        wait_ms: u64,
        /// The user that must own the key file (name or uid); default: the user running
        /// the check, as under the unit.
        #[arg(long, value_name = "USER")]
        key_owner: Option<String>,
    },
    /// Validate a scenario with its rig and gains files, and print the thruster effectiveness
    /// table (each thruster's force and torque) and the opposed pairs the allocation uses.
    Check {
        /// The scenario file (it names its rig and gains files).
        scenario: PathBuf,
    },
    /// The formation arm check: load this simulator's profile file and check it against the
    /// rig and gains (time increasing, every value finite, simulator id, rig numbers, floor
    /// and reel limits, formation gains present), as the flight software does before it arms.
    CheckProfile {
        /// The profile file (`profile-sim<ID>.csv` from the planner).
        profile: PathBuf,
        /// The simulator this program flies.
        #[arg(long)]
        simulator: u8,
        /// The rig file.
        #[arg(long, default_value = "configs/rig.toml")]
        rig: PathBuf,
        /// The gains file.
        #[arg(long, default_value = "configs/gains.toml")]
        gains: PathBuf,
    },
    /// Rig bring-up: open each valve alone for a while through the GPIO valve bank, in
    /// thruster order, so the wiring and the sign of each thruster can be checked by eye.
    ValveTest {
        /// GPIO character device (overrides the one in the on-board file).
        #[arg(long)]
        chip: Option<PathBuf>,
        /// The on-board file with the valve output lines (`[valves.gpio]`).
        #[arg(long, default_value = "configs/onboard/sim1.toml")]
        onboard: PathBuf,
        /// The rig file (control cycle, PWM deadman).
        #[arg(long, default_value = "configs/rig.toml")]
        rig: PathBuf,
        /// How long each valve stays open, ms.
        #[arg(long, default_value_t = 500)]
        pulse_ms: u64,
        /// Pause between valves, ms.
        #[arg(long, default_value_t = 1000)]
        pause_ms: u64,
    },
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let result = match cli.command {
        Command::Fly { onboard, start_at } => return fly(&onboard, start_at),
        Command::CheckOnboard { onboard, wait_ms } => check_onboard(&onboard, wait_ms),
        Command::CheckConfig {
            onboard,
            devices,
            wait_ms,
            key_owner,
        } => return check_config(&onboard, devices, wait_ms, key_owner.as_deref()),
        Command::Check { scenario } => check(&scenario),
        Command::CheckProfile {
            profile,
            simulator,
            rig,
            gains,
        } => check_profile(&profile, simulator, &rig, &gains),
        Command::ValveTest {
            chip,
            onboard,
            rig,
            pulse_ms,
            pause_ms,
        } => valve_test(chip, &onboard, &rig, pulse_ms, pause_ms),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::from(signals::EXIT_START_FAILED as u8)
        }
    }
}

fn fly(onboard: &std::path::Path, start_at: Option<f64>) -> std::process::ExitCode {
    if let Err(e) = signals::install() {
        eprintln!("error: cannot install the signal handlers: {e}");
        return std::process::ExitCode::from(signals::EXIT_START_FAILED as u8);
    }
    let options = firmware_host::onboard::fly::FlyOptions { start_at };
    match firmware_host::onboard::fly::fly_with(onboard, options, signals::requested, &mut |_| {}) {
        Ok(outcome) => {
            let code = outcome.exit_code();
            eprintln!(
                "firmware-host: {} after {} cycles; exit {code}",
                outcome.cause.describe(),
                outcome.cycles
            );
            std::process::ExitCode::from(code as u8)
        }
        Err(e) => {
            tracing::error!("cannot fly: {e}");
            eprintln!("error: {e}");
            std::process::ExitCode::from(signals::EXIT_START_FAILED as u8)
        }
    }
}

fn check_onboard(onboard: &std::path::Path, wait_ms: u64) -> Result<()> {
    let report =
        firmware_host::onboard::check::check_onboard(onboard, Duration::from_millis(wait_ms))?;
    print!("{}", report.wiring);
    println!();
    for d in &report.devices {
        match &d.outcome {
            Ok(what) => println!("  ok    {:<12} {what}", d.device),
            Err(why) => println!("  FAIL  {:<12} {why}", d.device),
        }
    }
    if report.all_ok() {
        println!("\nevery device opened; no valve was opened");
        Ok(())
    } else {
        bail!("some devices failed (above); no valve was opened")
    }
}

fn check_config(
    onboard: &std::path::Path,
    devices: bool,
    wait_ms: u64,
    key_owner: Option<&str>,
) -> std::process::ExitCode {
    use firmware_host::onboard::check_config::{self as cc, CheckConfigOptions};
    let key_owner = match key_owner.map(resolve_user).transpose() {
        Ok(uid) => uid,
        Err(e) => {
            eprintln!("error: --key-owner: {e}");
            return std::process::ExitCode::from(2);
        }
    };
    let options = CheckConfigOptions {
        key_owner,
        devices: devices.then(|| Duration::from_millis(wait_ms)),
    };
    let result = cc::check_config(onboard, &options);
    for line in &result.passed {
        println!("  ok    {line}");
    }
    if let Some(report) = &result.devices {
        for d in &report.devices {
            match &d.outcome {
                Ok(what) => println!("  ok    {:<12} {what}", d.device),
                Err(why) => println!("  FAIL  {:<12} {why}", d.device),
            }
        }
    }
    for note in &result.notes {
        println!("  note  {note}");
    }
    for p in result.problems.iter().chain(&result.device_problems) {
        eprintln!("error: {p}");
    }
    let code = result.exit_code();
    match code {
        cc::EXIT_OK => println!(
            "{}: the on-board set is valid{}",
            onboard.display(),
            if devices {
                "; every device opened, no valve was opened"
            } else {
                ""
            }
        ),
        cc::EXIT_INVALID => eprintln!("{}: the on-board set is invalid", onboard.display()),
        _ => eprintln!(
            "{}: the files are valid, but a device failed; no valve was opened",
            onboard.display()
        ),
    }
    std::process::ExitCode::from(code)
}

/// A user name or uid, as a uid.
fn resolve_user(user: &str) -> Result<u32> {
    if let Ok(uid) = user.parse::<u32>() {
        return Ok(uid);
    }
    match nix::unistd::User::from_name(user)? {
        Some(u) => Ok(u.uid.as_raw()),
        None => bail!("no user {user:?}"),
    }
}

fn check_profile(
    profile: &std::path::Path,
    simulator: u8,
    rig: &std::path::Path,
    gains: &std::path::Path,
) -> Result<()> {
    let (rig, _) = testbed_config::load_rig(rig)?;
    let (gains, _) = testbed_config::load_gains(gains)?;
    let fsw = FlightSoftware::formation_from_file(&rig, &gains, simulator, profile)
        .with_context(|| format!("{}: simulator {simulator} does not arm", profile.display()))?;
    let p = fsw
        .profile()
        .context("the flight software has no profile after loading one")?;
    let (first, last) = (p.sample_at(0.0), p.sample_at(p.end_s()));
    println!(
        "{}: profile accepted for simulator {simulator} (slot {}, deployment {}, scenario `{}`)",
        profile.display(),
        p.header.slot,
        p.header.deployment,
        p.header.scenario
    );
    println!(
        "  {} samples at {} ms, 0 .. {:.2} s",
        p.samples.len(),
        p.header.step_ms,
        p.end_s()
    );
    println!(
        "  tether {:.3} -> {:.3} m, tension command {:.3} -> {:.3} N",
        first.tether_length_m, last.tether_length_m, first.tension_n, last.tension_n
    );
    Ok(())
}

fn check(path: &std::path::Path) -> Result<()> {
    let loaded = testbed_config::load_scenario(path)?;
    let rig = &loaded.rig;
    println!("scenario `{}`: configuration valid", loaded.scenario.name);
    for source in &loaded.sources {
        println!("  {}", source.path.display());
    }
    for sim in &loaded.scenario.simulators {
        let reference = ReferenceTrajectory::from_config(&sim.reference, &sim.initial);
        FlightSoftware::new(rig, &loaded.gains, sim.id, reference)
            .with_context(|| format!("simulator {}", sim.id))?;
    }
    let first = loaded
        .scenario
        .simulators
        .first()
        .map(|s| s.id)
        .context("the scenario has no simulator")?;
    let fsw = FlightSoftware::new(
        rig,
        &loaded.gains,
        first,
        ReferenceTrajectory::hold(0.0, 0.0, 0.0),
    )?;
    let b = fsw.allocator().effectiveness();
    println!("\nthruster effectiveness (body frame, full thrust):");
    println!(
        "  {:<6} {:>9} {:>9} {:>11}   signs",
        "valve", "Fx [N]", "Fy [N]", "tau [N m]"
    );
    let sign = |v: f64| {
        if v > 1e-9 {
            '+'
        } else if v < -1e-9 {
            '-'
        } else {
            '0'
        }
    };
    for (i, t) in rig.thrusters.iter().enumerate() {
        let (fx, fy, tau) = (b[(0, i)], b[(1, i)], b[(2, i)]);
        println!(
            "  {:<6} {:>9.3} {:>9.3} {:>11.3}   Fx{} Fy{} tau{}",
            t.name,
            fx,
            fy,
            tau,
            sign(fx),
            sign(fy),
            sign(tau)
        );
    }
    println!("\nopposed pairs (b_i = -b_j, used for the null-space shift):");
    let mut pairs = 0;
    for (i, j) in fsw.allocator().opposed_pairs() {
        println!("  {} / {}", rig.thrusters[i].name, rig.thrusters[j].name);
        pairs += 1;
    }
    if pairs * 2 < THRUSTER_COUNT {
        println!(
            "  warning: {} thrusters have no opposite; their duty is clamped at 0",
            THRUSTER_COUNT - 2 * pairs
        );
    }
    Ok(())
}

fn valve_test(
    chip: Option<PathBuf>,
    onboard: &std::path::Path,
    rig_path: &std::path::Path,
    pulse_ms: u64,
    pause_ms: u64,
) -> Result<()> {
    let (rig, _) = testbed_config::load_rig(rig_path)?;
    let config = OnboardConfig::load(onboard)?;
    let Some(mut outputs) = config.valves.gpio.clone() else {
        bail!(
            "{}: the valve test drives GPIO lines; the file has no [valves.gpio]",
            onboard.display()
        );
    };
    if let Some(chip) = chip {
        outputs.chip_path = chip;
    }
    if rig.thrusters.len() != THRUSTER_COUNT {
        bail!(
            "the rig file lists {} thrusters, expected {THRUSTER_COUNT}",
            rig.thrusters.len()
        );
    }
    let epoch = MonotonicEpoch::now_epoch();
    let timing = PwmTiming::from_rig(&rig.timing);
    let mut clock = MonotonicClock::with_epoch(epoch);
    let mut bank = GpioValveBank::open(&outputs, epoch, timing)?;
    let cycle = timing.cycle;
    let pulse = Duration::from_millis(pulse_ms);
    let pause = Duration::from_millis(pause_ms);
    let mut cycle_number = 0;
    for (i, thruster) in rig.thrusters.iter().enumerate() {
        println!(
            "{}: open {} ms (line {} on {})",
            thruster.name,
            pulse_ms,
            outputs.line_offsets[i],
            outputs.chip_path.display()
        );
        // One full-cycle schedule per cycle keeps the deadman fed while the valve is open.
        let end = clock.now().saturating_add(pulse);
        let mut start = clock.now();
        while start < end {
            let mut command = ValveCommand::all_closed(cycle_number, start);
            command.on_time[i] = cycle.min(end.saturating_since(start));
            bank.apply(&command)?;
            cycle_number += 1;
            start = start.saturating_add(cycle);
            clock.sleep_until(start);
        }
        bank.close_all("valve test: next valve")?;
        std::thread::sleep(pause);
    }
    let status = bank.status();
    println!(
        "done: {} edges, edge lateness mean {:.0} us, max {:.0} us",
        status.edges,
        status.mean_edge_lateness_ns() / 1e3,
        status.max_edge_lateness_ns as f64 / 1e3
    );
    Ok(())
}
