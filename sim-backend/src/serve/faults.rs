//! Faults injected into a real-time run (docs/fault-injection.md): the scenario's
//! `[[faults]]` (and `--faults <file>`), each injected at plant time `at_s` into the real
//! transports or processes, undone after `for_s` where it can be, and recorded in
//! `summary.json` under `realtime.faults`.
//!
//! - gyro: `gyro-loss` (nothing more written), `gyro-garble` (one random bit of every byte
//!   flipped), `gyro-pty-close` (the pseudo-terminal's master closed: the reader sees a
//!   hang-up), `gyro-freeze` (the last message sent again and again, counter included);
//! - position: `camera-loss` / `fixes-stop` (no more ODOMETRY), `frozen-pose` /
//!   `fixes-freeze` (the last fix before the fault, re-stamped with each new capture time);
//! - ground link, through a [`Relay`] between the station and the program (set up only for a
//!   simulator with such a fault): `datagram-corrupt` (a bit of every ODOMETRY datagram's
//!   payload flipped: its CRC fails on board), `ground-link-drop` (every datagram dropped,
//!   both ways: ODOMETRY, TIMESYNC requests and answers), `ground-heartbeat-drop` (only the
//!   station's HEARTBEATs to the program dropped);
//! - reel (a formation): `reel-pty-close` (the served twin's slave stopped, its pty closed),
//!   `reel-garble` (every reply's CRC broken by a flipped byte), `reel-fault` (the twin's
//!   controller reports its drive-supply fault bit), `gauge-offset` (the outer gauges read
//!   `offset_n` off);
//! - process (`hil` only, which knows the pids): `sigstop` (SIGCONT after `for_s`), `kill9`,
//!   `starve` (stopped around each of the program's cycle deadlines, from its clock offset,
//!   so every cycle wakes late);
//! - plant: `air-empty` (the thrusters give no thrust from then on).
//!
//! [`detect`] finds, in a simulator's flight log, when the program latched its safe mode
//! after a fault and when its valves closed for good.

use super::board::ValveBoard;
use super::gyro::GyroOut;
use super::judge::{CycleMode, FlownLog};
use super::{ServeError, io};
use crate::world::SimWorld;
use rig_api::planar::SplitMix64;
use serde::Serialize;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::Duration;
use testbed_config::{Fault, FaultKind};

/// The pids of the `fly` processes of a run, by simulator id, as the launcher learns them.
pub type FlyPids = Arc<Mutex<Vec<(u8, u32)>>>;

/// MAVLink's ODOMETRY message id.
const ODOMETRY_ID: u32 = 331;
/// MAVLink's HEARTBEAT message id.
const HEARTBEAT_ID: u32 = 0;
/// `starve`: the process is stopped from this long before each cycle deadline ...
const STARVE_LEAD_NS: i128 = 10_000_000;
/// ... until this fraction of a cycle after it (beyond `safety.late_cycle_ms`, half a cycle).
const STARVE_LATE_FRACTION: f64 = 0.6;
/// How long a relay thread waits in `recv_from` before it looks at the stop flag.
const RELAY_WAIT: Duration = Duration::from_millis(20);

