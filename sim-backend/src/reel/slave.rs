//! The twin served as a Modbus RTU slave on a pseudo-terminal pair, in real time.
//!
//! A thread owns the pty's master side. It advances the twin with the wall clock, frames
//! requests (resynchronising on a bad CRC by dropping a byte, and discarding a partial frame
//! after a silent gap, as RTU's 3.5-character rule does), and answers functions 0x03, 0x04,
//! 0x06, 0x10 and 0x17 from the register map (holding registers from
//! [`registers::MIRROR_BASE`] mirror the input registers, the tag echo included). Faults can
//! be injected for tests: corrupted bytes, a wrong CRC, an exception response, a dropped
//! reply, a late reply, or a slave that goes silent. Tests can also mark the data: stamp each
//! input read with the number of the request it answers, or step the gauges at a known
//! request.

use crate::reel::twin::{OuterLoad, ReelTwin, TwinRefusal};
use nix::poll::{PollFd, PollFlags, PollTimeout, poll};
use nix::pty::openpty;
use nix::sys::termios::{SetArg, cfmakeraw, tcgetattr, tcsetattr};
use reel_driver::registers;
use std::os::fd::{AsFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Why the slave could not start.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SlaveError {
    /// The pty pair could not be made or set up.
    #[error("pseudo-terminal: {0}")]
    Pty(String),
    /// The serving thread could not start.
    #[error("cannot start the slave thread: {0}")]
    Thread(String),
}

/// A fault to inject into the next replies.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InjectedFault {
    /// Flip bits in one byte of the reply (the CRC then fails).
    CorruptByte,
    /// Send the reply with a wrong CRC.
    WrongCrc,
    /// Answer with exception 0x04 (server device failure).
    Exception,
    /// Say nothing (the request is still heard, as with a reply lost on the line).
    NoReply,
    /// Answer `delay` after the request instead of at once, with the data as of when the
    /// request was heard, as a slow slave does. Requests heard meanwhile are served as usual
    /// (the next faults in the queue included), so late replies can land in the middle of
    /// later exchanges.
    LateReply {
        /// How long after the request the reply goes out.
        delay: Duration,
    },
}

/// What the slave has seen and done.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SlaveStats {
    /// Requests answered normally.
    pub answered: u64,
    /// Requests dropped because their CRC failed.
    pub bad_requests: u64,
    /// Faults injected.
    pub injected: u64,
    /// Requests ignored while silent.
    pub ignored_while_silent: u64,
    /// Well-formed requests addressed to the slave and served (answered or faulted), which is
    /// also the number of the newest one: requests are numbered from 1.
    pub requests_heard: u64,
    /// Replies held back by [`InjectedFault::LateReply`].
    pub late_replies: u64,
}

/// How test marks change the data served.
#[derive(Clone, Copy, Debug, Default)]
struct Marks {
    stamp_requests: bool,
    gauge_step: Option<(u64, i32)>,
}

#[derive(Debug, Default)]
struct Control {
    faults: std::collections::VecDeque<InjectedFault>,
    silent: bool,
    /// Every reply corrupted (one byte's bits flipped) while set, after the queued faults.
    garble: bool,
    stats: SlaveStats,
    marks: Marks,
    late_requests: Vec<u64>,
}

/// The Modbus CRC-16 (polynomial 0xA001 reflected, initial 0xFFFF), sent low byte first.
pub fn crc16(data: &[u8]) -> u16 {
    let mut crc: u16 = 0xFFFF;
    for &b in data {
        crc ^= u16::from(b);
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xA001
            } else {
                crc >> 1
            };
        }
    }
    crc
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// Who advances the served twin's clock.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TwinClock {
    /// The serving thread, with the wall clock (the bench).
    Wall,
    /// Its owner, through [`ServedTwin::shared`]: the real-time plant steps it with the
    /// tether it pays out, on the plant's clock.
    Owner,
}

/// The served twin. Dropping it stops the thread.
#[derive(Debug)]
pub struct ServedTwin<L: OuterLoad + 'static = Box<dyn OuterLoad>> {
    twin: Arc<Mutex<ReelTwin<L>>>,
    control: Arc<Mutex<Control>>,
    stop: Arc<AtomicBool>,
    path: PathBuf,
    thread: Option<JoinHandle<()>>,
}

