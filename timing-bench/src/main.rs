//! timing-bench: the real flight loop and PWM thread beside cyclictest, at the same 60 ms
//! interval and SCHED_FIFO priority, idle and then with one core loaded. See docs/timing.md.

mod cyclictest;
mod flight;
mod hist;
mod load;
mod plot;

use anyhow::{Context, Result};
use clap::Parser;
use cyclictest::CyclictestRun;
use firmware_host::hw::realtime::{RealtimeSettings, apply_process};
use flight::{Live, LoopPlan, LoopResult, ThreadSched};
use hist::{Histogram, Summary};
use load::{Load, LoadTool};
use serde::Serialize;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// Bound of the idle phase: the loop's p99 wake-up latency over cyclictest's.
const IDLE_P99_RATIO_MAX: f64 = 1.5;
/// Bound of the idle phase: the loop's worst wake-up latency over cyclictest's.
const IDLE_MAX_RATIO_MAX: f64 = 2.0;
/// A phase counts only if the loop flew Active (not Safe) for at least this share of it.
const ACTIVE_SHARE_MIN: f64 = 0.95;

/// Wake-up latency of the flight loop (real FlightLoop, MonotonicClock, PwmExecutor)
/// beside cyclictest at the same interval and priority: one idle phase, then one with a
/// core loaded. Writes report.json and timing.png; exits 2 when a bound of the issue fails.
#[derive(Debug, Parser)]
#[command(name = "timing-bench", version)]
struct Args {
    /// Length of each phase, s (the loop and cyclictest run this many 60 ms cycles).
    #[arg(long, default_value_t = 120, value_parser = clap::value_parser!(u64).range(1..))]
    phase_s: u64,
    /// SCHED_FIFO priority of the loop thread and of cyclictest's thread (1..=98).
    #[arg(long, default_value_t = 80, value_parser = clap::value_parser!(u8).range(1..=98))]
    priority: u8,
    /// SCHED_FIFO priority of the PWM thread [default: --priority + 1, as on board the
    /// edges preempt the control computation].
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=99))]
    pwm_priority: Option<u8>,
    /// Run without SCHED_FIFO (to see the difference; cyclictest still gets --priority).
    #[arg(long)]
    no_fifo: bool,
    /// Output directory for report.json and timing.png.
    #[arg(long, default_value = "out/timing")]
    out: PathBuf,
    /// Histogram limit, µs (1 µs bins; later wake-ups count as overflow, the max is exact).
    #[arg(long, default_value_t = 5000, value_parser = clap::value_parser!(u64).range(10..=1_000_000))]
    hist_max_us: u64,
    /// The load of the loaded phase: stress-ng --cpu 1 if present, or a busy-looping child.
    #[arg(long, value_enum, default_value_t = LoadTool::Auto)]
    load: LoadTool,
    /// Only the idle phase.
    #[arg(long)]
    idle_only: bool,
    /// Seconds between progress lines.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..))]
    progress_s: u64,
    /// The rig file (the cycle time and the valve deadman come from it).
    #[arg(long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/rig.toml"))]
    rig: PathBuf,
    /// The gains file.
    #[arg(long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/gains.toml"))]
    gains: PathBuf,
    /// The simulator flown [default: the first of the rig file].
    #[arg(long)]
    simulator: Option<u8>,
    /// The cyclictest program.
    #[arg(long, default_value = "cyclictest")]
    cyclictest: String,
    /// Internal: busy-loop for this many seconds (the load child of `--load spin`).
    #[arg(long, hide = true)]
    spin_s: Option<u64>,
}

#[derive(Debug, Serialize)]
struct Side {
    #[serde(flatten)]
    summary: Summary,
    /// Exact worst wake-up, ns (cyclictest: its µs figure times 1000).
    max_ns: u64,
    /// Which wake-up (0 = first) was the worst; the loop only.
    #[serde(skip_serializing_if = "Option::is_none")]
    worst_wake: Option<u64>,
    /// Non-empty bins, `[µs, count]`.
    histogram: Vec<(u64, u64)>,
}

impl Side {
    fn of(h: &Histogram) -> Side {
        Side {
            summary: h.summary(),
            max_ns: h.max_ns(),
            worst_wake: None,
            histogram: h.nonzero(),
        }
    }
}