/// One injection, as recorded in `summary.json` (`realtime.faults[]`).
#[derive(Clone, Debug, Serialize)]
pub struct FaultRecord {
    /// The kind, as written in the file.
    pub kind: String,
    /// The simulator.
    pub simulator: u8,
    /// When it was asked for, s of plant time.
    pub at_s: f64,
    /// How long it was asked to last, s (null: the rest of the run).
    pub for_s: Option<f64>,
    /// Plant time when serve injected it, s (null: never, see `error`).
    pub injected_at_s: Option<f64>,
    /// Plant time when serve undid it, s (null: never undone).
    pub undone_at_s: Option<f64>,
    /// The program's on-board time at the injection, s (null while its clock is not learnt
    /// from the valve channel).
    pub onboard_at_s: Option<f64>,
    /// Why it could not be injected (a pid not known yet, a signal refused).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// `air-empty`: impulse the plant's thrusters delivered after the injection, N s (0 by
    /// construction), and the valve open time commanded after it, s.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub impulse_after_n_s: Option<f64>,
    /// `air-empty`: valve open time the program commanded after the injection, s.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub valve_open_after_s: Option<f64>,
    /// `frozen-pose`: how far the body truly was from the frozen fix's position at the end
    /// of the run, m (what the program, pinned to the frozen pose, could not see).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub truth_off_frozen_pose_m: Option<f64>,
    /// What the flight log says the program did about it ([`detect`]; filled at judging).
    pub detection: Option<Detection>,
    #[serde(skip)]
    impulse_at_injection_n_s: f64,
    #[serde(skip)]
    valve_open_at_injection_s: f64,
}

/// How the program reacted to one fault, from its flight log and serve's watchdog.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Detection {
    /// On-board time of the first cycle at or after the injection that is not flying
    /// (mode not Running, [`is_flying`]: Braking, SafeHold, Abort), less the injection's, s.
    pub detected_after_s: Option<f64>,
    /// That cycle's mode.
    pub mode: Option<String>,
    /// That cycle's safe reason.
    pub reason: Option<String>,
    /// On-board time, less the injection's, of the first cycle from which every later
    /// cycle in the log commands every valve closed, s.
    pub valves_closed_after_s: Option<f64>,
    /// Serve's clock, less the injection's, of the first valve-power cut by the watchdog
    /// after the injection, s.
    pub watchdog_cut_after_s: Option<f64>,
    /// The last cycle in the log, less the injection's on-board time, s (how long the log
    /// goes on after it).
    pub log_ends_after_s: Option<f64>,
}

/// Whether an on-board mode (as the flight log names it) is flying its profile: Running.
/// After the start, Braking, SafeHold and Abort are the reactions to a fault.
pub fn is_flying(mode: &str) -> bool {
    mode == "Running"
}

/// What the log says happened after an injection at on-board time `onboard_at_s`.
pub fn detect(log: &FlownLog, onboard_at_s: f64) -> Detection {
    let after: Vec<&CycleMode> = log
        .modes
        .iter()
        .filter(|c| c.time_s >= onboard_at_s - 1e-9)
        .collect();
    let mut d = Detection::default();
    if let Some(c) = after.iter().find(|c| !is_flying(&c.mode)) {
        d.detected_after_s = Some(c.time_s - onboard_at_s);
        d.mode = Some(c.mode.clone());
        d.reason.clone_from(&c.safe_reason);
    }
    // The first cycle of the closed tail.
    let open_tail = after.iter().rposition(|c| !c.valves_closed);
    let first_closed = match open_tail {
        Some(i) => after.get(i + 1),
        None => after.first(),
    };
    d.valves_closed_after_s = first_closed.map(|c| c.time_s - onboard_at_s);
    d.log_ends_after_s = after.last().map(|c| c.time_s - onboard_at_s);
    d
}

/// The ground link of one simulator through serve: the program's ground station address is
/// the relay's `down` socket, the station sends to its `up` socket, and each direction is
/// forwarded by a thread that can drop or corrupt what passes.
pub(super) struct Relay {
    /// Where the station sends this simulator's fixes (and TIMESYNC answers go).
    pub up_addr: SocketAddr,
    /// The program's ground station address.
    pub down_addr: SocketAddr,
    flags: Arc<RelayFlags>,
    threads: Vec<JoinHandle<()>>,
}

#[derive(Default)]
struct RelayFlags {
    drop: AtomicBool,
    corrupt: AtomicBool,
    drop_heartbeats: AtomicBool,
    heartbeats_dropped: AtomicU64,
    stop: AtomicBool,
    dropped_up: AtomicU64,
    dropped_down: AtomicU64,
    corrupted: AtomicU64,
    forwarded_up: AtomicU64,
    forwarded_down: AtomicU64,
}