impl<L: OuterLoad + 'static> ServedTwin<L> {
    /// Serve `twin` as slave `slave_id`. The twin's clock runs with the wall clock from now.
    /// `rt_priority` (SCHED_FIFO, 0 for normal) keeps the emulated controller as punctual as
    /// the real one on a loaded host.
    pub fn start(twin: ReelTwin<L>, slave_id: u8, rt_priority: u8) -> Result<Self, SlaveError> {
        Self::start_with_clock(twin, slave_id, rt_priority, TwinClock::Wall)
    }

    /// Serve `twin` as slave `slave_id`, its clock advanced by `clock`.
    pub fn start_with_clock(
        twin: ReelTwin<L>,
        slave_id: u8,
        rt_priority: u8,
        clock: TwinClock,
    ) -> Result<Self, SlaveError> {
        let pty = openpty(None, None).map_err(|e| SlaveError::Pty(e.to_string()))?;
        for fd in [&pty.master, &pty.slave] {
            let mut t = tcgetattr(fd).map_err(|e| SlaveError::Pty(e.to_string()))?;
            cfmakeraw(&mut t);
            tcsetattr(fd, SetArg::TCSANOW, &t).map_err(|e| SlaveError::Pty(e.to_string()))?;
        }
        let path = nix::unistd::ttyname(&pty.slave).map_err(|e| SlaveError::Pty(e.to_string()))?;
        let twin = Arc::new(Mutex::new(twin));
        let control = Arc::new(Mutex::new(Control::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let server = Server {
            master: pty.master,
            // Held open so the pty never hangs up while the driver reopens its side.
            _slave: pty.slave,
            twin: Arc::clone(&twin),
            control: Arc::clone(&control),
            stop: Arc::clone(&stop),
            slave_id,
            clock,
        };
        let thread = std::thread::Builder::new()
            .name("reel-twin-slave".into())
            .spawn(move || {
                reel_driver::driver::set_realtime_priority(rt_priority);
                server.run()
            })
            .map_err(|e| SlaveError::Thread(e.to_string()))?;
        Ok(Self {
            twin,
            control,
            stop,
            path,
            thread: Some(thread),
        })
    }

    /// The device the driver opens.
    pub fn port_path(&self) -> &Path {
        &self.path
    }

    /// The twin, for truth and for the test's own checks (hold the lock briefly).
    pub fn twin(&self) -> MutexGuard<'_, ReelTwin<L>> {
        lock(&self.twin)
    }

    /// The twin as the serving thread shares it, for an owner that advances it
    /// ([`TwinClock::Owner`]).
    pub fn shared(&self) -> Arc<Mutex<ReelTwin<L>>> {
        Arc::clone(&self.twin)
    }

    /// Inject `fault` into the next `count` replies.
    pub fn inject(&self, fault: InjectedFault, count: usize) {
        let mut c = lock(&self.control);
        for _ in 0..count {
            c.faults.push_back(fault);
        }
    }

    /// Stamp every input read (functions 0x04, and 0x03 or 0x17 of the mirror) with the
    /// number of the request it answers, mod 65536, in the supply-voltage register instead of
    /// the supply, so a test can tell which request a sample came from. The reel controller
    /// does not use the supply register.
    pub fn stamp_requests(&self, on: bool) {
        lock(&self.control).marks.stamp_requests = on;
    }

    /// From request number `from_request` on (see [`SlaveStats::requests_heard`]), the three
    /// gauges read `delta_counts` higher (saturating at the register's range): a load that
    /// changes at a known request. Replies to earlier requests, late ones included, keep the
    /// old counts.
    pub fn step_gauges(&self, from_request: u64, delta_counts: i32) {
        lock(&self.control).marks.gauge_step = Some((from_request, delta_counts));
    }

    /// The numbers of the requests answered late by [`InjectedFault::LateReply`].
    pub fn late_reply_requests(&self) -> Vec<u64> {
        lock(&self.control).late_requests.clone()
    }

    /// Go silent (the slave vanishes) or come back.
    pub fn set_silent(&self, silent: bool) {
        lock(&self.control).silent = silent;
    }

    /// What the slave has seen.
    pub fn stats(&self) -> SlaveStats {
        lock(&self.control).stats
    }

    /// Corrupt every reply from now on (as [`InjectedFault::CorruptByte`]), or stop.
    pub fn set_garble(&self, on: bool) {
        lock(&self.control).garble = on;
    }

    /// Hang the line up: stop serving and close the pty (master and the slave side held
    /// here), as a reel controller whose cable is pulled. The driver's reads see the hang-up;
    /// the twin stays, for its owner to step. Cannot be undone.
    pub fn hang_up(&mut self) {
        self.halt();
    }

    /// Stop serving and hand the twin back.
    pub fn stop(mut self) -> Arc<Mutex<ReelTwin<L>>> {
        self.halt();
        Arc::clone(&self.twin)
    }

    fn halt(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            if t.join().is_err() {
                tracing::error!("reel twin slave thread panicked");
            }
        }
    }
}

