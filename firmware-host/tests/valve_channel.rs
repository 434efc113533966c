//! The valve channel over a real Unix datagram socket: the wire format, a real PWM executor
//! driving `ValveChannelLines` in real time, the deadman's all-closed, the heartbeat, and a
//! receiver that is not there.

use core::time::Duration;
use firmware_host::hw::clock::MonotonicEpoch;
use firmware_host::hw::pwm::{CloseCause, PwmExecutor, PwmTiming};
use firmware_host::hw::valve_channel::{
    DecodeError, HeartbeatOutput, MESSAGE_LEN, MessageKind, ValveChannel, ValveChannelLines,
    ValveChannelReceiver, ValveMessage, decode, encode, levels_to_mask, mask_to_levels,
};
use rig_api::{THRUSTER_COUNT, Timestamp, ValveBank, ValveCommand};
use std::os::unix::net::UnixDatagram;
use std::time::Instant;

const SIM_ID: u8 = 2;
const CYCLE: Duration = Duration::from_millis(60);
/// How late an edge may be stamped after its scheduled time on a loaded two-core machine.
const EDGE_SLACK_NS: u64 = 5_000_000;
/// How early: the executor wakes on its deadline, never before; 0.5 ms for rounding.
const EDGE_EARLY_NS: u64 = 500_000;

struct Rig {
    _dir: tempfile::TempDir,
    rx: ValveChannelReceiver,
    channel: ValveChannel,
    epoch: MonotonicEpoch,
}

fn rig() -> Rig {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("valves.sock");
    let rx = ValveChannelReceiver::bind(&path).expect("receiver binds");
    let epoch = MonotonicEpoch::now_epoch();
    let channel = ValveChannel::new(&path, SIM_ID, epoch).expect("sender socket");
    Rig {
        _dir: dir,
        rx,
        channel,
        epoch,
    }
}

fn start(rig: &Rig, timing: PwmTiming) -> PwmExecutor<ValveChannelLines> {
    PwmExecutor::start(rig.channel.lines(), rig.epoch, timing).expect("executor starts")
}

/// Receive until `done` holds for a message (included) or `timeout` passes.
fn collect_until(
    rx: &mut ValveChannelReceiver,
    timeout: Duration,
    mut done: impl FnMut(&ValveMessage) -> bool,
) -> (Vec<ValveMessage>, bool) {
    let give_up = Instant::now() + timeout;
    let mut got = Vec::new();
    loop {
        let left = give_up.saturating_duration_since(Instant::now());
        match rx.recv(left).expect("recv") {
            Some(m) => {
                let stop = done(&m);
                got.push(m);
                if stop {
                    return (got, true);
                }
            }
            None => return (got, false),
        }
    }
}

/// [`collect_until`] on its own thread, so the receiver drains its queue while the test
/// drives the executor: a Unix datagram receiver queues only `net.unix.max_dgram_qlen`
/// (10 by default) datagrams, and the sender drops what does not fit.
fn collect_in_background(
    mut rx: ValveChannelReceiver,
    timeout: Duration,
    done: impl FnMut(&ValveMessage) -> bool + Send + 'static,
) -> std::thread::JoinHandle<(Vec<ValveMessage>, bool, ValveChannelReceiver)> {
    std::thread::spawn(move || {
        let (got, finished) = collect_until(&mut rx, timeout, done);
        (got, finished, rx)
    })
}

/// The executor's record of its latest close. The message leaves inside the close, before
/// the record is written, so wait for the record.
fn last_close(exec: &PwmExecutor<ValveChannelLines>) -> Option<CloseCause> {
    let give_up = Instant::now() + Duration::from_secs(1);
    while exec.status().last_close.is_none() && Instant::now() < give_up {
        std::thread::sleep(Duration::from_millis(1));
    }
    exec.status().last_close
}

fn assert_stamp_near(what: &str, got: Timestamp, scheduled: Timestamp) {
    let (g, s) = (got.as_nanos(), scheduled.as_nanos());
    assert!(
        g + EDGE_EARLY_NS >= s && g <= s + EDGE_SLACK_NS,
        "{what}: stamped {:.3} ms, scheduled {:.3} ms",
        g as f64 / 1e6,
        s as f64 / 1e6
    );
}