/// What a relay passed, dropped and corrupted (`realtime.links.relay`).
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct RelayCounts {
    /// The simulator.
    pub simulator: u8,
    /// Datagrams from the program forwarded to the station.
    pub forwarded_up: u64,
    /// Datagrams from the station forwarded to the program.
    pub forwarded_down: u64,
    /// Datagrams from the program dropped (`ground-link-drop`).
    pub dropped_up: u64,
    /// Datagrams to the program dropped (`ground-link-drop`).
    pub dropped_down: u64,
    /// ODOMETRY datagrams corrupted (`datagram-corrupt`).
    pub corrupted: u64,
    /// Station HEARTBEAT datagrams dropped (`ground-heartbeat-drop`).
    pub heartbeats_dropped: u64,
}

impl std::fmt::Debug for Relay {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Relay")
            .field("up_addr", &self.up_addr)
            .field("down_addr", &self.down_addr)
            .finish_non_exhaustive()
    }
}

impl Relay {
    /// Bind both sockets: `station` is the ground station's address, `fly` the program's
    /// bind address.
    pub fn bind(station: SocketAddr, fly: SocketAddr, seed: u64) -> Result<Relay, ServeError> {
        let bind = || {
            let s = UdpSocket::bind("127.0.0.1:0")?;
            s.set_read_timeout(Some(RELAY_WAIT))?;
            Ok::<_, std::io::Error>(Arc::new(s))
        };
        let up = bind().map_err(io("the ground link's relay"))?;
        let down = bind().map_err(io("the ground link's relay"))?;
        let up_addr = up.local_addr().map_err(io("the relay's address"))?;
        let down_addr = down.local_addr().map_err(io("the relay's address"))?;
        let flags = Arc::new(RelayFlags::default());
        let mut threads = Vec::new();
        // Program -> station.
        {
            let (from, to, flags) = (Arc::clone(&down), Arc::clone(&up), Arc::clone(&flags));
            threads.push(
                std::thread::Builder::new()
                    .name("relay-up".into())
                    .spawn(move || {
                        let mut buf = [0u8; 2048];
                        while !flags.stop.load(Ordering::Relaxed) {
                            let Ok((n, _)) = from.recv_from(&mut buf) else {
                                continue;
                            };
                            if flags.drop.load(Ordering::Relaxed) {
                                flags.dropped_up.fetch_add(1, Ordering::Relaxed);
                            } else if to.send_to(&buf[..n], station).is_ok() {
                                flags.forwarded_up.fetch_add(1, Ordering::Relaxed);
                            }
                        }
                    })
                    .map_err(io("starting the relay"))?,
            );
        }
        // Station -> program.
        {
            let (from, to, flags) = (Arc::clone(&up), Arc::clone(&down), Arc::clone(&flags));
            threads.push(
                std::thread::Builder::new()
                    .name("relay-down".into())
                    .spawn(move || {
                        let mut rng = SplitMix64::new(seed);
                        let mut buf = [0u8; 2048];
                        while !flags.stop.load(Ordering::Relaxed) {
                            let Ok((n, _)) = from.recv_from(&mut buf) else {
                                continue;
                            };
                            if flags.drop.load(Ordering::Relaxed) {
                                flags.dropped_down.fetch_add(1, Ordering::Relaxed);
                                continue;
                            }
                            if flags.drop_heartbeats.load(Ordering::Relaxed)
                                && carries(&buf[..n], HEARTBEAT_ID)
                            {
                                flags.heartbeats_dropped.fetch_add(1, Ordering::Relaxed);
                                continue;
                            }
                            if flags.corrupt.load(Ordering::Relaxed)
                                && corrupt_odometry(&mut buf[..n], &mut rng)
                            {
                                flags.corrupted.fetch_add(1, Ordering::Relaxed);
                            }
                            if to.send_to(&buf[..n], fly).is_ok() {
                                flags.forwarded_down.fetch_add(1, Ordering::Relaxed);
                            }
                        }
                    })
                    .map_err(io("starting the relay"))?,
            );
        }
        Ok(Relay {
            up_addr,
            down_addr,
            flags,
            threads,
        })
    }