impl<L: OuterLoad + 'static> Drop for ServedTwin<L> {
    fn drop(&mut self) {
        self.halt();
    }
}

struct Server<L: OuterLoad> {
    master: OwnedFd,
    _slave: OwnedFd,
    twin: Arc<Mutex<ReelTwin<L>>>,
    control: Arc<Mutex<Control>>,
    stop: Arc<AtomicBool>,
    slave_id: u8,
    clock: TwinClock,
}

/// Bytes a request of this function needs in all, if the header says enough to tell.
fn request_len(buf: &[u8]) -> Option<usize> {
    match buf.get(1)? {
        0x03 | 0x04 | 0x06 => Some(8),
        0x10 => buf.get(6).map(|&n| 9 + usize::from(n)),
        0x17 => buf.get(10).map(|&n| 13 + usize::from(n)),
        _ => Some(4), // unknown function: address, function and CRC only
    }
}

fn exception(id: u8, function: u8, code: u8) -> Vec<u8> {
    vec![id, function | 0x80, code]
}

/// A reply with its CRC, and when it goes out.
struct Outgoing {
    due: Instant,
    bytes: Vec<u8>,
}

/// A read reply: address, function, byte count, then the words.
fn words_reply(id: u8, function: u8, words: &[u16]) -> Vec<u8> {
    let mut r = Vec::with_capacity(3 + 2 * words.len());
    r.extend_from_slice(&[id, function, (words.len() * 2) as u8]);
    for w in words {
        r.extend_from_slice(&w.to_be_bytes());
    }
    r
}

/// The input registers as served to request `number`, with the test marks applied.
fn marked_inputs<L: OuterLoad>(
    twin: &mut ReelTwin<L>,
    marks: Marks,
    number: u64,
) -> [u16; registers::INPUT_MAP_COUNT as usize] {
    let mut words = twin.read_tagged_inputs().encode();
    if marks.stamp_requests {
        words[usize::from(registers::input::SUPPLY)] = number as u16;
    }
    if let Some((from, delta)) = marks.gauge_step {
        if number >= from {
            for g in [
                registers::input::GAUGE_A,
                registers::input::GAUGE_B,
                registers::input::GAUGE_C,
            ] {
                let w = &mut words[usize::from(g)];
                *w = (i64::from(*w) + i64::from(delta)).clamp(0, 65535) as u16;
            }
        }
    }
    words
}

/// Input registers `address..address + count`.
fn read_input_map<L: OuterLoad>(
    twin: &mut ReelTwin<L>,
    address: u16,
    count: u16,
    marks: Marks,
    number: u64,
) -> Result<Vec<u16>, TwinRefusal> {
    let end = usize::from(address) + usize::from(count);
    if count == 0 || end > usize::from(registers::INPUT_MAP_COUNT) {
        return Err(TwinRefusal::IllegalAddress);
    }
    Ok(marked_inputs(twin, marks, number)[usize::from(address)..end].to_vec())
}

/// Holding registers `address..address + count`: the read/write registers, or the input
/// mirror from [`registers::MIRROR_BASE`].
fn read_holding_map<L: OuterLoad>(
    twin: &mut ReelTwin<L>,
    address: u16,
    count: u16,
    marks: Marks,
    number: u64,
) -> Result<Vec<u16>, TwinRefusal> {
    match address.checked_sub(registers::MIRROR_BASE) {
        Some(offset) => read_input_map(twin, offset, count, marks, number),
        None => twin.read_holding(address, count),
    }
}

