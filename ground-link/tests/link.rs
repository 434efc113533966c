//! `GroundLink` against a `GroundStation` (or a bare socket playing one) over real UDP on the
//! loopback, ephemeral ports. Both clocks share one `epoch`, so the true offset is the
//! station's configured `clock_offset_ns`.
//!
//! Timing-sensitive tests (real threads, real sleeps, wall-clock bounds) say so in their doc
//! comment; the whole binary runs in nextest's `real-time` group (`binary(link)`).

use ground_link::timesync::TimesyncConfig;
use ground_link::{
    FixFeed, GroundLink, GroundLinkConfig, GroundLinkError, GroundLinkStats, GroundStation,
    GroundStationConfig, LegDelay, ONBOARD_COMPUTER_COMPONENT, StationFix,
    VISUAL_INERTIAL_ODOMETRY_COMPONENT,
};
use mavlink::dialects::common::{HEARTBEAT_DATA, MavMessage, TIMESYNC_DATA};
use mavlink::{MavHeader, MavlinkReader, write_v2_msg};
use rig_api::{PoseFix, PositionFeed, Timestamp};
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

const MS: i64 = 1_000_000;
const S: i64 = 1_000 * MS;
const OFFSET: i64 = 10 * S;
const GROUND: u8 = 250;
const SIM: u8 = 2;
const SIM_SYSTEM: u8 = 12;

fn loopback() -> SocketAddr {
    SocketAddr::from(([127, 0, 0, 1], 0))
}

fn link_config(ground_station: SocketAddr, timesync: TimesyncConfig) -> GroundLinkConfig {
    GroundLinkConfig {
        bind: loopback(),
        ground_station,
        simulator: SIM,
        system_id: SIM_SYSTEM,
        component_id: ONBOARD_COMPUTER_COMPONENT,
        ground_system_id: GROUND,
        ground_component_id: VISUAL_INERTIAL_ODOMETRY_COMPONENT,
        timesync_interval: Duration::from_millis(50),
        timesync,
        fix_queue: 16,
    }
}

/// A quick-converging estimator: 10 samples (0.5 s at 20 Hz).
fn quick() -> TimesyncConfig {
    TimesyncConfig {
        convergence_samples: 10,
        ..TimesyncConfig::default()
    }
}

fn ground_station(epoch: Instant, delay: Option<LegDelay>) -> GroundStation {
    GroundStation::start(
        GroundStationConfig {
            answer_delay: delay,
            ..GroundStationConfig::new(loopback(), GROUND, OFFSET)
        },
        epoch,
    )
    .expect("station starts")
}

fn start(config: GroundLinkConfig, epoch: Instant) -> (GroundLink, FixFeed) {
    GroundLink::start(config, epoch).expect("link starts")
}

fn local_now(epoch: Instant) -> Timestamp {
    Timestamp::from_nanos(epoch.elapsed().as_nanos() as u64)
}

fn fix(capture_time: Timestamp, x_m: f64) -> StationFix {
    StationFix {
        capture_time,
        x_m,
        y_m: 1.5,
        heading_rad: 0.3,
        sigma_pos_m: 0.002,
        sigma_heading_rad: 0.01,
    }
}