#[derive(Debug, Serialize)]
struct Ratios {
    p50: Option<f64>,
    p99: Option<f64>,
    max: Option<f64>,
}

fn ratio(a: u64, b: u64) -> Option<f64> {
    (b > 0).then(|| a as f64 / b as f64)
}

#[derive(Debug, Serialize)]
struct PwmFigures {
    schedules: u64,
    edges: u64,
    mean_edge_lateness_us: f64,
    max_edge_lateness_us: f64,
    deadman_trips: u64,
    write_failures: u64,
    line_writes: u64,
}

#[derive(Debug, Serialize)]
struct Missed {
    overruns: u64,
    skipped_deadlines: u64,
    total: u64,
}

#[derive(Debug, Serialize)]
struct Flight {
    cycles: u64,
    active_cycles: u64,
    firing_cycles: u64,
    safe_reason: Option<String>,
}

#[derive(Debug, Serialize)]
struct Check {
    name: String,
    pass: bool,
}

#[derive(Debug, Serialize)]
struct LoadFigures {
    command: String,
    /// CPU time the load used, s, and over the phase's wall time (1.0 = one core).
    cpu_s: f64,
    cores: f64,
}

#[derive(Debug, Serialize)]
struct Phase {
    name: String,
    wall_s: f64,
    /// What the whole machine did during the phase (other builds, the hypervisor).
    cpu: Option<CpuShares>,
    load: Option<LoadFigures>,
    cyclictest_command: String,
    flight_loop: Side,
    cyclictest: Side,
    /// Loop figure over cyclictest's.
    ratio: Ratios,
    pwm: PwmFigures,
    missed: Missed,
    flight: Flight,
    threads: Vec<ThreadSched>,
    checks: Vec<Check>,
}

#[derive(Debug, Serialize)]
struct Machine {
    host: String,
    kernel: String,
    cpu: String,
    cpus: usize,
    loadavg_at_start: String,
}

