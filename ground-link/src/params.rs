//! The MAVLink parameter protocol on the command link: PARAM_REQUEST_LIST, PARAM_REQUEST_READ,
//! PARAM_SET and PARAM_VALUE, plus MAV_CMD_PREFLIGHT_STORAGE to save.
//!
//! The link knows no parameter itself: the on-board program hands it a [`ParamServer`] (names,
//! values, the check of a set and the save), which the link thread owns. A set that passes the
//! check is queued to the control loop, which applies it between two cycles and answers
//! through [`crate::command::CommandPort::answer_param`]; only then does the link send the
//! PARAM_VALUE that confirms it. A refused set is answered with a STATUSTEXT giving the reason
//! and a PARAM_VALUE with the value unchanged, which is what MAVProxy and pymavlink expect.

use mavlink::dialects::common::{MavMessage, MavParamType, PARAM_VALUE_DATA};

/// The on-board program's parameters, as the link thread serves them. Called on the link
/// thread only, never on the control loop's, so a check or a save may allocate, read files or
/// take a lock.
pub trait ParamServer: Send {
    /// How many parameters are served (their indices are 0..count).
    fn count(&self) -> u16;
    /// The id of parameter `index` (at most 16 characters).
    fn name(&self, index: u16) -> Option<&str>;
    /// The value now applied.
    fn value(&self, index: u16) -> Option<f32>;
    /// Integer-valued in its file (sent as `MAV_PARAM_TYPE_INT32`'s value, as a float, the
    /// way MAVProxy shows it) or a float.
    fn is_integer(&self, index: u16) -> bool;
    /// The index of a name.
    fn index_of(&self, name: &str) -> Option<u16>;
    /// Check a set before it is queued: `Ok` is the value to apply (the wire's f32 as the
    /// decimal it stands for), the error the reason the operator is told.
    fn check(&mut self, index: u16, value: f32) -> Result<f64, String>;
    /// The control loop applied `value` to parameter `index`.
    fn applied(&mut self, index: u16, value: f64);
    /// Write the applied values to the files they came from; `Ok` says which and what changed.
    fn save(&mut self) -> Result<String, String>;
    /// The files a save writes, for operators (`gains=/etc/... rig=/etc/...`).
    fn files(&self) -> String;
}

/// A set that passed the check, for the control loop.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ParamSetRequest {
    /// Opaque; give it back with the answer.
    pub token: u64,
    /// The served index.
    pub index: u16,
    /// The value to apply, as checked.
    pub value: f64,
}

/// The control loop's answer to a [`ParamSetRequest`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ParamSetAnswer {
    /// The request's token.
    pub token: u64,
    /// `Ok(value applied)`, or the program's refusal.
    pub result: Result<f64, ParamSetRefused>,
}

/// A set the control loop refused (rare: the link's check passed).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ParamSetRefused {
    /// The program's refusal code.
    pub code: u16,
    /// Its reason.
    pub reason: &'static str,
}

/// A parameter id as MAVLink carries it: 16 bytes, NUL-padded when shorter.
pub fn param_id(name: &str) -> [u8; 16] {
    let mut id = [0u8; 16];
    // Cut at a character boundary, as a STATUSTEXT is.
    let mut end = name.len().min(16);
    while !name.is_char_boundary(end) {
        end -= 1;
    }
    id[..end].copy_from_slice(&name.as_bytes()[..end]);
    id
}

/// The name in a 16-byte parameter id (up to the first NUL).
pub fn param_name(id: &[u8]) -> Option<&str> {
    let end = id.iter().position(|&b| b == 0).unwrap_or(id.len());
    core::str::from_utf8(&id[..end]).ok()
}

/// The PARAM_VALUE of parameter `index`.
pub fn param_value(server: &dyn ParamServer, index: u16) -> Option<MavMessage> {
    let name = server.name(index)?;
    let value = server.value(index)?;
    Some(MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
        param_value: value,
        param_count: server.count(),
        param_index: index,
        param_id: param_id(name).into(),
        // Every value travels as a float; an integer parameter says so, and its value is a
        // whole number (MAVProxy's and pymavlink's `param set` send floats either way).
        param_type: if server.is_integer(index) {
            MavParamType::MAV_PARAM_TYPE_INT32
        } else {
            MavParamType::MAV_PARAM_TYPE_REAL32
        },
    }))
}

/// The pieces of a text longer than a STATUSTEXT, each `"<tag> k/n: ..."` and at most 50
/// bytes of ASCII, to be joined by [`join_pieces`] on the ground.
pub fn pieces(tag: &str, text: &str) -> Vec<String> {
    let room = 50usize.saturating_sub(tag.len() + 8).max(1);
    let chars: Vec<char> = text.chars().collect();
    let chunks: Vec<String> = chars
        .chunks(room)
        .map(|c| c.iter().collect::<String>())
        .collect();
    let n = chunks.len().max(1);
    if chunks.is_empty() {
        return vec![format!("{tag} 1/1: ")];
    }
    chunks
        .iter()
        .enumerate()
        .map(|(k, c)| format!("{tag} {}/{n}: {c}", k + 1))
        .collect()
}

/// Parse one piece: tag, k, n, text.
pub fn parse_piece(text: &str) -> Option<(&str, usize, usize, &str)> {
    let (head, body) = text.split_once(": ")?;
    let (tag, frac) = head.rsplit_once(' ')?;
    let (k, n) = frac.split_once('/')?;
    Some((tag, k.parse().ok()?, n.parse().ok()?, body))
}

/// Joins pieces of one tag as they arrive; the text once every piece of a series is in.
#[derive(Debug, Default, Clone)]
pub struct PieceJoiner {
    parts: Vec<Option<String>>,
}

impl PieceJoiner {
    /// Take piece `k` of `n`; the whole text when it completes a series.
    pub fn push(&mut self, k: usize, n: usize, body: &str) -> Option<String> {
        if k == 0 || k > n || n > 64 {
            return None;
        }
        if k == 1 || self.parts.len() != n {
            self.parts = vec![None; n];
        }
        self.parts[k - 1] = Some(body.to_string());
        if self.parts.iter().all(Option::is_some) {
            let text = self.parts.iter().flatten().map(String::as_str).collect();
            self.parts.clear();
            return Some(text);
        }
        None
    }
}

/// Join pieces in order (as [`PieceJoiner`] does for a stream).
pub fn join_pieces<'a>(texts: impl IntoIterator<Item = &'a str>, tag: &str) -> Option<String> {
    let mut joiner = PieceJoiner::default();
    let mut out = None;
    for t in texts {
        if let Some((t_tag, k, n, body)) = parse_piece(t) {
            if t_tag == tag {
                if let Some(text) = joiner.push(k, n, body) {
                    out = Some(text);
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_long_path_goes_out_in_pieces_and_comes_back_whole() {
        let path = "/tmp/hil-run-1234/configs/some/deeply/nested/directory/gains.toml";
        let texts = pieces("gains_file", path);
        assert!(texts.len() > 1);
        assert!(texts.iter().all(|t| t.len() <= 50));
        let joined = join_pieces(texts.iter().map(String::as_str), "gains_file");
        assert_eq!(joined.as_deref(), Some(path));
    }

    #[test]
    fn a_short_name_is_nul_padded_and_read_back() {
        let id = param_id("ATT_KP");
        assert_eq!(&id[..7], b"ATT_KP\0");
        assert_eq!(param_name(&id), Some("ATT_KP"));
        let full = param_id("SAFE_OVR_STREAK_");
        assert_eq!(
            param_name(&full),
            Some("SAFE_OVR_STREAK_"),
            "16 characters, no NUL"
        );
    }
}
