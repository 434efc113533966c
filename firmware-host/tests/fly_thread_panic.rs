//! A panic on another thread of the program (a driver's, the logger's) ends the flight the
//! way a signal does: the process-wide panic hook records it, the control loop sees it at
//! its next cycle, closes every valve, brakes the reel and completes the log with the
//! panic's message; exit code 3. `fly` runs in this process; the panic comes from a thread
//! started while it flies. One test in this binary: it installs the process's panic hook.

mod common;
mod onboard_rig;

use firmware_host::hw::valve_channel::MessageKind;
use firmware_host::onboard::fly::fly;
use firmware_host::onboard::signals::{self, EXIT_PANIC, StopCause};
use std::time::{Duration, Instant};

#[test]
fn a_panic_on_another_thread_stops_the_flight_with_the_valves_closed() {
    signals::install().expect("handlers");
    let rig = onboard_rig::Rig::start();
    let mut cycles = 0u32;
    let mut panicked_at: Option<Instant> = None;
    let outcome = fly(&rig.onboard, signals::requested, &mut |_| {
        cycles += 1;
        if cycles == 80 {
            panicked_at = Some(Instant::now());
            let _ = std::thread::Builder::new()
                .name("reel-loop-stand-in".into())
                .spawn(|| panic!("injected driver-thread fault"));
        }
        // Never hang: if the stop never comes, fail from the control thread instead.
        assert!(
            cycles < 400,
            "the flight did not stop after the other thread's panic"
        );
    })
    .expect("fly starts");
    let stopped_after = panicked_at
        .map(|t| t.elapsed())
        .expect("the fault was injected");
    assert_eq!(outcome.exit_code(), EXIT_PANIC);
    match &outcome.cause {
        StopCause::Panic { thread, message } => {
            assert_eq!(thread, "reel-loop-stand-in");
            assert!(
                message.contains("injected driver-thread fault"),
                "{message}"
            );
        }
        other => panic!("stopped for {other:?}"),
    }
    // Seen at the next cycle or the one after (the panicking thread needs a moment to run).
    assert!(
        stopped_after < Duration::from_secs(2),
        "the flight ran on {stopped_after:?} after the panic"
    );
    std::thread::sleep(Duration::from_millis(50));
    let messages = rig.valves.snapshot();
    let last_valve = messages
        .iter()
        .rev()
        .find(|(_, m)| m.kind != MessageKind::Heartbeat)
        .expect("valve messages");
    assert_eq!(
        last_valve.1.kind,
        MessageKind::AllClosed,
        "{:?}",
        last_valve.1
    );
    let report = outcome.log.as_ref().expect("the log completed");
    let bytes = std::fs::read(&report.path).expect("read the MCAP");
    let (messages, complete) = flight_log::read_messages_lenient(&bytes);
    assert!(complete, "the log has its summary");
    let stop = messages
        .iter()
        .find(|m| m.topic == "/onboard/stop")
        .expect("a stop record");
    assert!(
        String::from_utf8_lossy(&stop.data).contains("injected driver-thread fault"),
        "the reason is logged"
    );
}
