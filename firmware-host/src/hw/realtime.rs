//! Real-time set-up of the on-board program: SCHED_FIFO, locked memory and CPU affinity.
//!
//! `fly` calls [`apply_process`] before it starts any thread, so every thread it starts
//! afterwards inherits the locked memory and the CPU set; each real-time thread then takes
//! its own priority with [`set_thread_fifo`]. Where the system refuses something, the
//! refusal is recorded in [`RealtimeGrant`] and logged once; the program goes on without it.

use serde::Serialize;

/// What the on-board file asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct RealtimeSettings {
    /// SCHED_FIFO priority of the calling (control) thread, 1..=99; `None` keeps the normal
    /// scheduler.
    pub priority: Option<u8>,
    /// The CPU the process is pinned to; `None` leaves it free.
    pub cpu: Option<usize>,
    /// Lock every current and future page in memory (no page faults on the control path).
    pub lock_memory: bool,
}

/// What was obtained, and what was refused with why.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct RealtimeGrant {
    /// The calling thread's SCHED_FIFO priority, if granted.
    pub fifo_priority: Option<u8>,
    /// The CPU the process is pinned to, if granted.
    pub cpu: Option<usize>,
    /// Whether memory is locked.
    pub memory_locked: bool,
    /// One line per setting that was asked for and refused.
    pub refused: Vec<String>,
}

impl RealtimeGrant {
    /// Log the outcome once: one warning naming everything refused, or one info line.
    pub fn log(&self) {
        if self.refused.is_empty() {
            tracing::info!(
                fifo_priority = ?self.fifo_priority,
                cpu = ?self.cpu,
                memory_locked = self.memory_locked,
                "real-time set-up granted"
            );
        } else {
            tracing::warn!(
                refused = %self.refused.join("; "),
                "real-time set-up incomplete; running without what was refused"
            );
        }
    }
}

/// SCHED_FIFO at `priority` for the calling thread.
pub fn set_thread_fifo(priority: u8) -> Result<(), std::io::Error> {
    let param = libc::sched_param {
        sched_priority: i32::from(priority),
    };
    // SAFETY: sched_setscheduler reads the parameter struct we pass by reference and changes
    // only the scheduling policy of the calling thread (pid 0).
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// The normal scheduler (SCHED_OTHER) for the calling thread: for the threads a real-time
/// thread starts that must not compete with it (the flight logger).
pub fn set_thread_normal() -> Result<(), std::io::Error> {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: as in `set_thread_fifo`; only the calling thread's policy changes.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) } == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// Pin the calling thread (and the threads it starts later) to `cpu`.
pub fn pin_to_cpu(cpu: usize) -> Result<(), std::io::Error> {
    let mut set = nix::sched::CpuSet::new();
    set.set(cpu).map_err(std::io::Error::from)?;
    nix::sched::sched_setaffinity(nix::unistd::Pid::from_raw(0), &set).map_err(std::io::Error::from)
}

/// Lock every current and future page.
pub fn lock_memory() -> Result<(), std::io::Error> {
    use nix::sys::mman::{MlockAllFlags, mlockall};
    mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE).map_err(std::io::Error::from)
}

/// Apply `settings` to the calling thread before any other thread starts; every refusal is
/// recorded, nothing fails. Call [`RealtimeGrant::log`] to report it.
pub fn apply_process(settings: &RealtimeSettings) -> RealtimeGrant {
    let mut grant = RealtimeGrant::default();
    if settings.lock_memory {
        match lock_memory() {
            Ok(()) => grant.memory_locked = true,
            Err(e) => grant.refused.push(format!("mlockall: {e}")),
        }
    }
    if let Some(cpu) = settings.cpu {
        match pin_to_cpu(cpu) {
            Ok(()) => grant.cpu = Some(cpu),
            Err(e) => grant
                .refused
                .push(format!("CPU affinity to CPU {cpu}: {e}")),
        }
    }
    if let Some(priority) = settings.priority {
        match set_thread_fifo(priority) {
            Ok(()) => grant.fifo_priority = Some(priority),
            Err(e) => grant
                .refused
                .push(format!("SCHED_FIFO priority {priority}: {e}")),
        }
    }
    grant
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refusals_are_named_and_nothing_fails() {
        // CPU 4095 does not exist on any machine this runs on: the refusal must be named.
        let grant = apply_process(&RealtimeSettings {
            priority: None,
            cpu: Some(4095),
            lock_memory: false,
        });
        assert_eq!(grant.cpu, None);
        assert_eq!(grant.refused.len(), 1, "{:?}", grant.refused);
        assert!(grant.refused[0].contains("CPU 4095"), "{:?}", grant.refused);
        // Nothing asked for, nothing refused.
        let none = apply_process(&RealtimeSettings {
            priority: None,
            cpu: None,
            lock_memory: false,
        });
        assert_eq!(none, RealtimeGrant::default());
    }
}
