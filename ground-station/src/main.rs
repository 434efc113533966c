//! `groundctl`: the operator's tool for the three simulators' command links.

use clap::{Parser, Subcommand};
use ground_link::OperatorCommand;
use ground_station::{
    Answer, ArmRefused, CommandResult, SimStatus, Station, StationConfig, ground_now, parse_at,
};
use serde_json::json;
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// `0.1.0 (abc1234)`: the version and the commit it was built from (build.rs).
const VERSION: &str = concat!(
    env!("CARGO_PKG_VERSION"),
    " (",
    env!("TESTBED_GIT_HASH"),
    ")"
);

/// Every simulator accepted (or, for `status`/`watch`, every one was heard).
const EXIT_OK: u8 = 0;
/// Another failure (socket, terminal).
const EXIT_OTHER: u8 = 1;
/// The configuration file, the key file or an argument was refused.
const EXIT_CONFIG: u8 = 2;
/// A simulator denied or rejected the command (and every one answered).
const EXIT_DENIED: u8 = 3;
/// A simulator never answered (after every retry), or sent no status in time.
const EXIT_NO_ANSWER: u8 = 4;
/// `arm` not sent: the simulators' shared configuration differs.
const EXIT_CONFIG_MISMATCH: u8 = 5;

const AFTER_HELP: &str = "\
Exit codes:
  0  every simulator accepted (status, watch: every simulator was heard)
  1  another failure (socket, terminal)
  2  configuration, key file or argument refused
  3  a simulator denied or rejected the command (all answered)
  4  a simulator never answered after every retry (status, arm: sent no status in time);
     takes precedence over 3
  5  arm not sent: the simulators fly different shared configuration files
  6  gains diff: the live values differ from the file

Every command is sent signed as MAVLink 2 COMMAND_LONG to each simulator's command socket,
and every send and answer is appended to the station log (log_file in the configuration).";

/// The operator's tool for the simulators: status, arm, disarm, start, hold, abort, watch.
#[derive(Debug, Parser)]
#[command(name = "groundctl", version = VERSION, after_help = AFTER_HELP)]
struct Cli {
    /// The ground station's configuration file.
    #[arg(
        long,
        env = "GROUNDCTL_CONFIG",
        default_value = "configs/ground-station.toml"
    )]
    config: PathBuf,
    /// Only this simulator (its id in the configuration); default: all of them.
    #[arg(long, global = true)]
    sim: Option<u8>,
    /// Print machine-readable JSON on stdout instead of text.
    #[arg(long, global = true)]
    json: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Wait (up to status_timeout_ms) for each simulator's telemetry and print it: safety
    /// state and reason, clock offset, link refusals, reel tension and length, air left, the
    /// shared configuration files with their hashes, and the calibration values.
    Status,
    /// Arm. First collects every target's status and refuses (exit 5) unless all of them
    /// fly the same shared configuration (same hash and file name of each part).
    Arm,
    /// Disarm.
    Disarm,
    /// Start the run at a time on the ground station's clock (CLOCK_MONOTONIC), with a fresh
    /// run id (printed and logged).
    Start {
        /// `+5s`, `+1.5s`, `+500ms` from now, or absolute ground-clock seconds.
        #[arg(long, allow_hyphen_values = false)]
        at: String,
    },
    /// Hold: brake to rest and stay.
    Hold,
    /// Abort: close the valves.
    Abort,
    /// A simulator's live parameters: every gain and limit (docs/parameters.md), over the
    /// signed MAVLink parameter protocol. Each prints one JSON object.
    Gains {
        #[command(subcommand)]
        action: GainsAction,
    },
    /// A step test on a running simulator: the reference steps by AMPLITUDE (rad for
    /// heading, m for x and y; in formation mode only tension, N, on the reel's command),
    /// bounded on board by rig.toml [safety] step_*_max; prints the
    /// response's rise time, overshoot, settling time, steady-state error and air used, as JSON.
    StepTest {
        /// The simulator's id.
        simulator: u8,
        /// heading, x, y or tension.
        #[arg(value_parser = parse_step_kind)]
        kind: ground_link::command::StepKind,
        /// The step, rad, m or N (negative steps back).
        #[arg(allow_hyphen_values = true)]
        amplitude: f64,
        /// How long to record after the step, s.
        #[arg(long, default_value_t = 15.0)]
        duration_s: f64,
        /// The settling band, % of the step.
        #[arg(long, default_value_t = 5.0)]
        band_pct: f64,
        /// Also print every telemetry sample used.
        #[arg(long)]
        samples: bool,
    },
    /// The terminal tuner: live traces, the loops' gains to edit, step tests from the
    /// keyboard with their figures beside the previous step's, and save (docs/tuner.md).
    Tune {
        /// The simulator's id.
        simulator: u8,
        /// The rig file whose step bounds the tuner offers (the simulator checks its own).
        #[arg(long, default_value = "configs/rig.toml")]
        rig: PathBuf,
    },
    /// Gather a run's logs into one folder: each simulator's flight logs that carry the run
    /// id (over ssh from its PC when its entry has `ssh`, else from `flight_logs` or
    /// `sim<N>/` beside the configuration, as a HIL run leaves them), the vision service's
    /// log and the station's own log, with manifest.json (each file, where it came from, its
    /// size and SHA-256, and what was not found). Exit 4 if no flight log carries the run id.
    Collect {
        /// The run id (printed by `groundctl start`, in every flight log's cycle records).
        run_id: u32,
        /// The folder to fill (default: run-<id> in the current directory).
        #[arg(long)]
        out: Option<PathBuf>,
        /// The vision service's log (default: vision.log beside the configuration).
        #[arg(long)]
        vision_log: Option<PathBuf>,
    },
    /// One line per simulator, refreshed in place about 5 times a second until Ctrl-C.
    Watch {
        /// Print one refresh and exit.
        #[arg(long)]
        once: bool,
        /// Print this many refreshes and exit.
        #[arg(long)]
        count: Option<u64>,
    },
}

