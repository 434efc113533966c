//! The gyro's pseudo-terminal: the device's bytes at its rate, never blocking serve.

use super::{LinkCounts, ServeError, io};
use crate::gyro_wire::GyroWire;
use nix::pty::openpty;
use nix::sys::termios::{SetArg, cfmakeraw, tcgetattr, tcsetattr};
use std::io::Write;
use std::os::fd::OwnedFd;
use std::path::PathBuf;

/// Gyro bytes kept for a slow reader before samples are dropped.
const GYRO_PENDING_MAX: usize = 4096;

/// A raw pty pair, the master non-blocking: (master, slave kept open, slave path).
pub(super) fn open_gyro_pty() -> Result<(std::fs::File, OwnedFd, PathBuf), ServeError> {
    let pty = openpty(None, None).map_err(|e| io("openpty")(e.into()))?;
    for fd in [&pty.master, &pty.slave] {
        let mut t = tcgetattr(fd).map_err(|e| io("tcgetattr")(e.into()))?;
        cfmakeraw(&mut t);
        tcsetattr(fd, SetArg::TCSANOW, &t).map_err(|e| io("tcsetattr")(e.into()))?;
    }
    let path = nix::unistd::ttyname(&pty.slave).map_err(|e| io("ttyname")(e.into()))?;
    let flags = nix::fcntl::fcntl(&pty.master, nix::fcntl::FcntlArg::F_GETFL)
        .map_err(|e| io("F_GETFL")(e.into()))?;
    let flags = nix::fcntl::OFlag::from_bits_truncate(flags) | nix::fcntl::OFlag::O_NONBLOCK;
    nix::fcntl::fcntl(&pty.master, nix::fcntl::FcntlArg::F_SETFL(flags))
        .map_err(|e| io("F_SETFL")(e.into()))?;
    Ok((std::fs::File::from(pty.master), pty.slave, path))
}

/// Samples written to one gyro pty, with what a slow reader has not taken yet. The master
/// is owned here, so that a fault can hang the line up (close it); `None` once closed.
pub(super) struct GyroOut {
    pub file: Option<std::fs::File>,
    pub pending: Vec<u8>,
}

impl GyroOut {
    pub fn new(file: Option<std::fs::File>) -> Self {
        GyroOut {
            file,
            pending: Vec::with_capacity(GYRO_PENDING_MAX),
        }
    }

    /// Close the master (the reader sees the line hang up); what was pending is lost.
    pub fn hang_up(&mut self) -> bool {
        self.pending.clear();
        self.file.take().is_some()
    }

    /// Queue one sample's frame (dropped and counted past the buffer) and write what the pty
    /// takes. With `garble`, one random bit of every byte of the frame is flipped first.
    pub fn send(
        &mut self,
        wire: &GyroWire,
        sample: &rig_api::GyroSample,
        links: &mut LinkCounts,
        garble: Option<&mut rig_api::planar::SplitMix64>,
    ) {
        let Some(file) = self.file.as_ref() else {
            return;
        };
        let mut frame = wire.frame(sample);
        if let Some(rng) = garble {
            for b in &mut frame {
                *b ^= 1 << (rng.next_u64() % 8);
            }
        }
        if self.pending.len() + frame.len() > GYRO_PENDING_MAX {
            links.gyro_write_drops += 1;
        } else {
            self.pending.extend_from_slice(&frame);
            links.gyro_samples_sent += 1;
        }
        while !self.pending.is_empty() {
            match (&*file).write(&self.pending) {
                Ok(0) => break,
                Ok(n) => {
                    self.pending.drain(..n);
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => {
                    if links.gyro_write_errors == 0 {
                        tracing::warn!(error = %e, "gyro pty write failed");
                    }
                    links.gyro_write_errors += 1;
                    self.pending.clear();
                    break;
                }
            }
        }
    }
}
