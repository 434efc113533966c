//! cyclictest (Debian's rt-tests) as the reference: its command line, and its histogram
//! output parsed into a [`Histogram`].

use crate::hist::Histogram;
use anyhow::{Context, Result, bail};
use std::process::{Child, Command, Stdio};

/// How to install cyclictest when it is missing.
pub const INSTALL_HINT: &str =
    "cyclictest is part of Debian's rt-tests: apt-get install -y rt-tests";

/// The cyclictest run of one phase.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CyclictestRun {
    /// The program (path or name on PATH).
    pub program: String,
    /// SCHED_FIFO priority of its measurement thread.
    pub priority: u8,
    /// Interval, µs.
    pub interval_us: u64,
    /// Loops (wake-ups).
    pub loops: u64,
    /// Histogram limit, µs.
    pub hist_max_us: usize,
    /// Pass `-n` (clock_nanosleep); only versions before rt-tests 2.0 take it, later ones
    /// always use clock_nanosleep and reject the flag.
    pub nanosleep_flag: bool,
}

impl CyclictestRun {
    /// The arguments: `-m [-n] -p PRIO -i INTERVAL -l LOOPS -h MAX -q`.
    pub fn args(&self) -> Vec<String> {
        let mut a = vec!["-m".to_string()];
        if self.nanosleep_flag {
            a.push("-n".into());
        }
        a.extend([
            "-p".into(),
            self.priority.to_string(),
            "-i".into(),
            self.interval_us.to_string(),
            "-l".into(),
            self.loops.to_string(),
            "-h".into(),
            self.hist_max_us.to_string(),
            "-q".into(),
        ]);
        a
    }

    /// The command line as one string, for the report.
    pub fn command_line(&self) -> String {
        std::iter::once(self.program.clone())
            .chain(self.args())
            .collect::<Vec<_>>()
            .join(" ")
    }

    /// Start it with stdout and stderr captured.
    pub fn spawn(&self) -> Result<Child> {
        Command::new(&self.program)
            .args(self.args())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .with_context(|| format!("cannot start {} ({INSTALL_HINT})", self.program))
    }
}

/// Check that `program` runs, and whether it still takes `-n`.
pub fn probe(program: &str) -> Result<bool> {
    let out = Command::new(program)
        .arg("--help")
        .stdin(Stdio::null())
        .output()
        .map_err(|e| match e.kind() {
            std::io::ErrorKind::NotFound => {
                anyhow::anyhow!("{program} not found. {INSTALL_HINT}")
            }
            _ => anyhow::anyhow!("cannot run {program}: {e}"),
        })?;
    let help = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    if !help.contains("--interval") {
        bail!("{program} --help does not look like cyclictest's. {INSTALL_HINT}");
    }
    Ok(help.contains("--nanosleep"))
}

/// Wait for the run to end and parse its histogram.
pub fn finish(child: Child) -> Result<Histogram> {
    let out = child.wait_with_output().context("waiting for cyclictest")?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    if !out.status.success() {
        bail!(
            "cyclictest exited with {}: {}",
            out.status,
            head(&stderr, 600)
        );
    }
    parse_histogram(&stdout).with_context(|| {
        format!(
            "cyclictest printed no histogram (stderr: {})",
            head(&stderr, 600)
        )
    })
}

fn head(s: &str, n: usize) -> String {
    let t = s.trim();
    match t.char_indices().nth(n) {
        Some((i, _)) => format!("{}...", &t[..i]),
        None => t.to_string(),
    }
}

/// Parse the output of `cyclictest -h MAX -q` for one thread: `NNNNNN CCCCCC` lines (µs,
/// count), then `# Max Latencies:` and `# Histogram Overflows:`.
pub fn parse_histogram(text: &str) -> Result<Histogram> {
    let mut bins: Vec<u64> = Vec::new();
    let mut max_us = None;
    let mut overflow = None;
    let first_number = |rest: &str| -> Result<u64> {
        let field = rest
            .split_whitespace()
            .next()
            .context("a summary line without a number")?;
        field
            .parse::<u64>()
            .with_context(|| format!("not a number: {field:?}"))
    };
    for line in text.lines() {
        let line = line.trim();
        if let Some(rest) = line.strip_prefix("# Max Latencies:") {
            max_us = Some(first_number(rest)?);
        } else if let Some(rest) = line.strip_prefix("# Histogram Overflows:") {
            overflow = Some(first_number(rest)?);
        } else if line.starts_with('#') || line.is_empty() {
            continue;
        } else {
            let mut fields = line.split_whitespace();
            let (Some(us), Some(count)) = (fields.next(), fields.next()) else {
                continue;
            };
            let (Ok(us), Ok(count)) = (us.parse::<usize>(), count.parse::<u64>()) else {
                continue;
            };
            if us != bins.len() {
                bail!("histogram bin {us} out of order (expected {})", bins.len());
            }
            bins.push(count);
        }
    }
    if bins.is_empty() {
        bail!("no histogram lines");
    }
    let max_us = max_us.context("no '# Max Latencies:' line")?;
    let overflow = overflow.context("no '# Histogram Overflows:' line")?;
    Ok(Histogram::from_counts(bins, overflow, max_us))
}

#[cfg(test)]
mod tests {
    use super::*;

    const SAMPLE: &str = "# /dev/cpu_dma_latency set to 0us
# Histogram
000000 000000
000001 000003
000002 000001
000003 000000
# Total: 000000005
# Min Latencies: 00001
# Avg Latencies: 00002
# Max Latencies: 00007
# Histogram Overflows: 00001
# Histogram Overflow at cycle number:
# Thread 0: 00004
";

    #[test]
    fn parses_bins_max_and_overflow() {
        let h = parse_histogram(SAMPLE).expect("parses");
        assert_eq!(h.limit_us(), 4);
        assert_eq!(h.nonzero(), vec![(1, 3), (2, 1)]);
        assert_eq!(h.overflow(), 1);
        assert_eq!(h.total(), 5);
        let s = h.summary();
        assert_eq!((s.p50_us, s.max_us), (1, 7));
    }

    #[test]
    fn usage_text_is_not_a_histogram() {
        assert!(parse_histogram("cyclictest V 2.40\nUsage:\ncyclictest <options>\n").is_err());
    }

    #[test]
    fn the_command_line_has_the_same_interval_and_priority() {
        let run = CyclictestRun {
            program: "cyclictest".into(),
            priority: 80,
            interval_us: 60_000,
            loops: 1000,
            hist_max_us: 5000,
            nanosleep_flag: false,
        };
        assert_eq!(
            run.command_line(),
            "cyclictest -m -p 80 -i 60000 -l 1000 -h 5000 -q"
        );
    }
}
