//! The TIMESYNC estimator against a simulated ground station whose clock is 10 s ahead of the
//! on-board clock, with 1 ms of fixed plus up to 5 ms of uniform random delay on each leg
//! (seeded), and once over real UDP datagrams on the loopback.

use ground_link::timesync::{answer, request, request_message};
use ground_link::{Rejection, ReplyOutcome, TimesyncConfig, TimesyncEstimator, TimesyncEvent};
use mavlink::dialects::common::{MavMessage, TIMESYNC_DATA};
use mavlink::{MavHeader, MavlinkReader, write_v2_msg};
use rig_api::Timestamp;
use rig_api::planar::SplitMix64;
use std::net::UdpSocket;
use std::time::{Duration, Instant};

const MS: u64 = 1_000_000;
const S: u64 = 1_000_000_000;
const OFFSET: i64 = 10 * S as i64;

/// A simulated link and ground station: the remote clock is the local one plus `offset`.
struct Link {
    rng: SplitMix64,
    offset: i64,
}

impl Link {
    fn new(seed: u64) -> Self {
        Link {
            rng: SplitMix64::new(seed),
            offset: OFFSET,
        }
    }

    /// One leg's delay: 1 ms fixed plus up to 5 ms of jitter, ns.
    fn leg(&mut self) -> u64 {
        MS + self.rng.uniform_in(0.0, 5.0 * MS as f64) as u64
    }

    fn remote_at(&self, local: u64) -> Timestamp {
        Timestamp::from_nanos((local as i64 + self.offset) as u64)
    }

    /// Request sent at local `t`; the ground station answers; the reply is handled on arrival.
    fn exchange(&mut self, est: &mut TimesyncEstimator, t: u64) -> TimesyncEvent {
        let req = request(est, Timestamp::from_nanos(t));
        let at_remote = t + self.leg();
        let reply = answer(&req, self.remote_at(at_remote)).expect("a request is answered");
        let back = at_remote + self.leg();
        est.handle(&reply, Timestamp::from_nanos(back))
    }

    /// Requests at 10 Hz over [from, to) local ns.
    fn run(&mut self, est: &mut TimesyncEstimator, from: u64, to: u64) {
        let mut t = from;
        while t < to {
            self.exchange(est, t);
            t += 100 * MS;
        }
    }
}

fn estimator() -> TimesyncEstimator {
    TimesyncEstimator::new(TimesyncConfig::default()).expect("default config is valid")
}

fn error_ms(est: &TimesyncEstimator, truth: i64) -> f64 {
    (est.offset_ns().expect("an offset") - truth) as f64 / MS as f64
}

#[test]
fn converges_within_a_millisecond_of_a_clock_ten_seconds_ahead() {
    let mut est = estimator();
    let mut link = Link::new(11);
    assert_eq!(est.offset_ns(), None);
    assert!(!est.health().converged);
    link.run(&mut est, S, 7 * S);
    let err = error_ms(&est, OFFSET);
    eprintln!("simulated 60 requests at 10 Hz: offset error {err:.3} ms");
    assert!(err.abs() < 1.0, "offset error {err} ms");
    let health = est.health();
    assert!(health.converged);
    assert_eq!(health.accepted, 60);
    assert_eq!(health.rejected, 0);
    // Round trip: 2 ms fixed plus two uniform 0..5 ms legs, mean 7 ms.
    let rtt = est.rtt_ns().expect("rtt") as f64 / MS as f64;
    assert!((rtt - 7.0).abs() < 1.5, "filtered rtt {rtt} ms");
    assert!(health.last_rtt_ns.is_some_and(|r| r < 12 * MS));
}

#[test]
fn a_reply_over_the_gate_is_ignored_and_counted() {
    let mut est = estimator();
    let mut link = Link::new(12);
    link.run(&mut est, S, 7 * S);
    let before = est.offset_ns().expect("an offset");

    // A 500 ms round trip, answered 450 ms in: fused, it would move the offset by 200 ms.
    let t = 7 * S;
    let req = request(&mut est, Timestamp::from_nanos(t));
    let reply = answer(&req, link.remote_at(t + 450 * MS)).expect("answered");
    let event = est.handle(&reply, Timestamp::from_nanos(t + 500 * MS));
    assert_eq!(
        event,
        TimesyncEvent::Reply(ReplyOutcome::Rejected(Rejection::RttOverGate))
    );
    assert_eq!(est.offset_ns(), Some(before));
    assert_eq!(est.rejections().rtt_over_gate, 1);
    assert_eq!(est.health().rejected, 1);
    assert_eq!(est.health().last_rtt_ns, Some(500 * MS));

    // A 30 ms round trip passes the fixed 50 ms gate but not the adaptive one (3 x ~7 ms).
    let t = 8 * S;
    let req = request(&mut est, Timestamp::from_nanos(t));
    let reply = answer(&req, link.remote_at(t + 25 * MS)).expect("answered");
    let event = est.handle(&reply, Timestamp::from_nanos(t + 30 * MS));
    assert_eq!(
        event,
        TimesyncEvent::Reply(ReplyOutcome::Rejected(Rejection::RttOverAdaptiveGate))
    );
    assert_eq!(est.offset_ns(), Some(before));
    assert_eq!(est.rejections().rtt_over_adaptive_gate, 1);

    // Normal traffic goes on being fused.
    link.run(&mut est, 9 * S, 10 * S);
    assert!(error_ms(&est, OFFSET).abs() < 1.0);
}