#[test]
fn encode_decode_round_trip_and_refusals() {
    for (kind, level) in [
        (MessageKind::Edge, false),
        (MessageKind::AllClosed, false),
        (MessageKind::Heartbeat, true),
        (MessageKind::Heartbeat, false),
    ] {
        let m = ValveMessage {
            sim_id: 7,
            kind,
            seq: 0x0102_0304_0506_0708,
            onboard: Timestamp(0x1122_3344_5566_7788),
            mask: 0b1010_0101,
            heartbeat_level: level,
        };
        let b = encode(&m);
        assert_eq!(b.len(), MESSAGE_LEN);
        assert_eq!(decode(&b), Ok(m));
        // Little-endian, at the documented offsets.
        assert_eq!(&b[0..4], b"VLVC");
        assert_eq!(&b[4..6], &[1, 0]);
        assert_eq!(b[6], 7);
        assert_eq!(b[7], kind as u8);
        assert_eq!(&b[8..16], &[8, 7, 6, 5, 4, 3, 2, 1]);
        assert_eq!(
            &b[16..24],
            &[0x88, 0x77, 0x66, 0x55, 0x44, 0x33, 0x22, 0x11]
        );
        assert_eq!(b[24], 0b1010_0101);
        assert_eq!(b[25], u8::from(level));
        assert_eq!(&b[26..32], &[0; 6]);
    }
    let levels = [true, false, false, true, false, false, false, true];
    assert_eq!(levels_to_mask(levels), 0b1000_1001);
    assert_eq!(mask_to_levels(0b1000_1001), levels);

    let good = encode(&ValveMessage {
        sim_id: 1,
        kind: MessageKind::Edge,
        seq: 1,
        onboard: Timestamp(5),
        mask: 1,
        heartbeat_level: false,
    });
    let mut bad_magic = good;
    bad_magic[0] = b'X';
    assert_eq!(decode(&bad_magic), Err(DecodeError::BadMagic(*b"XLVC")));
    let mut bad_version = good;
    bad_version[4] = 2;
    assert_eq!(
        decode(&bad_version),
        Err(DecodeError::UnsupportedVersion(2))
    );
    assert_eq!(decode(&good[..31]), Err(DecodeError::WrongLength(31)));
    let mut long = good.to_vec();
    long.push(0);
    assert_eq!(decode(&long), Err(DecodeError::WrongLength(33)));
    assert_eq!(decode(&[]), Err(DecodeError::WrongLength(0)));
    let mut bad_kind = good;
    bad_kind[7] = 9;
    assert_eq!(decode(&bad_kind), Err(DecodeError::UnknownKind(9)));
    let mut level_on_edge = good;
    level_on_edge[25] = 1;
    assert!(matches!(
        decode(&level_on_edge),
        Err(DecodeError::BadFlags { .. })
    ));
    let mut reserved = good;
    reserved[31] = 0xAA;
    assert!(decode(&reserved).is_ok(), "reserved bytes are ignored");

    // The same refusals through the receiver on a real socket: counted and skipped.
    let mut rig = rig();
    let raw = UnixDatagram::unbound().expect("socket");
    for datagram in [&bad_magic[..], &bad_version[..], &good[..31], &long[..]] {
        raw.send_to(datagram, rig.rx.path()).expect("sent");
    }
    raw.send_to(&good, rig.rx.path()).expect("sent");
    let got = rig.rx.recv(Duration::from_secs(1)).expect("recv");
    assert_eq!(got, decode(&good).ok());
    assert_eq!(rig.rx.malformed(), 4);
    assert_eq!(rig.rx.received(), 1);
    assert_eq!(rig.rx.last_error(), Some(&DecodeError::WrongLength(33)));
    assert_eq!(rig.rx.recv(Duration::from_millis(20)).expect("recv"), None);
}