#[derive(Debug, Subcommand)]
enum GainsAction {
    /// Every parameter with its value, unit, range, file and key.
    List {
        /// The simulator's id.
        simulator: u8,
    },
    /// One parameter.
    Get {
        /// The simulator's id.
        simulator: u8,
        /// Its name, e.g. ATT_KP.
        name: String,
    },
    /// Set one parameter; applied between two control cycles. Exit 3 if refused (out of
    /// range, unknown name), with the simulator's reason.
    Set {
        /// The simulator's id.
        simulator: u8,
        /// Its name, e.g. ATT_KP.
        name: String,
        /// The new value.
        #[arg(allow_hyphen_values = true)]
        value: f32,
    },
    /// The live values that differ from a gains and rig file (exit 6 if any differ).
    Diff {
        /// The simulator's id.
        simulator: u8,
        /// The gains file to compare with.
        #[arg(long, default_value = "configs/gains.toml")]
        gains: PathBuf,
        /// The rig file to compare with.
        #[arg(long, default_value = "configs/rig.toml")]
        rig: PathBuf,
    },
    /// Write the applied values into the files the simulator was started with (comments
    /// and layout kept, the old values appended to <file>.history beside each).
    Save {
        /// The simulator's id.
        simulator: u8,
    },
    /// Bring a simulator's saved gains file into the repository's: prints the diff to
    /// review; --write applies it. Reads the file over ssh when the station's configuration
    /// gives the simulator an `ssh` target, else on this machine (HIL).
    Pull {
        /// The simulator's id.
        simulator: u8,
        /// The repository file to update.
        #[arg(long, default_value = "configs/gains.toml")]
        into: PathBuf,
        /// The rig file (for the parameter table).
        #[arg(long, default_value = "configs/rig.toml")]
        rig: PathBuf,
        /// Write the result into --into.
        #[arg(long)]
        write: bool,
    },
}

