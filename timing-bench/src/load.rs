//! The CPU load of the loaded phase: `stress-ng --cpu 1` or a busy-looping copy of this
//! program, at the normal scheduler, stopped after the phase.

use anyhow::{Context, Result};
use serde::Serialize;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Which load generator to use.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum LoadTool {
    /// stress-ng if it is on PATH, else `spin`.
    Auto,
    /// `stress-ng --cpu 1`.
    StressNg,
    /// This program with `--spin-s`: one busy-looping process.
    Spin,
}

/// A running load generator; stopped (SIGTERM, then SIGKILL) when dropped.
#[derive(Debug)]
pub struct Load {
    child: Option<Child>,
    /// The command line.
    pub command: String,
}

fn on_path(program: &str) -> bool {
    Command::new(program)
        .arg("--version")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok()
}

impl Load {
    /// Start one core's worth of load that ends by itself after `safety_s` if this program
    /// dies first. Call from a thread of the normal scheduler: the child inherits it.
    pub fn start(tool: LoadTool, safety_s: u64) -> Result<Load> {
        let stress = match tool {
            LoadTool::Auto => on_path("stress-ng"),
            LoadTool::StressNg => true,
            LoadTool::Spin => false,
        };
        let (program, args) = if stress {
            (
                "stress-ng".to_string(),
                vec![
                    "--cpu".to_string(),
                    "1".into(),
                    "--timeout".into(),
                    format!("{safety_s}s"),
                    "--quiet".into(),
                ],
            )
        } else {
            let me = std::env::current_exe().context("cannot find this program to spin")?;
            (
                me.display().to_string(),
                vec!["--spin-s".to_string(), safety_s.to_string()],
            )
        };
        let command = std::iter::once(program.clone())
            .chain(args.iter().cloned())
            .collect::<Vec<_>>()
            .join(" ");
        let child = Command::new(&program)
            .args(&args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .spawn()
            .with_context(|| format!("cannot start the load: {command}"))?;
        Ok(Load {
            child: Some(child),
            command,
        })
    }

    /// Stop it and wait for it (and, for stress-ng, its workers) to go.
    pub fn stop(&mut self) {
        let Some(mut child) = self.child.take() else {
            return;
        };
        if let Ok(pid) = i32::try_from(child.id()) {
            // SAFETY: kill(2) on the pid of our own, not yet reaped child.
            unsafe {
                libc::kill(pid, libc::SIGTERM);
            }
        }
        let give_up = Instant::now() + Duration::from_secs(5);
        while Instant::now() < give_up {
            if let Ok(Some(_)) = child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = child.kill();
        let _ = child.wait();
    }
}

impl Drop for Load {
    fn drop(&mut self) {
        self.stop();
    }
}

/// The busy loop of `--spin-s`: burn one core until `seconds` have passed or a signal ends
/// the process.
pub fn spin(seconds: u64) {
    let end = Instant::now() + Duration::from_secs(seconds);
    let mut x: u64 = 1;
    while Instant::now() < end {
        for _ in 0..100_000 {
            x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
        }
    }
}

/// CPU time of every reaped child so far, s.
pub fn children_cpu_s() -> f64 {
    // SAFETY: getrusage fills the struct we own; RUSAGE_CHILDREN is always valid.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(libc::RUSAGE_CHILDREN, &mut usage) } != 0 {
        return 0.0;
    }
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    tv(usage.ru_utime) + tv(usage.ru_stime)
}
