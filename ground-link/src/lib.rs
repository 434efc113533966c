//! The simulators' end of the ground station's position stream: MAVLink 2 ODOMETRY over UDP
//! from the position-determination service (`vision`), read as a `rig_api::PositionFeed`.
//!
//! Kept apart from `vision` so that the on-board program and the lockstep tools can take
//! fixes from the real service without building OpenCV.
//!
//! - [`receiver::OdometryReceiver`]: non-blocking UDP receiver of one simulator's fixes,
//!   believing one MAVLink system only;
//! - [`receiver::pose_fix`]: one ODOMETRY message to a `PoseFix`, refusing non-finite or
//!   negative fields;
//! - [`timesync::TimesyncEstimator`]: the ground station's clock offset from MAVLink TIMESYNC
//!   round trips, to put the fixes' capture times on the on-board clock.

pub mod link;
pub mod receiver;
pub mod station;
pub mod timesync;

pub use link::{
    FixFeed, GroundLink, GroundLinkConfig, GroundLinkError, GroundLinkStats,
    ONBOARD_COMPUTER_COMPONENT, VISUAL_INERTIAL_ODOMETRY_COMPONENT,
};
pub use receiver::{OdometryReceiver, pose_fix};
pub use station::{
    GroundStation, GroundStationConfig, GroundStationError, LegDelay, StationClock, StationFix,
};
pub use timesync::{
    InvalidTimesyncConfig, Rejection, ReplyOutcome, TimesyncConfig, TimesyncEstimator,
    TimesyncEvent, TimesyncHealth, TimesyncRejections, answer, request, request_message,
};