fn parse_step_kind(text: &str) -> Result<ground_link::command::StepKind, String> {
    ground_link::command::StepKind::ALL
        .into_iter()
        .find(|k| k.name() == text)
        .ok_or_else(|| format!("{text:?}: one of heading, x, y, tension"))
}

fn param_timeout(station: &Station) -> Duration {
    station
        .config()
        .status_timeout()
        .max(Duration::from_secs(2))
}

fn print_json(value: serde_json::Value) {
    println!("{value}");
}

fn gains_command(station: &mut Station, action: &GainsAction) -> u8 {
    use ground_station::gains::{self as g, exit_code};
    let timeout = param_timeout(station);
    let fail = |e: ground_station::params::ParamError| {
        print_json(json!({"error": e.to_string(), "exit_code": exit_code(&e)}));
        eprintln!("groundctl: {e}");
        exit_code(&e)
    };
    match action {
        GainsAction::List { simulator } => match station.param_list(*simulator, timeout) {
            Ok(list) => {
                let params: Vec<_> = list.iter().map(g::describe).collect();
                print_json(json!({"simulator": simulator, "params": params}));
                g::EXIT_OK
            }
            Err(e) => fail(e),
        },
        GainsAction::Get { simulator, name } => {
            match station.param_get(*simulator, name, timeout) {
                Ok(p) => {
                    print_json(g::describe(&p));
                    g::EXIT_OK
                }
                Err(e) => fail(e),
            }
        }
        GainsAction::Set {
            simulator,
            name,
            value,
        } => {
            let old = station.param_get(*simulator, name, timeout).ok();
            match station.param_set(*simulator, name, *value, timeout) {
                Ok(p) => {
                    print_json(json!({
                        "name": p.name,
                        "old": old.map(|o| testbed_config::edit::f32_to_decimal(o.value)),
                        "new": testbed_config::edit::f32_to_decimal(p.value),
                    }));
                    g::EXIT_OK
                }
                Err(e) => fail(e),
            }
        }
        GainsAction::Diff {
            simulator,
            gains,
            rig,
        } => match station.param_list(*simulator, timeout) {
            Ok(list) => match g::diff(&list, gains, rig) {
                Ok(out) => {
                    let differs = out["differ"].as_array().is_some_and(|d| !d.is_empty());
                    print_json(out);
                    if differs { g::EXIT_DIFFERS } else { g::EXIT_OK }
                }
                Err(e) => {
                    eprintln!("groundctl: {e}");
                    g::EXIT_CONFIG
                }
            },
            Err(e) => fail(e),
        },
        GainsAction::Save { simulator } => match station.params_save(*simulator, timeout * 2) {
            Ok(report) => {
                print_json(json!({"simulator": simulator, "saved": report}));
                g::EXIT_OK
            }
            Err(e) => fail(e),
        },
        GainsAction::Pull {
            simulator,
            into,
            rig,
            write,
        } => match g::pull(station, *simulator, into, rig, timeout * 4) {
            Ok((saved, new, diff)) => {
                if *write {
                    if let Err(e) = std::fs::write(into, new) {
                        eprintln!("groundctl: {}: {e}", into.display());
                        return g::EXIT_OTHER;
                    }
                }
                eprint!("{diff}");
                print_json(json!({"simulator": simulator, "saved_file": saved,
                    "into": into, "written": write, "diff": diff}));
                g::EXIT_OK
            }
            Err((code, why)) => {
                eprintln!("groundctl: {why}");
                print_json(json!({"error": why, "exit_code": code}));
                code
            }
        },
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    ExitCode::from(run(&cli))
}

fn run(cli: &Cli) -> u8 {
    let config = match StationConfig::load(&cli.config) {
        Ok(config) => config,
        Err(e) => {
            eprintln!("groundctl: {e}");
            return EXIT_CONFIG;
        }
    };
    let targets = match cli.sim {
        Some(id) if config.simulator(id).is_none() => {
            eprintln!(
                "groundctl: simulator {id} is not in {} (it has {:?})",
                cli.config.display(),
                config.simulator_ids()
            );
            return EXIT_CONFIG;
        }
        Some(id) => vec![id],
        None => config.simulator_ids(),
    };
    if let Command::Collect {
        run_id,
        out,
        vision_log,
    } = &cli.command
    {
        let out = out
            .clone()
            .unwrap_or_else(|| PathBuf::from(format!("run-{run_id}")));
        let dir = cli
            .config
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(std::path::Path::new("."));
        return match ground_station::collect::collect(
            &config,
            dir,
            *run_id,
            &out,
            vision_log.as_deref(),
        ) {
            Ok(manifest) => {
                for f in &manifest.files {
                    println!("  {:<40} {:>10} B  from {}", f.file, f.size, f.source);
                }
                for m in &manifest.missing {
                    println!("  missing: {m}");
                }
                println!(
                    "{}: {} files, manifest.json",
                    out.display(),
                    manifest.files.len()
                );
                EXIT_OK
            }
            Err(e @ ground_station::collect::CollectError::NoRun(_)) => {
                eprintln!("groundctl: {e}");
                EXIT_NO_ANSWER
            }
            Err(e) => {
                eprintln!("groundctl: {e}");
                EXIT_OTHER
            }
        };
    }
    let mut station = match Station::connect(config) {
        Ok(station) => station,
        Err(e @ ground_station::StationError::Key(_)) => {
            eprintln!("groundctl: {e}");
            return EXIT_CONFIG;
        }
        Err(e) => {
            eprintln!("groundctl: {e}");
            return EXIT_OTHER;
        }
    };
    let code = execute(cli, &mut station, &targets);
    let refused = station.refusals();
    if refused != ground_link::SigningRefusals::default() {
        // The usual cause of silence: the simulators sign with another key.
        eprintln!(
            "groundctl: dropped {} unsigned, {} bad-signature and {} replayed messages \
             (is {} the simulators' key?)",
            refused.unsigned,
            refused.bad_signature,
            refused.replay,
            station.config().key_file.display()
        );
    }
    code
}

fn execute(cli: &Cli, station: &mut Station, targets: &[u8]) -> u8 {
    match &cli.command {
        Command::Status => {
            let timeout = station.config().status_timeout();
            let statuses = station.status(targets, timeout);
            if cli.json {
                println!("{}", json!({ "simulators": statuses }));
            } else {
                for s in &statuses {
                    print_status(s);
                }
            }
            let silent: Vec<String> = statuses
                .iter()
                .filter(|s| !s.heard)
                .map(|s| s.simulator.to_string())
                .collect();
            if silent.is_empty() {
                EXIT_OK
            } else {
                // A simulator drops whatever is not signed with its key, so a wrong key file
                // looks like silence from here.
                eprintln!(
                    "groundctl: no telemetry from simulator {} within {} ms (not running, \
                     unreachable, or signing with another key than {})",
                    silent.join(", "),
                    station.config().status_timeout_ms,
                    station.config().key_file.display()
                );
                EXIT_NO_ANSWER
            }
        }
        Command::Arm => match station.arm(targets) {
            Ok(results) => report(cli, "ARM", None, &results),
            Err((refused, statuses)) => {
                let code = match refused {
                    ArmRefused::NoStatus(_) => EXIT_NO_ANSWER,
                    ArmRefused::Mismatch(_) => EXIT_CONFIG_MISMATCH,
                };
                if cli.json {
                    println!(
                        "{}",
                        json!({"command": "ARM", "refused": refused.to_string(),
                               "simulators": statuses, "exit_code": code})
                    );
                }
                eprintln!("groundctl: {refused}");
                code
            }
        },
        Command::Disarm => {
            let results = station.command(targets, OperatorCommand::Disarm);
            report(cli, "DISARM", None, &results)
        }
        Command::Hold => {
            let results = station.command(targets, OperatorCommand::Hold);
            report(cli, "HOLD", None, &results)
        }
        Command::Abort => {
            let results = station.command(targets, OperatorCommand::Abort);
            report(cli, "ABORT", None, &results)
        }
        Command::Start { at } => {
            let now = ground_now();
            let at = match parse_at(at, now) {
                Ok(at) => at,
                Err(e) => {
                    eprintln!("groundctl: {e}");
                    return EXIT_CONFIG;
                }
            };
            let (run_id, results) = station.start_at(targets, at);
            if !cli.json {
                println!(
                    "run {run_id}: start at ground clock {:.3} s ({:+.3} s from now)",
                    at.as_secs_f64(),
                    at.secs_since(now)
                );
            }
            report(cli, "START", Some((run_id, at.as_nanos())), &results)
        }
        // Reads files only: run() does it before connecting.
        Command::Collect { .. } => EXIT_OTHER,
        Command::Watch { once, count } => {
            let count = if *once { Some(1) } else { *count };
            watch(cli, station, targets, count)
        }
        Command::Gains { action } => gains_command(station, action),
        Command::StepTest {
            simulator,
            kind,
            amplitude,
            duration_s,
            band_pct,
            samples,
        } => {
            let duration = Duration::from_secs_f64(duration_s.clamp(0.5, 600.0));
            match station.step_test(*simulator, *kind, *amplitude, duration, *band_pct) {
                Ok(mut report) => {
                    if !*samples {
                        report.samples.clear();
                    }
                    print_json(json!(report));
                    EXIT_OK
                }
                Err(e) => {
                    let code = ground_station::gains::exit_code(&e);
                    print_json(json!({"error": e.to_string(), "exit_code": code}));
                    eprintln!("groundctl: {e}");
                    code
                }
            }
        }
        Command::Tune { simulator, rig } => {
            let rig = match testbed_config::load_rig(rig) {
                Ok((rig, _)) => rig,
                Err(e) => {
                    eprintln!("groundctl: {e}");
                    return EXIT_CONFIG;
                }
            };
            let link = ground_station::tune::StationTuneLink::new(station, *simulator, &rig);
            match ground_station::tune::run(link, &ground_station::tune::TuneOptions::default()) {
                Ok(()) => EXIT_OK,
                Err(e) => {
                    eprintln!("groundctl: {e}");
                    EXIT_OTHER
                }
            }
        }
    }
}

/// Print the results and give the exit code.
fn report(cli: &Cli, command: &str, start: Option<(u32, u64)>, results: &[CommandResult]) -> u8 {
    let code = if results.iter().any(|r| r.answer == Answer::NoAnswer) {
        EXIT_NO_ANSWER
    } else if results.iter().all(|r| r.answer == Answer::Accepted) {
        EXIT_OK
    } else {
        EXIT_DENIED
    };
    if cli.json {
        let mut out = json!({"command": command, "results": results, "exit_code": code});
        if let (Some((run_id, at_ns)), Some(map)) = (start, out.as_object_mut()) {
            map.insert("run_id".into(), json!(run_id));
            map.insert("at_ns".into(), json!(at_ns));
        }
        println!("{out}");
    } else {
        for r in results {
            println!(
                "sim {}: {} {} ({} send{}, {:.0} ms)",
                r.simulator,
                r.command,
                r.answer.describe(),
                r.attempts,
                if r.attempts == 1 { "" } else { "s" },
                r.elapsed_ms
            );
        }
    }
    code
}

fn opt(v: Option<f64>, unit: &str, digits: usize) -> String {
    v.map_or_else(|| "-".to_string(), |v| format!("{v:.digits$}{unit}"))
}

fn print_status(s: &SimStatus) {
    let address = s.address.map_or_else(String::new, |a| a.to_string());
    if !s.heard {
        println!("sim {} {address}: no telemetry", s.simulator);
        return;
    }
    println!(
        "sim {} {address}: {} ({}){}  heartbeat {} ago",
        s.simulator,
        s.state.as_deref().unwrap_or("?"),
        reason_text(s),
        if s.armed == Some(true) { " ARMED" } else { "" },
        opt(s.heartbeat_age_s, " s", 1),
    );
    println!(
        "  clock offset {}  fix age {}  refused: ground link {}, command link {}",
        opt(s.clock_offset_ms, " ms", 3),
        opt(s.fix_age_s, " s", 2),
        s.ground_link_refused.map_or("-".into(), |v| v.to_string()),
        s.command_link_refused.map_or("-".into(), |v| v.to_string()),
    );
    println!(
        "  tension {}  reel {}  air left {}  duty {}  run {}",
        opt(s.tension_n, " N", 2),
        opt(s.reel_length_m, " m", 2),
        opt(s.air_left_percent, " %", 0),
        opt(s.valve_duty, "", 2),
        s.run_id.map_or("-".into(), |v| v.to_string()),
    );
    let parts: Vec<String> = s
        .shared
        .iter()
        .map(|p| format!("{} {} ({:08x})", p.name, p.file, p.hash))
        .collect();
    println!("  config: {}", parts.join(", "));
    let calibration: Vec<String> = s
        .calibration
        .iter()
        .map(|(k, v)| format!("{k}={v}"))
        .collect();
    println!("  calibration: {}", calibration.join(" "));
    if let Some(text) = &s.last_text {
        println!("  last text: {text}");
    }
}

/// The reason by name and code ("TensionOutOfLimits, reason 9"), or "no reason".
fn reason_text(s: &SimStatus) -> String {
    match (s.reason_name.as_deref(), s.reason.unwrap_or(0)) {
        (_, 0) => "no reason".to_string(),
        (Some(name), code) => format!("{name}, reason {code}"),
        (None, code) => format!("reason {code}"),
    }
}

fn watch_line(s: &SimStatus) -> String {
    if !s.heard {
        return format!("sim {}: no telemetry", s.simulator);
    }
    format!(
        "sim {}: {:<9} {:<18} x {} y {} hdg {} air {} T {} L {} duty {} off {} hb {}",
        s.simulator,
        s.state.as_deref().unwrap_or("?"),
        s.reason_name.as_deref().unwrap_or("-"),
        opt(s.x_m, "", 2),
        opt(s.y_m, "", 2),
        opt(s.heading_rad, "", 2),
        opt(s.air_left_percent, "%", 0),
        opt(s.tension_n, "N", 1),
        opt(s.reel_length_m, "m", 2),
        opt(s.valve_duty, "", 2),
        opt(s.clock_offset_ms, "ms", 1),
        opt(s.heartbeat_age_s, "s", 1),
    )
}

fn watch(cli: &Cli, station: &mut Station, targets: &[u8], count: Option<u64>) -> u8 {
    const REFRESH: Duration = Duration::from_millis(200);
    let mut last_greet: Option<Instant> = None;
    let mut printed = 0u64;
    let mut stdout = std::io::stdout();
    loop {
        // Keep the command links sending here (they forget a silent listener).
        if last_greet.is_none_or(|t| t.elapsed() >= Duration::from_secs(1)) {
            station.greet(targets);
            last_greet = Some(Instant::now());
        }
        station.pump(REFRESH);
        let statuses = station.latest(targets);
        let result = if cli.json {
            writeln!(stdout, "{}", json!({ "simulators": statuses }))
        } else {
            let mut text = String::new();
            if printed > 0 {
                // Back to the first line of the previous refresh.
                text.push_str(&format!("\x1b[{}A", statuses.len()));
            }
            for s in &statuses {
                text.push_str("\x1b[2K");
                text.push_str(&watch_line(s));
                text.push('\n');
            }
            stdout.write_all(text.as_bytes())
        };
        if result.and_then(|()| stdout.flush()).is_err() {
            return EXIT_OTHER;
        }
        printed += 1;
        if count.is_some_and(|n| printed >= n) {
            let all_heard = statuses.iter().all(|s| s.heard);
            return if all_heard { EXIT_OK } else { EXIT_NO_ANSWER };
        }
    }
}