#[derive(Debug, Serialize)]
struct Report {
    date_utc: String,
    machine: Machine,
    args: Vec<String>,
    priority: u8,
    pwm_priority: Option<u8>,
    interval_us: u64,
    memory_locked: bool,
    refused: Vec<String>,
    phases: Vec<Phase>,
    pass: bool,
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(true) => std::process::ExitCode::SUCCESS,
        Ok(false) => std::process::ExitCode::from(2),
        Err(e) => {
            eprintln!("timing-bench: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run() -> Result<bool> {
    let args = Args::parse();
    if let Some(s) = args.spin_s {
        load::spin(s);
        return Ok(true);
    }
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();

    let (rig, _) = testbed_config::load_rig(&args.rig)
        .with_context(|| format!("loading {}", args.rig.display()))?;
    let (gains, _) = testbed_config::load_gains(&args.gains)
        .with_context(|| format!("loading {}", args.gains.display()))?;
    let simulator = match args.simulator {
        Some(s) => s,
        None => rig
            .simulators
            .first()
            .map(|s| s.id)
            .context("the rig file names no simulator")?,
    };
    let interval_us = u64::from(rig.timing.control_cycle_ms) * 1000;
    let cycles = (args.phase_s * 1_000_000).div_ceil(interval_us).max(1);
    let nanosleep_flag = cyclictest::probe(&args.cyclictest)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let machine = machine();

    // Locked memory for the whole process, as the on-board program does before it starts
    // any thread; the main thread itself stays on the normal scheduler, so the load child
    // and cyclictest start from it without inheriting SCHED_FIFO.
    let grant = apply_process(&RealtimeSettings {
        priority: None,
        cpu: None,
        lock_memory: true,
    });
    let loop_priority = (!args.no_fifo).then_some(args.priority);
    let pwm_priority = (!args.no_fifo).then(|| {
        args.pwm_priority
            .unwrap_or_else(|| args.priority.saturating_add(1).min(99))
    });
    let mut refused = grant.refused.clone();
    println!(
        "timing-bench: {} s per phase, {} cycles of {} ms; loop SCHED_FIFO {}, PWM {}, \
         cyclictest -p {}; memory {}",
        args.phase_s,
        cycles,
        rig.timing.control_cycle_ms,
        loop_priority.map_or("off".into(), |p| p.to_string()),
        pwm_priority.map_or("off".into(), |p| p.to_string()),
        args.priority,
        if grant.memory_locked {
            "locked"
        } else {
            "NOT locked"
        }
    );
    for r in &grant.refused {
        println!("  refused: {r}");
    }

    let plan = LoopPlan {
        rig,
        gains,
        simulator,
        cycles,
        loop_priority,
        pwm_priority,
        hist_max_us: args.hist_max_us as usize,
    };
    let ct = CyclictestRun {
        program: args.cyclictest.clone(),
        priority: args.priority,
        interval_us,
        loops: cycles,
        hist_max_us: args.hist_max_us as usize,
        nanosleep_flag,
    };

    let mut phases = Vec::new();
    let mut hists = Vec::new();
    let names: &[&str] = if args.idle_only {
        &["idle"]
    } else {
        &["idle", "loaded"]
    };
    for name in names {
        let loaded = *name == "loaded";
        let (phase, loop_hist, ct_hist, loop_refused) = run_phase(name, loaded, &args, &plan, &ct)?;
        for r in loop_refused {
            if !refused.contains(&r) {
                println!("  refused: {r}");
                refused.push(r);
            }
        }
        for r in &phase.threads {
            if r.name == "flight-loop" || r.name == "valve-pwm" {
                println!("  {}: {} {}", r.name, r.policy, r.rt_priority);
            }
        }
        hists.push((name.to_string(), loop_hist, ct_hist));
        phases.push(phase);
    }
    let pass = phases.iter().all(|p| p.checks.iter().all(|c| c.pass));
    let report = Report {
        date_utc: utc_now(),
        machine,
        args: std::env::args().collect(),
        priority: args.priority,
        pwm_priority,
        interval_us,
        memory_locked: grant.memory_locked,
        refused,
        phases,
        pass,
    };
    let json_path = args.out.join("report.json");
    let json = serde_json::to_string_pretty(&report).context("serialising the report")?;
    std::fs::write(&json_path, json).with_context(|| format!("writing {}", json_path.display()))?;
    let png_path = args.out.join("timing.png");
    let panels: Vec<plot::Panel<'_>> = hists
        .iter()
        .map(|(name, l, c)| plot::Panel {
            title: format!("{name}: wake-up latency, 60 ms cycle"),
            flight_loop: l,
            cyclictest: c,
        })
        .collect();
    plot::draw(&png_path, &panels)?;

    print_table(&report);
    println!(
        "wrote {} and {}; {}",
        json_path.display(),
        png_path.display(),
        if pass { "PASS" } else { "FAIL" }
    );
    Ok(pass)
}

fn run_phase(
    name: &str,
    loaded: bool,
    args: &Args,
    plan: &LoopPlan,
    ct: &CyclictestRun,
) -> Result<(Phase, Histogram, Histogram, Vec<String>)> {
    println!("[{name}] starting: {}", ct.command_line());
    let mut load = if loaded {
        let l = Load::start(args.load, args.phase_s + 60)?;
        println!("[{name}] load: {}", l.command);
        // Let the load reach full speed before measuring.
        std::thread::sleep(Duration::from_secs(1));
        Some(l)
    } else {
        None
    };
    let cpu_before = CpuTimes::read();
    let started = Instant::now();
    let child = ct.spawn()?;
    let live = Arc::new(Live::default());
    let handle = flight::spawn_loop(plan.clone(), live.clone())?;
    let every = Duration::from_secs(args.progress_s);
    let mut next_line = started + every;
    while !handle.is_finished() {
        std::thread::sleep(Duration::from_millis(100));
        if Instant::now() >= next_line {
            next_line += every;
            println!(
                "[{name}] {:>4.0} s: {}/{} cycles, loop max {} µs, missed {}",
                started.elapsed().as_secs_f64(),
                live.cycles.load(Ordering::Relaxed),
                plan.cycles,
                live.max_late_ns.load(Ordering::Relaxed) / 1000,
                live.missed.load(Ordering::Relaxed)
            );
        }
    }
    let result: LoopResult = handle
        .join()
        .map_err(|_| anyhow::anyhow!("the loop thread panicked"))??;
    // cyclictest runs as many cycles as the loop and started just before it.
    let ct_hist = cyclictest::finish(child)?;
    let wall_s = started.elapsed().as_secs_f64();
    let cpu = cpu_before.and_then(|b| CpuTimes::read().map(|a| a.shares_since(&b)));
    let load_figures = match load.as_mut() {
        Some(l) => {
            let before_stop = load::children_cpu_s();
            l.stop();
            let cpu_s = load::children_cpu_s() - before_stop;
            Some(LoadFigures {
                command: l.command.clone(),
                cpu_s,
                cores: cpu_s / (wall_s + 1.0),
            })
        }
        None => None,
    };

    let l = result.hist.summary();
    let c = ct_hist.summary();
    let ratios = Ratios {
        p50: ratio(l.p50_us, c.p50_us),
        p99: ratio(l.p99_us, c.p99_us),
        max: ratio(l.max_us, c.max_us),
    };
    let missed = result.overruns + result.skipped;
    let mut checks = vec![Check {
        name: format!(
            "the loop flew Active for >= {:.0}% of the cycles and fired valves",
            ACTIVE_SHARE_MIN * 100.0
        ),
        pass: result.active_cycles as f64 >= ACTIVE_SHARE_MIN * result.cycles as f64
            && result.pwm.edges > 0,
    }];
    if loaded {
        checks.push(Check {
            name: "loaded: no missed cycle".into(),
            pass: missed == 0,
        });
    } else {
        checks.push(Check {
            name: format!("idle: loop p99 <= {IDLE_P99_RATIO_MAX}x cyclictest p99"),
            pass: ratios.p99.is_some_and(|r| r <= IDLE_P99_RATIO_MAX),
        });
        checks.push(Check {
            name: format!("idle: loop max <= {IDLE_MAX_RATIO_MAX}x cyclictest max"),
            pass: ratios.max.is_some_and(|r| r <= IDLE_MAX_RATIO_MAX),
        });
    }
    let pwm = result.pwm;
    let phase = Phase {
        name: name.to_string(),
        wall_s,
        cpu,
        load: load_figures,
        cyclictest_command: ct.command_line(),
        flight_loop: Side {
            worst_wake: Some(result.worst_wake),
            ..Side::of(&result.hist)
        },
        cyclictest: Side::of(&ct_hist),
        ratio: ratios,
        pwm: PwmFigures {
            schedules: pwm.schedules,
            edges: pwm.edges,
            mean_edge_lateness_us: pwm.mean_edge_lateness_ns() / 1e3,
            max_edge_lateness_us: pwm.max_edge_lateness_ns as f64 / 1e3,
            deadman_trips: pwm.deadman_trips,
            write_failures: pwm.write_failures,
            line_writes: result.line_writes,
        },
        missed: Missed {
            overruns: result.overruns,
            skipped_deadlines: result.skipped,
            total: missed,
        },
        flight: Flight {
            cycles: result.cycles,
            active_cycles: result.active_cycles,
            firing_cycles: result.firing_cycles,
            safe_reason: result.safe_reason.clone(),
        },
        threads: result.threads.clone(),
        checks,
    };
    println!("[{name}] done in {wall_s:.1} s");
    Ok((phase, result.hist, ct_hist, result.refused))
}

/// The machine-wide CPU time counters of /proc/stat's `cpu` line, in clock ticks.
#[derive(Clone, Copy, Debug)]
struct CpuTimes {
    busy: u64,
    idle: u64,
    steal: u64,
}

/// Shares of all CPUs' time over a phase (1.0 = every CPU for the whole phase).
#[derive(Debug, Serialize)]
struct CpuShares {
    /// Running anything (this bench, cyclictest, the load, other processes, the kernel).
    busy: f64,
    /// Taken by the hypervisor for other guests while this VM wanted to run.
    steal: f64,
}

impl CpuTimes {
    fn read() -> Option<CpuTimes> {
        let stat = std::fs::read_to_string("/proc/stat").ok()?;
        let line = stat.lines().find(|l| l.starts_with("cpu "))?;
        let v: Vec<u64> = line
            .split_whitespace()
            .skip(1)
            .map_while(|f| f.parse().ok())
            .collect();
        // user nice system idle iowait irq softirq steal
        let at = |i: usize| v.get(i).copied().unwrap_or(0);
        Some(CpuTimes {
            busy: at(0) + at(1) + at(2) + at(5) + at(6),
            idle: at(3) + at(4),
            steal: at(7),
        })
    }

    fn shares_since(&self, before: &CpuTimes) -> CpuShares {
        let busy = self.busy.saturating_sub(before.busy) as f64;
        let idle = self.idle.saturating_sub(before.idle) as f64;
        let steal = self.steal.saturating_sub(before.steal) as f64;
        let all = (busy + idle + steal).max(1.0);
        CpuShares {
            busy: busy / all,
            steal: steal / all,
        }
    }
}

fn fmt_ratio(r: Option<f64>) -> String {
    r.map_or("-".into(), |r| format!("{r:.2}x"))
}

fn print_table(report: &Report) {
    println!();
    println!(
        "{:<8} {:<12} {:>8} {:>8} {:>8}   wake-up latency, µs",
        "phase", "", "p50", "p99", "max"
    );
    for p in &report.phases {
        let (l, c) = (&p.flight_loop.summary, &p.cyclictest.summary);
        println!(
            "{:<8} {:<12} {:>8} {:>8} {:>8}",
            p.name, "flight loop", l.p50_us, l.p99_us, l.max_us
        );
        println!(
            "{:<8} {:<12} {:>8} {:>8} {:>8}",
            "", "cyclictest", c.p50_us, c.p99_us, c.max_us
        );
        println!(
            "{:<8} {:<12} {:>8} {:>8} {:>8}",
            "",
            "ratio",
            fmt_ratio(p.ratio.p50),
            fmt_ratio(p.ratio.p99),
            fmt_ratio(p.ratio.max)
        );
        println!(
            "{:<8} missed cycles {} (overruns {}, skipped {}); PWM {} edges, lateness mean \
             {:.0} µs max {:.0} µs; Active {}/{} cycles{}",
            "",
            p.missed.total,
            p.missed.overruns,
            p.missed.skipped_deadlines,
            p.pwm.edges,
            p.pwm.mean_edge_lateness_us,
            p.pwm.max_edge_lateness_us,
            p.flight.active_cycles,
            p.flight.cycles,
            p.load
                .as_ref()
                .map_or(String::new(), |l| format!("; load {:.2} cores", l.cores))
        );
        if let Some(cpu) = &p.cpu {
            println!(
                "{:<8} machine: CPUs {:.0}% busy, {:.1}% stolen by the hypervisor",
                "",
                cpu.busy * 100.0,
                cpu.steal * 100.0
            );
        }
        for c in &p.checks {
            println!(
                "{:<8} [{}] {}",
                "",
                if c.pass { "pass" } else { "FAIL" },
                c.name
            );
        }
    }
    if !report.refused.is_empty() {
        println!("refused: {}", report.refused.join("; "));
    }
}

fn read_trimmed(path: &str) -> String {
    std::fs::read_to_string(path)
        .map(|s| s.trim().to_string())
        .unwrap_or_default()
}

fn machine() -> Machine {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .unwrap_or_default();
    Machine {
        host: read_trimmed("/proc/sys/kernel/hostname"),
        kernel: format!(
            "{} {}",
            read_trimmed("/proc/sys/kernel/osrelease"),
            read_trimmed("/proc/sys/kernel/version")
        ),
        cpu,
        cpus: std::thread::available_parallelism().map_or(0, |n| n.get()),
        loadavg_at_start: read_trimmed("/proc/loadavg"),
    }
}

/// Now as `YYYY-MM-DDTHH:MM:SSZ`.
fn utc_now() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let (days, rem) = ((secs / 86_400) as i64, secs % 86_400);
    // Civil date from days since 1970-01-01 (H. Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ratios_need_a_nonzero_reference() {
        assert_eq!(ratio(3, 2), Some(1.5));
        assert_eq!(ratio(3, 0), None);
    }

    #[test]
    fn the_date_is_iso_8601() {
        let d = utc_now();
        assert_eq!(d.len(), 20, "{d}");
        assert!(d.ends_with('Z') && d.as_bytes()[10] == b'T', "{d}");
    }

    #[test]
    fn the_flags_parse() {
        let a = Args::try_parse_from(["timing-bench", "--phase-s", "60", "--priority", "80"])
            .expect("parses");
        assert_eq!((a.phase_s, a.priority, a.pwm_priority), (60, 80, None));
        assert!(Args::try_parse_from(["timing-bench", "--priority", "99"]).is_err());
    }
}