impl<L: OuterLoad> Server<L> {
    fn run(self) {
        let mut buf: Vec<u8> = Vec::with_capacity(512);
        let mut outgoing: Vec<Outgoing> = Vec::new();
        let mut last_byte = Instant::now();
        let mut last_advance = Instant::now();
        let gap = Duration::from_millis(3);
        while !self.stop.load(Ordering::Acquire) {
            let readable = {
                let mut fds = [PollFd::new(self.master.as_fd(), PollFlags::POLLIN)];
                match poll(&mut fds, PollTimeout::from(1u16)) {
                    Ok(n) if n > 0 => fds[0]
                        .revents()
                        .is_some_and(|r| r.contains(PollFlags::POLLIN)),
                    Ok(_) => false,
                    Err(nix::errno::Errno::EINTR) => false,
                    Err(e) => {
                        tracing::error!(error = %e, "reel twin slave: poll failed; stopping");
                        break;
                    }
                }
            };
            let now = Instant::now();
            if self.clock == TwinClock::Wall {
                lock(&self.twin).advance(now.duration_since(last_advance).as_secs_f64());
            }
            last_advance = now;
            if readable {
                let mut chunk = [0u8; 256];
                match nix::unistd::read(&self.master, &mut chunk) {
                    Ok(n) => {
                        if now.duration_since(last_byte) > gap {
                            buf.clear();
                        }
                        buf.extend_from_slice(&chunk[..n]);
                        last_byte = now;
                    }
                    Err(nix::errno::Errno::EAGAIN | nix::errno::Errno::EINTR) => {}
                    Err(e) => {
                        tracing::debug!(error = %e, "reel twin slave: read failed");
                        std::thread::sleep(Duration::from_millis(1));
                    }
                }
            } else if !buf.is_empty() && now.duration_since(last_byte) > gap {
                buf.clear();
            }
            self.drain_frames(&mut buf, &mut outgoing, now);
            self.send_due(&mut outgoing);
        }
    }

    fn drain_frames(&self, buf: &mut Vec<u8>, outgoing: &mut Vec<Outgoing>, now: Instant) {
        while buf.len() >= 4 {
            let Some(len) = request_len(buf) else { return };
            if buf.len() < len {
                return;
            }
            let frame: Vec<u8> = buf.drain(..len).collect();
            let body = &frame[..len - 2];
            let crc = u16::from_le_bytes([frame[len - 2], frame[len - 1]]);
            if crc16(body) != crc {
                lock(&self.control).stats.bad_requests += 1;
                // Resynchronise: the frame may have started one byte later.
                let mut rest = frame[1..].to_vec();
                rest.append(buf);
                *buf = rest;
                continue;
            }
            if body[0] != self.slave_id {
                continue;
            }
            if let Some(reply) = self.answer(body, now) {
                outgoing.push(reply);
            }
        }
    }

    /// Write every reply that is due, earliest first; late ones wait for their time.
    fn send_due(&self, outgoing: &mut Vec<Outgoing>) {
        if outgoing.is_empty() {
            return;
        }
        let now = Instant::now();
        outgoing.sort_by_key(|o| o.due);
        let due = outgoing.iter().take_while(|o| o.due <= now).count();
        for reply in outgoing.drain(..due) {
            self.send(&reply.bytes);
        }
    }

    fn send(&self, reply: &[u8]) {
        let mut sent = 0;
        while sent < reply.len() {
            match nix::unistd::write(&self.master, &reply[sent..]) {
                Ok(n) => sent += n,
                Err(nix::errno::Errno::EAGAIN | nix::errno::Errno::EINTR) => {
                    std::thread::sleep(Duration::from_micros(200));
                }
                Err(e) => {
                    tracing::debug!(error = %e, "reel twin slave: write failed");
                    return;
                }
            }
        }
    }