    fn set_drop(&self, on: bool) {
        self.flags.drop.store(on, Ordering::Relaxed);
    }

    fn set_corrupt(&self, on: bool) {
        self.flags.corrupt.store(on, Ordering::Relaxed);
    }

    fn set_drop_heartbeats(&self, on: bool) {
        self.flags.drop_heartbeats.store(on, Ordering::Relaxed);
    }

    /// Stop both threads and say what passed.
    pub fn finish(mut self, simulator: u8) -> RelayCounts {
        self.flags.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
        let f = &self.flags;
        RelayCounts {
            simulator,
            forwarded_up: f.forwarded_up.load(Ordering::Relaxed),
            forwarded_down: f.forwarded_down.load(Ordering::Relaxed),
            dropped_up: f.dropped_up.load(Ordering::Relaxed),
            dropped_down: f.dropped_down.load(Ordering::Relaxed),
            corrupted: f.corrupted.load(Ordering::Relaxed),
            heartbeats_dropped: f.heartbeats_dropped.load(Ordering::Relaxed),
        }
    }
}

impl Drop for Relay {
    fn drop(&mut self) {
        self.flags.stop.store(true, Ordering::Relaxed);
    }
}

/// The MAVLink 2 frames of `datagram`: (start, message id, payload length, end).
fn frames(datagram: &[u8]) -> Vec<(usize, u32, usize, usize)> {
    let mut out = Vec::new();
    let mut i = 0;
    // 0xFD, len, incompat, compat, seq, sys, comp, msgid (3), payload, crc (2), signature (13).
    while i + 12 <= datagram.len() {
        if datagram[i] != 0xFD {
            break;
        }
        let len = usize::from(datagram[i + 1]);
        let signed = datagram[i + 2] & 0x01 != 0;
        let id = u32::from(datagram[i + 7])
            | u32::from(datagram[i + 8]) << 8
            | u32::from(datagram[i + 9]) << 16;
        let end = i + 10 + len + 2 + if signed { 13 } else { 0 };
        if end > datagram.len() {
            break;
        }
        out.push((i, id, len, end));
        i = end;
    }
    out
}

/// Whether `datagram` holds a MAVLink 2 frame of message `id`.
fn carries(datagram: &[u8], id: u32) -> bool {
    frames(datagram).iter().any(|f| f.1 == id)
}

/// Flip one random bit of the payload of every MAVLink 2 ODOMETRY frame in `datagram`
/// (its CRC then fails on board); other messages pass untouched. Whether one was corrupted.
fn corrupt_odometry(datagram: &mut [u8], rng: &mut SplitMix64) -> bool {
    let mut corrupted = false;
    for (start, id, len, _) in frames(datagram) {
        if id == ODOMETRY_ID && len > 0 {
            let at = start + 10 + (rng.next_u64() as usize % len);
            datagram[at] ^= 1 << (rng.next_u64() % 8);
            corrupted = true;
        }
    }
    corrupted
}

/// One simulator's faults in effect, as the serve loop sees them.
#[derive(Clone, Debug, Default)]
pub(super) struct Effects {
    /// Nothing more is written to the gyro (`gyro-loss`).
    pub gyro_silent: bool,
    /// The gyro's bytes are garbled.
    pub gyro_garble: bool,
    /// No ODOMETRY is sent.
    pub fixes_stop: bool,
    /// The last fix is re-sent with each new capture time.
    pub fixes_freeze: bool,
    /// The last gyro message is re-sent in place of each new one.
    pub gyro_freeze: bool,
}

