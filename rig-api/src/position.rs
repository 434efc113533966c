//! Position fixes from the overhead camera's position-determination service.

use crate::time::Timestamp;
use serde::{Deserialize, Serialize};

/// One pose fix for one simulator, in the floor frame.
///
/// Every fix carries the camera's capture time (mid-exposure) so the on-board estimator can
/// predict it forward over the link latency and drop a fix no newer than the last one it
/// fused.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseFix {
    /// Which simulator this fix is for.
    pub simulator: u8,
    /// Mid-exposure capture time, on the on-board clock (after time sync).
    pub capture_time: Timestamp,
    /// Position along the floor's long side, m.
    pub x_m: f64,
    /// Position along the floor's short side, m.
    pub y_m: f64,
    /// Heading, rad, counter-clockwise from the floor's x axis.
    pub heading_rad: f64,
    /// One-sigma position uncertainty, m.
    pub sigma_pos_m: f64,
    /// One-sigma heading uncertainty, rad.
    pub sigma_heading_rad: f64,
}

/// Why the position feed failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FeedError {
    /// The link to the ground station is down.
    #[error("position feed link down: {0}")]
    LinkDown(String),
    /// A message was dropped: it did not decode, or its values cannot be a fix.
    ///
    /// What is checked today (`ground_link::OdometryReceiver`): the datagram must decode as
    /// MAVLink (framing and checksum), and an ODOMETRY message's position, heading and
    /// variances must be finite with no negative variance. Messages from any MAVLink system
    /// other than the ground station's are skipped without an error. Nothing yet checks a
    /// signature or refuses a replayed message: MAVLink 2 message signing is planned. A
    /// replayed fix gets through the receiver; the flight software then fuses a fix only if
    /// its capture time is newer than the last fused fix and not in the future.
    #[error("rejected position message: {0}")]
    Rejected(String),
}

/// The position feed. `next_fix` drains fixes that have arrived, in arrival order, and
/// returns `None` when there are no more; it never blocks.
pub trait PositionFeed {
    /// The next arrived fix, in arrival order.
    fn next_fix(&mut self) -> Result<Option<PoseFix>, FeedError>;
}

/// A boxed feed is a feed, so a runner can choose the source at run time.
impl<T: PositionFeed + ?Sized> PositionFeed for Box<T> {
    fn next_fix(&mut self) -> Result<Option<PoseFix>, FeedError> {
        (**self).next_fix()
    }
}
