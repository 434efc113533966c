//! A panic on the control thread ends a flight the way a signal does: every valve closed,
//! the reel braked, the flight log completed with the reason, and exit code 3. `fly` runs in
//! this process (the panic comes from its per-cycle hook, which runs on the control thread),
//! with the real drivers against the simulated rig. One test in this binary: it installs the
//! process's panic hook.

mod common;
mod onboard_rig;

use firmware_host::hw::valve_channel::MessageKind;
use firmware_host::onboard::fly::fly;
use firmware_host::onboard::signals::{self, EXIT_PANIC, StopCause};
use std::time::Duration;

#[test]
fn a_panic_on_the_control_thread_closes_the_valves_and_completes_the_log() {
    signals::install().expect("handlers");
    let rig = onboard_rig::Rig::start();
    let mut cycles = 0u32;
    let mut opened = false;
    let outcome = fly(&rig.onboard, signals::requested, &mut |t| {
        cycles += 1;
        opened |= t.valves.on_time.iter().any(|d| !d.is_zero());
        if cycles == 80 {
            panic!("injected fault after {cycles} cycles");
        }
    })
    .expect("fly starts");
    assert!(opened, "the loop never opened a valve before the panic");
    assert_eq!(outcome.exit_code(), EXIT_PANIC);
    match &outcome.cause {
        StopCause::Panic { thread, message } => {
            assert!(message.contains("injected fault"), "{message}");
            assert!(
                thread.contains("a_panic"),
                "the test's thread flies: {thread}"
            );
        }
        other => panic!("stopped for {other:?}"),
    }
    // The valves: the last valve-channel message is an all-closed one, after the panic.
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
    assert_eq!(last_valve.1.mask, 0);
    // The log is complete and says why.
    let report = outcome.log.as_ref().expect("the log completed");
    let bytes = std::fs::read(&report.path).expect("read the MCAP");
    let summary = mcap::Summary::read(&bytes)
        .expect("summary reads")
        .expect("summary");
    assert!(!summary.chunk_indexes.is_empty());
    let (messages, complete) = flight_log::read_messages_lenient(&bytes);
    assert!(complete);
    let stop = messages
        .iter()
        .find(|m| m.topic == "/onboard/stop")
        .expect("a stop record");
    let text = String::from_utf8_lossy(&stop.data);
    assert!(text.contains("injected fault"), "{text}");
}