struct Scheduled {
    fault: Fault,
    record: FaultRecord,
    slot: Option<usize>,
    /// `starve`: whether the process is stopped now.
    stopped: bool,
}

/// The run's fault schedule, and what is in effect.
pub(super) struct Injector {
    faults: Vec<Scheduled>,
    /// By simulator slot (serve's order).
    pub effects: Vec<Effects>,
    pids: Option<FlyPids>,
    /// Simulator ids by tether (a formation's judge slots: tether j's reel is slot j's).
    tethers: Vec<u8>,
    /// The programs' control cycle, ns (`starve` stops them around its deadlines).
    cycle_ns: u64,
    pub rng: SplitMix64,
}

/// Whether the simulator's ground link must go through a relay for `faults`.
pub(super) fn needs_relay(faults: &[Fault], simulator: u8) -> bool {
    faults.iter().any(|f| {
        f.simulator == simulator
            && matches!(
                f.kind,
                FaultKind::DatagramCorrupt
                    | FaultKind::GroundLinkDrop
                    | FaultKind::GroundHeartbeatDrop
            )
    })
}

impl Injector {
    /// `ids`: the simulators in serve's slot order; `tethers`: the simulator of each tether,
    /// in tether order (a formation's judge slots); `cycle_ns`: the programs' control cycle.
    pub fn new(
        faults: &[Fault],
        ids: &[u8],
        tethers: &[u8],
        pids: Option<FlyPids>,
        seed: u64,
        cycle_ns: u64,
    ) -> Self {
        let mut faults: Vec<Scheduled> = faults
            .iter()
            .map(|f| Scheduled {
                fault: f.clone(),
                record: FaultRecord {
                    kind: f.kind.name().to_string(),
                    simulator: f.simulator,
                    at_s: f.at_s,
                    for_s: f.for_s,
                    injected_at_s: None,
                    undone_at_s: None,
                    onboard_at_s: None,
                    error: None,
                    impulse_after_n_s: None,
                    valve_open_after_s: None,
                    truth_off_frozen_pose_m: None,
                    detection: None,
                    impulse_at_injection_n_s: 0.0,
                    valve_open_at_injection_s: 0.0,
                },
                slot: ids.iter().position(|id| *id == f.simulator),
                stopped: false,
            })
            .collect();
        faults.sort_by(|a, b| a.fault.at_s.total_cmp(&b.fault.at_s));
        Injector {
            faults,
            effects: vec![Effects::default(); ids.len()],
            pids,
            tethers: tethers.to_vec(),
            cycle_ns: cycle_ns.max(1),
            rng: SplitMix64::new(seed ^ 0xFA17_FA17),
        }
    }

    /// Whether any fault is scheduled.
    pub fn is_empty(&self) -> bool {
        self.faults.is_empty()
    }

