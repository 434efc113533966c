//! `sim-backend`: the simulated rig on the command line.

mod campaign_cli;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use sim_backend::reel::bench::BenchTransport;
use sim_backend::runner::reel_bench::{BenchSummary, run_reel_bench};
use sim_backend::runner::{run_scenario, summary::Summary};
use sim_backend::serve::{Serve, ServeOptions, ServeSummary, VisionInLoop, hil};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;

/// The simulated formation-flying testbed.
///
/// Runs the unmodified on-board flight software against a simulated rig: rigid bodies on the
/// 3 m x 5 m air-bearing floor, eight thrusters per simulator with their valve delays, a fibre-
/// optic gyro and the overhead camera's position fixes, each with its noise model from the rig
/// file. In lockstep the simulation drives the flight software's clock, so runs are much faster
/// than real time and repeat bit for bit for the same seed.
#[derive(Debug, Parser)]
#[command(version, about, long_about)]
struct Cli {
    /// Log filter for diagnostics on stderr (e.g. `info`, `sim_backend=debug`).
    #[arg(long, global = true, default_value = "warn", env = "TESTBED_LOG")]
    log: String,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Campaigns: many lockstep runs of a scenario with varied rig, scenario and gains values
    /// (Monte Carlo, grids, gain sweeps), on this machine's cores or as a Slurm array job,
    /// with the same run table either way (docs/campaigns.md).
    Campaign {
        #[command(subcommand)]
        action: campaign_cli::CampaignCommand,
    },
    /// Run a scenario in lockstep with the flight software in-process.
    ///
    /// Writes into the output directory: summary.json (the figures the run is judged by),
    /// log.mcap (truth, estimates, commands and valve edges, with the full configuration
    /// attached; opens in Foxglove Studio or PlotJuggler) and PNG plots of tracking error,
    /// thruster activity and the path on the floor.
    ///
    /// A scenario with [deployment] (configs/scenarios/floor-deploy-2.toml) flies the three
    /// tethered simulators through the planned deployment, then the other deployment kind on
    /// the same floor for comparison; summary.json gains `formation` and
    /// `formation_comparison`, and the plots show the trajectory, theta, the errors, tension
    /// against its command, thrust and the Deployment I versus II comparison
    /// (docs/formation.md). A scenario with [reel_bench] runs the reel bench.
    Run {
        /// The scenario file, e.g. configs/scenarios/station-keep.toml.
        scenario: PathBuf,
        /// Output directory (created if missing; existing files are overwritten).
        #[arg(long, short)]
        out: PathBuf,
        /// Override the scenario's seed.
        #[arg(long)]
        seed: Option<u64>,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
        /// For a reel bench scenario: drive the reel twin in process (lockstep), or run the
        /// real Modbus RTU driver over a pseudo-terminal against the served twin, in real time.
        #[arg(long, value_enum, default_value_t = ReelLink::InProcess)]
        reel_link: ReelLink,
    },
    /// Relay (Astrom-Hagglund) auto-tuning of the reel's tension loop or the attitude loop,
    /// in lockstep on the simulated rig (docs/tuning.md "Relay auto-tuning").
    ///
    /// `reel`: the reel twin on the bench spring (configs/scenarios/reel-bench.toml), the
    /// tension loop held at a set-point with the given gains; then a relay on the speed loop
    /// (motor B at the measured load +- d by the sign of the speed error: `[reel.speed]` kp,
    /// ki, which also set the tension loop's speed governor), and one on the tension loop
    /// (motor B at the feed-forward +- d by the sign of the tension error: `[reel.tension]`
    /// kp, ki, drum damping). The tension kp is held to `loop_gain_limit` x the drum radius
    /// (the floor's stiff lines), the tension derivative stays off and the rule's derivative
    /// becomes drum damping. `attitude`: one simulator holding its pose (station-keep), the
    /// relay flown on the flight software's attitude cycles around the closed rate loop (the
    /// gains' kd kept), through allocation, PWM and the valves: `[attitude]` kp, ki, kd, with
    /// kp held so that a `design_step_deg` step saturating the thrusters does not overshoot.
    /// The relays' amplitudes, hysteresis, allowed excursions, timing and the bounds are in
    /// configs/autotune.toml; leaving an excursion aborts the experiment (the reel into its
    /// safe state, the simulator into SafeHold) and nothing is proposed.
    ///
    /// Prints and writes <out>/autotune.json (the ultimate gain and period, the rule, its
    /// gains and the proposal), <out>/gains-proposed.toml (the input gains file with only the
    /// tuned keys changed, comments and layout kept), <out>/relay_<loop>.png and the relays'
    /// records (relay_record*.csv: time, error, actuator). The file is a
    /// proposal for the operator to accept or reject; `--accept` writes it over the input.
    Autotune {
        /// The loop to tune.
        #[arg(value_enum)]
        tuned_loop: AutotuneLoop,
        /// The gains file to start from (its gains fly the hold before the relay).
        #[arg(long)]
        gains: PathBuf,
        /// The tuning rule: zn (Ziegler-Nichols PID), zn-pi, tl (Tyreus-Luyben PID) or pi
        /// (a conservative PI).
        #[arg(long, default_value = "tl")]
        rule: tuning::rules::Rule,
        /// Output directory (created if missing).
        #[arg(long, short)]
        out: PathBuf,
        /// The experiments' settings.
        #[arg(long, default_value = "configs/autotune.toml")]
        config: PathBuf,
        /// Override the experiment scenario's seed.
        #[arg(long)]
        seed: Option<u64>,
        /// Write the proposed gains over the input file (after the proposal loads cleanly).
        #[arg(long)]
        accept: bool,
        /// Fly the proposal before accepting it: `reel` runs the reel bench
        /// (configs/scenarios/reel-bench.toml: the 0.5 -> 2.0 N step's overshoot and
        /// settling), `attitude` a 30 degree heading step from the hold (overshoot, 2 %
        /// settling). The figures are printed and added to autotune.json as `check`.
        #[arg(long)]
        check: bool,
    },
    /// Serve the simulated rig in real time to `firmware-host fly` processes (real-time HIL).
    ///
    /// Writes <dir>/onboard-sim<N>.toml per simulator (the gyro's pseudo-terminal, the valve
    /// channel's socket, the ground station's address; the scenario's hold or slew, or for a
    /// deployment its profile-sim<N>.csv and its reel's pseudo-terminal) for
    /// `firmware-host fly --onboard <dir>/onboard-sim<N>.toml`, runs the plant in real time
    /// for the duration, then judges the run with the flight logs found in <dir>/sim<N> and
    /// writes <dir>/summary.json with a `realtime` object (docs/realtime-hil.md). A
    /// deployment's programs must start together: give --start-in-s and pass the printed
    /// instant to each `fly --start-at`.
    Serve {
        /// The scenario file, e.g. configs/scenarios/station-keep.toml.
        scenario: PathBuf,
        /// The run directory (created if missing).
        #[arg(long)]
        dir: PathBuf,
        /// Run this long instead of the scenario's duration, s.
        #[arg(long)]
        duration_s: Option<f64>,
        /// SCHED_FIFO priority of the on-board control thread (0: normal scheduler).
        #[arg(long, default_value_t = 0)]
        control_priority: u8,
        /// SCHED_FIFO priority of the on-board PWM thread (0: normal scheduler).
        #[arg(long, default_value_t = 0)]
        pwm_priority: u8,
        /// SCHED_FIFO priority of the served reels' Modbus threads (0: normal scheduler;
        /// default: the on-board reel loop's, rig.toml [reel] loop_rt_priority).
        #[arg(long)]
        reel_priority: Option<u8>,
        /// SCHED_FIFO priority of serve's plant loop (0: normal scheduler).
        #[arg(long, default_value_t = 0)]
        plant_priority: u8,
        /// Start the plant this long from now, s, frozen until then (printed as the instant
        /// for `fly --start-at`); without it the plant starts at once.
        #[arg(long)]
        start_in_s: Option<f64>,
        /// Scale every served thruster's true thrust by this (e.g. 0.9: thrusts 10 % weak), a
        /// plant deviation the flight software does not know: its on-board files, rig, gains
        /// and profiles are the scenario's. Above 0, at most 2; recorded in summary.json's
        /// `realtime.plant_thrust_scale`.
        #[arg(long)]
        plant_thrust_scale: Option<f64>,
        /// A faults file (`[[faults]]` tables, the schema of a scenario's own; see
        /// docs/fault-injection.md), injected in addition to the scenario's `[[faults]]`.
        #[arg(long)]
        faults: Option<PathBuf>,
        #[command(flatten)]
        vision: VisionArgs,
    },
    /// A whole real-time HIL run: serve, plus `firmware-host fly` as its own process per
    /// simulator, all given the same start instant, stopped with SIGTERM at the end.
    ///
    /// One simulator (station-keep, slew) or a tethered deployment of three (floor-deploy-2,
    /// each program running its reel over a served Modbus link). Leaves in the output
    /// directory summary.json (judged as lockstep is, with the flight logs' overruns, wake-up
    /// and PWM edge lateness merged into `realtime`), fly-sim<N>.log (each fly's stderr),
    /// fly-sim<N>.pid, onboard-sim<N>.toml and sim<N>/flight-*.mcap. Serve logs to this
    /// command's stderr.
    Hil {
        /// The scenario file.
        scenario: PathBuf,
        /// Output directory (created if missing).
        #[arg(long, short)]
        out: PathBuf,
        /// The on-board program (default: the `firmware-host` next to this executable).
        #[arg(long)]
        firmware: Option<PathBuf>,
        /// Run this long instead of the scenario's duration, s.
        #[arg(long)]
        duration_s: Option<f64>,
        /// Start the flight software this long after serve, s (serve up first, as by hand).
        #[arg(long, default_value_t = 0.0)]
        fly_after_s: f64,
        /// Start as the operator does: the programs are launched --stagger-s apart and wait
        /// in Standby; once all are, they are armed with groundctl's library (the arm check
        /// included) and started --start-in-s ahead on the ground station's clock, as
        /// `groundctl start --at +<s>s` does. Single simulators only; needs signing.
        #[arg(long)]
        operator: bool,
        /// With --operator: between one program's launch and the next, s.
        #[arg(long, default_value_t = 2.0, requires = "operator")]
        stagger_s: f64,
        /// With --operator: the start instant this far ahead of the start command, s.
        #[arg(long, default_value_t = 3.0, requires = "operator")]
        start_in_s: f64,
        /// SCHED_FIFO priority of the on-board control thread (0: normal scheduler).
        #[arg(long, default_value_t = 0)]
        control_priority: u8,
        /// SCHED_FIFO priority of the on-board PWM thread (0: normal scheduler).
        #[arg(long, default_value_t = 0)]
        pwm_priority: u8,
        /// SCHED_FIFO priority of the served reels' Modbus threads (0: normal scheduler;
        /// default: the on-board reel loop's, rig.toml [reel] loop_rt_priority).
        #[arg(long)]
        reel_priority: Option<u8>,
        /// SCHED_FIFO priority of serve's plant loop (0: normal scheduler).
        #[arg(long, default_value_t = 0)]
        plant_priority: u8,
        /// Scale every served thruster's true thrust by this (e.g. 0.9: thrusts 10 % weak), a
        /// plant deviation the flight software does not know: its on-board files, rig, gains
        /// and profiles are the scenario's. Above 0, at most 2; recorded in summary.json's
        /// `realtime.plant_thrust_scale`.
        #[arg(long)]
        plant_thrust_scale: Option<f64>,
        /// A faults file (`[[faults]]` tables, the schema of a scenario's own; see
        /// docs/fault-injection.md), injected in addition to the scenario's `[[faults]]`.
        #[arg(long)]
        faults: Option<PathBuf>,
        #[command(flatten)]
        vision: VisionArgs,
        /// The vision service with --vision (default: the `vision` next to this executable).
        #[arg(long)]
        vision_program: Option<PathBuf>,
    },
    /// Compare a floor run's on-board flight logs with the same scenario flown in lockstep
    /// from the logged initial state (docs/compare.md).
    ///
    /// Takes the logs of a formation run (a HIL run directory with sim1..3, directories of
    /// logs, or the flight-*.mcap files themselves: on the rig there is nothing else), checks
    /// they are one run's and have what the simulation needs (every simulator's log, cycle
    /// records, the rig, gains, on-board file and profile attachments), and finds the
    /// scenario the profiles were planned from unless --scenario is given. Each body starts
    /// off its slot as its first Running estimate was off its reference (carried back to
    /// the profile's start); the rest (the spin, the lines, the reels, the noise) is the
    /// scenario's, as the programs' profiles say. The estimator's floor-acceleration hold is
    /// lengthened so the simulation releases it when the flight did (a HIL flight's first
    /// fix comes about 0.5 s later than the simulation's). The simulation flies as long as
    /// the shortest log, at the scenario's seed, then at each --spread-seeds seed.
    ///
    /// Compared, as each program saw it (a floor run has no truth), at every Running cycle:
    /// the estimates' position, theta (against the profile, Eq. 37), heading, the reel's
    /// measured tension, the delivered thrust (mean over 20 cycles), its impulse and net
    /// impulse (floor frame) since the start, the tracking error against the profile, the
    /// on-board floor-acceleration estimate, and the position while the floor acceleration
    /// is still held at zero.
    /// Each difference's RMS, max and mean, pooled over the simulators, is set beside the
    /// spread (the largest of the same figures over every pair of the spread seeds' runs)
    /// and flagged where it is above it.
    ///
    /// Writes into --out: compare.md, compare.csv, compare.json (the table, the initial
    /// state, every spread pair), summary.json (the simulation's figures, as `run` writes
    /// them), compare_trajectory.png, compare_theta.png, compare_tension.png,
    /// compare_thrust.png, compare_floor_accel.png, simulation/ (its log.mcap and plots) and
    /// spread/seed-<N>/.
    Compare {
        /// The flight logs: a HIL run directory, directories of logs, or .mcap files.
        #[arg(required = true)]
        logs: Vec<PathBuf>,
        /// The scenario the run flew (default: the one its profiles name, looked for as
        /// <rig dir>/scenarios/<name>.toml and configs/scenarios/<name>.toml).
        #[arg(long)]
        scenario: Option<PathBuf>,
        /// Output directory (default: <first input>/compare, or ./compare for files).
        #[arg(long, short)]
        out: Option<PathBuf>,
        /// The seeds of the lockstep runs whose pairwise differences make the spread: a range
        /// `21-24` or a list `21,22,23`.
        #[arg(long, default_value = "21-24")]
        spread_seeds: String,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Validate a scenario with its rig and gains files and say what it would run.
    Check {
        /// The scenario file.
        scenario: PathBuf,
    },
}

/// The real vision service in the loop.
#[derive(Clone, Debug, clap::Args)]
struct VisionArgs {
    /// Run the MAVLink links unsigned (by default the run is signed: a fresh key in
    /// <dir>/link.key, mode 0600, named by every on-board file).
    #[arg(long)]
    unsigned: bool,
    /// Render the camera's frames at its frame rate for a `vision run --stream` process,
    /// which then sends the simulators their positions and answers their TIMESYNC, as on the
    /// floor (instead of serve's camera-fix model).
    #[arg(long)]
    vision: bool,
    /// The vision configuration (default: vision.toml beside the scenario's rig.toml).
    #[arg(long, requires = "vision")]
    vision_config: Option<PathBuf>,
}

impl VisionArgs {
    fn in_loop(&self, loaded: &testbed_config::LoadedScenario) -> Option<VisionInLoop> {
        if !self.vision {
            return None;
        }
        let config = self.vision_config.clone().unwrap_or_else(|| {
            loaded
                .sources
                .iter()
                .find(|s| s.path.file_name().is_some_and(|n| n == "rig.toml"))
                .and_then(|s| s.path.parent())
                .map_or_else(
                    || PathBuf::from("configs/vision.toml"),
                    |d| d.join("vision.toml"),
                )
        });
        Some(VisionInLoop {
            config,
            settings: Default::default(),
        })
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum AutotuneLoop {
    /// The reel's outer tension loop.
    Reel,
    /// The attitude loop.
    Attitude,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum ReelLink {
    InProcess,
    Pty,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_new(&cli.log)
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    match execute(cli.command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn execute(command: Command) -> Result<()> {
    match command {
        Command::Campaign { action } => campaign_cli::execute(action),
        Command::Autotune {
            tuned_loop,
            gains,
            rule,
            out,
            config,
            seed,
            accept,
            check,
        } => {
            use sim_backend::autotune::{AutotuneOptions, TunedLoop, run_autotune};
            let output = run_autotune(&AutotuneOptions {
                check,
                tuned_loop: match tuned_loop {
                    AutotuneLoop::Reel => TunedLoop::Reel,
                    AutotuneLoop::Attitude => TunedLoop::Attitude,
                },
                gains: gains.clone(),
                config,
                rule,
                out_dir: out,
                seed,
            })
            .context("relay auto-tuning")?;
            println!("{}", serde_json::to_string_pretty(&output.report)?);
            for f in &output.files {
                println!("  wrote {}", f.display());
            }
            if accept {
                std::fs::copy(&output.proposed_gains, &gains)
                    .with_context(|| format!("writing {}", gains.display()))?;
                println!("  accepted: wrote the proposal over {}", gains.display());
            } else {
                println!(
                    "  proposal only: review {} (or rerun with --accept)",
                    output.proposed_gains.display()
                );
            }
            Ok(())
        }
        Command::Serve {
            scenario,
            dir,
            duration_s,
            control_priority,
            pwm_priority,
            reel_priority,
            plant_priority,
            start_in_s,
            plant_thrust_scale,
            faults,
            vision,
        } => {
            let loaded = load_with_faults(&scenario, faults.as_deref())?;
            let start_at = start_in_s
                .map(|s| {
                    std::time::Duration::try_from_secs_f64(s)
                        .map(|d| std::time::SystemTime::now() + d)
                        .context("--start-in-s must be a non-negative number of seconds")
                })
                .transpose()?;
            let serve = Serve::prepare(
                &loaded,
                ServeOptions {
                    dir: dir.clone(),
                    duration_s,
                    control_priority,
                    pwm_priority,
                    reel_priority,
                    plant_priority,
                    start_at,
                    signed: !vision.unsigned,
                    operator: false,
                    vision: vision.in_loop(&loaded),
                    plant_thrust_scale,
                },
            )?;
            if let Some(v) = serve.vision_launch() {
                let args: Vec<String> = v
                    .args()
                    .iter()
                    .map(|a| a.to_string_lossy().into_owned())
                    .collect();
                println!("vision: vision {}", args.join(" "));
            }
            let start_flag = start_at
                .map(|t| format!(" --start-at {:.6}", hil::unix_seconds(t)))
                .unwrap_or_default();
            for sim in serve.simulators() {
                println!(
                    "simulator {}: firmware-host fly --onboard {}{start_flag}",
                    sim.id,
                    sim.onboard_file.display()
                );
            }
            let stop = AtomicBool::new(false);
            let served = serve.run(&stop)?;
            let logs: Vec<_> = served
                .log_dirs()
                .iter()
                .map(|(id, log_dir)| {
                    (
                        *id,
                        hil::read_flight_log(*id, log_dir, loaded.rig.cycle_s()).1,
                    )
                })
                .collect();
            let served = served.judge(&logs);
            let path = served.write(&serve_dir(&dir))?;
            print_summary(&served.summary);
            print_realtime(&served);
            println!("  wrote {}", path.display());
            kept_up(&served)
        }
        Command::Hil {
            scenario,
            out,
            firmware,
            duration_s,
            fly_after_s,
            operator,
            stagger_s,
            start_in_s,
            control_priority,
            pwm_priority,
            reel_priority,
            plant_priority,
            plant_thrust_scale,
            faults,
            vision,
            vision_program,
        } => {
            let loaded = load_with_faults(&scenario, faults.as_deref())?;
            let vision_in_loop = vision.in_loop(&loaded);
            let vision_program = match &vision_in_loop {
                Some(_) => {
                    let program = vision_program.or_else(hil::default_vision).context(
                        "no --vision-program given and no executable path to look next to",
                    )?;
                    anyhow::ensure!(
                        program.is_file(),
                        "{} not found: build it (cargo build -p vision) or pass --vision-program",
                        program.display()
                    );
                    Some(program)
                }
                None => None,
            };
            let firmware = firmware
                .or_else(hil::default_firmware)
                .context("no --firmware given and no executable path to look next to")?;
            anyhow::ensure!(
                firmware.is_file(),
                "{} not found: build it (cargo build -p firmware-host) or pass --firmware",
                firmware.display()
            );
            let seconds = |s: f64, flag: &str| {
                std::time::Duration::try_from_secs_f64(s)
                    .with_context(|| format!("{flag} must be a non-negative number of seconds"))
            };
            let operator = if operator {
                Some(hil::OperatorStart {
                    stagger: seconds(stagger_s, "--stagger-s")?,
                    start_in: seconds(start_in_s, "--start-in-s")?,
                })
            } else {
                None
            };
            let served = hil::run_with(
                &loaded,
                ServeOptions {
                    dir: out.clone(),
                    duration_s,
                    control_priority,
                    pwm_priority,
                    reel_priority,
                    plant_priority,
                    start_at: None,
                    signed: !vision.unsigned,
                    operator: operator.is_some(),
                    vision: vision_in_loop,
                    plant_thrust_scale,
                },
                &hil::HilPrograms {
                    firmware,
                    vision: vision_program,
                },
                seconds(fly_after_s, "--fly-after-s")?,
                operator,
            )?;
            print_summary(&served.summary);
            print_realtime(&served);
            println!("  wrote {}", out.join("summary.json").display());
            kept_up(&served)
        }
        Command::Compare {
            logs,
            scenario,
            out,
            spread_seeds,
            quiet,
        } => {
            use sim_backend::compare::{CompareOptions, compare, markdown, parse_seeds};
            let out = out.unwrap_or_else(|| match logs.first() {
                Some(d) if d.is_dir() => d.join("compare"),
                _ => PathBuf::from("compare"),
            });
            let options = CompareOptions {
                inputs: logs,
                scenario,
                out,
                spread_seeds: parse_seeds(&spread_seeds)?,
            };
            let bar = if quiet {
                ProgressBar::hidden()
            } else {
                ProgressBar::new(1000)
            };
            bar.set_style(
                ProgressStyle::with_template("{msg} [{bar:40}] {percent:>3}%, {elapsed} elapsed")
                    .unwrap_or_else(|_| ProgressStyle::default_bar())
                    .progress_chars("=> "),
            );
            let output = compare(&options, &mut |stage, f| {
                bar.set_message(stage.to_string());
                bar.set_position((f * 1000.0) as u64);
            })?;
            bar.finish_and_clear();
            print!("{}", markdown(&output.comparison));
            for f in &output.files {
                println!("  wrote {}", f.display());
            }
            Ok(())
        }
        Command::Check { scenario } => {
            let loaded = testbed_config::load_scenario(&scenario)?;
            let s = &loaded.scenario;
            println!(
                "{}: valid. {} simulator(s), {} s at a {} ms cycle, seed {}.",
                scenario.display(),
                s.simulators.len(),
                s.duration_s,
                loaded.rig.timing.control_cycle_ms,
                s.seed
            );
            for src in &loaded.sources {
                println!("  read {}", src.path.display());
            }
            for f in &s.faults {
                println!(
                    "  fault {} on simulator {} at {} s{}",
                    f.kind,
                    f.simulator,
                    f.at_s,
                    f.for_s.map(|d| format!(" for {d} s")).unwrap_or_default()
                );
            }
            for p in s.faults_unsupported_in(testbed_config::FaultRunner::Lockstep) {
                println!("  `run` (lockstep) would refuse {p}");
            }
            Ok(())
        }
        Command::Run {
            scenario,
            out,
            seed,
            quiet,
            reel_link,
        } => {
            let mut loaded = testbed_config::load_scenario(&scenario)?;
            if let Some(seed) = seed {
                loaded.scenario.seed = seed;
            }
            let bar = if quiet {
                ProgressBar::hidden()
            } else {
                ProgressBar::new(1000)
            };
            bar.set_style(
                ProgressStyle::with_template(
                    "{msg} [{bar:40}] {percent:>3}% sim time, {elapsed} elapsed",
                )
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
            );
            if loaded.scenario.reel_bench.is_some() {
                let transport = match reel_link {
                    ReelLink::InProcess => BenchTransport::InProcess,
                    ReelLink::Pty => BenchTransport::Pty,
                };
                bar.set_message(format!(
                    "{} (reel link {reel_link:?})",
                    loaded.scenario.name
                ));
                let output = run_reel_bench(&loaded, transport, &out, &mut |f| {
                    bar.set_position((f * 1000.0) as u64)
                })
                .with_context(|| format!("running {}", scenario.display()))?;
                bar.finish_and_clear();
                print_bench(&output.summary);
                for f in &output.files {
                    println!("  wrote {}", f.display());
                }
                return Ok(());
            }
            bar.set_message(format!("{} (lockstep)", loaded.scenario.name));
            let output = run_scenario(&loaded, &out, &mut |f| {
                bar.set_position((f * 1000.0) as u64)
            })
            .with_context(|| format!("running {}", scenario.display()))?;
            bar.finish_and_clear();
            print_summary(&output.summary);
            for f in &output.files {
                println!("  wrote {}", f.display());
            }
            Ok(())
        }
    }
}

/// The scenario, with the faults of `faults` (a faults file) added to its own.
fn load_with_faults(
    scenario: &std::path::Path,
    faults: Option<&std::path::Path>,
) -> Result<testbed_config::LoadedScenario> {
    let mut loaded = testbed_config::load_scenario(scenario)?;
    if let Some(path) = faults {
        let more = testbed_config::load_faults(path, &loaded.scenario)?;
        loaded.scenario.faults.extend(more);
    }
    Ok(loaded)
}

fn serve_dir(dir: &std::path::Path) -> PathBuf {
    std::path::absolute(dir).unwrap_or_else(|_| dir.to_path_buf())
}

/// A run whose plant fell behind real time is written but fails.
fn kept_up(s: &ServeSummary) -> Result<()> {
    match s.realtime.fell_behind_at_s {
        Some(t) => anyhow::bail!(
            "the plant fell more than {} s behind real time at {t:.3} s of plant time; the \
             run stopped there and its figures are not a flight's",
            sim_backend::serve::MAX_PLANT_BEHIND.as_secs_f64()
        ),
        None => Ok(()),
    }
}

fn print_realtime(s: &ServeSummary) {
    let r = &s.realtime;
    let l = &r.links;
    println!(
        "  real time: {} steps, {} late (max {:.2} ms); {} watchdog cut(s); valve channel {} messages, {} malformed, {} late edges; {} fixes sent, {} TIMESYNC answered; {} gyro samples, {} dropped",
        r.steps,
        r.late_steps,
        r.max_step_lateness_ms,
        r.watchdog_cuts,
        l.valve_messages,
        l.valve_malformed,
        l.valve_edges_late,
        l.fixes_sent,
        l.timesync_answered,
        l.gyro_samples_sent,
        l.gyro_write_drops
    );
    if let Some(c) = &r.camera {
        println!(
            "  camera: {} frames captured at {} Hz, {} sent to vision, {} dropped (render behind {}, client behind {}, no client {}); render {:.1} ms mean, {:.1} ms max; vision {}",
            c.frames_captured,
            c.frame_rate_hz,
            c.frames_sent,
            c.dropped_render_behind + c.dropped_client_behind + c.dropped_no_client,
            c.dropped_render_behind,
            c.dropped_client_behind,
            c.dropped_no_client,
            c.render_ms_mean,
            c.render_ms_max,
            r.vision_exit
                .as_deref()
                .unwrap_or("not started by this command")
        );
    }
    if l.reel_requests > 0 {
        println!(
            "  served reels: {} Modbus requests, {} with a bad CRC",
            l.reel_requests, l.reel_bad_requests
        );
    }
    for f in &r.faults {
        let d = f.detection.clone().unwrap_or_default();
        let ms = |v: Option<f64>| v.map_or("-".to_string(), |s| format!("{:.0} ms", s * 1e3));
        println!(
            "  fault {} on simulator {}: asked at {:.3} s, injected at {}, undone at {}{}; safe after {} ({}), valves closed for good after {}, watchdog cut after {}",
            f.kind,
            f.simulator,
            f.at_s,
            f.injected_at_s
                .map_or("never".into(), |t| format!("{t:.3} s")),
            f.undone_at_s
                .map_or("never".into(), |t| format!("{t:.3} s")),
            f.error
                .as_ref()
                .map(|e| format!(" ({e})"))
                .unwrap_or_default(),
            ms(d.detected_after_s),
            d.reason.as_deref().unwrap_or("-"),
            ms(d.valves_closed_after_s),
            ms(d.watchdog_cut_after_s),
        );
    }
    for o in &r.onboard {
        println!(
            "  simulator {} on board: {} cycles, {} fixes used, {} missed deadlines (largest gap {:.1} ms), wake-up lateness p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms, PWM edge lateness p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms; exit {}",
            o.simulator,
            o.cycles,
            o.fixes_used,
            o.missed_deadlines,
            o.max_cycle_gap_ms,
            o.wake_late_p50_ms,
            o.wake_late_p99_ms,
            o.wake_late_max_ms,
            o.edge_lateness_p50_ms,
            o.edge_lateness_p99_ms,
            o.edge_lateness_max_ms,
            o.exit
        );
    }
}

fn print_bench(s: &BenchSummary) {
    println!(
        "{} over the {} reel link: {:.1} s in {:.2} s",
        s.scenario, s.transport, s.sim_time_s, s.wall_time_s
    );
    for sim in &s.simulators {
        let r = &sim.reel;
        println!(
            "  simulator {}: step overshoot {:.1} %, settles in {:.3} s; profile rms error {:.4} N; min inner tension {:.3} N; {} slack event(s); {} link error(s)",
            sim.id,
            r.step_overshoot_pct,
            r.step_settle_s,
            r.profile_rms_err_n,
            r.min_inner_tension_n,
            r.slack_events,
            r.link_errors
        );
    }
}

fn print_summary(s: &Summary) {
    println!(
        "{}: {:.1} s simulated in {:.3} s ({:.0}x real time), {} cycles, {} overruns",
        s.scenario, s.sim_time_s, s.wall_time_s, s.speedup, s.cycles, s.overruns
    );
    for sim in &s.simulators {
        println!(
            "  simulator {}: position error rms {:.2} mm, max {:.2} mm; heading error rms {:.3} deg, max {:.3} deg",
            sim.id,
            sim.pos_err_rms_m * 1e3,
            sim.pos_err_max_m * 1e3,
            sim.heading_err_rms_rad.to_degrees(),
            sim.heading_err_max_rad.to_degrees()
        );
        println!(
            "               final {:.2} mm / {:.3} deg; at target from {}; valves open {:.1} s, impulse {:.1} N s, {:.2} % of the tank; {} floor contacts{}",
            sim.final_pos_err_m * 1e3,
            sim.final_heading_err_rad.to_degrees(),
            sim.target_reached_s
                .map(|t| format!("{t:.1} s"))
                .unwrap_or_else(|| "never".into()),
            sim.valve_open_s,
            sim.impulse_n_s,
            sim.air_used_fraction * 100.0,
            sim.floor_contacts,
            sim.safe_mode
                .as_ref()
                .map(|r| format!("; SAFE MODE: {r}"))
                .unwrap_or_default()
        );
    }
    if let Some(f) = &s.formation {
        println!(
            "  deployment {}: theta rms {:.4} rad, position rms {:.2} mm while deploying, tension against the reel's set-point rms {:.4} N, against the profile {:.4} N; {} slack event(s); final radius {:.3} m",
            f.deployment,
            f.theta_err_rms_rad,
            f.pos_err_rms_m * 1e3,
            f.tension_err_rms_n,
            f.tension_err_vs_profile_rms_n,
            f.slack_events,
            f.final_radius_m
        );
    }
}