#[test]
fn a_reply_to_no_request_is_refused() {
    let mut est = estimator();
    let mut link = Link::new(13);
    // Before any request: refused, and still no offset.
    let forged = TIMESYNC_DATA {
        tc1: 11 * S as i64,
        ts1: 123_456,
    };
    assert_eq!(
        est.handle(&forged, Timestamp::from_nanos(S)),
        TimesyncEvent::Reply(ReplyOutcome::Rejected(Rejection::NoRequest))
    );
    assert_eq!(est.offset_ns(), None);

    link.run(&mut est, S, 3 * S);
    let before = est.offset_ns();
    // A ts1 never sent, and a second answer to a request already answered.
    let forged = TIMESYNC_DATA {
        tc1: 20 * S as i64,
        ts1: (3 * S - 5 * MS) as i64,
    };
    assert!(matches!(
        est.handle(&forged, Timestamp::from_nanos(3 * S)),
        TimesyncEvent::Reply(ReplyOutcome::Rejected(Rejection::NoRequest))
    ));
    let t = 3 * S;
    let req = request(&mut est, Timestamp::from_nanos(t));
    let reply = answer(&req, link.remote_at(t + 3 * MS)).expect("answered");
    assert!(matches!(
        est.handle(&reply, Timestamp::from_nanos(t + 6 * MS)),
        TimesyncEvent::Reply(ReplyOutcome::Accepted { .. })
    ));
    let after_one = est.offset_ns();
    assert_eq!(
        est.handle(&reply, Timestamp::from_nanos(t + 7 * MS)),
        TimesyncEvent::Reply(ReplyOutcome::Rejected(Rejection::NoRequest))
    );
    assert_eq!(est.offset_ns(), after_one);
    assert_ne!(before, None);
    assert_eq!(est.rejections().no_request, 3);
}

#[test]
fn a_local_clock_going_backwards_is_refused() {
    let mut est = estimator();
    let req = request(&mut est, Timestamp::from_nanos(2 * S));
    let reply = answer(&req, Timestamp::from_nanos(12 * S)).expect("answered");
    // Received "before" it was sent.
    assert_eq!(
        est.handle(&reply, Timestamp::from_nanos(S)),
        TimesyncEvent::Reply(ReplyOutcome::Rejected(Rejection::ClockBackwards))
    );
    assert_eq!(est.offset_ns(), None);
    assert_eq!(est.rejections().clock_backwards, 1);
}

#[test]
fn a_remote_clock_jump_is_followed_after_the_reset() {
    let mut est = estimator();
    let mut link = Link::new(14);
    link.run(&mut est, S, 7 * S);
    assert!(est.health().converged);
    link.offset = OFFSET + 2 * S as i64;
    let mut t = 7 * S;
    let mut outcomes = Vec::new();
    for _ in 0..5 {
        match link.exchange(&mut est, t) {
            TimesyncEvent::Reply(o) => outcomes.push(o),
            other => panic!("unexpected {other:?}"),
        }
        t += 100 * MS;
    }
    // Four deviant samples are held back, the fifth restarts the filter.
    assert!(
        outcomes[..4]
            .iter()
            .all(|o| *o == ReplyOutcome::Rejected(Rejection::Deviant))
    );
    assert!(matches!(outcomes[4], ReplyOutcome::Reset { .. }));
    let health = est.health();
    assert_eq!(health.resets, 1);
    assert_eq!(health.samples_since_reset, 1);
    assert!(!health.converged);
    assert_eq!(est.rejections().deviant, 4);
    link.run(&mut est, t, t + 6 * S);
    let err = error_ms(&est, link.offset);
    eprintln!("after a +2 s remote jump and 6 s more: offset error {err:.3} ms");
    assert!(err.abs() < 1.0, "offset error {err} ms");
    assert!(est.health().converged);
}

#[test]
fn a_remote_capture_time_maps_onto_the_local_clock() {
    let mut est = estimator();
    let mut link = Link::new(15);
    assert_eq!(est.to_local(Timestamp::from_nanos(12 * S)), None);
    link.run(&mut est, S, 7 * S);
    // A camera frame captured at local 6.789 s carries the ground station's 16.789 s.
    let capture_local = 6_789 * MS;
    let capture_remote = link.remote_at(capture_local);
    let mapped = est.to_local(capture_remote).expect("synced");
    let err = mapped.secs_since(Timestamp::from_nanos(capture_local)) * 1e3;
    eprintln!("to_local of a remote capture time: error {err:.3} ms");
    assert!(err.abs() < 1.0, "to_local error {err} ms");
    let back = est.to_remote(mapped).expect("synced");
    assert_eq!(back, capture_remote);
    // Remote times before the local epoch saturate at 0.
    assert_eq!(
        est.to_local(Timestamp::from_nanos(S)),
        Some(Timestamp::ZERO)
    );
}