    /// Inject what is due at the plant's present time, and undo what has lasted its
    /// `for_s`. `origin_ns` is the start instant on serve's clock.
    pub fn step(
        &mut self,
        world: &mut SimWorld,
        boards: &[ValveBoard],
        gyro_out: &mut [GyroOut],
        relays: &[Option<Relay>],
        origin_ns: u64,
    ) {
        let now_ns = world.now().as_nanos();
        let now_s = now_ns as f64 * 1e-9;
        for s in &mut self.faults {
            let Some(slot) = s.slot else { continue };
            let at_ns = (s.fault.at_s * 1e9).round() as u64;
            if s.record.injected_at_s.is_none() && s.record.error.is_none() && now_ns >= at_ns {
                let result = inject(
                    &s.fault,
                    slot,
                    world,
                    &mut self.effects,
                    gyro_out,
                    relays,
                    self.pids.as_ref(),
                    &self.tethers,
                    true,
                );
                match result {
                    Ok(()) => {
                        s.record.injected_at_s = Some(now_s);
                        s.record.onboard_at_s = boards.get(slot).and_then(|b| {
                            b.offset_ns.map(|offset| {
                                (now_ns as i128 + i128::from(origin_ns) - i128::from(offset)) as f64
                                    * 1e-9
                            })
                        });
                        if let Some(st) = world.plant().stats(s.fault.simulator) {
                            s.record.impulse_at_injection_n_s = st.impulse_n_s;
                            s.record.valve_open_at_injection_s = st.valve_open_s;
                        }
                        tracing::warn!(
                            simulator = s.fault.simulator,
                            kind = %s.fault.kind,
                            plant_s = now_s,
                            "fault injected"
                        );
                    }
                    Err(e) => {
                        tracing::error!(simulator = s.fault.simulator, kind = %s.fault.kind, error = %e, "fault not injected");
                        s.record.error = Some(e);
                    }
                }
                continue;
            }
            let Some(for_s) = s.fault.for_s else { continue };
            let undo_ns = ((s.fault.at_s + for_s) * 1e9).round() as u64;
            if s.record.injected_at_s.is_some()
                && s.record.undone_at_s.is_none()
                && now_ns >= undo_ns
            {
                match inject(
                    &s.fault,
                    slot,
                    world,
                    &mut self.effects,
                    gyro_out,
                    relays,
                    self.pids.as_ref(),
                    &self.tethers,
                    false,
                ) {
                    Ok(()) => {
                        s.record.undone_at_s = Some(now_s);
                        tracing::warn!(simulator = s.fault.simulator, kind = %s.fault.kind, plant_s = now_s, "fault undone");
                    }
                    Err(e) => s.record.error = Some(format!("undoing: {e}")),
                }
            }
        }
        self.starve(boards, now_ns, origin_ns);
    }

    /// `starve`: stop each starved program from just before each of its cycle deadlines (on
    /// its own clock, through the valve channel's offset) until well after it, and let it
    /// run in between; continue it for good once the fault is undone.
    fn starve(&mut self, boards: &[ValveBoard], now_ns: u64, origin_ns: u64) {
        let cycle = i128::from(self.cycle_ns);
        for s in &mut self.faults {
            if s.fault.kind != FaultKind::Starve || s.record.error.is_some() {
                continue;
            }
            let active = s.record.injected_at_s.is_some() && s.record.undone_at_s.is_none();
            let offset = s.slot.and_then(|k| boards.get(k)).and_then(|b| b.offset_ns);
            let want = match (active, offset) {
                (true, Some(offset)) => {
                    // The plant trails serve's clock by its lag; the program runs on the wall.
                    let serve_ns = i128::from(now_ns)
                        + super::PLANT_LAG.as_nanos() as i128
                        + i128::from(origin_ns);
                    let onboard = serve_ns - i128::from(offset);
                    let phase = onboard.rem_euclid(cycle);
                    phase >= cycle - STARVE_LEAD_NS
                        || (phase as f64) < STARVE_LATE_FRACTION * cycle as f64
                }
                _ => false,
            };
            if want == s.stopped {
                continue;
            }
            let signal = if want {
                nix::sys::signal::Signal::SIGSTOP
            } else {
                nix::sys::signal::Signal::SIGCONT
            };
            match pid_of(self.pids.as_ref(), s.fault.simulator).and_then(|pid| {
                nix::sys::signal::kill(pid, signal).map_err(|e| format!("{signal}: {e}"))
            }) {
                Ok(()) => s.stopped = want,
                Err(e) => s.record.error = Some(e),
            }
        }
    }

