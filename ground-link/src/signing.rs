//! MAVLink 2 message signing for the ground link: the shared secret from a key file, and a
//! [`Signer`] that signs what a side sends and sorts what it receives into accepted,
//! unsigned, bad signature and replay.
//!
//! Signing and the per-stream replay state are the `mavlink` crate's own
//! ([`SigningData`]): outgoing timestamps are 48-bit, in 10 µs since 2015-01-01 00:00:00
//! UTC, `max(now, last + 1)` so never reused on a link; a received signed frame is accepted
//! only if its timestamp is newer than the last accepted one of its (link id, system id,
//! component id) stream, and a stream not seen before only if its timestamp is no more than
//! a minute behind ours. The crate only answers yes or no (and its readers silently skip a
//! refused frame), so [`Signer::verify`] checks the flag and the signature first to say why.
//!
//! Key file format: the 32-byte secret as 64 hex digits (either case), optionally followed
//! by one newline, in a file only its owner may read or write (mode `0600` or stricter).

use mavlink::dialects::common::MavMessage;
use mavlink::error::MessageWriteError;
use mavlink::{MAVLinkMessageRaw, MavHeader, SigningConfig, SigningData, write_v2_msg_signed};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

/// Length of the shared secret, bytes.
pub const KEY_BYTES: usize = 32;

/// `MAVLINK_IFLAG_SIGNED`: the incompatibility flag of a signed MAVLink 2 frame.
const IFLAG_SIGNED: u8 = 0x01;

/// Longest key file read: a valid one is 64 or 65 (66 with CRLF) bytes, so anything much
/// longer is refused without reading it all.
const MAX_KEY_FILE_BYTES: u64 = 1024;

/// The 32-byte secret shared by the ground station and the simulators. `Debug` does not
/// print it.
#[derive(Clone, PartialEq, Eq)]
pub struct LinkKey([u8; KEY_BYTES]);

impl fmt::Debug for LinkKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("LinkKey(<secret>)")
    }
}

/// Why a key file was refused.
#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    /// The file could not be opened or read.
    #[error("cannot read the link key file {path}: {source}")]
    Read {
        /// The key file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Group or others may read or write the file.
    #[error(
        "the link key file {path} has mode {mode:04o}: group or others may read or write it (chmod 600 it)"
    )]
    Permissions {
        /// The key file.
        path: PathBuf,
        /// Its permission bits.
        mode: u32,
    },
    /// Not 64 hex digits (after one optional trailing newline).
    #[error(
        "the link key file {path} holds {found} characters, not {expected} hex digits (a 32-byte key)",
        expected = 2 * KEY_BYTES
    )]
    Length {
        /// The key file.
        path: PathBuf,
        /// Characters found (bytes, without the trailing newline).
        found: usize,
    },
    /// A character that is not a hex digit.
    #[error("the link key file {path} has a non-hex character at offset {offset}")]
    NotHex {
        /// The key file.
        path: PathBuf,
        /// Byte offset of the first bad character.
        offset: usize,
    },
}

impl LinkKey {
    /// A key from its 32 bytes.
    pub fn from_bytes(bytes: [u8; KEY_BYTES]) -> LinkKey {
        LinkKey(bytes)
    }

    /// The secret's bytes (what pymavlink's `setup_signing` takes).
    pub fn as_bytes(&self) -> &[u8; KEY_BYTES] {
        &self.0
    }

    /// Read a key file: 64 hex digits and an optional newline, mode `0600` or stricter.
    /// The mode is read from the open file, so it is the file whose bytes are used.
    pub fn load(path: impl AsRef<Path>) -> Result<LinkKey, KeyError> {
        let path = path.as_ref();
        let read_error = |source| KeyError::Read {
            path: path.to_path_buf(),
            source,
        };
        let file = std::fs::File::open(path).map_err(read_error)?;
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = file.metadata().map_err(read_error)?.permissions().mode() & 0o7777;
            if mode & 0o077 != 0 {
                return Err(KeyError::Permissions {
                    path: path.to_path_buf(),
                    mode,
                });
            }
        }
        let mut text = Vec::with_capacity(2 * KEY_BYTES + 2);
        file.take(MAX_KEY_FILE_BYTES)
            .read_to_end(&mut text)
            .map_err(read_error)?;
        let digits = text
            .strip_suffix(b"\r\n")
            .or_else(|| text.strip_suffix(b"\n"))
            .unwrap_or(&text);
        if digits.len() != 2 * KEY_BYTES {
            return Err(KeyError::Length {
                path: path.to_path_buf(),
                found: digits.len(),
            });
        }
        let mut key = [0u8; KEY_BYTES];
        for (i, byte) in key.iter_mut().enumerate() {
            let nibble = |offset: usize| {
                hex_value(digits[offset]).ok_or_else(|| KeyError::NotHex {
                    path: path.to_path_buf(),
                    offset,
                })
            };
            *byte = (nibble(2 * i)? << 4) | nibble(2 * i + 1)?;
        }
        Ok(LinkKey(key))
    }
}