#[test]
fn executor_edges_arrive_stamped_with_the_schedule_and_full_masks() {
    let mut rig = rig();
    let timing = PwmTiming {
        cycle: CYCLE,
        deadman: 2 * CYCLE,
    };
    let mut exec = start(&rig, timing);
    // Starting closes everything.
    let first = rig
        .rx
        .recv(Duration::from_secs(1))
        .expect("recv")
        .expect("a message");
    assert_eq!(first.kind, MessageKind::AllClosed);
    assert_eq!((first.mask, first.sim_id, first.seq), (0, SIM_ID, 0));

    // All open together, valve i closes after 6 + 5 i ms.
    let mut c = ValveCommand::all_closed(0, Timestamp(rig.epoch.now().0 + 20_000_000));
    for i in 0..THRUSTER_COUNT {
        c.on_time[i] = Duration::from_millis(6 + 5 * i as u64);
    }
    let Rig {
        _dir,
        rx,
        channel,
        epoch,
    } = rig;
    let collector = collect_in_background(rx, Duration::from_secs(2), |m| {
        m.kind == MessageKind::AllClosed
    });
    exec.apply(&c).expect("accepted");
    let sent = epoch.now();
    let (got, done, rx) = collector.join().expect("collector");
    assert!(done, "no all-closed after the schedule: {got:?}");
    let (edges, closed) = got.split_at(got.len() - 1);

    // One open edge for all eight, then one close edge per valve: each mask is the whole
    // state after the edge.
    let mut want_masks = vec![0xFFu8];
    want_masks.extend((1..=THRUSTER_COUNT).map(|k| (0xFFu16 << k) as u8));
    let masks: Vec<u8> = edges.iter().map(|m| m.mask).collect();
    assert_eq!(masks, want_masks, "{edges:?}");
    assert!(edges.iter().all(|m| m.kind == MessageKind::Edge));
    assert_stamp_near("open", edges[0].onboard, c.start);
    for i in 0..THRUSTER_COUNT {
        let m = &edges[1 + i];
        assert!(!m.is_open(i) && (i == 0 || !edges[i].is_open(i - 1)));
        assert_stamp_near(
            &format!("valve {i} close"),
            m.onboard,
            c.start.saturating_add(c.on_time[i]),
        );
    }

    // Then the schedules stop: the deadman closes everything one deadman after the last.
    let closed = closed[0];
    assert_eq!(closed.mask, 0);
    let after = closed.onboard.secs_since(sent);
    let deadman = timing.deadman.as_secs_f64();
    assert!(
        (deadman - 0.001..=deadman + 0.050).contains(&after),
        "all-closed {after} s after the schedule, deadman {deadman} s"
    );
    assert_eq!(last_close(&exec), Some(CloseCause::Deadman));

    // Every message numbered one after the other, nothing dropped.
    let seqs: Vec<u64> = got.iter().map(|m| m.seq).collect();
    assert_eq!(seqs, (1..=got.len() as u64).collect::<Vec<_>>());
    assert_eq!(channel.stats().dropped(), 0);
    assert_eq!(rx.malformed(), 0);
}

#[test]
fn deadman_all_closed_reaches_the_receiver_while_a_pulse_would_hold_valves_open() {
    let mut rig = rig();
    // 300 ms pulses, 100 ms deadman: the valves stay open past the deadman unless it acts.
    let timing = PwmTiming {
        cycle: Duration::from_millis(300),
        deadman: Duration::from_millis(100),
    };
    let mut exec = start(&rig, timing);
    let sent = rig.epoch.now();
    let mut hold = ValveCommand::all_closed(0, sent);
    hold.on_time = [timing.cycle; THRUSTER_COUNT];
    exec.apply(&hold).expect("accepted");
    let waited = Instant::now();
    let (got, done) = collect_until(&mut rig.rx, Duration::from_secs(2), |m| {
        m.kind == MessageKind::AllClosed && m.seq > 0
    });
    let real = waited.elapsed().as_secs_f64();
    assert!(done, "the deadman's all-closed never arrived: {got:?}");
    let opened = got
        .iter()
        .find(|m| m.kind == MessageKind::Edge)
        .expect("the valves opened");
    assert_eq!(opened.mask, 0xFF);
    let closed = got.last().expect("received");
    assert_eq!(closed.mask, 0);
    assert!(
        got.iter()
            .filter(|m| m.kind == MessageKind::Edge)
            .all(|m| m.mask == 0xFF),
        "only the deadman closes: {got:?}"
    );
    let after = closed.onboard.secs_since(sent);
    assert!(
        (0.100..=0.100 + 0.050).contains(&after),
        "all-closed stamped {after} s after the schedule, deadman 0.1 s"
    );
    assert!(
        real <= 0.100 + 0.200,
        "received {real} s after the schedule"
    );
    assert_eq!(last_close(&exec), Some(CloseCause::Deadman));

    // close_all and drop also reach the receiver as all-closed.
    exec.close_all("test").expect("confirmed");
    let (got, done) = collect_until(&mut rig.rx, Duration::from_secs(1), |m| {
        m.kind == MessageKind::AllClosed
    });
    assert!(done, "close_all sent no all-closed: {got:?}");
    drop(exec);
    let (got, done) = collect_until(&mut rig.rx, Duration::from_secs(1), |m| {
        m.kind == MessageKind::AllClosed
    });
    assert!(done, "drop sent no all-closed: {got:?}");
}

