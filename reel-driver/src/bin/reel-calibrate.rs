//! Strain-gauge calibration of the tether reel from the terminal.
//!
//! The reel is held with the brake on and the motors off throughout. Each step averages the
//! gauge readings over the samples asked for, refuses an unsteady reading, and with `--write`
//! stores the result in the rig file, keeping its comments.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand, ValueEnum};
use reel_driver::calibration::{self, Gauge, LinearityPoint, Reading, Sampling};
use reel_driver::link::ModbusLink;
use reel_driver::registers::Outputs;
use std::io::{BufRead, Write};
use std::path::PathBuf;
use std::time::Duration;
use testbed_config::reel::ReelRig;

#[derive(Parser, Debug)]
#[command(
    name = "reel-calibrate",
    about = "Calibrate the reel's strain gauges: tare, two-point scale, linearity check",
    long_about = "Talks to the reel's I/O controller over RS-485 (Modbus RTU) with the brake on \
                  and the motors off. Readings are averaged over --samples loop periods; a \
                  reading whose spread exceeds --max-spread-counts is refused. With --write the \
                  result goes into the rig file's [reel.gauge_*] tables, comments kept."
)]
struct Cli {
    /// Rig file holding the [reel] section.
    #[arg(long, default_value = "configs/rig.toml")]
    rig: PathBuf,
    /// Serial port of the reel controller.
    #[arg(long)]
    port: PathBuf,
    /// Samples averaged per reading (one per loop period).
    #[arg(long, default_value_t = 200)]
    samples: usize,
    /// Largest standard deviation of a steady reading, counts.
    #[arg(long, default_value_t = 20.0)]
    max_spread_counts: f64,
    /// Write the result into the rig file.
    #[arg(long)]
    write: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum GaugeArg {
    A,
    B,
    C,
}

impl From<GaugeArg> for Gauge {
    fn from(g: GaugeArg) -> Self {
        match g {
            GaugeArg::A => Gauge::A,
            GaugeArg::B => Gauge::B,
            GaugeArg::C => Gauge::C,
        }
    }
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Zero every gauge with the tether unloaded (scales are kept).
    Tare,
    /// Scale one gauge: read it unloaded, then with a known load hung on the tether.
    TwoPoint {
        /// Which gauge.
        #[arg(long, value_enum)]
        gauge: GaugeArg,
        /// The known load, N.
        #[arg(long)]
        load_n: f64,
    },
    /// Check one gauge's linearity and hysteresis: loads applied going up, then coming down.
    Linearity {
        /// Which gauge.
        #[arg(long, value_enum)]
        gauge: GaugeArg,
        /// Known loads, N, comma separated, in increasing order.
        #[arg(long, value_delimiter = ',', required = true)]
        loads_n: Vec<f64>,
    },
}

/// Failed exchanges (late replies included) tolerated in one reading.
const MAX_FAILURES_PER_READING: usize = 20;

struct Session {
    runtime: tokio::runtime::Runtime,
    link: ModbusLink,
    sampling: Sampling,
    max_spread: f64,
}

impl Session {
    fn read_all(&mut self) -> Result<[Reading; 3]> {
        let samples = self
            .runtime
            .block_on(calibration::sample_gauges(&mut self.link, &self.sampling))?;
        if samples.failures > 0 {
            println!(
                "({} failed exchanges skipped, {} of them late replies; {} fresh samples)",
                samples.failures,
                samples.late_replies,
                samples.counts[0].len()
            );
        }
        Ok(samples.readings(self.max_spread)?)
    }
}

fn prompt(text: &str) -> Result<()> {
    print!("{text} and press Enter... ");
    std::io::stdout().flush()?;
    let mut line = String::new();
    std::io::stdin().lock().read_line(&mut line)?;
    Ok(())
}

fn current(rig: &ReelRig, g: Gauge) -> testbed_config::reel::GaugeCalibration {
    match g {
        Gauge::A => rig.gauge_a.clone(),
        Gauge::B => rig.gauge_b.clone(),
        Gauge::C => rig.gauge_c.clone(),
    }
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .init();
    let cli = Cli::parse();
    let (rig_file, _) = testbed_config::load_rig(&cli.rig)
        .with_context(|| format!("loading {}", cli.rig.display()))?;
    let Some(rig) = rig_file.reel else {
        bail!("{} has no [reel] section", cli.rig.display());
    };
    let mut session = Session {
        runtime: tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()?,
        link: ModbusLink::new(&cli.port, rig.link.baud_rate_bit_s, rig.link.slave_id),
        sampling: Sampling {
            samples: cli.samples,
            period: Duration::from_millis(u64::from(rig.loop_period_ms)),
            timeout: Duration::from_millis(u64::from(rig.link.response_timeout_ms)),
            safe: Outputs::safe(rig.link.watchdog_timeout_ms),
            max_failures: MAX_FAILURES_PER_READING,
        },
        max_spread: cli.max_spread_counts,
    };
    let mut results: Vec<(Gauge, testbed_config::reel::GaugeCalibration)> = Vec::new();
    match cli.command {
        Command::Tare => {
            prompt("Unload the tether (nothing hanging on it)")?;
            let r = session.read_all()?;
            for g in Gauge::ALL {
                let cal = calibration::tare(&r[g.index()], &current(&rig, g));
                println!(
                    "gauge {:?}: offset {:.1} counts (spread {:.1})",
                    g,
                    cal.offset_counts,
                    r[g.index()].std_counts
                );
                results.push((g, cal));
            }
        }
        Command::TwoPoint { gauge, load_n } => {
            let g = Gauge::from(gauge);
            prompt("Unload the tether")?;
            let zero = session.read_all()?[g.index()];
            prompt(&format!("Hang the {load_n} N load on the tether"))?;
            let loaded = session.read_all()?[g.index()];
            let cal = calibration::two_point(&zero, &loaded, load_n)?;
            println!(
                "gauge {:?}: offset {:.1} counts, scale {:.2} counts/N",
                g, cal.offset_counts, cal.scale_counts_per_n
            );
            results.push((g, cal));
        }
        Command::Linearity { gauge, loads_n } => {
            let g = Gauge::from(gauge);
            let cal = current(&rig, g);
            let mut points = Vec::new();
            let down: Vec<f64> = loads_n.iter().rev().skip(1).copied().collect();
            for (load, loading) in loads_n
                .iter()
                .map(|&l| (l, true))
                .chain(down.iter().map(|&l| (l, false)))
            {
                let way = if loading { "going up" } else { "coming down" };
                prompt(&format!("Hang {load} N ({way})"))?;
                let r = session.read_all()?[g.index()];
                points.push(LinearityPoint {
                    load_n: load,
                    mean_counts: r.mean_counts,
                    loading,
                });
            }
            let report = calibration::linearity(&points, &cal)?;
            println!(
                "gauge {:?}: fit offset {:.1} counts, scale {:.2} counts/N; nonlinearity {:.3} % FS, \
                 hysteresis {:.3} % FS, worst error of the calibration in use {:.4} N",
                g,
                report.fit_offset_counts,
                report.fit_scale_counts_per_n,
                report.nonlinearity_pct_fs,
                report.hysteresis_pct_fs,
                report.max_error_n
            );
            results.push((
                g,
                testbed_config::reel::GaugeCalibration {
                    offset_counts: report.fit_offset_counts,
                    scale_counts_per_n: report.fit_scale_counts_per_n,
                },
            ));
        }
    }
    if cli.write {
        for (g, cal) in &results {
            calibration::write_calibration(&cli.rig, *g, cal)?;
        }
        println!("written to {}", cli.rig.display());
    } else {
        println!(
            "not written (add --write to store it in {})",
            cli.rig.display()
        );
    }
    Ok(())
}