fn hex_value(c: u8) -> Option<u8> {
    match c {
        b'0'..=b'9' => Some(c - b'0'),
        b'a'..=b'f' => Some(c - b'a' + 10),
        b'A'..=b'F' => Some(c - b'A' + 10),
        _ => None,
    }
}

/// Signing on one side of the link: the shared key and this side's link id (the
/// `link_id` byte of its signatures; give each link of a system its own).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SigningSettings {
    /// The shared secret.
    pub key: LinkKey,
    /// This side's MAVLink signing link id.
    pub link_id: u8,
}

/// What verification made of one received frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// Signed with our key and newer than its stream's last accepted frame.
    Accepted,
    /// Not signed (or MAVLink 1, which cannot be).
    Unsigned,
    /// Signed, but not with our key (or altered).
    BadSignature,
    /// Signed with our key, but its timestamp is not newer than its stream's last accepted
    /// one (or a new stream more than a minute behind our time).
    Replay,
}

/// Frames refused by verification, by reason.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SigningRefusals {
    /// Unsigned frames.
    pub unsigned: u64,
    /// Frames signed with another key.
    pub bad_signature: u64,
    /// Replayed (or stale) frames.
    pub replay: u64,
}

impl SigningRefusals {
    /// Count one verdict; `true` if the frame may be processed.
    pub fn count(&mut self, verdict: Verdict) -> bool {
        match verdict {
            Verdict::Accepted => return true,
            Verdict::Unsigned => self.unsigned += 1,
            Verdict::BadSignature => self.bad_signature += 1,
            Verdict::Replay => self.replay += 1,
        }
        false
    }
}

/// Signs outgoing frames and verifies incoming ones for one side of the link. Shared by all
/// of a side's threads (`Sync`), so its timestamps stay monotonic across them.
pub struct Signer {
    key: LinkKey,
    link_id: u8,
    data: SigningData,
}

impl fmt::Debug for Signer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Signer")
            .field("link_id", &self.link_id)
            .finish_non_exhaustive()
    }
}

impl Signer {
    /// A signer that signs everything it writes and accepts only signed frames.
    pub fn new(settings: &SigningSettings) -> Signer {
        let config = SigningConfig::new(*settings.key.as_bytes(), settings.link_id, true, false);
        Signer {
            key: settings.key.clone(),
            link_id: settings.link_id,
            data: SigningData::from_config(config),
        }
    }

    /// This side's link id.
    pub fn link_id(&self) -> u8 {
        self.link_id
    }

    /// Write `message` as a signed MAVLink 2 frame.
    pub fn write<W: Write>(
        &self,
        w: &mut W,
        header: MavHeader,
        message: &MavMessage,
    ) -> Result<usize, MessageWriteError> {
        write_v2_msg_signed(w, header, message, Some(&self.data))
    }

    /// Verify one received frame. Only an [`Verdict::Accepted`] frame moves its stream's
    /// replay state.
    pub fn verify(&self, frame: &MAVLinkMessageRaw) -> Verdict {
        let MAVLinkMessageRaw::V2(frame) = frame else {
            return Verdict::Unsigned;
        };
        if frame.incompatibility_flags() & IFLAG_SIGNED == 0 {
            return Verdict::Unsigned;
        }
        // The crate's check says only yes or no; the signature alone tells a foreign key
        // from a replay.
        let mut signature = [0u8; 6];
        frame.calculate_signature(self.key.as_bytes(), &mut signature);
        if signature[..] != *frame.signature_value() {
            return Verdict::BadSignature;
        }
        if self.data.verify_signature(frame) {
            Verdict::Accepted
        } else {
            Verdict::Replay
        }
    }
}