    fn answer(&self, request: &[u8], now: Instant) -> Option<Outgoing> {
        let id = request[0];
        let function = request[1];
        let word = |i: usize| u16::from_be_bytes([request[i], request[i + 1]]);
        let (fault, number, marks) = {
            let mut c = lock(&self.control);
            if c.silent {
                c.stats.ignored_while_silent += 1;
                return None;
            }
            c.stats.requests_heard += 1;
            let number = c.stats.requests_heard;
            let f = c
                .faults
                .pop_front()
                .or(c.garble.then_some(InjectedFault::CorruptByte));
            match f {
                Some(InjectedFault::LateReply { .. }) => {
                    c.stats.injected += 1;
                    c.stats.late_replies += 1;
                    c.late_requests.push(number);
                }
                Some(_) => c.stats.injected += 1,
                None => c.stats.answered += 1,
            }
            (f, number, c.marks)
        };
        let mut reply = {
            let mut twin = lock(&self.twin);
            // Any well-formed request addressed to us feeds the watchdog.
            twin.heard_master();
            match function {
                0x04 => match read_input_map(&mut twin, word(2), word(4), marks, number) {
                    Ok(words) => words_reply(id, function, &words),
                    Err(e) => exception(id, function, refusal_code(e)),
                },
                0x03 => match read_holding_map(&mut twin, word(2), word(4), marks, number) {
                    Ok(words) => words_reply(id, function, &words),
                    Err(e) => exception(id, function, refusal_code(e)),
                },
                0x06 => match twin.write_holding(word(2), &[word(4)]) {
                    Ok(()) => request.to_vec(),
                    Err(e) => exception(id, function, refusal_code(e)),
                },
                0x10 => {
                    let (addr, count) = (word(2), word(4));
                    let n = usize::from(request[6]);
                    if n != usize::from(count) * 2 || request.len() != 7 + n {
                        exception(id, function, 0x03)
                    } else {
                        let words: Vec<u16> =
                            (0..usize::from(count)).map(|k| word(7 + 2 * k)).collect();
                        match twin.write_holding(addr, &words) {
                            Ok(()) => request[..6].to_vec(),
                            Err(e) => exception(id, function, refusal_code(e)),
                        }
                    }
                }
                0x17 => {
                    let (read_addr, read_count) = (word(2), word(4));
                    let (write_addr, write_count) = (word(6), word(8));
                    let n = usize::from(request[10]);
                    if !(1..=125).contains(&read_count)
                        || !(1..=121).contains(&write_count)
                        || n != usize::from(write_count) * 2
                        || request.len() != 11 + n
                    {
                        exception(id, function, 0x03)
                    } else {
                        let words: Vec<u16> = (0..usize::from(write_count))
                            .map(|k| word(11 + 2 * k))
                            .collect();
                        // The write is performed before the read (Modbus application
                        // protocol, function 23), so the read sees the tag just written.
                        match twin.write_holding(write_addr, &words).and_then(|()| {
                            read_holding_map(&mut twin, read_addr, read_count, marks, number)
                        }) {
                            Ok(words) => words_reply(id, function, &words),
                            Err(e) => exception(id, function, refusal_code(e)),
                        }
                    }
                }
                _ => exception(id, function, 0x01),
            }
        };
        let mut due = now;
        match fault {
            Some(InjectedFault::NoReply) => return None,
            Some(InjectedFault::Exception) => reply = exception(id, function, 0x04),
            Some(InjectedFault::LateReply { delay }) => due = now + delay,
            _ => {}
        }
        let crc = crc16(&reply);
        let crc = if fault == Some(InjectedFault::WrongCrc) {
            crc ^ 0x5A5A
        } else {
            crc
        };
        reply.extend_from_slice(&crc.to_le_bytes());
        if fault == Some(InjectedFault::CorruptByte) {
            let mid = reply.len() / 2;
            reply[mid] ^= 0xA5;
        }
        Some(Outgoing { due, bytes: reply })
    }
}

fn refusal_code(r: TwinRefusal) -> u8 {
    match r {
        TwinRefusal::IllegalAddress => 0x02,
        TwinRefusal::IllegalValue => 0x03,
    }
}

#[cfg(test)]
mod tests {
    use super::crc16;

    #[test]
    fn crc_matches_the_modbus_reference() {
        // Read holding registers, slave 1, address 0, count 1: CRC 0x0A84, sent 84 0A.
        assert_eq!(crc16(&[0x01, 0x03, 0x00, 0x00, 0x00, 0x01]), 0x0A84);
    }
}