/// Poll `cond` every 2 ms for up to `timeout`.
fn wait_until(timeout: Duration, mut cond: impl FnMut() -> bool) -> bool {
    let until = Instant::now() + timeout;
    loop {
        if cond() {
            return true;
        }
        if Instant::now() >= until {
            return false;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn wait_converged(link: &GroundLink, timeout: Duration) -> bool {
    wait_until(timeout, || link.timesync().converged)
}

fn drain(feed: &mut FixFeed) -> Vec<PoseFix> {
    let mut out = Vec::new();
    while let Some(f) = feed.next_fix().expect("the feed never fails") {
        out.push(f);
    }
    out
}

fn offset_error_ms(link: &GroundLink) -> f64 {
    (link.timesync().offset_ns.expect("an offset") - OFFSET) as f64 / MS as f64
}

/// Timing-sensitive (real clock, real sleeps). The station's clock is 10 s ahead and its
/// answers take 0.5 ms + U(0, 5 ms) on each leg: the link's estimate converges within 1 ms of
/// 10 s, and fixes the station stamps with its own clock come out of `FixFeed` stamped
/// within 2 ms of the on-board time they were captured at.
#[test]
fn converges_on_a_clock_ten_seconds_ahead_and_maps_capture_times() {
    let epoch = Instant::now();
    let station = ground_station(
        epoch,
        Some(LegDelay {
            fixed: Duration::from_micros(500),
            jitter: Duration::from_millis(5),
            seed: 21,
        }),
    );
    let (link, mut feed) = start(
        link_config(station.local_addr(), TimesyncConfig::default()),
        epoch,
    );
    let started = Instant::now();
    // 50 samples at 20 Hz: 2.5 s.
    assert!(
        wait_converged(&link, Duration::from_secs(8)),
        "not converged"
    );
    let converged_after = started.elapsed();
    std::thread::sleep(Duration::from_secs(1));
    let err = offset_error_ms(&link);
    let health = link.timesync();
    eprintln!(
        "converged after {:.2} s; 1 s later offset error {err:.3} ms, filtered rtt {:.2} ms, \
         {} accepted, {} rejected",
        converged_after.as_secs_f64(),
        health.rtt_ns.unwrap_or(0) as f64 / 1e6,
        health.accepted,
        health.rejected,
    );
    assert!(err.abs() < 1.0, "offset error {err} ms");

    let mut captured = Vec::new();
    for i in 0..10 {
        let local = local_now(epoch);
        let remote = station.now();
        captured.push(local);
        station
            .send_fix(link.local_addr(), &fix(remote, f64::from(i)))
            .expect("send");
        std::thread::sleep(Duration::from_millis(20));
    }
    let mut fixes = Vec::new();
    assert!(wait_until(Duration::from_secs(1), || {
        fixes.extend(drain(&mut feed));
        fixes.len() >= 10
    }));
    let mut worst: f64 = 0.0;
    for (i, (f, local)) in fixes.iter().zip(&captured).enumerate() {
        assert_eq!(f.simulator, SIM);
        assert!((f.x_m - i as f64).abs() < 1e-6, "fix {i} out of order");
        assert!((f.sigma_pos_m - 0.002).abs() < 1e-6);
        let e = f.capture_time.secs_since(*local) * 1e3;
        worst = worst.max(e.abs());
    }
    eprintln!("10 fixes: worst capture-time error on the local clock {worst:.3} ms");
    assert!(worst < 2.0, "capture time off by {worst} ms");
    let stats = link.stats();
    assert_eq!(stats.fixes_queued, 10);
    assert_eq!(stats.dropped_unsynced + stats.dropped_queue_full, 0);
    assert!(stats.timesync_requests_sent >= 60, "{stats:?}");
    assert!(stats.timesync_replies_accepted >= 50, "{stats:?}");
    assert!(station.answered() >= 60);
    link.stop();
    station.stop();
}

/// Timing-sensitive (waits for convergence on the real clock). ODOMETRY from another socket
/// (right ids), from another system id, from another component id, with a NaN position, a
/// datagram that is not MAVLink are each refused and counted once, a heartbeat is counted as
/// the station's liveness; only the good fix reaches the feed.
#[test]
fn fixes_from_another_address_system_or_component_are_refused_and_counted() {
    let epoch = Instant::now();
    let station = ground_station(epoch, None);
    let impostor = ground_station(epoch, None);
    let (link, mut feed) = start(link_config(station.local_addr(), quick()), epoch);
    assert!(wait_converged(&link, Duration::from_secs(5)));
    let to = link.local_addr();
    let now = station.now();

    impostor.send_fix(to, &fix(now, 1.0)).expect("send");
    station
        .send_fix_as(to, 7, VISUAL_INERTIAL_ODOMETRY_COMPONENT, &fix(now, 2.0))
        .expect("send");
    station
        .send_fix_as(to, GROUND, 1, &fix(now, 3.0))
        .expect("send");
    station.send_fix(to, &fix(now, f64::NAN)).expect("send");
    station
        .send_datagram(to, b"\xfd\x09garbage, not a frame")
        .expect("send");
    station
        .send_message_as(
            to,
            GROUND,
            VISUAL_INERTIAL_ODOMETRY_COMPONENT,
            &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
        )
        .expect("send");
    station.send_fix(to, &fix(now, 4.0)).expect("send");

    assert!(wait_until(Duration::from_secs(2), || {
        link.stats().fixes_queued >= 1
    }));
    let s = link.stats();
    eprintln!("{s:?}");
    let one_each = [
        ("refused_source_address", s.refused_source_address),
        ("refused_system", s.refused_system),
        ("refused_component", s.refused_component),
        ("refused_non_finite", s.refused_non_finite),
        ("refused_parse", s.refused_parse),
        ("fixes_queued", s.fixes_queued),
    ];
    for (name, count) in one_each {
        assert_eq!(count, 1, "{name}");
    }
    // The heartbeat is the ground station's liveness (the station sends its own at 1 Hz too).
    assert!(s.heartbeats >= 1, "heartbeats");
    assert_eq!(s.ignored_messages, 0);
    assert!(link.clock_map().last_heartbeat().is_some());
    assert_eq!(s.dropped_unsynced, 0);
    let fixes = drain(&mut feed);
    assert_eq!(fixes.len(), 1);
    assert!((fixes[0].x_m - 4.0).abs() < 1e-6);
    // The impostor's socket got nothing from the link: it never asked.
    assert_eq!(impostor.answered(), 0);
}

/// Timing-sensitive (reads the estimator's state while it runs). A fix is dropped and counted
/// while the offset is not converged, even once the first replies gave a rough offset; after
/// convergence the same kind of fix goes through.
#[test]
fn fixes_before_convergence_are_dropped_and_counted() {
    let epoch = Instant::now();
    let station = ground_station(epoch, None);
    let config = link_config(
        station.local_addr(),
        TimesyncConfig {
            convergence_samples: 30,
            ..TimesyncConfig::default()
        },
    );
    let (link, mut feed) = start(config, epoch);
    // A rough offset from the first two replies, far from the 30 needed (1.5 s).
    assert!(wait_until(Duration::from_secs(2), || link
        .timesync()
        .accepted
        >= 2));
    assert!(!link.timesync().converged);
    let to = link.local_addr();
    for i in 0..3 {
        station
            .send_fix(to, &fix(station.now(), f64::from(i)))
            .expect("send");
    }
    assert!(wait_until(Duration::from_secs(1), || {
        link.stats().dropped_unsynced >= 3
    }));
    assert!(
        !link.timesync().converged,
        "converged too early for the test"
    );
    let s = link.stats();
    assert_eq!((s.dropped_unsynced, s.fixes_queued), (3, 0));
    assert_eq!(feed.next_fix().expect("feed"), None);

    assert!(wait_converged(&link, Duration::from_secs(5)));
    station
        .send_fix(to, &fix(station.now(), 9.0))
        .expect("send");
    assert!(wait_until(Duration::from_secs(1), || {
        link.stats().fixes_queued >= 1
    }));
    let fixes = drain(&mut feed);
    assert_eq!(fixes.len(), 1);
    assert!((fixes[0].x_m - 9.0).abs() < 1e-6);
    assert_eq!(link.stats().dropped_unsynced, 3);
}

/// Timing-sensitive (a 35 ms hold against a 20 ms gate on the real clock). The station holds
/// one answer back 35 ms on its way down; with `max_rtt_ns` = 20 ms the link refuses it as
/// over the gate. The filter gain is 0.5 and the adaptive gate is out of reach (40 ms floor),
/// so were it fused, that sample (17.5 ms off) would move the offset by about 9 ms.
#[test]
fn a_round_trip_over_the_gate_is_refused_through_the_link() {
    let epoch = Instant::now();
    let station = ground_station(epoch, None);
    let config = link_config(
        station.local_addr(),
        TimesyncConfig {
            max_rtt_ns: 20 * MS as u64,
            adaptive_rtt_floor_ns: 40 * MS as u64,
            alpha_fast: 0.5,
            alpha_slow: 0.5,
            convergence_samples: 5,
            ..TimesyncConfig::default()
        },
    );
    let (link, _feed) = start(config, epoch);
    assert!(wait_converged(&link, Duration::from_secs(5)));
    std::thread::sleep(Duration::from_millis(200));
    let before = link.stats().timesync_replies_rejected;
    let offset_before = offset_error_ms(&link);

    station.delay_next_answer(Duration::from_millis(35));
    let mut worst_ms: f64 = 0.0;
    let refused = wait_until(Duration::from_secs(2), || {
        worst_ms = worst_ms.max(offset_error_ms(&link).abs());
        link.stats().timesync_replies_rejected.rtt_over_gate > before.rtt_over_gate
    });
    // A few more exchanges after the refusal.
    let settle = Instant::now();
    while settle.elapsed() < Duration::from_millis(200) {
        worst_ms = worst_ms.max(offset_error_ms(&link).abs());
        std::thread::sleep(Duration::from_millis(2));
    }
    let after = link.stats().timesync_replies_rejected;
    eprintln!(
        "gate: offset error before {offset_before:.3} ms, worst while held {worst_ms:.3} ms, \
         rtt_over_gate {} -> {}",
        before.rtt_over_gate, after.rtt_over_gate
    );
    assert!(refused, "the held answer was not refused: {after:?}");
    assert_eq!(after.rtt_over_gate, before.rtt_over_gate + 1);
    assert!(worst_ms < 2.0, "offset moved to {worst_ms} ms off");
    assert!(link.timesync().converged);
}

/// Timing-sensitive (wall-clock bound on each call). `next_fix` on an empty queue returns
/// `None` at once, on another thread (`FixFeed` is `Send`), with nothing received yet.
#[test]
fn next_fix_returns_none_at_once_on_an_empty_queue() {
    fn assert_send<T: Send>() {}
    assert_send::<FixFeed>();
    let epoch = Instant::now();
    let station = ground_station(epoch, None);
    let (link, mut feed) = start(link_config(station.local_addr(), quick()), epoch);
    assert!(feed.is_empty());
    assert_eq!(feed.capacity(), 16);
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut worst = Duration::ZERO;
        let mut any = false;
        let begin = Instant::now();
        for _ in 0..10_000 {
            let t = Instant::now();
            any |= feed.next_fix().expect("feed").is_some();
            worst = worst.max(t.elapsed());
        }
        // The receiver may be gone if the test already failed.
        let _ = tx.send((any, worst, begin.elapsed()));
    });
    let (any, worst, total) = rx
        .recv_timeout(Duration::from_secs(2))
        .expect("next_fix blocked on an empty queue");
    eprintln!(
        "10 000 next_fix on an empty queue: {:.1} ms in all, worst call {:.1} µs",
        total.as_secs_f64() * 1e3,
        worst.as_secs_f64() * 1e6
    );
    assert!(!any, "a fix out of nowhere");
    assert!(
        total < Duration::from_millis(100),
        "{total:?} for 10 000 calls"
    );
    assert!(worst < Duration::from_millis(5), "one call took {worst:?}");
    let stopping = Instant::now();
    link.stop();
    let stop_took = stopping.elapsed();
    eprintln!("stop took {:.1} ms", stop_took.as_secs_f64() * 1e3);
    assert!(stop_took < Duration::from_millis(200));
}

/// Timing-sensitive (request period on the real clock). With the queue full, further fixes
/// are dropped and counted, and the oldest are kept.
#[test]
fn a_full_queue_drops_and_counts() {
    let epoch = Instant::now();
    let station = ground_station(epoch, None);
    let config = GroundLinkConfig {
        fix_queue: 2,
        ..link_config(station.local_addr(), quick())
    };
    let (link, mut feed) = start(config, epoch);
    assert!(wait_converged(&link, Duration::from_secs(5)));
    for i in 0..4 {
        station
            .send_fix(link.local_addr(), &fix(station.now(), f64::from(i)))
            .expect("send");
    }
    assert!(wait_until(Duration::from_secs(1), || {
        let s = link.stats();
        s.fixes_queued + s.dropped_queue_full >= 4
    }));
    let s = link.stats();
    assert_eq!((s.fixes_queued, s.dropped_queue_full), (2, 2));
    let xs: Vec<f64> = drain(&mut feed).iter().map(|f| f.x_m).collect();
    assert_eq!(xs, vec![0.0, 1.0]);
}

fn read_timesync(socket: &UdpSocket) -> Option<(MavHeader, TIMESYNC_DATA, Instant)> {
    let mut buf = [0u8; 512];
    let n = socket.recv(&mut buf).ok()?;
    let at = Instant::now();
    let mut reader = MavlinkReader::new(&buf[..n]);
    match reader.read_any_message::<MavMessage>() {
        Ok((header, MavMessage::TIMESYNC(t))) => Some((header, t, at)),
        _ => None,
    }
}

/// Timing-sensitive (request period on the real clock). A bare socket plays the ground
/// station: the link's requests carry its ids, `tc1 = 0` and its clock in `ts1`, come every
/// 50 ms; the ground station's own request is answered with the on-board clock; a reply to
/// no request is refused and counted.
#[test]
fn requests_carry_our_ids_and_the_ground_stations_requests_are_answered() {
    let epoch = Instant::now();
    let ground = UdpSocket::bind(loopback()).expect("bind");
    ground
        .set_read_timeout(Some(Duration::from_millis(500)))
        .expect("timeout");
    let (link, _feed) = start(
        link_config(ground.local_addr().expect("addr"), quick()),
        epoch,
    );

    let mut arrivals = Vec::new();
    for _ in 0..6 {
        let (header, req, at) = read_timesync(&ground).expect("a TIMESYNC request");
        assert_eq!(header.system_id, u32::from(SIM_SYSTEM));
        assert_eq!(header.component_id, ONBOARD_COMPUTER_COMPONENT);
        assert_eq!(req.tc1, 0);
        let local = at.saturating_duration_since(epoch).as_nanos() as i64;
        assert!(
            (local - req.ts1).abs() < 20 * MS,
            "ts1 {} vs {local}",
            req.ts1
        );
        arrivals.push(at);
    }
    let span = arrivals[5].duration_since(arrivals[0]).as_secs_f64() * 1e3 / 5.0;
    eprintln!("request period {span:.2} ms (configured 50 ms)");
    assert!((span - 50.0).abs() < 10.0, "period {span} ms");

    let link_addr = link.local_addr();
    let encode = |message: TIMESYNC_DATA| {
        let mut out = Vec::new();
        let header = MavHeader {
            system_id: u32::from(GROUND),
            component_id: VISUAL_INERTIAL_ODOMETRY_COMPONENT,
            sequence: 0,
        };
        write_v2_msg(&mut out, header, &MavMessage::TIMESYNC(message)).expect("encodes");
        out
    };
    let asked_at = local_now(epoch).as_nanos() as i64;
    ground
        .send_to(&encode(TIMESYNC_DATA { tc1: 0, ts1: 42 }), link_addr)
        .expect("send");
    let mut answer = None;
    for _ in 0..20 {
        match read_timesync(&ground) {
            Some((_, t, _)) if t.ts1 == 42 => {
                answer = Some(t);
                break;
            }
            _ => {}
        }
    }
    let answer = answer.expect("our request answered");
    assert!(
        (answer.tc1 - asked_at).abs() < 20 * MS,
        "answered with {} at local {asked_at}",
        answer.tc1
    );
    ground
        .send_to(
            &encode(TIMESYNC_DATA {
                tc1: 5,
                ts1: 12_345,
            }),
            link_addr,
        )
        .expect("send");
    assert!(wait_until(Duration::from_secs(1), || {
        link.stats().timesync_replies_rejected.no_request >= 1
    }));
    let s: GroundLinkStats = link.stats();
    assert_eq!(s.timesync_requests_answered, 1);
    assert_eq!(s.timesync_replies_rejected.no_request, 1);
    assert_eq!(s.timesync_replies_accepted, 0);
    assert!(s.timesync_requests_sent >= 6);
    assert_eq!(link.timesync().offset_ns, None);
}

/// Not timing-sensitive. A request that cannot be sent (an IPv6 ground station for an IPv4
/// socket) is counted, and bad configurations are refused at start.
#[test]
fn send_errors_are_counted_and_bad_configurations_refused() {
    let epoch = Instant::now();
    let unreachable: SocketAddr = "[::1]:9".parse().expect("addr");
    let (link, _feed) = start(link_config(unreachable, quick()), epoch);
    assert!(wait_until(Duration::from_secs(2), || {
        link.stats().timesync_send_errors >= 2
    }));
    assert_eq!(link.stats().timesync_requests_sent, 0);
    drop(link);

    let ground = loopback();
    let bad_queue = GroundLinkConfig {
        fix_queue: 0,
        ..link_config(ground, quick())
    };
    assert!(matches!(
        GroundLink::start(bad_queue, epoch),
        Err(GroundLinkError::Config(_))
    ));
    let bad_interval = GroundLinkConfig {
        timesync_interval: Duration::ZERO,
        ..link_config(ground, quick())
    };
    assert!(matches!(
        GroundLink::start(bad_interval, epoch),
        Err(GroundLinkError::Config(_))
    ));
    let bad_timesync = link_config(
        ground,
        TimesyncConfig {
            alpha_fast: 0.0,
            ..TimesyncConfig::default()
        },
    );
    assert!(matches!(
        GroundLink::start(bad_timesync, epoch),
        Err(GroundLinkError::Timesync(_))
    ));
    let taken = UdpSocket::bind(loopback()).expect("bind");
    let busy = GroundLinkConfig {
        bind: taken.local_addr().expect("addr"),
        ..link_config(ground, quick())
    };
    assert!(matches!(
        GroundLink::start(busy, epoch),
        Err(GroundLinkError::Bind { .. })
    ));
}

/// Timing-sensitive. A flight given a start instant: the on-board epoch is 1.5 s ahead when
/// the link starts. TIMESYNC converges before the epoch (on the link's own clock), a fix
/// captured before the epoch is dropped and counted, and one captured after it comes out on
/// the on-board clock (time since the epoch).
#[test]
fn with_the_epoch_ahead_timesync_converges_before_it_and_fixes_come_out_on_the_onboard_clock() {
    let station_epoch = Instant::now();
    let station = ground_station(station_epoch, None);
    let onboard_epoch = Instant::now() + Duration::from_millis(1500);
    let (link, mut feed) = start(link_config(station.local_addr(), quick()), onboard_epoch);
    assert!(
        wait_converged(&link, Duration::from_secs(1)),
        "TIMESYNC did not converge before the epoch"
    );
    assert!(Instant::now() < onboard_epoch, "the test was too slow");
    station
        .send_fix(link.local_addr(), &fix(station.now(), 1.0))
        .expect("send");
    assert!(wait_until(Duration::from_millis(500), || {
        link.stats().dropped_before_epoch == 1
    }));
    assert!(drain(&mut feed).is_empty(), "a fix from before the epoch");

    std::thread::sleep(
        onboard_epoch.saturating_duration_since(Instant::now()) + Duration::from_millis(300),
    );
    let captured = local_now(onboard_epoch);
    station
        .send_fix(link.local_addr(), &fix(station.now(), 2.0))
        .expect("send");
    let mut fixes = Vec::new();
    assert!(wait_until(Duration::from_secs(1), || {
        fixes.extend(drain(&mut feed));
        !fixes.is_empty()
    }));
    let e_ms = fixes[0].capture_time.secs_since(captured) * 1e3;
    eprintln!("capture time on the on-board clock off by {e_ms:.3} ms");
    assert!(e_ms.abs() < 2.0, "capture time off by {e_ms} ms");
    let stats = link.stats();
    assert_eq!(stats.dropped_unsynced, 0, "{stats:?}");
    link.stop();
    station.stop();
}

/// Timing-sensitive. Once TIMESYNC has converged, the clock map puts a ground-station time on
/// the on-board clock (a `start --at`), lock-free, within the round trip's error.
#[test]
fn the_clock_map_puts_ground_station_time_on_the_onboard_clock() {
    let epoch = Instant::now();
    let station = ground_station(epoch, None);
    let (link, _feed) = start(link_config(station.local_addr(), quick()), epoch);
    let map = link.clock_map();
    assert_eq!(
        map.to_onboard(station.now()),
        None,
        "nothing before convergence"
    );
    assert!(wait_converged(&link, Duration::from_secs(5)));
    let ground = station.now();
    let onboard = map.to_onboard(ground).expect("converged");
    let error_ns = onboard.as_nanos() as i128 - local_now(epoch).as_nanos() as i128;
    assert!(error_ns.abs() < 5_000_000, "mapped {error_ns} ns off");
    let offset = map.offset_ns().expect("converged");
    assert!(
        (offset - OFFSET).abs() < 5_000_000,
        "offset {offset} ns, true {OFFSET}"
    );
    link.stop();
    station.stop();
}