    /// Every record, with the plant's figures of `air-empty` filled in. A program still
    /// stopped by `starve` is continued, so that it can be told to stop.
    pub fn finish(self, world: &SimWorld) -> Vec<FaultRecord> {
        for s in self.faults.iter().filter(|s| s.stopped) {
            if let Ok(pid) = pid_of(self.pids.as_ref(), s.fault.simulator) {
                let _ = nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGCONT);
            }
        }
        self.faults
            .into_iter()
            .map(|s| {
                let mut r = s.record;
                if s.fault.kind == FaultKind::AirEmpty && r.injected_at_s.is_some() {
                    if let Some(st) = world.plant().stats(s.fault.simulator) {
                        r.impulse_after_n_s = Some(st.impulse_n_s - r.impulse_at_injection_n_s);
                        r.valve_open_after_s = Some(st.valve_open_s - r.valve_open_at_injection_s);
                    }
                }
                r
            })
            .collect()
    }
}

/// The `fly` process of `simulator`, as the launcher learnt it.
fn pid_of(pids: Option<&FlyPids>, simulator: u8) -> Result<nix::unistd::Pid, String> {
    let pid = pids
        .and_then(|p| {
            p.lock()
                .unwrap_or_else(PoisonError::into_inner)
                .iter()
                .find(|(id, _)| *id == simulator)
                .map(|(_, pid)| *pid)
        })
        .ok_or("the fly process's pid is not known (not started yet?)")?;
    Ok(nix::unistd::Pid::from_raw(
        i32::try_from(pid).map_err(|e| e.to_string())?,
    ))
}

