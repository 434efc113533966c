//! Why a run stops: SIGINT, SIGTERM or a panic on any thread. All three end the run the
//! same way (valves closed, reel braked, log closed, reason logged); only the exit code
//! differs ([`StopCause::exit_code`]).
//!
//! The signal handler only stores the signal number in an atomic, which is all a handler
//! may safely do; the control loop polls [`requested`] once per cycle, so a stop is acted on
//! within one cycle. The panic hook records the first panic's thread and message and then
//! runs the default hook (which prints it).

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};

/// The signal that asked the run to stop, 0 while none has.
static STOP_SIGNAL: AtomicI32 = AtomicI32::new(0);
/// Set once any thread panicked, so the per-cycle check is one atomic load.
static PANICKED: AtomicBool = AtomicBool::new(false);
/// The first panic: thread name and message.
static FIRST_PANIC: Mutex<Option<(String, String)>> = Mutex::new(None);

/// Exit code of a run stopped by SIGINT or SIGTERM: an ordinary end.
pub const EXIT_STOPPED: i32 = 0;
/// Exit code when the program could not start (configuration, device, permission).
pub const EXIT_START_FAILED: i32 = 1;
/// Exit code when a thread panicked; the valves were closed and the log closed after it.
pub const EXIT_PANIC: i32 = 3;
/// Exit code when the flight log could not be completed (the valves were still closed).
pub const EXIT_LOG_FAILED: i32 = 4;

/// Why the run stopped.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum StopCause {
    /// A signal (SIGINT or SIGTERM).
    Signal(i32),
    /// A thread panicked.
    Panic {
        /// The thread's name.
        thread: String,
        /// The panic message.
        message: String,
    },
}

impl StopCause {
    /// The documented exit code.
    pub fn exit_code(&self) -> i32 {
        match self {
            StopCause::Signal(_) => EXIT_STOPPED,
            StopCause::Panic { .. } => EXIT_PANIC,
        }
    }

    /// One line for the log.
    pub fn describe(&self) -> String {
        match self {
            StopCause::Signal(s) => format!("stopped by {}", signal_name(*s)),
            StopCause::Panic { thread, message } => {
                format!("thread `{thread}` panicked: {message}")
            }
        }
    }
}

fn signal_name(signal: i32) -> &'static str {
    match signal {
        libc::SIGINT => "SIGINT",
        libc::SIGTERM => "SIGTERM",
        _ => "a signal",
    }
}

extern "C" fn on_stop_signal(signal: libc::c_int) {
    // Only an atomic store: async-signal-safe.
    STOP_SIGNAL.store(signal, Ordering::SeqCst);
}

/// Install the SIGINT and SIGTERM handlers and the panic hook. Call once, before any thread
/// starts.
pub fn install() -> Result<(), nix::Error> {
    use nix::sys::signal::{SaFlags, SigAction, SigHandler, SigSet, Signal, sigaction};
    let action = SigAction::new(
        SigHandler::Handler(on_stop_signal),
        // SA_RESTART: interrupted reads and writes on the driver threads carry on.
        SaFlags::SA_RESTART,
        SigSet::empty(),
    );
    for signal in [Signal::SIGINT, Signal::SIGTERM] {
        // SAFETY: the handler only stores into an atomic, which is async-signal-safe.
        unsafe { sigaction(signal, &action) }?;
    }
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let thread = std::thread::current()
            .name()
            .unwrap_or("unnamed")
            .to_string();
        let message = info
            .payload()
            .downcast_ref::<&str>()
            .map(|s| (*s).to_string())
            .or_else(|| info.payload().downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "(no message)".into());
        let message = match info.location() {
            Some(l) => format!("{message} at {}:{}", l.file(), l.line()),
            None => message,
        };
        let mut first = FIRST_PANIC.lock().unwrap_or_else(|p| p.into_inner());
        if first.is_none() {
            *first = Some((thread, message));
        }
        drop(first);
        PANICKED.store(true, Ordering::SeqCst);
        default(info);
    }));
    Ok(())
}

/// Whether a stop was asked for, and why. A panic wins over a signal: it is the reason the
/// operator needs to see. Cheap and allocation-free while nothing happened.
pub fn requested() -> Option<StopCause> {
    if let Some(cause) = panicked() {
        return Some(cause);
    }
    match STOP_SIGNAL.load(Ordering::SeqCst) {
        0 => None,
        s => Some(StopCause::Signal(s)),
    }
}

/// The first panic, if any thread panicked.
pub fn panicked() -> Option<StopCause> {
    if !PANICKED.load(Ordering::SeqCst) {
        return None;
    }
    // try_lock: the control loop must not wait on a thread that is panicking right now; it
    // sees the panic on the next cycle.
    let first = FIRST_PANIC.try_lock().ok()?;
    first.as_ref().map(|(thread, message)| StopCause::Panic {
        thread: thread.clone(),
        message: message.clone(),
    })
}

/// While alive, threads started by this thread have SIGINT and SIGTERM blocked, so the
/// signals go to the thread that made this (the control thread) and cut its sleep short.
/// Dropping it unblocks them on this thread again.
#[derive(Debug)]
pub struct BlockedInNewThreads {
    set: nix::sys::signal::SigSet,
}

impl BlockedInNewThreads {
    /// Block SIGINT and SIGTERM on this thread; threads it starts inherit the mask.
    pub fn block() -> Result<Self, nix::Error> {
        use nix::sys::signal::{SigSet, SigmaskHow, Signal, pthread_sigmask};
        let mut set = SigSet::empty();
        set.add(Signal::SIGINT);
        set.add(Signal::SIGTERM);
        pthread_sigmask(SigmaskHow::SIG_BLOCK, Some(&set), None)?;
        Ok(BlockedInNewThreads { set })
    }
}

impl Drop for BlockedInNewThreads {
    fn drop(&mut self) {
        use nix::sys::signal::{SigmaskHow, pthread_sigmask};
        // A signal that came while blocked is delivered here, now, and sets the stop flag.
        if let Err(e) = pthread_sigmask(SigmaskHow::SIG_UNBLOCK, Some(&self.set), None) {
            tracing::error!(%e, "cannot unblock SIGINT and SIGTERM on the control thread");
        }
    }
}