#[test]
fn requests_are_answered_and_bad_configurations_refused() {
    let mut est = estimator();
    let msg = request_message(&mut est, Timestamp::from_nanos(5 * S));
    let MavMessage::TIMESYNC(req) = msg else {
        panic!("not a TIMESYNC")
    };
    assert_eq!((req.tc1, req.ts1), (0, 5 * S as i64));
    // The estimator answers a request with its own clock, ts1 echoed.
    match est.handle(&req, Timestamp::from_nanos(7 * S)) {
        TimesyncEvent::Answer(a) => assert_eq!((a.tc1, a.ts1), (7 * S as i64, 5 * S as i64)),
        other => panic!("unexpected {other:?}"),
    }
    // A responder at its epoch does not answer with tc1 = 0, which would read as a request.
    assert_eq!(answer(&req, Timestamp::ZERO).map(|a| a.tc1), Some(1));
    assert!(answer(&TIMESYNC_DATA { tc1: 3, ts1: 4 }, Timestamp::ZERO).is_none());

    for bad in [
        TimesyncConfig {
            alpha_fast: 0.0,
            ..TimesyncConfig::default()
        },
        TimesyncConfig {
            alpha_slow: f64::NAN,
            ..TimesyncConfig::default()
        },
        TimesyncConfig {
            adaptive_rtt_factor: 0.5,
            ..TimesyncConfig::default()
        },
        TimesyncConfig {
            max_rtt_ns: 0,
            ..TimesyncConfig::default()
        },
        TimesyncConfig {
            jump_samples: 0,
            ..TimesyncConfig::default()
        },
    ] {
        assert!(TimesyncEstimator::new(bad).is_err());
    }
}

/// A loopback ground station thread: answers every TIMESYNC request with its clock, which is
/// the shared epoch's elapsed time plus 10 s.
#[test]
fn converges_over_real_udp_datagrams() {
    let epoch = Instant::now();
    let local_now = move || Timestamp::from_nanos(epoch.elapsed().as_nanos() as u64);
    let ground = UdpSocket::bind("127.0.0.1:0").expect("bind");
    let ground_addr = ground.local_addr().expect("addr");
    ground
        .set_read_timeout(Some(Duration::from_millis(50)))
        .expect("timeout");
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let stop_gs = stop.clone();
    let station = std::thread::spawn(move || {
        let mut buf = [0u8; 512];
        let mut answered = 0u32;
        while !stop_gs.load(std::sync::atomic::Ordering::Relaxed) {
            let Ok((n, from)) = ground.recv_from(&mut buf) else {
                continue;
            };
            let mut reader = MavlinkReader::new(&buf[..n]);
            if let Ok((_, MavMessage::TIMESYNC(req))) = reader.read_any_message::<MavMessage>() {
                let own = Timestamp::from_nanos(local_now().as_nanos() + 10 * S);
                if let Some(reply) = answer(&req, own) {
                    ground
                        .send_to(&encode(250, MavMessage::TIMESYNC(reply)), from)
                        .expect("send");
                    answered += 1;
                }
            }
        }
        answered
    });

    let board = UdpSocket::bind("127.0.0.1:0").expect("bind");
    board
        .set_read_timeout(Some(Duration::from_millis(100)))
        .expect("timeout");
    let mut est = estimator();
    let mut buf = [0u8; 512];
    let mut rtts = Vec::new();
    for _ in 0..40 {
        let msg = request_message(&mut est, local_now());
        board.send_to(&encode(2, msg), ground_addr).expect("send");
        if let Ok(n) = board.recv(&mut buf) {
            let now = local_now();
            let mut reader = MavlinkReader::new(&buf[..n]);
            if let Ok((_, MavMessage::TIMESYNC(reply))) = reader.read_any_message::<MavMessage>() {
                if let TimesyncEvent::Reply(ReplyOutcome::Accepted { rtt_ns, .. }) =
                    est.handle(&reply, now)
                {
                    rtts.push(rtt_ns);
                }
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let answered = station.join().expect("station");
    let err = error_ms(&est, OFFSET);
    let max_rtt = rtts.iter().max().copied().unwrap_or(0) as f64 / 1e3;
    eprintln!(
        "UDP loopback: {answered} answered, {} fused, max rtt {max_rtt:.0} µs, offset error {err:.4} ms",
        rtts.len()
    );
    assert!(rtts.len() >= 30, "only {} replies fused", rtts.len());
    assert!(err.abs() < 1.0, "offset error {err} ms");
}

fn encode(system: u8, message: MavMessage) -> Vec<u8> {
    let mut out = Vec::new();
    let header = MavHeader {
        system_id: u32::from(system),
        component_id: 1,
        sequence: 0,
    };
    write_v2_msg(&mut out, header, &message).expect("encodes");
    out
}