#[test]
fn heartbeats_alternate_and_share_the_sequence_with_the_edges() {
    let rig = rig();
    let mut exec = start(
        &rig,
        PwmTiming {
            cycle: CYCLE,
            deadman: 2 * CYCLE,
        },
    );
    let Rig {
        _dir,
        rx,
        channel,
        epoch,
    } = rig;
    let collector = collect_in_background(rx, Duration::from_secs(3), |m| {
        m.kind == MessageKind::AllClosed && m.seq > 0
    });
    let mut heartbeat = channel.heartbeat();
    // A loop of eight cycles: toggle the heartbeat, hand over the schedule.
    let mut start_at = Timestamp(epoch.now().0 + 10_000_000);
    let mut levels = Vec::new();
    for cycle in 0..8u64 {
        epoch.sleep_until(start_at);
        levels.push(heartbeat.toggle().expect("toggled"));
        let mut c = ValveCommand::all_closed(cycle, start_at);
        c.on_time[(cycle % 8) as usize] = Duration::from_millis(20);
        exec.apply(&c).expect("accepted");
        start_at = start_at.saturating_add(CYCLE);
    }
    assert_eq!(
        levels,
        [true, false, true, false, true, false, true, false],
        "toggle returns the new level"
    );
    let (got, done, _rx) = collector.join().expect("collector");
    assert!(done, "no deadman all-closed: {got:?}");

    let beats: Vec<&ValveMessage> = got
        .iter()
        .filter(|m| m.kind == MessageKind::Heartbeat)
        .collect();
    assert_eq!(beats.len(), 8, "{got:?}");
    for (k, pair) in beats.windows(2).enumerate() {
        assert_ne!(pair[0].heartbeat_level, pair[1].heartbeat_level, "beat {k}");
        assert!(pair[0].seq < pair[1].seq);
        assert!(pair[0].onboard < pair[1].onboard);
    }
    assert!(beats[0].heartbeat_level);
    assert!(beats.iter().all(|b| b.sim_id == SIM_ID));
    // One sequence for every message of the sender, in order, none lost.
    let all_seqs: Vec<u64> = got.iter().map(|m| m.seq).collect();
    assert_eq!(all_seqs, (0..got.len() as u64).collect::<Vec<_>>());
    // A heartbeat carries the valve mask last sent.
    let mut mask = 0u8;
    for m in &got {
        if m.kind == MessageKind::Heartbeat {
            assert_eq!(m.mask, mask, "{m:?}");
        } else {
            mask = m.mask;
        }
    }
    assert_eq!(channel.stats().dropped(), 0, "{:?}", channel.stats());
}

#[test]
fn an_absent_receiver_drops_quietly_and_the_executor_still_closes() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("nobody.sock");
    let epoch = MonotonicEpoch::now_epoch();
    let channel = ValveChannel::new(&path, SIM_ID, epoch).expect("sender socket");
    let mut exec = PwmExecutor::start(
        channel.lines(),
        epoch,
        PwmTiming {
            cycle: CYCLE,
            deadman: 2 * CYCLE,
        },
    )
    .expect("starts without a receiver");
    let mut full = ValveCommand::all_closed(0, epoch.now());
    full.on_time = [CYCLE; THRUSTER_COUNT];
    exec.apply(&full).expect("accepted");
    let give_up = Instant::now() + Duration::from_secs(1);
    while exec.status().edges < 8 && Instant::now() < give_up {
        std::thread::sleep(Duration::from_millis(1));
    }
    assert!(exec.status().edges >= 8, "{:?}", exec.status());
    exec.close_all("test")
        .expect("closing is confirmed without a receiver");
    let status = exec.status();
    assert_eq!(status.last_close, Some(CloseCause::Requested));
    assert_eq!(status.write_failures, 0, "{status:?}");
    let mut heartbeat = channel.heartbeat();
    assert!(heartbeat.toggle().expect("toggles without a receiver"));
    let stats = channel.stats();
    // Start's all-closed, the open edge, close_all's all-closed, the heartbeat at least.
    assert!(stats.dropped_unreachable >= 4, "{stats:?}");
    assert_eq!(stats.sent, 0, "{stats:?}");
    // A schedule after the drops is still accepted: the executor did not fail.
    exec.apply(&ValveCommand::all_closed(1, epoch.now()))
        .expect("accepted");

    // A receiver that starts later gets the next messages.
    let mut rx = ValveChannelReceiver::bind(&path).expect("binds");
    assert!(!heartbeat.toggle().expect("toggled"));
    let (got, done) = collect_until(&mut rx, Duration::from_secs(1), |m| {
        m.kind == MessageKind::Heartbeat
    });
    assert!(done, "{got:?}");
    let m = got.last().expect("received");
    assert!(!m.heartbeat_level);
    assert!(
        m.seq >= stats.dropped_unreachable,
        "numbers count the dropped: {m:?} {stats:?}"
    );
    assert!(channel.stats().sent >= 1);
}