/// Inject (`on`) or undo one fault.
#[allow(clippy::too_many_arguments)]
fn inject(
    fault: &Fault,
    slot: usize,
    world: &mut SimWorld,
    effects: &mut [Effects],
    gyro_out: &mut [GyroOut],
    relays: &[Option<Relay>],
    pids: Option<&FlyPids>,
    tethers: &[u8],
    on: bool,
) -> Result<(), String> {
    let e = effects.get_mut(slot).ok_or("no such simulator")?;
    let relay = || {
        relays
            .get(slot)
            .and_then(Option::as_ref)
            .ok_or_else(|| "no relay on this simulator's ground link".to_string())
    };
    match fault.kind {
        FaultKind::GyroLoss => e.gyro_silent = on,
        FaultKind::GyroGarble => e.gyro_garble = on,
        FaultKind::GyroPtyClose => {
            if on {
                let out = gyro_out.get_mut(slot).ok_or("no gyro")?;
                if !out.hang_up() {
                    return Err("the gyro's pseudo-terminal was closed already".into());
                }
            }
        }
        FaultKind::CameraLoss => e.fixes_stop = on,
        FaultKind::FrozenPose => e.fixes_freeze = on,
        FaultKind::DatagramCorrupt => relay()?.set_corrupt(on),
        FaultKind::GroundLinkDrop => relay()?.set_drop(on),
        FaultKind::GyroFreeze => e.gyro_freeze = on,
        FaultKind::GroundHeartbeatDrop => relay()?.set_drop_heartbeats(on),
        // The duty of stops and continues is [`Injector::starve`]'s; here only the pid.
        FaultKind::Starve => {
            pid_of(pids, fault.simulator)?;
        }
        FaultKind::ReelFault | FaultKind::GaugeOffset => {
            let tether = tethers
                .iter()
                .position(|id| *id == fault.simulator)
                .ok_or("this simulator has no tether")?;
            let set = world.formation_mut().is_some_and(|f| {
                if fault.kind == FaultKind::ReelFault {
                    f.force_reel_fault(tether, on)
                } else {
                    f.offset_outer_gauges(
                        tether,
                        if on {
                            fault.offset_n.unwrap_or(0.0)
                        } else {
                            0.0
                        },
                    )
                }
            });
            if !set {
                return Err("no served reel on this simulator's tether".into());
            }
        }
        FaultKind::Sigstop | FaultKind::Kill9 => {
            let pid = pid_of(pids, fault.simulator)?;
            use nix::sys::signal::Signal;
            let signal = match (fault.kind, on) {
                (FaultKind::Kill9, _) => Signal::SIGKILL,
                (_, true) => Signal::SIGSTOP,
                (_, false) => Signal::SIGCONT,
            };
            nix::sys::signal::kill(pid, signal).map_err(|e| format!("{signal}: {e}"))?;
        }
        FaultKind::AirEmpty => {
            if on && !world.plant_mut().empty_air_tank(fault.simulator) {
                return Err("no such simulator in the plant".into());
            }
        }
        FaultKind::ReelPtyClose => {
            if on {
                let tether = tethers
                    .iter()
                    .position(|id| *id == fault.simulator)
                    .ok_or("this simulator has no tether")?;
                let hung = world
                    .formation_mut()
                    .is_some_and(|f| f.hang_up_reel(tether));
                if !hung {
                    return Err("no served reel on this simulator's tether".into());
                }
            }
        }
        FaultKind::ReelGarble => {
            let tether = tethers
                .iter()
                .position(|id| *id == fault.simulator)
                .ok_or("this simulator has no tether")?;
            let set = world
                .formation_mut()
                .is_some_and(|f| f.garble_reel(tether, on));
            if !set {
                return Err("no served reel on this simulator's tether".into());
            }
        }
        FaultKind::LoopStall => {
            return Err(format!("`{}` is not injected by serve", fault.kind));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_odometry_frames_are_corrupted() {
        use mavlink::dialects::common::{MavMessage, TIMESYNC_DATA};
        let fix = ground_link::station::StationFix {
            capture_time: rig_api::Timestamp::from_nanos(1_000_000),
            x_m: 1.0,
            y_m: 2.0,
            heading_rad: 0.5,
            sigma_pos_m: 0.001,
            sigma_heading_rad: 0.001,
        };
        let header = mavlink::MavHeader::default();
        let mut odo = Vec::new();
        mavlink::write_v2_msg(
            &mut odo,
            header,
            &MavMessage::ODOMETRY(ground_link::station::odometry(&fix)),
        )
        .expect("encodes");
        let mut ts = Vec::new();
        mavlink::write_v2_msg(
            &mut ts,
            header,
            &MavMessage::TIMESYNC(TIMESYNC_DATA { tc1: 1, ts1: 2 }),
        )
        .expect("encodes");
        let mut rng = SplitMix64::new(7);
        let (odo0, ts0) = (odo.clone(), ts.clone());
        assert!(corrupt_odometry(&mut odo, &mut rng));
        assert_ne!(odo, odo0);
        assert_eq!(odo.iter().zip(&odo0).filter(|(a, b)| a != b).count(), 1);
        assert!(!corrupt_odometry(&mut ts, &mut rng));
        assert_eq!(ts, ts0);
    }

    #[test]
    fn detection_is_the_first_cycle_not_flying_and_the_closed_tail() {
        let mut log = FlownLog::default();
        let cycle = |t: f64, mode: &str, open: bool| {
            serde_json::json!({
                "time_s": t,
                "mode": mode,
                "safe_reason": if mode == "SafeHold" { serde_json::json!("StaleGyro") } else { serde_json::Value::Null },
                "valves": {"on_time": [{"secs": 0, "nanos": if open { 20_000_000 } else { 0 }}, {"secs": 0, "nanos": 0}]},
            })
        };
        for (t, mode, open) in [
            (3.9, "Running", true),
            (3.96, "Running", false),
            (4.02, "Running", true),
            (4.08, "SafeHold", false),
            (4.14, "SafeHold", false),
        ] {
            log.record(&cycle(t, mode, open));
        }
        let d = detect(&log, 4.0);
        assert!((d.detected_after_s.expect("detected") - 0.08).abs() < 1e-9);
        assert_eq!(d.reason.as_deref(), Some("StaleGyro"));
        assert!((d.valves_closed_after_s.expect("closed") - 0.08).abs() < 1e-9);
        assert!(is_flying("Running") && !is_flying("SafeHold") && !is_flying("Braking"));
    }
}
